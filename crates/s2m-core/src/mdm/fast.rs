//! The fast path ([`Mdm::forward`], [`Mdm::forward_into`] and their variants): the same forward with `ops::gemm` and the fused passes of `ops`, on
//! FEATURE-MAJOR activations `Xᵀ [features, B·L]` (tokens contiguous, sequence b in columns
//! b·L..(b+1)·L). Every Linear is then `Yᵀ = W · Xᵀ` with W as stored (`[out, in]`), which the
//! GEMM reads along its contiguous axis; attention scores are kept `[keys, queries]`.
//!
//! Threads split each layer three ways: (A) the QKV projection by token blocks; (B) attention by
//! (sequence, head) pairs, each needing only its sequence's K and V; (C) out_proj + residual +
//! norm1, linear1 + GELU, linear2 + residual + norm2 by token blocks. A block is about
//! B·L / threads tokens (at most 384, at least 16: [`token_block`]). The GEMM's per-element order
//! does not depend on where the tokens are cut into such blocks (`ops::gemm`), and attention's
//! partition does not involve the thread count, so neither does the result.

use ndarray::{Array1, Array2, Array3, ArrayView1, ArrayView2, ArrayView3, ArrayViewMut2, Axis, s};
use rayon::prelude::*;

use super::workspace::fit;
use super::{Mdm, MdmTrace, TransformerEncoderLayer, Workspace, shape_err};
use crate::error::{Error, Result};
use crate::ops::{self, Accum, Linear};

impl Mdm {
    /// Predict x0 `[B, N, motion_dim]` for `x_t [B, N, motion_dim]` at diffusion step `t`
    /// (an ORIGINAL timestep index, shared by the batch) and `prosody [B, prosody_dim]` (a zero
    /// row is the null condition). Needs 1 ≤ N ≤ max_len - 1, t < max_len, finite inputs. For
    /// a model without frame features (a model with them needs [`Mdm::forward_with_frames`]).
    ///
    /// The fast path ([`Mdm::forward_into`] with fresh buffers); [`Mdm::forward_reference`] is
    /// the readable one it is tested against.
    pub fn forward(&self, x_t: ArrayView3<f32>, t: usize, prosody: ArrayView2<f32>) -> Result<Array3<f32>> {
        self.forward_with_frames(x_t, t, prosody, None)
    }

    /// [`Mdm::forward`] with the frame embedding `frame_emb [B, N, d]` of each sequence
    /// ([`Mdm::frame_embedding`]; `embed_frames.bias` on every frame of a null row): required
    /// for a model with frame features, `None` for one without (an error otherwise).
    pub fn forward_with_frames(
        &self,
        x_t: ArrayView3<f32>,
        t: usize,
        prosody: ArrayView2<f32>,
        frame_emb: Option<ArrayView3<f32>>,
    ) -> Result<Array3<f32>> {
        let mut out = Array3::<f32>::zeros(x_t.raw_dim());
        let slice = out
            .as_slice_mut()
            .ok_or_else(|| Error::Internal("denoiser: non-contiguous output".into()))?;
        self.forward_into_with_frames(&mut Workspace::default(), x_t, t, prosody, frame_emb, slice)?;
        Ok(out)
    }

