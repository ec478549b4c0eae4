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
//! What conditions a window ([`Model::condition`]): the prosody vector, and for a model with
//! frame features (`denoiser.frame_features`, ours) the window's `[N, frame_dim]` features
//! ([`crate::frame_features`]). A model with frame features reads exactly the samples of the
//! window's frames, `[sample_of(start), sample_of(end))`, for both (one encoder pass gives the
//! prosody vector and the `mfa` output); a model without reads the audio as MDM-style models
//! always have (the whole clip for one window; to the end of the stream for the last).
//! [`GenerateOptions::prosody`] replaces the prosody vector only: the frame features always
//! come from the speech. [`Model::style_vector`] gives the prosody vector of a reference
//! recording for it ("say it like this one", with the speech's timing).

use std::path::{Path, PathBuf};

use ndarray::{Array1, Array2, Array3, Array4, Axis};

use crate::audio::{self, Downmix, Waveform};
use crate::config::ModelConfig;
use crate::diffusion::respace::Spacing;
use crate::diffusion::{Noise, SampleRequest, Sampler, SamplerKind, SpacedSchedule};
use crate::ecapa_tdnn::{EcapaTdnn, EcapaWorkspace};
use crate::error::{Error, Result};
use crate::frame_features::{self, FrameFeatures};
use crate::mdm::Mdm;
use crate::weights::WeightsFile;
use crate::windowed::{self, MotionChunk, ProgressObserver, WindowOptions};
use std::sync::Arc;

/// A loaded model file: both networks, the normalisation statistics and the config.
#[derive(Debug)]
pub struct Model {
    /// The file's `config` metadata, validated.
    pub config: ModelConfig,
    /// The expressivity encoder (`prosody_encoder.*`).
    pub prosody_encoder: EcapaTdnn,
    /// The MDM denoiser (`denoiser.*`).
    pub denoiser: Mdm,
    /// `gcmvn_mean`, `gcmvn_std`: encoder input normalisation `[80]`.
    pub gcmvn_mean: Array1<f32>,
    pub gcmvn_std: Array1<f32>,
    /// `motion_mean`, `motion_std`: `motion = x0 · std + mean`, `[129]`.
    pub motion_mean: Array1<f32>,
    pub motion_std: Array1<f32>,
    /// Where it was loaded from (for [`Model::from_bytes`], the name it was given).
    pub path: PathBuf,
    /// Total number of parameters in the file.
    pub n_params: usize,
}

impl Model {
    /// Load and validate a model file (strict: every tensor must be used, shapes must match
    /// the metadata).
    pub fn load(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        Self::from_weights(WeightsFile::open(path)?, path.to_owned())
    }

    /// Load and validate a model held in memory (the bytes of a `.safetensors` model file), as
    /// strictly as [`Model::load`]. `name` is what error messages call it and becomes
    /// [`Model::path`] (e.g. `<bundled s2m-demo>`). Corrupt bytes are an [`Error::Weights`].
    pub fn from_bytes(bytes: Vec<u8>, name: &str) -> Result<Self> {
        Self::from_weights(
            WeightsFile::from_bytes_named(bytes, name.to_owned())?,
            PathBuf::from(name),
        )
    }

    /// Both loaders: build and validate the model from a parsed file.
    fn from_weights(file: WeightsFile, path: PathBuf) -> Result<Self> {
        // Errors of the loader and config already name the file.
        let config = ModelConfig::from_weights(&file)?;
        let root = file.root();
        let prosody_encoder = EcapaTdnn::load(&root.pp("prosody_encoder"), &config.prosody_encoder)?;
        let denoiser = Mdm::load(&root.pp("denoiser"), &config.denoiser)?;
        let nmel = config.audio.fbank.num_mel_bins;
        let dim = config.motion.dim;
        let gcmvn_mean = root.get1("gcmvn_mean", nmel)?;
        let gcmvn_std = root.get1("gcmvn_std", nmel)?;
        if let Some(i) = gcmvn_std.iter().position(|&v| v <= 0.0) {
            return Err(Error::Weights(format!(
                "{}: tensor `gcmvn_std` has {} at index {i}; a standard deviation must be positive",
                file.name(),
                gcmvn_std[i]
            )));
        }
        let motion_mean = root.get1("motion_mean", dim)?;
        let motion_std = root.get1("motion_std", dim)?;
        crate::config::check_motion_stats(file.name(), &motion_mean.to_vec(), &motion_std.to_vec())?;
        let n_params = file.n_params();
        file.finish()?;
        Ok(Self {
            config,
            prosody_encoder,
            denoiser,
            gcmvn_mean,
            gcmvn_std,
            motion_mean,
            motion_std,
            path,
            n_params,
        })
    }

