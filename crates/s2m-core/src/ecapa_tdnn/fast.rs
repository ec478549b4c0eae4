//! The fast forward ([`EcapaTdnn::forward`], [`EcapaTdnn::forward_with`],
//! [`EcapaTdnn::forward_with_mfa`], [`EcapaTdnn::forward_traced`]).
//!
//! Activations are FEATURE-MAJOR `[C, F]` (channels × frames, row-major: PyTorch's `[1, C, F]`
//! without the batch), as in the denoiser's fast path (`mdm/fast.rs`): a Conv1d is then
//! `Y = W · cols` with W the stored `[out, in, k]` weight read as `[out, in·k]` (no re-layout) and
//! `cols [in·k, F]` the im2col of the input, row `c·k + j` = input channel c shifted by
//! `j·dilation - padding` frames (zeros outside); a 1×1 conv reads the input itself. A
//! Res2Net chunk is a block of rows, the concatenation for `mfa` is rows of one buffer, and the
//! TDNN's LayerNorm over channels is a column statistic, fused with the bias and the ReLU
//! (`ops::feature_bias_relu_layer_norm`) while the block is in cache.
//!
//! Threads: the frames are cut into blocks (`frame_block`), each block's im2col + GEMM +
//! epilogue one rayon task on the calling thread's `ops::gemm`; the time reductions (SE mean,
//! statistics pooling, softmax) go by channel rows. Threads split the output, never a reduction,
//! so the result does not depend on the thread count (tested).
//!
//! One re-association relative to the reference (and PyTorch): with global context, the pooling
//! TDNN sees `[x; mean; std]` where mean and std are constant over time, so their part of the
//! 1×1 conv, `W[:, C..3C] · [mean; std]`, is computed once (in f64) and added to the bias
//! instead of being multiplied at every frame (a third of that conv's work, ~8% of the
//! encoder's FLOPs at the base size). The module order is unchanged.

use ndarray::{Array1, Array2, ArrayView2, ArrayViewMut2, Axis, s};
use rayon::prelude::*;

use super::workspace::fit;
use super::{AttentiveStatisticsPooling, EcapaTdnn, EcapaTrace, EcapaWorkspace, SeRes2NetBlock, TdnnBlock};
use super::{l2_normalize, relu_inplace, shape_err};
use crate::error::{Error, Result};
use crate::ops::{self, Accum, Conv1d, LayerNorm};

impl EcapaTdnn {
    /// The embedding `[embed_dim]`, L2-normalised, of one clip's normalised fbank `[F, 80]`
    /// (after gcmvn). F = 0, a wrong width or a non-finite value is an error.
    ///
    /// The fast path with a fresh [`EcapaWorkspace`] (its buffers are allocated once per call,
    /// not per layer); threads: the current rayon pool.
    pub fn forward(&self, fbank_normed: ArrayView2<f32>) -> Result<Array1<f32>> {
        self.forward_with(&mut EcapaWorkspace::new(), fbank_normed)
    }

    /// [`Self::forward`] with buffers kept in `ws` between calls (no allocation once they have
    /// grown to the longest clip seen).
    pub fn forward_with(&self, ws: &mut EcapaWorkspace, fbank_normed: ArrayView2<f32>) -> Result<Array1<f32>> {
        self.check_input(fbank_normed)?;
        self.run_fast(ws, fbank_normed, None)
    }

    /// [`Self::forward_with`], also returning the `mfa` layer's output `[C, F]` (channels-first,
    /// before attentive statistics pooling) of the same pass: the frame-level features of
    /// `crate::frame_features`. The embedding is bit-identical to [`Self::forward_with`]'s; the
    /// only extra work is one copy of `[C, F]` out of the workspace.
    pub fn forward_with_mfa(
        &self,
        ws: &mut EcapaWorkspace,
        fbank_normed: ArrayView2<f32>,
    ) -> Result<(Array1<f32>, Array2<f32>)> {
        self.check_input(fbank_normed)?;
        let embedding = self.run_fast(ws, fbank_normed, None)?;
        let (c, f) = (self.mfa.conv.weight.dim().0, fbank_normed.nrows());
        let mfa = ws
            .mfa
            .get(..c * f)
            .ok_or_else(|| Error::Internal("prosody encoder: mfa buffer shorter than [C, F]".into()))?;
        let mfa = Array2::from_shape_vec((c, f), mfa.to_vec()).map_err(shape_err)?;
        Ok((embedding, mfa))
    }

