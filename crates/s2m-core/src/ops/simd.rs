//! The fast CPU path's elementwise pieces: the fitted [`erf_f32`] / [`gelu_f32`] / [`exp_f32`]
//! and the fused passes, vectorised through `pulp`'s run-time dispatch.
//!
//! SIMD without `target-cpu=native`: the elementwise loops run inside `pulp::Arch::dispatch`,
//! which detects AVX-512 / AVX2+FMA at run time and compiles the (inlined) loop body for it;
//! the GEMM ([`gemm()`](super::gemm())) dispatches the same way. Results do not depend on which
//! ISA ran (every `mul_add` is fused on all of them; the software fallback is exact too).

use ndarray::ArrayViewMut2;

// erf in f32: two weighted-minimax polynomials (Lawson's algorithm against mpmath,
// `crates/s2m-core/tools/fit_erf_f32.py`), evaluated with FMAs:
//   |x| <= ERF_SPLIT:            erf(x) = x + x·P(x²)              (P degree 5, abs error fit)
//   ERF_SPLIT < |x| <= ERF_ONE:  erfc(|x|) = exp(|x|·Q(|x|) - |x|)  (Q degree 7, relative fit)
//   |x| > ERF_ONE:               erf(x) = ±1 (erfc < 3e-8 there)
// Max abs error vs libm's f64 erf, measured over every f32 in [0, 6] (the example
// `cpu_kernels erf`): 8.6e-8; the tests check <= 1e-7 on a dense grid.
const ERF_SPLIT: f32 = 0.921875;
const ERF_ONE: f32 = 3.925;
const ERF_P: [f32; 6] = [
    0.128_379_06,
    -0.376_123_07,
    0.112_806_216,
    -0.026_734_976,
    0.004_956_392_6,
    -0.000_583_493_2,
];
const ERF_Q: [f32; 8] = [
    -0.128_893_35,
    -0.634_185_4,
    -0.107_795_954,
    0.025_089_037,
    -0.004_279_346,
    0.000_492_035_76,
    -3.338_215e-5,
    9.844_119e-7,
];

#[inline(always)]
fn horner<const N: usize>(c: &[f32; N], x: f32) -> f32 {
    let mut r = c[N - 1];
    for &ci in c[..N - 1].iter().rev() {
        r = r.mul_add(x, ci);
    }
    r
}

/// `erfc(a)` for `a >= 0` in the tail form (meaningful for `a > ERF_SPLIT`; 0 beyond `ERF_ONE`).
#[inline(always)]
fn erfc_tail(a: f32) -> f32 {
    let t = a.min(ERF_ONE);
    let e = exp_f32(horner(&ERF_Q, t).mul_add(t, -t));
    if a > ERF_ONE { 0.0 } else { e }
}

/// `exp(x)` in f32 for the fast path: `2^n · p(r)`, `n = round(x·log2 e)`, `r = x - n·ln 2`
/// (Cody–Waite, two constants), `p` the degree-7 Taylor polynomial (truncation < 6e-9 relative
/// on |r| <= ln2/2). Relative error ≤ 2·`f32::EPSILON` for x in [-87, 88] (tested); inputs are
/// clamped there (below: ≈1.6e-38 instead of a subnormal or 0). Branch-free, so loops over it
/// vectorise.
#[inline(always)]
pub fn exp_f32(x: f32) -> f32 {
    const LN2_HI: f32 = 0.693_145_75; // 0x3f317200: ln 2 rounded to 17 bits, so n·LN2_HI is exact
    const LN2_LO: f32 = 1.428_606_8e-6; // ln 2 - LN2_HI
    const P: [f32; 8] = [
        1.0,
        1.0,
        0.5,
        1.0 / 6.0,
        1.0 / 24.0,
        1.0 / 120.0,
        1.0 / 720.0,
        1.0 / 5040.0,
    ];
    // 1.5·2^23: adding it rounds to an integer n (ties to even) that sits in the low mantissa
    // bits, so 2^n is built with integer ops (a float-to-int cast would not vectorise: Rust's
    // `as` saturates, which LLVM lowers lane by lane).
    const MAGIC: f32 = 12_582_912.0;
    let x = x.clamp(-87.0, 88.0);
    let t = x.mul_add(std::f32::consts::LOG2_E, MAGIC);
    let n = t - MAGIC;
    let r = n.mul_add(-LN2_LO, n.mul_add(-LN2_HI, x));
    // bits(t) = bits(MAGIC) + n, n in [-126, 127]: the biased exponent n + 127 of 2^n
    let scale = f32::from_bits(t.to_bits().wrapping_sub(MAGIC.to_bits() - 127) << 23);
    horner(&P, r) * scale
}

