//! The denoiser: MDM's transformer encoder predicting x0 (SPEC §3), on ndarray.
//!
//! Mirrors `model/mdm.py` of GuyTevet/motion-diffusion-model (its `trans_enc` architecture) with
//! the text condition replaced by the prosody vector. Every struct is a plain bag of
//! PyTorch-layout arrays with public fields, so other backends (the GPU crate) upload weights
//! straight from it:
//!
//! | field | key under `denoiser.` | layout |
//! |---|---|---|
//! | `input_process.pose_embedding` | `input_process.poseEmbedding.{weight,bias}` | `[d, 129]`, `[d]` |
//! | `embed_timestep.time_embed_0` | `embed_timestep.time_embed.0.*` | `[d, d]`, `[d]` |
//! | `embed_timestep.time_embed_2` | `embed_timestep.time_embed.2.*` | `[d, d]`, `[d]` |
//! | `embed_prosody` | `embed_prosody.*` (MDM's `embed_text`) | `[d, E]`, `[d]` |
//! | `embed_frames` (ours, only when `frame_dim` > 0) | `embed_frames.*` | `[d, frame_dim]`, `[d]` |
//! | `layers[i].self_attn.in_proj_weight` | `seqTransEncoder.layers.{i}.self_attn.in_proj_weight` | `[3d, d]`: Q, K, V rows |
//! | `layers[i].self_attn.in_proj_bias` | `….self_attn.in_proj_bias` | `[3d]` |
//! | `layers[i].self_attn.out_proj` | `….self_attn.out_proj.*` | `[d, d]`, `[d]` |
//! | `layers[i].linear1` / `linear2` | `….linear1.*` / `….linear2.*` | `[ff, d]` / `[d, ff]` |
//! | `layers[i].norm1` / `norm2` | `….norm1.*` / `….norm2.*` | `[d]` (eps 1e-5) |
//! | `output_process.pose_final` | `output_process.poseFinal.*` | `[129, d]`, `[129]` |
//! | `pe` | — (computed at load, not a weight) | `[max_len, d]` |
//!
//! Forward (SPEC §3, traps §8.1–2): token = `time_embed.2(silu(time_embed.0(pe[t])))` +
//! `embed_prosody(e)`; sequence `[token, frame 0 … N-1]` + `pe[0..N+1]` (the token gets `pe[0]`);
//! POST-norm encoder layers with exact-erf GELU; drop the token; `poseFinal`. A zero prosody row
//! is the null condition (the token is then exactly `embed_prosody.bias` + time embedding).
//!
//! Frame-level speech conditioning (ours, `denoiser.frame_features`): a model with
//! `frame_dim` > 0 has `embed_frames`, and every forward takes the frame embedding
//! `embed_frames(f) [B, N, d]` of the batch's frame features, precomputed once per sampling
//! call ([`Mdm::frame_embedding`]), added to each frame's pose embedding BEFORE the pe addition:
//! frame i of the sequence is `(poseEmbedding(x_i) + femb_i) + pe[i+1]`; the condition token is
//! unchanged. The null (unconditional) branch's features are zero, so its frame embedding is
//! `embed_frames.bias` on every frame. A model without frame features takes `None` and computes
//! exactly MDM's forward.
//!
//! Files: the structs, the loader and the readable reference forward ([`Mdm::forward_reference`])
//! here; the fast path ([`Mdm::forward`], [`Mdm::forward_into`] and their variants) in `fast.rs`;
//! its reusable buffers ([`Workspace`]) in `workspace.rs`.

use ndarray::{Array1, Array2, Array3, ArrayView1, ArrayView2, ArrayView3, Axis, s};

use crate::config::DenoiserConfig;
use crate::error::{Error, Result};
use crate::ops::{self, LayerNorm, Linear};
use crate::weights::Weights;

mod fast;
mod workspace;

pub use workspace::Workspace;

/// Mirrors MDM `InputProcess` (data_rep `rot_vec`-style: one Linear per frame).
#[derive(Clone, Debug)]
pub struct InputProcess {
    /// `poseEmbedding`: Linear(motion_dim, d).
    pub pose_embedding: Linear,
}

