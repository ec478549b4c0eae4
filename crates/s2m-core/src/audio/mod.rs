//! Audio front end: decode (WAV, FLAC, MP3, Ogg Vorbis) → mono f32 → 16 kHz → Kaldi fbank →
//! gcmvn (SPEC §1).
//!
//! Conventions:
//! - A [`Waveform`] holds mono `f32` samples in `[-1, 1]` (full-scale PCM maps to ±1: signed
//!   integers are divided by 2^(bits-1), 8-bit unsigned PCM is `(u - 128) / 128`, 32-bit float
//!   is taken as stored) and its sample rate in Hz.
//! - Multi-channel files become mono by [`Downmix`]: the average of the channels (our default,
//!   a deliberate deviation from the reference), or channel 0 (what SeamlessExpressive's fbank
//!   converter reads; use it where parity with the reference matters).
//! - The model runs at [`SAMPLE_RATE`] = 16 kHz; [`resample`] converts any integer rate the way
//!   `torchaudio.functional.resample` does with its defaults.
//! - The fbank sees the 16 kHz waveform scaled by [`WAVEFORM_SCALE`] = 2^15 (done inside
//!   [`Fbank`]; callers pass `[-1, 1]` audio). Its output is natural-log mel energies ("nats"),
//!   row-major `[frames, 80]`: frame `f` covers samples `160 f .. 160 f + 400`.
//! - [`gcmvn`] normalises the fbank with the model's global mean/std: `(fbank - mean) / std`.
//!
//! Entry points:
//! - decoding any supported file (format found by content; see `decode.rs`): [`AudioReader`]
//!   (a stream of mono samples at the file's rate), [`Stream16k`] (a stream at 16 kHz: memory
//!   independent of the file's length), [`read_audio`] (the whole file), [`probe_audio`] (rate,
//!   channels, length from the header) and [`load_audio_16k`] (whole file, resampled);
//! - WAV only, through hound: [`read_wav`] / [`read_wav_bytes`] / [`read_wav_from`],
//!   [`read_wav_header`] (what [`read_audio`] and [`AudioReader`] use for WAV files, bit for bit);
//! - resampling: [`resample`] / [`resample_to_16k`] (whole signals), [`Resampler`] (a kernel built
//!   once), [`StreamingResampler`] (chunks in, the same bits out);
//! - [`fbank`] (16 kHz samples → `[F, 80]`), [`fbank_from_waveform`] (any rate → `[F, 80]`, what
//!   `s2m fbank` calls) and [`gcmvn`].

mod decode;
mod fbank;
mod resample;
mod wav;

use std::path::Path;

use ndarray::{Array1, Array2};

use crate::error::{Error, Result};

pub(crate) use decode::naming;
pub use decode::{AudioInfo, AudioReader, STREAM_BLOCK, Stream16k, probe_audio, read_audio};
pub use fbank::{
    FRAME_LENGTH, FRAME_SHIFT, Fbank, HIGH_FREQ, LOG_FLOOR, LOW_FREQ, N_FFT, NUM_MEL_BINS, PREEMPHASIS, mel_banks,
    num_frames,
};
pub use resample::{
    LOWPASS_FILTER_WIDTH, MAX_KERNEL_COEFFS, MAX_OUTPUT_SAMPLES, ROLLOFF, Resampler, STREAM_SLACK, StreamingResampler,
    resample,
};
pub use wav::{MAX_WAV_SAMPLES, WavHeader, read_wav, read_wav_bytes, read_wav_from, read_wav_header};

/// The model's sample rate in Hz.
pub const SAMPLE_RATE: u32 = 16_000;

/// Factor applied to `[-1, 1]` audio before the fbank (2^15, not 32767: SPEC §1, §8.5).
pub const WAVEFORM_SCALE: f64 = 32768.0;

/// Mono audio: samples in `[-1, 1]` at `sample_rate` Hz.
#[derive(Clone, Debug, PartialEq)]
pub struct Waveform {
    pub samples: Vec<f32>,
    pub sample_rate: u32,
}

impl Waveform {
    /// Duration in seconds.
    pub fn duration_s(&self) -> f64 {
        if self.sample_rate == 0 {
            0.0
        } else {
            self.samples.len() as f64 / self.sample_rate as f64
        }
    }
}

/// How a multi-channel file becomes mono (mono files are unaffected).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
#[non_exhaustive]
pub enum Downmix {
    /// Mean of all channels per frame (computed in f64, rounded once to f32). Our default: on
    /// real stereo speech it differs from channel 0 by up to 5.6 nats of log-mel (0 on dual-mono).
    #[default]
    Average,
    /// The first channel only, as SeamlessExpressive's (fairseq2's) fbank converter reads it.
    Channel0,
}

/// Resample a waveform to 16 kHz (a copy when it already is).
pub fn resample_to_16k(w: &Waveform) -> Result<Vec<f32>> {
    resample(&w.samples, w.sample_rate, SAMPLE_RATE)
}

/// Decode an audio file of any supported format ([`read_audio`]) and resample it to 16 kHz mono
/// `[-1, 1]`. For memory independent of the file's length, stream it with [`Stream16k`].
pub fn load_audio_16k(path: &Path, downmix: Downmix) -> Result<Vec<f32>> {
    let w = read_audio(path, downmix)?;
    resample_to_16k(&w)
}