/// Exact-erf GELU in f32 for the fast path, `x/2 · (1 + erf(x/√2))` with the [`erf_f32`]
/// polynomials; for x < 0 the factor `1 + erf(u)` is formed as `erfc(|u|)` directly (no
/// cancellation). Vs [`gelu`]: abs error ≤ 1.25e-7·max(1, |x|) (about one ulp of the result),
/// relative error ≤ 5e-6 for x > -5 (tested; 1.19e-7 and 3.3e-6 measured).
///
/// [`gelu`]: super::gelu
#[inline(always)]
pub fn gelu_f32(x: f32) -> f32 {
    let u = x * std::f32::consts::FRAC_1_SQRT_2;
    let a = u.abs();
    let central = 1.0 + horner(&ERF_P, u * u).mul_add(u, u);
    let e = erfc_tail(a);
    let tail = if u < 0.0 { e } else { 2.0 - e };
    0.5 * x * if a <= ERF_SPLIT { central } else { tail }
}

/// erf in f32, branch-free (see the constants above): max abs error 8.6e-8 vs libm's f64 erf
/// (every f32 in [0, 6]; ±1 beyond, exactly odd), NaN for NaN.
#[inline(always)]
pub fn erf_f32(x: f32) -> f32 {
    let a = x.abs();
    let central = horner(&ERF_P, x * x).mul_add(x, x);
    let tail = (1.0 - erfc_tail(a)).copysign(x);
    let r = if a <= ERF_SPLIT { central } else { tail };
    if x.is_nan() { x } else { r }
}

// The fused passes work on FEATURE-MAJOR activations `[features, tokens]` (the transpose of
// the reference layout), the layout the fast forward keeps: there every product is
// `Yᵀ = W · Xᵀ` with W the PyTorch `[out, in]` weight as stored, and the GEMM reads both operands
// along their contiguous axis (no transposing pack of the weights on every call; measured
// 1.2–1.4× the GFLOP/s of `Y = X · Wᵀ` on token-major X at these shapes).
//
// The loops are `WithSimd::with_simd` bodies (`#[inline(always)]`, as are the scalar functions
// they call), so `pulp` compiles them inside its `#[target_feature]` entry points and LLVM
// vectorises them (across tokens) for the detected ISA. A closure passed to `dispatch` is not
// reliably inlined there: measured, it stayed scalar, with library `fmaf` calls.

/// `x[f, j] += bias[f]` for feature-major `x [features, tokens]`.
pub fn add_feature_bias(x: ArrayViewMut2<f32>, bias: &[f32]) {
    with_unit_column_stride(x, |x| pulp::Arch::new().dispatch(FeatureMap { x, bias, gelu: false }));
}

/// `h[f, j] = gelu(h[f, j] + bias[f])` ([`gelu_f32`]) for feature-major `h [features, tokens]`:
/// Linear bias + exact GELU in one pass.
pub fn feature_bias_gelu(h: ArrayViewMut2<f32>, bias: &[f32]) {
    with_unit_column_stride(h, |x| pulp::Arch::new().dispatch(FeatureMap { x, bias, gelu: true }));
}

