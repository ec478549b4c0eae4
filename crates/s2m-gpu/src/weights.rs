//! The denoiser's weights, resident on the device.
//!
//! Uploaded once from an [`s2m_core::mdm::Mdm`] (PyTorch layouts). The only re-layout is
//! [`relayout_linear`]: every Linear weight `[out, in]` is stored transposed `[in, out4]`, rows
//! zero-padded to a multiple of 4 — the layout `matmul.wgsl` streams along the output features
//! with vec4 loads. Biases, LayerNorm γ/β and the positional-encoding table are stored as they are.

use ndarray::ArrayView2;
use s2m_core::config::DenoiserConfig;
use s2m_core::mdm::Mdm;
use s2m_core::ops::{LayerNorm, Linear};

use crate::kernels::MAX_HEAD_DIM;
use crate::{Error, GpuContext, Result};

/// THE weight re-layout of this crate: a PyTorch Linear weight `w [out, in]` (row-major) →
/// `wᵀ [in, out4]` (row-major) with `out4 = ceil(out / 4)·4` and zeros in the padding columns,
/// i.e. `out[i·out4 + o] = w[o, i]`. Every row then starts on a vec4 boundary, which is what
/// `matmul.wgsl`'s vec4 loads of w need for any `out` (129 included).
pub fn relayout_linear(w: ArrayView2<'_, f32>) -> Vec<f32> {
    let (n_out, n_in) = w.dim();
    let n4 = n_out.div_ceil(4) * 4;
    let mut out = vec![0f32; n4 * n_in];
    for ((o, i), &v) in w.indexed_iter() {
        out[i * n4 + o] = v;
    }
    out
}

/// A Linear layer on the device: `w` is `[in, out4]` (see [`relayout_linear`]), `b` is `[out]`.
#[derive(Debug)]
pub struct GpuLinear {
    pub w: wgpu::Buffer,
    pub b: wgpu::Buffer,
    pub in_dim: usize,
    pub out_dim: usize,
}

impl GpuLinear {
    /// Upload `w [out, in]` and `b [out]` (PyTorch layout).
    pub fn upload_raw(ctx: &GpuContext, label: &str, w: ArrayView2<'_, f32>, b: &[f32]) -> Result<Self> {
        let (out_dim, in_dim) = w.dim();
        if b.len() != out_dim {
            return Err(Error::InvalidArgument(format!(
                "{label}: bias has {} values, weight has {out_dim} rows",
                b.len()
            )));
        }
        Ok(Self {
            w: ctx.storage_init(&format!("{label}.weight (transposed)"), &relayout_linear(w)),
            b: ctx.storage_init(&format!("{label}.bias"), b),
            in_dim,
            out_dim,
        })
    }

    fn upload(ctx: &GpuContext, label: &str, l: &Linear) -> Result<Self> {
        Self::upload_raw(ctx, label, l.weight.view(), &l.bias.to_vec())
    }
}

/// LayerNorm γ and β on the device.
#[derive(Debug)]
pub struct GpuLayerNorm {
    pub gamma: wgpu::Buffer,
    pub beta: wgpu::Buffer,
    pub eps: f32,
}

impl GpuLayerNorm {
    fn upload(ctx: &GpuContext, label: &str, n: &LayerNorm) -> Self {
        Self {
            gamma: ctx.storage_init(&format!("{label}.weight"), &n.weight.to_vec()),
            beta: ctx.storage_init(&format!("{label}.bias"), &n.bias.to_vec()),
            eps: n.eps as f32,
        }
    }
}

/// `seqTransEncoder.layers.{i}` on the device.
#[derive(Debug)]
pub struct GpuLayer {
    /// `self_attn.in_proj_{weight,bias}` as one Linear(d, 3d).
    pub in_proj: GpuLinear,
    pub out_proj: GpuLinear,
    pub linear1: GpuLinear,
    pub linear2: GpuLinear,
    pub norm1: GpuLayerNorm,
    pub norm2: GpuLayerNorm,
}

/// The whole denoiser on the device (field names follow [`Mdm`]).
#[derive(Debug)]
pub struct GpuMdm {
    pub pose_embedding: GpuLinear,
    pub time_embed_0: GpuLinear,
    pub time_embed_2: GpuLinear,
    pub embed_prosody: GpuLinear,
    /// `embed_frames` (frame-level speech conditioning, ours): present only for models with
    /// frame features (`frame_dim` > 0); its bias is also the null half's frame embedding.
    pub embed_frames: Option<GpuLinear>,
    pub layers: Vec<GpuLayer>,
    pub pose_final: GpuLinear,
    /// `[pe_rows, d]`, the same table as [`Mdm::pe`].
    pub pe: wgpu::Buffer,
    pub pe_rows: usize,
    pub cfg: DenoiserConfig,
    /// Bytes uploaded.
    pub bytes: u64,
}

