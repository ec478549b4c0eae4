//! WAV decoding with `hound`: integer PCM of 8 (unsigned), 16, 24 and 32 bits and 32-bit
//! float, any channel count, to a mono [`Waveform`] in `[-1, 1]`.
//!
//! Scaling: signed integers `v / 2^(bits-1)` (so full scale is `[-1, 1 - 2^(1-bits)]`),
//! 8-bit unsigned `(u - 128) / 128`, float as stored. `bits` is the file's valid bits per sample
//! (24-bit samples in 4-byte containers scale by 2^23). Each value is rounded once to f32.
//!
//! Rejected with a one-line error naming the file: not a RIFF/WAVE file, truncated header or
//! data ("header says N samples, file holds M" — partial data is never used silently),
//! unsupported encodings (A-law, µ-law, ADPCM, 64-bit float, integer PCM wider than 32 bits),
//! sample rate 0, no samples, NaN/infinite float samples, and headers claiming more than
//! [`MAX_WAV_SAMPLES`] samples (checked before any sample is decoded).
//!
//! Decoding streams through hound's sample iterator (`WavStream`, one frame at a time), which
//! [`read_wav_from`] drains and [`AudioReader`](super::AudioReader) reads on demand.
//!
//! Before hound sees a file, [`scan_header`] walks its RIFF chunks up to the data chunk itself
//! (at most [`MAX_HEADER_SCAN`] bytes, sizes checked against what the file holds). hound 3.5
//! mis-reads two legal layouts: it skips an odd-sized chunk without its pad byte, and reads 4
//! bytes of a `fact` chunk whatever its size; either puts it off the chunk boundaries. Only
//! for those layouts is hound handed a normalised header (the `fmt ` chunks and the `data`
//! chunk header, nothing else) followed by the rest of the file, read on from where the scan
//! stopped: the samples are never copied. Every other file reaches hound byte for byte as it is.

use std::io::Read;
use std::path::Path;

use hound::{SampleFormat, WavReader};

use super::{Downmix, Waveform};
use crate::error::{Error, Result};

/// Largest up-front reservation (in samples) made from the header's claimed length, so that
/// a lying header cannot make us allocate gigabytes before the data is actually read.
const MAX_RESERVE: usize = 1 << 22;

/// Most samples (all channels together) a WAV file may hold: 2^28, 1 GiB as f32 (about 4.7 h of
/// 16 kHz mono, 46 min of 48 kHz stereo). Longer files are refused from the header alone,
/// before anything is decoded. [`read_audio`](super::read_audio) applies the same limit to every
/// format (from the header where it states a length, else while decoding); the streams
/// ([`AudioReader`](super::AudioReader), [`Stream16k`](super::Stream16k)) have none.
pub const MAX_WAV_SAMPLES: usize = 1 << 28;

/// Most bytes before the data chunk's samples that [`scan_header`] reads (1 MiB); a file whose
/// chunks before `data` are longer goes to hound as it is.
const MAX_HEADER_SCAN: usize = 1 << 20;

/// What hound reads: the header bytes [`scan_header`] consumed (verbatim, or normalised), then
/// the rest of the stream.
pub(crate) type Scanned<R> = std::io::Chain<std::io::Cursor<Vec<u8>>, R>;

/// Walk the RIFF chunks of `reader` up to the `data` chunk header (see the module docs) and
/// return what hound should read: the same bytes, or — when a chunk before `data` has an odd
/// size (a pad byte follows it) or a `fact` chunk is not 4 bytes long, which hound 3.5 mis-skips
/// — `RIFF`, `WAVE`, the `fmt ` chunks and the `data` chunk header, followed by the rest of
/// `reader` (with no `fmt ` chunk, hound then says so). Anything the walk cannot follow (not
/// RIFF/WAVE, a truncated chunk, a size beyond the file or [`MAX_HEADER_SCAN`]) goes to hound
/// unchanged, so its
/// verdict and messages stay what they were.
pub(crate) fn scan_header<R: Read>(reader: R) -> std::io::Result<Scanned<R>> {
    scan(reader, For::Hound)
}