    /// Motion frames for `samples_16k` samples of 16 kHz audio: `samples · fps / 16000`.
    pub fn frames_for(&self, samples_16k: usize) -> usize {
        samples_16k * self.config.motion.fps as usize / audio::SAMPLE_RATE as usize
    }

    /// The prosody vector `[E]` of 16 kHz audio: fbank → gcmvn → ECAPA (L2-normalised). Audio
    /// longer than [`MAX_ENCODER_FRAMES`] fbank frames is an error (checked before any work).
    pub fn prosody(&self, samples_16k: &[f32]) -> Result<Array1<f32>> {
        Ok(self.encode(samples_16k, false)?.0)
    }

    /// [`Model::prosody`] and the encoder's frame-level `mfa` output `[C, F]` (before pooling;
    /// [`crate::frame_features::pool_fbank_frames`]) from ONE encoder pass.
    pub fn prosody_and_mfa(&self, samples_16k: &[f32]) -> Result<(Array1<f32>, Array2<f32>)> {
        match self.encode(samples_16k, true)? {
            (e, Some(mfa)) => Ok((e, mfa)),
            (_, None) => Err(Error::Internal("prosody encoder: no mfa output".into())),
        }
    }

    /// One encoder pass: the embedding, and the `mfa` output when `with_mfa`.
    fn encode(&self, samples_16k: &[f32], with_mfa: bool) -> Result<(Array1<f32>, Option<Array2<f32>>)> {
        check_encoder_length(samples_16k.len() as u64)?;
        let fbank = audio::fbank(samples_16k)?;
        let normed = audio::gcmvn(&fbank, &self.gcmvn_mean, &self.gcmvn_std);
        let (e, mfa) = if with_mfa {
            let (e, mfa) = self
                .prosody_encoder
                .forward_with_mfa(&mut EcapaWorkspace::new(), normed.view())?;
            (e, Some(mfa))
        } else {
            (self.prosody_encoder.forward(normed.view())?, None)
        };
        // Finite weights can still overflow f32; never hand out a NaN embedding (or feature).
        let bad = e
            .iter()
            .position(|v| !v.is_finite())
            .map(|i| format!("{} at index {i}", e[i]))
            .or_else(|| {
                let m = mfa.as_ref()?;
                let i = m.iter().position(|v| !v.is_finite())?;
                Some(format!("{} in its mfa output (value {i})", m.iter().nth(i)?))
            });
        if let Some(at) = bad {
            return Err(Error::NonFinite(format!(
                "{}: the prosody encoder produced {at} (its weights overflow f32)",
                self.path.display()
            )));
        }
        Ok((e, mfa))
    }

    /// The frame-feature set this model is conditioned on (`denoiser.frame_features`); `None`
    /// for a model conditioned on the prosody vector only (MDM).
    pub fn frame_features(&self) -> Result<Option<FrameFeatures>> {
        FrameFeatures::parse(&self.config.denoiser.frame_features)
    }