    /// [`Self::forward`], also returning the intermediates (fixture keys), of the fast path.
    pub fn forward_traced(&self, fbank_normed: ArrayView2<f32>) -> Result<EcapaTrace> {
        self.check_input(fbank_normed)?;
        let mut trace = EcapaTrace::empty();
        trace.embedding = self.run_fast(&mut EcapaWorkspace::new(), fbank_normed, Some(&mut trace))?;
        Ok(trace)
    }
}

fn mat(s: &[f32], rows: usize, cols: usize) -> Result<ArrayView2<'_, f32>> {
    ArrayView2::from_shape((rows, cols), s).map_err(shape_err)
}

fn mat_mut(s: &mut [f32], rows: usize, cols: usize) -> Result<ArrayViewMut2<'_, f32>> {
    ArrayViewMut2::from_shape((rows, cols), s).map_err(shape_err)
}

/// A contiguous 1-D parameter as a slice.
fn sl<'a>(a: &'a Array1<f32>, what: &str) -> Result<&'a [f32]> {
    a.as_slice()
        .ok_or_else(|| Error::InvalidArgument(format!("prosody encoder: {what} is not contiguous")))
}

/// The smallest frame block but one covering all frames (see `ops::gemm` on splitting).
const MIN_BLOCK: usize = 16;
/// The widest frame block (as the denoiser's `MAX_BLOCK`: wider gets slower, cache).
const MAX_BLOCK: usize = 384;

/// Blocks are rounded up to a multiple of this where that keeps their number: the GEMM's
/// AVX-512 micro-kernel covers 64 frames (4 × 16 lanes) by 6 channels, so a block of 250 frames
/// leaves a 58-frame tail on the narrower edge kernels at every conv (measured ~2% of the
/// encoder at 1 thread, on a loaded machine: 83.0–84.7 ms against 85.4–92.3 ms).
const ALIGN: usize = 64;

/// Frames per block for `threads` threads: a multiple of `threads` blocks (so none idles at
/// the end), each ≤ [`MAX_BLOCK`] where possible and ≥ [`MIN_BLOCK`] unless one block takes all,
/// rounded up to a multiple of [`ALIGN`] when the number of blocks stays the same.
fn frame_block(frames: usize, threads: usize) -> usize {
    let threads = threads.max(1);
    let last = |block: usize| frames - (frames.div_ceil(block) - 1) * block;
    let want = frames.div_ceil(MAX_BLOCK).div_ceil(threads) * threads;
    let mut blocks = want.min(frames / MIN_BLOCK).max(1);
    loop {
        let block = frames.div_ceil(blocks).max(1);
        let aligned = block.div_ceil(ALIGN) * ALIGN;
        if frames.div_ceil(aligned) == blocks && (blocks == 1 || last(aligned) >= MIN_BLOCK) {
            return aligned.min(frames.max(1));
        }
        if blocks == 1 || last(block) >= MIN_BLOCK {
            return block;
        }
        blocks -= 1;
    }
}

/// What follows a conv's GEMM on each block.
#[derive(Clone, Copy)]
enum Epilogue<'a> {
    /// `+ bias`.
    Bias(&'a [f32]),
    /// `LayerNorm(ReLU(· + bias))` (a `TDNNBlock`), then `tanh` when asked (pooling attention).
    Tdnn {
        bias: &'a [f32],
        norm: &'a LayerNorm,
        tanh: bool,
    },
}

/// Geometry of one conv on `frames` frames split into blocks of `block`.
#[derive(Clone, Copy)]
struct Plan {
    frames: usize,
    block: usize,
}

impl Plan {
    fn blocks(&self) -> usize {
        self.frames.div_ceil(self.block)
    }
}