/// Mirrors MDM `TimestepEmbedder`: `time_embed = Sequential(Linear(d, d), SiLU(), Linear(d, d))`
/// applied to the raw pe row `pe[t]`.
#[derive(Clone, Debug)]
pub struct TimestepEmbedder {
    /// `time_embed.0`: Linear(d, d).
    pub time_embed_0: Linear,
    /// `time_embed.2`: Linear(d, d).
    pub time_embed_2: Linear,
}

impl TimestepEmbedder {
    /// `pe_t [d] → [d]`.
    pub fn forward(&self, pe_t: ArrayView1<f32>) -> Array1<f32> {
        let mut h = self.time_embed_0.forward(pe_t.insert_axis(Axis(0)));
        h.mapv_inplace(ops::silu);
        self.time_embed_2.forward(h.view()).row(0).to_owned()
    }
}

/// Mirrors `torch.nn.MultiheadAttention(d, heads)` (packed in-projection, no mask, no bias_kv).
#[derive(Clone, Debug)]
pub struct MultiheadAttention {
    /// `in_proj_weight [3d, d]`: rows 0..d are Q, d..2d K, 2d..3d V; heads are contiguous
    /// `d/heads`-wide slices of each.
    pub in_proj_weight: Array2<f32>,
    /// `in_proj_bias [3d]`.
    pub in_proj_bias: Array1<f32>,
    /// `out_proj`: Linear(d, d).
    pub out_proj: Linear,
    /// Number of heads.
    pub num_heads: usize,
    /// The denoiser's `attn_window` (0: full attention; see [`ops::band_cut`]).
    pub window: usize,
}

/// Mirrors `torch.nn.TransformerEncoderLayer(d, heads, ff, dropout, activation="gelu")` with
/// `norm_first=False` (POST-norm): `x = norm1(x + SA(x)); x = norm2(x + linear2(gelu(linear1(x))))`.
#[derive(Clone, Debug)]
pub struct TransformerEncoderLayer {
    /// `self_attn`.
    pub self_attn: MultiheadAttention,
    /// `linear1`: Linear(d, ff).
    pub linear1: Linear,
    /// `linear2`: Linear(ff, d).
    pub linear2: Linear,
    /// `norm1`: LayerNorm(d, layer_norm_eps).
    pub norm1: LayerNorm,
    /// `norm2`: LayerNorm(d, layer_norm_eps).
    pub norm2: LayerNorm,
}

impl TransformerEncoderLayer {
    fn load(w: &Weights, cfg: &DenoiserConfig) -> Result<Self> {
        let (d, ff, eps) = (cfg.latent_dim, cfg.ff_size, cfg.layer_norm_eps);
        let sa = w.pp("self_attn");
        Ok(Self {
            self_attn: MultiheadAttention {
                in_proj_weight: sa.get2("in_proj_weight", [3 * d, d])?,
                in_proj_bias: sa.get1("in_proj_bias", 3 * d)?,
                out_proj: Linear::load(&sa.pp("out_proj"), d, d)?,
                num_heads: cfg.num_heads,
                window: cfg.attn_window,
            },
            linear1: Linear::load(&w.pp("linear1"), d, ff)?,
            linear2: Linear::load(&w.pp("linear2"), ff, d)?,
            norm1: LayerNorm::load(&w.pp("norm1"), d, eps)?,
            norm2: LayerNorm::load(&w.pp("norm2"), d, eps)?,
        })
    }

