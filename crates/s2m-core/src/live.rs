//! Live mode: motion within a fraction of a second of the speech, for audio pushed in small
//! chunks (a microphone, a TTS engine).
//!
//! [`crate::windowed::Streamer`] emits a window when its 10 s of audio are complete. The live
//! streamer instead samples a SHORT window every `hop` frames and emits only its newest frames,
//! with everything before them pinned:
//!
//! ```text
//!              past (emitted)          new     look-ahead
//! window  [s ............... emitted | ..hop.. | ..L.. )  e = emitted + hop + L, s = e - W
//!          inpainted: x_t of [s, emitted) is the emitted motion (normalised) noised to each
//!          step's level, as in `windowed` (known frames = what was shown, so the motion
//!          continues exactly from the last shown frame)
//!          emitted now: [emitted, emitted + hop); the first `crossfade` of them are blended
//!          from the previous window's look-ahead prediction of them, w_i = (i+1)/(C+1)
//!          kept for the next window's crossfade: its prediction of [emitted + hop, e)
//! ```
//!
//! The window (W frames) is bounded by the model's attention (the bundled model's is local,
//! ±8 frames), so a short window loses little; the look-ahead L lets the newest emitted
//! frames hear a little of the speech after them. Latency for the audio of a frame is the
//! look-ahead, up to one hop of waiting, and one window's compute ([`LiveOptions`]; measured
//! in `benches/live.rs`).
//!
//! Conditioning: the prosody vector is read from the last `context` frames of audio up to the
//! window's end, recomputed every `prosody_every` frames (the style moves slowly; the encoder
//! pass is most of a window's cost otherwise); a model with frame features reads each
//! window's features from exactly its frames' samples, as `windowed` does. Noise: window k
//! draws from seed `seed + k·`[`WINDOW_SEED_STRIDE`], the pinned frames' forward noise after
//! the window's x_T and step noise, as in `windowed`.
//!
//! A stall (no speech for a while): [`LiveStreamer::push_silence`] advances the stream over
//! digital silence. The prosody vector is not re-read from silence (it keeps the speaker's
//! last style), and over half a second of silence the shown motion is damped toward the last
//! shown frame (`idle_gain`, ramped in and out), so the figure settles into its pose and keeps
//! breathing; when speech resumes, the next window pins that motion, so there is no jump.
//!
//! Memory is bounded: the audio of one window (or `context`, whichever is longer) and one
//! window of motion.

use std::borrow::Borrow;

use ndarray::{Array1, Array3, Axis, s};

use crate::audio;
use crate::diffusion::{Inpaint, Noise, SampleRequest, Sampler, SpacedSchedule};
use crate::error::{Error, Result};
use crate::model::{Model, denormalise};
use crate::options::{GenerateOptions, check_options};
use crate::windowed::{MotionChunk, Pushed, SampledWindow, WINDOW_SEED_STRIDE, check_sampled, seam_noise};

/// Audio since the last prosody vector quieter than this RMS (−70 dBFS) is silence: the
/// previous vector is kept.
const SILENCE_RMS: f64 = 3.2e-4;

/// How fast the idle gain moves between 1 and `idle_gain`, per frame.
const IDLE_RAMP: f32 = 0.05;

/// Live-mode settings, in motion frames (30 fps). `Default` is the measured choice
/// (BENCHMARKS.md "Live mode"): 3 s windows, a 0.2 s hop, a 0.1 s look-ahead.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LiveOptions {
    /// Frames per sampled window (W), pinned past included; ≤ the model's `max_frames`.
    pub window: usize,
    /// New frames emitted per window (the hop).
    pub hop: usize,
    /// Frames sampled after the emitted ones and not yet emitted (L).
    pub lookahead: usize,
    /// Emitted frames blended from the previous window's look-ahead prediction (≤ L).
    pub crossfade: usize,
    /// Frames of audio the prosody vector reads (ending at the window's end).
    pub context: usize,
    /// Frames between two prosody vectors.
    pub prosody_every: usize,
    /// Over silence (a stall), the fraction of the way each shown frame moves from the last
    /// one to the model's (1: no idle damping).
    pub idle_gain: f32,
}

impl Default for LiveOptions {
    fn default() -> Self {
        Self {
            window: 90,
            hop: 6,
            lookahead: 3,
            crossfade: 3,
            context: 120,
            prosody_every: 30,
            idle_gain: 0.2,
        }
    }
}

