//! The handful of tensor ops the two models use, as plain ndarray code.
//!
//! These are the specification for every backend: the GPU kernels are tested
//! against them op by op (NMSE). Layouts follow PyTorch: a Linear weight is
//! `[out, in]`, activations are row-major `[rows, features]`.

use ndarray::{Array1, Array2, ArrayView1, ArrayView2, ArrayViewMut2, Axis, Zip};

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

/// Multi-head scaled dot-product attention without a mask, for one sequence.
/// `q, k, v`: `[len, heads·head_dim]`, heads are contiguous `head_dim`-wide column
/// slices (PyTorch `nn.MultiheadAttention`); returns `[len, heads·head_dim]`
/// (before the output projection).
pub fn attention(q: ArrayView2<f32>, k: ArrayView2<f32>, v: ArrayView2<f32>, heads: usize) -> Array2<f32> {
    let (len, width) = q.dim();
    assert_eq!(width % heads, 0, "attention: width {width} not divisible by {heads} heads");
    let hd = width / heads;
    let scale = 1.0 / (hd as f32).sqrt();
    let mut out = Array2::<f32>::zeros((len, width));
    for h in 0..heads {
        let cols = ndarray::s![.., h * hd..(h + 1) * hd];
        let mut scores = q.slice(cols).dot(&k.slice(cols).t());
        scores.mapv_inplace(|s| s * scale);
        softmax_rows_inplace(scores.view_mut());
        out.slice_mut(cols).assign(&scores.dot(&v.slice(cols)));
    }
    out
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
        assert!((gelu(1.0) - 0.841_344_75).abs() < 1e-7);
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
}