    /// `x [B·L, d]` holding B sequences of length L back to back → `[B·L, d]`.
    pub fn forward(&self, mut x: Array2<f32>, seq_len: usize) -> Array2<f32> {
        let d = x.ncols();
        let sa = &self.self_attn;
        let qkv = ops::linear(x.view(), sa.in_proj_weight.view(), Some(sa.in_proj_bias.view()));
        let mut attn = Array2::<f32>::zeros(x.dim());
        for b in 0..x.nrows() / seq_len {
            let rows = b * seq_len..(b + 1) * seq_len;
            let q = qkv.slice(s![rows.clone(), 0..d]);
            let k = qkv.slice(s![rows.clone(), d..2 * d]);
            let v = qkv.slice(s![rows.clone(), 2 * d..3 * d]);
            attn.slice_mut(s![rows, ..])
                .assign(&ops::attention(q, k, v, sa.num_heads, sa.window));
        }
        x += &sa.out_proj.forward(attn.view());
        self.norm1.forward_inplace(x.view_mut());
        let mut h = self.linear1.forward(x.view());
        h.mapv_inplace(ops::gelu); // exact erf GELU (activation="gelu"), not tanh, not ReLU
        x += &self.linear2.forward(h.view());
        self.norm2.forward_inplace(x.view_mut());
        x
    }

    fn n_params(&self) -> usize {
        let sa = &self.self_attn;
        sa.in_proj_weight.len()
            + sa.in_proj_bias.len()
            + sa.out_proj.n_params()
            + self.linear1.n_params()
            + self.linear2.n_params()
            + self.norm1.n_params()
            + self.norm2.n_params()
    }
}

/// Mirrors MDM `OutputProcess`: one Linear per frame.
#[derive(Clone, Debug)]
pub struct OutputProcess {
    /// `poseFinal`: Linear(d, motion_dim).
    pub pose_final: Linear,
}

/// Intermediates of one [`Mdm::forward_traced`] run (fixture keys of `denoiser.safetensors`).
#[derive(Clone, Debug)]
pub struct MdmTrace {
    /// `time_emb [d]`: `embed_timestep(pe[t])`.
    pub time_emb: Array1<f32>,
    /// `{cond,null}.token [d]`: time embedding + `embed_prosody(e)`.
    pub token: Array1<f32>,
    /// `{cond,null}.input [N+1, d]`: the sequence after the pe addition.
    pub input: Array2<f32>,
    /// `{cond,null}.layers.{i} [N+1, d]`: each encoder layer's output.
    pub layers: Vec<Array2<f32>>,
    /// `{cond,null}.x0 [N, motion_dim]`.
    pub x0: Array2<f32>,
}

/// Mirrors MDM (`model/mdm.py`, `arch="trans_enc"`), conditioned on a prosody vector.
#[derive(Clone, Debug)]
pub struct Mdm {
    /// `input_process`.
    pub input_process: InputProcess,
    /// `embed_timestep`.
    pub embed_timestep: TimestepEmbedder,
    /// `embed_prosody`: Linear(prosody_dim, d) (MDM's `embed_text`).
    pub embed_prosody: Linear,
    /// `embed_frames`: Linear(frame_dim, d), the frame features' embedding (ours); `None` when
    /// `cfg.frame_dim` is 0 (MDM).
    pub embed_frames: Option<Linear>,
    /// `seqTransEncoder.layers.{i}`.
    pub layers: Vec<TransformerEncoderLayer>,
    /// `output_process`.
    pub output_process: OutputProcess,
    /// Positional-encoding table `[max_len, d]` ([`ops::positional_encoding`]); rows serve both
    /// the sequence positions (0..N+1) and the timestep embedding (`pe[t]`).
    pub pe: Array2<f32>,
    /// The configuration it was built with.
    pub cfg: DenoiserConfig,
}

