//! Gaussian diffusion: cosine schedule, respacing, DDPM and DDIM samplers with CFG.
//!
//! Mirrors MDM's `diffusion/` (guided-diffusion): [`schedule`] builds the float64 arrays,
//! [`respace`] keeps a subset of steps, [`step`] holds the per-step float32 scalars and the
//! element-wise update, and [`Sampler`] is the seam every backend implements (the CPU one is
//! [`cpu::CpuSampler`]; `s2m-gpu` implements it on wgpu).
//!
//! The sampling loop (both backends): x = x_T; for j = K-1 … 0: run the denoiser at the
//! **original** timestep `schedule.timesteps[j]` on x for the conditional and (when guidance
//! ≠ 1) the unconditional (zero prosody) batch, combine them with CFG
//! `x0̂ = u + s·(c - u)`, then `x = step::apply(step::coefs(schedule, kind, j), x0̂, x, z_j)`.
//! The model predicts x0; x0̂ is never clamped (MDM passes `clip_denoised=False`).
//!
//! A model with frame features (`denoiser.frame_features`, ours) also gets the batch's raw
//! features ([`SampleRequest::frame_features`]); a sampler embeds them ONCE per call
//! (`Mdm::frame_embedding` for the conditional rows, `embed_frames.bias` on every frame of the
//! unconditional rows, whose features are zero) and hands the same embedding to every step.

pub mod cpu;
pub mod respace;
pub mod schedule;
pub mod step;

use ndarray::{Array2, Array3, Array4, ArrayView2, ArrayView3, Axis, s};

pub use cpu::{CpuSampler, Denoise};
pub use respace::{SpacedSchedule, Spacing, SpacingRule};
pub use schedule::{ScheduleArrays, alphas_cumprod, cosine_betas, cosine_betas_with};
pub use step::{StepCoefs, apply, cfg, coefs};

use crate::noise;
use crate::{Error, Result};

/// Which reverse process to run.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum SamplerKind {
    /// Ancestral DDPM with the fixed small (posterior) variance.
    Ddpm,
    /// DDIM; `eta` = 0 is deterministic, `eta` > 0 adds σ·z per step.
    Ddim { eta: f32 },
}

/// Noise for a batch. Missing parts are drawn from the portable generator (crate::noise) at the
/// positions they would have had.
///
/// Sample b's stream (seed `seed + b`, wrapping) is `[K+1, N, 129]`: row 0 is x_T, row 1 + i the
/// z of the i-th step in loop order (i = K-1-j for spaced step j). An injected `z[b, i]` is the
/// same i-th step in loop order (the first at the noisiest step; K of them, the last one never
/// used).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Noise {
    /// The batch seed (sample b uses `seed + b`).
    pub seed: u64,
    /// Injected x_T, `[B, N, 129]`.
    pub x_t: Option<Array3<f32>>,
    /// Injected per-step noise, `[B, K, N, 129]`, in loop order.
    pub z: Option<Array4<f32>>,
}

impl Noise {
    /// All noise from the portable generator with this seed.
    pub fn from_seed(seed: u64) -> Self {
        Self {
            seed,
            x_t: None,
            z: None,
        }
    }

    /// Check injected shapes against a batch of `batch` samples, `steps` kept steps, `frames`
    /// frames of `dim` values.
    pub fn validate(&self, batch: usize, steps: usize, frames: usize, dim: usize) -> Result<()> {
        if let Some(x) = &self.x_t
            && x.shape() != [batch, frames, dim]
        {
            return Err(Error::InvalidArgument(format!(
                "injected x_T has shape {:?}, expected [{batch}, {frames}, {dim}]",
                x.shape()
            )));
        }
        if let Some(z) = &self.z
            && z.shape() != [batch, steps, frames, dim]
        {
            return Err(Error::InvalidArgument(format!(
                "injected step noise has shape {:?}, expected [{batch}, {steps}, {frames}, {dim}]",
                z.shape()
            )));
        }
        if self.x_t.as_ref().is_some_and(|x| !x.iter().all(|v| v.is_finite())) {
            return Err(Error::NonFinite("injected x_T".into()));
        }
        if self.z.as_ref().is_some_and(|z| !z.iter().all(|v| v.is_finite())) {
            return Err(Error::NonFinite("injected step noise".into()));
        }
        Ok(())
    }