/// [`scan_header`] for symphonia's WAV reader (the encodings hound refuses), which refuses two
/// legal layouts hound is normalised around: a `fact` chunk longer than its 4-byte frame count
/// ("malformed fact chunk") and a `LIST` whose sub-chunks it cannot follow. Symphonia always
/// gets the normalised header when the walk succeeds: `RIFF`, `WAVE`, the `fmt ` chunks, the
/// first `fact` chunk cut to its frame count (so ADPCM keeps its exact length), and the `data`
/// chunk header, then the rest of `reader`. Chunks symphonia would only read as metadata are
/// left out; the samples are never copied.
pub(crate) fn scan_header_for_symphonia<R: Read>(reader: R) -> std::io::Result<Scanned<R>> {
    scan(reader, For::Symphonia)
}

/// Which reader a normalised header is built for.
#[derive(Clone, Copy, PartialEq, Eq)]
enum For {
    /// Only the layouts hound mis-reads are normalised; a `fact` chunk is dropped.
    Hound,
    /// Every walkable header is normalised; the first `fact` chunk is kept, 4 bytes long.
    Symphonia,
}

fn scan<R: Read>(mut reader: R, target: For) -> std::io::Result<Scanned<R>> {
    let mut head = Vec::with_capacity(64);
    // Read until `head` holds `n` bytes; false when the stream ends first.
    let mut fill = |head: &mut Vec<u8>, n: usize| -> std::io::Result<bool> {
        let want = n.saturating_sub(head.len()) as u64;
        (&mut reader).take(want).read_to_end(head)?;
        Ok(head.len() >= n)
    };
    let normalised = 'walk: {
        if !fill(&mut head, 12)? || &head[..4] != b"RIFF" || &head[8..12] != b"WAVE" {
            break 'walk None;
        }
        // Every fmt chunk (hound checks each; the last one before data counts).
        let mut fmts: Vec<std::ops::Range<usize>> = Vec::new();
        // The first fact chunk's frame count (its first 4 bytes), for symphonia.
        let mut fact: Option<[u8; 4]> = None;
        let mut misread = target == For::Symphonia;
        loop {
            let at = head.len();
            if !fill(&mut head, at + 8)? {
                break 'walk None;
            }
            let id = [head[at], head[at + 1], head[at + 2], head[at + 3]];
            let size = u32::from_le_bytes([head[at + 4], head[at + 5], head[at + 6], head[at + 7]]);
            if &id == b"data" {
                if !misread {
                    break 'walk None;
                }
                let mut h = b"RIFF\0\0\0\0WAVE".to_vec();
                for f in fmts {
                    h.extend_from_slice(&head[f]);
                }
                if let Some(frames) = fact {
                    h.extend_from_slice(b"fact\x04\0\0\0");
                    h.extend_from_slice(&frames);
                }
                h.extend_from_slice(&head[at..at + 8]);
                let riff = (h.len() as u64 - 8 + u64::from(size)).min(u64::from(u32::MAX));
                h[4..8].copy_from_slice(&(riff as u32).to_le_bytes());
                break 'walk Some(h);
            }
            // The body and, after an odd size, its pad byte; never past the scan limit.
            let body = size as usize;
            let Some(end) = (at + 8)
                .checked_add(body)
                .and_then(|e| e.checked_add(body & 1))
                .filter(|&e| e <= MAX_HEADER_SCAN)
            else {
                break 'walk None;
            };
            if !fill(&mut head, end)? {
                break 'walk None;
            }
            match &id {
                b"fmt " => fmts.push(at..at + 8 + body),
                b"fact" if target == For::Symphonia && fact.is_none() && body >= 4 => {
                    fact = Some([head[at + 8], head[at + 9], head[at + 10], head[at + 11]]);
                }
                b"fact" if size != 4 => misread = true,
                _ => {}
            }
            if size % 2 == 1 {
                misread = true;
            }
        }
    };
    Ok(std::io::Cursor::new(normalised.unwrap_or(head)).chain(reader))
}

/// What a WAV header says, read without decoding any sample ([`read_wav_header`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct WavHeader {
    /// Sample rate in Hz (never 0).
    pub sample_rate: u32,
    /// Channel count.
    pub channels: u16,
    /// Samples per channel the header claims (the data may turn out to be shorter).
    pub frames: u64,
}