impl LiveOptions {
    /// The defaults, with the window shortened to the model's `max_frames` when that is less.
    pub fn for_model(model: &Model) -> Self {
        let d = Self::default();
        Self {
            window: d.window.min(model.config.motion.max_frames),
            ..d
        }
    }

    /// Check these settings against `model`, with an error naming the value.
    pub fn check(&self, model: &Model) -> Result<()> {
        let max = model.config.motion.max_frames;
        let bad = |m: String| Err(Error::InvalidArgument(format!("live mode: {m}")));
        if self.hop == 0 {
            return bad("hop must be at least one frame".into());
        }
        if self.window > max {
            return bad(format!("window {} frames is over the model's {max}", self.window));
        }
        if self.hop + self.lookahead >= self.window {
            return bad(format!(
                "hop {} + look-ahead {} frames must be shorter than the window ({})",
                self.hop, self.lookahead, self.window
            ));
        }
        if self.crossfade > self.lookahead {
            return bad(format!(
                "crossfade {} frames is longer than the look-ahead ({}) it blends from",
                self.crossfade, self.lookahead
            ));
        }
        if !(self.idle_gain > 0.0 && self.idle_gain <= 1.0) {
            return bad(format!("idle gain {} must be in (0, 1]", self.idle_gain));
        }
        if self.context == 0 || self.prosody_every == 0 {
            return bad("context and prosody_every must be at least one frame".into());
        }
        Ok(())
    }
}

/// Live generation over pushed 16 kHz audio (see the module docs). Holds its model by any
/// `Borrow<Model>`: `&Model`, or `Arc<Model>` for a stream that owns what it needs.
#[derive(Debug)]
pub struct LiveStreamer<M: Borrow<Model>> {
    model: M,
    opts: GenerateOptions,
    live: LiveOptions,
    schedule: SpacedSchedule,
    guidance: f32,
    /// The 16 kHz audio pushed so far (what is still needed of it).
    audio: Pushed,
    /// Frames emitted so far.
    emitted: usize,
    /// Normalised emitted motion `[B, n, 129]` for frames `[past_start, emitted)` (≤ W frames).
    past: Array3<f32>,
    past_start: usize,
    /// The last window's prediction of the frames after the emitted ones, `[B, L, 129]` from
    /// frame `emitted` on.
    ahead: Array3<f32>,
    /// The prosody vector in use and the frame (window end) it was read at.
    prosody: Option<(Array1<f32>, usize)>,
    window: u64,
    done: bool,
    /// The idle gain in use (1: speech; `idle_gain` over silence).
    gain: f32,
    /// Every window sampled so far, when asked for ([`LiveStreamer::record_windows`]).
    sampled: Option<Vec<SampledWindow>>,
}

impl<M: Borrow<Model>> LiveStreamer<M> {
    /// A live streamer for `model`: sampler, steps, guidance, seed, num_samples and prosody
    /// override from `opts` (its window settings are `windowed`'s and do not apply), window
    /// geometry from `live`. Injected noise is refused.
    pub fn new(model: M, opts: &GenerateOptions, live: LiveOptions) -> Result<Self> {
        let m = model.borrow();
        live.check(m)?;
        let (schedule, _) = check_options(m, opts)?;
        if opts.noise_x_t.is_some() || opts.noise_z.is_some() {
            return Err(Error::InvalidArgument(
                "injected noise is only supported for audio that fits one window".into(),
            ));
        }
        let (b, dim) = (opts.num_samples, m.config.motion.dim);
        Ok(Self {
            guidance: opts.guidance.unwrap_or(m.config.diffusion.guidance_scale),
            opts: opts.clone(),
            live,
            schedule,
            audio: Pushed::default(),
            emitted: 0,
            past: Array3::zeros((b, 0, dim)),
            past_start: 0,
            ahead: Array3::zeros((b, 0, dim)),
            prosody: None,
            window: 0,
            done: false,
            gain: 1.0,
            sampled: None,
            model,
        })
    }

    /// The model.
    pub fn model(&self) -> &Model {
        self.model.borrow()
    }

    /// The live settings.
    pub fn options(&self) -> LiveOptions {
        self.live
    }

    /// Keep every sampled window's frames and prosody vector from now on (for a whole file's
    /// [`crate::pipeline::Motion::windows`]; off by default, so a live stream's memory stays
    /// bounded), and return those kept so far.
    pub fn record_windows(&mut self) -> Vec<SampledWindow> {
        self.sampled.replace(Vec::new()).unwrap_or_default()
    }

