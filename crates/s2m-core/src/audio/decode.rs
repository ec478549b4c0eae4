//! Audio files of any format and any length, decoded as a stream of mono `f32` in `[-1, 1]`.
//!
//! The format is found from the content, the file name's extension only being a hint:
//! - RIFF/WAVE files go through the hound reader of [`super::wav`] (integer PCM of 8 to 32 bits,
//!   32-bit float): the same values as [`read_wav`](super::read_wav), bit for bit, and the
//!   same errors for them. WAV encodings hound does not implement (by the fmt chunk's format
//!   tag) — A-law, µ-law, IMA and Microsoft ADPCM, 64-bit float — go to symphonia's WAV reader
//!   instead, through the same chunk walk as hound's (a header it can follow: the `fmt `, `fact`
//!   and `data` chunks, so a long `fact` or an odd `LIST` is read, not refused); one neither
//!   reads (e.g. MPEG-in-WAV) is "unsupported WAV encoding" with both decoders' reasons.
//! - Everything else goes to symphonia's probe: FLAC, MP3 (MPEG-1/2 layer III, ID3 tags
//!   skipped), Ogg Vorbis. Other content — non-audio bytes, other codecs, truncated headers —
//!   is [`Error::Audio`] naming the file, as are a sample rate of 0 and zero channels.
//!
//! Scaling follows the module conventions: symphonia converts integer samples by `v / 2^(bits-1)`
//! (exact in f32 up to 24 bits; 32-bit through f64, rounded once), unsigned 8-bit by
//! `u / 128 - 1`, floats as stored (64-bit rounded once); lossy decoders produce floats. Channels
//! become mono by [`Downmix`] exactly as for WAV files (the frame average in f64, rounded once).
//!
//! Lengths: FLAC and PCM report their frame count and a file that ends early is an error
//! ("truncated"). Ogg Vorbis and MP3 files carrying a LAME/Xing tag are trimmed to their exact
//! length (encoder delay and padding removed); an MP3 without that tag keeps the decoder's
//! output, which starts with the encoder's delay (LAME: 576 + 529 samples) and ends padded to a
//! whole 1152-sample frame, and its [`AudioReader::frames_hint`] is an estimate from the file
//! size. A corrupt packet is an error, never skipped, and so is a panic inside symphonia on bad
//! data (caught: see `guarded`).
//!
//! Memory: [`AudioReader`] holds one packet of decoded audio (hound: one frame; FLAC at most
//! 65535 frames, MP3 1152, Vorbis 8192), [`Stream16k`] adds one input block and the resampler's
//! history, whatever the file's length. [`read_audio`] holds the whole waveform and refuses files
//! longer than [`MAX_WAV_SAMPLES`] samples (all channels).
//!
//! Entry points: [`AudioReader`] (stream at the file's rate), [`Stream16k`] (stream at 16 kHz),
//! [`read_audio`] (whole file), [`probe_audio`] (rate, channels and length without decoding).

use std::fs::File;
use std::io::{BufReader, Read, Seek};
use std::path::{Path, PathBuf};

use symphonia::core::codecs::audio::AudioCodecId;
use symphonia::core::codecs::audio::well_known::{CODEC_ID_FLAC, CODEC_ID_PCM_MULAW, CODEC_ID_PCM_S32LE};
use symphonia::core::codecs::audio::{AudioDecoder, AudioDecoderOptions};
use symphonia::core::errors::Error as SymError;
use symphonia::core::formats::probe::Hint;
use symphonia::core::formats::{FormatOptions, FormatReader, TrackType};
use symphonia::core::io::{MediaSource, MediaSourceStream, ReadOnlySource};
use symphonia::core::meta::MetadataOptions;

use super::resample::StreamingResampler;
use super::wav::{MAX_WAV_SAMPLES, WavStream, mix, scan_header_for_symphonia};
use super::{Downmix, SAMPLE_RATE, Waveform};
use crate::error::{Error, Result};

/// What a file says about its audio, read without decoding it all ([`probe_audio`],
/// [`AudioReader::info`]).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct AudioInfo {
    /// Sample rate in Hz (never 0).
    pub sample_rate: u32,
    /// Channel count (never 0).
    pub channels: u16,
    /// Frames (samples per channel) if the container says: exact for WAV, FLAC, Ogg Vorbis and
    /// tagged MP3; estimated from the file size for an MP3 without a Xing/VBRI tag; `None` when
    /// unknown.
    pub frames: Option<u64>,
    /// Container: `"wav"`, `"flac"`, `"mp3"`, `"ogg"`.
    pub container: &'static str,
    /// Codec, e.g. `"pcm"` (hound's WAV reader), `"flac"`, `"mp3"`, `"vorbis"`, `"pcm_alaw"`.
    pub codec: &'static str,
}

