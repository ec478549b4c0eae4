//! The handful of tensor ops the two models use, as plain ndarray code.
//!
//! These are the specification for every backend: the GPU kernels are tested
//! against them op by op (NMSE). Layouts follow PyTorch: a Linear weight is
//! `[out, in]`, activations are row-major `[rows, features]`.
//!
//! Beside them, the fast CPU path: the same maths with a blocked SIMD GEMM and fused
//! elementwise passes over row-major slices. The denoiser's and the encoder's fast forwards
//! (`mdm::Workspace`, `ecapa_tdnn::EcapaWorkspace`) are built from these; each is tested against
//! its reference op here. One job per file, every item re-exported here (`ops::X`):
//! - `gemm.rs` — the fast CPU path's GEMM, [`gemm()`] (the crate's one `unsafe` call);
//! - `simd.rs` — the fitted [`erf_f32`] / [`gelu_f32`] / [`exp_f32`] and the fused elementwise
//!   passes vectorised through `pulp`'s run-time dispatch, each tested against its reference op;
//! - `layers.rs` — the layer structs ([`Linear`], [`LayerNorm`], [`Conv1d`]), loaded by
//!   state-dict key.

use ndarray::{Array1, Array2, ArrayView1, ArrayView2, ArrayView3, ArrayViewMut2, Axis, Zip};

mod gemm;
mod layers;
mod simd;

pub use self::gemm::{Accum, gemm};
pub use layers::{Conv1d, LayerNorm, Linear};
pub use simd::{
    add_bias_rows, add_feature_bias, erf_f32, exp_f32, feature_bias_gelu, feature_bias_layer_norm,
    feature_bias_relu_layer_norm, gelu_f32, mean_std_f64, scaled_softmax_columns, softmax_weighted_mean_std,
    tanh_inplace,
};

/// `y = x · wᵀ + b` for `x [m, in]`, `w [out, in]` (PyTorch `nn.Linear`).
pub fn linear(x: ArrayView2<f32>, w: ArrayView2<f32>, b: Option<ArrayView1<f32>>) -> Array2<f32> {
    let mut y = x.dot(&w.t());
    if let Some(b) = b {
        y += &b;
    }
    y
}

/// LayerNorm over the last axis, in place: `(x - mean) / sqrt(var + eps) · γ + β`
/// with the population variance (PyTorch `nn.LayerNorm`). Statistics in f64.
pub fn layer_norm_inplace(mut x: ArrayViewMut2<f32>, gamma: ArrayView1<f32>, beta: ArrayView1<f32>, eps: f64) {
    for mut row in x.axis_iter_mut(Axis(0)) {
        let n = row.len() as f64;
        let mean = row.iter().map(|&v| v as f64).sum::<f64>() / n;
        let var = row.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / n;
        let inv = 1.0 / (var + eps).sqrt();
        Zip::from(&mut row).and(&gamma).and(&beta).for_each(|v, &g, &b| {
            *v = ((*v as f64 - mean) * inv) as f32 * g + b;
        });
    }
}

/// LayerNorm returning a new array (see [`layer_norm_inplace`]).
pub fn layer_norm(x: ArrayView2<f32>, gamma: ArrayView1<f32>, beta: ArrayView1<f32>, eps: f64) -> Array2<f32> {
    let mut y = x.to_owned();
    layer_norm_inplace(y.view_mut(), gamma, beta, eps);
    y
}

/// Exact (erf) GELU, `x/2 · (1 + erf(x/√2))` — PyTorch's `gelu` default, not the tanh form.
pub fn gelu(x: f32) -> f32 {
    let x64 = x as f64;
    (0.5 * x64 * (1.0 + libm::erf(x64 * std::f64::consts::FRAC_1_SQRT_2))) as f32
}

/// SiLU, `x · sigmoid(x)`.
pub fn silu(x: f32) -> f32 {
    x / (1.0 + (-x).exp())
}

/// Logistic sigmoid.
pub fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// Numerically stable softmax of each row, in place.
pub fn softmax_rows_inplace(mut x: ArrayViewMut2<f32>) {
    for mut row in x.axis_iter_mut(Axis(0)) {
        let max = row.fold(f32::NEG_INFINITY, |m, &v| m.max(v));
        row.mapv_inplace(|v| (v - max).exp());
        let sum: f32 = row.sum();
        row.mapv_inplace(|v| v / sum);
    }
}

/// Whether banded self-attention (`attn_window` = `window` > 0, the denoiser config) cuts query
/// token `q` off from key token `k` of one sequence: both are motion frames (token 0 is the
/// condition token, which sees and is seen by every frame) more than `window` frames apart.
/// `window` 0 cuts nothing (full attention, as MDM).
#[inline]
pub fn band_cut(window: usize, q: usize, k: usize) -> bool {
    window > 0 && q > 0 && k > 0 && q.abs_diff(k) > window
}

