//! The CPU guided sampler: the reference loop over any x0-predicting [`Denoise`]r.

use ndarray::{Array1, Array2, Array3, ArrayView2, ArrayView3, Axis, s};

use super::step::{apply, cfg, coefs};
use super::{SampleRequest, Sampler};
use crate::mdm::Workspace;
use crate::{Error, Result};

/// An x0-predicting denoiser: `x0̂ = f(x_t, t, prosody, frame_emb)` for a batch. A zero prosody
/// row is the null (unconditional) condition. A denoiser with frame features
/// ([`Denoise::frame_dim`] > 0) also takes the frame embedding of each row `[B, N, width]`
/// ([`Denoise::frame_embedding`] of the conditional rows' features,
/// [`Denoise::null_frame_embedding`] on every frame of a null row), computed once per sampling
/// call; one without takes `None`.
pub trait Denoise {
    /// `x_t [B, N, motion_dim]`, original timestep `t`, `prosody [B, prosody_dim]`, the frame
    /// embedding `[B, N, width]` (models with frame features) → x0̂ `[B, N, motion_dim]`.
    fn denoise(
        &self,
        x_t: ArrayView3<'_, f32>,
        t: usize,
        prosody: ArrayView2<'_, f32>,
        frame_emb: Option<ArrayView3<'_, f32>>,
    ) -> Result<Array3<f32>>;
    /// [`Denoise::denoise`] into `out` (`B·N·motion_dim` values, row-major), with scratch
    /// buffers in `ws` that the sampler keeps between steps. The default calls `denoise` and
    /// copies; [`crate::mdm::Mdm`] allocates nothing once `ws` has seen the shape.
    fn denoise_into(
        &self,
        x_t: ArrayView3<'_, f32>,
        t: usize,
        prosody: ArrayView2<'_, f32>,
        frame_emb: Option<ArrayView3<'_, f32>>,
        ws: &mut Workspace,
        out: &mut [f32],
    ) -> Result<()> {
        let _ = ws;
        let y = self.denoise(x_t, t, prosody, frame_emb)?;
        if y.shape() != x_t.shape() || out.len() != y.len() {
            return Err(Error::Internal(format!(
                "denoiser returned shape {:?} at t = {t}, expected {:?}",
                y.shape(),
                x_t.shape()
            )));
        }
        for (o, &v) in out.iter_mut().zip(y.iter()) {
            *o = v;
        }
        Ok(())
    }
    /// Values per motion frame (129).
    fn motion_dim(&self) -> usize;
    /// Length E of a prosody embedding.
    fn prosody_dim(&self) -> usize;
    /// Values per frame of the raw frame features it is conditioned on; 0 (the default): none.
    fn frame_dim(&self) -> usize {
        0
    }
    /// The frame embedding `[B, N, width]` of raw frame features `[B, N, frame_dim]` (the
    /// conditional rows). The default, for a denoiser without frame features, is an error.
    fn frame_embedding(&self, feats: ArrayView3<'_, f32>) -> Result<Array3<f32>> {
        Err(Error::InvalidArgument(format!(
            "frame features of shape {:?} for a denoiser without frame features",
            feats.shape()
        )))
    }
    /// The embedding `[width]` of a null (unconditional) frame, whose features are zero. The
    /// default, for a denoiser without frame features, is an error.
    fn null_frame_embedding(&self) -> Result<Array1<f32>> {
        Err(Error::InvalidArgument(
            "a denoiser without frame features has no null frame embedding".into(),
        ))
    }
}