/// Feature-major conv: `y [out, F] = epilogue(W · cols(x))` for `x [in, F]`, with
/// `w [out, in, k]` read as `[out, in·k]` (`w2`, the caller's view: the stored weight, or a
/// column slice of it) and taps `k`, `dilation`, `padding` (frame count kept). For k = 1 the
/// GEMM reads `x` itself; otherwise each block builds its im2col slab in `cols`.
#[allow(clippy::too_many_arguments)]
fn conv_fm(
    w2: ArrayView2<f32>,
    k: usize,
    dilation: usize,
    padding: usize,
    epi: Epilogue,
    x: ArrayView2<f32>,
    mut y: ArrayViewMut2<f32>,
    cols: &mut Vec<f32>,
    stats: &mut Vec<f64>,
    plan: Plan,
) -> Result<()> {
    let (c_in, f) = x.dim();
    let (c_out, kin) = w2.dim();
    if kin != c_in * k || y.dim() != (c_out, f) || f != plan.frames || dilation * (k.max(1) - 1) != 2 * padding {
        return Err(Error::InvalidArgument(format!(
            "prosody encoder: conv of weight [{c_out}, {kin}] (k {k}, dilation {dilation}, padding {padding}) on [{c_in}, {f}] into {:?}",
            y.shape()
        )));
    }
    let block = plan.block;
    let nblocks = plan.blocks();
    let stats = fit(stats, 2 * block * nblocks);
    let cols = if k == 1 {
        fit(cols, 0)
    } else {
        fit(cols, kin * block * nblocks)
    };
    let slab = if k == 1 { 0 } else { kin * block };
    let run_block =
        |(bi, (mut yb, st)): (usize, (ArrayViewMut2<f32>, &mut [f64])), slab_buf: &mut [f32]| -> Result<()> {
            let t0 = bi * block;
            let nb = yb.ncols();
            if k == 1 {
                ops::gemm(yb.view_mut(), w2, x.slice(s![.., t0..t0 + nb]), Accum::Replace)?;
            } else {
                let mut cb = mat_mut(&mut slab_buf[..kin * nb], kin, nb)?;
                im2col_block(x, &mut cb, k, dilation, padding, t0);
                ops::gemm(yb.view_mut(), w2, cb.view(), Accum::Replace)?;
            }
            match epi {
                Epilogue::Bias(b) => ops::add_feature_bias(yb, b),
                Epilogue::Tdnn { bias, norm, tanh } => {
                    ops::feature_bias_relu_layer_norm(
                        yb.view_mut(),
                        bias,
                        sl(&norm.weight, "a LayerNorm weight")?,
                        sl(&norm.bias, "a LayerNorm bias")?,
                        norm.eps,
                        st,
                    );
                    if tanh {
                        ops::tanh_inplace(yb);
                    }
                }
            }
            Ok(())
        };
    let items = y
        .axis_chunks_iter_mut(Axis(1), block)
        .into_par_iter()
        .zip(stats.par_chunks_mut(2 * block))
        .enumerate();
    if k == 1 {
        items.try_for_each(|item| run_block(item, &mut []))
    } else {
        items
            .zip(cols.par_chunks_mut(slab))
            .try_for_each(|(item, slab_buf)| run_block(item, slab_buf))
    }
}

/// `cb[c·k + j, t] = x[c, t0 + t + j·dilation - padding]`, 0 outside `0..F`.
fn im2col_block(x: ArrayView2<f32>, cb: &mut ArrayViewMut2<f32>, k: usize, dilation: usize, padding: usize, t0: usize) {
    let (c_in, f) = x.dim();
    let nb = cb.ncols();
    for c in 0..c_in {
        let src = x.row(c);
        let src = src.as_slice();
        for j in 0..k {
            let mut dst = cb.row_mut(c * k + j);
            let Some(dst) = dst.as_slice_mut() else { continue }; // a standard-layout slab
            // source frame of output frame t: t0 + t + off (off may be negative)
            let off = (j * dilation) as isize - padding as isize;
            let lo = ((-(t0 as isize) - off).max(0) as usize).min(nb);
            let hi = ((f as isize - t0 as isize - off).clamp(0, nb as isize) as usize).max(lo);
            dst[..lo].fill(0.0);
            dst[hi..].fill(0.0);
            if hi > lo {
                let s0 = (t0 as isize + lo as isize + off) as usize;
                match src {
                    Some(src) => dst[lo..hi].copy_from_slice(&src[s0..s0 + hi - lo]),
                    None => {
                        for (d, t) in dst[lo..hi].iter_mut().zip(s0..) {
                            *d = x[[c, t]];
                        }
                    }
                }
            }
        }
    }
}