/// An open audio file, decoded on demand to mono `f32` in `[-1, 1]` (see the module docs).
#[derive(Debug)]
pub struct AudioReader {
    source: Source,
    info: AudioInfo,
    path: PathBuf,
}

#[derive(Debug)]
enum Source {
    Wav(WavStream<BufReader<File>>),
    Symphonia(Box<SymphoniaStream>),
}

impl AudioReader {
    /// Open `path` and read its header (for symphonia's formats also the first packet, so that
    /// undecodable content fails here rather than at the first [`read`](Self::read)).
    pub fn open(path: &Path, downmix: Downmix) -> Result<Self> {
        Self::open_limited(path, downmix, None)
    }

    /// [`open`](Self::open), refusing a file whose header claims more than `limit` samples (all
    /// channels) before anything is decoded.
    fn open_limited(path: &Path, downmix: Downmix, limit: Option<usize>) -> Result<Self> {
        let io = |source| Error::Io {
            path: path.to_owned(),
            source,
        };
        let mut file = File::open(path).map_err(io)?;
        let mut head = [0u8; 4096];
        let got = read_up_to(&mut file, &mut head).map_err(io)?;
        if got == 0 {
            return Err(Error::Audio {
                path: path.to_owned(),
                msg: "empty file (0 bytes): not an audio file".into(),
            });
        }
        file.rewind().map_err(io)?;
        let head = &head[..got];
        if head.len() >= 12 && &head[..4] == b"RIFF" && &head[8..12] == b"WAVE" {
            let hound = match WavStream::new(BufReader::new(file), path, limit, downmix) {
                Ok(w) => {
                    let info = AudioInfo {
                        sample_rate: w.sample_rate(),
                        channels: w.channels() as u16,
                        frames: Some(w.frames()),
                        container: "wav",
                        codec: "pcm",
                    };
                    return Ok(Self {
                        source: Source::Wav(w),
                        info,
                        path: path.to_owned(),
                    });
                }
                Err(e) => e,
            };
            if !hound_refuses_encoding(head, got < 4096) {
                return Err(hound);
            }
            // An encoding hound does not decode: symphonia's WAV reader may, given a header it
            // can follow (`scan_header_for_symphonia`), read on as a plain stream.
            let file = File::open(path).map_err(io)?;
            let scanned = scan_header_for_symphonia(BufReader::new(file)).map_err(io)?;
            let source = Box::new(ReadOnlySource::new(scanned));
            return match SymphoniaStream::open(source, path, downmix, limit) {
                Ok((s, info)) => Ok(Self {
                    source: Source::Symphonia(Box::new(s)),
                    info,
                    path: path.to_owned(),
                }),
                Err(sym @ (Error::Io { .. } | Error::AudioContent(_))) => Err(sym),
                Err(sym) => Err(Error::Audio {
                    path: path.to_owned(),
                    msg: format!(
                        "unsupported WAV encoding: hound: {}; symphonia: {} (readable: integer PCM, 32/64-bit float, A-law, µ-law, IMA and MS ADPCM)",
                        message(&hound),
                        message(&sym)
                    ),
                }),
            };
        }
        let (s, info) = SymphoniaStream::open(Box::new(file), path, downmix, limit)?;
        Ok(Self {
            source: Source::Symphonia(Box::new(s)),
            info,
            path: path.to_owned(),
        })
    }

    /// The file this reader reads (what its errors name).
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Sample rate in Hz (never 0).
    pub fn sample_rate(&self) -> u32 {
        self.info.sample_rate
    }

    /// Channels in the file (the output is mono whatever this is).
    pub fn channels(&self) -> u16 {
        self.info.channels
    }

    /// Total frames if the container says (see [`AudioInfo::frames`]).
    pub fn frames_hint(&self) -> Option<u64> {
        self.info.frames
    }

    /// Rate, channels, length, container and codec.
    pub fn info(&self) -> &AudioInfo {
        &self.info
    }

    /// Append up to `max` mono samples to `out` and return how many: exactly `max` until the end
    /// of the audio, fewer at the end, 0 once it is reached (or when `max` is 0).
    pub fn read(&mut self, out: &mut Vec<f32>, max: usize) -> Result<usize> {
        match &mut self.source {
            Source::Wav(w) => w.read(out, max),
            Source::Symphonia(s) => s.read(out, max),
        }
    }
}

