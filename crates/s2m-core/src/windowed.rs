//! Audio of any length: generation in overlapping windows, pushed chunk by chunk.
//!
//! The model generates at most `max_frames` frames (10 s for the demo and paper models) from
//! one prosody vector. Longer audio is cut into windows of W frames that overlap by O
//! ([`WindowOptions`]):
//!
//! ```text
//! window 0  [0, W)                      prosody of its own audio, free sampling
//! window k  [s_k, s_k + W)              s_k = end_{k-1} - O; the last window ends at the
//!                                       audio's end: s = min(end_{k-1} - O, N - W)
//! seam      the first shared frames [s_k, end_{k-1} - C) (O - C of them, more for the last
//!           window) are INPAINTED: while window k samples, they are replaced before every
//!           denoiser call by the previous window's x0 on those frames noised to the step's
//!           level (MDM's in-betweening, done on x_t), so window k continues window k-1; the
//!           last C shared frames [end_{k-1} - C, end_{k-1}) are free in window k and a
//!           linear CROSSFADE over them hands over from k-1 to k
//! ```
//!
//! What is emitted, in normalised units before denormalising (`x0_k` is window k's sampler
//! output): a frame before `end_{k-1} - C` is window k-1's own `x0_{k-1}` (window k's output on
//! its inpainted frames is dropped); crossfade frame `f = end_{k-1} - C + i`, `i` in `0..C`, is
//! `old + w_i·(new − old)` with `old = x0_{k-1}[f]`, `new = x0_k[f]` and `w_i = (i + 1)/(C + 1)`
//! (so the inpainted/free boundary inside window k, where a weak model can jump, weighs
//! `1/(C+1)` there); a frame from `end_{k-1}` on is window k's own `x0_k`.
//!
//! Each window is conditioned on the prosody vector of its own audio (a window's worth of
//! style) and, for a model with frame features, on the features of exactly its own frames'
//! samples `[sample_of(start), sample_of(end))` (both from one encoder pass,
//! [`Model::condition`]; a model without frame features reads its last window's audio to the
//! end of the stream, as it always has), and draws its noise from seed
//! `seed + k·0x9E37_79B9_7F4A_7C15` ([`WINDOW_SEED_STRIDE`]; window 0 uses `seed`, so audio
//! that fits one window gives exactly [`crate::pipeline::generate`]'s single-window result);
//! the inpainted frames' forward noise is sample b's stream of that seed from value
//! `(K + 1)·N·129` on (after its x_T and step noise). Memory is bounded by about two windows of
//! 16 kHz audio plus one window of motion, however long the stream: [`Streamer::push`] takes
//! audio as it arrives and hands finished motion to a callback; [`Streamer::finish`] flushes
//! the last window.
//!
//! This module sits below [`crate::pipeline`] (which calls [`generate_from_source`] for long
//! audio) and never imports it; [`WindowOptions`], [`Progress`] and [`ProgressObserver`] are
//! defined with the other options and re-exported here.

use std::borrow::Borrow;
use std::ops::ControlFlow;
use std::sync::Arc;

use ndarray::{Array1, Array3, ArrayView2, Axis, s};

use crate::audio;
use crate::diffusion::{Inpaint, Noise, SampleRequest, Sampler, SpacedSchedule, StepObserver};
use crate::error::{Error, Result};
use crate::export::Skeleton;
use crate::model::{Model, denormalise};
use crate::noise;
use crate::options::{GenerateOptions, check_options};

pub use crate::options::{DEFAULT_CROSSFADE, DEFAULT_OVERLAP, Progress, ProgressObserver, WindowOptions};

/// Seed offset between consecutive windows (the 64-bit golden ratio).
pub const WINDOW_SEED_STRIDE: u64 = 0x9E37_79B9_7F4A_7C15;