/// Read only the header of a WAV file (errors as [`read_wav`]'s). Lets a caller refuse audio
/// that is too long for its purpose before decoding it.
pub fn read_wav_header(path: &Path) -> Result<WavHeader> {
    let file = std::fs::File::open(path).map_err(|source| Error::Io {
        path: path.to_owned(),
        source,
    })?;
    let err = |msg: String| Error::Audio {
        path: path.to_owned(),
        msg,
    };
    let scanned = scan_header(std::io::BufReader::new(file)).map_err(|e| err(format!("read error: {e}")))?;
    let reader = WavReader::new(scanned).map_err(|e| err(header_error(&e)))?;
    let spec = reader.spec();
    if spec.sample_rate == 0 {
        return Err(err("sample rate is 0 Hz in the fmt chunk".into()));
    }
    Ok(WavHeader {
        sample_rate: spec.sample_rate,
        channels: spec.channels,
        frames: u64::from(reader.duration()),
    })
}

/// Decode a WAV file into mono `[-1, 1]` (see the module docs).
pub fn read_wav(path: &Path, downmix: Downmix) -> Result<Waveform> {
    let file = std::fs::File::open(path).map_err(|source| Error::Io {
        path: path.to_owned(),
        source,
    })?;
    read_wav_from(std::io::BufReader::new(file), path, downmix)
}

/// Decode a WAV file held in memory; errors name it `<memory>`.
pub fn read_wav_bytes(bytes: &[u8], downmix: Downmix) -> Result<Waveform> {
    read_wav_from(bytes, Path::new("<memory>"), downmix)
}

/// Decode a WAV stream; `name` is used in error messages.
pub fn read_wav_from<R: Read>(reader: R, name: &Path, downmix: Downmix) -> Result<Waveform> {
    let mut stream = WavStream::new(reader, name, Some(MAX_WAV_SAMPLES), downmix)?;
    let mut samples = Vec::with_capacity((stream.frames() as usize).min(MAX_RESERVE));
    stream.read(&mut samples, usize::MAX)?;
    Ok(Waveform {
        samples,
        sample_rate: stream.sample_rate(),
    })
}

/// hound's sample iterator, by sample type.
enum Samples<R: Read> {
    /// Integer PCM and the scale `1 / 2^(bits-1)`.
    Int(hound::WavIntoSamples<Scanned<R>, i32>, f64),
    Float(hound::WavIntoSamples<Scanned<R>, f32>),
}

/// A WAV file decoded frame by frame through hound's sample iterator: memory is one frame,
/// whatever the file's length. The values are those [`read_wav`] returns (it is built on this).
pub(crate) struct WavStream<R: Read> {
    samples: Samples<R>,
    name: std::path::PathBuf,
    sample_rate: u32,
    channels: usize,
    downmix: Downmix,
    /// Samples (all channels) the header claims and how many were read.
    claimed: usize,
    read: usize,
    /// One interleaved frame.
    frame: Vec<f32>,
}

impl<R: Read> std::fmt::Debug for WavStream<R> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("WavStream")
            .field("name", &self.name)
            .field("sample_rate", &self.sample_rate)
            .field("channels", &self.channels)
            .field("claimed", &self.claimed)
            .field("read", &self.read)
            .finish_non_exhaustive()
    }
}