    /// What conditions a window of `frames` motion frames: its prosody vector (`prosody`, when
    /// given, else the encoder's on `samples_16k`) and, for a model with frame features, its
    /// `[frames, frame_dim]` features ([`crate::frame_features`]) from `samples_16k`, which must
    /// then be exactly the window's samples `[sample_of(start), sample_of(end))` (the Python
    /// reference's `frame_features.of_audio` for a window at the start). One encoder pass gives
    /// both the prosody vector and the `mfa` output; none runs when neither is needed (a
    /// caller's prosody vector and no mfa features). A caller's prosody vector replaces only
    /// the prosody vector: the frame features still come from `samples_16k`.
    pub fn condition(&self, samples_16k: &[f32], frames: usize, prosody: Option<&Array1<f32>>) -> Result<Condition> {
        let kind = self.frame_features()?;
        let (e, mfa) = match (prosody, kind) {
            (Some(e), k) if !k.is_some_and(FrameFeatures::needs_mfa) => (e.clone(), None),
            (p, k) => {
                let (own, mfa) = self.encode(samples_16k, k.is_some_and(FrameFeatures::needs_mfa))?;
                (p.cloned().unwrap_or(own), mfa)
            }
        };
        let frame_features = match kind {
            Some(k) => Some(frame_features::features(
                k,
                samples_16k,
                frames,
                mfa.as_ref().map(|m| m.view()),
            )?),
            None => None,
        };
        Ok(Condition {
            prosody: e,
            frame_features,
        })
    }

    /// The prosody vector of a style reference recording (the whole of it, at most
    /// [`MAX_ENCODER_FRAMES`] fbank frames, checked from the header before decoding), for
    /// [`GenerateOptions::prosody`]: motion then takes the reference's style while its timing
    /// (and, for a model with frame features, every frame's features) comes from the speech.
    /// Errors name the file.
    pub fn style_vector(&self, input: &AudioInput<'_>, downmix: Downmix) -> Result<Array1<f32>> {
        if let AudioInput::Path(p) = input {
            let info = audio::probe_audio(p)?;
            if let Some(n) = info.frames {
                let n16 = (u128::from(n) * u128::from(audio::SAMPLE_RATE)).div_ceil(u128::from(info.sample_rate));
                check_encoder_length(u64::try_from(n16).unwrap_or(u64::MAX)).map_err(|e| audio::naming(p, e))?;
            }
        }
        let wave = load_16k(input, downmix)?;
        match input {
            AudioInput::Path(p) => self.prosody(&wave).map_err(|e| audio::naming(p, e)),
            AudioInput::Samples { .. } => self.prosody(&wave),
        }
    }

    /// Build the respaced schedule for these options (see [`GenerateOptions::steps`]): the
    /// cosine schedule of the config's `diffusion.steps` (T), `cosine_s` and `max_beta`. More
    /// steps than T is an [`Error::InvalidArgument`] naming the limit, before any allocation.
    pub fn schedule(&self, opts: &GenerateOptions) -> Result<SpacedSchedule> {
        let d = &self.config.diffusion;
        let t = d.steps;
        if let Some(k) = opts.steps
            && k > t
        {
            return Err(Error::InvalidArgument(format!(
                "steps = {k} exceeds the model's {t} diffusion steps (diffusion.steps); use at most {t}"
            )));
        }
        let spacing = match (opts.sampler, opts.steps) {
            (SamplerKind::Ddpm, None) => Spacing::Sections(vec![t]),
            (SamplerKind::Ddpm, Some(k)) => Spacing::Sections(vec![k]),
            (SamplerKind::Ddim { .. }, k) => Spacing::Ddim(k.unwrap_or(DEFAULT_DDIM_STEPS)),
        };
        SpacedSchedule::cosine(t, d.cosine_s, d.max_beta, &spacing)
    }
}

/// What conditions one window ([`Model::condition`]).
#[derive(Clone, Debug, PartialEq)]
pub struct Condition {
    /// The prosody vector `[E]`.
    pub prosody: Array1<f32>,
    /// The window's frame features `[frames, frame_dim]` (models with frame features).
    pub frame_features: Option<Array2<f32>>,
}

impl Condition {
    /// The frame features repeated for a batch of `b` samples, `[b, frames, frame_dim]`.
    pub(crate) fn frame_batch(&self, b: usize) -> Result<Option<Array3<f32>>> {
        self.frame_features
            .as_ref()
            .map(|f| {
                f.broadcast((b, f.nrows(), f.ncols()))
                    .map(|v| v.to_owned())
                    .ok_or_else(|| Error::Internal("frame features broadcast".into()))
            })
            .transpose()
    }
}

