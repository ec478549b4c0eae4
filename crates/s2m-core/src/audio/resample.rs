//! Band-limited resampling exactly as `torchaudio.functional.resample(x, from, to)` with its
//! defaults (`sinc_interp_hann`, `lowpass_filter_width = 6`, `rolloff = 0.99`; SPEC §1).
//!
//! With g = gcd(from, to), o = from/g, n = to/g, base = min(o, n)·0.99 and
//! width = ceil(6·o/base), output phase j (0..n) uses the kernel
//! `kernel[j][k] = sinc(πt)·cos²(πt/12)·base/o`, t = clamp(((k - width)/o - j/n)·base, -6, 6),
//! k = 0..2·width+o, and `y[m·n + j] = Σ_k xpad[m·o + k]·kernel[j][k]` where `xpad` is `x` with
//! `width` zeros on the left (and zeros past the end). The output keeps
//! `(len·n + o - 1) div o` samples (integer ceil; torchaudio's float32 ratio is off by one for
//! some lengths).
//!
//! Numerics: the kernel is built in **float32** in torchaudio's operation order (a float64
//! kernel differs by up to 1e-4); the sums accumulate in f32 tap by tap, like torchaudio's
//! `conv1d` (see `dot`). Polyphase: each phase stores only
//! its taps with |t| < 6 — the clamped taps equal sinc(6π)·cos²(π/2)·base/o, below 1e-15, and
//! are dropped — so the cost is about 12·max(o, n)/min(o, n) multiply-adds per output sample
//! (37 from 48 kHz) and the kernel stays small even for co-prime rates such as 44101 Hz.
//! Rates whose reduced kernel would exceed [`MAX_KERNEL_COEFFS`] coefficients (reduced `from`
//! above about 1.3 million, i.e. MHz-range rates co-prime with the target) are rejected.

use crate::error::{Error, Result};

/// torchaudio's default `lowpass_filter_width` (zero crossings on each side).
pub const LOWPASS_FILTER_WIDTH: u32 = 6;
/// torchaudio's default `rolloff` (cutoff as a fraction of the lower Nyquist).
pub const ROLLOFF: f64 = 0.99;
/// Largest kernel (all phases together, in coefficients) [`Resampler::new`] builds: 2^24
/// (64 MiB of f32).
pub const MAX_KERNEL_COEFFS: u64 = 1 << 24;

/// One output phase: taps `coeffs[offset..offset + len]` apply to input samples starting at
/// `m·o + first - width` for output `m·n + j`.
#[derive(Clone, Debug)]
struct Phase {
    first: i64,
    offset: usize,
    len: usize,
}

/// A resampler from one integer rate to another; build once, apply to many signals.
#[derive(Clone, Debug)]
pub struct Resampler {
    from: u32,
    to: u32,
    /// Reduced input step per block of outputs (from / gcd).
    o: u64,
    /// Reduced outputs per block (to / gcd).
    n: u64,
    width: i64,
    phases: Vec<Phase>,
    coeffs: Vec<f32>,
}

fn gcd(mut a: u64, mut b: u64) -> u64 {
    while b != 0 {
        (a, b) = (b, a % b);
    }
    a
}

impl Resampler {
    /// Build the polyphase kernel for `from` Hz → `to` Hz.
    pub fn new(from: u32, to: u32) -> Result<Self> {
        if from == 0 || to == 0 {
            return Err(Error::InvalidArgument(format!(
                "resample: sample rates must be positive, got {from} Hz -> {to} Hz"
            )));
        }
        let g = gcd(u64::from(from), u64::from(to));
        let (o, n) = (u64::from(from) / g, u64::from(to) / g);
        if o == n {
            return Ok(Self {
                from,
                to,
                o,
                n,
                width: 0,
                phases: Vec::new(),
                coeffs: Vec::new(),
            });
        }
        let w = f64::from(LOWPASS_FILTER_WIDTH);
        // torchaudio: base_freq = min(o, n) * rolloff; width = ceil(W * o / base_freq), in f64.
        let base = o.min(n) as f64 * ROLLOFF;
        let width = ((f64::from(LOWPASS_FILTER_WIDTH) * o as f64) / base).ceil() as i64;
        let ktotal = 2 * width + o as i64;
        // Non-clamped taps per phase: |k - width - o·j/n| < W·o/base, plus slack.
        let span = (w * o as f64 / base).ceil() as i64;
        let est = n.saturating_mul(2 * span as u64 + 5);
        if est > MAX_KERNEL_COEFFS {
            return Err(Error::AudioContent(format!(
                "cannot resample {from} Hz to {to} Hz: the rates reduce to {o}:{n} and the polyphase kernel would need about {est} coefficients (limit {MAX_KERNEL_COEFFS}); convert the audio to a common rate (e.g. 48000 or 16000 Hz) first"
            )));
        }
        // float32 constants as torch sees them (Python floats cast to the tensor's dtype).
        let (of, nf, basef) = (o as f32, n as f32, base as f32);
        let scale = (base / o as f64) as f32;
        let wf = LOWPASS_FILTER_WIDTH as f32;
        let pi = std::f32::consts::PI;
        let mut phases = Vec::with_capacity(n as usize);
        let mut coeffs = Vec::with_capacity(est as usize);
        for j in 0..n as i64 {
            // Centre of phase j in k: width + o·j/n.
            let centre = width as f64 + o as f64 * j as f64 / n as f64;
            let lo = ((centre - span as f64).floor() as i64 - 2).max(0);
            let hi = ((centre + span as f64).ceil() as i64 + 2).min(ktotal - 1);
            let offset = coeffs.len();
            let mut first = None;
            for k in lo..=hi {
                // torchaudio order: idx = (k - width)/o; t = (-j)/n + idx; t *= base; clamp.
                let idx = (k - width) as f32 / of;
                let t = ((-(j as f32)) / nf + idx) * basef;
                let t = t.clamp(-wf, wf);
                if t.abs() >= wf {
                    if first.is_some() {
                        break;
                    }
                    continue;
                }
                // window = cos(t·π/W/2)²; t *= π; sinc = sin(t)/t (1 at 0); k = sinc·(window·scale).
                let c = (t * pi / wf / 2.0).cos();
                let window = c * c;
                let tp = t * pi;
                let sinc = if tp == 0.0 { 1.0 } else { tp.sin() / tp };
                first.get_or_insert(k);
                coeffs.push(sinc * (window * scale));
            }
            let first = first.unwrap_or(lo);
            phases.push(Phase {
                first,
                offset,
                len: coeffs.len() - offset,
            });
        }
        Ok(Self {
            from,
            to,
            o,
            n,
            width,
            phases,
            coeffs,
        })
    }

