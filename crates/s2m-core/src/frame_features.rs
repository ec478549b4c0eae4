//! Frame-level speech features (`denoiser.frame_features`, ours, not MDM's): what the denoiser
//! is told about the speech at each motion frame, so that motion can follow the speech's timing
//! while the prosody vector carries its style.
//!
//! Mirrors `weights-export/src/s2m_export/frame_features.py` (its module docstring is the
//! specification). A window of N motion frames reads exactly the 16 kHz samples of those frames,
//! `[b(0), b(N))` with `b(n) = n · 16000 / 30` ([`sample_bound`], integer division), counted
//! from the window's first sample, and nothing else:
//!
//! - **energy** (2 values, [`energy`]): `level(n) = 10 log10(mean(x²) + 1e-10)` dB over the
//!   samples of frames n-1, n, n+1 (`[b(max(n-1, 0)), min(b(n+2), S))`, float64);
//!   `rel(n) = max(level(n) - max_m level(m), -60)` (the window's loudest frame is 0 dB, so the
//!   microphone's gain does not matter); values `rel(n)/30 + 1` and
//!   `(rel(min(n+1, N-1)) - rel(max(n-1, 0)))/20`.
//! - **mfa** (`prosody_encoder.channels[-1]` values, [`pool_fbank_frames`]): the prosody
//!   encoder's frame-level output (its `mfa` layer, before attentive statistics pooling, from
//!   [`crate::ecapa_tdnn::EcapaTdnn::forward_with_mfa`]) on the window's fbank (100 frames a
//!   second), averaged over the fbank frames `[10n / 3, 10(n+1) / 3)` of motion frame n (clamped
//!   to the F frames there are; a motion frame past the last fbank frame takes the last), in
//!   float64.
//!
//! "mfa+energy" is the mfa values followed by the two energy values ([`features`]);
//! "mfa-norm+energy" standardises each pooled mfa channel over the window's frames first
//! ([`standardise`]: the channel's mean and scale, which carry the speaker and the microphone,
//! removed; its course through the window kept).

use ndarray::{Array2, ArrayView2, s};

use crate::error::{Error, Result};

/// The 16 kHz rate the features are defined at.
pub const SAMPLE_RATE: usize = 16_000;
/// The motion frame rate the features are defined at (a model with frame features must run at
/// this rate: [`crate::config::ModelConfig::validate`]).
pub const FPS: u32 = 30;
/// Values of the energy pair.
pub const ENERGY_FEATURES: usize = 2;
/// Floor of the relative level, dB below the window's loudest frame.
pub const FLOOR_DB: f64 = -60.0;
/// Added to the mean square before the log (digital silence is -100 dB, then floored).
const POWER_EPS: f64 = 1e-10;
/// Added to a channel's variance before [`standardise`] divides by its square root.
pub const NORM_EPS: f64 = 1e-4;

/// A frame-feature set (`denoiser.frame_features`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FrameFeatures {
    /// "energy": the relative level of each frame and its change ([`energy`]), 2 values.
    Energy,
    /// "mfa+energy": the pooled `mfa` output of the prosody encoder ([`pool_fbank_frames`])
    /// followed by the energy pair, `channels[-1] + 2` values.
    MfaEnergy,
    /// "mfa-norm+energy": as [`FrameFeatures::MfaEnergy`] with each mfa channel standardised
    /// over the window's frames ([`standardise`]).
    MfaNormEnergy,
}

impl FrameFeatures {
    /// The set named by a config string: `""` is none (`Ok(None)`); anything but "energy",
    /// "mfa+energy" and "mfa-norm+energy" is an [`Error::Config`] naming
    /// `denoiser.frame_features`.
    pub fn parse(kind: &str) -> Result<Option<Self>> {
        match kind {
            "" => Ok(None),
            "energy" => Ok(Some(Self::Energy)),
            "mfa+energy" => Ok(Some(Self::MfaEnergy)),
            "mfa-norm+energy" => Ok(Some(Self::MfaNormEnergy)),
            other => Err(Error::Config(format!(
                "denoiser.frame_features = {other:?}; expected \"\" (none), \"energy\", \"mfa+energy\" or \"mfa-norm+energy\""
            ))),
        }
    }