/// Multi-head scaled dot-product attention for one sequence, masked by [`band_cut`] with
/// `window` (0: no mask). `q, k, v`: `[len, heads·head_dim]`, heads are contiguous
/// `head_dim`-wide column slices (PyTorch `nn.MultiheadAttention`); returns
/// `[len, heads·head_dim]` (before the output projection). A cut score is −∞ before the
/// softmax (PyTorch's boolean `src_mask`), so its weight is exactly 0.
pub fn attention(
    q: ArrayView2<f32>,
    k: ArrayView2<f32>,
    v: ArrayView2<f32>,
    heads: usize,
    window: usize,
) -> Array2<f32> {
    let (len, width) = q.dim();
    assert_eq!(
        width % heads,
        0,
        "attention: width {width} not divisible by {heads} heads"
    );
    let hd = width / heads;
    let scale = 1.0 / (hd as f32).sqrt();
    let mut out = Array2::<f32>::zeros((len, width));
    for h in 0..heads {
        let cols = ndarray::s![.., h * hd..(h + 1) * hd];
        let mut scores = q.slice(cols).dot(&k.slice(cols).t());
        scores.indexed_iter_mut().for_each(|((i, j), s)| {
            *s = if band_cut(window, i, j) {
                f32::NEG_INFINITY
            } else {
                *s * scale
            };
        });
        softmax_rows_inplace(scores.view_mut());
        out.slice_mut(cols).assign(&scores.dot(&v.slice(cols)));
    }
    out
}

/// `value` into the [`band_cut`] entries of `s [keys, queries]` (row-major, `queries` columns:
/// query tokens `q0..q0 + queries` of one sequence) — the fast path's mask, −∞ before
/// [`scaled_softmax_columns`] and 0 after it (its clamped exp leaves ~1e-38 there).
pub fn band_fill_columns(s: &mut [f32], queries: usize, q0: usize, window: usize, value: f32) {
    if window == 0 || queries == 0 {
        return;
    }
    // Key row k > 0 is cut from the query tokens q > 0 with q < k - window or q > k + window,
    // i.e. columns j = q - q0 in first..low and high..queries.
    let first = usize::from(q0 == 0); // query token 0 (the condition token) is never cut
    for (k, row) in s.chunks_exact_mut(queries).enumerate().skip(1) {
        let low = k.saturating_sub(window).saturating_sub(q0).min(queries);
        if low > first {
            row[first..low].fill(value);
        }
        let high = (k + window + 1).saturating_sub(q0).clamp(first, queries);
        row[high..].fill(value);
    }
}

/// Sinusoidal positional encoding rows `0..len` for width `d` (MDM's `PositionalEncoding`):
/// `div[i] = f32(exp(f32(2i) · f32(-ln(10000)/d)))`, `pe[p, 2i] = sin(f32(p·div[i]))`,
/// `pe[p, 2i+1] = cos(f32(p·div[i]))` — interleaved, each step rounded to f32 as PyTorch does.
pub fn positional_encoding(len: usize, d: usize) -> Array2<f32> {
    let c = (-(10000f64.ln()) / d as f64) as f32;
    let div: Array1<f32> = (0..d / 2).map(|i| ((2 * i) as f32 * c).exp()).collect();
    let mut pe = Array2::<f32>::zeros((len, d));
    for p in 0..len {
        for i in 0..d / 2 {
            let a = p as f32 * div[i];
            pe[[p, 2 * i]] = a.sin();
            pe[[p, 2 * i + 1]] = a.cos();
        }
    }
    pe
}