    /// The frame embedding `embed_frames(f) [B, N, d]` of raw frame features
    /// `feats [B, N, frame_dim]` (what [`Mdm::forward_with_frames`] adds to each frame; computed
    /// once per sampling call, not per step). The null (unconditional) branch's features are
    /// zero, so its rows are `embed_frames.bias` on every frame: build them from the bias. An
    /// error for a model without frame features, a wrong shape or a non-finite value.
    pub fn frame_embedding(&self, feats: ArrayView3<f32>) -> Result<Array3<f32>> {
        let lin = self.embed_frames.as_ref().ok_or_else(|| {
            Error::InvalidArgument("denoiser: this model has no frame features (denoiser.frame_dim = 0)".into())
        })?;
        let (b, n, f) = feats.dim();
        if f != self.cfg.frame_dim {
            return Err(Error::InvalidArgument(format!(
                "denoiser: frame features have shape {:?}, expected [B, N, {}] (denoiser.frame_dim)",
                feats.shape(),
                self.cfg.frame_dim
            )));
        }
        if let Some(i) = feats.iter().position(|v| !v.is_finite()) {
            return Err(Error::NonFinite(format!(
                "denoiser input frame features[{}, {}, {}]",
                i / (n * f).max(1),
                (i / f.max(1)) % n.max(1),
                i % f.max(1)
            )));
        }
        let d = self.cfg.latent_dim;
        let rows = feats
            .to_shape(((b * n, f), ndarray::Order::RowMajor))
            .map_err(shape_err)?;
        let mut out = vec![0f32; b * n * d];
        linear_rows(&mut out, rows.view(), lin)?;
        Array3::from_shape_vec((b, n, d), out).map_err(shape_err)
    }

    /// [`Mdm::forward`] into `out` (`B·N·motion_dim` values, `[B, N, motion_dim]` row-major),
    /// with every intermediate in `ws`: once `ws` has seen a batch of this size, a call allocates
    /// nothing of its own (the GEMM crate takes a packing buffer per product). The work is split
    /// between the threads of the current rayon pool (the global one, capped by
    /// `RAYON_NUM_THREADS`, or the pool of a caller's `ThreadPool::install`); the result does not
    /// depend on the thread count.
    pub fn forward_into(
        &self,
        ws: &mut Workspace,
        x_t: ArrayView3<f32>,
        t: usize,
        prosody: ArrayView2<f32>,
        out: &mut [f32],
    ) -> Result<()> {
        self.forward_into_with_frames(ws, x_t, t, prosody, None, out)
    }

    /// [`Mdm::forward_into`] with the frame embedding `frame_emb [B, N, d]` (as
    /// [`Mdm::forward_with_frames`]).
    pub fn forward_into_with_frames(
        &self,
        ws: &mut Workspace,
        x_t: ArrayView3<f32>,
        t: usize,
        prosody: ArrayView2<f32>,
        frame_emb: Option<ArrayView3<f32>>,
        out: &mut [f32],
    ) -> Result<()> {
        self.check_inputs(x_t, t, prosody, frame_emb)?;
        if out.len() != x_t.len() {
            return Err(Error::InvalidArgument(format!(
                "denoiser: output buffer of {} values for x_t of shape {:?}",
                out.len(),
                x_t.shape()
            )));
        }
        self.run_fast(ws, x_t, t, prosody, frame_emb, out, None)
    }

    /// One sequence (`x_t [N, motion_dim]`, `prosody [prosody_dim]`), returning the intermediates
    /// (of the fast path, as [`Mdm::forward`]).
    pub fn forward_traced(&self, x_t: ArrayView2<f32>, t: usize, prosody: ArrayView1<f32>) -> Result<MdmTrace> {
        self.forward_traced_with_frames(x_t, t, prosody, None)
    }

    /// [`Mdm::forward_traced`] with the sequence's frame embedding `frame_emb [N, d]` (as
    /// [`Mdm::forward_with_frames`]; `MdmTrace::input` then includes it).
    pub fn forward_traced_with_frames(
        &self,
        x_t: ArrayView2<f32>,
        t: usize,
        prosody: ArrayView1<f32>,
        frame_emb: Option<ArrayView2<f32>>,
    ) -> Result<MdmTrace> {
        let x3 = x_t.insert_axis(Axis(0));
        let p2 = prosody.insert_axis(Axis(0));
        let f3 = frame_emb.map(|f| f.insert_axis(Axis(0)));
        self.check_inputs(x3, t, p2, f3)?;
        let d = self.cfg.latent_dim;
        let mut trace = MdmTrace {
            time_emb: Array1::zeros(d),
            token: Array1::zeros(d),
            input: Array2::zeros((0, d)),
            layers: Vec::new(),
            x0: Array2::zeros((0, 0)),
        };
        let mut x0 = Array2::<f32>::zeros(x_t.raw_dim());
        let slice = x0
            .as_slice_mut()
            .ok_or_else(|| Error::Internal("denoiser: non-contiguous output".into()))?;
        self.run_fast(&mut Workspace::default(), x3, t, p2, f3, slice, Some(&mut trace))?;
        trace.x0 = x0;
        Ok(trace)
    }
}

