//! Audio of any length: generation in overlapping windows, pushed chunk by chunk.
//!
//! The model generates at most `max_frames` frames (10 s for the demo and paper models) from
//! one prosody vector. Longer audio is cut into windows of W frames that overlap by O:
//!
//! ```text
//! window 0  [0, W)                      prosody of its own audio, free sampling
//! window k  [s_k, s_k + W)              s_k = end_{k-1} - O; the last window ends at the
//!                                       audio's end: s = min(end_{k-1} - O, N - W)
//! seam      the first O - C shared frames [s_k, end_{k-1} - C) are INPAINTED: while window k
//!           samples, they are replaced before every denoiser call by the previous window's
//!           x0 noised to the step's level (MDM's in-betweening, done on x_t), so window k
//!           continues window k-1; the last C shared frames are free in window k and a linear
//!           CROSSFADE over them hands over from k-1 to k (the pinned/free boundary inside
//!           window k, where a weak model can jump, is weighted 1/(C+1) there).
//! ```
//!
//! Each window is conditioned on the prosody vector of its own audio (a window's worth of
//! style) and, for a model with frame features, on the features of exactly its own frames'
//! samples `[sample_of(start), sample_of(end))` (both from one encoder pass,
//! [`crate::pipeline::Model::condition`]; a model without frame features reads its last
//! window's audio to the end of the stream, as it always has), and draws its noise from seed
//! `seed + k·0x9E37_79B9_7F4A_7C15` (window 0 uses
//! `seed`, so audio that fits one window gives exactly [`crate::pipeline::generate`]'s
//! single-window result). Memory is bounded by about two windows of 16 kHz audio plus one
//! window of motion, however long the stream: [`Streamer::push`] takes audio as it arrives and
//! hands finished motion to a callback; [`Streamer::finish`] flushes the last window.

use std::ops::ControlFlow;
use std::sync::Arc;

use ndarray::{Array1, Array3, Axis, s};

use crate::audio;
use crate::diffusion::{Inpaint, Noise, SampleRequest, Sampler, SpacedSchedule, StepObserver};
use crate::error::{Error, Result};
use crate::noise;
use crate::pipeline::{GenerateOptions, Model};

/// Default overlap between windows, frames (1 s at 30 fps).
pub const DEFAULT_OVERLAP: usize = 30;
/// Default crossfade at each seam, frames (within the overlap).
pub const DEFAULT_CROSSFADE: usize = 15;
/// Seed offset between consecutive windows (the 64-bit golden ratio).
pub const WINDOW_SEED_STRIDE: u64 = 0x9E37_79B9_7F4A_7C15;

/// How long audio is cut into windows. `Default`: windows of the model's `max_frames`, 30
/// frames of overlap, an 8-frame crossfade.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct WindowOptions {
    /// Frames per window (`None`: the model's `motion.max_frames`).
    pub window: Option<usize>,
    /// Frames each window shares with the previous one (inpainted).
    pub overlap: usize,
    /// Frames of linear crossfade at the end of each shared stretch (< overlap).
    pub crossfade: usize,
}

impl Default for WindowOptions {
    fn default() -> Self {
        Self {
            window: None,
            overlap: DEFAULT_OVERLAP,
            crossfade: DEFAULT_CROSSFADE,
        }
    }
}

impl WindowOptions {
    /// (W, O, C) for `model`, checked: 2 ≤ W ≤ max_frames, 1 ≤ O < W, C < O.
    pub fn resolve(&self, model: &Model) -> Result<(usize, usize, usize)> {
        let max = model.config.motion.max_frames;
        let w = self.window.unwrap_or(max);
        if !(2..=max).contains(&w) {
            return Err(Error::InvalidArgument(format!(
                "window = {w} frames must be in 2..={max} (the model's max_frames)"
            )));
        }
        if self.overlap == 0 || self.overlap >= w {
            return Err(Error::InvalidArgument(format!(
                "overlap = {} frames must be in 1..{w} (less than the window)",
                self.overlap
            )));
        }
        if self.crossfade >= self.overlap {
            return Err(Error::InvalidArgument(format!(
                "crossfade = {} frames must be less than the overlap ({})",
                self.crossfade, self.overlap
            )));
        }
        Ok((w, self.overlap, self.crossfade))
    }