/// 1-D convolution over time (PyTorch `nn.Conv1d`, stride 1, groups 1), frame-major:
/// `x [T, in]`, `w [out, in, k]` (PyTorch layout), zero padding of `padding` frames on both
/// sides, `dilation` between taps. Returns `[T + 2·padding - dilation·(k-1), out]`:
///
/// `y[t, o] = b[o] + Σ_{c, j} w[o, c, j] · x[t + j·dilation - padding, c]` (x = 0 outside `0..T`).
///
/// Computed as im2col + one matmul: row t of the column matrix holds the k taps
/// `x[t + j·d - p, :]` side by side, against the weight re-laid out as `[out, k·in]`.
pub fn conv1d(
    x: ArrayView2<f32>,
    w: ArrayView3<f32>,
    b: Option<ArrayView1<f32>>,
    dilation: usize,
    padding: usize,
) -> Array2<f32> {
    let (t_in, c_in) = x.dim();
    let (c_out, w_in, k) = w.dim();
    assert_eq!(
        w_in, c_in,
        "conv1d: weight expects {w_in} input channels, input has {c_in}"
    );
    let t_out = (t_in + 2 * padding).saturating_sub(dilation * (k.max(1) - 1));
    let mut y = if k == 1 && padding == 0 {
        x.dot(&w.index_axis(Axis(2), 0).t())
    } else {
        // wm[o, j·in + c] = w[o, c, j]
        let wm = Array2::from_shape_fn((c_out, k * c_in), |(o, jc)| w[[o, jc % c_in, jc / c_in]]);
        let mut cols = Array2::<f32>::zeros((t_out, k * c_in));
        for (t, mut row) in cols.axis_iter_mut(Axis(0)).enumerate() {
            for j in 0..k {
                let src = (t + j * dilation) as isize - padding as isize;
                if src >= 0 && (src as usize) < t_in {
                    row.slice_mut(ndarray::s![j * c_in..(j + 1) * c_in])
                        .assign(&x.row(src as usize));
                }
            }
        }
        cols.dot(&wm.t())
    };
    if let Some(b) = b {
        y += &b;
    }
    y
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::array;

    #[test]
    fn linear_matches_hand() {
        let x = array![[1.0f32, 2.0]];
        let w = array![[1.0f32, 0.0], [0.0, 1.0], [1.0, 1.0]];
        let b = array![0.5f32, 0.0, -1.0];
        assert_eq!(linear(x.view(), w.view(), Some(b.view())), array![[1.5f32, 2.0, 2.0]]);
    }

    #[test]
    fn gelu_known_values() {
        // gelu(1) = 0.5 (1 + erf(1/√2)) = 0.8413447460685429
        assert!((gelu(1.0) - 0.841_344_7).abs() < 1e-7);
        assert_eq!(gelu(0.0), 0.0);
    }

    #[test]
    fn softmax_sums_to_one() {
        let mut x = array![[1.0f32, 2.0, 3.0], [1000.0, 1000.0, 1000.0]];
        softmax_rows_inplace(x.view_mut());
        for row in x.rows() {
            assert!((row.sum() - 1.0).abs() < 1e-6);
        }
    }

    #[test]
    fn layer_norm_is_normalised() {
        let x = array![[1.0f32, 2.0, 3.0, 4.0]];
        let y = layer_norm(x.view(), Array1::ones(4).view(), Array1::zeros(4).view(), 1e-5);
        assert!(y.sum().abs() < 1e-5);
    }

    #[test]
    fn band_fill_columns_cuts_exactly_band_cut() {
        // Query chunks starting at 0 (with the condition token) and past it, keys on both sides.
        for &(keys, queries, q0, window) in &[
            (1, 1, 0, 1),
            (20, 20, 0, 3),
            (40, 7, 0, 2),
            (40, 7, 9, 2),
            (600, 88, 512, 8),
            (30, 30, 0, 40),
        ] {
            let mut s = vec![1.0f32; keys * queries];
            band_fill_columns(&mut s, queries, q0, window, -5.0);
            for k in 0..keys {
                for j in 0..queries {
                    let cut = band_cut(window, q0 + j, k);
                    assert_eq!(
                        s[k * queries + j] == -5.0,
                        cut,
                        "key {k}, query {}, window {window}",
                        q0 + j
                    );
                }
            }
        }
    }

    fn lcg(seed: u32) -> impl FnMut() -> f32 {
        let mut s = seed;
        move || {
            s = s.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            (s >> 8) as f32 / (1u32 << 24) as f32 - 0.5
        }
    }

    pub(super) fn rand2(rows: usize, cols: usize, seed: u32) -> Array2<f32> {
        let mut r = lcg(seed);
        Array2::from_shape_fn((rows, cols), |_| r())
    }
}

#[cfg(test)]
mod conv_tests {
    use super::*;
    use ndarray::Array3;

    /// The definition, loop by loop: the oracle for the im2col version.
    fn conv1d_direct(x: &Array2<f32>, w: &Array3<f32>, b: &Array1<f32>, d: usize, p: usize) -> Array2<f32> {
        let (t_in, c_in) = x.dim();
        let (c_out, _, k) = w.dim();
        let t_out = t_in + 2 * p - d * (k - 1);
        let mut y = Array2::<f32>::zeros((t_out, c_out));
        for t in 0..t_out {
            for o in 0..c_out {
                let mut acc = b[o] as f64;
                for j in 0..k {
                    let s = (t + j * d) as isize - p as isize;
                    if s >= 0 && (s as usize) < t_in {
                        for c in 0..c_in {
                            acc += (w[[o, c, j]] * x[[s as usize, c]]) as f64;
                        }
                    }
                }
                y[[t, o]] = acc as f32;
            }
        }
        y
    }

    #[test]
    fn conv1d_matches_direct_definition() {
        let mut s = 1u32;
        let mut r = || {
            s = s.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            (s >> 8) as f32 / (1u32 << 24) as f32 - 0.5
        };
        for &(t, ci, co, k, d) in &[
            (7, 3, 4, 5, 1),
            (9, 2, 3, 3, 3),
            (1, 4, 2, 3, 2),
            (5, 3, 2, 1, 1),
            (2, 2, 2, 5, 4),
        ] {
            let x = Array2::from_shape_fn((t, ci), |_| r());
            let w = Array3::from_shape_fn((co, ci, k), |_| r());
            let b = Array1::from_shape_fn(co, |_| r());
            let p = d * (k - 1) / 2;
            let got = conv1d(x.view(), w.view(), Some(b.view()), d, p);
            let want = conv1d_direct(&x, &w, &b, d, p);
            assert_eq!(got.dim(), (t, co));
            // abs 1e-6: f32 accumulation of <= 20 products of magnitude <= 0.25
            crate::testing::assert_close(
                "conv1d",
                got.as_slice().expect("std"),
                want.as_slice().expect("std"),
                &[t, co],
                crate::testing::Tolerance::abs(1e-6),
            );
        }
    }
}