    /// Frames emitted so far.
    pub fn emitted(&self) -> usize {
        self.emitted
    }

    /// 16 kHz samples pushed so far (silence included).
    pub fn pushed(&self) -> u64 {
        self.audio.pushed
    }

    /// Append 16 kHz mono samples; every hop whose audio (and look-ahead) is complete is
    /// sampled, and its new frames go to `emit`. Each window emits exactly `hop` frames (so the
    /// motion does not depend on how the audio was cut into pushes) unless more than half a
    /// window of audio is waiting (pushes faster than real time, or a slow machine): then one
    /// window takes half its length of new frames, so the stream catches up.
    pub fn push(
        &mut self,
        samples_16k: &[f32],
        sampler: &mut dyn Sampler,
        emit: &mut dyn FnMut(MotionChunk) -> Result<()>,
    ) -> Result<()> {
        self.audio.push(samples_16k, self.done)?;
        let available = self.frames_of(self.audio.pushed);
        let (hop, l) = (self.live.hop, self.live.lookahead);
        while available >= self.emitted + hop + l {
            let waiting = available - l - self.emitted;
            let catch_up = (self.live.window / 2).max(hop);
            let new = if waiting > catch_up { catch_up } else { hop };
            self.run_window(self.emitted + new + l, new, sampler, emit)?;
        }
        Ok(())
    }

    /// A stall: `samples` of digital silence at 16 kHz, pushed as audio (the motion calms and
    /// continues from the last frame; see the module docs).
    pub fn push_silence(
        &mut self,
        samples: usize,
        sampler: &mut dyn Sampler,
        emit: &mut dyn FnMut(MotionChunk) -> Result<()>,
    ) -> Result<()> {
        let zeros = vec![0.0f32; samples.min(audio::SAMPLE_RATE as usize)];
        let mut left = samples;
        while left > 0 {
            let n = left.min(zeros.len());
            self.push(&zeros[..n], sampler, emit)?;
            left -= n;
        }
        Ok(())
    }

    /// The audio has ended: sample the frames still held back (the look-ahead and a partial
    /// hop) and emit them. Audio giving no motion frame at all is [`Error::AudioContent`].
    pub fn finish(&mut self, sampler: &mut dyn Sampler, emit: &mut dyn FnMut(MotionChunk) -> Result<()>) -> Result<()> {
        if self.done {
            return Ok(());
        }
        let n = self.audio.frames_at_end(self.model.borrow())?;
        while self.emitted < n {
            let new = (n - self.emitted).min(self.live.window - 1);
            self.run_window(self.emitted + new, new, sampler, emit)?;
        }
        self.done = true;
        self.audio = Pushed::default();
        Ok(())
    }