/// Whether a RIFF/WAVE file that hound refused is in an encoding hound does not implement (so
/// that symphonia should try it), from the fmt chunk's format tag among the first bytes: integer
/// PCM (1) and 32-bit float (3) are hound's, and its verdict on them stands (truncation, a rate
/// of 0, inconsistent fields); other tags (A-law 6, µ-law 7, ADPCM 2 and 0x11, ...) and 64-bit
/// float are not. WAVE_FORMAT_EXTENSIBLE (0xFFFE) is judged by its sub-format. Without a fmt
/// chunk in `head`: not refused when `head` is the `whole` file (hound's error stands: there is
/// no fmt chunk), refused otherwise (it may lie further on).
fn hound_refuses_encoding(head: &[u8], whole: bool) -> bool {
    let u16_at = |i: usize| head.get(i..i + 2).map(|b| u16::from_le_bytes([b[0], b[1]]));
    let mut at = 12;
    while let Some(b) = head.get(at..at + 8) {
        let size = u32::from_le_bytes([b[4], b[5], b[6], b[7]]) as usize;
        if &b[..4] == b"fmt " {
            let (Some(mut tag), Some(bits)) = (u16_at(at + 8), u16_at(at + 22)) else {
                return !whole;
            };
            if tag == 0xFFFE {
                match u16_at(at + 32) {
                    Some(sub) => tag = sub,
                    None => return !whole,
                }
            }
            return !(tag == 1 || (tag == 3 && bits == 32));
        }
        at = at.saturating_add(8).saturating_add(size).saturating_add(size & 1);
    }
    !whole
}

/// A resampling or content error about the audio of `path` as an [`Error::Audio`] naming it
/// (other errors, which name their file already, are returned as they are).
pub(crate) fn naming(path: &Path, e: Error) -> Error {
    match e {
        Error::AudioContent(msg) | Error::InvalidArgument(msg) => Error::Audio {
            path: path.to_owned(),
            msg,
        },
        other => other,
    }
}

/// The message of an error about a file, without the file's name.
fn message(e: &Error) -> String {
    match e {
        Error::Audio { msg, .. } => msg.clone(),
        other => other.to_string(),
    }
}