    /// Input rate in Hz.
    pub fn from_rate(&self) -> u32 {
        self.from
    }

    /// Output rate in Hz.
    pub fn to_rate(&self) -> u32 {
        self.to
    }

    /// Output length for `len` input samples: `(len·n + o - 1) div o` with the reduced ratio.
    pub fn output_len(&self, len: usize) -> usize {
        ((len as u128 * self.n as u128).div_ceil(self.o as u128)) as usize
    }

    /// Total stored kernel coefficients (all phases).
    pub fn kernel_len(&self) -> usize {
        self.coeffs.len()
    }

    /// torchaudio's kernel half-width (`width`; 0 when the rates are equal).
    pub fn width(&self) -> usize {
        self.width as usize
    }

    /// Output phase `j` (0 ≤ j < n of the reduced ratio o:n) as torchaudio's dense kernel row,
    /// `2·width + o` taps: the stored (non-clamped) taps in place, zeros elsewhere (torchaudio's
    /// clamped taps are ~1e-22 there). `None` for an unknown phase or equal rates.
    pub fn dense_phase(&self, j: usize) -> Option<Vec<f32>> {
        let ph = self.phases.get(j)?;
        let mut row = vec![0f32; 2 * self.width as usize + self.o as usize];
        let first = usize::try_from(ph.first).ok()?;
        row.get_mut(first..first + ph.len)?
            .copy_from_slice(&self.coeffs[ph.offset..ph.offset + ph.len]);
        Some(row)
    }

    /// Resample `x` (a copy when the rates are equal).
    pub fn process(&self, x: &[f32]) -> Vec<f32> {
        if self.o == self.n {
            return x.to_vec();
        }
        let out_len = self.output_len(x.len());
        let mut y = Vec::with_capacity(out_len);
        let xlen = x.len() as i64;
        let (o, n) = (self.o as i64, self.n as usize);
        'blocks: for m in 0.. {
            for ph in &self.phases {
                if y.len() == out_len {
                    break 'blocks;
                }
                let c = &self.coeffs[ph.offset..ph.offset + ph.len];
                let start = m * o + ph.first - self.width;
                let acc = if start >= 0 && start + ph.len as i64 <= xlen {
                    dot(&x[start as usize..start as usize + ph.len], c)
                } else {
                    // Edges: zero padding on both sides.
                    let lo = (-start).clamp(0, ph.len as i64) as usize;
                    let hi = (xlen - start).clamp(0, ph.len as i64) as usize;
                    if lo < hi {
                        let s = (start + lo as i64) as usize;
                        dot(&x[s..s + (hi - lo)], &c[lo..hi])
                    } else {
                        0.0
                    }
                };
                y.push(acc);
            }
            debug_assert_eq!(y.len() % n, 0);
        }
        y
    }
}

/// Σ a·b accumulated in f32, one tap after another in kernel order (no FMA). Against the
/// torchaudio fixtures this matches best: max abs 1.2e-7 (8 kHz bit-exact), versus 2.4e-7 with
/// an f64 accumulator and 1.2e-7 (never exact) with fused multiply-adds.
fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut s = 0f32;
    for (x, y) in a.iter().zip(b) {
        s += x * y;
    }
    s
}