fn mat(s: &[f32], rows: usize, cols: usize) -> Result<ArrayView2<'_, f32>> {
    ArrayView2::from_shape((rows, cols), s).map_err(shape_err)
}

fn mat_mut(s: &mut [f32], rows: usize, cols: usize) -> Result<ArrayViewMut2<'_, f32>> {
    ArrayViewMut2::from_shape((rows, cols), s).map_err(shape_err)
}

/// A contiguous 1-D parameter (bias, γ, β) as a slice.
fn sl<'a>(a: &'a Array1<f32>, what: &str) -> Result<&'a [f32]> {
    a.as_slice()
        .ok_or_else(|| Error::InvalidArgument(format!("denoiser: {what} is not contiguous")))
}

/// Token-major `y [rows, out] = x [rows, in] · wᵀ + b` on the calling thread (the small products:
/// time MLP, prosody embedding, poseFinal).
fn linear_rows(y: &mut [f32], x: ArrayView2<f32>, lin: &Linear) -> Result<()> {
    let rows = x.nrows();
    ops::gemm(mat_mut(y, rows, lin.weight.nrows())?, x, lin.weight.t(), Accum::Replace)?;
    ops::add_bias_rows(y, sl(&lin.bias, "a Linear bias")?);
    Ok(())
}

/// The smallest token block but one covering all tokens (see `ops::gemm` on splitting rows).
const MIN_BLOCK: usize = 16;
/// The widest token block: past this the GEMM gets slower (cache), so even one thread cuts
/// (measured: 602 tokens as one product ~157 GFLOP/s, as two ~170).
const MAX_BLOCK: usize = 384;

/// Tokens per block for `threads` threads: `tokens / threads` or less (≤ [`MAX_BLOCK`]), every
/// block (the last included) at least [`MIN_BLOCK`] unless one block takes all tokens.
fn token_block(tokens: usize, threads: usize) -> usize {
    let mut blocks = threads.max(tokens.div_ceil(MAX_BLOCK)).min(tokens / MIN_BLOCK).max(1);
    loop {
        let block = tokens.div_ceil(blocks);
        let last = tokens - (tokens.div_ceil(block) - 1) * block;
        if blocks == 1 || last >= MIN_BLOCK {
            return block;
        }
        blocks -= 1;
    }
}

/// Queries per attention work item: a (sequence, head) pair takes its queries in equal chunks of
/// at most this many (a fixed partition, so the thread count does not change a bit).
const MAX_QUERY_CHUNK: usize = 512;

