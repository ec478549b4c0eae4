//! Layers: plain structs of PyTorch-layout weights, loaded by state-dict key (`weight`, `bias`).

use ndarray::{Array1, Array2, Array3, ArrayView2, ArrayViewMut2};

use super::{conv1d, layer_norm_inplace, linear};
use crate::error::Result;
use crate::weights::Weights;

/// Mirrors `torch.nn.Linear`: `weight [out, in]`, `bias [out]` (keys `weight`, `bias`).
#[derive(Clone, Debug)]
pub struct Linear {
    /// `[out, in]`, row-major (PyTorch layout).
    pub weight: Array2<f32>,
    /// `[out]`.
    pub bias: Array1<f32>,
}

impl Linear {
    /// Load `{prefix}.weight [out, in]` and `{prefix}.bias [out]`.
    pub fn load(w: &Weights, in_dim: usize, out_dim: usize) -> Result<Self> {
        Ok(Self {
            weight: w.get2("weight", [out_dim, in_dim])?,
            bias: w.get1("bias", out_dim)?,
        })
    }
    /// `x [m, in] → [m, out]`.
    pub fn forward(&self, x: ArrayView2<f32>) -> Array2<f32> {
        linear(x, self.weight.view(), Some(self.bias.view()))
    }
    /// Number of parameters.
    pub fn n_params(&self) -> usize {
        self.weight.len() + self.bias.len()
    }
}

/// Mirrors `torch.nn.LayerNorm(dim, eps)` over the last axis: `weight [dim]` (γ), `bias [dim]` (β).
#[derive(Clone, Debug)]
pub struct LayerNorm {
    /// γ, `[dim]`.
    pub weight: Array1<f32>,
    /// β, `[dim]`.
    pub bias: Array1<f32>,
    /// Added to the population variance.
    pub eps: f64,
}

impl LayerNorm {
    /// Load `{prefix}.weight [dim]` and `{prefix}.bias [dim]`.
    pub fn load(w: &Weights, dim: usize, eps: f64) -> Result<Self> {
        Ok(Self {
            weight: w.get1("weight", dim)?,
            bias: w.get1("bias", dim)?,
            eps,
        })
    }
    /// Normalise each row of `x [m, dim]` in place.
    pub fn forward_inplace(&self, x: ArrayViewMut2<f32>) {
        layer_norm_inplace(x, self.weight.view(), self.bias.view(), self.eps);
    }
    /// Number of parameters.
    pub fn n_params(&self) -> usize {
        self.weight.len() + self.bias.len()
    }
}

/// Mirrors `torch.nn.Conv1d(in, out, k, dilation, padding)` (stride 1, groups 1):
/// `weight [out, in, k]`, `bias [out]`; applied frame-major with [`conv1d`].
#[derive(Clone, Debug)]
pub struct Conv1d {
    /// `[out, in, k]` (PyTorch layout).
    pub weight: Array3<f32>,
    /// `[out]`.
    pub bias: Array1<f32>,
    /// Spacing between taps.
    pub dilation: usize,
    /// Zero frames added on each side.
    pub padding: usize,
}

impl Conv1d {
    /// Load `{prefix}.weight [out, in, k]`, `{prefix}.bias [out]`.
    pub fn load(w: &Weights, in_ch: usize, out_ch: usize, k: usize, dilation: usize, padding: usize) -> Result<Self> {
        Ok(Self {
            weight: w.get3("weight", [out_ch, in_ch, k])?,
            bias: w.get1("bias", out_ch)?,
            dilation,
            padding,
        })
    }
    /// `x [T, in] → [T', out]` (see [`conv1d`]).
    pub fn forward(&self, x: ArrayView2<f32>) -> Array2<f32> {
        conv1d(
            x,
            self.weight.view(),
            Some(self.bias.view()),
            self.dilation,
            self.padding,
        )
    }
    /// Number of parameters.
    pub fn n_params(&self) -> usize {
        self.weight.len() + self.bias.len()
    }
}
