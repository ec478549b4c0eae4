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
        self.output_len_u64(len as u64) as usize
    }

    fn output_len_u64(&self, len: u64) -> u64 {
        ((u128::from(len) * u128::from(self.n)).div_ceil(u128::from(self.o))) as u64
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
        'blocks: for m in 0.. {
            for j in 0..self.phases.len() {
                if y.len() == out_len {
                    break 'blocks;
                }
                y.push(self.output(m, j, x, 0, xlen));
            }
            debug_assert_eq!(y.len() % self.n as usize, 0);
        }
        y
    }

    /// Output `m·n + j`, from `x` holding the input samples `origin .. origin + x.len()` of a
    /// signal `xlen` samples long (zeros outside `0..xlen`). The window of taps that fall inside
    /// `0..xlen` must lie inside what `x` holds. The one place an output is computed, so that
    /// [`process`](Self::process) and [`StreamingResampler`] agree bit for bit.
    fn output(&self, m: i64, j: usize, x: &[f32], origin: i64, xlen: i64) -> f32 {
        let ph = &self.phases[j];
        let c = &self.coeffs[ph.offset..ph.offset + ph.len];
        let start = m * self.o as i64 + ph.first - self.width;
        if start >= 0 && start + ph.len as i64 <= xlen {
            let s = (start - origin) as usize;
            dot(&x[s..s + ph.len], c)
        } else {
            // Edges: zero padding on both sides.
            let lo = (-start).clamp(0, ph.len as i64) as usize;
            let hi = (xlen - start).clamp(0, ph.len as i64) as usize;
            if lo < hi {
                let s = (start + lo as i64 - origin) as usize;
                dot(&x[s..s + (hi - lo)], &c[lo..hi])
            } else {
                0.0
            }
        }
    }

    /// A [`StreamingResampler`] over this kernel.
    pub fn into_streaming(self) -> StreamingResampler {
        StreamingResampler::from_resampler(self)
    }
}

/// [`Resampler`] fed in chunks: the concatenation of everything [`push`](Self::push) and
/// [`finish`](Self::finish) append is bit-identical to [`Resampler::process`] (and so to
/// [`resample`]) on the whole signal, however it is chunked (chunks of one sample and empty
/// chunks included).
///
/// Memory: the input history it keeps is bounded by the kernel (`2·width + o` samples of the
/// reduced ratio o:n, 149 for 44.1 kHz → 16 kHz) plus the current chunk and a compaction slack
/// of [`STREAM_SLACK`] samples, independent of the signal's length. An output is emitted as soon
/// as every input sample its window covers has arrived; `finish` emits the tail (whose windows
/// reach past the end, into the zero padding) and resets the stream for the next signal.
#[derive(Clone, Debug)]
pub struct StreamingResampler {
    r: Resampler,
    /// Input samples `buf_start .. buf_start + buf.len()`.
    buf: Vec<f32>,
    buf_start: u64,
    /// Input samples pushed so far.
    total_in: u64,
    /// Index of the next output sample.
    next_out: u64,
    /// min over phases of `first - width`: an output of block m reads no input before
    /// `m·o + min_first`.
    min_first: i64,
}

/// Dead input samples a [`StreamingResampler`] lets accumulate at the front of its buffer
/// before it moves the live ones down (so that pushing one sample at a time stays O(1)).
pub const STREAM_SLACK: usize = 4096;

impl StreamingResampler {
    /// A streaming resampler from `from` Hz to `to` Hz (errors as [`Resampler::new`]'s).
    pub fn new(from: u32, to: u32) -> Result<Self> {
        Ok(Self::from_resampler(Resampler::new(from, to)?))
    }

    fn from_resampler(r: Resampler) -> Self {
        let min_first = r.phases.iter().map(|p| p.first - r.width).min().unwrap_or(0);
        Self {
            r,
            buf: Vec::new(),
            buf_start: 0,
            total_in: 0,
            next_out: 0,
            min_first,
        }
    }

    /// The kernel this stream applies.
    pub fn resampler(&self) -> &Resampler {
        &self.r
    }

    /// Input samples pushed since the start (or the last [`finish`](Self::finish)).
    pub fn input_len(&self) -> u64 {
        self.total_in
    }

    /// Output samples appended since the start (or the last `finish`).
    pub fn output_len(&self) -> u64 {
        self.next_out
    }

    /// Input samples currently held (history plus not yet consumed input): the memory bound.
    pub fn buffered(&self) -> usize {
        self.buf.len()
    }

    /// Feed the next `input` samples; appends to `out` every output whose window is now
    /// complete.
    pub fn push(&mut self, input: &[f32], out: &mut Vec<f32>) {
        if self.r.o == self.r.n {
            out.extend_from_slice(input);
            self.total_in += input.len() as u64;
            self.next_out = self.total_in;
            return;
        }
        self.buf.extend_from_slice(input);
        self.total_in += input.len() as u64;
        let (o, n) = (self.r.o as i64, self.r.n);
        // Outputs that exist for the input so far (the final length can only be larger).
        let known = self.r.output_len_u64(self.total_in);
        let total = self.total_in as i64;
        while self.next_out < known {
            let (m, j) = ((self.next_out / n) as i64, (self.next_out % n) as usize);
            let ph = &self.r.phases[j];
            if m * o + ph.first - self.r.width + ph.len as i64 > total {
                break;
            }
            // The window is complete, so no tap reaches past `total`: the result is the one
            // `process` computes with the final length.
            out.push(self.r.output(m, j, &self.buf, self.buf_start as i64, total));
            self.next_out += 1;
        }
        self.compact();
    }