    /// The config string.
    pub fn name(self) -> &'static str {
        match self {
            Self::Energy => "energy",
            Self::MfaEnergy => "mfa+energy",
            Self::MfaNormEnergy => "mfa-norm+energy",
        }
    }

    /// Values per frame (`denoiser.frame_dim`) for an encoder whose `mfa` layer has
    /// `mfa_channels` channels.
    pub fn dim(self, mfa_channels: usize) -> usize {
        match self {
            Self::Energy => ENERGY_FEATURES,
            Self::MfaEnergy | Self::MfaNormEnergy => mfa_channels.saturating_add(ENERGY_FEATURES),
        }
    }

    /// Whether the set needs the encoder's `mfa` output.
    pub fn needs_mfa(self) -> bool {
        self != Self::Energy
    }
}

/// `b(n) = n · 16000 / 30`: the first 16 kHz sample of motion frame n of a window, counted from
/// the window's first sample.
pub fn sample_bound(n: usize) -> usize {
    n * SAMPLE_RATE / FPS as usize
}

/// The energy pair `[frames, 2]` of a window whose 16 kHz samples are `samples` (module docs):
/// the relative level `rel(n)/30 + 1` and its change `(rel(n+1) - rel(n-1))/20`. Computed in
/// float64, rounded once. Frames past the end of `samples` read no sample (-100 dB, floored).
pub fn energy(samples: &[f32], frames: usize) -> Array2<f32> {
    let s = samples.len();
    let level: Vec<f64> = (0..frames)
        .map(|n| {
            let lo = sample_bound(n.saturating_sub(1));
            let hi = sample_bound(n + 2).min(s);
            let ms = if hi > lo {
                let seg = &samples[lo..hi];
                seg.iter().map(|&v| f64::from(v) * f64::from(v)).sum::<f64>() / seg.len() as f64
            } else {
                0.0
            };
            10.0 * (ms + POWER_EPS).log10()
        })
        .collect();
    let top = level.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let rel: Vec<f64> = level.iter().map(|&l| (l - top).max(FLOOR_DB)).collect();
    let mut out = Array2::<f32>::zeros((frames, ENERGY_FEATURES));
    for n in 0..frames {
        let next = rel[(n + 1).min(frames - 1)];
        let prev = rel[n.saturating_sub(1)];
        out[[n, 0]] = (rel[n] / 30.0 + 1.0) as f32;
        out[[n, 1]] = ((next - prev) / 20.0) as f32;
    }
    out
}

/// The encoder's frame-level output `mfa [C, F]` (100 fbank frames a second) averaged over the
/// fbank frames of each of `frames` motion frames (module docs): `[frames, C]`, float64 sums,
/// rounded once. `F = 0` gives zeros (the encoder refuses such audio before this is reached).
pub fn pool_fbank_frames(mfa: ArrayView2<f32>, frames: usize) -> Array2<f32> {
    let (c, f) = mfa.dim();
    let mut out = Array2::<f32>::zeros((frames, c));
    if f == 0 {
        return out;
    }
    for n in 0..frames {
        let f0 = ((10 * n) / 3).min(f - 1);
        let f1 = ((10 * (n + 1)) / 3).min(f).max(f0 + 1);
        let count = (f1 - f0) as f64;
        let block = mfa.slice(s![.., f0..f1]);
        for (o, row) in out.row_mut(n).iter_mut().zip(block.rows()) {
            *o = (row.iter().map(|&v| f64::from(v)).sum::<f64>() / count) as f32;
        }
    }
    out
}

/// Each column of `p [N, C]` minus its mean over the N rows, over `sqrt(population variance +`
/// [`NORM_EPS`]`)`, in float64, rounded once (`frame_features.standardise`).
pub fn standardise(p: &mut Array2<f32>) {
    let n = p.nrows().max(1) as f64;
    for mut col in p.columns_mut() {
        let mu = col.iter().map(|&v| f64::from(v)).sum::<f64>() / n;
        let var = col.iter().map(|&v| (f64::from(v) - mu).powi(2)).sum::<f64>() / n;
        let inv = 1.0 / (var + NORM_EPS).sqrt();
        col.mapv_inplace(|v| ((f64::from(v) - mu) * inv) as f32);
    }
}