/// Bias + residual + LayerNorm over the features of each token, fused, for feature-major
/// `x [d, tokens]` already holding the residual plus a GEMM product accumulated into it:
/// `x[:, j] = LayerNorm(x[:, j] + bias)` with γ, β — population variance, statistics and the
/// normalisation in f64 as [`layer_norm_inplace`] (the variance as `E(x²) − mean²`, in one pass).
/// `stats` is scratch of at least 2·tokens values.
///
/// [`layer_norm_inplace`]: super::layer_norm_inplace
pub fn feature_bias_layer_norm(
    x: ArrayViewMut2<f32>,
    bias: &[f32],
    gamma: &[f32],
    beta: &[f32],
    eps: f64,
    stats: &mut [f64],
) {
    feature_layer_norm(x, bias, gamma, beta, eps, stats, false);
}

/// Bias + ReLU + LayerNorm over the features of each token, fused (the ECAPA `TDNNBlock`
/// epilogue: `conv` → ReLU → `norm`), for feature-major `x [d, tokens]` holding a GEMM product:
/// `x[:, j] = LayerNorm(max(x[:, j] + bias, 0))` with γ, β; statistics as
/// [`feature_bias_layer_norm`]. `stats` is scratch of at least 2·tokens values.
pub fn feature_bias_relu_layer_norm(
    x: ArrayViewMut2<f32>,
    bias: &[f32],
    gamma: &[f32],
    beta: &[f32],
    eps: f64,
    stats: &mut [f64],
) {
    feature_layer_norm(x, bias, gamma, beta, eps, stats, true);
}

/// The pass behind [`feature_bias_layer_norm`] (`relu` false) and
/// [`feature_bias_relu_layer_norm`] (`relu` true).
fn feature_layer_norm(
    x: ArrayViewMut2<f32>,
    bias: &[f32],
    gamma: &[f32],
    beta: &[f32],
    eps: f64,
    stats: &mut [f64],
    relu: bool,
) {
    with_unit_column_stride(x, |x| {
        pulp::Arch::new().dispatch(FeatureLayerNorm {
            x,
            bias,
            gamma,
            beta,
            eps,
            stats,
            relu,
        })
    });
}

/// Population mean and `sqrt(max(var, eps))` of `x` with uniform weights `1/n` — the
/// statistics of ECAPA's `_compute_statistics` without attention — in f64 (the variance in a
/// second pass around the mean, as the reference), summed in 8 interleaved partial sums so the
/// loop vectorises. Empty `x` gives `(0, sqrt(eps))`.
pub fn mean_std_f64(x: &[f32], eps: f64) -> (f64, f64) {
    pulp::Arch::new().dispatch(MeanStd { x, w: None, eps })
}

/// Softmax of `logits` in place ([`exp_f32`], f64 sum), then the statistics of `x` weighted by
/// it: `m = Σ a·x`, `std = sqrt(max(Σ a·(x - m)², eps))` in f64 — one channel of ECAPA's
/// attentive statistics pooling (`F.softmax(attn, dim=2)` then `_compute_statistics`).
/// `logits` and `x` have the same length (≥ 1).
pub fn softmax_weighted_mean_std(logits: &mut [f32], x: &[f32], eps: f64) -> (f64, f64) {
    pulp::Arch::new().dispatch(SoftmaxInPlace { s: logits });
    pulp::Arch::new().dispatch(MeanStd {
        x,
        w: Some(logits),
        eps,
    })
}

/// `x = tanh(x)` elementwise (`f32::tanh`), for the attention TDNN of ECAPA's pooling.
pub fn tanh_inplace(x: ArrayViewMut2<f32>) {
    let mut x = x;
    x.mapv_inplace(f32::tanh);
}

struct MeanStd<'a> {
    x: &'a [f32],
    w: Option<&'a [f32]>,
    eps: f64,
}

