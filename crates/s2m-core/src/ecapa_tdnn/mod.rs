//! The expressivity ("prosody") encoder: SeamlessExpressive's ECAPA-TDNN (SPEC §2).
//!
//! Mirrors `seamless_communication/models/pretssel/ecapa_tdnn.py` module by module; struct fields
//! are the state-dict segments, so `blocks.1.res2net_block.blocks.0.conv.weight` is read by
//! `EcapaTdnn::load` → `SeRes2NetBlock::load(w.pp("blocks").pp(1))` → … → `Conv1d::load`.
//!
//! Two paths share those structs. [`EcapaTdnn::forward_reference`] is the readable ndarray code
//! (each module's `forward`; conv1d through `ops::conv1d`'s im2col + ndarray matmul): the oracle.
//! Its activations are frame-major `[F, C]` (PyTorch runs `[1, C, F]`), so a "LayerNorm over
//! channels per frame" is a plain row LayerNorm. [`EcapaTdnn::forward`] /
//! [`EcapaTdnn::forward_with`] is the fast path (`fast.rs`): feature-major
//! `[C, F]` activations, every Conv1d one `ops::gemm` per block of frames on the stored
//! `[out, in·k]` weight, fused bias + ReLU + LayerNorm, buffers in a reusable
//! [`EcapaWorkspace`] (`workspace.rs`), rayon over frame blocks and channel rows. It is tested against the
//! reference (random weights, in `fast.rs`) and against the PyTorch goldens. Both traced variants return
//! the intermediates channels-first `[C, F]`, as the fixtures store them.
//!
//! Numerics (SPEC §2, §8.6): zero padding `d·(k-1)/2`; ReLU *before* LayerNorm (eps 1e-12, not
//! SpeechBrain's BatchNorm); population statistics with the variance clamped at eps before the
//! square root; softmax over time per channel; output L2-normalised with `max(‖x‖, 1e-12)`.
//! No padding mask: one clip at a time.

use ndarray::{Array1, Array2, ArrayView1, ArrayView2, Axis, s};

use crate::config::EcapaConfig;
use crate::error::{Error, Result};
use crate::ops::{Conv1d, LayerNorm, softmax_rows_inplace};
use crate::weights::Weights;

mod fast;
mod workspace;

pub use workspace::EcapaWorkspace;

/// `F.normalize`'s eps.
const L2_EPS: f32 = 1e-12;

fn relu_inplace(x: &mut Array2<f32>) {
    x.mapv_inplace(|v| v.max(0.0));
}

/// Mirrors Seamless `TDNNBlock`: `conv` (Conv1d, zero padding `d·(k-1)/2`) → ReLU → `norm`
/// (LayerNorm over channels, per frame). Keys `conv.{weight,bias}`, `norm.{weight,bias}`.
#[derive(Clone, Debug)]
pub struct TdnnBlock {
    /// `conv`: `weight [out, in, k]`, `bias [out]`.
    pub conv: Conv1d,
    /// `norm`: LayerNorm(out, eps).
    pub norm: LayerNorm,
}

impl TdnnBlock {
    /// Load a TDNNBlock(in, out, k, d) at `w`.
    pub fn load(w: &Weights, in_ch: usize, out_ch: usize, k: usize, dilation: usize, eps: f64) -> Result<Self> {
        Ok(Self {
            conv: Conv1d::load(&w.pp("conv"), in_ch, out_ch, k, dilation, dilation * (k - 1) / 2)?,
            norm: LayerNorm::load(&w.pp("norm"), out_ch, eps)?,
        })
    }

    /// `x [F, in] → [F, out]`.
    pub fn forward(&self, x: ArrayView2<f32>) -> Array2<f32> {
        let mut y = self.conv.forward(x);
        relu_inplace(&mut y);
        self.norm.forward_inplace(y.view_mut());
        y
    }

    fn n_params(&self) -> usize {
        self.conv.n_params() + self.norm.n_params()
    }
}

