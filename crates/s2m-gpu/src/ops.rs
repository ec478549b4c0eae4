//! Single-kernel launches on host data — the GPU counterparts of [`s2m_core::ops`], used by
//! the parity tests and the performance report. Each call uploads its inputs, runs ONE
//! dispatch and reads the result back (so it is not how the sampler runs; see [`crate::forward`]).

use ndarray::{Array2, ArrayView1, ArrayView2};

use crate::kernels::{
    Act, AttentionParams, ElementwiseParams, FLAT_WG, Kernel, LayerNormParams, MatmulParams, StepParams, flat_groups,
};
use crate::weights::relayout_linear;
use crate::{Error, GpuContext, Result};

fn contiguous(a: ArrayView2<'_, f32>) -> Vec<f32> {
    a.iter().copied().collect()
}

/// Launch `kernel` once over `storages` (the last one is the output) and read `out_len`
/// values of buffer `read` back.
fn run_one<T: bytemuck::Pod>(
    ctx: &GpuContext,
    kernel: Kernel,
    params: &T,
    inputs: &[&[f32]],
    read: usize,
    out_len: usize,
    groups: [u32; 3],
) -> Result<Vec<f32>> {
    let bufs = ctx.scoped("single-kernel launch", || {
        let u = ctx.uniform("params", params);
        let bufs: Vec<wgpu::Buffer> = inputs.iter().map(|d| ctx.storage_init("input", d)).collect();
        let refs: Vec<&wgpu::Buffer> = bufs.iter().collect();
        let bg = ctx.kernels().bind(ctx.device(), kernel, &u, &refs);
        let mut enc = ctx
            .device()
            .create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("op") });
        ctx.kernels().encode(
            &mut enc,
            &[crate::kernels::Dispatch {
                kernel,
                bind_group: bg,
                groups,
            }],
        );
        ctx.submit(enc.finish());
        bufs
    })?;
    ctx.read_f32("op output", &bufs[read], 0, out_len)
}

/// `act(x · wᵀ + b)` for `x [m, in]`, `w [out, in]` (PyTorch layout, re-laid out here).
pub fn linear(
    ctx: &GpuContext,
    x: ArrayView2<'_, f32>,
    w: ArrayView2<'_, f32>,
    b: ArrayView1<'_, f32>,
    act: Act,
) -> Result<Array2<f32>> {
    let (m, k) = x.dim();
    let (n, k2) = w.dim();
    if k != k2 || b.len() != n {
        return Err(Error::InvalidArgument(format!(
            "linear: x {:?}, w {:?}, b {}",
            x.shape(),
            w.shape(),
            b.len()
        )));
    }
    let p = MatmulParams {
        m: m as u32,
        n: n as u32,
        k: k as u32,
        _pad: 0,
    };
    let y = vec![0f32; m * n];
    let out = run_one(
        ctx,
        Kernel::matmul(act, k),
        &p,
        &[&contiguous(x), &relayout_linear(w), &b.to_vec(), &y],
        3,
        m * n,
        ctx.kernels().matmul_groups(m, n),
    )?;
    Array2::from_shape_vec((m, n), out).map_err(|e| Error::InvalidArgument(e.to_string()))
}

/// Attention core for `qkv [seqs·len, 3d]` (in_proj output) → `[seqs·len, d]`, banded by
/// `window` as `s2m_core::ops::attention` (0: full attention).
pub fn attention(
    ctx: &GpuContext,
    qkv: ArrayView2<'_, f32>,
    seqs: usize,
    heads: usize,
    window: usize,
) -> Result<Array2<f32>> {
    let (rows, w3) = qkv.dim();
    if seqs == 0 || rows % seqs != 0 || w3 % 3 != 0 || (w3 / 3) % heads != 0 {
        return Err(Error::InvalidArgument(format!(
            "attention: qkv {:?}, {seqs} sequences, {heads} heads",
            qkv.shape()
        )));
    }
    let (d, len) = (w3 / 3, rows / seqs);
    let hd = d / heads;
    if hd > crate::kernels::MAX_HEAD_DIM {
        return Err(Error::Unsupported(format!("head width {hd}")));
    }
    let p = AttentionParams {
        seqs: seqs as u32,
        len: len as u32,
        heads: heads as u32,
        head_dim: hd as u32,
        scale: 1.0 / (hd as f32).sqrt(),
        window: u32::try_from(window).map_err(|_| Error::InvalidArgument(format!("attention: window {window}")))?,
        ..Default::default()
    };
    let out = run_one(
        ctx,
        Kernel::attention(len),
        &p,
        &[&contiguous(qkv), &vec![0f32; rows * d]],
        1,
        rows * d,
        [len as u32, heads as u32, seqs as u32],
    )?;
    Array2::from_shape_vec((rows, d), out).map_err(|e| Error::InvalidArgument(e.to_string()))
}

