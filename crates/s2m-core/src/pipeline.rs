//! The application-facing pipeline: load a model file once, then turn audio into motion.
//!
//! ```text
//! audio ─► 16 kHz mono ─► fbank ─► gcmvn ─► ECAPA ─► prosody e
//! noise ─► Sampler (CPU here, GPU in s2m-gpu) with CFG ─► x0 ─► × motion_std + motion_mean
//! ```
//!
//! The sampler is a parameter ([`crate::diffusion::Sampler`]), so this module is the same for
//! every backend. Frame count: `N = samples_16k · fps / 16000` (integer division), at least 1.
//! Audio that fits one window (by default the model's `max_frames`) is one sampling call;
//! longer audio goes through [`crate::windowed`] (overlapping windows, inpainted seams).
//!
//! What conditions a window is [`Model::condition`] (the prosody vector and, for a model with
//! frame features, the window's features from exactly its frames' samples);
//! [`GenerateOptions::prosody`] replaces the prosody vector only, e.g. with
//! [`Model::style_vector`] of a reference recording.
//!
//! Layering (no module imports one above it): the model and its loading (`model.rs`: [`Model`],
//! [`AudioInput`], [`load_16k`], [`denormalise`], …) ← the options (`options.rs`:
//! [`GenerateOptions`], [`crate::windowed::WindowOptions`], progress) ← windowed generation
//! ([`crate::windowed`]) ← this module (one call, or windows). The model's and the options'
//! items are re-exported here under their long-standing paths.

use ndarray::{Array1, Array2, Array3, Axis};

use crate::audio;
use crate::diffusion::{Noise, SampleRequest, Sampler, StepObserver};
use crate::error::{Error, Result};
use crate::export::Skeleton;
use crate::options::{Progress, ProgressObserver, check_options};
use crate::windowed::{self, MotionChunk, SampledWindow, local_quaternions};

pub use crate::model::{AudioInput, Condition, MAX_ENCODER_FRAMES, Model, check_encoder_length, denormalise, load_16k};
pub use crate::options::{DEFAULT_DDIM_STEPS, GenerateOptions, MAX_NUM_SAMPLES};

/// Generated motion: `data[b, n, :]` is frame n of sample b, 129 axis-angle values (radians)
/// in the layout of [`crate::config::MotionConfig`] (SMPL-X joints, body then hands).
#[derive(Clone, Debug)]
pub struct Motion {
    /// `[num_samples, frames, 129]`, denormalised.
    pub data: Array3<f32>,
    /// Frames per second (30).
    pub fps: u32,
    /// SMPL-X joint index of each group of 3 values.
    pub smplx_joints: Vec<usize>,
    /// Joint names, parallel to `smplx_joints`.
    pub joint_names: Vec<String>,
    /// The prosody vector of the first window: for audio that fits one window, the one that
    /// conditioned all of it; for longer audio, window 0's only (each window has its own,
    /// from its own audio: see [`Motion::windows`]). With [`GenerateOptions::prosody`], that
    /// vector (every window's).
    pub prosody: Array1<f32>,
    /// Every sampled window in order: its frames `[start, end)` and the prosody vector that
    /// conditioned them (one entry `[0, frames)` for audio that fits one window). Windows
    /// overlap ([`crate::windowed`]): a frame in a seam's crossfade blends two windows.
    pub windows: Vec<SampledWindow>,
}

impl Motion {
    /// Sample b as `[frames, 129]`.
    pub fn sample(&self, b: usize) -> Array2<f32> {
        self.data.index_axis(Axis(0), b).to_owned()
    }
    /// Number of frames.
    pub fn frames(&self) -> usize {
        self.data.dim().1
    }

    /// Sample b's local joint rotations on `skeleton`, for a game's rig: `[frames, joints, 4]`
    /// ([`crate::windowed::local_quaternions`]; joint names `skeleton.names`, parents
    /// `skeleton.parents`).
    /// Errors: `b` out of range is `InvalidArgument`; otherwise as [`crate::windowed::local_quaternions`].
    pub fn local_quaternions(&self, b: usize, skeleton: &Skeleton) -> Result<Array3<f32>> {
        let samples = self.data.dim().0;
        if b >= samples {
            return Err(Error::InvalidArgument(format!(
                "sample {b} of a motion with {samples} samples"
            )));
        }
        local_quaternions(self.data.index_axis(Axis(0), b), skeleton)
    }
}

/// Most values one [`generate`] call returns (`num_samples · frames · 129`): 2^28 (1 GiB of
/// f32, e.g. 1 sample of 5.7 hours). Checked from the audio's length before decoding; stream
/// longer jobs through [`crate::windowed::Streamer`], which holds one window at a time.
pub const MAX_OUTPUT_VALUES: u128 = 1 << 28;