/// Mirrors Seamless `Res2NetBlock`: split the channels into `scale` chunks; `y0 = x0`,
/// `y1 = blocks[0](x1)`, `yi = blocks[i-1](xi + y(i-1))`; concatenate. Keys `blocks.{0..scale-2}`.
#[derive(Clone, Debug)]
pub struct Res2NetBlock {
    /// `blocks.{i}`: `scale - 1` TDNNBlocks(C/scale, C/scale, k, d).
    pub blocks: Vec<TdnnBlock>,
    /// Number of chunks (`res2net_scale`).
    pub scale: usize,
}

impl Res2NetBlock {
    /// Load a Res2NetBlock(ch, ch, scale, k, d) at `w`.
    pub fn load(w: &Weights, ch: usize, scale: usize, k: usize, dilation: usize, eps: f64) -> Result<Self> {
        let c = ch / scale;
        let blocks = (0..scale - 1)
            .map(|i| TdnnBlock::load(&w.pp("blocks").pp(i), c, c, k, dilation, eps))
            .collect::<Result<_>>()?;
        Ok(Self { blocks, scale })
    }

    /// `x [F, C] → [F, C]`.
    pub fn forward(&self, x: ArrayView2<f32>) -> Array2<f32> {
        let (f, ch) = x.dim();
        let c = ch / self.scale;
        let mut out = Array2::<f32>::zeros((f, ch));
        out.slice_mut(s![.., 0..c]).assign(&x.slice(s![.., 0..c]));
        let mut prev: Option<Array2<f32>> = None;
        for (i, block) in self.blocks.iter().enumerate() {
            let xi = x.slice(s![.., (i + 1) * c..(i + 2) * c]);
            let yi = match prev {
                None => block.forward(xi),
                Some(p) => block.forward((&xi + &p).view()),
            };
            out.slice_mut(s![.., (i + 1) * c..(i + 2) * c]).assign(&yi);
            prev = Some(yi);
        }
        out
    }

    fn n_params(&self) -> usize {
        self.blocks.iter().map(TdnnBlock::n_params).sum()
    }
}

/// Mirrors Seamless `SEBlock`: `s = mean over time; s = sigmoid(conv2(relu(conv1(s)))); s · x`.
/// Keys `conv1`, `conv2` (1×1 Conv1d).
#[derive(Clone, Debug)]
pub struct SeBlock {
    /// `conv1`: Conv1d(C, se_channels, 1).
    pub conv1: Conv1d,
    /// `conv2`: Conv1d(se_channels, C, 1).
    pub conv2: Conv1d,
}

impl SeBlock {
    /// Load an SEBlock(ch, se, ch) at `w`.
    pub fn load(w: &Weights, ch: usize, se: usize) -> Result<Self> {
        Ok(Self {
            conv1: Conv1d::load(&w.pp("conv1"), ch, se, 1, 1, 0)?,
            conv2: Conv1d::load(&w.pp("conv2"), se, ch, 1, 1, 0)?,
        })
    }

    /// `x [F, C] → [F, C]`, in place.
    pub fn forward_inplace(&self, x: &mut Array2<f32>) {
        let f = x.nrows() as f64;
        let mean: Array1<f32> = x
            .axis_iter(Axis(1))
            .map(|col| (col.iter().map(|&v| v as f64).sum::<f64>() / f) as f32)
            .collect();
        let mean = mean.insert_axis(Axis(0));
        let mut s = self.conv1.forward(mean.view());
        relu_inplace(&mut s);
        let s = self.conv2.forward(s.view()).mapv(crate::ops::sigmoid);
        *x *= &s.row(0);
    }

    fn n_params(&self) -> usize {
        self.conv1.n_params() + self.conv2.n_params()
    }
}

/// Mirrors Seamless `SERes2NetBlock`: `tdnn1` → `res2net_block` → `tdnn2` → `se_block`, plus the
/// block input (through `shortcut`, a 1×1 Conv1d, only when in ≠ out channels).
#[derive(Clone, Debug)]
pub struct SeRes2NetBlock {
    /// `tdnn1`: TDNNBlock(in, out, 1).
    pub tdnn1: TdnnBlock,
    /// `res2net_block`: Res2NetBlock(out, out, scale, k, d).
    pub res2net_block: Res2NetBlock,
    /// `tdnn2`: TDNNBlock(out, out, 1).
    pub tdnn2: TdnnBlock,
    /// `se_block`: SEBlock(out, se_channels, out).
    pub se_block: SeBlock,
    /// `shortcut`: Conv1d(in, out, 1), present only when in ≠ out.
    pub shortcut: Option<Conv1d>,
}