impl Mdm {
    /// Load from `w` (a view already at the `denoiser` prefix). The config is validated and its
    /// sizes are checked against the tensors: a contradiction names the field and the tensor.
    pub fn load(w: &Weights, cfg: &DenoiserConfig) -> Result<Self> {
        cfg.validate()?;
        let (d, m, e) = (cfg.latent_dim, cfg.motion_dim, cfg.prosody_dim);
        check(
            w,
            "input_process.poseEmbedding.weight",
            &[d, m],
            "[latent_dim, motion_dim]",
        )?;
        check(w, "embed_prosody.weight", &[d, e], "[latent_dim, prosody_dim]")?;
        let embed_frames = if cfg.frame_dim > 0 {
            check(w, "embed_frames.weight", &[d, cfg.frame_dim], "[latent_dim, frame_dim]")?;
            Some(Linear::load(&w.pp("embed_frames"), cfg.frame_dim, d)?)
        } else if w.contains_prefix("embed_frames") {
            return Err(Error::Config(format!(
                "{}: the config gives denoiser.frame_dim = 0 (no frame features) but the file has tensors under `{}`",
                w.file().name(),
                w.key("embed_frames")
            )));
        } else {
            None
        };
        let layers_w = w.pp("seqTransEncoder").pp("layers");
        check(
            &layers_w,
            "0.linear1.weight",
            &[cfg.ff_size, d],
            "[ff_size, latent_dim]",
        )?;
        let found = (0..).take_while(|i| layers_w.contains_prefix(&i.to_string())).count();
        if found != cfg.num_layers {
            return Err(Error::Config(format!(
                "{}: the config gives denoiser.num_layers = {} but the file has {found} layers under `{}`",
                w.file().name(),
                cfg.num_layers,
                layers_w.prefix()
            )));
        }
        Ok(Self {
            input_process: InputProcess {
                pose_embedding: Linear::load(&w.pp("input_process").pp("poseEmbedding"), m, d)?,
            },
            embed_timestep: TimestepEmbedder {
                time_embed_0: Linear::load(&w.pp("embed_timestep").pp("time_embed").pp(0), d, d)?,
                time_embed_2: Linear::load(&w.pp("embed_timestep").pp("time_embed").pp(2), d, d)?,
            },
            embed_prosody: Linear::load(&w.pp("embed_prosody"), e, d)?,
            embed_frames,
            layers: (0..cfg.num_layers)
                .map(|i| TransformerEncoderLayer::load(&layers_w.pp(i), cfg))
                .collect::<Result<_>>()?,
            output_process: OutputProcess {
                pose_final: Linear::load(&w.pp("output_process").pp("poseFinal"), d, m)?,
            },
            pe: ops::positional_encoding(cfg.max_len, d),
            cfg: cfg.clone(),
        })
    }

    /// The readable ndarray forward (each layer through [`TransformerEncoderLayer::forward`]):
    /// the oracle the fast path is tested against. Same contract as [`Mdm::forward`].
    pub fn forward_reference(&self, x_t: ArrayView3<f32>, t: usize, prosody: ArrayView2<f32>) -> Result<Array3<f32>> {
        self.forward_reference_with_frames(x_t, t, prosody, None)
    }

    /// [`Mdm::forward_reference`] with the frame embedding `frame_emb [B, N, d]` (as
    /// [`Mdm::forward_with_frames`]).
    pub fn forward_reference_with_frames(
        &self,
        x_t: ArrayView3<f32>,
        t: usize,
        prosody: ArrayView2<f32>,
        frame_emb: Option<ArrayView3<f32>>,
    ) -> Result<Array3<f32>> {
        self.check_inputs(x_t, t, prosody, frame_emb)?;
        let (b, n, m) = x_t.dim();
        let x0 = self.run(x_t, t, prosody, frame_emb)?;
        x0.into_shape_with_order((b, n, m)).map_err(shape_err)
    }

    /// Total number of parameters (the pe table is not one).
    pub fn n_params(&self) -> usize {
        self.input_process.pose_embedding.n_params()
            + self.embed_timestep.time_embed_0.n_params()
            + self.embed_timestep.time_embed_2.n_params()
            + self.embed_prosody.n_params()
            + self.embed_frames.as_ref().map_or(0, Linear::n_params)
            + self.layers.iter().map(TransformerEncoderLayer::n_params).sum::<usize>()
            + self.output_process.pose_final.n_params()
    }

