//! Audio decoding (`s2m_core::audio::{AudioReader, Stream16k, read_audio, probe_audio}`) against
//! the files in `crates/s2m-core/tests/fixtures/audio/` (written by `make_audio_fixtures.py`
//! there, which records the analytic test signal and every file in `manifest.json`).
//!
//! Each file is compared with the signal evaluated here at the file's own rate: lossless files
//! (FLAC, 64-bit float WAV) within 1 LSB of their bit depth (the generator's numpy `sin` and
//! Rust's may round a value across a quantisation step), lossy ones by SNR after the best
//! alignment. Then every file goes through `Stream16k` and is compared with `ref_16k.wav`.
//! Measured values are printed (`--nocapture`).

use std::path::{Path, PathBuf};

use s2m_core::Error;
use s2m_core::audio::{self, AudioReader, Downmix, Stream16k};
use serde_json::Value;

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/audio")
        .join(name)
}

/// The generator's signal (see `make_audio_fixtures.py`).
struct Signal {
    duration: f64,
    fade: f64,
    f0: f64,
    f1: f64,
    chirp_amp: [f64; 2],
    chirp_phase: [f64; 2],
    freq: Vec<f64>,
    amp: Vec<f64>,
    phase: [Vec<f64>; 2],
}

#[derive(Clone, Copy, Debug)]
enum Mix {
    Left,
    Mono,
}

struct Entry {
    name: String,
    codec: String,
    rate: u32,
    channels: u16,
    bits: u32,
    frames: usize,
    lossy: bool,
}

fn f64s(v: &Value) -> Vec<f64> {
    v.as_array()
        .expect("array")
        .iter()
        .map(|x| x.as_f64().expect("number"))
        .collect()
}

fn manifest() -> (Signal, Vec<Entry>) {
    let path = fixture("manifest.json");
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let m: Value = serde_json::from_str(&text).expect("manifest.json");
    let s = &m["signal"];
    let two = |k: &str| {
        let v = f64s(&s[k]);
        [v[0], v[1]]
    };
    let phase = s["partial_phase"].as_array().expect("phases");
    let signal = Signal {
        duration: s["duration_s"].as_f64().expect("duration"),
        fade: s["fade_s"].as_f64().expect("fade"),
        f0: s["chirp_f0_hz"].as_f64().expect("f0"),
        f1: s["chirp_f1_hz"].as_f64().expect("f1"),
        chirp_amp: two("chirp_amp"),
        chirp_phase: two("chirp_phase"),
        freq: f64s(&s["partial_freq_hz"]),
        amp: f64s(&s["partial_amp"]),
        phase: [f64s(&phase[0]), f64s(&phase[1])],
    };
    let files = m["files"]
        .as_array()
        .expect("files")
        .iter()
        .map(|f| Entry {
            name: f["name"].as_str().expect("name").to_owned(),
            codec: f["codec"].as_str().expect("codec").to_owned(),
            rate: f["rate"].as_u64().expect("rate") as u32,
            channels: f["channels"].as_u64().expect("channels") as u16,
            bits: f["bits"].as_u64().expect("bits") as u32,
            frames: f["frames"].as_u64().expect("frames") as usize,
            lossy: f["lossy"].as_bool().expect("lossy"),
        })
        .collect();
    (signal, files)
}

impl Signal {
    /// Channel `c` at `t` seconds, in numpy's operation order.
    fn channel(&self, c: usize, t: f64) -> f64 {
        let (tt, fade) = (self.duration, self.fade);
        let env = if t >= tt {
            0.0
        } else if t < fade {
            0.5 - 0.5 * (std::f64::consts::PI * t / fade).cos()
        } else if t > tt - fade {
            0.5 - 0.5 * (std::f64::consts::PI * (tt - t) / fade).cos()
        } else {
            1.0
        };
        let two_pi = 2.0 * std::f64::consts::PI;
        let ph = two_pi * (self.f0 * t + (self.f1 - self.f0) * t * t / (2.0 * tt));
        let mut x = env * self.chirp_amp[c] * (ph + self.chirp_phase[c]).sin();
        for ((f, a), p) in self.freq.iter().zip(&self.amp).zip(&self.phase[c]) {
            x += a * (two_pi * f * t + p).sin();
        }
        x
    }