impl SeRes2NetBlock {
    /// Load one SE-Res2Net block at `w` (`blocks.{i}`).
    #[allow(clippy::too_many_arguments)]
    pub fn load(
        w: &Weights,
        in_ch: usize,
        out_ch: usize,
        scale: usize,
        se: usize,
        k: usize,
        dilation: usize,
        eps: f64,
    ) -> Result<Self> {
        Ok(Self {
            tdnn1: TdnnBlock::load(&w.pp("tdnn1"), in_ch, out_ch, 1, 1, eps)?,
            res2net_block: Res2NetBlock::load(&w.pp("res2net_block"), out_ch, scale, k, dilation, eps)?,
            tdnn2: TdnnBlock::load(&w.pp("tdnn2"), out_ch, out_ch, 1, 1, eps)?,
            se_block: SeBlock::load(&w.pp("se_block"), out_ch, se)?,
            shortcut: if in_ch != out_ch {
                Some(Conv1d::load(&w.pp("shortcut"), in_ch, out_ch, 1, 1, 0)?)
            } else {
                None
            },
        })
    }

    /// `x [F, in] → [F, out]`.
    pub fn forward(&self, x: ArrayView2<f32>) -> Array2<f32> {
        let h = self.tdnn1.forward(x);
        let h = self.res2net_block.forward(h.view());
        let mut h = self.tdnn2.forward(h.view());
        self.se_block.forward_inplace(&mut h);
        match &self.shortcut {
            Some(sc) => h + sc.forward(x),
            None => h + x,
        }
    }

    fn n_params(&self) -> usize {
        self.tdnn1.n_params()
            + self.res2net_block.n_params()
            + self.tdnn2.n_params()
            + self.se_block.n_params()
            + self.shortcut.as_ref().map_or(0, Conv1d::n_params)
    }
}

/// Population mean and `sqrt(max(var, eps))` of each column of `x [F, C]`, weighted by
/// `w [F, C]` (weights summing to 1 per column) or uniformly (`1/F`) when `w` is `None`.
/// Seamless's `_compute_statistics`.
fn weighted_stats(x: ArrayView2<f32>, w: Option<ArrayView2<f32>>, eps: f64) -> (Array1<f32>, Array1<f32>) {
    let (f, c) = x.dim();
    let mut mean = Array1::<f32>::zeros(c);
    let mut std = Array1::<f32>::zeros(c);
    for j in 0..c {
        let col = x.column(j);
        let wt = |t: usize| w.as_ref().map_or(1.0 / f as f64, |w| w[[t, j]] as f64);
        let m: f64 = (0..f).map(|t| wt(t) * col[t] as f64).sum();
        let v: f64 = (0..f).map(|t| wt(t) * (col[t] as f64 - m).powi(2)).sum();
        mean[j] = m as f32;
        std[j] = v.max(eps).sqrt() as f32;
    }
    (mean, std)
}

/// Mirrors Seamless `AttentiveStatisticsPooling` (with or without global context):
/// attention logits `conv(tanh(tdnn([x; mean; std])))`, softmax over time per channel, then the
/// attention-weighted mean and std, concatenated `[μ; σ]`. Keys `tdnn.*`, `conv.*`.
#[derive(Clone, Debug)]
pub struct AttentiveStatisticsPooling {
    /// `tdnn`: TDNNBlock(3C or C, attention_channels, 1).
    pub tdnn: TdnnBlock,
    /// `conv`: Conv1d(attention_channels, C, 1).
    pub conv: Conv1d,
    /// `global_context`: the TDNN also sees the utterance mean and std.
    pub global_context: bool,
    /// Variance clamp (1e-12).
    pub eps: f64,
}