impl Mdm {
    /// The fast forward on checked inputs, x0 into `out` (`[B·N, motion_dim]`).
    #[allow(clippy::too_many_arguments)]
    fn run_fast(
        &self,
        ws: &mut Workspace,
        x_t: ArrayView3<f32>,
        t: usize,
        prosody: ArrayView2<f32>,
        frame_emb: Option<ArrayView3<f32>>,
        out: &mut [f32],
        mut trace: Option<&mut MdmTrace>,
    ) -> Result<()> {
        let (b, n, m) = x_t.dim();
        let d = self.cfg.latent_dim;
        let l = n + 1;
        let tokens = b * l;

        // Condition tokens: time_embed.2(silu(time_embed.0(pe[t]))) + embed_prosody(e_b).
        let small = fit(&mut ws.small, (2 + b) * d);
        let (hid, rest) = small.split_at_mut(d);
        let (temb, cond) = rest.split_at_mut(d);
        let te = &self.embed_timestep;
        linear_rows(hid, self.pe.row(t).insert_axis(Axis(0)), &te.time_embed_0)?;
        hid.iter_mut().for_each(|v| *v = ops::silu(*v));
        linear_rows(temb, mat(hid, 1, d)?, &te.time_embed_2)?;
        linear_rows(cond, prosody, &self.embed_prosody)?;
        ops::add_bias_rows(cond, temb);

        // Sequence b: [token_b, poseEmbedding(x_t[b]) (+ femb[b])] + pe[0..L], one sequence per
        // task; the frame embedding joins the pose embedding before pe, as in the reference.
        let pose = &self.input_process.pose_embedding;
        let pose_bias = sl(&pose.bias, "poseEmbedding.bias")?;
        let pe = self.pe.view();
        let cond = &*cond;
        let mut xt = mat_mut(fit(&mut ws.x, d * tokens), d, tokens)?;
        xt.axis_chunks_iter_mut(Axis(1), l)
            .into_par_iter()
            .enumerate()
            .try_for_each(|(i, mut seq)| -> Result<()> {
                let frames = seq.slice_mut(s![.., 1..]);
                ops::gemm(
                    frames,
                    pose.weight.view(),
                    x_t.index_axis(Axis(0), i).t(),
                    Accum::Replace,
                )?;
                ops::add_feature_bias(seq.slice_mut(s![.., 1..]), pose_bias);
                if let Some(fe) = frame_emb {
                    // + femb[i]ᵀ, in tiles of 16 frames (femb is token-major)
                    let fe = fe.index_axis(Axis(0), i);
                    for j0 in (0..l - 1).step_by(16) {
                        let j1 = (j0 + 16).min(l - 1);
                        let mut tile = seq.slice_mut(s![.., 1 + j0..1 + j1]);
                        tile += &fe.slice(s![j0..j1, ..]).t();
                    }
                }
                seq.column_mut(0).assign(&ArrayView1::from(&cond[i * d..(i + 1) * d]));
                // + pe[0..L]ᵀ, in tiles of 16 tokens (pe is token-major)
                for j0 in (0..l).step_by(16) {
                    let j1 = (j0 + 16).min(l);
                    let mut tile = seq.slice_mut(s![.., j0..j1]);
                    tile += &pe.slice(s![j0..j1, ..]).t();
                }
                Ok(())
            })?;
        if let Some(tr) = trace.as_deref_mut() {
            tr.time_emb = Array1::from(temb.to_vec());
            tr.token = Array1::from(cond[..d].to_vec());
            tr.input = xt.t().as_standard_layout().into_owned();
        }

        let block = token_block(tokens, rayon::current_num_threads());
        for layer in &self.layers {
            encoder_layer(layer, ws, tokens, l, block)?;
            if let Some(tr) = trace.as_deref_mut() {
                tr.layers
                    .push(mat(&ws.x, d, tokens)?.t().as_standard_layout().into_owned());
            }
        }

        // Drop the condition token; poseFinal on each sequence's frames.
        let fin = &self.output_process.pose_final;
        let xt = mat(&ws.x, d, tokens)?;
        out.par_chunks_mut(n * m)
            .zip(xt.axis_chunks_iter(Axis(1), l).into_par_iter())
            .try_for_each(|(o, seq)| linear_rows(o, seq.slice(s![.., 1..]).t(), fin))
    }
}