    /// Number of windows for `frames` motion frames: 1 if they fit one window, else
    /// `1 + ceil((N - W) / (W - O))`.
    pub fn count(w: usize, o: usize, frames: usize) -> usize {
        if frames <= w {
            1
        } else {
            1 + (frames - w).div_ceil(w - o)
        }
    }
}

/// Where a generation is: window `window` (0-based) of `windows` (when the length is known),
/// step `step` of `steps` within it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Progress {
    pub window: usize,
    pub windows: Option<usize>,
    pub step: usize,
    pub steps: usize,
}

/// Told after every diffusion step of every window; `ControlFlow::Break(())` cancels the
/// generation ([`Error::Cancelled`]; nothing more is emitted).
pub trait ProgressObserver: Send + Sync {
    fn progress(&self, p: &Progress) -> ControlFlow<()>;
}

impl<F: Fn(&Progress) -> ControlFlow<()> + Send + Sync> ProgressObserver for F {
    fn progress(&self, p: &Progress) -> ControlFlow<()> {
        self(p)
    }
}

impl std::fmt::Debug for dyn ProgressObserver + '_ {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("ProgressObserver")
    }
}

/// Finished motion: frames `start .. start + data.dim().1` of every sample, denormalised
/// `[B, n, 129]` axis-angle.
#[derive(Clone, Debug, PartialEq)]
pub struct MotionChunk {
    pub start: usize,
    pub data: Array3<f32>,
}

/// A window's normalised x0 kept for the next seam.
#[derive(Debug)]
struct Prev {
    start: usize,
    x0: Array3<f32>,
}

/// Windowed generation over pushed 16 kHz audio (see the module docs).
#[derive(Debug)]
pub struct Streamer<'m> {
    model: &'m Model,
    opts: GenerateOptions,
    schedule: SpacedSchedule,
    guidance: f32,
    w: usize,
    o: usize,
    c: usize,
    /// 16 kHz samples from sample `origin` on.
    audio: Vec<f32>,
    origin: u64,
    /// Samples pushed so far.
    pushed: u64,
    /// Total samples, when the caller knows them (progress only).
    total_hint: Option<u64>,
    prev: Option<Prev>,
    /// Frames handed out so far.
    emitted: usize,
    window: usize,
    done: bool,
    observer: Option<Arc<dyn ProgressObserver>>,
    /// The first window's prosody vector (reported in [`crate::pipeline::Motion::prosody`]).
    first_prosody: Option<Array1<f32>>,
    /// The model has frame features: every window reads exactly its frames' samples.
    exact_spans: bool,
}

impl<'m> Streamer<'m> {
    /// A streamer for `model` with these options (sampler, steps, guidance, seed, num_samples,
    /// prosody override, window, observer). Injected noise (`noise_x_t`, `noise_z`) is for
    /// single-window calls ([`crate::pipeline::generate`]) and refused here.
    pub fn new(model: &'m Model, opts: &GenerateOptions) -> Result<Self> {
        let (schedule, (w, o, c)) = crate::pipeline::check_options(model, opts)?;
        if opts.noise_x_t.is_some() || opts.noise_z.is_some() {
            return Err(Error::InvalidArgument(
                "injected noise is only supported for audio that fits one window".into(),
            ));
        }
        Ok(Self {
            model,
            guidance: opts.guidance.unwrap_or(model.config.diffusion.guidance_scale),
            opts: opts.clone(),
            schedule,
            w,
            o,
            c,
            audio: Vec::new(),
            origin: 0,
            pushed: 0,
            total_hint: None,
            prev: None,
            emitted: 0,
            window: 0,
            done: false,
            observer: opts.observer.clone(),
            first_prosody: None,
            exact_spans: model.frame_features()?.is_some(),
        })
    }

    /// Tell the streamer how many 16 kHz samples will come (for [`Progress::windows`]).
    pub fn set_total_samples(&mut self, n: u64) {
        self.total_hint = Some(n);
    }