    /// Sample `i` at `rate` as a file channel holds it (`bits` = 0: unquantised).
    fn file_channel(&self, c: usize, channels: u16, rate: u32, i: usize, bits: u32) -> f64 {
        let t = i as f64 / f64::from(rate);
        let x = if channels == 1 {
            (self.channel(0, t) + self.channel(1, t)) / 2.0
        } else {
            self.channel(c, t)
        };
        quantize(x, bits)
    }

    /// What the decoder should return for sample `i` of a file, after `mix`: the average of the
    /// quantised channels (as `Downmix::Average` computes it) or the left one.
    fn expected(&self, e: &Entry, i: usize, mix: Mix, bits: u32) -> f64 {
        match (e.channels, mix) {
            (1, _) | (_, Mix::Left) => self.file_channel(0, e.channels, e.rate, i, bits),
            (_, Mix::Mono) => {
                (self.file_channel(0, e.channels, e.rate, i, bits) + self.file_channel(1, e.channels, e.rate, i, bits))
                    / 2.0
            }
        }
    }
}

/// `floor(x·2^(bits-1) + 0.5)` clipped, back in `[-1, 1]` (the generator's quantiser).
fn quantize(x: f64, bits: u32) -> f64 {
    if bits == 0 || bits > 32 {
        return x;
    }
    let full = f64::from(1u32 << (bits - 1));
    (x * full + 0.5).floor().clamp(-full, full - 1.0) / full
}

/// Signal-to-noise ratio in dB of `got[i + lag]` against `want[i]` over `range` (indices of
/// `want`), and the worst sample and where.
fn snr_db(got: &[f32], want: &[f64], lag: isize, range: std::ops::Range<usize>) -> (f64, f64, usize) {
    let (mut sig, mut noise, mut worst) = (0.0, 0.0, (0.0f64, 0usize));
    for i in range {
        let j = i as isize + lag;
        let g = if j >= 0 && (j as usize) < got.len() {
            f64::from(got[j as usize])
        } else {
            0.0
        };
        let d = (g - want[i]).abs();
        sig += want[i] * want[i];
        noise += d * d;
        if d > worst.0 {
            worst = (d, i);
        }
    }
    (10.0 * (sig / noise.max(1e-300)).log10(), worst.0, worst.1)
}

/// The lag in `0..=max_lag` maximising the correlation of `got[i + lag]` with `want[i]`, over
/// (at most) 4096 samples from the middle of `want` (the chirp sweeps through every frequency
/// there, so the peak is unambiguous; a debug build stays fast).
fn best_lag(got: &[f32], want: &[f64], max_lag: usize) -> isize {
    let from = want.len().saturating_sub(4096) / 2;
    let window = &want[from..(from + 4096).min(want.len())];
    let mut best = (f64::MIN, 0isize);
    for lag in 0..=max_lag {
        let c: f64 = window
            .iter()
            .zip(got.iter().skip(from + lag))
            .map(|(w, g)| w * f64::from(*g))
            .sum();
        if c > best.0 {
            best = (c, lag as isize);
        }
    }
    best.1
}

/// Decoded length tolerance for a codec: `(min, max)` frames for `n` encoded frames.
fn length_bounds(e: &Entry) -> (usize, usize) {
    let n = e.frames;
    match e.codec.as_str() {
        // No LAME/Xing tag (lameenc writes none), so nothing is trimmed: the decoder's output
        // carries the encoder delay (576) + decoder delay (529) in front and is padded to whole
        // 1152-sample frames; LAME may also flush one extra frame. n .. n + 1105 + 2·1152.
        "mp3" => (n, n + 1105 + 2 * 1152),
        // ADPCM blocks are padded to whole blocks (sox: 1010 samples per IMA block at 16 kHz
        // mono, 1012 per MS block). n .. n + one block.
        "ima_adpcm" | "ms_adpcm" => (n, n + 1024),
        // Everything else states its length exactly (FLAC STREAMINFO, Ogg granule positions,
        // WAV data size).
        _ => (n, n),
    }
}