impl pulp::WithSimd for MeanStd<'_> {
    type Output = (f64, f64);
    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _: S) -> (f64, f64) {
        const L: usize = 8;
        let x = self.x;
        let n = x.len();
        let uniform = 1.0 / n.max(1) as f64;
        let mut acc = [0f64; L];
        let mut sum = 0f64;
        match self.w {
            None => {
                let (xc, xr) = x.split_at(n - n % L);
                for c in xc.chunks_exact(L) {
                    for (a, &v) in acc.iter_mut().zip(c) {
                        *a += uniform * v as f64;
                    }
                }
                for &v in xr {
                    sum += uniform * v as f64;
                }
            }
            Some(w) => {
                let w = &w[..n];
                let (xc, xr) = x.split_at(n - n % L);
                let (wc, wr) = w.split_at(n - n % L);
                for (c, d) in xc.chunks_exact(L).zip(wc.chunks_exact(L)) {
                    for ((a, &v), &u) in acc.iter_mut().zip(c).zip(d) {
                        *a += u as f64 * v as f64;
                    }
                }
                for (&v, &u) in xr.iter().zip(wr) {
                    sum += u as f64 * v as f64;
                }
            }
        }
        let mean = acc.iter().sum::<f64>() + sum;
        let mut acc = [0f64; L];
        let mut sum = 0f64;
        match self.w {
            None => {
                let (xc, xr) = x.split_at(n - n % L);
                for c in xc.chunks_exact(L) {
                    for (a, &v) in acc.iter_mut().zip(c) {
                        let d = v as f64 - mean;
                        *a += uniform * d * d;
                    }
                }
                for &v in xr {
                    let d = v as f64 - mean;
                    sum += uniform * d * d;
                }
            }
            Some(w) => {
                let w = &w[..n];
                let (xc, xr) = x.split_at(n - n % L);
                let (wc, wr) = w.split_at(n - n % L);
                for (c, e) in xc.chunks_exact(L).zip(wc.chunks_exact(L)) {
                    for ((a, &v), &u) in acc.iter_mut().zip(c).zip(e) {
                        let d = v as f64 - mean;
                        *a += u as f64 * d * d;
                    }
                }
                for (&v, &u) in xr.iter().zip(wr) {
                    let d = v as f64 - mean;
                    sum += u as f64 * d * d;
                }
            }
        }
        let var = acc.iter().sum::<f64>() + sum;
        (mean, var.max(self.eps).sqrt())
    }
}

struct SoftmaxInPlace<'a> {
    s: &'a mut [f32],
}

impl pulp::WithSimd for SoftmaxInPlace<'_> {
    type Output = ();
    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _: S) {
        const L: usize = 8;
        let s = self.s;
        let mut mx = [f32::NEG_INFINITY; L];
        let n = s.len();
        let (sc, sr) = s.split_at(n - n % L);
        for c in sc.chunks_exact(L) {
            for (m, &v) in mx.iter_mut().zip(c) {
                *m = m.max(v);
            }
        }
        let max = sr
            .iter()
            .fold(mx.iter().fold(f32::NEG_INFINITY, |a, &b| a.max(b)), |a, &b| a.max(b));
        let mut acc = [0f64; L];
        let mut sum = 0f64;
        let (sc, sr) = s.split_at_mut(n - n % L);
        for c in sc.chunks_exact_mut(L) {
            for (a, v) in acc.iter_mut().zip(c) {
                *v = exp_f32(*v - max);
                *a += *v as f64;
            }
        }
        for v in sr {
            *v = exp_f32(*v - max);
            sum += *v as f64;
        }
        let inv = (1.0 / (acc.iter().sum::<f64>() + sum)) as f32;
        for v in s.iter_mut() {
            *v *= inv;
        }
    }
}

/// Run `f` on `x` with contiguous rows: `x` itself (what the fast forward always passes), else a
/// standard-layout copy written back.
fn with_unit_column_stride(mut x: ArrayViewMut2<f32>, f: impl FnOnce(ArrayViewMut2<f32>)) {
    if x.ncols() <= 1 || x.strides()[1] == 1 {
        f(x);
    } else {
        let mut tmp = x.to_owned();
        f(tmp.view_mut());
        x.assign(&tmp);
    }
}