/// `LayerNorm(a + r)·γ + β` per row.
pub fn layer_norm_residual(
    ctx: &GpuContext,
    a: ArrayView2<'_, f32>,
    r: ArrayView2<'_, f32>,
    gamma: ArrayView1<'_, f32>,
    beta: ArrayView1<'_, f32>,
    eps: f32,
) -> Result<Array2<f32>> {
    let (rows, d) = a.dim();
    if r.dim() != (rows, d) || gamma.len() != d || beta.len() != d {
        return Err(Error::InvalidArgument("layer_norm_residual: shape mismatch".into()));
    }
    let p = LayerNormParams {
        rows: rows as u32,
        d: d as u32,
        eps,
        _pad: 0,
    };
    let out = run_one(
        ctx,
        Kernel::LayerNorm,
        &p,
        &[&contiguous(a), &contiguous(r), &gamma.to_vec(), &beta.to_vec()],
        0,
        rows * d,
        flat_groups(rows, 1),
    )?;
    Array2::from_shape_vec((rows, d), out).map_err(|e| Error::InvalidArgument(e.to_string()))
}

/// Element-wise erf / GELU / SiLU (`kernel` is [`Kernel::Erf`], [`Kernel::Gelu`] or [`Kernel::Silu`]).
pub fn elementwise(ctx: &GpuContext, kernel: Kernel, x: &[f32]) -> Result<Vec<f32>> {
    if !matches!(kernel, Kernel::Erf | Kernel::Gelu | Kernel::Silu) {
        return Err(Error::InvalidArgument(format!(
            "{kernel:?} is not an element-wise kernel"
        )));
    }
    let p = ElementwiseParams {
        len: x.len() as u32,
        ..Default::default()
    };
    run_one(ctx, kernel, &p, &[x], 0, x.len(), flat_groups(x.len(), FLAT_WG))
}

/// The CFG + step kernel on host data: `x0 [seqs, frames+1, dim]` (all positions), `z` and `x`
/// `[batch, frames, dim]`; returns the updated x.
pub fn step(ctx: &GpuContext, p: &StepParams, x0: &[f32], z: &[f32], x: &[f32]) -> Result<Vec<f32>> {
    let n = (p.batch * p.frames * p.dim) as usize;
    let seqs = if p.guided != 0 { 2 } else { 1 } * p.batch as usize;
    if z.len() != n || x.len() != n || x0.len() != seqs * (p.frames as usize + 1) * p.dim as usize {
        return Err(Error::InvalidArgument(
            "step: buffer lengths do not match the parameters".into(),
        ));
    }
    run_one(ctx, Kernel::Step, p, &[x0, z, x], 2, n, flat_groups(n, FLAT_WG))
}

/// The FMA-throughput probe: `groups · 256` invocations × `iters` iterations × 16 FLOP.
/// Returns seconds of device time measured on the host (submit → wait).
pub fn peak(ctx: &GpuContext, groups: u32, iters: u32) -> Result<f64> {
    let p = crate::kernels::PeakParams {
        iters,
        ..Default::default()
    };
    let n = (groups * FLAT_WG) as usize;
    let (u, out) = (ctx.uniform("peak params", &p), ctx.storage_zeroed("peak out", n));
    let bg = ctx.kernels().bind(ctx.device(), Kernel::Peak, &u, &[&out]);
    let d = crate::kernels::Dispatch {
        kernel: Kernel::Peak,
        bind_group: bg,
        groups: [groups, 1, 1],
    };
    ctx.wait()?;
    let t0 = std::time::Instant::now();
    ctx.scoped("peak", || {
        let mut enc = ctx
            .device()
            .create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("peak") });
        ctx.kernels().encode(&mut enc, std::slice::from_ref(&d));
        ctx.submit(enc.finish());
    })?;
    ctx.wait()?;
    Ok(t0.elapsed().as_secs_f64())
}