/// One post-norm encoder layer on `ws.x` (`Xᵀ [d, tokens]`, sequences of `l` tokens), in place,
/// the token-wise stages in blocks of `block` tokens (see the section comment).
fn encoder_layer(
    layer: &TransformerEncoderLayer,
    ws: &mut Workspace,
    tokens: usize,
    l: usize,
    block: usize,
) -> Result<()> {
    let sa = &layer.self_attn;
    let (d3, d) = sa.in_proj_weight.dim();
    let heads = sa.num_heads;
    if heads == 0 || !d.is_multiple_of(heads) || d3 != 3 * d {
        return Err(Error::Config(format!(
            "denoiser: {heads} heads for in_proj_weight of shape [{d3}, {d}]"
        )));
    }
    let hd = d / heads;
    let window = sa.window;
    let ff = layer.linear1.weight.nrows();
    let scale = 1.0 / (hd as f32).sqrt();
    let in_bias = sl(&sa.in_proj_bias, "in_proj_bias")?;
    let (out_b, l1_b, l2_b) = (
        sl(&sa.out_proj.bias, "out_proj.bias")?,
        sl(&layer.linear1.bias, "linear1.bias")?,
        sl(&layer.linear2.bias, "linear2.bias")?,
    );
    let (n1, n2) = (&layer.norm1, &layer.norm2);
    let (n1_g, n1_b, n2_g, n2_b) = (
        sl(&n1.weight, "norm1.weight")?,
        sl(&n1.bias, "norm1.bias")?,
        sl(&n2.weight, "norm2.weight")?,
        sl(&n2.bias, "norm2.bias")?,
    );

    // (A) Qᵀ Kᵀ Vᵀ = in_proj_weight · Xᵀ + in_proj_bias, by token blocks
    let mut qkv = mat_mut(fit(&mut ws.qkv, 3 * d * tokens), 3 * d, tokens)?;
    let xt = mat(&ws.x, d, tokens)?;
    qkv.axis_chunks_iter_mut(Axis(1), block)
        .into_par_iter()
        .zip(xt.axis_chunks_iter(Axis(1), block).into_par_iter())
        .try_for_each(|(mut q, xb)| -> Result<()> {
            ops::gemm(q.view_mut(), sa.in_proj_weight.view(), xb, Accum::Replace)?;
            ops::add_feature_bias(q, in_bias);
            Ok(())
        })?;
    let qkv = qkv.view();

    // (B) attention, one work item per (sequence, head): for its queries, in chunks,
    // Sᵀ = K · Qᵀ [keys, queries], P = softmax over keys of scale·Sᵀ, Oᵀ = Vᵀ · Pᵀ into that
    // head's rows of the sequence's columns
    let seqs = tokens / l;
    let qc = l.div_ceil(l.div_ceil(MAX_QUERY_CHUNK));
    let mut attn = mat_mut(fit(&mut ws.attn, d * tokens), d, tokens)?;
    let scores = fit(&mut ws.scores, seqs * heads * l * qc);
    let col_max = fit(&mut ws.col_max, seqs * heads * qc);
    let col_sum = fit(&mut ws.col_sum, seqs * heads * qc);
    attn.axis_chunks_iter_mut(Axis(1), l)
        .into_par_iter()
        .zip(scores.par_chunks_mut(heads * l * qc))
        .zip(col_max.par_chunks_mut(heads * qc))
        .zip(col_sum.par_chunks_mut(heads * qc))
        .enumerate()
        .try_for_each(|(seq, (((mut a_seq, s_seq), mx_seq), sum_seq))| -> Result<()> {
            let t0 = seq * l;
            a_seq
                .axis_chunks_iter_mut(Axis(0), hd)
                .into_par_iter()
                .zip(s_seq.par_chunks_mut(l * qc))
                .zip(mx_seq.par_chunks_mut(qc))
                .zip(sum_seq.par_chunks_mut(qc))
                .enumerate()
                .try_for_each(|(h, (((mut o, p), mx), sum))| -> Result<()> {
                    let r = h * hd;
                    let kt = qkv.slice(s![d + r..d + r + hd, t0..t0 + l]);
                    let vt = qkv.slice(s![2 * d + r..2 * d + r + hd, t0..t0 + l]);
                    let mut q0 = 0;
                    while q0 < l {
                        let nq = qc.min(l - q0);
                        let p = &mut p[..l * nq];
                        let qt = qkv.slice(s![r..r + hd, t0 + q0..t0 + q0 + nq]);
                        ops::gemm(mat_mut(p, l, nq)?, kt.t(), qt, Accum::Replace)?;
                        ops::band_fill_columns(p, nq, q0, window, f32::NEG_INFINITY);
                        ops::scaled_softmax_columns(p, nq, scale, mx, sum);
                        ops::band_fill_columns(p, nq, q0, window, 0.0);
                        ops::gemm(o.slice_mut(s![.., q0..q0 + nq]), vt, mat(p, l, nq)?, Accum::Replace)?;
                        q0 += nq;
                    }
                    Ok(())
                })
        })?;

    // (C) the rest of the layer, by token blocks
    let attn = mat(&ws.attn, d, tokens)?;
    let mut xt = mat_mut(&mut ws.x[..d * tokens], d, tokens)?;
    let mut hidden = mat_mut(fit(&mut ws.hidden, ff * tokens), ff, tokens)?;
    let stats = fit(&mut ws.norm_stats, 2 * tokens);
    xt.axis_chunks_iter_mut(Axis(1), block)
        .into_par_iter()
        .zip(attn.axis_chunks_iter(Axis(1), block).into_par_iter())
        .zip(hidden.axis_chunks_iter_mut(Axis(1), block).into_par_iter())
        .zip(stats.par_chunks_mut(2 * block))
        .try_for_each(|(((mut xb, ab), mut hb), st)| -> Result<()> {
            // x = norm1(x + out_proj(attn))
            ops::gemm(xb.view_mut(), sa.out_proj.weight.view(), ab, Accum::Add)?;
            ops::feature_bias_layer_norm(xb.view_mut(), out_b, n1_g, n1_b, n1.eps, st);
            // x = norm2(x + linear2(gelu(linear1(x))))  (exact erf GELU)
            ops::gemm(hb.view_mut(), layer.linear1.weight.view(), xb.view(), Accum::Replace)?;
            ops::feature_bias_gelu(hb.view_mut(), l1_b);
            ops::gemm(xb.view_mut(), layer.linear2.weight.view(), hb.view(), Accum::Add)?;
            ops::feature_bias_layer_norm(xb, l2_b, n2_g, n2_b, n2.eps, st);
            Ok(())
        })
}