impl AttentiveStatisticsPooling {
    /// Load at `w` (`asp`).
    pub fn load(w: &Weights, ch: usize, att: usize, global_context: bool, eps: f64) -> Result<Self> {
        let tdnn_in = if global_context { 3 * ch } else { ch };
        Ok(Self {
            tdnn: TdnnBlock::load(&w.pp("tdnn"), tdnn_in, att, 1, 1, eps)?,
            conv: Conv1d::load(&w.pp("conv"), att, ch, 1, 1, 0)?,
            global_context,
            eps,
        })
    }

    /// `x [F, C] → [2C]` = `[μ; σ]`.
    pub fn forward(&self, x: ArrayView2<f32>) -> Array1<f32> {
        let f = x.nrows();
        let attn_in = if self.global_context {
            let (mean, std) = weighted_stats(x, None, self.eps);
            let c = x.ncols();
            let mut a = Array2::<f32>::zeros((f, 3 * c));
            a.slice_mut(s![.., 0..c]).assign(&x);
            a.slice_mut(s![.., c..2 * c]).assign(&mean);
            a.slice_mut(s![.., 2 * c..3 * c]).assign(&std);
            a
        } else {
            x.to_owned()
        };
        let mut h = self.tdnn.forward(attn_in.view());
        h.mapv_inplace(f32::tanh);
        let logits = self.conv.forward(h.view());
        // softmax over time, per channel: rows of the transposed logits
        let mut a = logits.t().as_standard_layout().into_owned();
        softmax_rows_inplace(a.view_mut());
        let (mu, sigma) = weighted_stats(x, Some(a.t()), self.eps);
        let mut out = mu.to_vec();
        out.extend(sigma.iter());
        Array1::from_vec(out)
    }

    fn n_params(&self) -> usize {
        self.tdnn.n_params() + self.conv.n_params()
    }
}

/// Intermediates of one [`EcapaTdnn::forward_traced`] run, named as the fixture keys.
#[derive(Clone, Debug)]
pub struct EcapaTrace {
    /// `blocks.{i}` outputs, channels-first `[C_i, F]`.
    pub blocks: Vec<Array2<f32>>,
    /// `mfa` output `[C, F]`.
    pub mfa: Array2<f32>,
    /// `asp` output `[2C]`.
    pub asp: Array1<f32>,
    /// `asp_norm` output `[2C]`.
    pub asp_norm: Array1<f32>,
    /// `fc` output `[E]` (before the L2 normalisation).
    pub fc: Array1<f32>,
    /// The L2-normalised embedding `[E]`.
    pub embedding: Array1<f32>,
}

impl EcapaTrace {
    fn empty() -> Self {
        Self {
            blocks: Vec::new(),
            mfa: Array2::zeros((0, 0)),
            asp: Array1::zeros(0),
            asp_norm: Array1::zeros(0),
            fc: Array1::zeros(0),
            embedding: Array1::zeros(0),
        }
    }
}

/// Mirrors Seamless `ECAPA_TDNN`. Keys (under `prosody_encoder.` in a model file): `blocks.0.*`
/// (TDNNBlock), `blocks.{1..n-2}.*` (SE-Res2Net blocks), `mfa.*`, `asp.*`, `asp_norm.*`, `fc.*`.
#[derive(Clone, Debug)]
pub struct EcapaTdnn {
    /// `blocks.0`: `TDNNBlock(input_dim, channels[0], kernel_sizes[0], dilations[0])`.
    pub blocks0: TdnnBlock,
    /// `blocks.{i}` for i = 1..n-2 (element i-1): SE-Res2Net blocks.
    pub se_blocks: Vec<SeRes2NetBlock>,
    /// `mfa`: TDNNBlock(channels[n-1], channels[n-1], kernel_sizes[n-1], dilations[n-1]) on the
    /// concatenated SE-Res2Net outputs.
    pub mfa: TdnnBlock,
    /// `asp`: attentive statistics pooling.
    pub asp: AttentiveStatisticsPooling,
    /// `asp_norm`: LayerNorm(2·channels[n-1], eps).
    pub asp_norm: LayerNorm,
    /// `fc`: Conv1d(2·channels[n-1], embed_dim, 1).
    pub fc: Conv1d,
    /// The configuration it was built with.
    pub cfg: EcapaConfig,
}

