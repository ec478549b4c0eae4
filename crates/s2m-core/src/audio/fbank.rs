//! Kaldi log-mel filterbank, as kaldi-native-fbank (fairseq2) and
//! `torchaudio.compliance.kaldi.fbank(x, num_mel_bins=80, dither=0)` compute it (SPEC §1).
//!
//! Input: 16 kHz mono f32 in `[-1, 1]`; it is scaled by 2^15 here. Output: `[F, 80]` natural-log
//! mel energies, `F = 1 + (n - 400) / 160` for `n >= 400` samples, else 0 (`snip_edges`).
//!
//! Per frame f (samples `160 f .. 160 f + 400`): subtract the frame mean (DC); pre-emphasis
//! 0.97 from the last sample down (`d[i] -= 0.97 d[i-1]`, then `d[0] -= 0.97 d[0]`); Povey
//! window `(0.5 - 0.5 cos(2πi/399))^0.85`; zero-pad to 512; power spectrum `|X_i|²` of bins
//! 0..255 (Nyquist bin unused); 80 triangular mel filters between 20 Hz and 8 kHz; output
//! `ln(max(Σ w·P, FLT_EPSILON))`. No dither, no energy term, no normalisation.
//!
//! Numerics: everything from the waveform to the log is float64 (the SPEC §9 reference is
//! torchaudio on a float64 tensor), except the mel matrix, which — as in both references — is
//! built in float32: see [`mel_banks`]. The FFT plan and all buffers live in the [`Fbank`]
//! object and are reused: no allocation per frame.

use std::fmt;
use std::sync::Arc;

use ndarray::Array2;
use realfft::num_complex::Complex;
use realfft::{RealFftPlanner, RealToComplex};

/// Samples per frame (25 ms at 16 kHz).
pub const FRAME_LENGTH: usize = 400;
/// Samples between frame starts (10 ms at 16 kHz).
pub const FRAME_SHIFT: usize = 160;
/// FFT size (frame zero-padded to the next power of two).
pub const N_FFT: usize = 512;
/// Number of mel filters.
pub const NUM_MEL_BINS: usize = 80;
/// Lower edge of the first mel filter, Hz.
pub const LOW_FREQ: f64 = 20.0;
/// Upper edge of the last mel filter, Hz (Nyquist at 16 kHz).
pub const HIGH_FREQ: f64 = 8000.0;
/// Pre-emphasis coefficient.
pub const PREEMPHASIS: f64 = 0.97;
/// Floor applied before the log: `f32::EPSILON` = 1.1920929e-07 (not 1e-10: SPEC §8.5).
pub const LOG_FLOOR: f64 = f32::EPSILON as f64;

/// Number of fbank frames for `n` samples (`snip_edges`: only complete frames).
pub const fn num_frames(n: usize) -> usize {
    if n < FRAME_LENGTH {
        0
    } else {
        1 + (n - FRAME_LENGTH) / FRAME_SHIFT
    }
}

/// `ln(1 + f_i / 700)` in float32 for FFT bin i (f_i = 31.25 i Hz), correctly rounded.
///
/// torchaudio builds its mel matrix with `torch.log` on float32, which on x86-64 Linux builds
/// of PyTorch is MKL's `vsLn` (ATen `vml.h`), and how that rounds depends on the CPU's code
/// path. Measured with torch 2.11.0 on the 256 inputs: on an AVX-512 Xeon every value is the
/// correctly rounded one (this function; the committed fixtures come from such a machine, and
/// `mel_banks` matches their `mel_banks` exactly); on the AVX2 machine that wrote an earlier set
/// of fixtures, 21 of the 256 were one ulp off, which moved the lowest filters' weights by up to
/// 1.7e-4 (relative) and torchaudio's own float64 fbank by up to 7.5e-5 nats — more than SPEC
/// §9's 1e-5 bar, from the reference alone. The correctly rounded log is the one
/// definition that does not depend on a CPU; SPEC §9's fbank bar holds against torchaudio on
/// CPUs whose `vsLn` is correctly rounded on these inputs.
fn fft_bin_log_terms() -> [f32; N_FFT / 2] {
    let bin_width = (16000.0 / N_FFT as f64) as f32;
    let mut out = [0f32; N_FFT / 2];
    for (i, v) in out.iter_mut().enumerate() {
        let x = 1.0f32 + (bin_width * i as f32) / 700.0f32;
        *v = (f64::from(x)).ln() as f32;
    }
    out
}

