//! The model configuration that travels with the weights (`__metadata__["config"]`, format v1;
//! see `weights-export/README.md`).
//!
//! Each field names the hyper-parameter it mirrors in the original code: MDM
//! (`model/mdm.py`), SeamlessExpressive's `ECAPA_TDNN` (`models/pretssel/ecapa_tdnn.py`) and
//! guided-diffusion / MDM's `gaussian_diffusion.py`. [`ModelConfig::validate`] rejects anything
//! this implementation does not compute (we implement only the SPEC front end and model).

use std::collections::HashMap;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::weights::WeightsFile;

/// The model-file format version(s) this crate reads.
pub const SUPPORTED_FORMAT_VERSIONS: &[u32] = &[1];

/// Largest `denoiser.max_len` accepted (rows of the positional-encoding table, which is built
/// at load time as `max_len × latent_dim` floats; MDM uses 5000). A corrupt or hostile file
/// claiming more is rejected instead of allocating gigabytes.
pub const MAX_PE_ROWS: usize = 1 << 16;

/// Largest span `dilation · (kernel - 1)` of an encoder convolution, in fbank frames (its zero
/// padding is half of it). The encoder reads at most 60 000 frames, so a wider span only sees
/// padding; the bound keeps the padding and tap offsets far from overflow (a dilation of 2^63
/// panicked in `TdnnBlock::load`).
pub const MAX_CONV_SPAN: usize = 1 << 16;

/// Largest `motion.fps` accepted (mocap runs at up to a few hundred).
pub const MAX_FPS: u32 = 1000;

/// Largest `|diffusion.guidance_scale|` accepted (MDM uses 2.5; beyond a few tens the guided
/// x0 is noise, and near f32::MAX it overflows to NaN inside the sampler).
pub const MAX_GUIDANCE_SCALE: f32 = 1000.0;

/// Largest `|motion_mean|` and `motion_std` value accepted (radians; real statistics are below
/// 10), so that `x0 · std + mean` stays far from f32 overflow ([`check_motion_stats`]).
pub const MAX_MOTION_STAT: f32 = 1.0e4;

/// Everything needed to run a model file, as stored in its metadata.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelConfig {
    /// Model-file format version (must equal `__metadata__["format_version"]`).
    pub format_version: u32,
    /// Name of the size preset the file was made with (`tiny`, `demo`, `paper`, ...); informative.
    pub preset: String,
    /// Audio front end (SPEC §1).
    pub audio: AudioConfig,
    /// Expressivity encoder (SPEC §2).
    pub prosody_encoder: EcapaConfig,
    /// MDM denoiser (SPEC §3).
    pub denoiser: DenoiserConfig,
    /// Diffusion schedule and sampling defaults (SPEC §4).
    pub diffusion: DiffusionConfig,
    /// Motion layout (SPEC §6).
    pub motion: MotionConfig,
    /// Where the weights came from.
    pub provenance: Provenance,
}

/// Audio front end constants.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AudioConfig {
    /// Rate the fbank runs at (fairseq2 / Seamless `sample_rate`, 16000 Hz).
    pub sample_rate: u32,
    /// Factor applied to the [-1, 1] waveform before the fbank (fairseq2's `waveform_scale`, 2^15).
    pub waveform_scale: f64,
    /// Kaldi fbank options.
    pub fbank: FbankConfig,
}

/// Kaldi fbank options (kaldi-native-fbank / `torchaudio.compliance.kaldi.fbank` names).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FbankConfig {
    /// `num_mel_bins` (80).
    pub num_mel_bins: usize,
    /// `frame_length` in samples (400 = 25 ms at 16 kHz; Kaldi gives milliseconds).
    pub frame_length: usize,
    /// `frame_shift` in samples (160 = 10 ms).
    pub frame_shift: usize,
    /// FFT size (`round_to_power_of_two` of the frame length: 512).
    pub n_fft: usize,
    /// `preemphasis_coefficient` (0.97).
    pub preemphasis: f64,
    /// `window_type` ("povey").
    pub window: String,
    /// `low_freq` in Hz (20).
    pub low_freq: f64,
    /// `high_freq` in Hz (8000; Kaldi's 0 = Nyquist).
    pub high_freq: f64,
    /// Log floor (Kaldi's `energy_floor` / FLT_EPSILON applied to mel energies: 1.1920929e-07).
    pub energy_floor: f64,
    /// `dither` (0).
    pub dither: f64,
    /// `snip_edges` (true).
    pub snip_edges: bool,
    /// `remove_dc_offset` (true).
    pub remove_dc_offset: bool,
    /// `use_energy` (false).
    pub use_energy: bool,
    /// `use_log_fbank` (true).
    pub use_log_fbank: bool,
}

/// SeamlessExpressive `ECAPA_TDNN` constructor arguments.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EcapaConfig {
    /// `input_dim` — fbank bins (80).
    pub input_dim: usize,
    /// `channels` — output channels of blocks.0, each SE-Res2Net block, and mfa (last).
    pub channels: Vec<usize>,
    /// `kernel_sizes`, one per entry of `channels`.
    pub kernel_sizes: Vec<usize>,
    /// `dilations`, one per entry of `channels`.
    pub dilations: Vec<usize>,
    /// `res2net_scale` — number of Res2Net chunks.
    pub res2net_scale: usize,
    /// `se_channels` — squeeze-excitation bottleneck width.
    pub se_channels: usize,
    /// `attention_channels` — width of the attentive statistics pooling TDNN.
    pub attention_channels: usize,
    /// `global_context` — ASP sees `[x; mean; std]` rather than `x`.
    pub global_context: bool,
    /// `embed_dim` — embedding size (must equal the denoiser's `prosody_dim`).
    pub embed_dim: usize,
    /// LayerNorm / statistics eps (hard-coded 1e-12 in Seamless).
    pub eps: f64,
}