impl EcapaTdnn {
    /// Load from `w` (a view already at the `prosody_encoder` prefix). The config is validated
    /// and checked against the tensors (a contradiction names the field and the tensor).
    pub fn load(w: &Weights, cfg: &EcapaConfig) -> Result<Self> {
        cfg.validate()?;
        let n = cfg.channels.len();
        let (ch, k, d, eps) = (&cfg.channels, &cfg.kernel_sizes, &cfg.dilations, cfg.eps);
        check_shape(
            w,
            "blocks.0.conv.weight",
            &[ch[0], cfg.input_dim, k[0]],
            "prosody_encoder [channels[0], input_dim, kernel_sizes[0]]",
        )?;
        check_shape(
            w,
            "fc.weight",
            &[cfg.embed_dim, 2 * ch[n - 1], 1],
            "prosody_encoder [embed_dim, 2·channels[-1], 1]",
        )?;
        if w.pp("blocks").contains_prefix(&(n - 1).to_string()) {
            return Err(Error::Config(format!(
                "prosody_encoder.channels has {n} entries ({} SE-Res2Net blocks) but the file has tensors under `{}`",
                n - 2,
                w.pp("blocks").key(&(n - 1).to_string())
            )));
        }
        let blocks0 = TdnnBlock::load(&w.pp("blocks").pp(0), cfg.input_dim, ch[0], k[0], d[0], eps)?;
        let se_blocks = (1..n - 1)
            .map(|i| {
                SeRes2NetBlock::load(
                    &w.pp("blocks").pp(i),
                    ch[i - 1],
                    ch[i],
                    cfg.res2net_scale,
                    cfg.se_channels,
                    k[i],
                    d[i],
                    eps,
                )
            })
            .collect::<Result<Vec<_>>>()?;
        let c = ch[n - 1];
        Ok(Self {
            blocks0,
            se_blocks,
            mfa: TdnnBlock::load(&w.pp("mfa"), c, c, k[n - 1], d[n - 1], eps)?,
            asp: AttentiveStatisticsPooling::load(&w.pp("asp"), c, cfg.attention_channels, cfg.global_context, eps)?,
            asp_norm: LayerNorm::load(&w.pp("asp_norm"), 2 * c, eps)?,
            fc: Conv1d::load(&w.pp("fc"), 2 * c, cfg.embed_dim, 1, 1, 0)?,
            cfg: cfg.clone(),
        })
    }

    /// The readable reference forward (each module's `forward`, `ops::conv1d`): the oracle the
    /// fast path is tested against. Same contract as [`Self::forward`]. Its matmuls are
    /// ndarray's (matrixmultiply, threads from `MATMUL_NUM_THREADS`).
    pub fn forward_reference(&self, fbank_normed: ArrayView2<f32>) -> Result<Array1<f32>> {
        self.check_input(fbank_normed)?;
        self.run(fbank_normed, None)
    }

    /// [`Self::forward_reference`], also returning the intermediates.
    pub fn forward_reference_traced(&self, fbank_normed: ArrayView2<f32>) -> Result<EcapaTrace> {
        self.check_input(fbank_normed)?;
        let mut trace = EcapaTrace::empty();
        trace.embedding = self.run(fbank_normed, Some(&mut trace))?;
        Ok(trace)
    }

    /// Total number of parameters (SPEC §2: 7,177,408 at the base config).
    pub fn n_params(&self) -> usize {
        self.blocks0.n_params()
            + self.se_blocks.iter().map(SeRes2NetBlock::n_params).sum::<usize>()
            + self.mfa.n_params()
            + self.asp.n_params()
            + self.asp_norm.n_params()
            + self.fc.n_params()
    }