/// The Kaldi log-mel fbank `[F, 80]` of 16 kHz mono audio in `[-1, 1]` (scaled by 2^15 inside).
///
/// Errors: empty audio, fewer than 400 samples (no complete 25 ms frame, `F = 0`; the encoder
/// cannot run on that), or a non-finite sample.
pub fn fbank(samples_16k: &[f32]) -> Result<Array2<f32>> {
    check_fbank_input(samples_16k)?;
    Ok(Fbank::new().compute(samples_16k))
}

/// Resample to 16 kHz and compute the fbank `[F, 80]` (the `s2m fbank` command).
pub fn fbank_from_waveform(w: &Waveform) -> Result<Array2<f32>> {
    if w.samples.is_empty() {
        return Err(Error::AudioContent(
            "audio is empty: no samples to compute an fbank from".into(),
        ));
    }
    if let Some(i) = w.samples.iter().position(|x| !x.is_finite()) {
        return Err(Error::NonFinite(format!("audio sample {i} is {}", w.samples[i])));
    }
    let x = resample_to_16k(w)?;
    fbank(&x)
}

fn check_fbank_input(x: &[f32]) -> Result<()> {
    if x.is_empty() {
        return Err(Error::AudioContent(
            "audio is empty: no samples to compute an fbank from".into(),
        ));
    }
    if x.len() < FRAME_LENGTH {
        return Err(Error::AudioContent(format!(
            "audio too short: {} samples at 16 kHz, need at least {FRAME_LENGTH} (one 25 ms frame)",
            x.len()
        )));
    }
    if let Some(i) = x.iter().position(|v| !v.is_finite()) {
        return Err(Error::NonFinite(format!("audio sample {i} (16 kHz) is {}", x[i])));
    }
    Ok(())
}

/// Global mean-variance normalisation of an fbank: `(fbank - mean) / std` per mel bin, in f32
/// (the encoder input; SPEC §1). `mean` and `std` have one entry per column of `fbank`; the
/// model loader guarantees that (a mismatch is a programming error and panics in ndarray's
/// broadcasting).
pub fn gcmvn(fbank: &Array2<f32>, mean: &Array1<f32>, std: &Array1<f32>) -> Array2<f32> {
    let mut out = fbank.clone();
    gcmvn_inplace(&mut out, mean, std);
    out
}

/// In-place [`gcmvn`].
pub fn gcmvn_inplace(fbank: &mut Array2<f32>, mean: &Array1<f32>, std: &Array1<f32>) {
    assert!(
        mean.len() == fbank.ncols() && std.len() == fbank.ncols(),
        "gcmvn: fbank has {} columns, mean {} and std {}",
        fbank.ncols(),
        mean.len(),
        std.len()
    );
    for mut row in fbank.rows_mut() {
        for ((v, &m), &s) in row.iter_mut().zip(mean).zip(std) {
            *v = (*v - m) / s;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fbank_rejects_short_and_empty() {
        let e = fbank(&[]).unwrap_err().to_string();
        assert!(e.contains("empty"), "{e}");
        let e = fbank(&[0.0; 399]).unwrap_err().to_string();
        assert!(e.contains("399 samples") && e.contains("at least 400"), "{e}");
        assert_eq!(fbank(&[0.0; 400]).unwrap().dim(), (1, 80));
        let mut x = vec![0.0f32; 1000];
        x[7] = f32::NAN;
        assert!(matches!(fbank(&x), Err(Error::NonFinite(_))));
    }

    #[test]
    fn fbank_from_waveform_resamples_and_checks() {
        let w = Waveform {
            samples: vec![0.1; 800],
            sample_rate: 32000,
        };
        // 800 samples at 32 kHz -> 400 at 16 kHz -> exactly one frame.
        assert_eq!(fbank_from_waveform(&w).unwrap().dim(), (1, 80));
        let w = Waveform {
            samples: vec![0.1; 798],
            sample_rate: 32000,
        };
        assert!(matches!(fbank_from_waveform(&w), Err(Error::AudioContent(_))));
        let w = Waveform {
            samples: vec![],
            sample_rate: 16000,
        };
        assert!(matches!(fbank_from_waveform(&w), Err(Error::AudioContent(_))));
        let w = Waveform {
            samples: vec![f32::INFINITY; 800],
            sample_rate: 16000,
        };
        assert!(matches!(fbank_from_waveform(&w), Err(Error::NonFinite(_))));
        let w = Waveform {
            samples: vec![0.0; 800],
            sample_rate: 0,
        };
        assert!(fbank_from_waveform(&w).is_err());
    }

    #[test]
    fn huge_upsampling_is_refused_before_allocating() {
        // 20000 samples at 1 Hz would become 3.2e8 samples (1.3 GB) at 16 kHz.
        let w = Waveform {
            samples: vec![0.1; 20_000],
            sample_rate: 1,
        };
        let e = fbank_from_waveform(&w).unwrap_err();
        assert!(
            matches!(e, Error::AudioContent(_)) && e.to_string().contains("320000000 samples at 16000 Hz"),
            "{e}"
        );
    }

    #[test]
    fn gcmvn_formula() {
        let f = Array2::from_shape_vec((2, 3), vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0]).unwrap();
        let m = Array1::from(vec![1.0, 1.0, 2.0]);
        let s = Array1::from(vec![1.0, 2.0, 0.5]);
        let g = gcmvn(&f, &m, &s);
        assert_eq!(g.as_slice().unwrap(), &[0.0, 0.5, 2.0, 3.0, 2.0, 8.0]);
    }
}