/// MDM constructor arguments (`model/mdm.py`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DenoiserConfig {
    /// `njoints · nfeats` — values per frame (129).
    pub motion_dim: usize,
    /// `latent_dim` — transformer width d.
    pub latent_dim: usize,
    /// `num_heads`.
    pub num_heads: usize,
    /// `num_layers`.
    pub num_layers: usize,
    /// `ff_size` — `dim_feedforward` of each encoder layer.
    pub ff_size: usize,
    /// `dropout` (training only; inference ignores it).
    pub dropout: f64,
    /// `activation` — must be "gelu" (exact erf GELU).
    pub activation: String,
    /// Input width of `embed_prosody` (MDM's `clip_dim`, here the prosody embedding size).
    pub prosody_dim: usize,
    /// `max_len` of `PositionalEncoding` (5000): rows of the pe table.
    pub max_len: usize,
    /// `layer_norm_eps` of `nn.TransformerEncoderLayer` (1e-5).
    pub layer_norm_eps: f64,
    /// Banded self-attention (ours, not MDM's): when positive, motion frames `i`, `j` with
    /// `|i - j| > attn_window` do not attend to each other; the condition token attends to
    /// every frame and every frame to it. 0 (absent from the JSON): full attention, as MDM.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub attn_window: usize,
    /// Frame-level speech conditioning (ours, not MDM's): which speech features each motion
    /// frame is given (`crate::frame_features::FrameFeatures`: "energy", "mfa+energy" or
    /// "mfa-norm+energy"),
    /// embedded by `embed_frames` and added to that frame's token. "" (absent from the JSON):
    /// none, as MDM (the prosody vector is the only condition).
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub frame_features: String,
    /// Values per frame of those features (`embed_frames`' input width): 0 without them, 2 for
    /// "energy", `prosody_encoder.channels[-1] + 2` for the mfa sets. 0 is absent from the JSON.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub frame_dim: usize,
}

fn is_zero(v: &usize) -> bool {
    *v == 0
}

/// Gaussian diffusion settings (MDM's `create_gaussian_diffusion`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DiffusionConfig {
    /// `diffusion_steps` T (1000).
    pub steps: usize,
    /// `noise_schedule` ("cosine").
    pub noise_schedule: String,
    /// The cosine schedule's offset s (0.008).
    pub cosine_s: f64,
    /// `max_beta` (0.999).
    pub max_beta: f64,
    /// Model output: "x0" (MDM's `predict_xstart=True`).
    pub predict: String,
    /// Variance type: "fixed_small" (`ModelVarType.FIXED_SMALL`).
    pub variance: String,
    /// Default classifier-free guidance scale (`guidance_param`, 2.5).
    pub guidance_scale: f32,
    /// Training-time condition dropout (`cond_mask_prob`, 0.1).
    pub cond_drop_prob: f64,
}

/// Motion layout (SPEC §6).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MotionConfig {
    /// Frames per second (30).
    pub fps: u32,
    /// Values per frame (129 = 43 joints × 3).
    pub dim: usize,
    /// "axis_angle_radians".
    pub representation: String,
    /// SMPL-X joint index of each 3-value group, in frame order.
    pub smplx_joints: Vec<usize>,
    /// Names of those joints.
    pub joint_names: Vec<String>,
    /// The 55 SMPL-X parents (-1 for the root).
    pub smplx_parents: Vec<i64>,
    /// Whether hand rotations are absolute (true) or relative to SMPL-X's mean hand (false).
    pub flat_hand_mean: bool,
    /// Longest sequence the model was trained on (`num_frames`); ≤ `max_len - 1`.
    pub max_frames: usize,
}

/// Provenance of the weights (informative; shown by `s2m info`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Provenance {
    /// Training data (or "random initialisation").
    pub data: String,
    /// Licence of the weights.
    pub licence: String,
    /// Date the file was written.
    pub date: String,
    /// Command that wrote it.
    pub command: String,
    /// Random seed, when one was used.
    #[serde(default)]
    pub seed: Option<i64>,
    /// torch version of the exporter.
    pub torch_version: String,
    /// Evaluation metrics of the weights, a short human-readable summary (empty when none:
    /// files written before this key existed, random weights).
    #[serde(default)]
    pub metrics: String,
    /// Git commit of the training code that produced the weights (empty when unknown).
    #[serde(default)]
    pub commit: String,
}

fn bad(msg: impl Into<String>) -> Error {
    Error::Config(msg.into())
}