/// Read into `buf` until it is full or the file ends; returns the bytes read.
fn read_up_to(r: &mut impl Read, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut got = 0;
    while got < buf.len() {
        match r.read(&mut buf[got..]) {
            Ok(0) => break,
            Ok(k) => got += k,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(got)
}

/// A symphonia demuxer and decoder for the default audio track.
struct SymphoniaStream {
    format: Box<dyn FormatReader>,
    decoder: Box<dyn AudioDecoder>,
    track_id: u32,
    path: PathBuf,
    downmix: Downmix,
    sample_rate: u32,
    channels: usize,
    /// Interleaved samples of the last decoded packet, `pos` the next one to hand out.
    pending: Vec<f32>,
    pos: usize,
    /// Frames decoded so far.
    decoded: u64,
    /// Frames the container promises exactly (FLAC, PCM): fewer at the end is "truncated".
    expected: Option<u64>,
    /// Most samples (all channels) to decode.
    limit: Option<usize>,
    ended: bool,
    /// Set when the decoder panicked: the message every later read returns.
    failed: Option<String>,
}

impl std::fmt::Debug for SymphoniaStream {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SymphoniaStream")
            .field("path", &self.path)
            .field("codec", &self.decoder.codec_info().short_name)
            .field("sample_rate", &self.sample_rate)
            .field("channels", &self.channels)
            .field("decoded", &self.decoded)
            .finish_non_exhaustive()
    }
}

impl SymphoniaStream {
    fn open(
        source: Box<dyn MediaSource>,
        path: &Path,
        downmix: Downmix,
        limit: Option<usize>,
    ) -> Result<(Self, AudioInfo)> {
        guarded(path, || Self::open_unguarded(source, path, downmix, limit))
    }

    fn open_unguarded(
        source: Box<dyn MediaSource>,
        path: &Path,
        downmix: Downmix,
        limit: Option<usize>,
    ) -> Result<(Self, AudioInfo)> {
        let err = |msg: String| Error::Audio {
            path: path.to_owned(),
            msg,
        };
        let mss = MediaSourceStream::new(source, Default::default());
        let mut hint = Hint::new();
        if let Some(ext) = path.extension().and_then(|e| e.to_str()) {
            hint.with_extension(&ext.to_ascii_lowercase());
        }
        let format = symphonia::default::get_probe()
            .probe(&hint, mss, FormatOptions::default(), MetadataOptions::default())
            .map_err(|e| {
                err(match &e {
                    SymError::Unsupported(_) => {
                        "not a supported audio file: the content is none of WAV, FLAC, MP3, Ogg Vorbis".into()
                    }
                    SymError::IoError(io) if io.kind() == std::io::ErrorKind::UnexpectedEof => {
                        "truncated header: the file ends before its audio starts".into()
                    }
                    _ => format!("unreadable header: {}", sym_msg(&e)),
                })
            })?;
        let track = format
            .default_track(TrackType::Audio)
            .ok_or_else(|| err("no audio track".into()))?
            .clone();
        let params = track
            .codec_params
            .as_ref()
            .and_then(|p| p.audio())
            .ok_or_else(|| err("the audio track has no codec parameters".into()))?;
        if params.sample_rate == Some(0) {
            return Err(err("sample rate is 0 Hz".into()));
        }
        if params.channels.as_ref().is_some_and(|c| c.count() == 0) {
            return Err(err("zero channels".into()));
        }
        let decoder = symphonia::default::get_codecs()
            .make_audio_decoder(params, &AudioDecoderOptions::default())
            .map_err(|e| err(format!("unsupported codec: {}", sym_msg(&e))))?;
        let codec = decoder.codec_info().short_name;
        // FLAC's STREAMINFO and PCM data chunks state the length exactly.
        let exact = params.codec == CODEC_ID_FLAC || is_pcm(params.codec);
        let frames = track.num_frames;
        let container = match format.format_info().short_name {
            "wave" => "wav",
            other => other,
        };
        let track_id = track.id;
        let mut s = Self {
            format,
            decoder,
            track_id,
            path: path.to_owned(),
            downmix,
            sample_rate: params.sample_rate.unwrap_or(0),
            channels: params.channels.as_ref().map_or(0, |c| c.count()),
            pending: Vec::new(),
            pos: 0,
            decoded: 0,
            expected: if exact { frames } else { None },
            limit,
            ended: false,
            failed: None,
        };
        if let (Some(limit), Some(n)) = (limit, frames) {
            let claimed = u128::from(n) * s.channels.max(1) as u128;
            if claimed > limit as u128 {
                return Err(err(format!(
                    "too long: the header says {n} frames of {}-channel audio ({claimed} samples); at most {limit} samples are read",
                    s.channels
                )));
            }
        }
        // Decode the first packet: it fixes the rate and channel count (which some containers
        // leave open) and shows that the content really decodes.
        if !s.fill()? {
            return Err(Error::AudioContent(format!(
                "{}: no audio samples (the {codec} stream is empty)",
                path.display()
            )));
        }
        let channels = u16::try_from(s.channels).map_err(|_| err(format!("{} channels", s.channels)))?;
        let info = AudioInfo {
            sample_rate: s.sample_rate,
            channels,
            frames,
            container,
            codec,
        };
        Ok((s, info))
    }

    /// [`fill_unguarded`](Self::fill_unguarded) with decoder panics turned into errors; after one
    /// the stream only repeats that error.
    fn fill(&mut self) -> Result<bool> {
        if let Some(msg) = &self.failed {
            return Err(Error::Audio {
                path: self.path.clone(),
                msg: msg.clone(),
            });
        }
        let path = self.path.clone();
        let r = guarded(&path, || self.fill_unguarded());
        if let Err(Error::Audio { msg, .. }) = &r
            && msg.starts_with(DECODER_PANIC)
        {
            self.failed = Some(msg.clone());
            self.pending.clear();
            self.pos = 0;
        }
        r
    }

    /// Decode packets until one yields audio; `false` at the end of the stream.
    fn fill_unguarded(&mut self) -> Result<bool> {
        self.pending.clear();
        self.pos = 0;
        if self.ended {
            return Ok(false);
        }
        let err = |msg: String| Error::Audio {
            path: self.path.clone(),
            msg,
        };
        loop {
            let packet = match self.format.next_packet() {
                Ok(Some(p)) => p,
                Ok(None) => break,
                Err(SymError::ResetRequired) => {
                    return Err(err(format!(
                        "the stream changes its tracks after {} frames (a chained Ogg stream?); not supported",
                        self.decoded
                    )));
                }
                Err(SymError::IoError(e)) if e.kind() == std::io::ErrorKind::UnexpectedEof => {
                    return Err(err(match self.expected {
                        Some(n) => format!("truncated: the header says {n} frames, the file holds {}", self.decoded),
                        None => format!("truncated: the file ends inside a packet after {} frames", self.decoded),
                    }));
                }
                Err(e) => {
                    return Err(err(format!(
                        "corrupt data after {} frames: {}",
                        self.decoded,
                        sym_msg(&e)
                    )));
                }
            };
            // Drop metadata revisions as they come (tags between packets), keeping memory flat.
            self.format.metadata().skip_to_latest();
            if packet.track_id != self.track_id {
                continue;
            }
            let buf = self
                .decoder
                .decode(&packet)
                .map_err(|e| err(format!("corrupt data after {} frames: {}", self.decoded, sym_msg(&e))))?;
            let frames = buf.frames();
            if frames == 0 {
                continue;
            }
            let (rate, channels) = (buf.spec().rate(), buf.spec().channels().count());
            if self.decoded == 0 {
                if rate == 0 {
                    return Err(err("sample rate is 0 Hz".into()));
                }
                if channels == 0 {
                    return Err(err("zero channels".into()));
                }
                self.sample_rate = rate;
                self.channels = channels;
            } else if (rate, channels) != (self.sample_rate, self.channels) {
                return Err(err(format!(
                    "the stream changes from {} Hz, {} channels to {rate} Hz, {channels} channels after {} frames; not supported",
                    self.sample_rate, self.channels, self.decoded
                )));
            }
            buf.copy_to_vec_interleaved(&mut self.pending);
            if let Some(i) = self.pending.iter().position(|v| !v.is_finite()) {
                return Err(Error::AudioContent(format!(
                    "{}: sample {} (channel {}) is {}; audio must be finite",
                    self.path.display(),
                    self.decoded * channels as u64 + i as u64,
                    i % channels,
                    self.pending[i]
                )));
            }
            self.decoded += frames as u64;
            if let Some(limit) = self.limit
                && u128::from(self.decoded) * channels as u128 > limit as u128
            {
                return Err(err(format!(
                    "too long: more than {limit} samples ({channels} channels at {rate} Hz); at most {limit} samples are read"
                )));
            }
            return Ok(true);
        }
        self.ended = true;
        if let Some(n) = self.expected
            && self.decoded < n
        {
            return Err(err(format!(
                "truncated: the header says {n} frames, the file holds {}",
                self.decoded
            )));
        }
        Ok(false)
    }

    fn read(&mut self, out: &mut Vec<f32>, max: usize) -> Result<usize> {
        let mut n = 0;
        while n < max {
            if self.pos == self.pending.len() && !self.fill()? {
                break;
            }
            let avail = (self.pending.len() - self.pos) / self.channels;
            let take = avail.min(max - n);
            let end = self.pos + take * self.channels;
            out.extend(
                self.pending[self.pos..end]
                    .chunks_exact(self.channels)
                    .map(|f| mix(f, self.downmix)),
            );
            self.pos = end;
            n += take;
        }
        Ok(n)
    }
}

/// How the message of a decoder panic turned into an error begins.
const DECODER_PANIC: &str = "the decoder failed on this data";

/// Run `f`, turning a panic inside symphonia (an out-of-range index or, in debug builds, an
/// integer overflow on corrupt data: found by the corruption test, e.g. in its MS ADPCM
/// decoder) into an [`Error::Audio`] for `path`, so that bad input is an `Err`, never a panic of
/// the caller (SPEC's "no panics on user input"; a build with `panic = "abort"` loses this net).
/// The panic message itself still goes to the panic hook (stderr).
fn guarded<T>(path: &Path, f: impl FnOnce() -> Result<T>) -> Result<T> {
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(f)).unwrap_or_else(|payload| {
        let what = payload
            .downcast_ref::<&str>()
            .map(|s| (*s).to_owned())
            .or_else(|| payload.downcast_ref::<String>().cloned())
            .unwrap_or_else(|| "unknown panic".into());
        Err(Error::Audio {
            path: path.to_owned(),
            msg: format!("{DECODER_PANIC} (corrupt or unsupported stream; symphonia panicked: {what})"),
        })
    })
}