/// Finished motion: frames `start .. start + data.dim().1` of every sample, denormalised
/// `[B, n, 129]` axis-angle.
#[derive(Clone, Debug, PartialEq)]
pub struct MotionChunk {
    pub start: usize,
    pub data: Array3<f32>,
}

impl MotionChunk {
    /// Sample b's local joint rotations on `skeleton`, `[n, joints, 4]` for frames
    /// `start .. start + n` ([`local_quaternions`]; joint names `skeleton.names`, parents
    /// `skeleton.parents`). Errors: `b` out of range is `InvalidArgument`; otherwise as
    /// [`local_quaternions`].
    pub fn local_quaternions(&self, b: usize, skeleton: &Skeleton) -> Result<Array3<f32>> {
        let samples = self.data.dim().0;
        if b >= samples {
            return Err(Error::InvalidArgument(format!(
                "sample {b} of a motion chunk with {samples} samples"
            )));
        }
        local_quaternions(self.data.index_axis(Axis(0), b), skeleton)
    }
}

/// The local rotation of every joint of `skeleton` in every frame of `motion` (`[frames, 129]`
/// axis-angle: one sample of a [`MotionChunk`] or a [`crate::pipeline::Motion`]), as unit
/// quaternions `[frames, joints, 4]` in `x, y, z, w` order (glTF's, three.js's, glam's): joint
/// k's rotation relative to its parent `skeleton.parents[k]` (names `skeleton.names`), joint 0
/// (the pelvis, the root) the identity, the finger joints including the skeleton's hand rest
/// pose. The same numbers as the `.json` export ([`crate::export::json`]), with its
/// convention: the rest pose has no rotations, world(k) = world(parent) · T(offset) · R(q), and
/// one joint's consecutive frames are sign-continuous (dot ≥ 0) within one call, so lerp +
/// normalise between frames takes the short way (across calls, e.g. stream chunks, negate a
/// chunk's first frame of a joint when its dot with the last one shown is negative).
///
/// Errors: motion that is not `[T ≥ 1, 129]` or not finite, or a skeleton that is not the
/// 44-joint one, are `InvalidArgument`/`NonFinite` ([`crate::export::check_motion`],
/// [`Skeleton::validate`]).
pub fn local_quaternions(motion: ArrayView2<'_, f32>, skeleton: &Skeleton) -> Result<Array3<f32>> {
    crate::export::check_motion(motion, 1)?;
    skeleton.validate()?;
    let joints = skeleton.len();
    let q: Vec<f32> = crate::export::continuous_rotations(motion, skeleton)
        .iter()
        .flat_map(|q| q.to_array().map(|x| x as f32))
        .collect();
    Array3::from_shape_vec((motion.nrows(), joints, 4), q).map_err(|e| Error::Internal(e.to_string()))
}

/// One sampled window: its frames `[start, end)` and the prosody vector that conditioned them
/// ([`crate::pipeline::Motion::windows`]).
#[derive(Clone, Debug, PartialEq)]
pub struct SampledWindow {
    pub start: usize,
    pub end: usize,
    pub prosody: Array1<f32>,
}

/// A window's normalised x0 kept for the next seam.
#[derive(Debug)]
struct Prev {
    start: usize,
    x0: Array3<f32>,
}

/// Windowed generation over pushed 16 kHz audio (see the module docs). Holds its model by any
/// `Borrow<Model>`: `&Model`, or `Arc<Model>` for a streamer that owns what it needs (`'static`,
/// and `Send` like the model, so it can run on a worker thread).
#[derive(Debug)]
pub struct Streamer<M: Borrow<Model>> {
    model: M,
    opts: GenerateOptions,
    schedule: SpacedSchedule,
    guidance: f32,
    w: usize,
    o: usize,
    c: usize,
    /// The 16 kHz audio pushed so far (what is still needed of it).
    audio: Pushed,
    /// Total samples, when the caller knows them (progress only).
    total_hint: Option<u64>,
    prev: Option<Prev>,
    /// Frames handed out so far.
    emitted: usize,
    window: usize,
    done: bool,
    observer: Option<Arc<dyn ProgressObserver>>,
    /// Every window sampled so far, when recorded ([`generate_from_source`], whose caller holds
    /// the whole motion anyway); `None` for plain streaming, whose memory stays bounded.
    sampled: Option<Vec<SampledWindow>>,
    /// The model has frame features: every window reads exactly its frames' samples.
    exact_spans: bool,
}