impl ModelConfig {
    /// Read the config from a safetensors `__metadata__` map: `format` must be "s2m",
    /// `format_version` a supported version, `config` valid JSON that passes [`Self::validate`].
    pub fn from_metadata(meta: &HashMap<String, String>) -> Result<Self> {
        match meta.get("format").map(String::as_str) {
            Some("s2m") => {}
            Some(other) => return Err(bad(format!("metadata `format` is {other:?}, expected \"s2m\""))),
            None => return Err(bad("metadata has no `format` key (not an s2m model file)")),
        }
        let supported = SUPPORTED_FORMAT_VERSIONS
            .iter()
            .map(|v| v.to_string())
            .collect::<Vec<_>>()
            .join(", ");
        let version = meta
            .get("format_version")
            .ok_or_else(|| bad("metadata has no `format_version` key"))?;
        let v: u32 = version
            .trim()
            .parse()
            .ok()
            .filter(|v| SUPPORTED_FORMAT_VERSIONS.contains(v))
            .ok_or_else(|| {
                bad(format!(
                    "unsupported model format version {version:?} (this build reads: {supported})"
                ))
            })?;
        let json = meta.get("config").ok_or_else(|| bad("metadata has no `config` key"))?;
        let cfg: ModelConfig = serde_json::from_str(json)
            .map_err(|e| bad(format!("metadata `config` is not a valid v{v} config: {e}")))?;
        if cfg.format_version != v {
            return Err(bad(format!(
                "config.format_version = {} but metadata format_version = {version:?}",
                cfg.format_version
            )));
        }
        cfg.validate()?;
        Ok(cfg)
    }

    /// [`Self::from_metadata`] on a file's metadata (a file without metadata is an error naming it).
    pub fn from_weights(file: &WeightsFile) -> Result<Self> {
        let meta = file
            .metadata()
            .ok_or_else(|| bad(format!("{}: no __metadata__ (not an s2m model file)", file.name())))?;
        Self::from_metadata(meta).map_err(|e| match e {
            Error::Config(m) => Error::Config(format!("{}: {m}", file.name())),
            other => other,
        })
    }

    /// Check every constraint this implementation relies on; errors name the field.
    pub fn validate(&self) -> Result<()> {
        self.audio.validate()?;
        self.prosody_encoder.validate()?;
        self.denoiser.validate()?;
        self.diffusion.validate()?;
        self.motion.validate()?;
        let (e, d, m) = (&self.prosody_encoder, &self.denoiser, &self.motion);
        if e.input_dim != self.audio.fbank.num_mel_bins {
            return Err(bad(format!(
                "prosody_encoder.input_dim = {} but audio.fbank.num_mel_bins = {}",
                e.input_dim, self.audio.fbank.num_mel_bins
            )));
        }
        if e.embed_dim != d.prosody_dim {
            return Err(bad(format!(
                "prosody_encoder.embed_dim = {} but denoiser.prosody_dim = {} (they must be equal)",
                e.embed_dim, d.prosody_dim
            )));
        }
        if m.dim != d.motion_dim {
            return Err(bad(format!(
                "motion.dim = {} but denoiser.motion_dim = {}",
                m.dim, d.motion_dim
            )));
        }
        if m.max_frames.checked_add(1).is_none_or(|n| n > d.max_len) {
            return Err(bad(format!(
                "motion.max_frames = {} needs max_frames + 1 <= denoiser.max_len = {}",
                m.max_frames, d.max_len
            )));
        }
        let kind = crate::frame_features::FrameFeatures::parse(&d.frame_features)?;
        let mfa_channels = e.channels.last().copied().unwrap_or(0);
        let want = kind.map_or(0, |k| k.dim(mfa_channels));
        if d.frame_dim != want {
            return Err(bad(format!(
                "denoiser.frame_dim = {} but denoiser.frame_features = {:?} has {want} values per frame",
                d.frame_dim, d.frame_features
            )));
        }
        if kind.is_some() && m.fps != crate::frame_features::FPS {
            return Err(bad(format!(
                "denoiser.frame_features = {:?} is defined at {} fps but motion.fps = {}",
                d.frame_features,
                crate::frame_features::FPS,
                m.fps
            )));
        }
        if self.diffusion.steps > d.max_len {
            return Err(bad(format!(
                "diffusion.steps = {} exceeds denoiser.max_len = {} (the timestep embedding reads pe[t])",
                self.diffusion.steps, d.max_len
            )));
        }
        // T <= max_len <= MAX_PE_ROWS by now: building the schedule is cheap.
        self.diffusion.check_schedule()
    }
}

/// The motion normalisation statistics of a model file (`motion_mean`, `motion_std`, one value
/// per motion dimension): finite, `|mean| <= MAX_MOTION_STAT`, `0 <= std <= MAX_MOTION_STAT`,
/// so that denormalising a finite x0 cannot overflow. Errors name the file and the tensor.
pub fn check_motion_stats(file: &str, mean: &[f32], std: &[f32]) -> Result<()> {
    for (name, values, lo) in [("motion_mean", mean, -MAX_MOTION_STAT), ("motion_std", std, 0.0)] {
        if let Some((i, v)) = values
            .iter()
            .enumerate()
            .find(|&(_, &v)| !(lo..=MAX_MOTION_STAT).contains(&v))
        {
            return Err(Error::Weights(format!(
                "{file}: tensor `{name}` has {v:?} at index {i}; motion statistics must be in [{lo:?}, {MAX_MOTION_STAT:?}] (radians)"
            )));
        }
    }
    Ok(())
}

impl AudioConfig {
    fn validate(&self) -> Result<()> {
        if self.sample_rate != 16000 {
            return Err(bad(format!(
                "audio.sample_rate = {}; only 16000 is supported",
                self.sample_rate
            )));
        }
        if self.waveform_scale != 32768.0 {
            return Err(bad(format!(
                "audio.waveform_scale = {}; only 32768 is supported",
                self.waveform_scale
            )));
        }
        self.fbank.validate()
    }
}