/// Symphonia's PCM codec ids (integer, float, A-law, µ-law: one contiguous block of ids), whose
/// containers state exact lengths.
fn is_pcm(id: AudioCodecId) -> bool {
    (CODEC_ID_PCM_S32LE..=CODEC_ID_PCM_MULAW).contains(&id)
}

/// A symphonia error as one line.
fn sym_msg(e: &SymError) -> String {
    e.to_string().replace('\n', " ")
}

/// Rate, channels and length of any supported audio file, from its header (and, for symphonia's
/// formats, its first packet): cheap enough to refuse absurd sizes before decoding. Errors as
/// [`AudioReader::open`]'s.
pub fn probe_audio(path: &Path) -> Result<AudioInfo> {
    Ok(AudioReader::open(path, Downmix::Average)?.info)
}

/// Decode a whole audio file of any supported format to a mono [`Waveform`] at its own rate.
/// WAV files give exactly [`read_wav`](super::read_wav)'s result. Files whose header claims (or
/// whose decoding reaches) more than [`MAX_WAV_SAMPLES`] samples, all channels together, are
/// refused; so is a file without samples ([`Error::AudioContent`]).
pub fn read_audio(path: &Path, downmix: Downmix) -> Result<Waveform> {
    let mut r = AudioReader::open_limited(path, downmix, Some(MAX_WAV_SAMPLES))?;
    let reserve = r.frames_hint().unwrap_or(0).min(1 << 22) as usize;
    let mut samples = Vec::with_capacity(reserve);
    r.read(&mut samples, usize::MAX)?;
    Ok(Waveform {
        samples,
        sample_rate: r.sample_rate(),
    })
}