#[cfg(test)]
mod tests {
    use super::super::tests::inputs;
    use super::*;
    use crate::testing::{assert_rel_l2, denoiser_config, random_mdm};

    #[test]
    fn fast_forward_matches_reference() {
        // Odd sizes: head dim 12, 38 tokens per sequence, 3 sequences (blocks cut sequences).
        let mdm = random_mdm(denoiser_config(48, 4, 2, 80, 24), 3);
        let (x, p) = inputs(3, 37, 24);
        let fast = mdm.forward(x.view(), 321, p.view()).unwrap();
        let reference = mdm.forward_reference(x.view(), 321, p.view()).unwrap();
        // rel L2 1e-6: the same maths in another summation order (SPEC §9 allows 1e-5 vs torch)
        assert_rel_l2(
            "fast vs reference forward",
            fast.as_slice().unwrap(),
            reference.as_slice().unwrap(),
            fast.shape(),
            1e-6,
        );
    }

    #[test]
    fn banded_fast_forward_matches_reference_and_is_local() {
        // 70 frames cut into query chunks and token blocks; windows 1, 5 and one past the length.
        for window in [1, 5, 80] {
            let mut cfg = denoiser_config(48, 4, 1, 80, 24);
            cfg.attn_window = window;
            let mdm = random_mdm(cfg, 6);
            let (x, p) = inputs(2, 70, 24);
            let fast = mdm.forward(x.view(), 123, p.view()).unwrap();
            let reference = mdm.forward_reference(x.view(), 123, p.view()).unwrap();
            // rel L2 1e-6, as the full-attention comparison above
            assert_rel_l2(
                &format!("banded (window {window}) fast vs reference"),
                fast.as_slice().unwrap(),
                reference.as_slice().unwrap(),
                fast.shape(),
                1e-6,
            );
            // One layer: frame i reads only frames within the window and the condition token
            // (whose layer input does not depend on the frames), so moving frame 40 leaves
            // every frame farther than `window` from it bit-identical, and moves the others.
            let mut x2 = x.clone();
            x2.slice_mut(s![.., 39, ..]).mapv_inplace(|v| v + 1.0); // frame 40 = token 40
            for (name, out) in [
                ("fast", mdm.forward(x2.view(), 123, p.view()).unwrap()),
                ("reference", mdm.forward_reference(x2.view(), 123, p.view()).unwrap()),
            ] {
                let base = if name == "fast" { &fast } else { &reference };
                for f in 0..70 {
                    let same = out.slice(s![.., f, ..]) == base.slice(s![.., f, ..]);
                    let far = (f + 1usize).abs_diff(40) > window;
                    assert_eq!(same, far, "{name}, window {window}: frame {} changed: {}", f + 1, !same);
                }
            }
        }
    }