impl FbankConfig {
    fn validate(&self) -> Result<()> {
        // We implement exactly the SPEC §1 front end; anything else would silently differ.
        fn need<T: PartialEq + std::fmt::Debug>(name: &str, found: &T, want: T) -> Result<()> {
            if *found == want {
                Ok(())
            } else {
                Err(bad(format!(
                    "audio.fbank.{name} = {found:?}; only {want:?} is supported (the SPEC §1 Kaldi fbank)"
                )))
            }
        }
        need("num_mel_bins", &self.num_mel_bins, 80)?;
        need("frame_length", &self.frame_length, 400)?;
        need("frame_shift", &self.frame_shift, 160)?;
        need("n_fft", &self.n_fft, 512)?;
        need("preemphasis", &self.preemphasis, 0.97)?;
        need("window", &self.window.as_str(), "povey")?;
        need("low_freq", &self.low_freq, 20.0)?;
        need("high_freq", &self.high_freq, 8000.0)?;
        need("energy_floor", &self.energy_floor, f32::EPSILON as f64)?;
        need("dither", &self.dither, 0.0)?;
        need("snip_edges", &self.snip_edges, true)?;
        need("remove_dc_offset", &self.remove_dc_offset, true)?;
        need("use_energy", &self.use_energy, false)?;
        need("use_log_fbank", &self.use_log_fbank, true)
    }
}

impl EcapaConfig {
    /// Check the encoder's shape constraints (those Seamless asserts, and odd kernels so that
    /// the `d·(k-1)/2` padding keeps the length).
    pub fn validate(&self) -> Result<()> {
        let n = self.channels.len();
        if n < 3 {
            return Err(bad(format!(
                "prosody_encoder.channels has {n} entries; need at least 3 (blocks.0, >= 1 SE-Res2Net block, mfa)"
            )));
        }
        if self.kernel_sizes.len() != n || self.dilations.len() != n {
            return Err(bad(format!(
                "prosody_encoder: channels, kernel_sizes, dilations have lengths {n}, {}, {} (must be equal)",
                self.kernel_sizes.len(),
                self.dilations.len()
            )));
        }
        for (name, v) in [
            ("input_dim", self.input_dim),
            ("res2net_scale", self.res2net_scale),
            ("se_channels", self.se_channels),
            ("attention_channels", self.attention_channels),
            ("embed_dim", self.embed_dim),
        ] {
            if v == 0 {
                return Err(bad(format!("prosody_encoder.{name} must be positive")));
            }
        }
        for i in 0..n {
            if self.channels[i] == 0 || self.dilations[i] == 0 {
                return Err(bad(format!(
                    "prosody_encoder: channels[{i}] and dilations[{i}] must be positive"
                )));
            }
            if self.kernel_sizes[i].is_multiple_of(2) {
                return Err(bad(format!(
                    "prosody_encoder.kernel_sizes[{i}] = {}; only odd kernels keep the frame count",
                    self.kernel_sizes[i]
                )));
            }
            let (d, k) = (self.dilations[i], self.kernel_sizes[i]);
            if d.checked_mul(k - 1).is_none_or(|span| span > MAX_CONV_SPAN) {
                return Err(bad(format!(
                    "prosody_encoder: dilations[{i}] = {d} and kernel_sizes[{i}] = {k} span more than {MAX_CONV_SPAN} frames"
                )));
            }
        }
        for i in 1..n - 1 {
            if !self.channels[i].is_multiple_of(self.res2net_scale) {
                return Err(bad(format!(
                    "prosody_encoder.channels[{i}] = {} is not divisible by res2net_scale = {}",
                    self.channels[i], self.res2net_scale
                )));
            }
        }
        let cat = self.channels[1..n - 1]
            .iter()
            .try_fold(0usize, |a, &c| a.checked_add(c));
        if cat != Some(self.channels[n - 1]) {
            let cat = cat.map_or_else(|| "more than usize::MAX".to_string(), |c| c.to_string());
            return Err(bad(format!(
                "prosody_encoder.channels: the SE-Res2Net outputs concatenate to {cat} channels but mfa (last) has {}",
                self.channels[n - 1]
            )));
        }
        if !(self.eps.is_finite() && self.eps > 0.0) {
            return Err(bad(format!("prosody_encoder.eps = {} must be positive", self.eps)));
        }
        Ok(())
    }
}