/// Input frames a [`Stream16k`] reads per step.
pub const STREAM_BLOCK: usize = 8192;

/// An [`AudioReader`] followed by a [`StreamingResampler`] to [`SAMPLE_RATE`]: the 16 kHz mono
/// samples of any file, in chunks, with memory independent of the file's length. The
/// concatenated chunks equal [`resample`](super::resample)`(read_audio(path).samples, rate,
/// 16000)` bit for bit.
#[derive(Debug)]
pub struct Stream16k {
    reader: AudioReader,
    resampler: StreamingResampler,
    input: Vec<f32>,
    /// Resampled samples not yet handed out: `pending[pos..]`.
    pending: Vec<f32>,
    pos: usize,
    finished: bool,
}

impl Stream16k {
    /// Open `path` ([`AudioReader::open`]) and resample it to 16 kHz.
    pub fn open(path: &Path, downmix: Downmix) -> Result<Self> {
        Self::new(AudioReader::open(path, downmix)?)
    }

    /// Resample an open reader to 16 kHz (errors as [`StreamingResampler::new`]'s, as an
    /// [`Error::Audio`] naming the reader's file).
    pub fn new(reader: AudioReader) -> Result<Self> {
        let resampler =
            StreamingResampler::new(reader.sample_rate(), SAMPLE_RATE).map_err(|e| naming(reader.path(), e))?;
        Ok(Self {
            reader,
            resampler,
            input: Vec::with_capacity(STREAM_BLOCK),
            pending: Vec::new(),
            pos: 0,
            finished: false,
        })
    }

    /// The underlying reader (rate, channels, length of the file).
    pub fn reader(&self) -> &AudioReader {
        &self.reader
    }

    /// Samples held in the stream's buffers (input block, resampler history, resampled samples
    /// not yet handed out): bounded by a few times [`STREAM_BLOCK`] plus the kernel, whatever
    /// the file's length.
    pub fn buffered(&self) -> usize {
        self.input.len() + self.resampler.buffered() + (self.pending.len() - self.pos)
    }

    /// 16 kHz samples the whole file will give, when the container states its length (an
    /// estimate where [`AudioReader::frames_hint`] is one).
    pub fn len_hint(&self) -> Option<u64> {
        let frames = self.reader.frames_hint()?;
        let n = (u128::from(frames) * u128::from(SAMPLE_RATE)).div_ceil(u128::from(self.reader.sample_rate()));
        u64::try_from(n).ok()
    }