/// The 80 × 256 mel filter matrix in float32, built exactly as torchaudio's `get_mel_banks`
/// (20–8000 Hz, 512-point FFT at 16 kHz, no VTLN): `mel(f) = 1127 ln(1 + f/700)`; filter edges
/// `mel_lo + (b, b+1, b+2)·Δ` with `mel_lo`, `Δ = (mel_hi - mel_lo)/81` computed in f64 and
/// then each edge in f32; bin `i` at `31.25 i` Hz, its mel `1127·ln(1 + f/700)` in f32 with a
/// correctly rounded float32 log (see `fft_bin_log_terms` on why); weight `max(0, min(up, down))`
/// with the rising and falling slopes in f32. Row-major `[80][256]`.
pub fn mel_banks() -> Vec<[f32; N_FFT / 2]> {
    let mel = |f: f64| 1127.0 * (1.0 + f / 700.0).ln();
    let (mel_lo, mel_hi) = (mel(LOW_FREQ), mel(HIGH_FREQ));
    let delta = ((mel_hi - mel_lo) / (NUM_MEL_BINS as f64 + 1.0)) as f32;
    let mel_lo = mel_lo as f32;
    let fft_mel: Vec<f32> = fft_bin_log_terms().iter().map(|&l| 1127.0f32 * l).collect();
    (0..NUM_MEL_BINS)
        .map(|b| {
            let bf = b as f32;
            let left = bf * delta + mel_lo;
            let centre = (bf + 1.0) * delta + mel_lo;
            let right = (bf + 2.0) * delta + mel_lo;
            let mut row = [0f32; N_FFT / 2];
            for (w, &m) in row.iter_mut().zip(&fft_mel) {
                let up = (m - left) / (centre - left);
                let down = (right - m) / (right - centre);
                *w = up.min(down).max(0.0);
            }
            row
        })
        .collect()
}

/// One mel filter: weights for FFT bins `first .. first + weights.len()` (the non-zero run).
#[derive(Clone, Debug)]
struct MelFilter {
    first: usize,
    weights: Vec<f64>,
}

/// A reusable fbank computer: FFT plan, window, mel filters and scratch buffers.
pub struct Fbank {
    fft: Arc<dyn RealToComplex<f64>>,
    window: Vec<f64>,
    filters: Vec<MelFilter>,
    frame: Vec<f64>,
    spectrum: Vec<Complex<f64>>,
    scratch: Vec<Complex<f64>>,
    power: Vec<f64>,
}

impl fmt::Debug for Fbank {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Fbank")
            .field("frame_length", &FRAME_LENGTH)
            .field("frame_shift", &FRAME_SHIFT)
            .field("n_fft", &N_FFT)
            .field("num_mel_bins", &self.filters.len())
            .finish_non_exhaustive()
    }
}

impl Default for Fbank {
    fn default() -> Self {
        Self::new()
    }
}

impl Fbank {
    /// Plan the FFT and build the window and mel filters.
    pub fn new() -> Self {
        let fft = RealFftPlanner::<f64>::new().plan_fft_forward(N_FFT);
        // torch.hann_window(400, periodic=False, f64).pow(0.85): cos(i·2π/399)·(-0.5) + 0.5.
        let a = 2.0 * std::f64::consts::PI / (FRAME_LENGTH - 1) as f64;
        let window = (0..FRAME_LENGTH)
            .map(|i| ((i as f64 * a).cos() * -0.5 + 0.5).powf(0.85))
            .collect();
        let filters = mel_banks()
            .iter()
            .map(|row| {
                let first = row.iter().position(|&w| w > 0.0).unwrap_or(0);
                let last = row.iter().rposition(|&w| w > 0.0).map_or(first, |l| l + 1);
                MelFilter {
                    first,
                    weights: row[first..last].iter().map(|&w| f64::from(w)).collect(),
                }
            })
            .collect();
        Self {
            frame: fft.make_input_vec(),
            spectrum: fft.make_output_vec(),
            scratch: fft.make_scratch_vec(),
            power: vec![0.0; N_FFT / 2],
            fft,
            window,
            filters,
        }
    }

    /// The fbank `[F, 80]` of 16 kHz mono audio in `[-1, 1]` (`F = 0` below 400 samples).
    pub fn compute(&mut self, samples_16k: &[f32]) -> Array2<f32> {
        let nf = num_frames(samples_16k.len());
        let mut out = Array2::<f32>::zeros((nf, NUM_MEL_BINS));
        for (f, mut row) in out.rows_mut().into_iter().enumerate() {
            let start = f * FRAME_SHIFT;
            self.frame(&samples_16k[start..start + FRAME_LENGTH]);
            for (o, filt) in row.iter_mut().zip(&self.filters) {
                let p = &self.power[filt.first..filt.first + filt.weights.len()];
                let e: f64 = filt.weights.iter().zip(p).map(|(w, p)| w * p).sum();
                *o = e.max(LOG_FLOOR).ln() as f32;
            }
        }
        out
    }