/// Each file: rate, channels and length as the manifest says; values against the signal at the
/// file's rate (lossless within 1 LSB, lossy by SNR after alignment).
#[test]
fn every_format_decodes_to_the_signal() {
    let (sig, files) = manifest();
    for e in &files {
        let path = fixture(&e.name);
        let r = AudioReader::open(&path, Downmix::Average).unwrap_or_else(|err| panic!("{}: {err}", e.name));
        assert_eq!(r.sample_rate(), e.rate, "{}: rate", e.name);
        assert_eq!(r.channels(), e.channels, "{}: channels", e.name);
        let info = audio::probe_audio(&path).expect("probe");
        assert_eq!(&info, r.info(), "{}: probe_audio = AudioReader::info", e.name);
        eprintln!("{}: {info:?}", e.name);
        let (lo, hi) = length_bounds(e);
        for mix in [Mix::Mono, Mix::Left] {
            if e.channels == 1 && matches!(mix, Mix::Left) {
                continue;
            }
            let downmix = match mix {
                Mix::Mono => Downmix::Average,
                Mix::Left => Downmix::Channel0,
            };
            let w = audio::read_audio(&path, downmix).unwrap_or_else(|err| panic!("{}: {err}", e.name));
            assert_eq!(w.sample_rate, e.rate);
            let got = w.samples;
            assert!(
                (lo..=hi).contains(&got.len()),
                "{}: decoded {} frames, expected {lo}..={hi} (encoded {})",
                e.name,
                got.len(),
                e.frames
            );
            // The container's count is what decodes (for the CBR MP3s an estimate from the file
            // size, which happens to be exact: 40 frames of 1152).
            assert_eq!(r.frames_hint(), Some(got.len() as u64), "{}: frames_hint", e.name);
            if !e.lossy {
                // Lossless: within 1 LSB of the file's bit depth (the 64-bit float file holds
                // the 16-bit values), and the header states the exact length.
                let bits = if e.bits > 32 { 16 } else { e.bits };
                let lsb = 1.0 / f64::from(1u32 << (bits - 1));
                let want: Vec<f64> = (0..e.frames).map(|i| sig.expected(e, i, mix, bits)).collect();
                let (mut worst, mut at, mut off) = (0.0f64, 0usize, 0usize);
                for (i, (&g, &w)) in got.iter().zip(&want).enumerate() {
                    let d = (f64::from(g) - w).abs();
                    if d > worst {
                        (worst, at) = (d, i);
                    }
                    if d > 0.0 {
                        off += 1;
                    }
                }
                eprintln!(
                    "{} ({mix:?}): {} frames, max |err| {:.3} LSB at {at}, {off} samples off",
                    e.name,
                    got.len(),
                    worst / lsb
                );
                // max |err| <= 1 LSB (measured: see the tests README)
                assert!(
                    worst <= lsb * 1.000_001,
                    "{} ({mix:?}): sample {at}: got {}, want {} ({:.3} LSB)",
                    e.name,
                    got[at],
                    want[at],
                    worst / lsb
                );
            } else {
                let want: Vec<f64> = (0..e.frames).map(|i| sig.expected(e, i, mix, 0)).collect();
                let max_lag = if e.codec == "mp3" { 3000 } else { 0 };
                let lag = best_lag(&got, &want, max_lag);
                // Skip 10 ms at each end (the fades, and the codecs' block edges).
                let edge = e.rate as usize / 100;
                let (snr, worst, at) = snr_db(&got, &want, lag, edge..e.frames - edge);
                eprintln!(
                    "{} ({mix:?}): {} frames, lag {lag}, SNR {snr:.1} dB, worst |err| {worst:.4} at {at}",
                    e.name,
                    got.len()
                );
                let bar = lossy_bar(&e.codec);
                assert!(
                    snr >= bar,
                    "{} ({mix:?}): SNR {snr:.1} dB < {bar} dB (lag {lag}); worst |err| {worst:.4} at sample {at}",
                    e.name
                );
                if e.codec == "vorbis" || e.codec.ends_with("law") {
                    // Gapless (Ogg granule positions) / sample-exact (G.711): no delay at all.
                    assert_eq!(lag, 0, "{}: lag", e.name);
                }
            }
        }
    }
}

