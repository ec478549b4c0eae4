//! [`GpuSampler`]: the guided sampling loop on the device.
//!
//! Per call: upload the prosody rows `[e_0 … e_{B-1}, 0 … 0]`, x_T and (models with frame
//! features) the batch's frame features `[B, N, frame_dim]` once; per kept step j
//! (noisiest first) write two things with `queue.write_buffer` — nothing else crosses the
//! bus — the step's f32 scalars ([`s2m_core::diffusion::step::coefs`], the same values the CPU
//! uses), and the step's noise z generated on the host by the portable generator into a
//! reused Vec (so the same seed gives the same motion on CPU and GPU); then ONE submit
//! holding `pe[t]` copy → forward over 2B sequences (cond and uncond batched) → CFG + step;
//! the first step's submit starts with the frame embedding (`embed_frames` of the features,
//! computed once per call: the unconditional half takes its bias, as zero features would).
//! With inpainting (windowed generation), each step also writes the pinned frames of x, noised
//! to the step's level (a few KB). One readback at the end. At most two steps are in flight (the host waits on step j-2), which
//! bounds the staging memory of the writes without stalling the device.

use std::sync::Arc;

use ndarray::Array3;
#[cfg(feature = "testing")]
use s2m_core::diffusion::{Noise, SamplerKind, SpacedSchedule};
use s2m_core::diffusion::{SampleRequest, Sampler, coefs};
use s2m_core::mdm::Mdm;

use crate::forward::{GpuDenoiser, Shape};
use crate::kernels::StepParams;
use crate::{Error, GpuContext, Result};

/// Traffic of the last [`GpuSampler`] run.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct SampleStats {
    /// Diffusion steps run.
    pub steps: usize,
    /// `queue.submit` calls inside the step loop.
    pub submits: u64,
    /// The most submits any single step made (the invariant: ≤ 1).
    pub max_submits_per_step: u64,
    /// Readbacks during the whole call (the invariant: 1).
    pub readbacks: u64,
    /// Bytes read back during the whole call (B·N·129·4 + 4: the sample and the overflow slot).
    pub bytes_read_back: u64,
    /// Bytes read back before the final readback (the invariant: 0).
    pub bytes_read_back_in_loop: u64,
    /// Whether the workspace had to be (re)allocated for this call.
    pub allocated: bool,
}

/// The guided DDPM/DDIM sampler on wgpu; implements [`Sampler`].
#[derive(Debug)]
pub struct GpuSampler {
    den: GpuDenoiser,
    stats: SampleStats,
    /// Host staging for x_T and each step's z, `[B, N, 129]`, reused across steps and calls.
    host: Vec<f32>,
    prosody: Vec<f32>,
    /// Host staging for the frame features `[B, N, frame_dim]` (frame models), reused.
    feats: Vec<f32>,
    /// Host staging for one sample's inpainted frames, reused.
    pinned: Vec<f32>,
}

impl GpuSampler {
    /// Upload `mdm`'s weights (once; they stay resident).
    pub fn new(ctx: Arc<GpuContext>, mdm: &Mdm) -> Result<Self> {
        Ok(Self {
            den: GpuDenoiser::new(ctx, mdm)?,
            stats: SampleStats::default(),
            host: Vec::new(),
            prosody: Vec::new(),
            feats: Vec::new(),
            pinned: Vec::new(),
        })
    }

    /// Traffic of the last call to [`Sampler::sample`].
    pub fn last_stats(&self) -> SampleStats {
        self.stats
    }

    /// The denoiser (weights and workspace).
    pub fn denoiser(&self) -> &GpuDenoiser {
        &self.den
    }

    /// Per-kernel report hook (`examples/report.rs`): one guided step for `batch × frames` at
    /// spaced step `j` of `schedule` (DDPM, guidance 2.5) — the step uniform and the step's
    /// noise z generated and written, then one submit of forward over `2·batch` sequences +
    /// CFG/step — and a wait for the device. Runs on whatever x the buffers hold (the update is
    /// applied to it). Not the sampling loop: [`Sampler::sample`] keeps two steps in flight
    /// and waits only at its final readback; `benches/gpu.rs` times `sample` itself.
    #[cfg(feature = "testing")]
    pub fn bench_step(&mut self, batch: usize, frames: usize, schedule: &SpacedSchedule, j: usize) -> Result<()> {
        if j >= schedule.len() {
            return Err(Error::InvalidArgument(format!(
                "step {j} of a {}-step schedule",
                schedule.len()
            )));
        }
        let dim = self.den.model().cfg.motion_dim;
        self.den.ensure(Shape {
            batch,
            seqs: 2 * batch,
            frames,
        })?;
        let params = StepParams::new(&coefs(schedule, SamplerKind::Ddpm, j), true, 2.5, batch, frames, dim);
        self.host.resize(batch * frames * dim, 0.0);
        let noise = Noise::from_seed(0);
        for (b, zb) in self.host.chunks_exact_mut(frames * dim).enumerate() {
            noise.z_for(b, j, schedule.len(), zb)?;
        }
        self.submit_step(&params, schedule.timesteps[j], false)?;
        self.den.context().wait()
    }