    /// Drop the input no future output reads (once the dead prefix exceeds [`STREAM_SLACK`]).
    fn compact(&mut self) {
        let m = (self.next_out / self.r.n) as i64;
        let keep_from = (m * self.r.o as i64 + self.min_first).max(0) as u64;
        let dead = keep_from.saturating_sub(self.buf_start).min(self.buf.len() as u64) as usize;
        if dead > STREAM_SLACK || (dead > 0 && dead == self.buf.len()) {
            self.buf.drain(..dead);
            self.buf_start += dead as u64;
        }
    }

    /// End of the signal: appends the remaining outputs (`Resampler::output_len(input_len)` in
    /// all) and resets the stream, ready for another signal.
    pub fn finish(&mut self, out: &mut Vec<f32>) {
        if self.r.o != self.r.n {
            let total = self.total_in as i64;
            let out_len = self.r.output_len_u64(self.total_in);
            let n = self.r.n;
            while self.next_out < out_len {
                let (m, j) = ((self.next_out / n) as i64, (self.next_out % n) as usize);
                out.push(self.r.output(m, j, &self.buf, self.buf_start as i64, total));
                self.next_out += 1;
            }
        }
        self.buf.clear();
        self.buf_start = 0;
        self.total_in = 0;
        self.next_out = 0;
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

    /// SplitMix64: chunk sizes and signals from a fixed seed.
    fn splitmix(state: &mut u64) -> u64 {
        *state = state.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = *state;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    /// `a == b` bit for bit, or a message naming the first differing index.
    fn first_difference(a: &[f32], b: &[f32]) -> Option<String> {
        if let Some(i) = a.iter().zip(b).position(|(x, y)| x.to_bits() != y.to_bits()) {
            return Some(format!("first difference at output {i}: {} vs {}", a[i], b[i]));
        }
        (a.len() != b.len()).then(|| format!("lengths differ: {} vs {}", a.len(), b.len()))
    }

    #[test]
    fn streaming_is_bit_identical_for_any_chunking() {
        let mut state = 0x5eed_0fc4_u64;
        for from in [44100u32, 48000, 22050, 8000, 96000, 11025, 16000] {
            let mut st = StreamingResampler::new(from, 16000).unwrap();
            let mut peak = 0usize;
            for len in [0usize, 1, 2, 7, 150, 441, 1000, 4801, 12_345] {
                // White noise with the odd exact zero and full-scale value.
                let x: Vec<f32> = (0..len)
                    .map(|_| match splitmix(&mut state) % 64 {
                        0 => 0.0,
                        1 => -1.0,
                        r => (r as f32 / 32.0 - 1.0) * 0.9,
                    })
                    .collect();
                let whole = resample(&x, from, 16000).unwrap();
                // Chunkings: all-at-once, one sample at a time, and random sizes 0..=max with
                // empty chunks mixed in.
                for chunking in 0..5 {
                    let mut out = Vec::new();
                    let mut i = 0;
                    while i < len {
                        let c = match chunking {
                            0 => len,
                            1 => 1,
                            2 => (splitmix(&mut state) % 4) as usize,
                            3 => (splitmix(&mut state) % 200) as usize,
                            _ => (splitmix(&mut state) % 9000) as usize,
                        }
                        .min(len - i);
                        st.push(&x[i..i + c], &mut out);
                        peak = peak.max(st.buffered());
                        i += c;
                        if splitmix(&mut state).is_multiple_of(8) {
                            st.push(&[], &mut out);
                        }
                    }
                    st.finish(&mut out);
                    if let Some(d) = first_difference(&out, &whole) {
                        panic!("{from} Hz, {len} samples, chunking {chunking}: {d}");
                    }
                    assert_eq!(st.input_len(), 0, "finish resets");
                }
            }
            // History bound: the kernel span plus the largest chunk (8999) plus the slack.
            let r = Resampler::new(from, 16000).unwrap();
            let bound = 2 * r.width() + from as usize / gcd(from.into(), 16000) as usize + 9000 + STREAM_SLACK;
            assert!(peak <= bound, "{from} Hz: buffered {peak} > {bound}");
        }
    }

    #[test]
    fn streaming_memory_stays_bounded() {
        // 10 s of 44.1 kHz in 64-sample chunks: the buffer never holds more than the kernel
        // span + the chunk + the slack.
        let mut st = StreamingResampler::new(44100, 16000).unwrap();
        let chunk = signal(64);
        let mut out = Vec::new();
        let mut peak = 0;
        for _ in 0..(441_000 / 64) {
            st.push(&chunk, &mut out);
            peak = peak.max(st.buffered());
            out.clear();
        }
        let bound = 2 * st.resampler().width() + 441 + 64 + STREAM_SLACK;
        assert!(peak <= bound, "buffered {peak} > {bound}");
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