/// Most samples [`resample`] produces: 2^28 (1 GiB of f32, about 4.7 h at 16 kHz). A long
/// clip at a very low rate (1 Hz → 16 kHz multiplies the length by 16000) is refused before
/// the output is allocated.
pub const MAX_OUTPUT_SAMPLES: usize = 1 << 28;

/// Resample `x` from `from` Hz to `to` Hz (see the module docs; a copy when equal). Errors when
/// the output would exceed [`MAX_OUTPUT_SAMPLES`].
pub fn resample(x: &[f32], from: u32, to: u32) -> Result<Vec<f32>> {
    if from == to && from != 0 {
        return Ok(x.to_vec());
    }
    let r = Resampler::new(from, to)?;
    let out_len = r.output_len(x.len());
    if out_len > MAX_OUTPUT_SAMPLES {
        return Err(Error::AudioContent(format!(
            "audio too long: {} samples at {from} Hz resample to {out_len} samples at {to} Hz (limit {MAX_OUTPUT_SAMPLES})",
            x.len()
        )));
    }
    Ok(r.process(x))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Direct evaluation of the SPEC formula — every one of the 2·width+o taps of every
    /// phase, clamped ones included, f64 trigonometry and sums — on the float32 `t` grid
    /// (the f32 grid is part of the contract). The oracle for the polyphase fast path.
    fn oracle(x: &[f32], from: u32, to: u32) -> Vec<f64> {
        let g = gcd(from as u64, to as u64);
        let (o, n) = ((from as u64 / g) as i64, (to as u64 / g) as i64);
        let base = o.min(n) as f64 * 0.99;
        let width = (6.0 * o as f64 / base).ceil() as i64;
        let out_len = ((x.len() as i64 * n) + o - 1) / o;
        (0..out_len)
            .map(|y| {
                let (m, j) = (y / n, y % n);
                (0..2 * width + o)
                    .map(|k| {
                        let t32 = ((-(j as f32)) / n as f32 + (k - width) as f32 / o as f32) * base as f32;
                        let t = f64::from(t32.clamp(-6.0, 6.0));
                        let w = (t * std::f64::consts::PI / 12.0).cos().powi(2);
                        let tp = t * std::f64::consts::PI;
                        let s = if tp == 0.0 { 1.0 } else { tp.sin() / tp };
                        let i = m * o + k - width;
                        let xv = if i >= 0 && i < x.len() as i64 {
                            x[i as usize] as f64
                        } else {
                            0.0
                        };
                        xv * s * w * base / o as f64
                    })
                    .sum()
            })
            .collect()
    }

    fn signal(len: usize) -> Vec<f32> {
        (0..len)
            .map(|i| ((i as f64 * 0.05).sin() * 0.6 + (i as f64 * 0.31).cos() * 0.3) as f32)
            .collect()
    }

    #[test]
    fn matches_direct_formula() {
        for (from, to, len) in [
            (48000, 16000, 500),
            (22050, 16000, 441),
            (8000, 16000, 301),
            (44100, 16000, 997),
            (16001, 16000, 50),
        ] {
            let x = signal(len);
            let y = resample(&x, from, to).unwrap();
            let r = oracle(&x, from, to);
            assert_eq!(y.len(), r.len(), "{from}->{to}");
            let worst = y.iter().zip(&r).map(|(a, b)| (*a as f64 - b).abs()).fold(0.0, f64::max);
            // Same f32 t grid; the rest differs only by f32 trigonometry and rounding and the
            // dropped clamped taps: max abs <= 1e-6.
            assert!(worst <= 1e-6, "{from}->{to}: max abs {worst}");
        }
    }

    #[test]
    fn lengths_are_integer_ceil() {
        let r = Resampler::new(44100, 16000).unwrap();
        for len in [0usize, 1, 2, 440, 441, 442, 44100, 123457] {
            assert_eq!(r.output_len(len), (len * 160).div_ceil(441));
            assert_eq!(r.process(&vec![0.0; len]).len(), r.output_len(len));
        }
        assert_eq!(resample(&[1.0, 2.0], 16000, 16000).unwrap(), vec![1.0, 2.0]);
        assert_eq!(resample(&[1.0, 2.0, 3.0], 8000, 16000).unwrap().len(), 6);
    }

    #[test]
    fn coprime_rates_stay_small() {
        let r = Resampler::new(44101, 16000).unwrap();
        // ~16000 phases × ~34 taps instead of 16000 × 44135.
        assert!(r.kernel_len() < 16000 * 40, "{}", r.kernel_len());
        let x = signal(44101 / 10);
        assert_eq!(r.process(&x).len(), 1600);
        let e = Resampler::new(3_999_999, 16000).unwrap_err().to_string();
        assert!(e.contains("coefficients"), "{e}");
        assert!(Resampler::new(0, 16000).is_err());
    }

    #[test]
    fn dc_is_preserved_in_the_interior() {
        let x = vec![0.5f32; 4800];
        let y = resample(&x, 48000, 16000).unwrap();
        for v in &y[100..1500] {
            assert!((v - 0.5).abs() < 2e-3, "{v}");
        }
    }
}