/// SNR bars for the lossy codecs on this signal, in dB (measured values in the tests README).
fn lossy_bar(codec: &str) -> f64 {
    match codec {
        // G.711 companding: 37.8 dB (A-law) and 37.5 dB (µ-law) measured.
        "alaw" | "mulaw" => 30.0,
        // 4-bit ADPCM: 20.6 dB (IMA) and 22.8 dB (MS) measured.
        "ima_adpcm" | "ms_adpcm" => 18.0,
        // Perceptual codecs optimise audibility, not SNR: measured 26.0 (MP3), 26.0-29.7 dB
        // (Vorbis) at the file's rate; 19.1 dB for MP3 at 16 kHz, where its 1105-sample delay is
        // a fractional 400.9 samples and the integer alignment leaves a 0.1-sample offset.
        _ => 15.0,
    }
}

/// Every file through `Stream16k` against `ref_16k.wav` (the mono signal at 16 kHz, 16-bit),
/// and bit-identical to `resample(read_audio(..))` whatever the chunk size.
#[test]
fn every_format_streams_to_the_16k_reference() {
    let (_, files) = manifest();
    let reference = audio::read_wav(&fixture("ref_16k.wav"), Downmix::Average).expect("ref_16k.wav");
    let want: Vec<f64> = reference.samples.iter().map(|&v| f64::from(v)).collect();
    for (k, e) in files.iter().enumerate() {
        let path = fixture(&e.name);
        let mut s = Stream16k::open(&path, Downmix::Average).expect("open");
        let hint = s.len_hint();
        let mut got = Vec::new();
        let chunk = [1usize, 7, 160, 4096, 100_000][k % 5];
        loop {
            let before = got.len();
            let n = s.next_chunk(&mut got, chunk).expect("next_chunk");
            assert_eq!(got.len() - before, n);
            if n == 0 {
                break;
            }
            assert!(n <= chunk);
        }
        assert_eq!(s.next_chunk(&mut got, chunk).expect("after the end"), 0);
        let whole = audio::read_audio(&path, Downmix::Average).expect("read_audio");
        let direct = audio::resample(&whole.samples, whole.sample_rate, 16000).expect("resample");
        if let Some(i) = got.iter().zip(&direct).position(|(a, b)| a.to_bits() != b.to_bits()) {
            panic!(
                "{}: Stream16k differs from resample(read_audio) at {i}: {} vs {}",
                e.name, got[i], direct[i]
            );
        }
        assert_eq!(got.len(), direct.len(), "{}: Stream16k length", e.name);
        assert_eq!(hint, Some(got.len() as u64), "{}: len_hint", e.name);
        // Covers only the file's duration (the 0.25 s and 0.5 s files are shorter).
        let n = (e.frames as u64 * 16000).div_ceil(u64::from(e.rate)) as usize;
        let max_lag = if e.codec == "mp3" { 1200 } else { 0 };
        let lag = best_lag(&got, &want[..n.min(want.len())], max_lag);
        let (snr, worst, at) = snr_db(&got, &want, lag, 160..n.min(want.len()) - 160);
        let bar = if e.lossy { lossy_bar(&e.codec) } else { LOSSLESS_16K_BAR };
        eprintln!(
            "{} -> 16 kHz (chunks of {chunk}): {} samples, lag {lag}, SNR vs ref_16k.wav {snr:.1} dB (bar {bar}), worst |err| {worst:.2e} at {at}",
            e.name,
            got.len()
        );
        assert!(
            snr >= bar,
            "{}: SNR vs ref_16k.wav {snr:.1} dB < {bar} dB; worst |err| {worst:.2e} at 16 kHz sample {at}",
            e.name
        );
    }
}