    /// Fill `self.power` with the power spectrum (bins 0..256) of one 400-sample frame.
    fn frame(&mut self, x: &[f32]) {
        let d = &mut self.frame[..FRAME_LENGTH];
        for (v, &s) in d.iter_mut().zip(x) {
            *v = f64::from(s) * super::WAVEFORM_SCALE;
        }
        let mean = d.iter().sum::<f64>() / FRAME_LENGTH as f64;
        for v in d.iter_mut() {
            *v -= mean;
        }
        for i in (1..FRAME_LENGTH).rev() {
            d[i] -= PREEMPHASIS * d[i - 1];
        }
        d[0] -= PREEMPHASIS * d[0];
        for (v, w) in d.iter_mut().zip(&self.window) {
            *v *= w;
        }
        self.frame[FRAME_LENGTH..].fill(0.0);
        // Lengths are fixed by construction (make_*_vec), so this cannot fail.
        let r = self
            .fft
            .process_with_scratch(&mut self.frame, &mut self.spectrum, &mut self.scratch);
        debug_assert!(r.is_ok());
        for (p, c) in self.power.iter_mut().zip(&self.spectrum) {
            *p = c.re * c.re + c.im * c.im;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_count() {
        assert_eq!(num_frames(0), 0);
        assert_eq!(num_frames(399), 0);
        assert_eq!(num_frames(400), 1);
        assert_eq!(num_frames(559), 1);
        assert_eq!(num_frames(560), 2);
        assert_eq!(num_frames(16000), 98);
    }

    #[test]
    fn log_terms_are_correctly_rounded() {
        let l = fft_bin_log_terms();
        for (i, &v) in l.iter().enumerate() {
            let x = 1.0f32 + (31.25f32 * i as f32) / 700.0f32;
            // the f32 nearest to ln(x): no other f32 is closer to the f64 value
            let exact = f64::from(x).ln();
            let up = f32::from_bits(v.to_bits() + 1);
            let err = (f64::from(v) - exact).abs();
            assert!(err <= (f64::from(up) - exact).abs(), "bin {i}");
            if v > 0.0 {
                let down = f32::from_bits(v.to_bits() - 1);
                assert!(err <= (f64::from(down) - exact).abs(), "bin {i}");
            }
        }
        assert_eq!(l[0], 0.0);
    }

    #[test]
    fn mel_filters_shape() {
        let m = mel_banks();
        assert_eq!(m.len(), 80);
        // Lowest filters hold one or two FFT bins (SPEC §1 low-bin sensitivity).
        let nz: Vec<usize> = m[0]
            .iter()
            .enumerate()
            .filter(|(_, w)| **w > 0.0)
            .map(|(i, _)| i)
            .collect();
        assert_eq!(nz, vec![1, 2]);
        for row in &m {
            assert!(row.iter().all(|w| (0.0..=1.0).contains(w)));
            assert!(row.iter().any(|w| *w > 0.0));
        }
    }

    #[test]
    fn silence_is_the_floor() {
        let f = Fbank::new().compute(&[0.0; 800]);
        assert_eq!(f.dim(), (3, 80));
        let floor = (f32::EPSILON as f64).ln() as f32;
        assert!(f.iter().all(|&v| v == floor));
    }

    #[test]
    fn dc_offset_is_removed() {
        // 16-bit-quantised samples, so that adding the offset is exact in f32.
        let mut fb = Fbank::new();
        let x: Vec<f32> = (0..1200)
            .map(|i| (((i as f32) * 0.3).sin() * 3000.0).round() / 32768.0)
            .collect();
        let y: Vec<f32> = x.iter().map(|v| v + 0.25).collect();
        let (a, b) = (fb.compute(&x), fb.compute(&y));
        for (p, q) in a.iter().zip(&b) {
            assert!((p - q).abs() < 1e-6, "{p} {q}");
        }
    }

    #[test]
    fn tone_peaks_in_its_band() {
        // 1 kHz tone: the mel filter whose centre is nearest 1 kHz dominates.
        let x: Vec<f32> = (0..1600)
            .map(|i| (2.0 * std::f32::consts::PI * 1000.0 * i as f32 / 16000.0).sin() * 0.5)
            .collect();
        let f = Fbank::new().compute(&x);
        let row = f.row(3);
        let best = row
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(b.1))
            .map(|(i, _)| i)
            .unwrap();
        let mel = |f: f64| 1127.0 * (1.0 + f / 700.0).ln();
        let d = (mel(8000.0) - mel(20.0)) / 81.0;
        let centre_bin = ((mel(1000.0) - mel(20.0)) / d - 1.0).round() as usize;
        assert!(best.abs_diff(centre_bin) <= 1, "{best} vs {centre_bin}");
    }
}