    /// Write the step uniform and `self.host` as z, then record and submit one step
    /// (`pe[t]` copy → forward → CFG + update) in ONE submit; `first` (the call's first step)
    /// records the once-per-call launches (the frame embedding) ahead of it in that submit.
    fn submit_step(&self, params: &StepParams, t: usize, first: bool) -> Result<wgpu::SubmissionIndex> {
        let ws = self
            .den
            .workspace()
            .ok_or_else(|| Error::InvalidArgument("no workspace".into()))?;
        let ctx = self.den.context();
        ctx.scoped("diffusion step", || -> Result<wgpu::SubmissionIndex> {
            let q = ctx.queue();
            q.write_buffer(&ws.buffers.step_params, 0, bytemuck::bytes_of(params));
            q.write_buffer(&ws.buffers.z, 0, bytemuck::cast_slice(&self.host));
            let mut enc = ctx
                .device()
                .create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("step") });
            if first {
                self.den.encode_per_call(&mut enc)?;
            }
            self.den.encode(&mut enc, t, true)?;
            Ok(ctx.submit(enc.finish()))
        })?
    }

    fn run(&mut self, req: &SampleRequest<'_>) -> Result<Array3<f32>> {
        let cfg = self.den.model().cfg.clone();
        req.validate_with_frames(cfg.motion_dim, cfg.prosody_dim, cfg.frame_dim)?;
        let dim = cfg.motion_dim;
        let (batch, frames, steps) = (req.batch(), req.frames, req.schedule.len());
        if let Some(&t) = req.schedule.timesteps.iter().find(|&&t| t >= self.den.model().pe_rows) {
            return Err(Error::InvalidArgument(format!(
                "timestep {t} outside the pe table ({} rows)",
                self.den.model().pe_rows
            )));
        }
        let guided = req.uses_uncond();
        let seqs = if guided { 2 * batch } else { batch };
        let per = frames * dim;
        let ctx = Arc::clone(self.den.context());
        let start = ctx.counters();
        let shape = Shape { batch, seqs, frames };
        let allocated = self.den.ensure(shape)?;

        // Once per call: prosody rows (zeros for the null condition), the frame features of the
        // conditional sequences (the null half's frame embedding is embed_frames.bias) and x_T.
        // (validate_with_frames checked them: [B, N, frame_dim], finite, present exactly for a
        // model with frame features.)
        self.feats.clear();
        if let Some(f) = req.frame_features {
            self.feats.extend(f.iter().copied());
        }
        let feats = req.frame_features.is_some().then_some(&self.feats[..]);
        self.prosody.clear();
        self.prosody.extend(req.prosody.iter().copied());
        self.prosody.resize(seqs * cfg.prosody_dim, 0.0);
        self.host.resize(batch * per, 0.0);
        for (b, xb) in self.host.chunks_exact_mut(per).enumerate() {
            req.noise.x_t_into(b, xb)?;
        }
        self.den.write_inputs(&self.host, &self.prosody, feats)?;
        let mut stats = SampleStats {
            steps,
            allocated,
            ..Default::default()
        };
        let mut in_flight: [Option<wgpu::SubmissionIndex>; 2] = [None, None];
        for j in (0..steps).rev() {
            let t = req.schedule.timesteps[j];
            let before_step = ctx.counters().submits;
            let mut params = StepParams::new(
                &coefs(req.schedule, req.kind, j),
                guided,
                req.guidance,
                batch,
                frames,
                dim,
            );
            params.step = (j + 1) as u32;
            for (b, zb) in self.host.chunks_exact_mut(per).enumerate() {
                req.noise.z_for(b, j, steps, zb)?;
            }
            if let Some(ip) = &req.inpaint {
                self.pinned.resize(ip.frames() * dim, 0.0);
                for b in 0..batch {
                    ip.apply(req.schedule, j, b, &mut self.pinned);
                    self.den.write_x_at(b * per, &self.pinned)?;
                }
            }
            let index = self.submit_step(&params, t, j + 1 == steps)?;
            let n = ctx.counters().submits - before_step;
            stats.max_submits_per_step = stats.max_submits_per_step.max(n);
            // Throttle: keep at most two steps queued.
            if let Some(old) = in_flight[0].take() {
                ctx.device()
                    .poll(wgpu::PollType::Wait {
                        submission_index: Some(old),
                        timeout: None,
                    })
                    .map_err(|e| Error::Readback {
                        label: "step wait".into(),
                        message: e.to_string(),
                    })?;
            }
            in_flight[0] = in_flight[1].take();
            in_flight[1] = Some(index);
            s2m_core::diffusion::notify(req.observer, steps - j, steps)?;
        }
        let mid = ctx.counters();
        stats.submits = mid.submits - start.submits;
        stats.bytes_read_back_in_loop = mid.bytes_read_back - start.bytes_read_back;

        let x_buf = &self
            .den
            .workspace()
            .ok_or_else(|| Error::InvalidArgument("no workspace".into()))?
            .buffers
            .x;
        // x and the step kernel's overflow slot, in the one readback.
        let mut x = ctx.read_f32("sample x0", x_buf, 0, batch * per + 1)?;
        let overflow = x.pop().unwrap_or(0.0);
        let end = ctx.counters();
        stats.readbacks = end.readbacks - start.readbacks;
        stats.bytes_read_back = end.bytes_read_back - start.bytes_read_back;
        self.stats = stats;
        if overflow != 0.0 {
            let j = (overflow as usize).saturating_sub(1);
            let t = req.schedule.timesteps.get(j).copied().unwrap_or(0);
            return Err(Error::Core(s2m_core::Error::NonFinite(format!(
                "sampling overflowed at step t = {t} (guidance {}): the model's outputs or the guidance scale exceed f32",
                req.guidance
            ))));
        }
        if let Some(i) = x.iter().position(|v| !v.is_finite()) {
            return Err(Error::Core(s2m_core::Error::NonFinite(format!(
                "sampled motion (sample {}, frame {}, value {})",
                i / per,
                (i % per) / dim,
                i % dim
            ))));
        }
        Array3::from_shape_vec((batch, frames, dim), x).map_err(|e| Error::InvalidArgument(e.to_string()))
    }
}

impl Sampler for GpuSampler {
    fn sample(&mut self, req: &SampleRequest<'_>) -> s2m_core::Result<Array3<f32>> {
        self.run(req).map_err(Into::into)
    }
}