    /// Windows the whole audio needs, when its length is known.
    pub fn windows(&self) -> Option<usize> {
        self.total_hint
            .map(|n| WindowOptions::count(self.w, self.o, frames_of(n, self.model)))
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
        if self.done {
            return Err(Error::InvalidArgument("push after finish".into()));
        }
        self.audio.extend_from_slice(samples_16k);
        self.pushed += samples_16k.len() as u64;
        let available = frames_of(self.pushed, self.model);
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
        let n = frames_of(self.pushed, self.model);
        if n == 0 {
            return Err(Error::AudioContent(format!(
                "audio too short: {} samples at 16 kHz give 0 motion frames at {} fps",
                self.pushed, self.model.config.motion.fps
            )));
        }
        match &self.prev {
            None => {
                // Fits one window (push runs a first window only when more audio follows).
                self.run_window(0, n, true, sampler, emit)?;
            }
            Some(p) => {
                let prev_end = p.start + self.w;
                if prev_end < n {
                    let start = (prev_end - self.o).min(n - self.w);
                    self.run_window(start, n, true, sampler, emit)?;
                } else {
                    // The last pushed window already reaches the end: flush its crossfade tail.
                    self.emit_range(self.emitted, n, None, emit)?;
                }
            }
        }
        self.done = true;
        self.audio = Vec::new();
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
        let model = self.model;
        let dim = model.config.motion.dim;
        let b = self.opts.num_samples;
        let frames = end - start;
        let k = self.schedule.len();
        // The window's own audio: its frames' samples [sample_of(start), sample_of(end)); for a
        // model without frame features the last window reads to the end of the stream (its
        // prosody vector only, as it always has).
        let a = sample_of(start, model).saturating_sub(self.origin) as usize;
        let z = if last && !self.exact_spans {
            self.audio.len()
        } else {
            (sample_of(end, model).saturating_sub(self.origin) as usize).min(self.audio.len())
        };
        let cond = model.condition(&self.audio[a.min(z)..z], frames, self.opts.prosody.as_ref())?;
        let frame_batch = cond.frame_batch(b)?;
        let prosody = cond.prosody;
        if self.first_prosody.is_none() {
            self.first_prosody = Some(prosody.clone());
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
                let mut eps = Array3::<f32>::zeros((b, pinned, dim));
                for (i, mut e) in eps.axis_iter_mut(Axis(0)).enumerate() {
                    let buf = e
                        .as_slice_mut()
                        .ok_or_else(|| Error::Internal("non-contiguous buffer".into()))?;
                    // After the sample's x_T and step-noise rows in its stream.
                    let offset = ((k + 1) * frames * dim) as u64;
                    noise::fill_normals(noise::stream_seed(seed, i), offset, buf);
                }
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
        if x0.dim() != (b, frames, dim) {
            return Err(Error::Internal(format!(
                "sampler returned {:?}, expected [{b}, {frames}, {dim}]",
                x0.shape()
            )));
        }
        if let Some(i) = x0.iter().position(|v| !v.is_finite()) {
            return Err(Error::NonFinite(format!(
                "window {window} (frames {start}..{end}): sampled value {i} is {}",
                x0.iter().nth(i).copied().unwrap_or(f32::NAN)
            )));
        }
        // Crossfade the last C frames of the previous window into this one, then emit.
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
        self.emit_range(self.emitted, keep_until, Some(&cur), emit)?;
        self.prev = Some(cur);
        self.window += 1;
        // Audio before the earliest frame a later window can start at is no longer needed.
        if !last {
            let keep_from = sample_of(end.saturating_sub(self.w), model);
            if keep_from > self.origin {
                let drop = ((keep_from - self.origin) as usize).min(self.audio.len());
                self.audio.drain(..drop);
                self.origin += drop as u64;
            }
        }
        Ok(())
    }

    /// Emit frames [from, to): from `cur` (the window just sampled) where it covers them, the
    /// frames before its start from the previous window; with no `cur`, all from the previous
    /// window (the final flush).
    fn emit_range(
        &mut self,
        mut from: usize,
        to: usize,
        cur: Option<&Prev>,
        emit: &mut dyn FnMut(MotionChunk) -> Result<()>,
    ) -> Result<()> {
        let cur_start = cur.map_or(usize::MAX, |c| c.start);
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
        if let Some(c) = cur
            && from < to
        {
            let part = c.x0.slice(s![.., from - c.start..to - c.start, ..]).to_owned();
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
        let data = crate::pipeline::denormalise(&x0, &self.model.motion_mean, &self.model.motion_std);
        if let Some(i) = data.iter().position(|v| !v.is_finite()) {
            return Err(Error::NonFinite(format!(
                "{}: denormalised motion at frame {} is not finite",
                self.model.path.display(),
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

/// Motion frames of `n16` samples at 16 kHz.
fn frames_of(n16: u64, model: &Model) -> usize {
    (u128::from(n16) * u128::from(model.config.motion.fps) / u128::from(audio::SAMPLE_RATE)) as usize
}

/// First 16 kHz sample of motion frame `f`.
pub(crate) fn sample_of(f: usize, model: &Model) -> u64 {
    (f as u128 * u128::from(audio::SAMPLE_RATE) / u128::from(model.config.motion.fps)) as u64
}

/// Run a whole generation from a source of 16 kHz chunks (`read` appends up to `max`
/// samples and returns how many; 0 = end), handing motion to `emit` as windows finish.
/// Returns the first window's prosody vector.
pub fn generate_from_source(
    model: &Model,
    opts: &GenerateOptions,
    total_hint: Option<u64>,
    read: &mut dyn FnMut(&mut Vec<f32>, usize) -> Result<usize>,
    sampler: &mut dyn Sampler,
    emit: &mut dyn FnMut(MotionChunk) -> Result<()>,
) -> Result<Array1<f32>> {
    let mut st = Streamer::new(model, opts)?;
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
    st.first_prosody
        .take()
        .ok_or_else(|| Error::Internal("no window was sampled".into()))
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame_features;
    use crate::testing::fixtures_dir;
    use ndarray::Array2;

    /// A sampler that records what each call (window) was given and returns zeros.
    #[derive(Default)]
    struct Spy {
        /// Per call: N, the prosody rows `[B, E]`, the frame features `[B, N, frame_dim]`.
        calls: Vec<(usize, Array2<f32>, Option<Array3<f32>>)>,
    }

    impl Sampler for Spy {
        fn sample(&mut self, req: &SampleRequest<'_>) -> Result<Array3<f32>> {
            self.calls.push((
                req.frames,
                req.prosody.to_owned(),
                req.frame_features.map(|f| f.to_owned()),
            ));
            Ok(Array3::zeros((req.batch(), req.frames, 129)))
        }
    }

    fn model(name: &str) -> Model {
        Model::load(fixtures_dir().join(name)).expect("fixture model")
    }

    /// 69.2 frames of speech-like 16 kHz audio: windows of 20 overlapping by 6 are
    /// [0, 20), [14, 34), [28, 48), [42, 62) and the last, [49, 69), plus samples past frame 69.
    fn speech() -> Vec<f32> {
        (0..36_923)
            .map(|i| {
                let t = i as f32 / 16_000.0;
                let env = 0.5 + 0.5 * (2.0 * std::f32::consts::PI * 3.0 * t).sin();
                env * (0.3 * (2.0 * std::f32::consts::PI * 140.0 * t).sin() + 0.1 * (i as f32 * 0.37).sin())
            })
            .collect()
    }

    const WINDOWS: [(usize, usize); 5] = [(0, 20), (14, 34), (28, 48), (42, 62), (49, 69)];

    fn opts() -> GenerateOptions {
        GenerateOptions {
            steps: Some(2),
            num_samples: 2,
            window: WindowOptions {
                window: Some(20),
                overlap: 6,
                crossfade: 3,
            },
            ..GenerateOptions::default()
        }
    }

    /// The prosody vector and features of frames [s, e), computed directly on the whole
    /// buffer's slice for them (`[sample_of(s), sample_of(e))`), not through the pipeline.
    fn direct(model: &Model, wave: &[f32], (s, e): (usize, usize)) -> (Array1<f32>, Array2<f32>) {
        let span = &wave[s * 16_000 / 30..e * 16_000 / 30];
        let fbank = audio::fbank(span).unwrap();
        let normed = audio::gcmvn(&fbank, &model.gcmvn_mean, &model.gcmvn_std);
        let (prosody, mfa) = model
            .prosody_encoder
            .forward_with_mfa(&mut crate::ecapa_tdnn::EcapaWorkspace::new(), normed.view())
            .unwrap();
        let n = e - s;
        let mut f = Array2::<f32>::zeros((n, mfa.nrows() + 2));
        f.slice_mut(s![.., ..mfa.nrows()])
            .assign(&frame_features::pool_fbank_frames(mfa.view(), n));
        f.slice_mut(s![.., mfa.nrows()..])
            .assign(&frame_features::energy(span, n));
        (prosody, f)
    }

    /// Every window of a frame model is conditioned on exactly its own frames' samples.
    /// (Planted once: reading each window's audio from `sample_of(start + 1)` to
    /// `sample_of(end + 1)` in `Streamer::run_window` — a one-frame shift of its slice — fails
    /// this test at window 0's features, frames [0, 20) read as [1, 21); the test of a model
    /// without frame features below fails on it too, at window 0's prosody vector.)
    #[test]
    fn each_window_reads_exactly_its_own_frames() {
        let model = model("model_tiny_frames.safetensors");
        let wave = speech();
        let input = crate::pipeline::AudioInput::Samples {
            samples: &wave,
            sample_rate: 16_000,
        };
        let mut spy = Spy::default();
        crate::pipeline::generate(&model, &input, &opts(), &mut spy).unwrap();
        assert_eq!(spy.calls.len(), WINDOWS.len());
        for (k, ((n, prosody, feats), &(s, e))) in spy.calls.iter().zip(&WINDOWS).enumerate() {
            assert_eq!(*n, e - s, "window {k}");
            let (want_e, want_f) = direct(&model, &wave, (s, e));
            let feats = feats.as_ref().expect("a frame model gets frame features");
            assert_eq!(feats.dim(), (2, *n, 50), "window {k}");
            for b in 0..2 {
                assert_eq!(
                    feats.index_axis(Axis(0), b),
                    want_f,
                    "window {k} ({s}..{e}) features, sample {b}"
                );
                assert_eq!(prosody.row(b), want_e, "window {k} ({s}..{e}) prosody, sample {b}");
            }
        }

        // The same windows when the audio is pushed in odd-sized chunks.
        let mut st = Streamer::new(&model, &opts()).unwrap();
        let mut pushed = Spy::default();
        let mut emit = |_: MotionChunk| Ok(());
        for chunk in wave.chunks(777) {
            st.push(chunk, &mut pushed, &mut emit).unwrap();
        }
        st.finish(&mut pushed, &mut emit).unwrap();
        assert_eq!(pushed.calls, spy.calls);

        // A caller's prosody vector replaces the prosody vector only.
        let style = Array1::from_elem(16, 0.25f32);
        let mut styled = Spy::default();
        let o = GenerateOptions {
            prosody: Some(style.clone()),
            ..opts()
        };
        crate::pipeline::generate(&model, &input, &o, &mut styled).unwrap();
        for (a, b) in styled.calls.iter().zip(&spy.calls) {
            assert!(a.1.rows().into_iter().all(|r| r == style));
            assert_eq!(a.2, b.2, "frame features still from the speech");
        }

        // One window: exactly [0, sample_of(N)), not the samples after the last whole frame.
        let short = &wave[..15 * 16_000 / 30 + 500];
        let mut one = Spy::default();
        let input = crate::pipeline::AudioInput::Samples {
            samples: short,
            sample_rate: 16_000,
        };
        crate::pipeline::generate(&model, &input, &opts(), &mut one).unwrap();
        let (want_e, want_f) = direct(&model, &wave, (0, 15));
        assert_eq!(one.calls.len(), 1);
        assert_eq!(one.calls[0].1.row(0), want_e);
        assert_eq!(one.calls[0].2.as_ref().unwrap().index_axis(Axis(0), 1), want_f);
    }

    /// A model without frame features keeps its slices: each window's prosody vector from its
    /// frames' samples, the last one's to the end of the stream (the partial frame included),
    /// and one window's from the whole clip; no frame features.
    #[test]
    fn a_model_without_frame_features_reads_the_audio_as_before() {
        let model = model("model_tiny.safetensors");
        let wave = speech();
        let input = crate::pipeline::AudioInput::Samples {
            samples: &wave,
            sample_rate: 16_000,
        };
        let mut spy = Spy::default();
        crate::pipeline::generate(&model, &input, &opts(), &mut spy).unwrap();
        assert_eq!(spy.calls.len(), WINDOWS.len());
        for (k, ((_, prosody, feats), &(s, e))) in spy.calls.iter().zip(&WINDOWS).enumerate() {
            assert!(feats.is_none());
            let z = if k + 1 == WINDOWS.len() {
                wave.len()
            } else {
                e * 16_000 / 30
            };
            let want = model.prosody(&wave[s * 16_000 / 30..z]).unwrap();
            assert_eq!(prosody.row(0), want, "window {k}");
        }
        let short = &wave[..15 * 16_000 / 30 + 500];
        let mut one = Spy::default();
        let input = crate::pipeline::AudioInput::Samples {
            samples: short,
            sample_rate: 16_000,
        };
        crate::pipeline::generate(&model, &input, &opts(), &mut one).unwrap();
        assert_eq!(one.calls[0].1.row(0), model.prosody(short).unwrap());
        assert!(one.calls[0].2.is_none());
    }
}
