//! The model file and what conditions a window: loading ([`Model::load`],
//! [`Model::from_bytes`], one strict loader), the prosody encoder ([`Model::prosody`],
//! [`Model::style_vector`]), a window's condition ([`Model::condition`]) and the motion
//! statistics ([`denormalise`]). Nothing here samples: generation (one call or windows) sits
//! above it, in [`crate::pipeline`] and [`crate::windowed`], and the options in between
//! (`options.rs`, re-exported from both).
//!
//! What conditions a window ([`Model::condition`]): the prosody vector, and for a model with
//! frame features (`denoiser.frame_features`, ours) the window's `[N, frame_dim]` features
//! ([`crate::frame_features`]). A model with frame features reads exactly the samples of the
//! window's frames, `[sample_of(start), sample_of(end))`, for both (one encoder pass gives the
//! prosody vector and the `mfa` output); a model without reads the audio as MDM-style models
//! always have (the whole clip for one window; to the end of the stream for the last).
//! [`GenerateOptions::prosody`](crate::pipeline::GenerateOptions::prosody) replaces the prosody
//! vector only: the frame features always come from the speech. [`Model::style_vector`] gives
//! the prosody vector of a reference recording for it ("say it like this one", with the
//! speech's timing).

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Mutex, TryLockError};

use ndarray::{Array1, Array2, Array3, Axis};

use crate::audio::{self, Downmix, Waveform};
use crate::config::ModelConfig;
use crate::ecapa_tdnn::{EcapaTdnn, EcapaWorkspace};
use crate::error::{Error, Result};
use crate::frame_features::{self, FrameFeatures};
use crate::mdm::Mdm;
use crate::weights::WeightsFile;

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
    /// The prosody encoder's buffers, reused by every encoder pass ([`EncoderCache`]).
    encoder_cache: EncoderCache,
}

/// The prosody encoder's [`EcapaWorkspace`], kept in the [`Model`] so that repeated calls
/// ([`Model::prosody`], [`Model::condition`]: once per generation, once per window) reuse its
/// buffers instead of growing new ones. Behind a mutex, as a shared model is encoded from
/// several threads; a pass that finds it in use takes a fresh workspace rather than waiting.
/// Nothing in a workspace carries over from one pass to the next (results are bit-identical).
#[derive(Debug, Default)]
struct EncoderCache {
    ws: Mutex<EcapaWorkspace>,
    /// Passes that grew the cached workspace's buffers (a test's window on the reuse).
    grew: AtomicUsize,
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
            encoder_cache: EncoderCache::default(),
        })
    }

    /// Bytes held by the cached encoder workspace and how many passes grew it (for tests: two
    /// passes over the same length grow it once). Not part of the stable API.
    #[doc(hidden)]
    pub fn encoder_workspace_stats(&self) -> (usize, usize) {
        let bytes = match self.encoder_cache.ws.lock() {
            Ok(ws) => ws.bytes(),
            Err(poisoned) => poisoned.into_inner().bytes(),
        };
        (bytes, self.encoder_cache.grew.load(Ordering::Relaxed))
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
        let run = |ws: &mut EcapaWorkspace| -> Result<(Array1<f32>, Option<Array2<f32>>)> {
            if with_mfa {
                let (e, mfa) = self.prosody_encoder.forward_with_mfa(ws, normed.view())?;
                Ok((e, Some(mfa)))
            } else {
                Ok((self.prosody_encoder.forward_with(ws, normed.view())?, None))
            }
        };
        let (e, mfa) = match self.encoder_cache.ws.try_lock() {
            Ok(mut ws) => self.encoder_cache.run(&mut ws, run)?,
            // A pass that panicked left only scratch values behind: the buffers are still good.
            Err(TryLockError::Poisoned(p)) => self.encoder_cache.run(&mut p.into_inner(), run)?,
            // Another thread is encoding with this model: do not wait for it.
            Err(TryLockError::WouldBlock) => run(&mut EcapaWorkspace::new())?,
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
    /// [`GenerateOptions::prosody`](crate::pipeline::GenerateOptions::prosody): motion then
    /// takes the reference's style while its timing (and, for a model with frame features,
    /// every frame's features) comes from the speech. Errors name the file.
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
}

impl EncoderCache {
    /// `run` on the cached workspace `ws`, counting a pass that grew it.
    fn run<T>(&self, ws: &mut EcapaWorkspace, run: impl FnOnce(&mut EcapaWorkspace) -> Result<T>) -> Result<T> {
        let before = ws.bytes();
        let out = run(ws);
        if ws.bytes() > before {
            self.grew.fetch_add(1, Ordering::Relaxed);
        }
        out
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

/// Where the audio comes from.
#[derive(Clone, Debug)]
#[non_exhaustive]
pub enum AudioInput<'a> {
    /// An audio file on disk: WAV (hound), FLAC, MP3, OGG/Vorbis (symphonia); mono by
    /// [`GenerateOptions::downmix`](crate::pipeline::GenerateOptions::downmix). Files longer
    /// than one window are decoded as a stream.
    Path(&'a Path),
    /// Mono f32 samples in [-1, 1] at any sample rate (resampled to 16 kHz).
    Samples { samples: &'a [f32], sample_rate: u32 },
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

    /// The encoder's workspace lives in the model: a second pass over audio of the same length
    /// grows nothing, and every pass gives the bits a fresh workspace gives.
    #[test]
    fn encoder_passes_reuse_the_models_workspace_bit_for_bit() {
        for name in ["model_tiny.safetensors", "model_tiny_frames.safetensors"] {
            let model = Model::load(fixtures_dir().join(name)).expect("load");
            assert_eq!(model.encoder_workspace_stats(), (0, 0), "{name}: nothing before a pass");
            let audio: Vec<f32> = (0..24_000).map(|i| (i as f32 * 0.037).sin() * 0.25).collect();
            let fresh = {
                let fbank = audio::fbank(&audio).expect("fbank");
                let normed = audio::gcmvn(&fbank, &model.gcmvn_mean, &model.gcmvn_std);
                model
                    .prosody_encoder
                    .forward_with_mfa(&mut EcapaWorkspace::new(), normed.view())
                    .expect("fresh workspace")
            };
            let first = model.prosody(&audio).expect("prosody");
            let (bytes, grew) = model.encoder_workspace_stats();
            assert!(bytes > 0, "{name}: the pass used the model's workspace");
            assert_eq!(grew, 1, "{name}");
            let second = model.prosody(&audio).expect("prosody");
            let frames = model.frames_for(audio.len());
            let cond = model.condition(&audio, frames, None).expect("condition");
            let (e, mfa) = model.prosody_and_mfa(&audio).expect("prosody and mfa");
            assert_eq!(
                model.encoder_workspace_stats(),
                (bytes, 1),
                "{name}: no growth after the first pass"
            );
            assert_eq!(first, fresh.0, "{name}: as with a fresh workspace");
            for v in [&second, &cond.prosody, &e] {
                assert_eq!(v, &first, "{name}");
            }
            assert_eq!(mfa, fresh.1, "{name}: mfa as with a fresh workspace");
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