/// Most fbank frames (100 a second) the prosody encoder reads in one call: 60 000, 10 minutes.
/// The encoder holds several `[channels, frames]` activations at once (1536 channels for the
/// paper size: 0.37 GB each at this limit), so hours of audio would need tens of GB; one
/// prosody vector summarises far less than that.
pub const MAX_ENCODER_FRAMES: usize = 60_000;

/// Refuse audio of `samples_16k` samples at 16 kHz that is longer than the prosody encoder
/// reads ([`MAX_ENCODER_FRAMES`] fbank frames): what [`Model::prosody`] checks first, callable
/// with the length a file's header claims before it is decoded ([`audio::probe_audio`]).
pub fn check_encoder_length(samples_16k: u64) -> Result<()> {
    let frames = audio::num_frames(usize::try_from(samples_16k).unwrap_or(usize::MAX));
    if frames > MAX_ENCODER_FRAMES {
        return Err(Error::AudioContent(format!(
            "audio too long for the prosody encoder: {:.1} min ({frames} fbank frames); at most {MAX_ENCODER_FRAMES} ({} min)",
            samples_16k as f64 / f64::from(audio::SAMPLE_RATE) / 60.0,
            MAX_ENCODER_FRAMES / 6000
        )));
    }
    Ok(())
}

/// DDIM step count when none is given: 20, chosen by measurement on the bundled model (README
/// "Choosing the sampler": of the samplers within 2× the real motion's jitter, the one that
/// meets the most of the training issue's bars; DDIM-10 moves a calm voice's body faster than
/// any real clip, DDIM-50 and DDPM-1000 leave its hands slower than any).
pub const DEFAULT_DDIM_STEPS: usize = 20;

/// Most motion samples one [`generate`] call draws (the batch is held in memory at once, twice
/// for classifier-free guidance); more is an [`Error::InvalidArgument`] before anything is
/// allocated. Draw larger sets in several calls with different seeds.
pub const MAX_NUM_SAMPLES: usize = 256;

/// Where the audio comes from.
#[derive(Clone, Debug)]
#[non_exhaustive]
pub enum AudioInput<'a> {
    /// An audio file on disk: WAV (hound), FLAC, MP3, OGG/Vorbis (symphonia); mono by
    /// [`GenerateOptions::downmix`]. Files longer than one window are decoded as a stream.
    Path(&'a Path),
    /// Mono f32 samples in [-1, 1] at any sample rate (resampled to 16 kHz).
    Samples { samples: &'a [f32], sample_rate: u32 },
}

/// Options of one generation call. `Default` gives DDIM (η = 0) with [`DEFAULT_DDIM_STEPS`]
/// steps, the model's guidance, seed 0, one sample, default windows. The paper's sampler is
/// `sampler: SamplerKind::Ddpm, steps: None` (all T steps, 20× the denoiser passes).
#[derive(Clone, Debug)]
pub struct GenerateOptions {
    /// DDPM (fixed small variance) or DDIM with η.
    pub sampler: SamplerKind,
    /// Kept diffusion steps K: DDPM respaces by one section of K (`None` = all T); DDIM uses
    /// `"ddimK"` (`None` = [`DEFAULT_DDIM_STEPS`]), falling back to the section rule when no
    /// stride gives K.
    pub steps: Option<usize>,
    /// Classifier-free guidance scale (`None` = the model's default, 2.5); 1 skips the
    /// unconditional pass.
    pub guidance: Option<f32>,
    /// Seed of the portable noise generator; sample b uses stream `seed + b`.
    pub seed: u64,
    /// Number of motion samples for the same audio.
    pub num_samples: usize,
    /// Injected noise: x_T `[B, N, 129]` and optionally every step's z `[B, K, N, 129]`.
    /// Parts not given are drawn from `seed`.
    pub noise_x_t: Option<Array3<f32>>,
    pub noise_z: Option<Array4<f32>>,
    /// Use this prosody vector `[E]` instead of the encoder's on the audio (every window): e.g.
    /// the style of a reference recording, [`Model::style_vector`]. For a model with frame
    /// features it replaces only the prosody vector; the frame features (the timing) still come
    /// from the speech.
    pub prosody: Option<Array1<f32>>,
    /// How multi-channel audio becomes mono.
    pub downmix: Downmix,
    /// How audio longer than one window is cut (window, overlap, crossfade).
    pub window: WindowOptions,
    /// Told after every diffusion step (of every window); can cancel.
    pub observer: Option<Arc<dyn ProgressObserver>>,
}

impl Default for GenerateOptions {
    fn default() -> Self {
        Self {
            sampler: SamplerKind::Ddim { eta: 0.0 },
            steps: None,
            guidance: None,
            seed: 0,
            num_samples: 1,
            noise_x_t: None,
            noise_z: None,
            prosody: None,
            downmix: Downmix::Average,
            window: WindowOptions::default(),
            observer: None,
        }
    }
}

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
    /// The prosody vector that conditioned it.
    pub prosody: Array1<f32>,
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
}