/// Lossless files resampled to 16 kHz vs the signal quantised at 16 kHz: both sides carry 16-bit
/// quantisation (-101 dB here) and the resampler's passband ripple on this band (≤ 4.8 kHz).
const LOSSLESS_16K_BAR: f64 = 60.0;

/// Writes `bytes` as `name` and returns the message of the `Error::Audio` that names it:
/// from `read_audio` and from streaming it to the end, and — when `at_open`, for a bad header —
/// already from `probe_audio` and `Stream16k::open`.
fn audio_error(dir: &Path, name: &str, bytes: &[u8], at_open: bool) -> String {
    let p = dir.join(name);
    std::fs::write(&p, bytes).expect("write");
    let stream_all = || -> s2m_core::Result<()> {
        let mut s = Stream16k::open(&p, Downmix::Average)?;
        let mut out = Vec::new();
        while s.next_chunk(&mut out, 4096)? > 0 {
            out.clear();
        }
        Ok(())
    };
    let mut results = vec![audio::read_audio(&p, Downmix::Average).map(|_| ()), stream_all()];
    if at_open {
        results.push(audio::probe_audio(&p).map(|_| ()));
        results.push(Stream16k::open(&p, Downmix::Average).map(|_| ()));
    }
    for result in results {
        match result {
            Err(Error::Audio { path, msg }) => assert_eq!(path, p, "{name}: {msg}"),
            other => panic!("{name}: expected Error::Audio, got {other:?}"),
        }
    }
    let s = audio::read_audio(&p, Downmix::Average).expect_err("error").to_string();
    assert!(s.contains(name), "{name}: the message must name the file: {s}");
    eprintln!("{name}: {s}");
    s
}

#[test]
fn bad_files_are_audio_errors_naming_the_file() {
    let dir = tempfile::tempdir().expect("tempdir");
    // Deterministic noise (SplitMix64).
    let mut state = 0x0bad_f11e_u64;
    let noise: Vec<u8> = (0..20_000)
        .map(|_| {
            state = state.wrapping_add(0x9e37_79b9_7f4a_7c15);
            let mut z = state;
            z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
            (z ^ (z >> 31)) as u8
        })
        .collect();
    for name in ["noise.mp3", "noise.flac", "noise.ogg", "noise.wav", "noise.bin"] {
        audio_error(dir.path(), name, &noise, true);
    }
    audio_error(
        dir.path(),
        "text.mp3",
        b"this is not audio, just a text file with an .mp3 name\n",
        true,
    );
    let e = audio_error(dir.path(), "empty.flac", b"", true);
    assert!(e.contains("empty file"), "{e}");
    let flac = std::fs::read(fixture("flac16_44k1_stereo.flac")).expect("fixture");
    // Cut inside the header (STREAMINFO), and inside the audio.
    for (name, len) in [
        ("head.flac", 20),
        ("half.flac", flac.len() / 2),
        ("short.flac", flac.len() - 100),
    ] {
        let e = audio_error(dir.path(), name, &flac[..len], len < 1000);
        assert!(e.contains("truncated"), "{e}");
    }
    let ogg = std::fs::read(fixture("vorbis_48k_stereo.ogg")).expect("fixture");
    audio_error(dir.path(), "head.ogg", &ogg[..60], true);
    let mp3 = std::fs::read(fixture("mp3_44k1_mono.mp3")).expect("fixture");
    audio_error(dir.path(), "head.mp3", &mp3[..3], true);
    // A WAV header in an encoding neither decoder reads.
    let mut wav = std::fs::read(fixture("wav_alaw_16k.wav")).expect("fixture");
    wav[20] = 0x55; // format tag 0x0055 = MPEG layer 3 in WAV
    let e = audio_error(dir.path(), "mp3-in.wav", &wav, true);
    assert!(e.contains("unsupported WAV encoding"), "{e}");
    // A missing file is an I/O error naming it.
    let p = dir.path().join("missing.ogg");
    match audio::read_audio(&p, Downmix::Average) {
        Err(Error::Io { path, .. }) => assert_eq!(path, p),
        other => panic!("missing file: {other:?}"),
    }
}