impl<R: Read> WavStream<R> {
    /// Parse the header (checks in this order: RIFF/WAVE structure, sample rate, `limit` on the
    /// claimed samples of all channels, encoding, emptiness). Nothing is decoded yet.
    pub(crate) fn new(reader: R, name: &Path, limit: Option<usize>, downmix: Downmix) -> Result<Self> {
        let err = |msg: String| Error::Audio {
            path: name.to_owned(),
            msg,
        };
        let scanned = scan_header(reader).map_err(|e| err(format!("read error: {e}")))?;
        let reader = WavReader::new(scanned).map_err(|e| err(header_error(&e)))?;
        let spec = reader.spec();
        if spec.sample_rate == 0 {
            return Err(err("sample rate is 0 Hz in the fmt chunk".into()));
        }
        let channels = usize::from(spec.channels);
        let bits = spec.bits_per_sample;
        let claimed = reader.len() as usize;
        if let Some(limit) = limit
            && claimed > limit
        {
            return Err(err(format!(
                "too long: header says {claimed} samples ({:.1} s of {channels}-channel audio at {} Hz); at most {limit} samples are read",
                claimed as f64 / channels.max(1) as f64 / f64::from(spec.sample_rate),
                spec.sample_rate
            )));
        }
        let samples = match spec.sample_format {
            SampleFormat::Float => {
                if bits != 32 {
                    return Err(err(format!(
                        "unsupported encoding: {bits}-bit float (only 32-bit float and 8/16/24/32-bit integer PCM)"
                    )));
                }
                Samples::Float(reader.into_samples())
            }
            SampleFormat::Int => {
                if !(8..=32).contains(&bits) {
                    return Err(err(format!(
                        "unsupported encoding: {bits}-bit integer PCM (only 8/16/24/32-bit integer and 32-bit float)"
                    )));
                }
                // hound returns 8-bit (unsigned) samples already re-centred: u - 128.
                Samples::Int(reader.into_samples(), 1.0 / f64::from(1u32 << (bits - 1)))
            }
        };
        if claimed == 0 {
            return Err(Error::AudioContent(format!(
                "{}: WAV file has no samples (data chunk is empty)",
                name.display()
            )));
        }
        Ok(Self {
            samples,
            name: name.to_owned(),
            sample_rate: spec.sample_rate,
            channels: channels.max(1),
            downmix,
            claimed,
            read: 0,
            frame: Vec::with_capacity(channels),
        })
    }

    pub(crate) fn sample_rate(&self) -> u32 {
        self.sample_rate
    }

    pub(crate) fn channels(&self) -> usize {
        self.channels
    }

    /// Frames (samples per channel) the header claims.
    pub(crate) fn frames(&self) -> u64 {
        (self.claimed / self.channels) as u64
    }

    /// Append up to `max` mono samples to `out`; fewer only at the end (0 = end). A file that
    /// ends before the header's count is an error when the shortfall is reached.
    pub(crate) fn read(&mut self, out: &mut Vec<f32>, max: usize) -> Result<usize> {
        let err = |msg: String| Error::Audio {
            path: self.name.clone(),
            msg,
        };
        let mut n = 0;
        while n < max && self.read < self.claimed {
            self.frame.clear();
            for _ in 0..self.channels {
                let i = self.read;
                let v = match &mut self.samples {
                    Samples::Int(it, scale) => it.next().map(|s| s.map(|v| (f64::from(v) * *scale) as f32)),
                    Samples::Float(it) => it.next(),
                };
                let v = match v {
                    Some(Ok(v)) => v,
                    Some(Err(e)) => return Err(err(data_error(&e, self.claimed, i))),
                    // hound stops at the header's count; fewer means the reader ended early.
                    None => {
                        return Err(err(format!(
                            "truncated: header says {} samples, file holds {i}",
                            self.claimed
                        )));
                    }
                };
                if !v.is_finite() {
                    return Err(Error::AudioContent(format!(
                        "{}: sample {i} (channel {}) is {v}; audio must be finite",
                        self.name.display(),
                        i % self.channels
                    )));
                }
                self.frame.push(v);
                self.read += 1;
            }
            out.push(mix(&self.frame, self.downmix));
            n += 1;
        }
        Ok(n)
    }
}

/// One interleaved frame to a mono sample (a mono frame is returned as it is).
pub(crate) fn mix(frame: &[f32], downmix: Downmix) -> f32 {
    match (frame, downmix) {
        ([v], _) | ([v, ..], Downmix::Channel0) => *v,
        (_, Downmix::Average) => {
            let inv = 1.0 / frame.len() as f64;
            (frame.iter().map(|&v| f64::from(v)).sum::<f64>() * inv) as f32
        }
        ([], Downmix::Channel0) => 0.0,
    }
}

/// hound reports a short read as `UnexpectedEof` or as `Other("Failed to read enough bytes.")`.
fn is_short_read(e: &std::io::Error) -> bool {
    e.kind() == std::io::ErrorKind::UnexpectedEof || e.to_string().contains("Failed to read enough bytes")
}