/// Run the whole pipeline with the given sampler backend. Audio longer than one window is
/// generated window by window ([`crate::windowed`]); a file is then decoded as a stream.
pub fn generate(
    model: &Model,
    input: &AudioInput<'_>,
    opts: &GenerateOptions,
    sampler: &mut dyn Sampler,
) -> Result<Motion> {
    // The options are checked (and the schedule built) before any audio work.
    let (schedule, (window, _, _)) = check_options(model, opts)?;
    // The length the header claims (a file) or the slice has, checked before decoding.
    let (what, claimed) = match input {
        AudioInput::Path(p) => {
            let info = audio::probe_audio(p)?;
            (format!("{}: ", p.display()), info.frames.map(|n| (n, info.sample_rate)))
        }
        AudioInput::Samples { samples, sample_rate } => (
            String::new(),
            Some((samples.len() as u64, *sample_rate)).filter(|_| *sample_rate > 0),
        ),
    };
    // A file of unknown length (an untagged stream) is decoded as a stream.
    if matches!(input, AudioInput::Path(_)) && claimed.is_none() {
        return generate_windowed(model, input, opts, sampler, None);
    }
    let claimed16 =
        claimed.map(|(n, rate)| (u128::from(n) * u128::from(audio::SAMPLE_RATE)).div_ceil(u128::from(rate)));
    if let Some(n16) = claimed16 {
        check_output_size(model, &what, n16, opts.num_samples)?;
    }
    let claimed_frames = claimed16.map(|n| n * u128::from(model.config.motion.fps) / u128::from(audio::SAMPLE_RATE));
    if claimed_frames.is_some_and(|f| f > window as u128) {
        return generate_windowed(model, input, opts, sampler, claimed16);
    }
    let wave = load_16k(input, opts.downmix)?;
    let frames = check_frames(model, &what, wave.len() as u128)?;
    if frames > window {
        return generate_windowed(
            model,
            &AudioInput::Samples {
                samples: &wave,
                sample_rate: audio::SAMPLE_RATE,
            },
            opts,
            sampler,
            None,
        );
    }
    // A model with frame features reads exactly its frames' samples [0, sample_of(N)); one
    // without, the whole clip (as always).
    let span = if model.frame_features()?.is_some() {
        &wave[..(windowed::sample_of(frames, model) as usize).min(wave.len())]
    } else {
        &wave[..]
    };
    let cond = model.condition(span, frames, opts.prosody.as_ref())?;
    let b = opts.num_samples;
    let frame_batch = cond.frame_batch(b)?;
    let prosody = cond.prosody;
    let prosody_batch = prosody
        .broadcast((b, prosody.len()))
        .ok_or_else(|| Error::Internal("prosody broadcast".into()))?
        .to_owned();
    let guidance = opts.guidance.unwrap_or(model.config.diffusion.guidance_scale);
    let noise = Noise {
        seed: opts.seed,
        x_t: opts.noise_x_t.clone(),
        z: opts.noise_z.clone(),
    };
    let step_observer = opts.observer.as_ref().map(|o| SingleWindow(o.as_ref()));
    let req = SampleRequest {
        prosody: prosody_batch.view(),
        frames,
        schedule: &schedule,
        kind: opts.sampler,
        guidance,
        noise: &noise,
        inpaint: None,
        observer: step_observer.as_ref().map(|o| o as &dyn StepObserver),
        frame_features: frame_batch.as_ref().map(|f| f.view()),
    };
    let x0 = sampler.sample(&req)?;
    let data = denormalise(&x0, &model.motion_mean, &model.motion_std);
    if data.iter().any(|v| !v.is_finite()) {
        return Err(Error::NonFinite(format!(
            "{}: generated motion contains NaN or infinity",
            model.path.display()
        )));
    }
    let window = SampledWindow {
        start: 0,
        end: frames,
        prosody,
    };
    motion_of(model, data, vec![window])
}