impl DenoiserConfig {
    /// Check the denoiser's shape constraints.
    pub fn validate(&self) -> Result<()> {
        for (name, v) in [
            ("motion_dim", self.motion_dim),
            ("latent_dim", self.latent_dim),
            ("num_heads", self.num_heads),
            ("num_layers", self.num_layers),
            ("ff_size", self.ff_size),
            ("prosody_dim", self.prosody_dim),
            ("max_len", self.max_len),
        ] {
            if v == 0 {
                return Err(bad(format!("denoiser.{name} must be positive")));
            }
        }
        if self.motion_dim != 129 {
            return Err(bad(format!(
                "denoiser.motion_dim = {}; the motion layout has 129 values",
                self.motion_dim
            )));
        }
        if !self.latent_dim.is_multiple_of(self.num_heads) {
            return Err(bad(format!(
                "denoiser.num_heads = {} does not divide latent_dim = {}",
                self.num_heads, self.latent_dim
            )));
        }
        if !self.latent_dim.is_multiple_of(2) {
            return Err(bad(format!(
                "denoiser.latent_dim = {} must be even (sin/cos pairs)",
                self.latent_dim
            )));
        }
        if self.activation != "gelu" {
            return Err(bad(format!(
                "denoiser.activation = {:?}; only \"gelu\" is supported",
                self.activation
            )));
        }
        if self.max_len < 2 {
            return Err(bad(format!("denoiser.max_len = {} must be at least 2", self.max_len)));
        }
        if self.max_len > MAX_PE_ROWS {
            return Err(bad(format!(
                "denoiser.max_len = {} exceeds the supported {MAX_PE_ROWS} (MDM uses 5000)",
                self.max_len
            )));
        }
        if !(self.layer_norm_eps.is_finite() && self.layer_norm_eps > 0.0) {
            return Err(bad(format!(
                "denoiser.layer_norm_eps = {} must be positive",
                self.layer_norm_eps
            )));
        }
        // A band as wide as the longest sequence is full attention; a wider one would only
        // overflow the GPU kernel's u32 parameter (max_len ≤ MAX_PE_ROWS bounds this one).
        if self.attn_window > self.max_len {
            return Err(bad(format!(
                "denoiser.attn_window = {} exceeds max_len = {} (0 means full attention)",
                self.attn_window, self.max_len
            )));
        }
        // The exact width of "mfa+energy" needs the encoder's channels: `ModelConfig::validate`.
        let kind = crate::frame_features::FrameFeatures::parse(&self.frame_features)?;
        if kind.is_none() != (self.frame_dim == 0) || kind.is_some_and(|k| k.dim(0) > self.frame_dim) {
            return Err(bad(format!(
                "denoiser.frame_dim = {} does not fit denoiser.frame_features = {:?}",
                self.frame_dim, self.frame_features
            )));
        }
        Ok(())
    }
}

impl DiffusionConfig {
    fn validate(&self) -> Result<()> {
        if self.steps == 0 {
            return Err(bad("diffusion.steps must be positive"));
        }
        if self.noise_schedule != "cosine" {
            return Err(bad(format!(
                "diffusion.noise_schedule = {:?}; only \"cosine\" is supported",
                self.noise_schedule
            )));
        }
        if self.predict != "x0" {
            return Err(bad(format!(
                "diffusion.predict = {:?}; only \"x0\" is supported",
                self.predict
            )));
        }
        if self.variance != "fixed_small" {
            return Err(bad(format!(
                "diffusion.variance = {:?}; only \"fixed_small\" is supported",
                self.variance
            )));
        }
        if !(self.cosine_s.is_finite() && self.cosine_s >= 0.0) {
            return Err(bad(format!(
                "diffusion.cosine_s = {} must be finite and >= 0",
                self.cosine_s
            )));
        }
        if !(self.max_beta > 0.0 && self.max_beta < 1.0) {
            return Err(bad(format!("diffusion.max_beta = {} must be in (0, 1)", self.max_beta)));
        }
        if !(self.guidance_scale.is_finite() && self.guidance_scale.abs() <= MAX_GUIDANCE_SCALE) {
            return Err(bad(format!(
                "diffusion.guidance_scale = {:?} must be finite and at most {MAX_GUIDANCE_SCALE} in magnitude",
                self.guidance_scale
            )));
        }
        Ok(())
    }

    /// The cosine schedule of T steps, `cosine_s` and `max_beta` must be one the samplers can
    /// use: every β in (0, 1] and every derived array finite (a huge `cosine_s` flattens ᾱ and
    /// makes β₀ = 0). Call after T is known to be bounded (by `denoiser.max_len`).
    fn check_schedule(&self) -> Result<()> {
        let betas = crate::diffusion::schedule::cosine_betas_with(self.steps, self.cosine_s, self.max_beta);
        let why = match crate::diffusion::schedule::ScheduleArrays::from_betas(betas) {
            Err(Error::InvalidArgument(m)) => m,
            Err(e) => e.to_string(),
            Ok(a) => {
                let arrays = [
                    ("alphas_cumprod", &a.alphas_cumprod),
                    ("posterior_mean_coef1", &a.posterior_mean_coef1),
                    ("posterior_mean_coef2", &a.posterior_mean_coef2),
                    ("sqrt_recip_alphas_cumprod", &a.sqrt_recip_alphas_cumprod),
                    ("sqrt_recipm1_alphas_cumprod", &a.sqrt_recipm1_alphas_cumprod),
                    ("posterior_variance", &a.posterior_variance),
                ];
                match arrays
                    .iter()
                    .find_map(|(n, v)| v.iter().position(|x| !x.is_finite()).map(|i| (n, i, v[i])))
                {
                    None => return Ok(()),
                    Some((n, i, x)) => format!("{n}[{i}] = {x}"),
                }
            }
        };
        Err(bad(format!(
            "diffusion.cosine_s = {:?} (with max_beta = {:?}, steps = {}) gives an unusable cosine schedule: {why}",
            self.cosine_s, self.max_beta, self.steps
        )))
    }
}