/// Decode (if a path) and resample to 16 kHz mono.
pub fn load_16k(input: &AudioInput<'_>, downmix: Downmix) -> Result<Vec<f32>> {
    match input {
        AudioInput::Path(p) => {
            let w = audio::read_audio(p, downmix)?;
            audio::resample_to_16k(&w).map_err(|e| audio::naming(p, e))
        }
        AudioInput::Samples { samples, sample_rate } => {
            let w = Waveform {
                samples: samples.to_vec(),
                sample_rate: *sample_rate,
            };
            audio::resample_to_16k(&w)
        }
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
        observer: step_observer.as_ref().map(|o| o as &dyn crate::diffusion::StepObserver),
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
    Ok(motion_of(model, data, prosody))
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
    let prosody = match input {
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
    Ok(motion_of(model, data, prosody))
}

fn motion_of(model: &Model, data: Array3<f32>, prosody: Array1<f32>) -> Motion {
    Motion {
        data,
        fps: model.config.motion.fps,
        smplx_joints: model.config.motion.smplx_joints.clone(),
        joint_names: model.config.motion.joint_names.clone(),
        prosody,
    }
}

/// The checks every generation makes before touching audio, in one place ([`generate`] and
/// [`windowed::Streamer::new`]): `num_samples` in `1..=MAX_NUM_SAMPLES`, the step count (the
/// schedule is built), the window settings, a caller-supplied prosody vector. Returns the
/// schedule and the resolved (window, overlap, crossfade).
pub(crate) fn check_options(model: &Model, opts: &GenerateOptions) -> Result<(SpacedSchedule, (usize, usize, usize))> {
    if opts.num_samples == 0 || opts.num_samples > MAX_NUM_SAMPLES {
        return Err(Error::InvalidArgument(format!(
            "num_samples = {} must be in 1..={MAX_NUM_SAMPLES}",
            opts.num_samples
        )));
    }
    let schedule = model.schedule(opts)?;
    let window = opts.window.resolve(model)?;
    if let Some(e) = &opts.prosody {
        check_prosody(model, e)?;
    }
    Ok((schedule, window))
}

/// A caller-supplied prosody vector must have the model's length and be finite.
fn check_prosody(model: &Model, e: &Array1<f32>) -> Result<()> {
    let want = model.config.denoiser.prosody_dim;
    if e.len() != want {
        return Err(Error::InvalidArgument(format!(
            "prosody vector has {} values, the model wants {want}",
            e.len()
        )));
    }
    if e.iter().any(|v| !v.is_finite()) {
        return Err(Error::NonFinite("prosody vector".into()));
    }
    Ok(())
}

/// [`ProgressObserver`] as a single-window [`crate::diffusion::StepObserver`].
struct SingleWindow<'a>(&'a dyn ProgressObserver);

impl crate::diffusion::StepObserver for SingleWindow<'_> {
    fn step(&self, done: usize, total: usize) -> std::ops::ControlFlow<()> {
        self.0.progress(&windowed::Progress {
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

/// `x0 · std + mean` along the last axis.
pub fn denormalise(x0: &Array3<f32>, mean: &Array1<f32>, std: &Array1<f32>) -> Array3<f32> {
    let mut out = x0.clone();
    for mut row in out.lanes_mut(Axis(2)) {
        ndarray::Zip::from(&mut row)
            .and(std)
            .and(mean)
            .for_each(|v, &s, &m| *v = *v * s + m);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::fixtures_dir;

    #[test]
    fn from_bytes_loads_the_same_model_as_load() {
        let path = fixtures_dir().join("model_tiny.safetensors");
        let from_file = Model::load(&path).expect("load");
        let bytes = std::fs::read(&path).expect("read fixture");
        let from_bytes = Model::from_bytes(bytes, "<bundled test>").expect("from_bytes");
        assert_eq!(from_bytes.path, PathBuf::from("<bundled test>"));
        assert_eq!(from_bytes.n_params, from_file.n_params);
        assert_eq!(from_bytes.config, from_file.config);
        let audio: Vec<f32> = (0..16000).map(|i| (i as f32 * 0.05).sin() * 0.3).collect();
        assert_eq!(
            from_bytes.prosody(&audio).expect("prosody"),
            from_file.prosody(&audio).expect("prosody")
        );
    }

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
    fn steps_beyond_the_models_t_are_refused_naming_the_limit() {
        let model = Model::load(fixtures_dir().join("model_tiny.safetensors")).expect("load");
        let t = model.config.diffusion.steps;
        for sampler in [SamplerKind::Ddpm, SamplerKind::Ddim { eta: 0.0 }] {
            for k in [t + 1, 2_000_000_000_000, usize::MAX] {
                let opts = GenerateOptions {
                    sampler,
                    steps: Some(k),
                    ..GenerateOptions::default()
                };
                let e = model.schedule(&opts).expect_err("must fail");
                assert!(matches!(e, Error::InvalidArgument(_)), "{e}");
                assert!(e.to_string().contains(&format!("at most {t}")), "{e}");
            }
        }
    }

    #[test]
    fn style_vector_is_the_references_prosody_vector() {
        let model = Model::load(fixtures_dir().join("model_tiny_frames.safetensors")).expect("load");
        let reference: Vec<f32> = (0..33_075).map(|i| (i as f32 * 0.031).sin() * 0.2).collect();
        let input = AudioInput::Samples {
            samples: &reference,
            sample_rate: 22_050,
        };
        let e = model.style_vector(&input, Downmix::Average).expect("style");
        let r16 = load_16k(&input, Downmix::Average).expect("resample");
        assert_eq!(
            e,
            model.prosody(&r16).expect("prosody"),
            "the whole reference, at 16 kHz"
        );
        // From a file: the same vector; a missing or unreadable file is an error naming it.
        let dir = tempfile::tempdir().expect("tempdir");
        let wav = dir.path().join("reference.wav");
        let spec = hound::WavSpec {
            channels: 1,
            sample_rate: 22_050,
            bits_per_sample: 32,
            sample_format: hound::SampleFormat::Float,
        };
        let mut w = hound::WavWriter::create(&wav, spec).expect("create");
        reference.iter().for_each(|&v| w.write_sample(v).expect("write"));
        w.finalize().expect("finalize");
        assert_eq!(
            model
                .style_vector(&AudioInput::Path(&wav), Downmix::Average)
                .expect("file"),
            e
        );
        for bad in [dir.path().join("missing.wav"), dir.path().join("short.wav")] {
            if bad.ends_with("short.wav") {
                let mut w = hound::WavWriter::create(&bad, spec).expect("create");
                (0..100).for_each(|_| w.write_sample(0.1f32).expect("write"));
                w.finalize().expect("finalize");
            }
            let err = model
                .style_vector(&AudioInput::Path(&bad), Downmix::Average)
                .expect_err("must fail")
                .to_string();
            assert!(err.contains(&bad.display().to_string()), "{err}");
        }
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

    #[test]
    fn from_bytes_refuses_garbage_and_truncation_naming_the_model() {
        let mut truncated = std::fs::read(fixtures_dir().join("model_tiny.safetensors")).expect("read fixture");
        truncated.truncate(truncated.len() / 2);
        for bytes in [Vec::new(), b"not a safetensors file at all".to_vec(), truncated] {
            let e = Model::from_bytes(bytes, "<bundled test>").expect_err("must fail");
            assert!(matches!(e, Error::Weights(_)), "{e}");
            assert!(e.to_string().contains("<bundled test>"), "{e}");
        }
    }
}