/// A Conv1d weight `[out, in, k]` as the `[out, in·k]` matrix of the feature-major GEMM.
fn weight2(conv: &Conv1d) -> Result<ArrayView2<'_, f32>> {
    let (o, i, k) = conv.weight.dim();
    let w = conv
        .weight
        .as_slice()
        .ok_or_else(|| Error::InvalidArgument("prosody encoder: a conv weight is not contiguous".into()))?;
    mat(w, o, i * k)
}

impl TdnnBlock {
    /// Fast path: `y [out, F] = norm(relu(conv(x [in, F])))`, feature-major.
    fn forward_fm(
        &self,
        x: ArrayView2<f32>,
        y: ArrayViewMut2<f32>,
        ws_cols: &mut Vec<f32>,
        stats: &mut Vec<f64>,
        plan: Plan,
    ) -> Result<()> {
        let conv = &self.conv;
        conv_fm(
            weight2(conv)?,
            conv.weight.dim().2,
            conv.dilation,
            conv.padding,
            Epilogue::Tdnn {
                bias: sl(&conv.bias, "a conv bias")?,
                norm: &self.norm,
                tanh: false,
            },
            x,
            y,
            ws_cols,
            stats,
            plan,
        )
    }
}

/// Per channel row of feature-major `x [C, F]`: the mean over time and `sqrt(max(var, eps))`,
/// f64 (`x.mean(dim=2)`; the uniform statistics of the pooling's global context).
fn row_mean_std(x: ArrayView2<f32>, eps: f64) -> Result<Vec<(f64, f64)>> {
    let s = x
        .as_slice()
        .ok_or_else(|| Error::InvalidArgument("prosody encoder: activations not contiguous".into()))?;
    let f = x.ncols().max(1);
    Ok(s.par_chunks(f).map(|row| ops::mean_std_f64(row, eps)).collect())
}