impl<M: Borrow<Model>> Streamer<M> {
    /// A streamer for `model` with these options (sampler, steps, guidance, seed, num_samples,
    /// prosody override, window, observer). Injected noise (`noise_x_t`, `noise_z`) is for
    /// single-window calls ([`crate::pipeline::generate`]) and refused here.
    pub fn new(model: M, opts: &GenerateOptions) -> Result<Self> {
        let m = model.borrow();
        let (schedule, (w, o, c)) = check_options(m, opts)?;
        if opts.noise_x_t.is_some() || opts.noise_z.is_some() {
            return Err(Error::InvalidArgument(
                "injected noise is only supported for audio that fits one window".into(),
            ));
        }
        Ok(Self {
            guidance: opts.guidance.unwrap_or(m.config.diffusion.guidance_scale),
            opts: opts.clone(),
            schedule,
            w,
            o,
            c,
            audio: Pushed::default(),
            total_hint: None,
            prev: None,
            emitted: 0,
            window: 0,
            done: false,
            observer: opts.observer.clone(),
            sampled: None,
            exact_spans: m.frame_features()?.is_some(),
            model,
        })
    }

    /// The model.
    pub fn model(&self) -> &Model {
        self.model.borrow()
    }

    /// Tell the streamer how many 16 kHz samples will come (for [`Progress::windows`]).
    pub fn set_total_samples(&mut self, n: u64) {
        self.total_hint = Some(n);
    }

    /// Windows the whole audio needs, when its length is known.
    pub fn windows(&self) -> Option<usize> {
        self.total_hint
            .map(|n| WindowOptions::count(self.w, self.o, frames_of(n, self.model())))
    }

    /// Frames handed to `emit` so far.
    pub fn emitted(&self) -> usize {
        self.emitted
    }

    /// Append 16 kHz mono samples; every window that is complete (and not the last) is
    /// sampled, and its finished frames go to `emit`.
    pub fn push(
        &mut self,
        samples_16k: &[f32],
        sampler: &mut dyn Sampler,
        emit: &mut dyn FnMut(MotionChunk) -> Result<()>,
    ) -> Result<()> {
        self.audio.push(samples_16k, self.done)?;
        let available = frames_of(self.audio.pushed, self.model());
        loop {
            let start = self.prev.as_ref().map_or(0, |p| p.start + self.w - self.o);
            // Strictly more audio than this window: it is not the last one.
            if available <= start + self.w {
                return Ok(());
            }
            self.run_window(start, start + self.w, false, sampler, emit)?;
        }
    }

    /// The audio has ended: sample what is left and flush every remaining frame. Audio giving
    /// no motion frame at all is [`Error::AudioContent`].
    pub fn finish(&mut self, sampler: &mut dyn Sampler, emit: &mut dyn FnMut(MotionChunk) -> Result<()>) -> Result<()> {
        if self.done {
            return Ok(());
        }
        let n = self.audio.frames_at_end(self.model())?;
        // `push` samples a window only when strictly more audio follows it, so the last window
        // always remains: all of the audio when none was sampled, else the frames after the
        // previous window's end (n > p.start + W: the subtraction cannot underflow).
        let start = match &self.prev {
            None => 0,
            Some(p) => (p.start + self.w - self.o).min(n - self.w),
        };
        self.run_window(start, n, true, sampler, emit)?;
        self.done = true;
        self.audio = Pushed::default();
        Ok(())
    }