    /// x_T of sample b, `[frames, dim]` (injected, or stream row 0).
    pub fn x_t_for(&self, b: usize, frames: usize, dim: usize) -> Result<Array2<f32>> {
        let mut out = Array2::zeros((frames, dim));
        // A freshly allocated Array2 is in standard layout.
        let buf = out
            .as_slice_mut()
            .ok_or_else(|| Error::Internal("non-contiguous buffer".into()))?;
        self.x_t_into(b, buf)?;
        Ok(out)
    }

    /// Write x_T of sample b into `out` (`frames·dim` values, frame-major).
    pub fn x_t_into(&self, b: usize, out: &mut [f32]) -> Result<()> {
        match &self.x_t {
            Some(x) => copy_row((b < x.len_of(Axis(0))).then(|| x.index_axis(Axis(0), b)), out, "x_T"),
            None => {
                noise::fill_normals(noise::stream_seed(self.seed, b), 0, out);
                Ok(())
            }
        }
    }

    /// Write the z of spaced step j (of `steps` kept steps) of sample b into `out`
    /// (`frames·dim` values, frame-major): injected `z[b, K-1-j]`, or stream row `1 + (K-1-j)`.
    pub fn z_for(&self, b: usize, j: usize, steps: usize, out: &mut [f32]) -> Result<()> {
        if j >= steps {
            return Err(Error::InvalidArgument(format!("step {j} of a {steps}-step schedule")));
        }
        let i = steps - 1 - j;
        match &self.z {
            Some(z) => {
                let ok = b < z.len_of(Axis(0)) && i < z.len_of(Axis(1));
                copy_row(ok.then(|| z.slice(s![b, i, .., ..])), out, "step noise")
            }
            None => {
                let n = out.len() as u64;
                noise::fill_normals(noise::stream_seed(self.seed, b), z_row(steps, j) as u64 * n, out);
                Ok(())
            }
        }
    }
}

/// The row of a sample's noise stream `[K+1, N, 129]` that holds the z of spaced step j:
/// `1 + (K-1-j)` (row 0 is x_T). Flat start = row · N · 129.
pub fn z_row(steps: usize, j: usize) -> usize {
    1 + (steps - 1 - j)
}

/// Copy one injected `[N, 129]` row into `out` (no allocation).
fn copy_row(row: Option<ArrayView2<'_, f32>>, out: &mut [f32], what: &str) -> Result<()> {
    match row {
        Some(r) if r.len() == out.len() => {
            for (o, &v) in out.iter_mut().zip(r.iter()) {
                *o = v;
            }
            Ok(())
        }
        Some(r) => Err(Error::InvalidArgument(format!(
            "injected {what} row has {} values, expected {}",
            r.len(),
            out.len()
        ))),
        None => Err(Error::InvalidArgument(format!(
            "injected {what} has no row for this sample"
        ))),
    }
}

/// One guided sampling run for a batch.
#[derive(Clone, Copy, Debug)]
pub struct SampleRequest<'a> {
    /// Prosody embeddings, `[B, E]` (one row per sample; a zero row is the null condition).
    pub prosody: ArrayView2<'a, f32>,
    /// N, motion frames per sample.
    pub frames: usize,
    /// The (respaced) schedule; the model sees `schedule.timesteps[j]`.
    pub schedule: &'a SpacedSchedule,
    /// DDPM or DDIM.
    pub kind: SamplerKind,
    /// CFG scale s (1 = conditional only, the unconditional pass is skipped).
    pub guidance: f32,
    /// x_T and per-step noise.
    pub noise: &'a Noise,
    /// Frames pinned by inpainting (windowed generation's seams); `None` for free sampling.
    pub inpaint: Option<Inpaint<'a>>,
    /// Told after every step; it can cancel the loop.
    pub observer: Option<&'a dyn StepObserver>,
    /// The raw frame features of the batch, `[B, N, frame_dim]` (`crate::frame_features`; the
    /// conditional rows: the unconditional pass gets zero features, i.e. `embed_frames.bias`),
    /// for a model with frame features; `None` for one without (MDM).
    pub frame_features: Option<ArrayView3<'a, f32>>,
}