impl Denoise for crate::mdm::Mdm {
    fn denoise(
        &self,
        x_t: ArrayView3<'_, f32>,
        t: usize,
        prosody: ArrayView2<'_, f32>,
        frame_emb: Option<ArrayView3<'_, f32>>,
    ) -> Result<Array3<f32>> {
        self.forward_with_frames(x_t, t, prosody, frame_emb)
    }
    fn denoise_into(
        &self,
        x_t: ArrayView3<'_, f32>,
        t: usize,
        prosody: ArrayView2<'_, f32>,
        frame_emb: Option<ArrayView3<'_, f32>>,
        ws: &mut Workspace,
        out: &mut [f32],
    ) -> Result<()> {
        self.forward_into_with_frames(ws, x_t, t, prosody, frame_emb, out)
    }
    fn motion_dim(&self) -> usize {
        self.cfg.motion_dim
    }
    fn prosody_dim(&self) -> usize {
        self.cfg.prosody_dim
    }
    fn frame_dim(&self) -> usize {
        self.cfg.frame_dim
    }
    fn frame_embedding(&self, feats: ArrayView3<'_, f32>) -> Result<Array3<f32>> {
        crate::mdm::Mdm::frame_embedding(self, feats)
    }
    /// `embed_frames.bias`: `embed_frames(0)` (PyTorch zeroes the null branch's features).
    fn null_frame_embedding(&self) -> Result<Array1<f32>> {
        self.embed_frames
            .as_ref()
            .map(|l| l.bias.clone())
            .ok_or_else(|| Error::InvalidArgument("this model has no frame features (denoiser.frame_dim = 0)".into()))
    }
}

/// The reference guided sampler on the CPU (MDM's `p_sample_loop` / `ddim_sample_loop` with
/// `ClassifierFreeSampleModel`). The conditional and unconditional passes of a step run as ONE
/// denoiser call of batch 2B: x_t duplicated, prosody rows `[e_0 … e_{B-1}, 0 … 0]`, and for a
/// model with frame features the frame embedding rows `[femb_0 … femb_{B-1}, bias … bias]`,
/// computed once per `sample` call.
#[derive(Debug)]
pub struct CpuSampler<'m, D: Denoise + ?Sized = crate::mdm::Mdm> {
    denoiser: &'m D,
    buffers: CpuBuffers,
}

/// What a [`CpuSampler`] keeps between `sample` calls: the denoiser's activation buffers and
/// the frame-embedding buffer, grown to the largest request seen, never shrunk. An owner that
/// cannot keep the sampler's borrow of its denoiser (the `s2m` facade's generator, which
/// shares its model with its streams) keeps these instead: [`CpuSampler::into_buffers`] takes
/// them out, [`CpuSampler::with_buffers`] puts them into the next sampler. Nothing in them
/// carries over from one call to the next, so results do not depend on them (bit for bit).
#[derive(Debug, Default)]
pub struct CpuBuffers {
    /// The denoiser's activation buffers, kept between steps and between `sample` calls.
    ws: Workspace,
    /// The frame embedding of every denoiser row `[rows, N, width]` (models with frame
    /// features), written once per `sample` call.
    frame_emb: Vec<f32>,
}

impl CpuBuffers {
    /// Empty buffers (sized by the first call).
    pub fn new() -> Self {
        Self::default()
    }

    /// Bytes held.
    pub fn bytes(&self) -> usize {
        self.ws.bytes() + std::mem::size_of::<f32>() * self.frame_emb.capacity()
    }
}

impl<'m, D: Denoise + ?Sized> CpuSampler<'m, D> {
    /// A sampler over `denoiser` (typically [`crate::mdm::Mdm`]).
    pub fn new(denoiser: &'m D) -> Self {
        Self::with_buffers(denoiser, CpuBuffers::new())
    }

    /// A sampler over `denoiser` that reuses `buffers` (from [`CpuSampler::into_buffers`]).
    pub fn with_buffers(denoiser: &'m D, buffers: CpuBuffers) -> Self {
        Self { denoiser, buffers }
    }

    /// The buffers this sampler has grown, for the next one.
    pub fn into_buffers(self) -> CpuBuffers {
        self.buffers
    }

    /// The buffers in use.
    pub fn buffers(&self) -> &CpuBuffers {
        &self.buffers
    }
}