    /// Sample window [start, end) and emit what is final.
    fn run_window(
        &mut self,
        start: usize,
        end: usize,
        last: bool,
        sampler: &mut dyn Sampler,
        emit: &mut dyn FnMut(MotionChunk) -> Result<()>,
    ) -> Result<()> {
        let dim = self.model().config.motion.dim;
        let b = self.opts.num_samples;
        let frames = end - start;
        let k = self.schedule.len();
        // The window's own audio: its frames' samples [sample_of(start), sample_of(end)); for a
        // model without frame features the last window reads to the end of the stream (its
        // prosody vector only, as it always has).
        let to = if last && !self.exact_spans {
            u64::MAX
        } else {
            sample_of(end, self.model())
        };
        let cond = self.model().condition(
            self.audio.slice(sample_of(start, self.model()), to),
            frames,
            self.opts.prosody.as_ref(),
        )?;
        let frame_batch = cond.frame_batch(b)?;
        let prosody = cond.prosody;
        if let Some(sampled) = &mut self.sampled {
            sampled.push(SampledWindow {
                start,
                end,
                prosody: prosody.clone(),
            });
        }
        let rows = prosody
            .broadcast((b, prosody.len()))
            .ok_or_else(|| Error::Internal("prosody broadcast".into()))?
            .to_owned();
        let seed = self
            .opts
            .seed
            .wrapping_add((self.window as u64).wrapping_mul(WINDOW_SEED_STRIDE));
        let noise = Noise::from_seed(seed);
        // The seam: frames [start, prev_end) are known from the previous window.
        let seam = match &self.prev {
            Some(p) => {
                // Pinned: the shared frames before the crossfade, [start, prev_end - C).
                let pinned = p.start + self.w - self.c - start;
                let known =
                    p.x0.slice(s![.., start - p.start..start - p.start + pinned, ..])
                        .to_owned();
                let eps = seam_noise(seed, b, pinned, (k + 1) * frames * dim, dim)?;
                Some((known, eps))
            }
            None => None,
        };
        let window = self.window;
        let windows = self.windows();
        let observer = self.observer.clone();
        let step_observer = observer.as_ref().map(|o| WindowStep {
            inner: o.as_ref(),
            window,
            windows,
        });
        let req = SampleRequest {
            prosody: rows.view(),
            frames,
            schedule: &self.schedule,
            kind: self.opts.sampler,
            guidance: self.guidance,
            noise: &noise,
            inpaint: seam.as_ref().map(|(known, eps)| Inpaint {
                known: known.view(),
                eps: eps.view(),
            }),
            observer: step_observer.as_ref().map(|o| o as &dyn StepObserver),
            frame_features: frame_batch.as_ref().map(|f| f.view()),
        };
        let mut x0 = sampler.sample(&req)?;
        check_sampled(
            &x0,
            (b, frames, dim),
            &format!("window {window} (frames {start}..{end})"),
        )?;
        // Crossfade the last C shared frames from the previous window into this one (the module
        // docs' formula), then emit.
        if let Some(p) = &self.prev {
            let prev_end = p.start + self.w;
            let fade_start = prev_end - self.c;
            for f in fade_start..prev_end {
                let wgt = (f - fade_start + 1) as f32 / (self.c + 1) as f32;
                let old = p.x0.slice(s![.., f - p.start, ..]);
                let mut new = x0.slice_mut(s![.., f - start, ..]);
                new.zip_mut_with(&old, |n, &o| *n = o + wgt * (*n - o));
            }
        }
        let keep_until = if last { end } else { end - self.c };
        let cur = Prev { start, x0 };
        self.emit_range(self.emitted, keep_until, &cur, emit)?;
        self.prev = Some(cur);
        self.window += 1;
        // Audio before the earliest frame a later window can start at is no longer needed.
        if !last {
            let keep_from = sample_of(end.saturating_sub(self.w), self.model());
            self.audio.drop_before(keep_from);
        }
        Ok(())
    }