/// Inpainting of the first P frames (MDM's in-betweening, done on x_t): before every denoiser
/// call of spaced step j, `x[b, ..P] = sqrt(ᾱ_j)·known[b] + sqrt(1 - ᾱ_j)·eps[b]` (ᾱ of the
/// respaced schedule, computed in f64 and rounded once), so the model sees the known frames at
/// the noise level of the rest and continues them. `eps` is drawn once per call (a fixed
/// forward-noise path, consistent with DDIM's deterministic trajectory); the caller decides what
/// the output keeps on those frames.
#[derive(Clone, Copy, Debug)]
pub struct Inpaint<'a> {
    /// Normalised x0 of the pinned frames, `[B, P, 129]`, P ≤ frames.
    pub known: ndarray::ArrayView3<'a, f32>,
    /// Their forward noise, `[B, P, 129]`.
    pub eps: ndarray::ArrayView3<'a, f32>,
}

impl Inpaint<'_> {
    /// P, the number of pinned frames.
    pub fn frames(&self) -> usize {
        self.known.shape()[1]
    }

    /// Write the pinned frames of sample b at spaced step j of `schedule` into `x` (sample b's
    /// `[frames·dim]` values, frame-major).
    pub fn apply(&self, schedule: &SpacedSchedule, j: usize, b: usize, x: &mut [f32]) {
        let ab = schedule.arrays.alphas_cumprod[j];
        let (ca, cb) = (ab.sqrt() as f32, (1.0 - ab).sqrt() as f32);
        let known = self.known.index_axis(Axis(0), b);
        let eps = self.eps.index_axis(Axis(0), b);
        for ((o, &k), &e) in x.iter_mut().zip(known.iter()).zip(eps.iter()) {
            *o = ca * k + cb * e;
        }
    }
}

/// Told by a sampler after each of its steps: `done` of `total` steps finished. Returning
/// `ControlFlow::Break(())` cancels the call, which then fails with [`Error::Cancelled`].
/// `Sync` so one observer can watch a sampler on another thread.
pub trait StepObserver: Sync {
    /// After step `done` (1-based) of `total`.
    fn step(&self, done: usize, total: usize) -> std::ops::ControlFlow<()>;
}

impl<F: Fn(usize, usize) -> std::ops::ControlFlow<()> + Sync> StepObserver for F {
    fn step(&self, done: usize, total: usize) -> std::ops::ControlFlow<()> {
        self(done, total)
    }
}

impl std::fmt::Debug for dyn StepObserver + '_ {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("StepObserver")
    }
}

/// Tell `observer` (if any) that step `done` of `total` finished; `Err(Cancelled)` when it
/// asks to stop.
pub fn notify(observer: Option<&dyn StepObserver>, done: usize, total: usize) -> Result<()> {
    match observer.map(|o| o.step(done, total)) {
        Some(std::ops::ControlFlow::Break(())) => Err(Error::Cancelled(format!("after step {done} of {total}"))),
        _ => Ok(()),
    }
}

