//! Any bytes as an audio file: decode (every format the probe recognises), resample to 16 kHz,
//! Kaldi fbank. Must return Ok or Err, never panic, hang or allocate without bound.
#![no_main]

use libfuzzer_sys::fuzz_target;
use s2m_core::audio::{self, Downmix};

fuzz_target!(|data: &[u8]| {
    // The decoders read files: one scratch file per fuzzing process, in memory-backed /dev/shm
    // when it exists.
    let dir = if std::path::Path::new("/dev/shm").is_dir() { "/dev/shm" } else { "/tmp" };
    let path = std::path::PathBuf::from(format!("{dir}/s2m-fuzz-audio-{}", std::process::id()));
    if std::fs::write(&path, data).is_err() {
        return;
    }
    if let Ok(w) = audio::read_audio(&path, Downmix::Average) {
        // Bound the work per input: the first 2 s.
        let n = w.samples.len().min(w.sample_rate as usize * 2);
        let short = audio::Waveform {
            samples: w.samples[..n].to_vec(),
            sample_rate: w.sample_rate,
        };
        if let Ok(x) = audio::resample_to_16k(&short) {
            let _ = audio::fbank(&x);
        }
    }
    // The streaming path too (a separate decoder state machine).
    if let Ok(mut s) = audio::Stream16k::open(&path, Downmix::Channel0) {
        let mut buf = Vec::new();
        for _ in 0..8 {
            buf.clear();
            match s.next_chunk(&mut buf, 4096) {
                Ok(0) | Err(_) => break,
                Ok(_) => {}
            }
        }
    }
});