/// The chunks of a RIFF/WAVE file, each `(id, body)` (pad bytes dropped).
fn riff_chunks(b: &[u8]) -> Vec<([u8; 4], Vec<u8>)> {
    let mut out = Vec::new();
    let mut at = 12;
    while at + 8 <= b.len() {
        let id = [b[at], b[at + 1], b[at + 2], b[at + 3]];
        let size = u32::from_le_bytes([b[at + 4], b[at + 5], b[at + 6], b[at + 7]]) as usize;
        out.push((id, b[at + 8..(at + 8 + size).min(b.len())].to_vec()));
        at += 8 + size + (size & 1);
    }
    out
}

/// The WAV encodings symphonia reads (A-law, µ-law, IMA and MS ADPCM, 64-bit float) in legal
/// layouts symphonia's own reader refuses — a `fact` chunk longer than 4 bytes ("malformed fact
/// chunk"), a `LIST` whose odd sub-chunk has no pad byte inside it ("chunk length exceeds
/// parent") — and with odd padded chunks around `fmt `, decode to exactly the plain file's
/// samples and length (metric: equality of every sample and of the frame count).
#[test]
fn symphonia_wavs_in_every_chunk_layout_decode_as_the_plain_file() {
    let dir = tempfile::tempdir().unwrap();
    for name in [
        "wav_alaw_16k.wav",
        "wav_mulaw_16k.wav",
        "wav_ima_adpcm_16k.wav",
        "wav_ms_adpcm_16k.wav",
        "wav_f64_16k.wav",
    ] {
        let plain = std::fs::read(fixture(name)).expect("fixture");
        let want = audio::read_audio(&fixture(name), Downmix::Average).expect("plain file");
        let chunks = riff_chunks(&plain);
        let (fmt, fact, data) = (chunks[0].clone(), chunks[1].clone(), chunks[2].clone());
        assert_eq!((&fmt.0, &fact.0, &data.0), (b"fmt ", b"fact", b"data"), "{name}");
        let long_fact = (*b"fact", [fact.1.clone(), vec![0; 4]].concat());
        let odd_fact = (*b"fact", [fact.1.clone(), vec![7]].concat());
        let odd_list = (*b"LIST", b"INFOISFT\x03\0\0\0ab\0".to_vec());
        let junk = (*b"JUNK", b"abc".to_vec());
        let layouts: [Vec<([u8; 4], Vec<u8>)>; 5] = [
            vec![fmt.clone(), long_fact.clone(), data.clone()],
            vec![fmt.clone(), odd_fact, data.clone()],
            vec![fmt.clone(), fact.clone(), odd_list.clone(), data.clone()],
            vec![junk.clone(), fmt.clone(), junk.clone(), fact.clone(), data.clone()],
            vec![odd_list, fmt.clone(), long_fact, junk, data.clone()],
        ];
        for (k, layout) in layouts.iter().enumerate() {
            let p = dir.path().join(format!("{k}-{name}"));
            let chunks: Vec<(&[u8; 4], &[u8])> = layout.iter().map(|(id, d)| (id, d.as_slice())).collect();
            std::fs::write(&p, s2m_core::testing::riff(&chunks)).unwrap();
            let got = audio::read_audio(&p, Downmix::Average).unwrap_or_else(|e| panic!("{name} layout {k}: {e}"));
            assert_eq!(got.sample_rate, want.sample_rate, "{name} layout {k}");
            assert_eq!(got.samples.len(), want.samples.len(), "{name} layout {k}: frame count");
            if let Some(i) = (0..got.samples.len()).find(|&i| got.samples[i].to_bits() != want.samples[i].to_bits()) {
                panic!(
                    "{name} layout {k}: sample {i} is {} (plain file: {})",
                    got.samples[i], want.samples[i]
                );
            }
        }
    }
}