impl SampleRequest<'_> {
    /// B, the batch size.
    pub fn batch(&self) -> usize {
        self.prosody.nrows()
    }

    /// Whether the unconditional pass runs (guidance ≠ 1; the reference only wraps the model in
    /// its classifier-free sampler when the scale is not 1).
    pub fn uses_uncond(&self) -> bool {
        self.guidance != 1.0
    }

    /// Check shapes and ranges for a model with `dim` motion values and `prosody_dim` E, and no
    /// frame features (a request carrying some is refused: [`Self::validate_with_frames`]).
    pub fn validate(&self, dim: usize, prosody_dim: usize) -> Result<()> {
        self.validate_with_frames(dim, prosody_dim, 0)
    }

    /// [`Self::validate`] for a model with `frame_dim` values of frame features per frame
    /// (0: none): `frame_features` must then be `[B, N, frame_dim]` and finite, and absent when
    /// `frame_dim` is 0.
    pub fn validate_with_frames(&self, dim: usize, prosody_dim: usize, frame_dim: usize) -> Result<()> {
        let bad = |m: String| Err(Error::InvalidArgument(m));
        if self.batch() == 0 {
            return bad("batch of 0 samples (prosody has no rows)".into());
        }
        if self.prosody.ncols() != prosody_dim {
            return bad(format!(
                "prosody has {} values per row, the model expects {prosody_dim}",
                self.prosody.ncols()
            ));
        }
        if self.frames == 0 {
            return bad("frames must be at least 1".into());
        }
        if !self.guidance.is_finite() {
            return bad(format!("guidance scale {} is not finite", self.guidance));
        }
        if let SamplerKind::Ddim { eta } = self.kind
            && !(eta.is_finite() && eta >= 0.0)
        {
            return bad(format!("DDIM eta {eta} must be finite and >= 0"));
        }
        if self.schedule.is_empty() {
            return bad("schedule has no steps".into());
        }
        if !self.prosody.iter().all(|v| v.is_finite()) {
            return Err(Error::NonFinite("prosody embedding".into()));
        }
        if let Some(ip) = &self.inpaint {
            let want = [self.batch(), ip.frames(), dim];
            if ip.known.shape() != want || ip.eps.shape() != want || ip.frames() > self.frames {
                return bad(format!(
                    "inpainting shapes known {:?} / eps {:?}, expected [{}, P ≤ {}, {dim}] both",
                    ip.known.shape(),
                    ip.eps.shape(),
                    self.batch(),
                    self.frames
                ));
            }
            if !ip.known.iter().chain(ip.eps.iter()).all(|v| v.is_finite()) {
                return Err(Error::NonFinite("inpainted frames".into()));
            }
        }
        match (&self.frame_features, frame_dim) {
            (None, 0) => {}
            (Some(f), 0) => {
                return bad(format!(
                    "frame features of shape {:?} for a model without frame features",
                    f.shape()
                ));
            }
            (None, k) => {
                return bad(format!(
                    "the model is conditioned on frame features: the request needs them as [{}, {}, {k}]",
                    self.batch(),
                    self.frames
                ));
            }
            (Some(f), k) => {
                if f.shape() != [self.batch(), self.frames, k] {
                    return bad(format!(
                        "frame features have shape {:?}, expected [{}, {}, {k}]",
                        f.shape(),
                        self.batch(),
                        self.frames
                    ));
                }
                if !f.iter().all(|v| v.is_finite()) {
                    return Err(Error::NonFinite("frame features".into()));
                }
            }
        }
        self.noise.validate(self.batch(), self.schedule.len(), self.frames, dim)
    }
}