    /// Emit frames [from, to): from `cur` (the window just sampled) where it covers them, the
    /// frames before its start from the previous window.
    fn emit_range(
        &mut self,
        mut from: usize,
        to: usize,
        cur: &Prev,
        emit: &mut dyn FnMut(MotionChunk) -> Result<()>,
    ) -> Result<()> {
        let cur_start = cur.start;
        if from < to.min(cur_start) {
            let p = self
                .prev
                .as_ref()
                .ok_or_else(|| Error::Internal("frames before the window without a previous window".into()))?;
            let mid = to.min(cur_start);
            let part = p.x0.slice(s![.., from - p.start..mid - p.start, ..]).to_owned();
            self.emit_normalised(from, part, emit)?;
            from = mid;
        }
        if from < to {
            let part = cur.x0.slice(s![.., from - cur.start..to - cur.start, ..]).to_owned();
            self.emit_normalised(from, part, emit)?;
        }
        Ok(())
    }

    fn emit_normalised(
        &mut self,
        start: usize,
        x0: Array3<f32>,
        emit: &mut dyn FnMut(MotionChunk) -> Result<()>,
    ) -> Result<()> {
        let n = x0.dim().1;
        let model = self.model();
        let data = denormalise(&x0, &model.motion_mean, &model.motion_std);
        if let Some(i) = data.iter().position(|v| !v.is_finite()) {
            return Err(Error::NonFinite(format!(
                "{}: denormalised motion at frame {} is not finite",
                model.path.display(),
                start + (i / data.dim().2) % n.max(1)
            )));
        }
        emit(MotionChunk { start, data })?;
        self.emitted = start + n;
        Ok(())
    }
}

/// Adapts a [`ProgressObserver`] to one window's [`StepObserver`].
struct WindowStep<'a> {
    inner: &'a dyn ProgressObserver,
    window: usize,
    windows: Option<usize>,
}

impl StepObserver for WindowStep<'_> {
    fn step(&self, done: usize, total: usize) -> ControlFlow<()> {
        self.inner.progress(&Progress {
            window: self.window,
            windows: self.windows,
            step: done,
            steps: total,
        })
    }
}

/// The pinned frames' forward noise `[b, pinned, dim]`: sample i's stream of `seed` from
/// value `offset` on (after its x_T and step noise), shared by `windowed` and `live`.
pub(crate) fn seam_noise(seed: u64, b: usize, pinned: usize, offset: usize, dim: usize) -> Result<Array3<f32>> {
    let mut eps = Array3::<f32>::zeros((b, pinned, dim));
    for (i, mut e) in eps.axis_iter_mut(Axis(0)).enumerate() {
        let buf = e
            .as_slice_mut()
            .ok_or_else(|| Error::Internal("non-contiguous buffer".into()))?;
        noise::fill_normals(noise::stream_seed(seed, i), offset as u64, buf);
    }
    Ok(eps)
}

/// A sampler's output has the asked shape and only finite values; `what` names the window.
pub(crate) fn check_sampled(x0: &Array3<f32>, shape: (usize, usize, usize), what: &str) -> Result<()> {
    if x0.dim() != shape {
        return Err(Error::Internal(format!(
            "sampler returned {:?}, expected {shape:?}",
            x0.shape()
        )));
    }
    if let Some(i) = x0.iter().position(|v| !v.is_finite()) {
        return Err(Error::NonFinite(format!(
            "{what}: sampled value {i} is {}",
            x0.iter().nth(i).copied().unwrap_or(f32::NAN)
        )));
    }
    Ok(())
}

/// The 16 kHz audio a streamer has been pushed: the samples from `origin` on (the earlier ones
/// are no longer needed), and how many came in all. Shared by `windowed` and `live`.
#[derive(Debug, Default)]
pub(crate) struct Pushed {
    samples: Vec<f32>,
    origin: u64,
    /// Samples pushed so far.
    pub(crate) pushed: u64,
}