impl<D: Denoise + ?Sized> Sampler for CpuSampler<'_, D> {
    fn sample(&mut self, req: &SampleRequest<'_>) -> Result<Array3<f32>> {
        let dim = self.denoiser.motion_dim();
        req.validate_with_frames(dim, self.denoiser.prosody_dim(), self.denoiser.frame_dim())?;
        let (batch, frames, steps) = (req.batch(), req.frames, req.schedule.len());
        let per = frames * dim;
        let guided = req.uses_uncond();
        let rows = if guided { 2 * batch } else { batch };

        // The frame embedding of every row, once for all steps: the conditional rows from the
        // request's features, the null rows (zero features) the null frame embedding.
        let mut emb_width = None;
        if let Some(feats) = req.frame_features {
            let cond = self.denoiser.frame_embedding(feats)?;
            let width = cond.dim().2;
            let cond = cond
                .as_slice()
                .filter(|c| c.len() == batch * frames * width)
                .ok_or_else(|| Error::Internal(format!("frame embedding of shape {:?}", cond.shape())))?;
            self.buffers.frame_emb.clear();
            self.buffers.frame_emb.extend_from_slice(cond);
            if guided {
                let null = self.denoiser.null_frame_embedding()?;
                let null = null
                    .as_slice()
                    .filter(|n| n.len() == width)
                    .ok_or_else(|| Error::Internal(format!("null frame embedding of {} values", null.len())))?;
                for _ in 0..batch * frames {
                    self.buffers.frame_emb.extend_from_slice(null);
                }
            }
            emb_width = Some(width);
        }
        let frame_emb = emb_width
            .map(|w| ArrayView3::from_shape((rows, frames, w), &self.buffers.frame_emb[..]))
            .transpose()
            .map_err(|e| Error::Internal(e.to_string()))?;

        // Denoiser inputs, preallocated: x_t (duplicated for the null pass) and the prosody rows.
        let mut x_in = Array3::<f32>::zeros((rows, frames, dim));
        let mut prosody = Array2::<f32>::zeros((rows, req.prosody.ncols()));
        prosody.slice_mut(s![..batch, ..]).assign(&req.prosody);
        // The current sample and the next one, flat [B·N·129] (standard layout).
        let mut x = vec![0f32; batch * per];
        let mut next = vec![0f32; batch * per];
        for (b, xb) in x.chunks_exact_mut(per).enumerate() {
            req.noise.x_t_into(b, xb)?;
        }
        let mut x0 = vec![0f32; per];
        let mut z = vec![0f32; per];
        // x0̂ of all `rows` sequences, written by the denoiser every step (no per-step allocation).
        let mut out = vec![0f32; rows * per];

        for j in (0..steps).rev() {
            let t = req.schedule.timesteps[j];
            if let Some(ip) = &req.inpaint {
                let pinned = ip.frames() * dim;
                for (b, xb) in x.chunks_exact_mut(per).enumerate() {
                    ip.apply(req.schedule, j, b, &mut xb[..pinned]);
                }
            }
            for (r, mut row) in x_in.axis_iter_mut(Axis(0)).enumerate() {
                let b = r % batch;
                for (o, &v) in row.iter_mut().zip(&x[b * per..(b + 1) * per]) {
                    *o = v;
                }
            }
            self.denoiser.denoise_into(
                x_in.view(),
                t,
                prosody.view(),
                frame_emb,
                &mut self.buffers.ws,
                &mut out,
            )?;
            let c = coefs(req.schedule, req.kind, j);
            for b in 0..batch {
                let cond = &out[b * per..(b + 1) * per];
                let x0b: &[f32] = if guided {
                    let uncond = &out[(batch + b) * per..(batch + b + 1) * per];
                    cfg(uncond, cond, req.guidance, &mut x0);
                    &x0
                } else {
                    cond
                };
                req.noise.z_for(b, j, steps, &mut z)?;
                apply(
                    &c,
                    x0b,
                    &x[b * per..(b + 1) * per],
                    &z,
                    &mut next[b * per..(b + 1) * per],
                );
            }
            // Stop at the first step that overflows, saying where (the next denoiser call would
            // otherwise report its own input as the culprit).
            if let Some(i) = next.iter().position(|v| !v.is_finite()) {
                return Err(Error::NonFinite(format!(
                    "sampling overflowed at step t = {t} (guidance {}): value {} of sample {} is {}; the model's outputs or the guidance scale exceed f32",
                    req.guidance,
                    i % per,
                    i / per,
                    next[i]
                )));
            }
            std::mem::swap(&mut x, &mut next);
            super::notify(req.observer, steps - j, steps)?;
        }
        if let Some(i) = x.iter().position(|v| !v.is_finite()) {
            return Err(Error::NonFinite(format!(
                "sampled motion (sample {}, frame {}, value {})",
                i / per,
                (i % per) / dim,
                i % dim
            )));
        }
        Array3::from_shape_vec((batch, frames, dim), x).map_err(|e| Error::Internal(e.to_string()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::diffusion::{Noise, SamplerKind, SpacedSchedule, Spacing};
    use crate::noise;
    use std::cell::RefCell;

    /// x0̂ = 0.5·x_t + 0.1·Σ prosody + 1e-4·t + 0.01·(frame index) — closed form, row-independent.
    struct Toy {
        dim: usize,
        e: usize,
        calls: RefCell<Vec<(usize, usize)>>, // (t, batch rows)
    }

    impl Toy {
        fn new(dim: usize, e: usize) -> Self {
            Self {
                dim,
                e,
                calls: RefCell::new(vec![]),
            }
        }
        fn f(xt: f64, t: usize, psum: f64, n: usize) -> f64 {
            0.5 * xt + 0.1 * psum + 1e-4 * t as f64 + 0.01 * n as f64
        }
    }

    impl Denoise for Toy {
        fn denoise(
            &self,
            x_t: ArrayView3<'_, f32>,
            t: usize,
            prosody: ArrayView2<'_, f32>,
            frame_emb: Option<ArrayView3<'_, f32>>,
        ) -> Result<Array3<f32>> {
            assert!(frame_emb.is_none(), "the toy has no frame features");
            self.calls.borrow_mut().push((t, x_t.shape()[0]));
            Ok(Array3::from_shape_fn(x_t.raw_dim(), |(b, n, d)| {
                let psum: f32 = prosody.row(b).sum();
                Toy::f(x_t[[b, n, d]] as f64, t, psum as f64, n) as f32
            }))
        }
        fn motion_dim(&self) -> usize {
            self.dim
        }
        fn prosody_dim(&self) -> usize {
            self.e
        }
    }

    /// The loop written straight from SPEC §4 in float64 (independent of `step`).
    fn reference(
        sched: &SpacedSchedule,
        kind: SamplerKind,
        s: f64,
        prosody: &[f32],
        seed: u64,
        frames: usize,
        dim: usize,
    ) -> Vec<f64> {
        let a = &sched.arrays;
        let k = sched.len();
        let per = frames * dim;
        let psum = prosody.iter().sum::<f32>() as f64;
        let mut x: Vec<f64> = (0..per as u64).map(|g| noise::normal(seed, g) as f64).collect();
        for (i, j) in (0..k).rev().enumerate() {
            let t = sched.timesteps[j];
            let zrow = (1 + i) * per;
            for (g, xv) in x.iter_mut().enumerate() {
                let n = g / dim;
                let c = Toy::f(*xv, t, psum, n);
                let u = Toy::f(*xv, t, 0.0, n);
                let x0 = u + s * (c - u);
                let z = noise::normal(seed, (zrow + g) as u64) as f64;
                *xv = match kind {
                    SamplerKind::Ddpm => {
                        let mean = a.posterior_mean_coef1[j] * x0 + a.posterior_mean_coef2[j] * *xv;
                        let sd = if j > 0 {
                            (0.5 * a.posterior_log_variance_clipped[j]).exp()
                        } else {
                            0.0
                        };
                        mean + sd * z
                    }
                    SamplerKind::Ddim { eta } => {
                        let (ab, abp) = (a.alphas_cumprod[j], a.alphas_cumprod_prev[j]);
                        let eps = (*xv / ab.sqrt() - x0) / (1.0 / ab - 1.0).sqrt();
                        let sigma = eta as f64 * ((1.0 - abp) / (1.0 - ab)).sqrt() * (1.0 - ab / abp).sqrt();
                        abp.sqrt() * x0 + (1.0 - abp - sigma * sigma).sqrt() * eps + sigma * z
                    }
                };
            }
        }
        x
    }

    fn rel_l2(a: &[f32], e: &[f64]) -> f64 {
        let num: f64 = a.iter().zip(e).map(|(&a, &e)| (a as f64 - e).powi(2)).sum();
        let den: f64 = e.iter().map(|e| e * e).sum();
        (num / den).sqrt()
    }

    fn run(spec: &str, kind: SamplerKind, guidance: f32, seed: u64) -> (Array3<f32>, Toy, Array2<f32>) {
        let (dim, e, frames) = (5usize, 3usize, 4usize);
        let toy = Toy::new(dim, e);
        let sched = SpacedSchedule::new(1000, &Spacing::parse(spec).unwrap()).unwrap();
        let prosody = Array2::from_shape_fn((2, e), |(b, i)| 0.3 * (b as f32 + 1.0) - 0.2 * i as f32);
        let noise = Noise::from_seed(seed);
        let req = SampleRequest {
            prosody: prosody.view(),
            frames,
            schedule: &sched,
            kind,
            guidance,
            noise: &noise,
            inpaint: None,
            observer: None,
            frame_features: None,
        };
        let out = CpuSampler::new(&toy).sample(&req).unwrap();
        (out, toy, prosody)
    }

    #[test]
    fn matches_float64_reference() {
        let (dim, frames) = (5usize, 4usize);
        for (spec, kind) in [
            ("ddim10", SamplerKind::Ddim { eta: 0.0 }),
            ("ddim10", SamplerKind::Ddim { eta: 0.5 }),
            ("ddim50", SamplerKind::Ddim { eta: 1.0 }),
            ("25", SamplerKind::Ddpm),
            ("1000", SamplerKind::Ddpm),
        ] {
            let (out, _, prosody) = run(spec, kind, 2.5, 77);
            let sched = SpacedSchedule::new(1000, &Spacing::parse(spec).unwrap()).unwrap();
            for b in 0..2 {
                let want = reference(
                    &sched,
                    kind,
                    2.5,
                    prosody.row(b).as_slice().unwrap(),
                    77 + b as u64,
                    frames,
                    dim,
                );
                let got: Vec<f32> = out.index_axis(Axis(0), b).iter().copied().collect();
                // metric: rel L2 vs the float64 loop; bar 1e-5 (f32 rounding over ≤ 1000 steps)
                let r = rel_l2(&got, &want);
                assert!(r <= 1e-5, "{spec} {kind:?} sample {b}: rel L2 {r:e}");
            }
        }
    }

    #[test]
    fn batching_and_timesteps() {
        let (out, toy, _) = run("ddim10", SamplerKind::Ddim { eta: 0.5 }, 2.5, 5);
        let calls = toy.calls.borrow();
        // original indices, noisiest first; one call of 2B per step
        assert_eq!(
            calls.iter().map(|c| c.0).collect::<Vec<_>>(),
            (0..10).rev().map(|i| i * 100).collect::<Vec<_>>()
        );
        assert!(calls.iter().all(|c| c.1 == 4));
        // sample 1 of a batch with seed 5 equals sample 0 of a batch with seed 6 (same prosody row)
        let (dim, e, frames) = (5usize, 3usize, 4usize);
        let toy1 = Toy::new(dim, e);
        let sched = SpacedSchedule::new(1000, &Spacing::Ddim(10)).unwrap();
        let p1 = Array2::from_shape_fn((1, e), |(_, i)| 0.3 * 2.0 - 0.2 * i as f32);
        let noise = Noise::from_seed(6);
        let req = SampleRequest {
            prosody: p1.view(),
            frames,
            schedule: &sched,
            kind: SamplerKind::Ddim { eta: 0.5 },
            guidance: 2.5,
            noise: &noise,
            inpaint: None,
            observer: None,
            frame_features: None,
        };
        let single = CpuSampler::new(&toy1).sample(&req).unwrap();
        assert_eq!(single.index_axis(Axis(0), 0), out.index_axis(Axis(0), 1));
    }

    #[test]
    fn guidance_one_skips_uncond() {
        let (out, toy, prosody) = run("ddim10", SamplerKind::Ddim { eta: 0.0 }, 1.0, 3);
        assert!(toy.calls.borrow().iter().all(|c| c.1 == 2));
        let sched = SpacedSchedule::new(1000, &Spacing::Ddim(10)).unwrap();
        let want = reference(
            &sched,
            SamplerKind::Ddim { eta: 0.0 },
            1.0,
            prosody.row(0).as_slice().unwrap(),
            3,
            4,
            5,
        );
        let got: Vec<f32> = out.index_axis(Axis(0), 0).iter().copied().collect();
        // metric: rel L2 vs the float64 loop; bar 1e-5
        assert!(rel_l2(&got, &want) <= 1e-5);
    }

    /// A toy with frame features: the frame embedding of a frame is `[Σ features, 1]`, a null
    /// frame's `[0.25, -1]`; x0̂ adds `0.01 ·` the row's first embedding value at that frame.
    /// Records every frame embedding it is handed and how often it embeds.
    struct FrameToy {
        calls: RefCell<Vec<Array3<f32>>>,
        embeds: std::cell::Cell<usize>,
    }

    impl Denoise for FrameToy {
        fn denoise(
            &self,
            x_t: ArrayView3<'_, f32>,
            t: usize,
            prosody: ArrayView2<'_, f32>,
            frame_emb: Option<ArrayView3<'_, f32>>,
        ) -> Result<Array3<f32>> {
            let fe = frame_emb.expect("a frame toy gets its frame embedding");
            self.calls.borrow_mut().push(fe.to_owned());
            Ok(Array3::from_shape_fn(x_t.raw_dim(), |(b, n, d)| {
                let psum: f32 = prosody.row(b).sum();
                Toy::f(x_t[[b, n, d]] as f64, t, psum as f64, n) as f32 + 0.01 * fe[[b, n, 0]]
            }))
        }
        fn motion_dim(&self) -> usize {
            5
        }
        fn prosody_dim(&self) -> usize {
            3
        }
        fn frame_dim(&self) -> usize {
            2
        }
        fn frame_embedding(&self, feats: ArrayView3<'_, f32>) -> Result<Array3<f32>> {
            self.embeds.set(self.embeds.get() + 1);
            let (b, n, _) = feats.dim();
            Ok(Array3::from_shape_fn((b, n, 2), |(i, j, k)| {
                if k == 0 { feats.slice(s![i, j, ..]).sum() } else { 1.0 }
            }))
        }
        fn null_frame_embedding(&self) -> Result<Array1<f32>> {
            Ok(ndarray::array![0.25, -1.0])
        }
    }

    #[test]
    fn frame_embedding_is_computed_once_and_fed_to_every_step() {
        let (b, frames) = (2usize, 4usize);
        let sched = SpacedSchedule::new(1000, &Spacing::Ddim(10)).unwrap();
        let prosody = Array2::from_shape_fn((b, 3), |(i, j)| 0.3 * (i as f32 + 1.0) - 0.2 * j as f32);
        let feats = Array3::from_shape_fn((b, frames, 2), |(i, n, k)| (i * 10 + n) as f32 + 0.5 * k as f32);
        let noise = Noise::from_seed(4);
        let req = SampleRequest {
            prosody: prosody.view(),
            frames,
            schedule: &sched,
            kind: SamplerKind::Ddim { eta: 0.5 },
            guidance: 2.5,
            noise: &noise,
            inpaint: None,
            observer: None,
            frame_features: Some(feats.view()),
        };
        let toy = FrameToy {
            calls: RefCell::new(vec![]),
            embeds: std::cell::Cell::new(0),
        };
        let mut sampler = CpuSampler::new(&toy);
        let out = sampler.sample(&req).unwrap();
        assert_eq!(toy.embeds.get(), 1, "embedded once per sample call, not per step");
        let calls = toy.calls.borrow();
        assert_eq!(calls.len(), 10);
        let cond = toy.frame_embedding(feats.view()).unwrap();
        let first = &calls[0];
        assert_eq!(first.dim(), (2 * b, frames, 2));
        assert_eq!(
            first.slice(s![..b, .., ..]),
            cond,
            "rows 0..B: the conditional embedding"
        );
        for row in first.slice(s![b.., .., ..]).lanes(Axis(2)) {
            assert_eq!(
                row,
                ndarray::array![0.25f32, -1.0],
                "rows B..2B: the null frame embedding"
            );
        }
        assert!(calls.iter().all(|c| c == first), "the same embedding at every step");
        drop(calls);
        // It reaches the sample: other features, another result.
        let other = &feats + 1.0;
        let moved = sampler
            .sample(&SampleRequest {
                frame_features: Some(other.view()),
                ..req
            })
            .unwrap();
        assert_ne!(moved, out);
        // Guidance 1: the conditional rows only.
        toy.calls.borrow_mut().clear();
        sampler.sample(&SampleRequest { guidance: 1.0, ..req }).unwrap();
        assert!(toy.calls.borrow().iter().all(|c| *c == cond));
        // A request without the features, or with them for a denoiser without, is refused.
        let e = sampler
            .sample(&SampleRequest {
                frame_features: None,
                ..req
            })
            .expect_err("missing");
        assert!(matches!(e, Error::InvalidArgument(_)), "{e}");
        let plain = Toy::new(5, 3);
        let e = CpuSampler::new(&plain).sample(&req).expect_err("unexpected");
        assert!(e.to_string().contains("without frame features"), "{e}");
    }

    #[test]
    fn injected_noise_is_used_in_loop_order() {
        let (dim, e, frames) = (5usize, 3usize, 4usize);
        let toy = Toy::new(dim, e);
        let sched = SpacedSchedule::new(1000, &Spacing::Ddim(10)).unwrap();
        let prosody = Array2::from_shape_fn((1, e), |(_, i)| i as f32);
        // inject exactly what the generator would draw: results must be identical
        let seed = 11u64;
        let per = frames * dim;
        let xt = Array3::from_shape_fn((1, frames, dim), |(_, n, d)| noise::normal(seed, (n * dim + d) as u64));
        let z = ndarray::Array4::from_shape_fn((1, 10, frames, dim), |(_, i, n, d)| {
            noise::normal(seed, ((1 + i) * per + n * dim + d) as u64)
        });
        let kind = SamplerKind::Ddim { eta: 1.0 };
        let mk = |noise: &Noise| {
            let req = SampleRequest {
                prosody: prosody.view(),
                frames,
                schedule: &sched,
                kind,
                guidance: 2.5,
                noise,
                inpaint: None,
                observer: None,
                frame_features: None,
            };
            CpuSampler::new(&toy).sample(&req)
        };
        let drawn = mk(&Noise::from_seed(seed)).unwrap();
        let injected = mk(&Noise {
            seed: 999,
            x_t: Some(xt),
            z: Some(z),
        })
        .unwrap();
        assert_eq!(drawn, injected);
        let wrong = Noise {
            seed,
            x_t: Some(Array3::zeros((1, frames + 1, dim))),
            z: None,
        };
        assert!(matches!(mk(&wrong), Err(Error::InvalidArgument(_))));
    }
}