/// Scale + softmax over the keys, fused, for attention scores laid out `[keys, queries]`
/// (row-major in `s`, `queries` wide): each column becomes `softmax(scale · column)` (scale > 0),
/// with [`exp_f32`] and f64 sums. `max` (f32) and `sum` (f64) are scratch of ≥ `queries` values.
pub fn scaled_softmax_columns(s: &mut [f32], queries: usize, scale: f32, max: &mut [f32], sum: &mut [f64]) {
    pulp::Arch::new().dispatch(SoftmaxColumns {
        s,
        queries,
        scale,
        max,
        sum,
    });
}

/// `x[r, j] += bias[j]` for row-major (token-major) `x [rows, bias.len()]`.
pub fn add_bias_rows(x: &mut [f32], bias: &[f32]) {
    if bias.is_empty() {
        return;
    }
    for row in x.chunks_exact_mut(bias.len()) {
        for (v, &b) in row.iter_mut().zip(bias) {
            *v += b;
        }
    }
}

struct FeatureMap<'a> {
    x: ArrayViewMut2<'a, f32>,
    bias: &'a [f32],
    gelu: bool,
}

impl pulp::WithSimd for FeatureMap<'_> {
    type Output = ();
    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _: S) {
        // Plain loops, no closures: a closure body is a function of its own that LLVM need
        // not inline into the `#[target_feature]` caller.
        let mut x = self.x;
        for (mut row, &b) in x.rows_mut().into_iter().zip(self.bias) {
            let Some(r) = row.as_slice_mut() else { continue }; // rows are contiguous (above)
            if self.gelu {
                for v in r {
                    *v = gelu_f32(*v + b);
                }
            } else {
                for v in r {
                    *v += b;
                }
            }
        }
    }
}

struct FeatureLayerNorm<'a> {
    x: ArrayViewMut2<'a, f32>,
    bias: &'a [f32],
    gamma: &'a [f32],
    beta: &'a [f32],
    eps: f64,
    stats: &'a mut [f64],
    /// ReLU after the bias (the ECAPA TDNN epilogue).
    relu: bool,
}

impl pulp::WithSimd for FeatureLayerNorm<'_> {
    type Output = ();
    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _: S) {
        let mut x = self.x;
        let (d, n) = x.dim();
        if d == 0 || self.stats.len() < 2 * n {
            return;
        }
        let (mean, var) = self.stats.split_at_mut(n);
        let var = &mut var[..n];
        mean.fill(0.0);
        var.fill(0.0);
        // pass 1: x += bias; Σ x and Σ x² per token, in f64 (E[x²] - mean² loses nothing that
        // matters there: f32 inputs, d terms; the reference's two passes agree to ~1e-16)
        for (mut row, &b) in x.rows_mut().into_iter().zip(self.bias) {
            let Some(r) = row.as_slice_mut() else { continue }; // rows are contiguous (above)
            for ((v, m), q) in r.iter_mut().zip(mean.iter_mut()).zip(var.iter_mut()) {
                *v += b;
                if self.relu {
                    *v = v.max(0.0);
                }
                let w = *v as f64;
                *m += w;
                *q += w * w;
            }
        }
        let inv_d = 1.0 / d as f64;
        for (m, q) in mean.iter_mut().zip(var.iter_mut()) {
            *m *= inv_d;
            let var = (*q * inv_d - *m * *m).max(0.0);
            *q = 1.0 / (var + self.eps).sqrt();
        }
        // pass 2: (x - mean) · inv · γ + β
        for ((mut row, &g), &be) in x.rows_mut().into_iter().zip(self.gamma).zip(self.beta) {
            let Some(r) = row.as_slice_mut() else { continue };
            for ((v, &m), &inv) in r.iter_mut().zip(mean.iter()).zip(var.iter()) {
                *v = ((*v as f64 - m) * inv) as f32 * g + be;
            }
        }
    }
}