/// The seam every backend implements: run the guided sampling loop.
pub trait Sampler {
    /// Returns the normalised x0 [B, N, 129].
    fn sample(&mut self, req: &SampleRequest<'_>) -> Result<Array3<f32>>;
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::Array2;

    #[test]
    fn noise_positions() {
        let n = Noise::from_seed(9);
        let (frames, dim, k) = (3usize, 4usize, 5usize);
        let x = n.x_t_for(1, frames, dim).unwrap();
        assert_eq!(x[[0, 1]], noise::normal(10, 1));
        assert_eq!(x[[2, 3]], noise::normal(10, 11));
        let mut z = vec![0f32; frames * dim];
        // j = K-1 is the first step in loop order: stream row 1
        n.z_for(0, k - 1, k, &mut z).unwrap();
        assert_eq!(z[0], noise::normal(9, 12));
        n.z_for(0, 0, k, &mut z).unwrap();
        assert_eq!(z[1], noise::normal(9, (k * 12 + 1) as u64));
        assert!(n.z_for(0, k, k, &mut z).is_err());
    }

    #[test]
    fn injected_noise_and_mixing() {
        let xt = Array3::from_shape_fn((2, 3, 4), |(b, i, j)| (b * 100 + i * 10 + j) as f32);
        let z = Array4::from_shape_fn((2, 5, 3, 4), |(b, s, i, j)| (b * 1000 + s * 100 + i * 10 + j) as f32);
        let n = Noise {
            seed: 1,
            x_t: Some(xt.clone()),
            z: Some(z.clone()),
        };
        n.validate(2, 5, 3, 4).unwrap();
        assert!(n.validate(2, 4, 3, 4).is_err());
        assert!(n.validate(1, 5, 3, 4).is_err());
        assert_eq!(n.x_t_for(1, 3, 4).unwrap(), xt.slice(s![1, .., ..]));
        let mut buf = vec![0f32; 12];
        n.z_for(1, 4, 5, &mut buf).unwrap(); // first in loop order
        assert_eq!(buf, z.slice(s![1, 0, .., ..]).iter().copied().collect::<Vec<_>>());
        n.z_for(1, 0, 5, &mut buf).unwrap(); // last in loop order
        assert_eq!(buf[0], 1400.0);
        // x_T injected, z drawn at its stream position
        let n = Noise {
            seed: 1,
            x_t: Some(xt),
            z: None,
        };
        n.z_for(0, 4, 5, &mut buf).unwrap();
        assert_eq!(buf[0], noise::normal(1, 12));
        let mut bad = Array3::<f32>::zeros((2, 3, 4));
        bad[[0, 0, 0]] = f32::NAN;
        assert!(
            Noise {
                seed: 0,
                x_t: Some(bad),
                z: None
            }
            .validate(2, 5, 3, 4)
            .is_err()
        );
    }

    #[test]
    fn request_validation() {
        let sched = SpacedSchedule::new(1000, &Spacing::Ddim(10)).unwrap();
        let noise = Noise::from_seed(0);
        let p = Array2::<f32>::zeros((2, 4));
        let ok = SampleRequest {
            prosody: p.view(),
            frames: 3,
            schedule: &sched,
            kind: SamplerKind::Ddim { eta: 0.0 },
            guidance: 2.5,
            noise: &noise,
            inpaint: None,
            observer: None,
            frame_features: None,
        };
        ok.validate(129, 4).unwrap();
        assert!(ok.validate(129, 5).is_err());
        assert!(SampleRequest { frames: 0, ..ok }.validate(129, 4).is_err());
        assert!(
            SampleRequest {
                guidance: f32::NAN,
                ..ok
            }
            .validate(129, 4)
            .is_err()
        );
        assert!(
            SampleRequest {
                kind: SamplerKind::Ddim { eta: -0.1 },
                ..ok
            }
            .validate(129, 4)
            .is_err()
        );
        assert!(
            SampleRequest {
                kind: SamplerKind::Ddim { eta: f32::INFINITY },
                ..ok
            }
            .validate(129, 4)
            .is_err()
        );
        let empty = Array2::<f32>::zeros((0, 4));
        assert!(
            SampleRequest {
                prosody: empty.view(),
                ..ok
            }
            .validate(129, 4)
            .is_err()
        );
        let mut nan = Array2::<f32>::zeros((2, 4));
        nan[[1, 1]] = f32::NAN;
        assert!(
            SampleRequest {
                prosody: nan.view(),
                ..ok
            }
            .validate(129, 4)
            .is_err()
        );
        // Frame features: [B, N, frame_dim], finite, present exactly when the model has them.
        let f = Array3::<f32>::zeros((2, 3, 5));
        let with = SampleRequest {
            frame_features: Some(f.view()),
            ..ok
        };
        with.validate_with_frames(129, 4, 5).unwrap();
        assert!(ok.validate_with_frames(129, 4, 0).is_ok());
        for (req, frame_dim, want) in [
            (with, 0, "without frame features"),
            (with, 6, "expected [2, 3, 6]"),
            (ok, 5, "needs them as [2, 3, 5]"),
        ] {
            let e = req.validate_with_frames(129, 4, frame_dim).expect_err(want).to_string();
            assert!(e.contains(want), "{e}");
        }
        assert!(
            with.validate(129, 4).is_err(),
            "validate is for models without frame features"
        );
        let short = Array3::<f32>::zeros((2, 2, 5));
        let e = SampleRequest {
            frame_features: Some(short.view()),
            ..ok
        }
        .validate_with_frames(129, 4, 5)
        .expect_err("N");
        assert!(e.to_string().contains("[2, 2, 5]"), "{e}");
        let mut nan = Array3::<f32>::zeros((2, 3, 5));
        nan[[1, 2, 4]] = f32::NAN;
        let e = SampleRequest {
            frame_features: Some(nan.view()),
            ..ok
        }
        .validate_with_frames(129, 4, 5)
        .expect_err("NaN");
        assert!(matches!(e, Error::NonFinite(_)), "{e}");
    }
}