    /// Append up to `max` 16 kHz mono samples to `out` and return how many: exactly `max` until
    /// the end, fewer at the end, 0 once it is reached (or when `max` is 0).
    pub fn next_chunk(&mut self, out: &mut Vec<f32>, max: usize) -> Result<usize> {
        let mut n = 0;
        loop {
            let take = (self.pending.len() - self.pos).min(max - n);
            out.extend_from_slice(&self.pending[self.pos..self.pos + take]);
            self.pos += take;
            n += take;
            if self.pos == self.pending.len() {
                self.pending.clear();
                self.pos = 0;
            }
            if n == max || self.finished {
                return Ok(n);
            }
            self.input.clear();
            if self.reader.read(&mut self.input, STREAM_BLOCK)? == 0 {
                self.resampler.finish(&mut self.pending);
                self.finished = true;
            } else {
                self.resampler.push(&self.input, &mut self.pending);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::audio::read_wav;
    use hound::{SampleFormat, WavSpec, WavWriter};

    fn write(dir: &Path, name: &str, channels: u16, bits: u16, fmt: SampleFormat, n: usize) -> PathBuf {
        let p = dir.join(name);
        let spec = WavSpec {
            channels,
            sample_rate: 22050,
            bits_per_sample: bits,
            sample_format: fmt,
        };
        let mut w = WavWriter::create(&p, spec).unwrap();
        for i in 0..n * usize::from(channels) {
            let x = ((i as f64 * 0.37).sin() * 0.9 + if i % 7 == 0 { 0.1 } else { -0.05 }).clamp(-1.0, 1.0);
            match (fmt, bits) {
                (SampleFormat::Float, _) => w.write_sample(x as f32).unwrap(),
                (_, 8) => w.write_sample((x * 127.0) as i8).unwrap(),
                (_, 16) => w.write_sample((x * 32767.0) as i16).unwrap(),
                (_, b) => w.write_sample((x * f64::from((1u32 << (b - 1)) - 1)) as i32).unwrap(),
            }
        }
        w.finalize().unwrap();
        p
    }

    /// Every WAV hound reads: `read_audio` and `AudioReader` in any chunking give exactly
    /// `read_wav`'s samples.
    #[test]
    fn wav_goes_through_hound_bit_for_bit() {
        let dir = tempfile::tempdir().unwrap();
        let cases = [
            (1, 8, SampleFormat::Int),
            (2, 8, SampleFormat::Int),
            (1, 16, SampleFormat::Int),
            (2, 16, SampleFormat::Int),
            (3, 24, SampleFormat::Int),
            (2, 32, SampleFormat::Int),
            (2, 32, SampleFormat::Float),
        ];
        for (k, (channels, bits, fmt)) in cases.into_iter().enumerate() {
            let p = write(dir.path(), &format!("c{k}.wav"), channels, bits, fmt, 1001);
            for downmix in [Downmix::Average, Downmix::Channel0] {
                let want = read_wav(&p, downmix).unwrap();
                assert_eq!(
                    read_audio(&p, downmix).unwrap(),
                    want,
                    "{channels} ch {bits}-bit {fmt:?}"
                );
                for max in [1usize, 2, 500, 1001, 5000] {
                    let mut r = AudioReader::open(&p, downmix).unwrap();
                    assert_eq!(
                        (r.sample_rate(), r.channels(), r.frames_hint()),
                        (22050, channels, Some(1001))
                    );
                    assert_eq!(r.info().codec, "pcm");
                    let mut got = Vec::new();
                    loop {
                        let n = r.read(&mut got, max).unwrap();
                        if n == 0 {
                            break;
                        }
                        assert!(n == max || got.len() == 1001, "short read {n} of {max} before the end");
                    }
                    assert_eq!(r.read(&mut got, 0).unwrap(), 0);
                    let same = got.iter().zip(&want.samples).all(|(a, b)| a.to_bits() == b.to_bits());
                    assert!(
                        same && got.len() == want.samples.len(),
                        "{channels} ch {bits}-bit, max {max}"
                    );
                }
            }
        }
    }

    #[test]
    fn decoder_panics_become_audio_errors() {
        let p = Path::new("bad.ogg");
        let r: Result<()> = guarded(p, || panic!("index out of bounds (planted)"));
        match r {
            Err(Error::Audio { path, msg }) => {
                assert_eq!(path, p);
                assert!(msg.starts_with(DECODER_PANIC) && msg.contains("planted"), "{msg}");
            }
            other => panic!("{other:?}"),
        }
        assert_eq!(guarded(p, || Ok(3)).unwrap(), 3);
    }

    #[test]
    fn fmt_tags_that_go_to_symphonia() {
        // RIFF header + fmt chunk (tag, channels, rate, byte rate, block align, bits) + data.
        let wav = |tag: u16, bits: u16, pre: &[u8]| {
            let mut b = b"RIFF\0\0\0\0WAVE".to_vec();
            b.extend_from_slice(pre);
            b.extend_from_slice(b"fmt \x10\0\0\0");
            b.extend_from_slice(&tag.to_le_bytes());
            b.extend_from_slice(&[1, 0, 0x40, 0x1f, 0, 0, 0x80, 0x3e, 0, 0, 2, 0]);
            b.extend_from_slice(&bits.to_le_bytes());
            b
        };
        for whole in [true, false] {
            assert!(!hound_refuses_encoding(&wav(1, 16, b""), whole));
            assert!(!hound_refuses_encoding(&wav(3, 32, b""), whole));
            assert!(hound_refuses_encoding(&wav(3, 64, b""), whole));
            for tag in [2, 6, 7, 0x11, 0x55] {
                assert!(hound_refuses_encoding(&wav(tag, 8, b""), whole), "tag {tag}");
            }
            // A chunk before fmt (odd size, padded) is skipped.
            assert!(!hound_refuses_encoding(&wav(1, 16, b"JUNK\x03\0\0\0abc\0"), whole));
        }
        // No fmt chunk in sight: hound's verdict stands for a whole (short) file; for a longer
        // one symphonia may find it further on.
        assert!(!hound_refuses_encoding(b"RIFF\0\0\0\0WAVE", true));
        assert!(hound_refuses_encoding(b"RIFF\0\0\0\0WAVE", false));
    }

    /// A rate the resampler refuses is an audio error naming the file on the streaming path
    /// too (it used to reach the caller unnamed).
    #[test]
    fn stream16k_names_the_file_when_the_rate_cannot_be_resampled() {
        let dir = tempfile::tempdir().unwrap();
        let p = write(dir.path(), "fast.wav", 1, 8, SampleFormat::Int, 100);
        let mut b = std::fs::read(&p).unwrap();
        b[24..28].copy_from_slice(&u32::MAX.to_le_bytes()); // rate
        b[28..32].copy_from_slice(&u32::MAX.to_le_bytes()); // byte rate = rate × 1
        std::fs::write(&p, &b).unwrap();
        match Stream16k::open(&p, Downmix::Average) {
            Err(Error::Audio { path, msg }) => {
                assert_eq!(path, p);
                assert!(msg.contains("cannot resample 4294967295 Hz"), "{msg}");
            }
            other => panic!("{other:?}"),
        }
    }

    /// hound's refusals keep their messages and kinds through `read_audio`; an extension that
    /// lies does not matter (the content decides).
    #[test]
    fn wav_errors_and_extensions() {
        let dir = tempfile::tempdir().unwrap();
        let p = write(dir.path(), "real.wav", 2, 16, SampleFormat::Int, 300);
        let bytes = std::fs::read(&p).unwrap();
        let q = dir.path().join("actually-wav.mp3");
        std::fs::write(&q, &bytes).unwrap();
        assert_eq!(
            read_audio(&q, Downmix::Average).unwrap(),
            read_wav(&p, Downmix::Average).unwrap()
        );
        // Truncated data: hound's message.
        let t = dir.path().join("cut.wav");
        std::fs::write(&t, &bytes[..bytes.len() - 100]).unwrap();
        let e = read_audio(&t, Downmix::Average).unwrap_err().to_string();
        assert!(e.contains("truncated: header says 600 samples, file holds 550"), "{e}");
        // The same error from a stream, when it gets there.
        let mut r = AudioReader::open(&t, Downmix::Average).unwrap();
        let mut out = Vec::new();
        assert_eq!(r.read(&mut out, 200).unwrap(), 200);
        let e = r.read(&mut out, 200).unwrap_err().to_string();
        assert!(e.contains("truncated"), "{e}");
        // Zero channels and a rate of 0 (patched fmt chunk: channels at byte 22, rate at 24).
        for (name, at, val) in [("ch0.wav", 22usize, 0u32), ("rate0.wav", 24, 0)] {
            let mut b = bytes.clone();
            if at == 22 {
                b[22..24].copy_from_slice(&(val as u16).to_le_bytes());
            } else {
                b[24..28].copy_from_slice(&val.to_le_bytes());
            }
            let f = dir.path().join(name);
            std::fs::write(&f, &b).unwrap();
            match read_audio(&f, Downmix::Average) {
                Err(Error::Audio { path, msg }) => {
                    assert_eq!(path, f);
                    eprintln!("{name}: {msg}");
                }
                other => panic!("{name}: {other:?}"),
            }
        }
        // Too long for `read_audio` (header only), fine for a stream.
        let mut b = bytes.clone();
        let huge = (MAX_WAV_SAMPLES as u32 + 2) * 2;
        b[40..44].copy_from_slice(&huge.to_le_bytes());
        let f = dir.path().join("huge.wav");
        std::fs::write(&f, &b).unwrap();
        let e = read_audio(&f, Downmix::Average).unwrap_err().to_string();
        assert!(e.contains("too long"), "{e}");
        assert_eq!(
            AudioReader::open(&f, Downmix::Average).unwrap().frames_hint(),
            Some(u64::from(huge / 4))
        );
        // An empty data chunk is AudioContent, as for read_wav.
        let z = write(dir.path(), "empty.wav", 1, 16, SampleFormat::Int, 0);
        assert!(matches!(read_audio(&z, Downmix::Average), Err(Error::AudioContent(_))));
    }
}