impl SeRes2NetBlock {
    /// Fast path: `x [in, F] → out [C, F]` (feature-major).
    fn forward_fm(
        &self,
        ws: &mut BlockBufs,
        x: ArrayView2<f32>,
        mut out: ArrayViewMut2<f32>,
        plan: Plan,
    ) -> Result<()> {
        let f = plan.frames;
        let ch = out.nrows();
        let scale = self.res2net_block.scale;
        let c = ch / scale.max(1);
        if scale == 0 || c * scale != ch || self.res2net_block.blocks.len() + 1 != scale {
            return Err(Error::InvalidArgument(format!(
                "prosody encoder: Res2Net block of {} sub-blocks for {ch} channels at scale {scale}",
                self.res2net_block.blocks.len()
            )));
        }
        // tdnn1
        let mut mid = mat_mut(fit(ws.mid, ch * f), ch, f)?;
        self.tdnn1.forward_fm(x, mid.view_mut(), ws.cols, ws.stats, plan)?;
        // res2net_block: chunk 0 passes; chunk i ≥ 1 is replaced in place by its TDNN output
        for (i, block) in self.res2net_block.blocks.iter().enumerate() {
            let r = (i + 1) * c;
            let sum = mat_mut(fit(ws.sum, c * f), c, f)?;
            let mut sum = sum;
            if i == 0 {
                sum.assign(&mid.slice(s![r..r + c, ..]));
            } else {
                let (prev, cur) = mid.view().split_at(Axis(0), r);
                let prev = prev.slice(s![r - c.., ..]);
                ndarray::Zip::from(&mut sum)
                    .and(&cur.slice(s![..c, ..]))
                    .and(&prev)
                    .par_for_each(|o, &a, &b| *o = a + b);
            }
            block.forward_fm(sum.view(), mid.slice_mut(s![r..r + c, ..]), ws.cols, ws.stats, plan)?;
        }
        // tdnn2 into `out`
        self.tdnn2
            .forward_fm(mid.view(), out.view_mut(), ws.cols, ws.stats, plan)?;
        // se_block: s = sigmoid(conv2(relu(conv1(mean_t out)))); out = s · out + residual
        let stats = row_mean_std(out.view(), 0.0)?;
        let mean = Array2::from_shape_fn((1, ch), |(_, j)| stats[j].0 as f32);
        let mut z = self.se_block.conv1.forward(mean.view());
        relu_inplace(&mut z);
        let gate = self.se_block.conv2.forward(z.view()).mapv(ops::sigmoid);
        let gate = gate
            .as_slice()
            .ok_or_else(|| Error::InvalidArgument("prosody encoder: SE gate not contiguous".into()))?;
        let residual = match &self.shortcut {
            Some(sc) => {
                let mut r = mat_mut(fit(ws.short, ch * f), ch, f)?;
                conv_fm(
                    weight2(sc)?,
                    1,
                    1,
                    0,
                    Epilogue::Bias(sl(&sc.bias, "shortcut.bias")?),
                    x,
                    r.view_mut(),
                    ws.cols,
                    ws.stats,
                    plan,
                )?;
                mat(ws.short, ch, f)?
            }
            None => x,
        };
        let out_s = out
            .as_slice_mut()
            .ok_or_else(|| Error::InvalidArgument("prosody encoder: activations not contiguous".into()))?;
        out_s
            .par_chunks_mut(f)
            .zip(residual.axis_iter(Axis(0)).into_par_iter())
            .zip(gate.par_iter())
            .for_each(|((o, res), &g)| {
                for (v, &r) in o.iter_mut().zip(res.iter()) {
                    *v = *v * g + r;
                }
            });
        Ok(())
    }
}

/// The workspace buffers one SE-Res2Net block uses, borrowed apart.
struct BlockBufs<'a> {
    cols: &'a mut Vec<f32>,
    mid: &'a mut Vec<f32>,
    sum: &'a mut Vec<f32>,
    short: &'a mut Vec<f32>,
    stats: &'a mut Vec<f64>,
}

impl AttentiveStatisticsPooling {
    /// Fast path: `x [C, F] → [2C]` = `[μ; σ]` (feature-major input).
    fn forward_fm(&self, ws: &mut EcapaWorkspace, x: ArrayView2<f32>, plan: Plan) -> Result<Array1<f32>> {
        let (c, f) = x.dim();
        let conv = &self.tdnn.conv;
        let w = weight2(conv)?;
        let att_ch = w.nrows();
        let mut bias = sl(&conv.bias, "asp.tdnn.conv.bias")?.to_vec();
        let w_x = if self.global_context {
            if w.ncols() != 3 * c || conv.weight.dim().2 != 1 {
                return Err(Error::InvalidArgument(format!(
                    "prosody encoder: asp.tdnn.conv.weight {:?} for {c} channels with global context",
                    conv.weight.shape()
                )));
            }
            // [x; mean; std]: the constant rows' share of the 1×1 conv folds into the bias
            let st = row_mean_std(x, self.eps)?;
            for (o, b) in bias.iter_mut().enumerate() {
                let row = w.row(o);
                let mut acc = *b as f64;
                for (j, &(m, sd)) in st.iter().enumerate() {
                    acc += row[c + j] as f64 * m + row[2 * c + j] as f64 * sd;
                }
                *b = acc as f32;
            }
            w.slice(s![.., ..c])
        } else {
            w
        };
        let mut att = mat_mut(fit(&mut ws.h0, att_ch * f), att_ch, f)?;
        conv_fm(
            w_x,
            1,
            1,
            0,
            Epilogue::Tdnn {
                bias: &bias,
                norm: &self.tdnn.norm,
                tanh: true,
            },
            x,
            att.view_mut(),
            &mut ws.cols,
            &mut ws.stats,
            plan,
        )?;
        let mut logits = mat_mut(fit(&mut ws.cat, c * f), c, f)?;
        conv_fm(
            weight2(&self.conv)?,
            1,
            1,
            0,
            Epilogue::Bias(sl(&self.conv.bias, "asp.conv.bias")?),
            mat(&ws.h0, att_ch, f)?,
            logits.view_mut(),
            &mut ws.cols,
            &mut ws.stats,
            plan,
        )?;
        let xs = x
            .as_slice()
            .ok_or_else(|| Error::InvalidArgument("prosody encoder: activations not contiguous".into()))?;
        let eps = self.eps;
        let st: Vec<(f64, f64)> = ws.cat[..c * f]
            .par_chunks_mut(f)
            .zip(xs.par_chunks(f))
            .map(|(l, xr)| ops::softmax_weighted_mean_std(l, xr, eps))
            .collect();
        let mut out = Array1::<f32>::zeros(2 * c);
        for (j, &(m, sd)) in st.iter().enumerate() {
            out[j] = m as f32;
            out[c + j] = sd as f32;
        }
        Ok(out)
    }
}