    /// F ≥ 1, `input_dim` bins, every value finite.
    fn check_input(&self, x: ArrayView2<f32>) -> Result<()> {
        let (f, width) = x.dim();
        if f == 0 {
            return Err(Error::InvalidArgument(
                "prosody encoder: the fbank has 0 frames (audio shorter than one 25 ms frame)".into(),
            ));
        }
        if width != self.cfg.input_dim {
            return Err(Error::InvalidArgument(format!(
                "prosody encoder: fbank has {width} bins per frame, expected {}",
                self.cfg.input_dim
            )));
        }
        if let Some((i, v)) = x.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(Error::NonFinite(format!(
                "prosody encoder input: fbank[{}, {}] = {v}",
                i / width.max(1),
                i % width.max(1)
            )));
        }
        Ok(())
    }

    /// The reference forward on checked input.
    fn run(&self, x: ArrayView2<f32>, mut trace: Option<&mut EcapaTrace>) -> Result<Array1<f32>> {
        let f = x.nrows();
        let mut h = self.blocks0.forward(x);
        if let Some(t) = trace.as_deref_mut() {
            t.blocks.push(h.t().as_standard_layout().into_owned());
        }
        let cat_width: usize = self.cfg.channels[1..self.cfg.channels.len() - 1].iter().sum();
        let mut cat = Array2::<f32>::zeros((f, cat_width));
        let mut col = 0;
        for block in &self.se_blocks {
            h = block.forward(h.view());
            if let Some(t) = trace.as_deref_mut() {
                t.blocks.push(h.t().as_standard_layout().into_owned());
            }
            cat.slice_mut(s![.., col..col + h.ncols()]).assign(&h);
            col += h.ncols();
        }
        let h = self.mfa.forward(cat.view());
        let pooled = self.asp.forward(h.view());
        let mut normed = pooled.clone().insert_axis(Axis(0));
        self.asp_norm.forward_inplace(normed.view_mut());
        let fc = self.fc.forward(normed.view()).row(0).to_owned();
        let embedding = l2_normalize(fc.view());
        if let Some(t) = trace {
            t.mfa = h.t().as_standard_layout().into_owned();
            t.asp = pooled;
            t.asp_norm = normed.row(0).to_owned();
            t.fc = fc;
        }
        Ok(embedding)
    }
}

fn shape_err(e: ndarray::ShapeError) -> Error {
    Error::InvalidArgument(format!("prosody encoder: {e}"))
}

/// `x / max(‖x‖₂, 1e-12)` (`F.normalize`).
pub fn l2_normalize(x: ArrayView1<f32>) -> Array1<f32> {
    let norm = x.iter().map(|&v| (v as f64) * (v as f64)).sum::<f64>().sqrt() as f32;
    let denom = norm.max(L2_EPS);
    x.mapv(|v| v / denom)
}

/// A config/tensor contradiction as a [`Error::Config`] naming both.
fn check_shape(w: &Weights, name: &str, expected: &[usize], what: &str) -> Result<()> {
    let found = w.shape(name)?;
    if found != expected {
        return Err(Error::Config(format!(
            "{}: the config gives {what} = {expected:?} but tensor `{}` has shape {found:?}",
            w.file().name(),
            w.key(name)
        )));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::array;

    #[test]
    fn l2_normalize_unit_and_zero() {
        let y = l2_normalize(array![3.0f32, 4.0].view());
        assert!((y[0] - 0.6).abs() < 1e-7 && (y[1] - 0.8).abs() < 1e-7);
        assert_eq!(l2_normalize(array![0.0f32, 0.0].view()).to_vec(), vec![0.0, 0.0]);
    }

    #[test]
    fn stats_are_population_with_clamp() {
        let x = array![[1.0f32, 5.0], [3.0, 5.0]];
        let (m, s) = weighted_stats(x.view(), None, 1e-12);
        assert_eq!(m.to_vec(), vec![2.0, 5.0]);
        // population std of (1, 3) is 1; a constant column gives sqrt(1e-12) = 1e-6
        assert!((s[0] - 1.0).abs() < 1e-7 && (s[1] - 1e-6).abs() < 1e-12);
    }
}