impl Pushed {
    /// Append samples; after the stream's `finish` (`done`) that is an error.
    pub(crate) fn push(&mut self, samples_16k: &[f32], done: bool) -> Result<()> {
        if done {
            return Err(Error::InvalidArgument("push after finish".into()));
        }
        self.samples.extend_from_slice(samples_16k);
        self.pushed += samples_16k.len() as u64;
        Ok(())
    }

    /// The motion frames of all the audio, at its end; none is [`Error::AudioContent`].
    pub(crate) fn frames_at_end(&self, model: &Model) -> Result<usize> {
        match frames_of(self.pushed, model) {
            0 => Err(Error::AudioContent(format!(
                "audio too short: {} samples at 16 kHz give 0 motion frames at {} fps",
                self.pushed, model.config.motion.fps
            ))),
            n => Ok(n),
        }
    }

    /// Samples `[from, to)` (stream positions), clamped to what is held.
    pub(crate) fn slice(&self, from: u64, to: u64) -> &[f32] {
        let at = |s: u64| (s.saturating_sub(self.origin) as usize).min(self.samples.len());
        let z = at(to);
        &self.samples[at(from).min(z)..z]
    }

    /// Forget the samples before stream position `sample`.
    pub(crate) fn drop_before(&mut self, sample: u64) {
        if sample > self.origin {
            let n = ((sample - self.origin) as usize).min(self.samples.len());
            self.samples.drain(..n);
            self.origin += n as u64;
        }
    }
}

/// Motion frames of `n16` samples at 16 kHz.
pub(crate) fn frames_of(n16: u64, model: &Model) -> usize {
    (u128::from(n16) * u128::from(model.config.motion.fps) / u128::from(audio::SAMPLE_RATE)) as usize
}

/// First 16 kHz sample of motion frame `f`.
pub(crate) fn sample_of(f: usize, model: &Model) -> u64 {
    (f as u128 * u128::from(audio::SAMPLE_RATE) / u128::from(model.config.motion.fps)) as u64
}

/// Run a whole generation from a source of 16 kHz chunks (`read` appends up to `max`
/// samples and returns how many; 0 = end), handing motion to `emit` as windows finish.
/// Returns every sampled window (frames and prosody vector), in order.
pub fn generate_from_source(
    model: &Model,
    opts: &GenerateOptions,
    total_hint: Option<u64>,
    read: &mut dyn FnMut(&mut Vec<f32>, usize) -> Result<usize>,
    sampler: &mut dyn Sampler,
    emit: &mut dyn FnMut(MotionChunk) -> Result<()>,
) -> Result<Vec<SampledWindow>> {
    let mut st = Streamer::new(model, opts)?;
    st.sampled = Some(Vec::new());
    if let Some(n) = total_hint {
        st.set_total_samples(n);
    }
    let mut buf = Vec::with_capacity(CHUNK);
    loop {
        buf.clear();
        if read(&mut buf, CHUNK)? == 0 {
            break;
        }
        st.push(&buf, sampler, emit)?;
    }
    st.finish(sampler, emit)?;
    Ok(st.sampled.take().unwrap_or_default())
}

/// Samples read per chunk by [`generate_from_source`] (1 s at 16 kHz).
pub const CHUNK: usize = 16_000;

/// Collect chunks (in order, contiguous from frame 0) into `[B, N, 129]`.
pub fn collect(chunks: &[MotionChunk], batch: usize, dim: usize) -> Array3<f32> {
    let n = chunks.last().map_or(0, |c| c.start + c.data.dim().1);
    let mut out = Array3::<f32>::zeros((batch, n, dim));
    for c in chunks {
        let len = c.data.dim().1;
        out.slice_mut(s![.., c.start..c.start + len, ..]).assign(&c.data);
    }
    out
}