impl EcapaTdnn {
    /// The fast forward on checked input (see the module doc).
    fn run_fast(
        &self,
        ws: &mut EcapaWorkspace,
        x: ArrayView2<f32>,
        mut trace: Option<&mut EcapaTrace>,
    ) -> Result<Array1<f32>> {
        let f = x.nrows();
        let ch = &self.cfg.channels;
        let n = ch.len();
        let plan = Plan {
            frames: f,
            block: frame_block(f, rayon::current_num_threads()),
        };
        let to_trace = |s: &[f32], rows: usize| -> Result<Array2<f32>> {
            Array2::from_shape_vec((rows, f), s[..rows * f].to_vec()).map_err(shape_err)
        };

        // blocks.0 on the transposed fbank (its im2col reads the frame-major input by column)
        let c0 = self.blocks0.conv.weight.dim().0;
        let mut h0 = mat_mut(fit(&mut ws.h0, c0 * f), c0, f)?;
        self.blocks0
            .forward_fm(x.t(), h0.view_mut(), &mut ws.cols, &mut ws.stats, plan)?;
        if let Some(t) = trace.as_deref_mut() {
            t.blocks.push(to_trace(&ws.h0, c0)?);
        }

        // blocks.1..n-2, each writing its rows of `cat`; block i reads block i-1's rows
        let cat_rows: usize = ch[1..n - 1].iter().sum();
        fit(&mut ws.cat, cat_rows * f);
        let mut row = 0;
        for (bi, block) in self.se_blocks.iter().enumerate() {
            let rows = block.tdnn2.conv.weight.dim().0;
            let (done, rest) = ws.cat.split_at_mut(row * f);
            let input = if bi == 0 {
                mat(&ws.h0, c0, f)?
            } else {
                let prev = block.tdnn1.conv.weight.dim().1;
                mat(&done[(row - prev) * f..], prev, f)?
            };
            let out = mat_mut(&mut rest[..rows * f], rows, f)?;
            let mut bufs = BlockBufs {
                cols: &mut ws.cols,
                mid: &mut ws.mid,
                sum: &mut ws.sum,
                short: &mut ws.short,
                stats: &mut ws.stats,
            };
            block.forward_fm(&mut bufs, input, out, plan)?;
            if let Some(t) = trace.as_deref_mut() {
                t.blocks.push(to_trace(&ws.cat[row * f..], rows)?);
            }
            row += rows;
        }

        // mfa, asp
        let c = self.mfa.conv.weight.dim().0;
        let mut h = mat_mut(fit(&mut ws.mfa, c * f), c, f)?;
        self.mfa.forward_fm(
            mat(&ws.cat, cat_rows, f)?,
            h.view_mut(),
            &mut ws.cols,
            &mut ws.stats,
            plan,
        )?;
        let mfa = std::mem::take(&mut ws.mfa);
        let pooled = self.asp.forward_fm(ws, mat(&mfa, c, f)?, plan);
        ws.mfa = mfa;
        let pooled = pooled?;
        if let Some(t) = trace.as_deref_mut() {
            t.mfa = to_trace(&ws.mfa, c)?;
        }

        // asp_norm, fc, L2 normalisation: one vector, the reference ops
        let mut normed = pooled.clone().insert_axis(Axis(0));
        self.asp_norm.forward_inplace(normed.view_mut());
        let fc = self.fc.forward(normed.view()).row(0).to_owned();
        let embedding = l2_normalize(fc.view());
        if let Some(t) = trace {
            t.asp = pooled;
            t.asp_norm = normed.row(0).to_owned();
            t.fc = fc;
        }
        Ok(embedding)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::EcapaConfig;
    use crate::testing::{Rng, diff, ecapa_base_config, random_ecapa};

    /// failure naming the worst element (its index in `shape`) and both values.
    fn check(name: &str, actual: &[f32], expected: &[f32], shape: &[usize], max_abs: f64, rel_l2: f64) {
        assert_eq!(actual.len(), expected.len(), "{name}: length");
        let d = diff(actual, expected);
        let mut idx = vec![0; shape.len()];
        let mut rest = d.worst_index;
        for (k, &n) in shape.iter().enumerate().rev() {
            idx[k] = rest % n.max(1);
            rest /= n.max(1);
        }
        eprintln!(
            "ecapa fast vs reference {name}: max abs {:.3e}, rel L2 {:.3e}",
            d.max_abs, d.rel_l2
        );
        assert!(
            d.max_abs <= max_abs && d.rel_l2 <= rel_l2,
            "{name} {shape:?}: max abs {:.3e} (bar {max_abs:.0e}), rel L2 {:.3e} (bar {rel_l2:.0e}); worst at {idx:?}: fast {} vs reference {}",
            d.max_abs,
            d.rel_l2,
            actual[d.worst_index],
            expected[d.worst_index]
        );
    }

    /// A small encoder with the base config's structure but every path of the fast forward:
    /// a `shortcut` (64 → 96 channels), k 5/3/1, dilations, and global context on or off (the
    /// last width is the sum of the SE-Res2Net widths, as `mfa` requires).
    fn small_config(global_context: bool) -> EcapaConfig {
        EcapaConfig {
            input_dim: 80,
            channels: vec![64, 96, 96, 96, 288],
            kernel_sizes: vec![5, 3, 3, 3, 1],
            dilations: vec![1, 2, 3, 4, 1],
            res2net_scale: 8,
            se_channels: 16,
            attention_channels: 24,
            global_context,
            embed_dim: 32,
            eps: 1e-12,
        }
    }

    fn compare(enc: &EcapaTdnn, frames: usize, seed: u64) {
        let x = Rng::new(seed).a2(frames, 80, 1.0);
        let fast = enc.forward_traced(x.view()).unwrap();
        let reference = enc.forward_reference_traced(x.view()).unwrap();
        assert_eq!(fast.blocks.len(), reference.blocks.len());
        // Bars: the two paths differ only by float32 re-association (GEMM blocking and order,
        // the im2col column order, the folded global-context bias, f64 vs f32 softmax sums). The
        // worst measured here (`--nocapture` prints every tensor) is 2.3e-5 abs (blocks.3, values
        // of magnitude ~5 after three residual sums) and 2.0e-6 rel L2; the bars are ~10× that.
        let (abs, rel) = (2e-4, 2e-5);
        let owned = |a: &Array2<f32>| a.as_standard_layout().into_owned();
        for (i, (a, e)) in fast.blocks.iter().zip(&reference.blocks).enumerate() {
            let (a, e) = (owned(a), owned(e));
            check(
                &format!("blocks.{i}"),
                a.as_slice().unwrap(),
                e.as_slice().unwrap(),
                e.shape(),
                abs,
                rel,
            );
        }
        let (a, e) = (owned(&fast.mfa), owned(&reference.mfa));
        check("mfa", a.as_slice().unwrap(), e.as_slice().unwrap(), e.shape(), abs, rel);
        for (name, a, e) in [
            ("asp", &fast.asp, &reference.asp),
            ("asp_norm", &fast.asp_norm, &reference.asp_norm),
            ("fc", &fast.fc, &reference.fc),
            ("embedding", &fast.embedding, &reference.embedding),
        ] {
            check(name, a.as_slice().unwrap(), e.as_slice().unwrap(), &[e.len()], abs, rel);
        }
        let plain = enc.forward(x.view()).unwrap();
        assert_eq!(plain, fast.embedding, "forward = forward_traced's embedding");
        // One pass for both: the embedding of `forward` bit for bit, and the mfa output as the
        // reference path's intermediate at the same bars.
        let (emb, mfa) = enc.forward_with_mfa(&mut EcapaWorkspace::new(), x.view()).unwrap();
        assert_eq!(emb, plain, "forward_with_mfa's embedding = forward's");
        assert_eq!(mfa, fast.mfa, "forward_with_mfa's mfa = forward_traced's");
        let e = owned(&reference.mfa);
        check(
            "forward_with_mfa mfa",
            mfa.as_slice().unwrap(),
            e.as_slice().unwrap(),
            e.shape(),
            abs,
            rel,
        );
    }

    #[test]
    fn fast_forward_matches_reference() {
        for (gc, frames) in [(true, 123), (false, 37), (true, 1)] {
            compare(&random_ecapa(small_config(gc), 11), frames, 5);
        }
    }

    #[test]
    fn fast_forward_matches_reference_at_base_size() {
        // SeamlessExpressive's base size on 2 s of fbank (the shapes of the real encoder)
        compare(&random_ecapa(ecapa_base_config(), 2), 198, 3);
    }

    #[test]
    fn fast_forward_does_not_depend_on_thread_count() {
        let enc = random_ecapa(small_config(true), 12);
        let x = Rng::new(6).a2(300, 80, 1.0);
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            pool.install(|| enc.forward(x.view()).unwrap())
        };
        let one = run(1);
        for threads in [2, 3] {
            assert_eq!(run(threads), one, "{threads} threads vs 1: bit for bit");
        }
    }