    fn check_inputs(
        &self,
        x_t: ArrayView3<f32>,
        t: usize,
        prosody: ArrayView2<f32>,
        frame_emb: Option<ArrayView3<f32>>,
    ) -> Result<()> {
        let (b, n, m) = x_t.dim();
        let rows = self.pe.nrows();
        if m != self.cfg.motion_dim {
            return Err(Error::InvalidArgument(format!(
                "denoiser: x_t has {m} values per frame, expected {}",
                self.cfg.motion_dim
            )));
        }
        if b == 0 {
            return Err(Error::InvalidArgument("denoiser: empty batch".into()));
        }
        if n == 0 || n + 1 > rows {
            return Err(Error::InvalidArgument(format!(
                "denoiser: {n} frames; need 1..={} (max_len {rows} minus the condition token)",
                rows - 1
            )));
        }
        if t >= rows {
            return Err(Error::InvalidArgument(format!(
                "denoiser: timestep {t} outside the pe table (max_len {rows})"
            )));
        }
        if prosody.dim() != (b, self.cfg.prosody_dim) {
            return Err(Error::InvalidArgument(format!(
                "denoiser: prosody has shape {:?}, expected [{b}, {}]",
                prosody.shape(),
                self.cfg.prosody_dim
            )));
        }
        if let Some(i) = x_t.iter().position(|v| !v.is_finite()) {
            return Err(Error::NonFinite(format!(
                "denoiser input x_t[{}, {}, {}]",
                i / (n * m),
                (i / m) % n,
                i % m
            )));
        }
        if let Some(i) = prosody.iter().position(|v| !v.is_finite()) {
            let e = self.cfg.prosody_dim;
            return Err(Error::NonFinite(format!(
                "denoiser input prosody[{}, {}]",
                i / e,
                i % e
            )));
        }
        let d = self.cfg.latent_dim;
        match (frame_emb, &self.embed_frames) {
            (None, None) => {}
            (Some(_), None) => {
                return Err(Error::InvalidArgument(
                    "denoiser: a frame embedding for a model without frame features (denoiser.frame_dim = 0)".into(),
                ));
            }
            (None, Some(_)) => {
                return Err(Error::InvalidArgument(format!(
                    "denoiser: this model is conditioned on frame features ({:?}): pass the frame embedding [B, N, {d}]",
                    self.cfg.frame_features
                )));
            }
            (Some(fe), Some(_)) => {
                if fe.dim() != (b, n, d) {
                    return Err(Error::InvalidArgument(format!(
                        "denoiser: frame embedding has shape {:?}, expected [{b}, {n}, {d}]",
                        fe.shape()
                    )));
                }
                if let Some(i) = fe.iter().position(|v| !v.is_finite()) {
                    return Err(Error::NonFinite(format!(
                        "denoiser input frame embedding[{}, {}, {}]",
                        i / (n * d),
                        (i / d) % n,
                        i % d
                    )));
                }
            }
        }
        Ok(())
    }

    /// The reference forward pass on checked inputs; returns x0 as `[B·N, motion_dim]`.
    fn run(
        &self,
        x_t: ArrayView3<f32>,
        t: usize,
        prosody: ArrayView2<f32>,
        frame_emb: Option<ArrayView3<f32>>,
    ) -> Result<Array2<f32>> {
        let (b, n, m) = x_t.dim();
        let d = self.cfg.latent_dim;
        let l = n + 1;
        let frames = x_t
            .to_shape(((b * n, m), ndarray::Order::RowMajor))
            .map_err(shape_err)?;
        let mut h = self.input_process.pose_embedding.forward(frames.view());
        // + the frame embedding, before pe (as the PyTorch reference: input_process(x) + fe)
        if let Some(fe) = frame_emb {
            h += &fe.to_shape(((b * n, d), ndarray::Order::RowMajor)).map_err(shape_err)?;
        }
        let time_emb = self.embed_timestep.forward(self.pe.row(t));
        let mut tokens = self.embed_prosody.forward(prosody);
        tokens += &time_emb;
        // sequence [token, frame 0..N-1] per batch element, + pe[0..N+1]
        let mut x = Array2::<f32>::zeros((b * l, d));
        let pe = self.pe.slice(s![0..l, ..]);
        for i in 0..b {
            let mut seq = x.slice_mut(s![i * l..(i + 1) * l, ..]);
            seq.row_mut(0).assign(&tokens.row(i));
            seq.slice_mut(s![1.., ..]).assign(&h.slice(s![i * n..(i + 1) * n, ..]));
            seq += &pe;
        }
        for layer in &self.layers {
            x = layer.forward(x, l);
        }
        // drop the condition token of each sequence
        let mut out = Array2::<f32>::zeros((b * n, d));
        for i in 0..b {
            out.slice_mut(s![i * n..(i + 1) * n, ..])
                .assign(&x.slice(s![i * l + 1..(i + 1) * l, ..]));
        }
        Ok(self.output_process.pose_final.forward(out.view()))
    }
}