/// The windowed path of [`generate`]: decode as a stream (a file) or read the slice in chunks,
/// collect the chunks.
fn generate_windowed(
    model: &Model,
    input: &AudioInput<'_>,
    opts: &GenerateOptions,
    sampler: &mut dyn Sampler,
    total16: Option<u128>,
) -> Result<Motion> {
    let mut chunks: Vec<MotionChunk> = Vec::new();
    let mut emit = |c: MotionChunk| -> Result<()> {
        chunks.push(c);
        Ok(())
    };
    let total = total16.and_then(|n| u64::try_from(n).ok());
    let windows = match input {
        AudioInput::Path(p) => {
            let mut src = audio::Stream16k::open(p, opts.downmix)?;
            let mut read = |buf: &mut Vec<f32>, max: usize| src.next_chunk(buf, max);
            windowed::generate_from_source(model, opts, total, &mut read, sampler, &mut emit)?
        }
        // Already at 16 kHz (e.g. a file [`generate`] decoded whole): read the slice as it is.
        AudioInput::Samples { samples, sample_rate } if *sample_rate == audio::SAMPLE_RATE => {
            let mut rest: &[f32] = samples;
            let mut read = |buf: &mut Vec<f32>, max: usize| -> Result<usize> {
                let (head, tail) = rest.split_at(max.min(rest.len()));
                buf.extend_from_slice(head);
                rest = tail;
                Ok(head.len())
            };
            windowed::generate_from_source(model, opts, total, &mut read, sampler, &mut emit)?
        }
        AudioInput::Samples { samples, sample_rate } => {
            let mut rs = audio::StreamingResampler::new(*sample_rate, audio::SAMPLE_RATE)?;
            let mut pos = 0usize;
            let mut finished = false;
            let mut read = |buf: &mut Vec<f32>, max: usize| -> Result<usize> {
                // Feed the resampler slices of the input until it yields output (or ends).
                while buf.is_empty() && !finished {
                    if pos < samples.len() {
                        let end = (pos + max).min(samples.len());
                        rs.push(&samples[pos..end], buf);
                        pos = end;
                    } else {
                        rs.finish(buf);
                        finished = true;
                    }
                }
                Ok(buf.len())
            };
            windowed::generate_from_source(model, opts, total, &mut read, sampler, &mut emit)?
        }
    };
    let data = windowed::collect(&chunks, opts.num_samples, model.config.motion.dim);
    motion_of(model, data, windows)
}

fn motion_of(model: &Model, data: Array3<f32>, windows: Vec<SampledWindow>) -> Result<Motion> {
    let prosody = windows
        .first()
        .map(|w| w.prosody.clone())
        .ok_or_else(|| Error::Internal("no window was sampled".into()))?;
    Ok(Motion {
        data,
        fps: model.config.motion.fps,
        smplx_joints: model.config.motion.smplx_joints.clone(),
        joint_names: model.config.motion.joint_names.clone(),
        prosody,
        windows,
    })
}

/// [`ProgressObserver`] as a single-window [`StepObserver`].
struct SingleWindow<'a>(&'a dyn ProgressObserver);

impl StepObserver for SingleWindow<'_> {
    fn step(&self, done: usize, total: usize) -> std::ops::ControlFlow<()> {
        self.0.progress(&Progress {
            window: 0,
            windows: Some(1),
            step: done,
            steps: total,
        })
    }
}

/// Refuse a generation whose output (`num_samples · frames · 129` values) would exceed
/// [`MAX_OUTPUT_VALUES`], from the audio's claimed 16 kHz length.
fn check_output_size(model: &Model, what: &str, n16: u128, batch: usize) -> Result<()> {
    let fps = model.config.motion.fps;
    let frames = n16 * u128::from(fps) / u128::from(audio::SAMPLE_RATE);
    let values = frames * batch as u128 * model.config.motion.dim as u128;
    if values > MAX_OUTPUT_VALUES {
        return Err(Error::AudioContent(format!(
            "{what}audio too long for one call: {:.1} min × {batch} samples gives {values} motion values (limit {MAX_OUTPUT_VALUES}); stream it with windowed::Streamer",
            n16 as f64 / f64::from(audio::SAMPLE_RATE) / 60.0
        )));
    }
    Ok(())
}