/// A FLAC whose STREAMINFO claims 2^35 frames: `read_audio` refuses it before decoding, a stream
/// opens (no limit) and ends with "truncated"; a rate of 0 is refused at open.
#[test]
fn lying_flac_headers() {
    let dir = tempfile::tempdir().expect("tempdir");
    let flac = std::fs::read(fixture("flac24_48k_mono.flac")).expect("fixture");
    assert_eq!(&flac[..4], b"fLaC");
    // STREAMINFO starts at byte 8; bytes 18..26 hold rate (20 bits), channels - 1 (3),
    // bits - 1 (5) and the total frames (36), big-endian.
    let field = |b: &[u8]| u64::from_be_bytes(b[18..26].try_into().expect("8 bytes"));
    let with = |v: u64| {
        let mut b = flac.clone();
        b[18..26].copy_from_slice(&v.to_be_bytes());
        b
    };
    let v = field(&flac);
    assert_eq!(v >> 44, 48_000, "rate field");
    assert_eq!(v & ((1 << 36) - 1), 24_000, "frames field");
    let huge = (v & !((1 << 36) - 1)) | (1 << 35);
    let p = dir.path().join("huge.flac");
    std::fs::write(&p, with(huge)).expect("write");
    let e = audio::read_audio(&p, Downmix::Average).expect_err("too long");
    assert!(
        matches!(e, Error::Audio { .. }) && e.to_string().contains("too long"),
        "{e}"
    );
    eprintln!("huge.flac: {e}");
    let mut s = Stream16k::open(&p, Downmix::Average).expect("a stream has no length limit");
    assert_eq!(s.reader().frames_hint(), Some(1 << 35));
    let mut out = Vec::new();
    let e = loop {
        match s.next_chunk(&mut out, 1 << 16) {
            Ok(0) => panic!("huge.flac: the stream ended without an error"),
            Ok(_) => out.clear(),
            Err(e) => break e,
        }
    };
    assert!(
        e.to_string()
            .contains("truncated: the header says 34359738368 frames, the file holds 24000"),
        "{e}"
    );
    let p = dir.path().join("rate0.flac");
    std::fs::write(&p, with(v & ((1 << 44) - 1))).expect("write");
    let e = audio::probe_audio(&p).expect_err("rate 0");
    assert!(matches!(e, Error::Audio { .. }), "{e}");
    eprintln!("rate0.flac: {e}");
}

/// Pseudo-random corruption of every fixture: every outcome is `Ok` or `Err`, never a panic
/// reaching the caller.
#[test]
fn corrupted_files_never_panic() {
    let (_, files) = manifest();
    let dir = tempfile::tempdir().expect("tempdir");
    let mut state = 0x1234_5678_9abc_def0u64;
    let mut next = || {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        state >> 16
    };
    let (mut ok, mut err, mut caught) = (0, 0, 0);
    for e in &files {
        let base = std::fs::read(fixture(&e.name)).expect("fixture");
        // The first 6 KB hold every header and the first packets; decoding stays cheap.
        let base = &base[..base.len().min(6000)];
        for k in 0..40 {
            let mut b = base.to_vec();
            // Flip bytes in the first 200 (headers) or anywhere.
            let span = if k % 2 == 0 { 200.min(b.len()) } else { b.len() };
            for _ in 0..1 + next() % 6 {
                let pos = (next() as usize) % span;
                b[pos] = next() as u8;
            }
            let p = dir.path().join(&e.name);
            std::fs::write(&p, &b).expect("write");
            match audio::read_audio(&p, Downmix::Average) {
                Ok(_) => ok += 1,
                Err(Error::Audio { msg, .. }) if msg.starts_with("the decoder failed") => caught += 1,
                Err(_) => err += 1,
            }
        }
    }
    // A 1500-round run found one symphonia panic in 18000 (an integer overflow in its MS ADPCM
    // decoder, debug builds only), returned as an error by `decode.rs`'s guard.
    eprintln!("corrupted fixtures: {ok} decoded, {err} refused, {caught} decoder panics caught");
}