    #[test]
    fn frame_embedding_joins_the_pose_embedding_before_pe() {
        use crate::testing::{Rng, frame_denoiser_config};
        // 37 frames (three 16-frame tiles, the last partial), 3 sequences, 6 feature values.
        let mdm = random_mdm(frame_denoiser_config(48, 4, 2, 80, 24, "mfa+energy", 6), 3);
        let fd = mdm.cfg.frame_dim;
        let (x, p) = inputs(3, 37, 24);
        let feats = Rng::new(9).a3(3, 37, fd, 1.0);
        let femb = mdm.frame_embedding(feats.view()).unwrap();
        assert_eq!(femb.dim(), (3, 37, 48));
        // embed_frames(f) row by row, the reference Linear
        let lin = mdm.embed_frames.as_ref().unwrap();
        let want = lin.forward(feats.to_shape((3 * 37, fd)).unwrap().view());
        assert_rel_l2(
            "frame_embedding vs Linear::forward",
            femb.as_standard_layout().as_slice().unwrap(),
            want.as_slice().unwrap(),
            &[3, 37, 48],
            1e-6,
        );
        let fast = mdm
            .forward_with_frames(x.view(), 321, p.view(), Some(femb.view()))
            .unwrap();
        let reference = mdm
            .forward_reference_with_frames(x.view(), 321, p.view(), Some(femb.view()))
            .unwrap();
        // rel L2 1e-6, as the comparison without frame features
        assert_rel_l2(
            "fast vs reference forward with frames",
            fast.as_slice().unwrap(),
            reference.as_slice().unwrap(),
            fast.shape(),
            1e-6,
        );
        // The traced path is the fast one, and its input is ((pose + femb) + pe) on the frames
        // and the unchanged token at position 0.
        let tr = mdm
            .forward_traced_with_frames(
                x.index_axis(Axis(0), 1),
                321,
                p.row(1),
                Some(femb.index_axis(Axis(0), 1)),
            )
            .unwrap();
        assert_eq!(tr.x0, fast.index_axis(Axis(0), 1));
        let pose = mdm.input_process.pose_embedding.forward(x.index_axis(Axis(0), 1));
        let plain = mdm.forward_traced(x.index_axis(Axis(0), 1), 321, p.row(1));
        assert!(plain.is_err(), "a frame model needs its frame embedding");
        for n in [0, 17, 36] {
            for c in [0, 20, 47] {
                let want = (pose[[n, c]] + femb[[1, n, c]]) + mdm.pe[[n + 1, c]];
                assert!((tr.input[[n + 1, c]] - want).abs() <= 1e-5, "frame {n} channel {c}");
            }
        }
        // A zero feature row embeds to exactly embed_frames.bias (the null frame).
        let zero = mdm.frame_embedding(Array3::zeros((1, 2, fd)).view()).unwrap();
        for row in zero.index_axis(Axis(0), 0).rows() {
            assert_eq!(row, lin.bias);
        }
        // The frame embedding moves the output; the batch's rows stay independent.
        let moved = mdm
            .forward_with_frames(x.view(), 321, p.view(), Some((&femb * 0.5).view()))
            .unwrap();
        assert!(moved.index_axis(Axis(0), 0) != fast.index_axis(Axis(0), 0));
        let single = mdm
            .forward_with_frames(
                x.slice(s![2..3, .., ..]),
                321,
                p.slice(s![2..3, ..]),
                Some(femb.slice(s![2..3, .., ..])),
            )
            .unwrap();
        assert_eq!(single.index_axis(Axis(0), 0), fast.index_axis(Axis(0), 2));
    }