struct SoftmaxColumns<'a> {
    s: &'a mut [f32],
    queries: usize,
    scale: f32,
    max: &'a mut [f32],
    sum: &'a mut [f64],
}

impl pulp::WithSimd for SoftmaxColumns<'_> {
    type Output = ();
    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _: S) {
        let q = self.queries;
        if q == 0 || self.max.len() < q || self.sum.len() < q {
            return;
        }
        let (max, sum, scale) = (&mut self.max[..q], &mut self.sum[..q], self.scale);
        max.fill(f32::NEG_INFINITY);
        sum.fill(0.0);
        for row in self.s.chunks_exact(q) {
            for (m, &v) in max.iter_mut().zip(row) {
                *m = m.max(v);
            }
        }
        for row in self.s.chunks_exact_mut(q) {
            for ((v, &m), t) in row.iter_mut().zip(max.iter()).zip(sum.iter_mut()) {
                *v = exp_f32((*v - m) * scale);
                *t += *v as f64;
            }
        }
        for (m, &t) in max.iter_mut().zip(sum.iter()) {
            *m = (1.0 / t) as f32;
        }
        for row in self.s.chunks_exact_mut(q) {
            for (v, &inv) in row.iter_mut().zip(max.iter()) {
                *v *= inv;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ops::tests::rand2;
    use crate::ops::{gelu, layer_norm, layer_norm_inplace, softmax_rows_inplace};
    use crate::testing::{Rng, Tolerance, assert_close};
    use ndarray::s;

    /// A dense grid over [lo, hi] plus the points where the erf pieces meet.
    fn grid(lo: f32, hi: f32, n: usize) -> Vec<f32> {
        let mut xs: Vec<f32> = (0..=n).map(|i| lo + (hi - lo) * i as f32 / n as f32).collect();
        for c in [0.0, ERF_SPLIT, ERF_ONE, 1e-30, 1e-6, 0.5, 1.0, 2.0, 3.0, 6.0, 30.0] {
            for v in [c, -c, f32::from_bits(c.to_bits() + 1), -f32::from_bits(c.to_bits() + 1)] {
                if v.is_finite() {
                    xs.push(v);
                }
            }
        }
        xs
    }

    #[test]
    fn erf_f32_within_1e7_of_libm() {
        // The stated bound: max abs error <= 1e-7 vs libm's f64 erf (8.6e-8 measured on every
        // f32 in [0, 6] by the `cpu_kernels erf` example; erf is odd, and ±1 beyond).
        let mut worst = (0f64, 0f32);
        for x in grid(-8.0, 8.0, 1_600_000) {
            let e = (erf_f32(x) as f64 - libm::erf(x as f64)).abs();
            if e > worst.0 {
                worst = (e, x);
            }
        }
        assert!(worst.0 <= 1e-7, "erf_f32: abs error {:.3e} at x = {}", worst.0, worst.1);
        assert_eq!(erf_f32(0.0), 0.0);
        assert_eq!(erf_f32(100.0), 1.0);
        assert_eq!(erf_f32(-100.0), -1.0);
        assert!(erf_f32(f32::NAN).is_nan());
    }

    #[test]
    fn gelu_f32_matches_reference() {
        // abs error <= 1.25e-7·max(1, |x|) (about one f32 ulp of the result; 1.19e-7 measured);
        // relative error <= 5e-6 for x > -5, where 1 + erf is formed as erfc (3.3e-6 measured).
        for x in grid(-20.0, 20.0, 1_000_000) {
            let (got, want) = (gelu_f32(x) as f64, gelu(x) as f64);
            let e = (got - want).abs();
            assert!(
                e <= 1.25e-7 * (x.abs() as f64).max(1.0),
                "gelu_f32({x}) = {got}, want {want}"
            );
            if x > -5.0 && want != 0.0 {
                assert!(
                    e / want.abs() <= 5e-6,
                    "gelu_f32({x}): rel error {:.3e}",
                    e / want.abs()
                );
            }
        }
        assert_eq!(gelu_f32(0.0), 0.0);
        assert_eq!(gelu_f32(1e4), 1e4);
        assert_eq!(gelu_f32(-1e4), 0.0);
    }

    #[test]
    fn exp_f32_within_2ulp() {
        for x in grid(-87.0, 88.0, 1_000_000) {
            if !(-87.0..=88.0).contains(&x) {
                continue;
            }
            let want = (x as f64).exp();
            let rel = (exp_f32(x) as f64 - want).abs() / want;
            assert!(rel <= 2.0 * f32::EPSILON as f64, "exp_f32({x}): rel error {rel:.3e}");
        }
        assert!(exp_f32(-1000.0) < 2e-38 && exp_f32(-1000.0) > 0.0);
    }

    #[test]
    fn fused_passes_match_reference_ops() {
        // feature-major [d, tokens]: the reference ops see the transpose
        let (d, tokens) = (37, 19);
        let xt = rand2(d, tokens, 6);
        let bias = rand2(1, d, 7).row(0).to_owned();
        let gamma = rand2(1, d, 8).row(0).mapv(|v| v + 1.0);
        let beta = rand2(1, d, 9).row(0).to_owned();
        let x_plus_b = &xt.t() + &bias; // [tokens, d]
        let b = bias.as_slice().unwrap();
        // bias + GELU
        let mut got = xt.clone();
        feature_bias_gelu(got.view_mut(), b);
        let want = x_plus_b.mapv(gelu);
        let got_t = got.t().as_standard_layout().into_owned();
        assert_close(
            "feature_bias_gelu",
            got_t.as_slice().unwrap(),
            want.as_standard_layout().as_slice().unwrap(),
            &[tokens, d],
            Tolerance::abs(1e-7),
        );
        // bias + LayerNorm (also on a column slice: rows not starting at the buffer's start)
        let mut stats = vec![0f64; 2 * tokens];
        let mut got = xt.clone();
        feature_bias_layer_norm(
            got.view_mut(),
            b,
            gamma.as_slice().unwrap(),
            beta.as_slice().unwrap(),
            1e-5,
            &mut stats,
        );
        let want = layer_norm(x_plus_b.view(), gamma.view(), beta.view(), 1e-5);
        let got_t = got.t().as_standard_layout().into_owned();
        // abs 1e-6: the same formula, sums in another order
        assert_close(
            "feature_bias_layer_norm",
            got_t.as_slice().unwrap(),
            want.as_standard_layout().as_slice().unwrap(),
            &[tokens, d],
            Tolerance::abs(1e-6),
        );
        let mut part = xt.clone();
        feature_bias_layer_norm(
            part.slice_mut(s![.., 5..]),
            b,
            gamma.as_slice().unwrap(),
            beta.as_slice().unwrap(),
            1e-5,
            &mut stats,
        );
        assert_eq!(part.slice(s![.., 5..]), got.slice(s![.., 5..]));
        assert_eq!(part.slice(s![.., ..5]), xt.slice(s![.., ..5]));
        // a non-contiguous view goes through a copy, same result
        let mut tr = xt.t().to_owned(); // [tokens, d]; its transpose has column stride d
        feature_bias_layer_norm(
            tr.view_mut().reversed_axes(),
            b,
            gamma.as_slice().unwrap(),
            beta.as_slice().unwrap(),
            1e-5,
            &mut stats,
        );
        assert_eq!(tr.t(), got);
        // bias add
        let mut got = xt.clone();
        add_feature_bias(got.view_mut(), b);
        assert_eq!(got.t(), x_plus_b);
        // scale + softmax over keys, scores [keys, queries]
        for (keys, queries) in [(3, 1), (16, 5), (37, 16), (301, 40)] {
            let st = rand2(keys, queries, 10).mapv(|v| 40.0 * v);
            let mut got = st.clone();
            let (mut mx, mut sum) = (vec![0f32; queries], vec![0f64; queries]);
            scaled_softmax_columns(got.as_slice_mut().unwrap(), queries, 0.125, &mut mx, &mut sum);
            let mut want = st.t().mapv(|v| v * 0.125); // [queries, keys]
            softmax_rows_inplace(want.view_mut());
            let got_t = got.t().as_standard_layout().into_owned();
            assert_close(
                "scaled_softmax_columns",
                got_t.as_slice().unwrap(),
                want.as_standard_layout().as_slice().unwrap(),
                &[queries, keys],
                Tolerance::abs(1e-7),
            );
        }
    }

    #[test]
    fn feature_bias_relu_layer_norm_matches_reference_ops() {
        let mut r = Rng::new(21);
        let (d, n) = (24, 37);
        let x = r.a2(d, n, 1.0);
        let (bias, gamma, beta) = (r.a1(d, 0.5), r.a1(d, 0.2).mapv(|v| 1.0 + v), r.a1(d, 0.1));
        // reference: token-major, + bias, ReLU, LayerNorm per token
        let mut want = x.t().as_standard_layout().into_owned() + &bias;
        want.mapv_inplace(|v| v.max(0.0));
        layer_norm_inplace(want.view_mut(), gamma.view(), beta.view(), 1e-12);
        let mut got = x.clone();
        let mut stats = vec![0f64; 2 * n];
        feature_bias_relu_layer_norm(
            got.view_mut(),
            bias.as_slice().unwrap(),
            gamma.as_slice().unwrap(),
            beta.as_slice().unwrap(),
            1e-12,
            &mut stats,
        );
        let got_t = got.t().as_standard_layout().into_owned();
        // one-pass f64 statistics vs two-pass: ~1e-15 relative, then one f32 rounding
        assert_close(
            "bias+relu+layernorm",
            got_t.as_slice().unwrap(),
            want.as_slice().unwrap(),
            &[n, d],
            Tolerance::abs(1e-6),
        );
    }

    #[test]
    fn mean_std_and_softmax_stats_match_direct_f64() {
        let mut r = Rng::new(22);
        for n in [1usize, 7, 8, 9, 123] {
            let x: Vec<f32> = (0..n).map(|_| r.normal()).collect();
            let logits: Vec<f32> = (0..n).map(|_| 3.0 * r.normal()).collect();
            // uniform weights 1/n
            let m: f64 = x.iter().map(|&v| v as f64 / n as f64).sum();
            let v: f64 = x.iter().map(|&v| (v as f64 - m).powi(2) / n as f64).sum();
            let (gm, gs) = mean_std_f64(&x, 1e-12);
            assert!(
                (gm - m).abs() < 1e-12 && (gs - v.max(1e-12).sqrt()).abs() < 1e-12,
                "n {n}"
            );
            // softmax weights (reference op), then weighted statistics
            let mut a = ndarray::Array2::from_shape_vec((1, n), logits.clone()).unwrap();
            softmax_rows_inplace(a.view_mut());
            let m: f64 = a.iter().zip(&x).map(|(&w, &v)| w as f64 * v as f64).sum();
            let v: f64 = a.iter().zip(&x).map(|(&w, &v)| w as f64 * (v as f64 - m).powi(2)).sum();
            let mut l = logits.clone();
            let (gm, gs) = softmax_weighted_mean_std(&mut l, &x, 1e-12);
            let got_a = ndarray::Array1::from(l);
            // exp_f32 (≤ 2 ulp) and an f64 sum vs f32 `exp` and an f32 sum: a few ulp per weight
            assert_close(
                "softmax",
                got_a.as_slice().unwrap(),
                a.as_slice().unwrap(),
                &[n],
                Tolerance::abs(1e-6),
            );
            assert!(
                (gm - m).abs() < 1e-5 && (gs - v.max(1e-12).sqrt()).abs() < 1e-5,
                "n {n}: {gm} {m} {gs} {v}"
            );
        }
    }
}