fn shape_err(e: ndarray::ShapeError) -> Error {
    Error::InvalidArgument(format!("denoiser: {e}"))
}

/// A config/tensor contradiction as an [`Error::Config`] naming both.
fn check(w: &Weights, name: &str, expected: &[usize], what: &str) -> Result<()> {
    let found = w.shape(name)?;
    if found != expected {
        return Err(Error::Config(format!(
            "{}: the config gives denoiser {what} = {expected:?} but tensor `{}` has shape {found:?}",
            w.file().name(),
            w.key(name)
        )));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::{denoiser_config, random_mdm};

    pub(super) fn inputs(b: usize, n: usize, e: usize) -> (Array3<f32>, Array2<f32>) {
        let x = Array3::from_shape_fn((b, n, 129), |(i, j, k)| {
            ((i * 7 + j * 13 + k * 31) % 97) as f32 / 48.5 - 1.0
        });
        let mut p = Array2::from_shape_fn((b, e), |(i, j)| ((i * 5 + j * 11) % 53) as f32 / 26.5 - 1.0);
        p.row_mut(b - 1).fill(0.0); // one null condition
        (x, p)
    }

    #[test]
    fn frame_inputs_must_match_the_model() {
        use crate::testing::frame_denoiser_config;
        let plain = random_mdm(denoiser_config(32, 2, 1, 64, 16), 5);
        let framed = random_mdm(frame_denoiser_config(32, 2, 1, 64, 16, "energy", 2), 5);
        // Frame features drawn last: the other weights are those of the same config without.
        assert_eq!(framed.layers[0].linear1.weight, plain.layers[0].linear1.weight);
        assert_eq!(framed.n_params(), plain.n_params() + 2 * 32 + 32);
        let (x, p) = inputs(2, 9, 16);
        let femb = Array3::<f32>::zeros((2, 9, 32));
        let err = |r: Result<Array3<f32>>| r.expect_err("must fail").to_string();
        let e = err(plain.forward_with_frames(x.view(), 3, p.view(), Some(femb.view())));
        assert!(e.contains("without frame features"), "{e}");
        let e = err(framed.forward(x.view(), 3, p.view()));
        assert!(e.contains("pass the frame embedding [B, N, 32]"), "{e}");
        let e = err(framed.forward_reference(x.view(), 3, p.view()));
        assert!(e.contains("pass the frame embedding"), "{e}");
        let short = Array3::<f32>::zeros((2, 8, 32));
        let e = err(framed.forward_with_frames(x.view(), 3, p.view(), Some(short.view())));
        assert!(e.contains("[2, 8, 32], expected [2, 9, 32]"), "{e}");
        let mut nan = femb.clone();
        nan[[1, 4, 7]] = f32::NAN;
        let e = err(framed.forward_with_frames(x.view(), 3, p.view(), Some(nan.view())));
        assert!(e.contains("frame embedding[1, 4, 7]"), "{e}");
        let e = err(framed.frame_embedding(Array3::zeros((2, 9, 3)).view()));
        assert!(e.contains("expected [B, N, 2]"), "{e}");
        let mut f = Array3::<f32>::zeros((2, 9, 2));
        f[[0, 3, 1]] = f32::INFINITY;
        let e = err(framed.frame_embedding(f.view()));
        assert!(e.contains("frame features[0, 3, 1]"), "{e}");
        let e = err(plain.frame_embedding(Array3::zeros((2, 9, 2)).view()));
        assert!(e.contains("no frame features"), "{e}");
    }
}