/// Motion frames for `n16` samples at 16 kHz, or the "too short" error (prefixed by `what`,
/// the file).
fn check_frames(model: &Model, what: &str, n16: u128) -> Result<usize> {
    let fps = model.config.motion.fps;
    let frames = n16 * u128::from(fps) / u128::from(audio::SAMPLE_RATE);
    if frames == 0 {
        return Err(Error::AudioContent(format!(
            "{what}audio too short: {n16} samples at 16 kHz give 0 motion frames at {fps} fps"
        )));
    }
    usize::try_from(frames).map_err(|_| Error::AudioContent(format!("{what}audio too long")))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::audio::Downmix;
    use crate::diffusion::SamplerKind;
    use crate::diffusion::SpacedSchedule;
    use crate::diffusion::respace::Spacing;
    use crate::testing::fixtures_dir;

    #[test]
    fn schedule_uses_the_configs_cosine_s_and_max_beta() {
        let mut model = Model::load(fixtures_dir().join("model_tiny.safetensors")).expect("load");
        let (s, b) = (model.config.diffusion.cosine_s, model.config.diffusion.max_beta);
        assert_eq!((s, b), (0.008, 0.999), "the fixture uses the defaults");
        let opts = GenerateOptions {
            sampler: SamplerKind::Ddim { eta: 0.0 },
            steps: Some(2),
            prosody: Some(Array1::from_elem(model.config.denoiser.prosody_dim, 0.1)),
            ..GenerateOptions::default()
        };
        let t = model.config.diffusion.steps;
        // Default values: the very schedule the constants give (the goldens rely on it).
        let default = model.schedule(&opts).expect("schedule");
        assert_eq!(default, SpacedSchedule::new(t, &Spacing::Ddim(2)).unwrap());
        let audio: Vec<f32> = (0..16000).map(|i| (i as f32 * 0.05).sin() * 0.3).collect();
        let input = AudioInput::Samples {
            samples: &audio,
            sample_rate: 16000,
        };
        let run = |m: &Model| {
            let mut sampler = crate::diffusion::CpuSampler::new(&m.denoiser);
            generate(m, &input, &opts, &mut sampler).expect("generate").data
        };
        let base = run(&model);
        // ddim2 keeps steps 0 and 500: a cap of 0.001 clips β well before step 500.
        for (cosine_s, max_beta) in [(0.02, 0.999), (0.008, 0.001)] {
            model.config.diffusion.cosine_s = cosine_s;
            model.config.diffusion.max_beta = max_beta;
            let other = model.schedule(&opts).expect("schedule");
            assert_ne!(
                other.arrays.alphas_cumprod, default.arrays.alphas_cumprod,
                "s {cosine_s} cap {max_beta}"
            );
            assert_eq!(
                other,
                SpacedSchedule::cosine(t, cosine_s, max_beta, &Spacing::Ddim(2)).unwrap()
            );
            assert_ne!(run(&model), base, "s {cosine_s} cap {max_beta}: same motion");
        }
    }

    #[test]
    fn a_style_vector_as_the_prosody_option_conditions_the_motion() {
        let model = Model::load(fixtures_dir().join("model_tiny_frames.safetensors")).expect("load");
        let reference: Vec<f32> = (0..33_075).map(|i| (i as f32 * 0.031).sin() * 0.2).collect();
        let input = AudioInput::Samples {
            samples: &reference,
            sample_rate: 22_050,
        };
        let e = model.style_vector(&input, Downmix::Average).expect("style");
        // As GenerateOptions::prosody: the motion's prosody vector is the reference's, the
        // frame features still the speech's (`windowed` tests check every window's).
        let speech: Vec<f32> = (0..9_000).map(|i| (i as f32 * 0.05).sin() * 0.3).collect();
        let opts = GenerateOptions {
            steps: Some(2),
            prosody: Some(e.clone()),
            ..GenerateOptions::default()
        };
        let speech_in = AudioInput::Samples {
            samples: &speech,
            sample_rate: 16_000,
        };
        let mut sampler = crate::diffusion::CpuSampler::new(&model.denoiser);
        let m = generate(&model, &speech_in, &opts, &mut sampler).expect("generate");
        assert_eq!(m.prosody, e);
        let own = generate(
            &model,
            &speech_in,
            &GenerateOptions { prosody: None, ..opts },
            &mut sampler,
        )
        .expect("generate");
        assert_ne!(own.data, m.data);
    }
}

/// What each window of a windowed run is given (moved here from `windowed`, which never
/// imports this module: the tests go through [`generate`], one window and several).
#[cfg(test)]
mod window_inputs {
    use super::*;
    use crate::frame_features;
    use crate::testing::fixtures_dir;
    use crate::windowed::{Streamer, WindowOptions};
    use ndarray::s;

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
        let input = AudioInput::Samples {
            samples: &wave,
            sample_rate: 16_000,
        };
        let mut spy = Spy::default();
        generate(&model, &input, &opts(), &mut spy).unwrap();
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
        generate(&model, &input, &o, &mut styled).unwrap();
        for (a, b) in styled.calls.iter().zip(&spy.calls) {
            assert!(a.1.rows().into_iter().all(|r| r == style));
            assert_eq!(a.2, b.2, "frame features still from the speech");
        }

        // One window: exactly [0, sample_of(N)), not the samples after the last whole frame.
        let short = &wave[..15 * 16_000 / 30 + 500];
        let mut one = Spy::default();
        let input = AudioInput::Samples {
            samples: short,
            sample_rate: 16_000,
        };
        generate(&model, &input, &opts(), &mut one).unwrap();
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
        let input = AudioInput::Samples {
            samples: &wave,
            sample_rate: 16_000,
        };
        let mut spy = Spy::default();
        generate(&model, &input, &opts(), &mut spy).unwrap();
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
        let input = AudioInput::Samples {
            samples: short,
            sample_rate: 16_000,
        };
        generate(&model, &input, &opts(), &mut one).unwrap();
        assert_eq!(one.calls[0].1.row(0), model.prosody(short).unwrap());
        assert!(one.calls[0].2.is_none());
    }
}