impl GpuMdm {
    /// Upload every weight of `mdm` once (inside an error scope).
    pub fn upload(ctx: &GpuContext, mdm: &Mdm) -> Result<Self> {
        let cfg = mdm.cfg.clone();
        let d = cfg.latent_dim;
        if cfg.num_heads == 0 || !d.is_multiple_of(cfg.num_heads) {
            return Err(Error::InvalidArgument(format!(
                "latent_dim {d} is not a multiple of num_heads {}",
                cfg.num_heads
            )));
        }
        let frame_in = mdm.embed_frames.as_ref().map_or(0, |l| l.weight.ncols());
        if frame_in != cfg.frame_dim {
            return Err(Error::InvalidArgument(format!(
                "embed_frames takes {frame_in} values per frame, denoiser.frame_dim is {}",
                cfg.frame_dim
            )));
        }
        let head_dim = d / cfg.num_heads;
        if head_dim > MAX_HEAD_DIM {
            return Err(Error::Unsupported(format!(
                "attention head width {head_dim} > {MAX_HEAD_DIM} (the attention kernel's MAX_HEAD_DIM)"
            )));
        }
        let max_binding = ctx.device().limits().max_storage_buffer_binding_size;
        let frame_weight = mdm.embed_frames.as_ref().map_or(0, |l| l.weight.len());
        let largest = [mdm.pe.len(), 3 * d * d, cfg.ff_size * d, frame_weight]
            .into_iter()
            .max()
            .unwrap_or(0) as u64
            * 4;
        if largest > max_binding {
            return Err(Error::Unsupported(format!(
                "a weight of {largest} bytes exceeds max_storage_buffer_binding_size {max_binding}"
            )));
        }
        ctx.scoped("uploading denoiser weights", || -> Result<Self> {
            let layers = mdm
                .layers
                .iter()
                .enumerate()
                .map(|(i, l)| -> Result<GpuLayer> {
                    let p = format!("seqTransEncoder.layers.{i}");
                    let sa = &l.self_attn;
                    Ok(GpuLayer {
                        in_proj: GpuLinear::upload_raw(
                            ctx,
                            &format!("{p}.self_attn.in_proj"),
                            sa.in_proj_weight.view(),
                            &sa.in_proj_bias.to_vec(),
                        )?,
                        out_proj: GpuLinear::upload(ctx, &format!("{p}.self_attn.out_proj"), &sa.out_proj)?,
                        linear1: GpuLinear::upload(ctx, &format!("{p}.linear1"), &l.linear1)?,
                        linear2: GpuLinear::upload(ctx, &format!("{p}.linear2"), &l.linear2)?,
                        norm1: GpuLayerNorm::upload(ctx, &format!("{p}.norm1"), &l.norm1),
                        norm2: GpuLayerNorm::upload(ctx, &format!("{p}.norm2"), &l.norm2),
                    })
                })
                .collect::<Result<Vec<_>>>()?;
            let pe: Vec<f32> = mdm.pe.iter().copied().collect();
            Ok(Self {
                pose_embedding: GpuLinear::upload(
                    ctx,
                    "input_process.poseEmbedding",
                    &mdm.input_process.pose_embedding,
                )?,
                time_embed_0: GpuLinear::upload(ctx, "embed_timestep.time_embed.0", &mdm.embed_timestep.time_embed_0)?,
                time_embed_2: GpuLinear::upload(ctx, "embed_timestep.time_embed.2", &mdm.embed_timestep.time_embed_2)?,
                embed_prosody: GpuLinear::upload(ctx, "embed_prosody", &mdm.embed_prosody)?,
                embed_frames: mdm
                    .embed_frames
                    .as_ref()
                    .map(|l| GpuLinear::upload(ctx, "embed_frames", l))
                    .transpose()?,
                layers,
                pose_final: GpuLinear::upload(ctx, "output_process.poseFinal", &mdm.output_process.pose_final)?,
                pe: ctx.storage_init("pe", &pe),
                pe_rows: mdm.pe.nrows(),
                bytes: (mdm.n_params() + mdm.pe.len()) as u64 * 4,
                cfg,
            })
        })?
    }

    /// Width of one attention head.
    pub fn head_dim(&self) -> usize {
        self.cfg.latent_dim / self.cfg.num_heads
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn relayout_is_transpose_with_rows_padded_to_vec4() {
        let w = ndarray::array![[1.0f32, 2.0, 3.0], [4.0, 5.0, 6.0]]; // [out 2, in 3]
        #[rustfmt::skip]
        let want = vec![
            1.0, 4.0, 0.0, 0.0,
            2.0, 5.0, 0.0, 0.0,
            3.0, 6.0, 0.0, 0.0,
        ];
        assert_eq!(relayout_linear(w.view()), want);
        let t = w.t(); // a non-standard-layout view works too: [out 3, in 2]
        assert_eq!(relayout_linear(t), vec![1.0, 2.0, 3.0, 0.0, 4.0, 5.0, 6.0, 0.0]);
        // out already a multiple of 4: a plain transpose
        let w4 = ndarray::Array2::from_shape_fn((4, 2), |(o, i)| (o * 2 + i) as f32);
        assert_eq!(relayout_linear(w4.view()), vec![0.0, 2.0, 4.0, 6.0, 1.0, 3.0, 5.0, 7.0]);
    }
}