/// Two minutes of 48 kHz mono written on the fly: `Stream16k` yields exactly `resample(whole)`,
/// compared block by block while streaming, with the stream's buffers bounded (about 3 s in a
/// debug build; the ten-minute run below is the same check, `--ignored`).
#[test]
fn long_wav_streams_exactly() {
    long_wav_streams_exactly_for(2);
}

/// Ten minutes of 48 kHz (28.8 M samples; about 20 s in a debug build, 150 MB of reference).
#[test]
#[ignore = "slow in debug builds: run with --ignored"]
fn ten_minutes_stream_exactly() {
    long_wav_streams_exactly_for(10);
}

fn long_wav_streams_exactly_for(minutes: usize) {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("long.wav");
    let rate = 48_000u32;
    let n = minutes * 60 * rate as usize;
    // A cheap deterministic signal: a slow chirp plus a small LCG noise, as 16-bit PCM.
    let sample = |i: usize| -> i16 {
        let t = i as f64 / f64::from(rate);
        let v = 0.4 * (2.0 * std::f64::consts::PI * (200.0 + 3.0 * t) * t).sin();
        let h = (i as u64)
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407)
            >> 54;
        ((v + (h as f64 / 1024.0 - 0.5) * 0.01) * 32767.0) as i16
    };
    let spec = hound::WavSpec {
        channels: 1,
        sample_rate: rate,
        bits_per_sample: 16,
        sample_format: hound::SampleFormat::Int,
    };
    let mut w = hound::WavWriter::create(&path, spec).expect("create");
    // The whole-signal reference needs the whole input once (4 bytes a sample, 115 MB for ten
    // minutes): build it while writing, resample, and drop the input before streaming.
    let mut whole = Vec::with_capacity(n);
    for i in 0..n {
        let s = sample(i);
        w.write_sample(s).expect("write");
        whole.push(f32::from(s) / 32768.0);
    }
    w.finalize().expect("finalize");
    let want = audio::resample(&whole, rate, 16_000).expect("resample");
    drop(whole);
    let mut s = Stream16k::open(&path, Downmix::Average).expect("open");
    assert_eq!(s.len_hint(), Some(want.len() as u64));
    let mut chunk = Vec::new();
    let mut at = 0usize;
    let mut peak = 0usize;
    loop {
        chunk.clear();
        let k = s.next_chunk(&mut chunk, 65_536).expect("next_chunk");
        if k == 0 {
            break;
        }
        let block = want
            .get(at..at + k)
            .unwrap_or_else(|| panic!("stream longer than {}", want.len()));
        if let Some(i) = chunk.iter().zip(block).position(|(a, b)| a.to_bits() != b.to_bits()) {
            panic!(
                "16 kHz sample {}: stream {} vs resample(whole) {}",
                at + i,
                chunk[i],
                block[i]
            );
        }
        at += k;
        peak = peak.max(s.buffered());
    }
    assert_eq!(at, want.len(), "stream length");
    // Memory: one input block, the resampler's history and slack, one block's output.
    let bound = 2 * audio::STREAM_BLOCK + audio::STREAM_SLACK + 1000;
    eprintln!(
        "{minutes} min of 48 kHz: {at} samples at 16 kHz, bit-identical to resample(whole); stream buffers peaked at {peak} samples (bound {bound})"
    );
    assert!(peak <= bound, "buffered {peak} > {bound}");
}