/// The `[frames, dim]` features of kind `kind` of a window whose 16 kHz samples are exactly
/// `samples`; `mfa` is the encoder's `[C, F]` output on those samples (needed for
/// [`FrameFeatures::MfaEnergy`] and [`FrameFeatures::MfaNormEnergy`], an
/// [`Error::InvalidArgument`] when missing).
pub fn features(
    kind: FrameFeatures,
    samples: &[f32],
    frames: usize,
    mfa: Option<ArrayView2<f32>>,
) -> Result<Array2<f32>> {
    let en = energy(samples, frames);
    match kind {
        FrameFeatures::Energy => Ok(en),
        FrameFeatures::MfaEnergy | FrameFeatures::MfaNormEnergy => {
            let mfa = mfa.ok_or_else(|| {
                Error::InvalidArgument(format!(
                    "frame features {:?} need the encoder's mfa output",
                    kind.name()
                ))
            })?;
            let c = mfa.nrows();
            let mut pooled = pool_fbank_frames(mfa, frames);
            if kind == FrameFeatures::MfaNormEnergy {
                standardise(&mut pooled);
            }
            let mut out = Array2::<f32>::zeros((frames, c + ENERGY_FEATURES));
            out.slice_mut(s![.., ..c]).assign(&pooled);
            out.slice_mut(s![.., c..]).assign(&en);
            Ok(out)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::array;

    #[test]
    fn kinds_parse_name_and_size() {
        assert_eq!(FrameFeatures::parse("").unwrap(), None);
        for k in [FrameFeatures::Energy, FrameFeatures::MfaEnergy] {
            assert_eq!(FrameFeatures::parse(k.name()).unwrap(), Some(k));
        }
        assert_eq!(FrameFeatures::Energy.dim(48), 2);
        assert_eq!(FrameFeatures::MfaEnergy.dim(48), 50);
        assert!(FrameFeatures::MfaEnergy.needs_mfa() && !FrameFeatures::Energy.needs_mfa());
        for bad in ["mfa", "Energy", " energy", "energy+mfa"] {
            let e = FrameFeatures::parse(bad).expect_err(bad);
            assert!(matches!(e, Error::Config(_)), "{e}");
            assert!(e.to_string().contains("denoiser.frame_features"), "{e}");
        }
    }

    #[test]
    fn sample_bounds_are_integer_divisions() {
        // 16000 / 30 = 533.3…: b(1) = 533, b(2) = 1066, b(3) = 1600
        assert_eq!((0..4).map(sample_bound).collect::<Vec<_>>(), [0, 533, 1066, 1600]);
        assert_eq!(sample_bound(30), 16000);
    }

    #[test]
    fn energy_by_hand() {
        // 3 frames of 1600 samples: frame 0 [0, 533) at amplitude 0.5, frames 1-2 at 0.05.
        // level(0) over [b(0), b(2)) = [0, 1066): 533·0.25 + 533·0.0025 over 1066 samples;
        // level(1) over [b(0), b(3)); level(2) over [b(1), min(b(4), 1600)) = [533, 1600).
        let mut x = vec![0.05f32; 1600];
        x[..533].fill(0.5);
        let ms = |lo: usize, hi: usize| x[lo..hi].iter().map(|&v| f64::from(v).powi(2)).sum::<f64>() / (hi - lo) as f64;
        let lv = [ms(0, 1066), ms(0, 1600), ms(533, 1600)].map(|m| 10.0 * (m + 1e-10).log10());
        let top = lv[0].max(lv[1]).max(lv[2]);
        let rel = lv.map(|l| (l - top).max(-60.0));
        let want = [
            [rel[0] / 30.0 + 1.0, (rel[1] - rel[0]) / 20.0],
            [rel[1] / 30.0 + 1.0, (rel[2] - rel[0]) / 20.0],
            [rel[2] / 30.0 + 1.0, (rel[2] - rel[1]) / 20.0],
        ];
        let got = energy(&x, 3);
        for n in 0..3 {
            for k in 0..2 {
                assert_eq!(got[[n, k]], want[n][k] as f32, "[{n}, {k}]");
            }
        }
        // The loudest frame is 0 dB: its level value is exactly 1.
        assert_eq!(got[[0, 0]], 1.0);
        // Gain does not matter (up to rounding): ×10 in amplitude moves every level by 20 dB.
        let loud: Vec<f32> = x.iter().map(|v| v * 10.0).collect();
        let g = energy(&loud, 3);
        for (a, b) in g.iter().zip(got.iter()) {
            assert!((a - b).abs() < 1e-6, "{a} vs {b}");
        }
    }

    #[test]
    fn energy_floor_and_frames_past_the_audio() {
        // Silence next to speech: -100 dB is floored at -60 (level value 1 - 60/30 = -1).
        let mut x = vec![0.0f32; 5 * 533 + 2];
        x[..533].fill(0.3);
        let e = energy(&x, 5);
        assert_eq!(e[[0, 0]], 1.0);
        assert_eq!(e[[4, 0]], -1.0);
        assert_eq!(e[[4, 1]], 0.0); // rel(4) - rel(3), both floored
        // Frames past the samples read nothing (empty segment: 0 power, floored too).
        let e = energy(&x[..600], 5);
        assert_eq!(e.dim(), (5, 2));
        assert!(e.iter().all(|v| v.is_finite()));
        assert_eq!(e[[4, 0]], -1.0);
        // All silent: every frame is the loudest (0 dB).
        let e = energy(&[0.0; 2000], 3);
        assert!(e.column(0).iter().all(|&v| v == 1.0) && e.column(1).iter().all(|&v| v == 0.0));
        assert_eq!(energy(&x, 0).dim(), (0, 2));
    }

    #[test]
    fn pooling_by_hand() {
        // 2 channels, 7 fbank frames; motion frame n covers fbank [10n/3, 10(n+1)/3):
        // n = 0: [0, 3), n = 1: [3, 6), n = 2: [6, 10) → [6, 7), n = 3: [10, 13) → f0 = 6, [6, 7).
        let mfa = array![
            [0.0f32, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0],
            [1.0, 1.0, 1.0, 2.0, 2.0, 4.0, -6.0]
        ];
        let p = pool_fbank_frames(mfa.view(), 4);
        assert_eq!(
            p,
            array![[1.0f32, 1.0], [4.0, (8.0f64 / 3.0) as f32], [6.0, -6.0], [6.0, -6.0]]
        );
        // The ten fbank frames of 3 motion frames at 100 fps: 3, 3, 4 of them.
        let mfa = Array2::from_shape_fn((1, 10), |(_, f)| f as f32);
        let p = pool_fbank_frames(mfa.view(), 3);
        assert_eq!(p.column(0).to_vec(), [1.0, 4.0, 7.5]);
        assert_eq!(
            pool_fbank_frames(Array2::zeros((3, 0)).view(), 2),
            Array2::<f32>::zeros((2, 3))
        );
    }

    #[test]
    fn features_concatenate_mfa_then_energy() {
        let x: Vec<f32> = (0..1600)
            .map(|i| (i as f32 * 0.03).sin() * (i as f32 / 1600.0))
            .collect();
        let mfa = Array2::from_shape_fn((4, 8), |(c, f)| (c * 10 + f) as f32);
        let all = features(FrameFeatures::MfaEnergy, &x, 3, Some(mfa.view())).unwrap();
        assert_eq!(all.dim(), (3, 6));
        assert!(all.is_standard_layout());
        assert_eq!(all.slice(s![.., ..4]), pool_fbank_frames(mfa.view(), 3));
        assert_eq!(all.slice(s![.., 4..]), energy(&x, 3));
        assert_eq!(features(FrameFeatures::Energy, &x, 3, None).unwrap(), energy(&x, 3));
        let e = features(FrameFeatures::MfaEnergy, &x, 3, None).expect_err("no mfa");
        assert!(matches!(e, Error::InvalidArgument(_)), "{e}");
        // "mfa-norm+energy": the pooled channels standardised over the window, energy as is
        let norm = features(FrameFeatures::MfaNormEnergy, &x, 3, Some(mfa.view())).unwrap();
        let mut pooled = pool_fbank_frames(mfa.view(), 3);
        standardise(&mut pooled);
        assert_eq!(norm.slice(s![.., ..4]), pooled);
        assert_eq!(norm.slice(s![.., 4..]), energy(&x, 3));
        assert_eq!(
            FrameFeatures::parse("mfa-norm+energy").unwrap(),
            Some(FrameFeatures::MfaNormEnergy)
        );
        assert!(FrameFeatures::MfaNormEnergy.needs_mfa());
        assert_eq!(FrameFeatures::MfaNormEnergy.dim(48), 50);
    }

    #[test]
    fn standardise_matches_the_python_reference_values() {
        // Column [1, 2, 3, 4]: mean 2.5, variance 1.25, (x - 2.5) / sqrt(1.25 + 1e-4); a constant
        // column becomes zeros (the same numbers are checked in test_frame_features.py).
        let mut p = array![[1.0f32, 7.0], [2.0, 7.0], [3.0, 7.0], [4.0, 7.0]];
        standardise(&mut p);
        let want = [-1.341_587_f32, -0.447_195_7, 0.447_195_7, 1.341_587];
        for (got, w) in p.column(0).iter().zip(want) {
            assert!((got - w).abs() <= 1e-6, "{got} vs {w}");
        }
        assert!(p.column(1).iter().all(|&v| v == 0.0));
    }
}