fn header_error(e: &hound::Error) -> String {
    match e {
        hound::Error::IoError(io) if is_short_read(io) => {
            "not a WAV file or truncated header (ended before the data chunk)".into()
        }
        hound::Error::IoError(io) => format!("read error: {io}"),
        hound::Error::FormatError("bits per sample is not 32") => {
            "unsupported encoding: float samples that are not 32-bit (e.g. 64-bit float); only 32-bit float and 8/16/24/32-bit integer PCM are supported".into()
        }
        hound::Error::FormatError(m) => format!("not a valid WAV file: {m}"),
        hound::Error::Unsupported => {
            "unsupported encoding (e.g. A-law, µ-law, ADPCM); only integer PCM and 32-bit float WAV are supported"
                .into()
        }
        hound::Error::TooWide => "unsupported encoding: samples wider than 32 bits".into(),
        hound::Error::InvalidSampleFormat => "unsupported sample format".into(),
        hound::Error::UnfinishedSample => "truncated header".into(),
    }
}

fn data_error(e: &hound::Error, claimed: usize, read: usize) -> String {
    match e {
        hound::Error::IoError(io) if is_short_read(io) => {
            format!("truncated: header says {claimed} samples, file holds {read}")
        }
        hound::Error::IoError(io) => format!("read error after {read} of {claimed} samples: {io}"),
        hound::Error::TooWide => "unsupported encoding: samples wider than 32 bits".into(),
        hound::Error::InvalidSampleFormat | hound::Error::Unsupported => {
            "unsupported sample format (only 8/16/24/32-bit integer PCM and 32-bit float)".into()
        }
        other => format!("corrupt data after {read} of {claimed} samples: {other}"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use hound::{WavSpec, WavWriter};
    use std::path::PathBuf;

    fn spec(channels: u16, bits: u16, fmt: SampleFormat) -> WavSpec {
        WavSpec {
            channels,
            sample_rate: 22050,
            bits_per_sample: bits,
            sample_format: fmt,
        }
    }

    fn write_int(dir: &Path, name: &str, spec: WavSpec, vals: &[i32]) -> PathBuf {
        let p = dir.join(name);
        let mut w = WavWriter::create(&p, spec).unwrap();
        for &v in vals {
            match spec.bits_per_sample {
                8 => w.write_sample(v as i8).unwrap(),
                16 => w.write_sample(v as i16).unwrap(),
                _ => w.write_sample(v).unwrap(),
            }
        }
        w.finalize().unwrap();
        p
    }

    #[test]
    fn every_bit_depth() {
        let dir = tempfile::tempdir().unwrap();
        let cases: [(u16, Vec<i32>, Vec<f32>); 4] = [
            (8, vec![-128, 0, 64, 127], vec![-1.0, 0.0, 0.5, 127.0 / 128.0]),
            (
                16,
                vec![-32768, 0, 16384, 32767],
                vec![-1.0, 0.0, 0.5, 32767.0 / 32768.0],
            ),
            (
                24,
                vec![-8388608, 0, -4194304, 8388607],
                vec![-1.0, 0.0, -0.5, (8388607.0f64 / 8388608.0) as f32],
            ),
            (
                32,
                vec![i32::MIN, 0, 1 << 30, i32::MAX],
                vec![-1.0, 0.0, 0.5, (i32::MAX as f64 / 2147483648.0) as f32],
            ),
        ];
        for (bits, vals, want) in cases {
            let p = write_int(
                dir.path(),
                &format!("i{bits}.wav"),
                spec(1, bits, SampleFormat::Int),
                &vals,
            );
            let w = read_wav(&p, Downmix::Average).unwrap();
            assert_eq!(w.sample_rate, 22050);
            assert_eq!(w.samples, want, "{bits}-bit");
        }
        let p = dir.path().join("f32.wav");
        let mut wr = WavWriter::create(&p, spec(1, 32, SampleFormat::Float)).unwrap();
        for v in [-1.0f32, 0.25, 0.999, 1.5] {
            wr.write_sample(v).unwrap();
        }
        wr.finalize().unwrap();
        assert_eq!(
            read_wav(&p, Downmix::Average).unwrap().samples,
            vec![-1.0, 0.25, 0.999, 1.5]
        );
    }

    #[test]
    fn stereo_average_and_channel0() {
        let dir = tempfile::tempdir().unwrap();
        let p = write_int(
            dir.path(),
            "st.wav",
            spec(2, 16, SampleFormat::Int),
            &[16384, -16384, 8192, 8192, 0, 32767],
        );
        let avg = read_wav(&p, Downmix::Average).unwrap();
        assert_eq!(avg.samples, vec![0.0, 0.25, (32767.0f64 / 65536.0) as f32]);
        let ch0 = read_wav(&p, Downmix::Channel0).unwrap();
        assert_eq!(ch0.samples, vec![0.5, 0.25, 0.0]);
        // Three channels.
        let p = write_int(dir.path(), "c3.wav", spec(3, 16, SampleFormat::Int), &[3, 6, 9]);
        let w = read_wav(&p, Downmix::Average).unwrap();
        assert_eq!(w.samples, vec![(6.0f64 / 32768.0) as f32]);
    }

    fn wav_bytes(spec: WavSpec, n: usize) -> Vec<u8> {
        let mut cur = std::io::Cursor::new(Vec::new());
        let mut w = WavWriter::new(&mut cur, spec).unwrap();
        for i in 0..n {
            w.write_sample((i as i16).wrapping_mul(37)).unwrap();
        }
        w.finalize().unwrap();
        cur.into_inner()
    }

    #[test]
    fn truncated_file() {
        let bytes = wav_bytes(spec(1, 16, SampleFormat::Int), 100);
        // Cut the data chunk in half (header says 100 samples).
        let cut = &bytes[..bytes.len() - 100];
        let e = read_wav_bytes(cut, Downmix::Average).unwrap_err().to_string();
        assert!(e.contains("truncated: header says 100 samples, file holds 50"), "{e}");
        // Cut mid-sample.
        let cut = &bytes[..bytes.len() - 1];
        let e = read_wav_bytes(cut, Downmix::Average).unwrap_err().to_string();
        assert!(e.contains("truncated: header says 100 samples, file holds 99"), "{e}");
        // Cut inside the header.
        for n in [0, 3, 11, 20, 40] {
            let e = read_wav_bytes(&bytes[..n], Downmix::Average).unwrap_err();
            assert!(matches!(e, Error::Audio { .. }), "{n}: {e}");
        }
    }

    #[test]
    fn text_file_named_wav() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("notes.wav");
        std::fs::write(&p, "this is not audio, just some text\n").unwrap();
        let e = read_wav(&p, Downmix::Average).unwrap_err();
        let msg = e.to_string();
        assert!(
            matches!(e, Error::Audio { .. }) && msg.contains("notes.wav") && msg.contains("not a valid WAV"),
            "{msg}"
        );
        let e = read_wav(&dir.path().join("missing.wav"), Downmix::Average).unwrap_err();
        assert!(matches!(e, Error::Io { .. }), "{e}");
    }

    #[test]
    fn zero_length_data() {
        let bytes = wav_bytes(spec(2, 16, SampleFormat::Int), 0);
        let e = read_wav_bytes(&bytes, Downmix::Average).unwrap_err();
        assert!(
            matches!(e, Error::AudioContent(_)) && e.to_string().contains("no samples"),
            "{e}"
        );
    }

    /// Patch the 16-byte fmt chunk of a hound-written file (it starts at byte 12).
    fn patch_fmt(bytes: &mut [u8], tag: u16, rate: u32, bits: u16) {
        let align = u16::from_le_bytes([bytes[32], bytes[33]]);
        bytes[20..22].copy_from_slice(&tag.to_le_bytes());
        bytes[24..28].copy_from_slice(&rate.to_le_bytes());
        bytes[28..32].copy_from_slice(&(rate * u32::from(align)).to_le_bytes());
        bytes[34..36].copy_from_slice(&bits.to_le_bytes());
    }

    #[test]
    fn unsupported_and_bad_headers() {
        let base = wav_bytes(spec(1, 16, SampleFormat::Int), 8);
        assert_eq!(&base[12..16], b"fmt ");
        // A-law (tag 6).
        let mut b = base.clone();
        patch_fmt(&mut b, 6, 8000, 16);
        let e = read_wav_bytes(&b, Downmix::Average).unwrap_err().to_string();
        assert!(e.contains("unsupported encoding"), "{e}");
        // Sample rate 0.
        let mut b = base.clone();
        patch_fmt(&mut b, 1, 0, 16);
        let e = read_wav_bytes(&b, Downmix::Average).unwrap_err().to_string();
        assert!(e.contains("sample rate is 0"), "{e}");
        // 64-bit float: 4 samples of 8 bytes.
        let mut b = base.clone();
        b[32..34].copy_from_slice(&8u16.to_le_bytes());
        patch_fmt(&mut b, 3, 8000, 64);
        let e = read_wav_bytes(&b, Downmix::Average).unwrap_err().to_string();
        assert!(e.contains("unsupported encoding") && e.contains("64-bit float"), "{e}");
        // An absurd data length in the header (4 GB) on a short file.
        let mut b = base.clone();
        let n = b.len();
        b[40..44].copy_from_slice(&0xFFFF_FFFEu32.to_le_bytes());
        let e = read_wav_bytes(&b[..n], Downmix::Average).unwrap_err().to_string();
        assert!(
            e.contains("too long: header says 2147483647 samples") && e.contains("at most 268435456"),
            "{e}"
        );
        // A claim under the cap but beyond the data is a truncation, found without a big allocation.
        let mut b = base.clone();
        b[40..44].copy_from_slice(&(2 * 100_000_000u32).to_le_bytes());
        let e = read_wav_bytes(&b[..n], Downmix::Average).unwrap_err().to_string();
        assert!(
            e.contains("truncated: header says 100000000 samples, file holds 8"),
            "{e}"
        );
        // An absurd fmt chunk length.
        let mut b = base.clone();
        b[16..20].copy_from_slice(&0xFFFF_FFF0u32.to_le_bytes());
        assert!(read_wav_bytes(&b, Downmix::Average).is_err());
        // An absurd unknown chunk before data.
        let mut b = base[..36].to_vec();
        b.extend_from_slice(b"LIST");
        b.extend_from_slice(&0xFFFF_FFF0u32.to_le_bytes());
        b.extend_from_slice(&base[36..]);
        assert!(read_wav_bytes(&b, Downmix::Average).is_err());
    }

    /// `testing::riff` with the chunk bodies as slices (so literals of any length mix).
    fn riff(chunks: &[(&[u8; 4], &[u8])]) -> Vec<u8> {
        crate::testing::riff(chunks)
    }

    /// Layouts hound 3.5 mis-reads (an odd chunk's pad byte, a fact chunk longer than 4
    /// bytes) decode to exactly the plain file's samples; the plain layouts reach hound byte
    /// for byte.
    #[test]
    fn chunk_layouts_hound_misreads_are_normalised() {
        let plain = wav_bytes(spec(2, 16, SampleFormat::Int), 300);
        let (fmt, data) = (&plain[20..36], &plain[44..]);
        let want = read_wav_bytes(&plain, Downmix::Average).unwrap();
        let fact8 = [0x2c, 1, 0, 0, 0, 0, 0, 0];
        let fact4 = [0x2c, 1, 0, 0];
        // The same rate as mono: channels 1, byte rate 2·rate, block align 2.
        let mut fmt_mono = fmt.to_vec();
        fmt_mono[2] = 1;
        fmt_mono[8..12].copy_from_slice(&(22050u32 * 2).to_le_bytes());
        fmt_mono[12] = 2;
        let misread: [&[(&[u8; 4], &[u8])]; 6] = [
            &[(b"fmt ", fmt), (b"junk", b"abc"), (b"data", data)],
            &[(b"junk", b"a"), (b"fmt ", fmt), (b"data", data)],
            &[(b"fmt ", fmt), (b"fact", &fact8), (b"data", data)],
            &[(b"fmt ", fmt), (b"fact", &fact8[..2]), (b"data", data)],
            &[
                (b"fmt ", fmt),
                (b"fact", &fact8[..5]),
                (b"LIST", b"xyz"),
                (b"data", data),
            ],
            // Two fmt chunks: hound reads both and the last one counts.
            &[(b"fmt ", &fmt_mono), (b"odd ", b"q"), (b"fmt ", fmt), (b"data", data)],
        ];
        for (k, chunks) in misread.into_iter().enumerate() {
            let bytes = riff(chunks);
            let got = read_wav_bytes(&bytes, Downmix::Average).unwrap_or_else(|e| panic!("layout {k}: {e}"));
            assert_eq!(got, want, "layout {k}");
            // The stream hound reads is the normalised header, then the file from the samples on.
            let mut seen = Vec::new();
            scan_header(&bytes[..]).unwrap().read_to_end(&mut seen).unwrap();
            assert!(seen.ends_with(&plain[12..]), "layout {k}");
            assert_eq!(seen.len() - plain.len(), if k == 5 { 24 } else { 0 }, "layout {k}");
        }
        // Layouts hound reads right (and ones it refuses) reach it as they are.
        let same: [Vec<u8>; 6] = [
            plain.clone(),
            riff(&[(b"fmt ", fmt), (b"fact", &fact4), (b"data", data)]),
            riff(&[(b"LIST", b"abcd"), (b"fmt ", fmt), (b"data", data)]),
            riff(&[(b"fmt ", fmt), (b"data", data), (b"junk", b"abc")]),
            riff(&[(b"junk", b"abcd"), (b"data", data)]), // no fmt before data: hound's error
            plain[..40].to_vec(),                         // truncated header
        ];
        for (k, bytes) in same.iter().enumerate() {
            let mut seen = Vec::new();
            scan_header(&bytes[..]).unwrap().read_to_end(&mut seen).unwrap();
            assert_eq!(&seen, bytes, "layout {k}");
        }
        assert_eq!(read_wav_bytes(&same[1], Downmix::Average).unwrap(), want);
        let e = read_wav_bytes(&same[4], Downmix::Average).unwrap_err().to_string();
        assert!(e.contains("missing fmt chunk"), "{e}");
        // ... also after an odd chunk (hound alone lost its way and said "truncated header").
        let e = read_wav_bytes(&riff(&[(b"junk", b"abc"), (b"data", data)]), Downmix::Average)
            .unwrap_err()
            .to_string();
        assert!(e.contains("missing fmt chunk"), "{e}");
        // A chunk claiming more than the scan limit (or the file) is left to hound.
        let mut huge = riff(&[(b"fmt ", fmt), (b"junk", b"abc"), (b"data", data)]);
        huge[40..44].copy_from_slice(&0xFFFF_FFF1u32.to_le_bytes());
        let mut seen = Vec::new();
        scan_header(&huge[..]).unwrap().read_to_end(&mut seen).unwrap();
        assert_eq!(seen, huge);
        assert!(read_wav_bytes(&huge, Downmix::Average).is_err());
    }

    #[test]
    fn non_finite_float() {
        let mut cur = std::io::Cursor::new(Vec::new());
        let mut w = WavWriter::new(&mut cur, spec(1, 32, SampleFormat::Float)).unwrap();
        for v in [0.0f32, f32::NAN, 0.5] {
            w.write_sample(v).unwrap();
        }
        w.finalize().unwrap();
        let e = read_wav_bytes(&cur.into_inner(), Downmix::Average).unwrap_err();
        assert!(
            matches!(e, Error::AudioContent(_)) && e.to_string().contains("sample 1"),
            "{e}"
        );
    }

    #[test]
    fn corrupted_bytes_never_panic() {
        // Deterministic pseudo-random corruption of a valid file: every outcome must be Ok or Err.
        let base = wav_bytes(spec(2, 16, SampleFormat::Int), 64);
        let mut state = 0x1234_5678_9abc_def0u64;
        for _ in 0..2000 {
            let mut b = base.clone();
            for _ in 0..4 {
                state = state
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                let pos = (state >> 33) as usize % 48;
                b[pos] = (state >> 20) as u8;
            }
            let _ = read_wav_bytes(&b, Downmix::Average);
        }
    }
}