    #[test]
    fn workspace_is_reused() {
        let enc = random_ecapa(small_config(true), 13);
        let x = Rng::new(7).a2(150, 80, 1.0);
        let mut ws = EcapaWorkspace::new();
        let first = enc.forward_with(&mut ws, x.view()).unwrap();
        let bytes = ws.bytes();
        let again = enc.forward_with(&mut ws, x.view()).unwrap();
        assert_eq!(first, again);
        assert_eq!(ws.bytes(), bytes, "no growth on a second call of the same length");
        let shorter = enc.forward_with(&mut ws, x.slice(s![..40, ..])).unwrap();
        assert_eq!(shorter, enc.forward(x.slice(s![..40, ..])).unwrap());
        // A shorter clip after a longer one in the same workspace: its own [C, 40] mfa only.
        let (emb, mfa) = enc.forward_with_mfa(&mut ws, x.slice(s![..40, ..])).unwrap();
        assert_eq!(emb, shorter);
        assert_eq!(mfa, enc.forward_traced(x.slice(s![..40, ..])).unwrap().mfa);
        assert!(enc.forward_with_mfa(&mut ws, x.slice(s![..0, ..])).is_err());
    }

    #[test]
    fn frame_blocks_are_balanced_and_never_small() {
        for frames in [1, 15, 16, 17, 33, 200, 385, 998, 6001] {
            for threads in [1, 2, 3, 8] {
                let b = frame_block(frames, threads);
                let n = frames.div_ceil(b);
                let last = frames - (n - 1) * b;
                assert!(
                    b >= 1 && (n == 1 || last >= MIN_BLOCK),
                    "{frames} frames, {threads} threads: {b}"
                );
            }
        }
        assert_eq!(frame_block(998, 2), 256); // 4 blocks: 256, 256, 256, 230
        assert_eq!(frame_block(998, 1), 384); // 3 blocks: 384, 384, 230
    }
}