    /// Sample the window ending at frame `end` and emit its `new` frames after the emitted ones.
    fn run_window(
        &mut self,
        end: usize,
        new: usize,
        sampler: &mut dyn Sampler,
        emit: &mut dyn FnMut(MotionChunk) -> Result<()>,
    ) -> Result<()> {
        let model = self.model.borrow();
        let (b, dim) = (self.opts.num_samples, model.config.motion.dim);
        let start = end.saturating_sub(self.live.window).max(self.past_start);
        let frames = end - start;
        let pinned = self.emitted - start;
        let k = self.schedule.len();
        // Conditioning: the prosody vector of the recent audio (recomputed every
        // `prosody_every` frames), frame features from exactly the window's samples.
        let stale = self
            .prosody
            .as_ref()
            .is_none_or(|(_, at)| end >= at + self.live.prosody_every);
        if stale && self.opts.prosody.is_none() {
            let from = self.sample_of(end.saturating_sub(self.live.context));
            let to = self.sample_of(end);
            let ctx = self.audio.slice(from, to);
            // Silence since the last vector (a stall) keeps the speaker's style: the vector of
            // silent audio is far from any speech the model trained on.
            let recent = self
                .audio
                .slice(self.sample_of(end.saturating_sub(self.live.prosody_every)), to);
            let rms =
                (recent.iter().map(|&x| f64::from(x) * f64::from(x)).sum::<f64>() / recent.len().max(1) as f64).sqrt();
            match self.prosody.take() {
                Some((e, _)) if rms < SILENCE_RMS => self.prosody = Some((e, end)),
                _ => self.prosody = Some((model.prosody(ctx)?, end)),
            }
        }
        let override_e = self.opts.prosody.as_ref().or(self.prosody.as_ref().map(|(e, _)| e));
        let cond = model.condition(
            self.audio.slice(self.sample_of(start), self.sample_of(end)),
            frames,
            override_e,
        )?;
        if let Some(sampled) = &mut self.sampled {
            sampled.push(SampledWindow {
                start,
                end,
                prosody: cond.prosody.clone(),
            });
        }
        let frame_batch = cond.frame_batch(b)?;
        let rows = cond
            .prosody
            .broadcast((b, cond.prosody.len()))
            .ok_or_else(|| Error::Internal("prosody broadcast".into()))?
            .to_owned();
        let seed = self
            .opts
            .seed
            .wrapping_add(self.window.wrapping_mul(WINDOW_SEED_STRIDE));
        let noise = Noise::from_seed(seed);
        let seam = if pinned > 0 {
            let at = start - self.past_start;
            let known = self.past.slice(s![.., at..at + pinned, ..]).to_owned();
            let eps = seam_noise(seed, b, pinned, (k + 1) * frames * dim, dim)?;
            Some((known, eps))
        } else {
            None
        };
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
            observer: None,
            frame_features: frame_batch.as_ref().map(|f| f.view()),
        };
        let mut x0 = sampler.sample(&req)?;
        check_sampled(
            &x0,
            (b, frames, dim),
            &format!("live window {} (frames {start}..{end})", self.window),
        )?;
        // Blend the first emitted frames from the previous window's look-ahead prediction.
        let c = self.live.crossfade.min(self.ahead.dim().1).min(new);
        for i in 0..c {
            let w = (i + 1) as f32 / (c + 1) as f32;
            let old = self.ahead.slice(s![.., i, ..]);
            let mut cur = x0.slice_mut(s![.., pinned + i, ..]);
            cur.zip_mut_with(&old, |n, &o| *n = o + w * (*n - o));
        }
        // Idle: over silence, each shown frame moves only `idle_gain` of the way from the last
        // shown frame to the model's, so the figure settles and breathes instead of gesturing;
        // the gain ramps by IDLE_RAMP a frame, so leaving and entering idle has no jump.
        for i in 0..new {
            let f = self.emitted + i;
            let target = if self.silent_at(f) { self.live.idle_gain } else { 1.0 };
            self.gain = if self.gain < target {
                (self.gain + IDLE_RAMP).min(target)
            } else {
                (self.gain - IDLE_RAMP).max(target)
            };
            if self.gain < 1.0 {
                let last = if i == 0 {
                    self.past
                        .slice(s![.., self.past.dim().1.saturating_sub(1).., ..])
                        .to_owned()
                } else {
                    x0.slice(s![.., pinned + i - 1..pinned + i, ..]).to_owned()
                };
                if last.dim().1 == 1 {
                    let g = self.gain;
                    let mut cur = x0.slice_mut(s![.., pinned + i..pinned + i + 1, ..]);
                    cur.zip_mut_with(&last, |n, &o| *n = o + g * (*n - o));
                }
            }
        }
        let out = x0.slice(s![.., pinned..pinned + new, ..]).to_owned();
        self.ahead = x0.slice(s![.., pinned + new.., ..]).to_owned();
        // The past the next windows pin: the last W frames shown.
        let mut past = ndarray::concatenate(Axis(1), &[self.past.view(), out.view()])
            .map_err(|e| Error::Internal(format!("live history: {e}")))?;
        let keep = past.dim().1.min(self.live.window);
        let drop = past.dim().1 - keep;
        if drop > 0 {
            past = past.slice(s![.., drop.., ..]).to_owned();
        }
        self.past = past;
        self.past_start += drop;
        let first = self.emitted;
        self.emitted += new;
        self.window += 1;
        // Audio before what the next window or prosody vector can read is not needed again.
        let keep_frame = self
            .past_start
            .min(end.saturating_sub(self.live.context))
            .min(self.emitted.saturating_sub(self.live.window));
        self.audio.drop_before(self.sample_of(keep_frame));
        let data = denormalise(&out, &model.motion_mean, &model.motion_std);
        if data.iter().any(|v| !v.is_finite()) {
            return Err(Error::NonFinite(format!(
                "{}: denormalised live motion at frames {first}..{} is not finite",
                model.path.display(),
                self.emitted
            )));
        }
        emit(MotionChunk { start: first, data })
    }

    /// Whether the half second of audio up to the end of frame `f` is silence (a stall).
    fn silent_at(&self, f: usize) -> bool {
        let x = self
            .audio
            .slice(self.sample_of(f.saturating_sub(14)), self.sample_of(f + 1));
        !x.is_empty()
            && x.iter().map(|&v| f64::from(v) * f64::from(v)).sum::<f64>() / (x.len() as f64)
                < SILENCE_RMS * SILENCE_RMS
    }

    fn frames_of(&self, n16: u64) -> usize {
        crate::windowed::frames_of(n16, self.model.borrow())
    }

    fn sample_of(&self, f: usize) -> u64 {
        crate::windowed::sample_of(f, self.model.borrow())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::diffusion::CpuSampler;
    use crate::testing::fixtures_dir;
    use ndarray::Array2;

    fn model() -> Model {
        Model::load(fixtures_dir().join("model_tiny.safetensors")).expect("fixture model")
    }

    /// Speech-like 16 kHz audio.
    fn speech(n: usize) -> Vec<f32> {
        (0..n)
            .map(|i| {
                let t = i as f32 / 16_000.0;
                let env = 0.5 + 0.5 * (2.0 * std::f32::consts::PI * 3.0 * t).sin();
                env * (0.3 * (2.0 * std::f32::consts::PI * 140.0 * t).sin() + 0.1 * (i as f32 * 0.37).sin())
            })
            .collect()
    }

    fn live() -> LiveOptions {
        LiveOptions {
            window: 20,
            hop: 4,
            lookahead: 3,
            crossfade: 2,
            context: 40,
            prosody_every: 10,
            ..LiveOptions::default()
        }
    }

    /// Returns window k's frame j as the value k + j/100 in every channel, and records what
    /// each call pinned.
    #[derive(Default)]
    struct Spy {
        calls: Vec<(usize, Option<Array3<f32>>)>,
    }

    impl Sampler for Spy {
        fn sample(&mut self, req: &SampleRequest<'_>) -> Result<Array3<f32>> {
            let k = self.calls.len() as f32;
            self.calls
                .push((req.frames, req.inpaint.as_ref().map(|i| i.known.to_owned())));
            Ok(Array3::from_shape_fn((req.batch(), req.frames, 129), |(_, j, _)| {
                k + j as f32 / 100.0
            }))
        }
    }

    /// Push `audio` in chunks of `chunk` samples, then finish; the motion as `[B, N, 129]`
    /// (normalised when `norm`), checking the chunks are contiguous and, after every push,
    /// that at most hop + look-ahead − 1 frames of the pushed audio are held back.
    fn run(model: &Model, s: &mut dyn Sampler, audio: &[f32], chunk: usize, lo: LiveOptions) -> Array3<f32> {
        let opts = GenerateOptions {
            steps: Some(3),
            ..GenerateOptions::default()
        };
        let mut st = LiveStreamer::new(model, &opts, lo).unwrap();
        let mut chunks: Vec<MotionChunk> = Vec::new();
        for piece in audio.chunks(chunk) {
            st.push(piece, s, &mut |c| {
                chunks.push(c);
                Ok(())
            })
            .unwrap();
            let available = st.frames_of(st.pushed());
            assert!(
                available - st.emitted() < lo.hop + lo.lookahead,
                "{} frames held back after a push (hop {} + look-ahead {})",
                available - st.emitted(),
                lo.hop,
                lo.lookahead
            );
        }
        st.finish(s, &mut |c| {
            chunks.push(c);
            Ok(())
        })
        .unwrap();
        let mut next = 0;
        for c in &chunks {
            assert_eq!(c.start, next, "chunks are contiguous");
            next += c.data.dim().1;
        }
        assert_eq!(next, audio.len() * 30 / 16_000, "every frame of the audio is emitted");
        crate::windowed::collect(&chunks, 1, 129)
    }

    fn normalise(m: &Array3<f32>, model: &Model) -> Array2<f32> {
        let x = m.index_axis(Axis(0), 0).to_owned();
        (&x - &model.motion_mean.view().insert_axis(Axis(0))) / model.motion_std.view().insert_axis(Axis(0))
    }

    /// The mechanism, exactly: every window pins exactly the frames shown before its new ones
    /// (all of them within the window), with the values shown, and its new frames are its own
    /// output except the first `crossfade`, which follow old + (i+1)/(C+1)·(new − old) from the
    /// previous window's look-ahead prediction (max abs 1e-4 on values ≤ 100, after the
    /// denormalise round trip).
    #[test]
    fn windows_pin_what_was_shown_and_blend_from_the_look_ahead() {
        let m = model();
        let lo = live();
        let mut spy = Spy::default();
        let opts = GenerateOptions::default();
        let mut st = LiveStreamer::new(&m, &opts, lo).unwrap();
        let mut chunks = Vec::new();
        for piece in speech(16_000 * 2).chunks(320) {
            st.push(piece, &mut spy, &mut |c| {
                chunks.push(c);
                Ok(())
            })
            .unwrap();
        }
        let pushed_calls = spy.calls.len();
        st.finish(&mut spy, &mut |c| {
            chunks.push(c);
            Ok(())
        })
        .unwrap();
        let out = normalise(&crate::windowed::collect(&chunks, 1, 129), &m);
        assert_eq!(out.nrows(), 60);
        let (mut emitted, mut prev) = (0usize, None::<(usize, usize)>); // (call, its start)
        for (k, (frames, known)) in spy.calls.iter().enumerate() {
            let pinned = known.as_ref().map_or(0, |a| a.dim().1);
            let start = emitted - pinned;
            let new = if k < pushed_calls { lo.hop } else { frames - pinned };
            assert_eq!(
                start,
                (emitted + frames - pinned).saturating_sub(lo.window),
                "window {k} start"
            );
            if k < pushed_calls {
                assert_eq!(*frames, pinned + lo.hop + lo.lookahead, "window {k} length");
            }
            if let Some(kn) = known {
                let shown = out.slice(s![start..emitted, ..]);
                let worst = kn
                    .index_axis(Axis(0), 0)
                    .iter()
                    .zip(shown.iter())
                    .map(|(a, b)| (a - b).abs())
                    .fold(0.0f32, f32::max);
                assert!(
                    worst <= 1e-4,
                    "window {k}: pinned frames differ from those shown by {worst}"
                );
            }
            let c = if prev.is_some() { lo.crossfade.min(new) } else { 0 };
            for i in 0..new {
                let f = emitted + i;
                let mine = k as f32 + (f - start) as f32 / 100.0;
                let want = match prev {
                    Some((pk, p_start)) if i < c => {
                        let old = pk as f32 + (f - p_start) as f32 / 100.0;
                        old + (i + 1) as f32 / (c + 1) as f32 * (mine - old)
                    }
                    _ => mine,
                };
                let got = out[[f, 7]];
                assert!(
                    (got - want).abs() <= 1e-4,
                    "window {k}, frame {f}: {got}, expected {want}"
                );
            }
            prev = Some((k, start));
            emitted += new;
        }
        assert_eq!(emitted, 60);
    }

    /// The motion does not depend on how the audio was cut into pushes (20 ms or 100 ms
    /// chunks: bit for bit), on the real sampler.
    #[test]
    fn the_motion_does_not_depend_on_the_push_size() {
        let m = model();
        let audio = speech(16_000 * 3 / 2);
        let mut s1 = CpuSampler::new(&m.denoiser);
        let a = run(&m, &mut s1, &audio, 320, live());
        let mut s2 = CpuSampler::new(&m.denoiser);
        let b = run(&m, &mut s2, &audio, 1600, live());
        assert_eq!(a, b);
        assert!(a.iter().all(|v| v.is_finite()));
    }

    /// Pushing far faster than real time (all of 4 s at once) catches up by half windows and
    /// still emits every frame once.
    #[test]
    fn a_backlog_is_caught_up_in_half_windows() {
        let m = model();
        let mut spy = Spy::default();
        let lo = live();
        let opts = GenerateOptions::default();
        let mut st = LiveStreamer::new(&m, &opts, lo).unwrap();
        let mut n = 0;
        st.push(&speech(16_000 * 4), &mut spy, &mut |c| {
            n += c.data.dim().1;
            Ok(())
        })
        .unwrap();
        assert!(
            spy.calls.len() < 120 / lo.hop,
            "{} windows for 120 frames",
            spy.calls.len()
        );
        st.finish(&mut spy, &mut |c| {
            n += c.data.dim().1;
            Ok(())
        })
        .unwrap();
        assert_eq!(n, 120);
    }

    /// A stall: over silence the shown motion is damped (mean frame-to-frame jump after the
    /// ramp < half the speaking one), and neither entering nor leaving it jumps (worst jump
    /// within ±0.5 s of either edge ≤ the worst while speaking), on the real sampler.
    #[test]
    fn a_stall_settles_and_resumes_without_a_jump() {
        let m = model();
        let lo = live();
        let mut sampler = CpuSampler::new(&m.denoiser);
        let opts = GenerateOptions {
            steps: Some(3),
            ..GenerateOptions::default()
        };
        let mut st = LiveStreamer::new(&m, &opts, lo).unwrap();
        let mut chunks = Vec::new();
        let speech = speech(16_000 * 2);
        let mut emit = |c: MotionChunk| {
            chunks.push(c);
            Ok(())
        };
        for piece in speech.chunks(640) {
            st.push(piece, &mut sampler, &mut emit).unwrap();
        }
        st.push_silence(16_000 * 2, &mut sampler, &mut emit).unwrap();
        for piece in speech.chunks(640) {
            st.push(piece, &mut sampler, &mut emit).unwrap();
        }
        st.finish(&mut sampler, &mut emit).unwrap();
        let x = crate::windowed::collect(&chunks, 1, 129)
            .index_axis(Axis(0), 0)
            .to_owned();
        assert_eq!(x.nrows(), 180);
        let jump = |f: usize| -> f32 { (&x.row(f + 1) - &x.row(f)).mapv(|v| v * v).sum().sqrt() };
        let mean = |r: std::ops::Range<usize>| r.clone().map(jump).sum::<f32>() / r.len() as f32;
        let worst = |r: std::ops::Range<usize>| r.map(jump).fold(0.0f32, f32::max);
        let (speaking, idle) = (mean(5..55), mean(90..118));
        assert!(
            idle < 0.5 * speaking,
            "idle jumps {idle} against {speaking} while speaking"
        );
        let bar = worst(5..55).max(worst(125..175));
        for (edge, name) in [(60, "entering"), (120, "leaving")] {
            let w = worst(edge - 15..edge + 15);
            assert!(w <= bar, "{name} the stall: worst jump {w}, speaking {bar}");
        }
    }

    /// Bad audio is an error, never a panic: non-finite samples, and a push after finish.
    #[test]
    fn bad_audio_is_an_error() {
        let m = model();
        let mut sampler = CpuSampler::new(&m.denoiser);
        let mut st = LiveStreamer::new(&m, &GenerateOptions::default(), live()).unwrap();
        let mut audio = speech(16_000);
        audio[5_000] = f32::NAN;
        let e = st.push(&audio, &mut sampler, &mut |_| Ok(())).unwrap_err();
        assert!(e.to_string().contains("audio sample 5000 (16 kHz) is NaN"), "{e}");
        let mut st = LiveStreamer::new(&m, &GenerateOptions::default(), live()).unwrap();
        st.finish(&mut sampler, &mut |_| Ok(())).unwrap_err();
        let mut st = LiveStreamer::new(&m, &GenerateOptions::default(), live()).unwrap();
        st.push(&speech(8_000), &mut sampler, &mut |_| Ok(())).unwrap();
        st.finish(&mut sampler, &mut |_| Ok(())).unwrap();
        let e = st.push(&speech(100), &mut sampler, &mut |_| Ok(())).unwrap_err();
        assert!(e.to_string().contains("push after finish"), "{e}");
    }

    #[test]
    fn bad_settings_are_errors_naming_the_value() {
        let m = model();
        let opts = GenerateOptions::default();
        for (lo, want) in [
            (LiveOptions { hop: 0, ..live() }, "hop must be"),
            (LiveOptions { window: 1000, ..live() }, "over the model's"),
            (
                LiveOptions {
                    hop: 15,
                    lookahead: 5,
                    ..live()
                },
                "shorter than the window",
            ),
            (LiveOptions { crossfade: 4, ..live() }, "longer than the look-ahead"),
            (
                LiveOptions {
                    idle_gain: 0.0,
                    ..live()
                },
                "idle gain",
            ),
        ] {
            let e = LiveStreamer::new(&m, &opts, lo).unwrap_err().to_string();
            assert!(e.contains(want), "{e}");
        }
    }
}