impl MotionConfig {
    fn validate(&self) -> Result<()> {
        if self.fps == 0 || self.fps > MAX_FPS {
            return Err(bad(format!("motion.fps = {} must be in 1..={MAX_FPS}", self.fps)));
        }
        if self.representation != "axis_angle_radians" {
            return Err(bad(format!(
                "motion.representation = {:?}; only \"axis_angle_radians\" is supported",
                self.representation
            )));
        }
        if self.smplx_joints.len() * 3 != self.dim {
            return Err(bad(format!(
                "motion.smplx_joints has {} joints but motion.dim = {} (3 values per joint)",
                self.smplx_joints.len(),
                self.dim
            )));
        }
        if self.joint_names.len() != self.smplx_joints.len() {
            return Err(bad(format!(
                "motion.joint_names has {} names for {} joints",
                self.joint_names.len(),
                self.smplx_joints.len()
            )));
        }
        if let Some(&j) = self.smplx_joints.iter().find(|&&j| j >= self.smplx_parents.len()) {
            return Err(bad(format!(
                "motion.smplx_joints contains {j}, outside the {} SMPL-X parents",
                self.smplx_parents.len()
            )));
        }
        if self.max_frames == 0 {
            return Err(bad("motion.max_frames must be positive"));
        }
        Ok(())
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A valid tiny config (the README's example), as JSON.
    pub(crate) fn tiny_json() -> serde_json::Value {
        let joints: Vec<usize> = [3, 6, 9, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21]
            .into_iter()
            .chain(25..55)
            .collect();
        let names: Vec<String> = joints.iter().map(|j| format!("j{j}")).collect();
        let parents: Vec<i64> = std::iter::once(-1).chain((1..55).map(|i| (i - 1) / 2)).collect();
        serde_json::json!({
            "format_version": 1, "preset": "tiny",
            "audio": {"sample_rate": 16000, "waveform_scale": 32768.0,
                "fbank": {"num_mel_bins": 80, "frame_length": 400, "frame_shift": 160, "n_fft": 512,
                          "preemphasis": 0.97, "window": "povey", "low_freq": 20.0, "high_freq": 8000.0,
                          "energy_floor": 1.1920928955078125e-07, "dither": 0.0, "snip_edges": true,
                          "remove_dc_offset": true, "use_energy": false, "use_log_fbank": true}},
            "prosody_encoder": {"input_dim": 80, "channels": [16,16,16,16,48], "kernel_sizes": [5,3,3,3,1],
                "dilations": [1,2,3,4,1], "res2net_scale": 8, "se_channels": 8, "attention_channels": 8,
                "global_context": true, "embed_dim": 16, "eps": 1e-12},
            "denoiser": {"motion_dim": 129, "latent_dim": 32, "num_heads": 2, "num_layers": 2, "ff_size": 64,
                "dropout": 0.1, "activation": "gelu", "prosody_dim": 16, "max_len": 5000, "layer_norm_eps": 1e-5},
            "diffusion": {"steps": 1000, "noise_schedule": "cosine", "cosine_s": 0.008, "max_beta": 0.999,
                "predict": "x0", "variance": "fixed_small", "guidance_scale": 2.5, "cond_drop_prob": 0.1},
            "motion": {"fps": 30, "dim": 129, "representation": "axis_angle_radians", "smplx_joints": joints,
                "joint_names": names, "smplx_parents": parents, "flat_hand_mean": false, "max_frames": 64},
            "provenance": {"data": "random", "licence": "MIT OR Apache-2.0", "date": "2026-12-13",
                "command": "test", "seed": 0, "torch_version": "2.11.0"}
        })
    }

    fn meta(cfg: &serde_json::Value, version: &str) -> HashMap<String, String> {
        HashMap::from([
            ("format".to_string(), "s2m".to_string()),
            ("format_version".to_string(), version.to_string()),
            ("config".to_string(), cfg.to_string()),
        ])
    }

    fn err_of(cfg: &serde_json::Value) -> String {
        ModelConfig::from_metadata(&meta(cfg, "1"))
            .expect_err("must fail")
            .to_string()
    }

    #[test]
    fn tiny_config_parses() {
        let cfg = ModelConfig::from_metadata(&meta(&tiny_json(), "1")).expect("valid");
        assert_eq!(cfg.denoiser.latent_dim, 32);
        assert_eq!(cfg.prosody_encoder.channels, vec![16, 16, 16, 16, 48]);
    }

    #[test]
    fn provenance_metrics_and_commit_are_optional() {
        // Files written before these keys existed (the fixtures) still load, with empty strings.
        let cfg = ModelConfig::from_metadata(&meta(&tiny_json(), "1")).expect("valid");
        assert_eq!(
            (cfg.provenance.metrics.as_str(), cfg.provenance.commit.as_str()),
            ("", "")
        );
        let mut c = tiny_json();
        c["provenance"]["metrics"] = "FGD 12.3 on held-out".into();
        c["provenance"]["commit"] = "0123abc".into();
        let cfg = ModelConfig::from_metadata(&meta(&c, "1")).expect("valid");
        assert_eq!(cfg.provenance.metrics, "FGD 12.3 on held-out");
        assert_eq!(cfg.provenance.commit, "0123abc");
    }

    #[test]
    fn attn_window_is_optional_and_round_trips() {
        // Absent (every MDM-style file): 0, full attention; serialised back without the key.
        let cfg = ModelConfig::from_metadata(&meta(&tiny_json(), "1")).expect("valid");
        assert_eq!(cfg.denoiser.attn_window, 0);
        let json = serde_json::to_value(&cfg.denoiser).expect("serialise");
        assert!(json.get("attn_window").is_none(), "{json}");
        let mut c = tiny_json();
        c["denoiser"]["attn_window"] = 8.into();
        let cfg = ModelConfig::from_metadata(&meta(&c, "1")).expect("valid");
        assert_eq!(cfg.denoiser.attn_window, 8);
        assert_eq!(
            serde_json::to_value(&cfg.denoiser).expect("serialise")["attn_window"],
            8
        );
        c["denoiser"]["attn_window"] = (-1).into();
        let e = ModelConfig::from_metadata(&meta(&c, "1"))
            .expect_err("negative")
            .to_string();
        assert!(e.contains("not a valid v1 config") && e.contains("-1"), "{e}");
        c["denoiser"]["attn_window"] = (1u64 << 32).into(); // would wrap to 0 as a u32
        let e = ModelConfig::from_metadata(&meta(&c, "1"))
            .expect_err("wide")
            .to_string();
        assert!(e.contains("denoiser.attn_window = 4294967296 exceeds max_len"), "{e}");
    }

    #[test]
    fn frame_features_are_optional_round_trip_and_must_agree() {
        // Absent (every MDM-style file): none; serialised back without either key, so old
        // files keep their bytes.
        let cfg = ModelConfig::from_metadata(&meta(&tiny_json(), "1")).expect("valid");
        assert_eq!((cfg.denoiser.frame_features.as_str(), cfg.denoiser.frame_dim), ("", 0));
        let json = serde_json::to_value(&cfg.denoiser).expect("serialise");
        assert!(
            json.get("frame_features").is_none() && json.get("frame_dim").is_none(),
            "{json}"
        );
        // "energy": 2 values; "mfa+energy": the mfa channels (48 here) + 2. Both round-trip.
        for (kind, dim) in [("energy", 2), ("mfa+energy", 50)] {
            let mut c = tiny_json();
            c["denoiser"]["frame_features"] = kind.into();
            c["denoiser"]["frame_dim"] = dim.into();
            let cfg = ModelConfig::from_metadata(&meta(&c, "1")).unwrap_or_else(|e| panic!("{kind}: {e}"));
            assert_eq!(
                (cfg.denoiser.frame_features.as_str(), cfg.denoiser.frame_dim),
                (kind, dim)
            );
            let json = serde_json::to_value(&cfg.denoiser).expect("serialise");
            assert_eq!(
                (json["frame_features"].as_str(), json["frame_dim"].as_u64()),
                (Some(kind), Some(dim as u64))
            );
            let back: DenoiserConfig = serde_json::from_value(json).expect("parse back");
            assert_eq!(back, cfg.denoiser);
        }
        // Contradictions are config errors naming both fields.
        for (kind, dim) in [
            ("energy", 0),
            ("energy", 50),
            ("mfa+energy", 2),
            ("mfa+energy", 48),
            ("", 2),
        ] {
            let mut c = tiny_json();
            c["denoiser"]["frame_features"] = kind.into();
            c["denoiser"]["frame_dim"] = dim.into();
            let e = ModelConfig::from_metadata(&meta(&c, "1")).expect_err("contradiction");
            assert!(matches!(e, Error::Config(_)), "{e}");
            let e = e.to_string();
            assert!(
                e.contains(&format!("denoiser.frame_dim = {dim}")) && e.contains("denoiser.frame_features"),
                "{kind:?}/{dim}: {e}"
            );
        }
        let mut c = tiny_json();
        c["denoiser"]["frame_features"] = "pitch".into();
        c["denoiser"]["frame_dim"] = 2.into();
        let e = err_of(&c);
        assert!(e.contains("denoiser.frame_features = \"pitch\""), "{e}");
        // The features are defined at 30 fps.
        let mut c = tiny_json();
        c["denoiser"]["frame_features"] = "energy".into();
        c["denoiser"]["frame_dim"] = 2.into();
        c["motion"]["fps"] = 25.into();
        let e = err_of(&c);
        assert!(e.contains("motion.fps = 25") && e.contains("30 fps"), "{e}");
    }

    #[test]
    fn unknown_version_names_found_and_supported() {
        let e = ModelConfig::from_metadata(&meta(&tiny_json(), "7"))
            .expect_err("v7")
            .to_string();
        assert!(e.contains("\"7\"") && e.contains("reads: 1"), "{e}");
        let mut m = meta(&tiny_json(), "1");
        m.insert("format".into(), "gguf".into());
        assert!(
            ModelConfig::from_metadata(&m)
                .expect_err("format")
                .to_string()
                .contains("gguf")
        );
    }

    #[test]
    fn invalid_configs_are_rejected_with_the_field_named() {
        let mut c = tiny_json();
        c["denoiser"]["num_heads"] = 3.into();
        assert!(err_of(&c).contains("num_heads = 3"));
        let mut c = tiny_json();
        c["audio"]["fbank"]["num_mel_bins"] = 64.into();
        assert!(err_of(&c).contains("num_mel_bins = 64"));
        let mut c = tiny_json();
        c["prosody_encoder"]["embed_dim"] = 8.into();
        assert!(err_of(&c).contains("embed_dim = 8"));
        let mut c = tiny_json();
        c["motion"]["max_frames"] = 5000.into();
        assert!(err_of(&c).contains("max_frames = 5000"));
        let mut c = tiny_json();
        c["denoiser"]["activation"] = "relu".into();
        assert!(err_of(&c).contains("relu"));
        let mut c = tiny_json();
        c["prosody_encoder"]["channels"] = serde_json::json!([16, 16, 16, 16, 40]);
        assert!(err_of(&c).contains("mfa"));
        let mut c = tiny_json();
        c["denoiser"].as_object_mut().map(|o| o.remove("latent_dim"));
        assert!(err_of(&c).contains("latent_dim"));
        // An absurd pe table (max_len × latent_dim floats, built at load) is refused up front.
        let mut c = tiny_json();
        c["denoiser"]["max_len"] = 1_000_000_000_000u64.into();
        assert!(err_of(&c).contains("max_len = 1000000000000 exceeds"), "{}", err_of(&c));
    }

    #[test]
    fn overflowing_sizes_are_config_errors() {
        // `max_frames + 1` used to overflow (a panic in debug, a wrap to 0 that passed in release).
        let mut c = tiny_json();
        c["motion"]["max_frames"] = u64::MAX.into();
        let e = ModelConfig::from_metadata(&meta(&c, "1")).expect_err("must fail");
        assert!(matches!(e, Error::Config(_)), "{e}");
        assert!(e.to_string().contains(&format!("max_frames = {}", u64::MAX)), "{e}");
        // SE-Res2Net widths whose sum overflows usize (each divisible by res2net_scale).
        let mut c = tiny_json();
        let big = 1u64 << 63;
        c["prosody_encoder"]["channels"] = serde_json::json!([16, big, big, 16, 48]);
        let e = ModelConfig::from_metadata(&meta(&c, "1")).expect_err("must fail");
        assert!(matches!(e, Error::Config(_)), "{e}");
        assert!(e.to_string().contains("more than usize::MAX"), "{e}");
        // A dilation of 2^63 overflowed the padding d·(k-1)/2 (a panic at load in debug builds);
        // an fps of u32::MAX surfaced as a complaint about the CLI's --overlap.
        let mut c = tiny_json();
        c["prosody_encoder"]["dilations"][1] = (1u64 << 63).into();
        assert!(
            err_of(&c).contains("dilations[1] = 9223372036854775808"),
            "{}",
            err_of(&c)
        );
        let mut c = tiny_json();
        c["motion"]["fps"] = u32::MAX.into();
        assert!(err_of(&c).contains("motion.fps = 4294967295"), "{}", err_of(&c));
    }

    #[test]
    fn sampling_constants_that_cannot_work_are_refused_naming_the_field() {
        for g in [3.0e38, -2000.0, f64::from(MAX_GUIDANCE_SCALE) * 1.5] {
            let mut c = tiny_json();
            c["diffusion"]["guidance_scale"] = g.into();
            let e = err_of(&c);
            assert!(
                e.contains("diffusion.guidance_scale") && e.contains("at most 1000"),
                "{g}: {e}"
            );
        }
        let mut c = tiny_json();
        c["diffusion"]["guidance_scale"] = (-3.0).into();
        ModelConfig::from_metadata(&meta(&c, "1")).expect("a negative scale of sane size is allowed");
        // cosine_s = 1e300: ᾱ(t) is flat, β₀ = 0; the sampler used to find that at generate time.
        for s in [1.0e300, 1.0e20] {
            let mut c = tiny_json();
            c["diffusion"]["cosine_s"] = s.into();
            let e = err_of(&c);
            assert!(
                e.contains("diffusion.cosine_s") && e.contains("unusable cosine schedule"),
                "{s}: {e}"
            );
        }
        for s in [0.0, 0.008, 0.5, 10.0] {
            let mut c = tiny_json();
            c["diffusion"]["cosine_s"] = s.into();
            ModelConfig::from_metadata(&meta(&c, "1")).unwrap_or_else(|e| panic!("cosine_s {s}: {e}"));
        }
    }

    #[test]
    fn motion_stats_must_be_finite_and_bounded() {
        let ok = vec![0.5f32; 129];
        check_motion_stats("m.safetensors", &ok, &ok).expect("valid");
        check_motion_stats("m.safetensors", &ok, &vec![0.0; 129]).expect("a constant dimension has std 0");
        for (mean, std, want) in [
            (3.0e38, 0.5, "`motion_mean` has 3e38 at index 7"),
            (0.5, 3.0e38, "`motion_std` has 3e38 at index 7"),
            (f32::NAN, 0.5, "`motion_mean` has NaN"),
            (0.5, -1.0, "`motion_std` has -1"),
            (0.5, f32::INFINITY, "`motion_std` has inf"),
        ] {
            let (mut m, mut s) = (ok.clone(), ok.clone());
            m[7] = mean;
            s[7] = std;
            let e = check_motion_stats("m.safetensors", &m, &s).expect_err("must fail");
            assert!(matches!(e, Error::Weights(_)), "{e}");
            let e = e.to_string();
            assert!(e.contains("m.safetensors") && e.contains(want), "{e}");
        }
    }

    #[test]
    fn unknown_keys_are_refused_at_every_level() {
        let set = |path: &[&str], key: &str| {
            let mut c = tiny_json();
            let mut v = &mut c;
            for p in path {
                v = &mut v[*p];
            }
            v.as_object_mut().expect("object").insert(key.into(), true.into());
            c
        };
        for (path, key) in [
            (&[][..], "extra_top_level"),
            (&["audio"][..], "resample"),
            (&["audio", "fbank"][..], "htk_compat"),
            (&["prosody_encoder"][..], "lin_neurons"),
            (&["denoiser"][..], "norm_first"),
            (&["diffusion"][..], "rescale_timesteps"),
            (&["motion"][..], "fps_out"),
            (&["provenance"][..], "author"),
        ] {
            let e = err_of(&set(path, key));
            assert!(e.contains(&format!("unknown field `{key}`")), "{path:?}.{key}: {e}");
        }
    }
}