    #[test]
    fn result_does_not_depend_on_thread_count() {
        let mdm = random_mdm(denoiser_config(64, 4, 2, 96, 16), 4);
        let (x, p) = inputs(2, 45, 16);
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            pool.install(|| mdm.forward(x.view(), 7, p.view()).unwrap())
        };
        let one = run(1);
        for threads in [2, 3, 5] {
            assert_eq!(run(threads), one, "{threads} threads");
        }
    }

    #[test]
    fn token_blocks_are_balanced_and_never_small() {
        for tokens in 1..1500 {
            for threads in 1..20 {
                let block = token_block(tokens, threads);
                let n = tokens.div_ceil(block);
                let last = tokens - (n - 1) * block;
                let most = threads.max(tokens.div_ceil(MAX_BLOCK));
                assert!(n <= most, "{tokens} tokens, {threads} threads: {n} blocks");
                assert!(
                    n == 1 || last >= MIN_BLOCK,
                    "{tokens} tokens, {threads} threads: last {last}"
                );
                assert!(n > 1 || tokens < 2 * MIN_BLOCK || (threads == 1 && tokens <= MAX_BLOCK));
            }
        }
        assert_eq!(token_block(602, 2), 301);
        assert_eq!(token_block(602, 1), 301);
        assert_eq!(token_block(301, 1), 301);
    }

    #[test]
    fn workspace_is_reused_without_reallocation() {
        let mdm = random_mdm(denoiser_config(32, 2, 2, 64, 16), 5);
        let mut ws = Workspace::new();
        let (x, p) = inputs(2, 20, 16);
        let mut out = vec![0f32; x.len()];
        mdm.forward_into(&mut ws, x.view(), 3, p.view(), &mut out).unwrap();
        let ptrs = |ws: &Workspace| {
            [
                ws.x.as_ptr(),
                ws.qkv.as_ptr(),
                ws.hidden.as_ptr(),
                ws.scores.as_ptr(),
                ws.attn.as_ptr(),
            ]
        };
        let before = ptrs(&ws);
        mdm.forward_into(&mut ws, x.view(), 3, p.view(), &mut out).unwrap();
        assert_eq!(ptrs(&ws), before, "a second call of the same shape reallocated");
        assert_eq!(
            out.as_slice(),
            mdm.forward(x.view(), 3, p.view()).unwrap().as_slice().unwrap()
        );
        // a smaller batch in the same (larger) workspace gives the same result as a fresh one
        let (x1, p1) = inputs(1, 9, 16);
        let mut out1 = vec![0f32; x1.len()];
        mdm.forward_into(&mut ws, x1.view(), 3, p1.view(), &mut out1).unwrap();
        assert_eq!(
            out1.as_slice(),
            mdm.forward(x1.view(), 3, p1.view()).unwrap().as_slice().unwrap()
        );
        // a wrong output length is an error, not a panic
        assert!(mdm.forward_into(&mut ws, x.view(), 3, p.view(), &mut out1).is_err());
    }
}
