//! # s2m — speech in, upper-body and hand motion out
//!
//! The front door for applications: load a model file once, pick a device, generate — or
//! stream audio in and motion out on a worker thread while a game loop reads the frames.
//!
//! ```no_run
//! use s2m::{AudioInput, Device, GenerateOptions, Generator, Model};
//! # fn main() -> s2m::Result<()> {
//! let model = Model::load("model.safetensors")?;
//! let mut generator = Generator::new(model, Device::Auto)?;
//! let motion = generator.generate(&AudioInput::Path("speech.wav".as_ref()), &GenerateOptions::default())?;
//! assert_eq!(motion.data.dim().2, 129); // [samples, frames, 129] axis-angle at motion.fps
//! # Ok(()) }
//! ```
//!
//! In a game: [`Generator::stream`] gives an owned, `Send` [`Stream`] for a worker thread;
//! [`MotionChunk::local_quaternions`] turns its motion into per-joint local rotations of a
//! [`Skeleton`] (names and parents in its `names` and `parents`); [`Generator::from_wgpu`]
//! samples on the engine's own wgpu device. README.md "As a library" shows all three (compiled
//! as a doc test).
//!
//! The demo model (non-commercial licence) is compiled in only with the non-default
//! `bundled-model` feature: [`bundled_model`] loads it, no file needed; without the feature it
//! is [`Error::NoBundledModel`] and the model is not in the binary.
//!
//! `s2m-core` is the CPU reference path (re-exported as [`core`]), `s2m-gpu` the wgpu path
//! ([`gpu`]). The prosody encoder always runs on the CPU (once per window); the device choice
//! decides where the guided diffusion loop runs.

#![cfg_attr(not(test), deny(clippy::unwrap_used, clippy::expect_used, clippy::panic))]

use std::sync::{Arc, Mutex, PoisonError};

pub use s2m_core as core;
/// The array crate of [`Motion::data`](s2m_core::pipeline::Motion) and the other public
/// signatures, re-exported so applications use the same version.
pub use s2m_core::ndarray;
pub use s2m_gpu as gpu;
/// The GPU API of [`gpu`]'s public signatures, re-exported for the same reason.
pub use s2m_gpu::wgpu;

mod live;

pub use live::LiveStream;
pub use s2m_core::audio::Downmix;
pub use s2m_core::diffusion::SamplerKind;
pub use s2m_core::export::{Format, Skeleton};
pub use s2m_core::live::LiveOptions;
pub use s2m_core::pipeline::{AudioInput, GenerateOptions, Model, Motion};
pub use s2m_core::windowed::{MotionChunk, Progress, ProgressObserver, WindowOptions, local_quaternions};

use s2m_core::diffusion::cpu::{CpuBuffers, CpuSampler};
use s2m_core::diffusion::{SampleRequest, Sampler};

/// README.md's Rust snippets ("As a library"), compiled by `cargo test --doc`.
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
pub struct ReadmeDoctests;

/// The facade's error: a core (CPU path) or a GPU error.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    #[error(transparent)]
    Core(#[from] s2m_core::Error),
    #[error(transparent)]
    Gpu(#[from] s2m_gpu::Error),
    /// [`bundled_model`] in a build without the `bundled-model` feature.
    #[error("no bundled model: this build of s2m was compiled without the `bundled-model` feature; load a model file")]
    NoBundledModel,
}

/// `Result` with [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// What the bundled model is called: its [`Model::path`] and the file name in error messages.
pub const BUNDLED_MODEL_NAME: &str = "<bundled s2m-demo>";

/// The model file compiled in by the `bundled-model` feature.
#[cfg(feature = "bundled-model")]
static BUNDLED_MODEL_BYTES: &[u8] = include_bytes!("../assets/models/s2m-demo.safetensors");

/// Whether this build has a bundled model (the non-default `bundled-model` feature).
pub const HAS_BUNDLED_MODEL: bool = cfg!(feature = "bundled-model");

/// Load the demo model compiled into this build (`assets/models/s2m-demo.safetensors`), as
/// strictly as [`Model::load`]; its [`Model::path`] is [`BUNDLED_MODEL_NAME`]. Each call parses
/// a fresh copy. Without the `bundled-model` feature this is [`Error::NoBundledModel`].
pub fn bundled_model() -> Result<Model> {
    #[cfg(feature = "bundled-model")]
    {
        Ok(Model::from_bytes(BUNDLED_MODEL_BYTES.to_vec(), BUNDLED_MODEL_NAME)?)
    }
    #[cfg(not(feature = "bundled-model"))]
    {
        Err(Error::NoBundledModel)
    }
}

/// Where the diffusion loop runs.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
#[non_exhaustive]
pub enum Device {
    /// The CPU path (`s2m_core`: the gemm-crate denoiser, tested against its ndarray reference).
    Cpu,
    /// wgpu, on any adapter — a software one (lavapipe) included, for parity checks.
    Gpu,
    /// A hardware GPU when one exists, else the CPU. A software adapter is never chosen here:
    /// it runs the denoiser ~75× slower than the CPU path.
    #[default]
    Auto,
}

/// The CPU sampler's buffers, kept between calls (the sampler itself borrows the model, which
/// the generator shares with its streams, so it is made per call around these).
struct CpuBackend {
    model: Arc<Model>,
    buffers: CpuBuffers,
    /// Calls that grew the buffers (two calls of one shape: 1; see `cpu_workspace_stats`).
    grew: usize,
}

impl Sampler for CpuBackend {
    fn sample(&mut self, req: &SampleRequest<'_>) -> s2m_core::Result<s2m_core::ndarray::Array3<f32>> {
        let mut sampler = CpuSampler::with_buffers(&self.model.denoiser, std::mem::take(&mut self.buffers));
        let before = sampler.buffers().bytes();
        let out = sampler.sample(req);
        if sampler.buffers().bytes() > before {
            self.grew += 1;
        }
        self.buffers = sampler.into_buffers();
        out
    }
}

// Boxed: the variants differ in size (the enum lives behind the shared sampler's `Arc` anyway).
enum Backend {
    Cpu(Box<CpuBackend>),
    Gpu(Box<s2m_gpu::GpuSampler>),
}

impl Backend {
    fn cpu(model: &Arc<Model>) -> Self {
        Backend::Cpu(Box::new(CpuBackend {
            model: Arc::clone(model),
            buffers: CpuBuffers::new(),
            grew: 0,
        }))
    }
}

/// A generator's sampler (the CPU buffers, or the GPU weights and workspace), shared by the
/// [`Generator`] and its [`Stream`]s ([`Generator::sampler`]): a cheap handle, `Send + Sync`,
/// implementing [`s2m_core::diffusion::Sampler`], so s2m-core's own streamers
/// ([`s2m_core::windowed::Streamer`] and the like, given [`Generator::shared_model`]) can run on
/// the generator's device. Each sampling call (one window) takes a lock: calls from several
/// threads run one after another on the one device.
#[derive(Clone)]
pub struct SharedSampler(Arc<Mutex<Backend>>);

impl std::fmt::Debug for SharedSampler {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("SharedSampler")
    }
}

impl SharedSampler {
    fn lock(&self) -> std::sync::MutexGuard<'_, Backend> {
        // A call that panicked leaves only per-call scratch values behind (nothing in the
        // buffers carries over from one call to the next), so the sampler is still good.
        self.0.lock().unwrap_or_else(PoisonError::into_inner)
    }
}

impl Sampler for SharedSampler {
    fn sample(&mut self, req: &SampleRequest<'_>) -> s2m_core::Result<s2m_core::ndarray::Array3<f32>> {
        match &mut *self.lock() {
            Backend::Cpu(c) => c.sample(req),
            Backend::Gpu(g) => g.sample(req),
        }
    }
}

/// A model bound to a device, ready to generate many times (GPU weights stay resident, CPU
/// buffers are reused). `Send` and `Sync`; its [`Stream`]s share its model and device.
pub struct Generator {
    model: Arc<Model>,
    sampler: SharedSampler,
    description: String,
    /// The GPU context the sampler runs on, `None` on the CPU.
    gpu: Option<Arc<s2m_gpu::GpuContext>>,
    /// Built with `Device::Auto`: a GPU failure while sampling falls back to the CPU.
    auto: bool,
}

impl std::fmt::Debug for Generator {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Generator")
            .field("model", &self.model.path)
            .field("backend", &self.description)
            .finish()
    }
}

const CPU_DESCRIPTION: &str = "CPU (s2m-core, gemm kernels)";

impl Generator {
    /// Bind `model` (a [`Model`], or an `Arc<Model>` shared with other generators) to `device`.
    /// `Device::Auto` logs which device it chose and why.
    pub fn new(model: impl Into<Arc<Model>>, device: Device) -> Result<Self> {
        use s2m_gpu::{AdapterPolicy, GpuContext};
        let model = model.into();
        let generator = match device {
            Device::Cpu => Self::on_cpu(model, false),
            Device::Gpu => Self::on_gpu(model, GpuContext::new(AdapterPolicy::AllowSoftware)?)?,
            Device::Auto => match GpuContext::new(AdapterPolicy::HardwareOnly) {
                Err(e) => {
                    log::info!("device auto: no hardware GPU, sampling on the CPU ({e})");
                    Self::on_cpu(model, true)
                }
                // An adapter exists; if the device cannot take the model (out of memory, lost,
                // a limit too small), say so and use the CPU.
                Ok(ctx) => match Self::on_gpu(Arc::clone(&model), ctx) {
                    Ok(g) => Self { auto: true, ..g },
                    Err(e) => {
                        log::warn!("device auto: the GPU failed ({e}); sampling on the CPU instead");
                        Self::on_cpu(model, true)
                    }
                },
            },
        };
        Ok(generator)
    }

    /// Bind `model` to a wgpu device the application already has (a game engine's), so s2m
    /// opens no second one: `device` and `queue` are clones of the engine's handles, and
    /// `adapter_info` is its `adapter.get_info()` (it picks the matmul tile and names the
    /// device in messages). The device must come from the same wgpu as [`wgpu`] (`=30.0.2`;
    /// README.md "As a library"); s2m needs no optional feature, and a request that exceeds
    /// the device's limits (long windows, many samples) is `Error::Unsupported` before any
    /// work, so request the adapter's limits (`adapter.limits()`) when creating the device.
    ///
    /// The weights are uploaded once (a few MB for the demo model); each sampling call records
    /// its own command buffers and submits them on `queue`, waiting for its results on the
    /// calling thread. s2m catches its own errors with error scopes, and installs its own
    /// uncaptured-error handler on the device (wgpu keeps one per device, so this replaces the
    /// application's): an error the application causes outside its own error scopes is then
    /// logged by s2m and fails s2m's next GPU call. A failure while sampling is an error (no
    /// fallback to the CPU, unlike `Device::Auto`).
    pub fn from_wgpu(
        model: impl Into<Arc<Model>>,
        device: wgpu::Device,
        queue: wgpu::Queue,
        adapter_info: wgpu::AdapterInfo,
    ) -> Result<Self> {
        let ctx = s2m_gpu::GpuContext::from_device(device, queue, adapter_info)?;
        Self::on_gpu(model.into(), ctx)
    }

    fn on_cpu(model: Arc<Model>, auto: bool) -> Self {
        Self {
            sampler: SharedSampler(Arc::new(Mutex::new(Backend::cpu(&model)))),
            model,
            description: CPU_DESCRIPTION.to_string(),
            gpu: None,
            auto,
        }
    }

    /// The GPU sampler on `ctx` (weights uploaded).
    fn on_gpu(model: Arc<Model>, ctx: s2m_gpu::GpuContext) -> Result<Self> {
        let ctx = Arc::new(ctx);
        let sampler = s2m_gpu::GpuSampler::new(Arc::clone(&ctx), &model.denoiser)?;
        let info = ctx.adapter_info();
        Ok(Self {
            sampler: SharedSampler(Arc::new(Mutex::new(Backend::Gpu(Box::new(sampler))))),
            model,
            description: format!("GPU {} ({:?})", info.name, info.backend),
            gpu: Some(ctx),
            auto: false,
        })
    }

    /// The model this generator runs.
    pub fn model(&self) -> &Model {
        &self.model
    }

    /// Which device runs the sampler, in words.
    pub fn backend_description(&self) -> &str {
        &self.description
    }

    /// The GPU adapter the sampler runs on (its name, backend and device type), or `None` on
    /// the CPU path.
    pub fn adapter_info(&self) -> Option<&wgpu::AdapterInfo> {
        self.gpu.as_deref().map(s2m_gpu::GpuContext::adapter_info)
    }

    /// The GPU context the sampler runs on (its device and queue, the submits it counted), or
    /// `None` on the CPU path.
    pub fn gpu_context(&self) -> Option<&s2m_gpu::GpuContext> {
        self.gpu.as_deref()
    }

    /// The model, shared (what a [`Stream`] holds).
    pub fn shared_model(&self) -> Arc<Model> {
        Arc::clone(&self.model)
    }

    /// The device's sampler, shared with this generator and its streams ([`SharedSampler`]).
    pub fn sampler(&self) -> SharedSampler {
        self.sampler.clone()
    }

    /// The CPU sampler's buffers: the bytes they hold and how many calls grew them (two calls
    /// of one shape: 1); `None` on the GPU. For tests; not part of the stable API.
    #[doc(hidden)]
    pub fn cpu_workspace_stats(&self) -> Option<(usize, usize)> {
        match &*self.sampler.lock() {
            Backend::Cpu(c) => Some((c.buffers.bytes(), c.grew)),
            Backend::Gpu(_) => None,
        }
    }

    /// Start a streaming generation: push audio chunks at `sample_rate` (any rate, mono) as
    /// they arrive, get motion chunks back as windows complete ([`s2m_core::windowed`]).
    /// `opts.window` and `opts.observer` apply; memory stays bounded however long the stream.
    ///
    /// The stream owns what it needs: it shares this generator's model and device (an `Arc`
    /// each), is `Send + 'static`, and can run on a worker thread while this generator (or
    /// another stream) keeps generating; their sampling calls take turns on the device, one
    /// window at a time. README.md "As a library" runs one on a thread.
    ///
    /// ```no_run
    /// # fn main() -> Result<(), s2m::Error> {
    /// let mut generator = s2m::Generator::new(s2m::Model::load("model.safetensors")?, s2m::Device::Auto)?;
    /// let mut stream = generator.stream(&s2m::GenerateOptions::default(), 48_000)?;
    /// # let microphone_chunks: Vec<Vec<f32>> = vec![];
    /// for chunk in microphone_chunks {
    ///     for motion in stream.push(&chunk)? {
    ///         println!("frames {}..{}", motion.start, motion.start + motion.data.dim().1);
    ///     }
    /// }
    /// let tail = stream.finish()?;
    /// # Ok(()) }
    /// ```
    pub fn stream(&mut self, opts: &GenerateOptions, sample_rate: u32) -> Result<Stream> {
        let streamer = s2m_core::windowed::Streamer::new(Arc::clone(&self.model), opts)?;
        let resampler = s2m_core::audio::StreamingResampler::new(sample_rate, s2m_core::audio::SAMPLE_RATE)?;
        Ok(Stream {
            streamer,
            resampler,
            sampler: self.sampler.clone(),
            buf: Vec::new(),
        })
    }

    /// Audio in, motion out (see [`s2m_core::pipeline::generate`]). With `Device::Auto`, a GPU
    /// failure during sampling (device lost, out of memory) is logged as a warning and the
    /// request is run again on the CPU, which this generator (and its streams) then keep using.
    pub fn generate(&mut self, input: &AudioInput<'_>, opts: &GenerateOptions) -> Result<Motion> {
        let mut sampler = self.sampler.clone();
        match s2m_core::pipeline::generate(&self.model, input, opts, &mut sampler) {
            Err(e @ s2m_core::Error::Sampler { .. }) if self.auto && self.gpu.is_some() => {
                log::warn!(
                    "device auto: the GPU failed while sampling ({}); continuing on the CPU",
                    error_chain(&e)
                );
                *self.sampler.lock() = Backend::cpu(&self.model);
                self.gpu = None;
                self.description = "CPU (s2m-core; GPU failed)".into();
                self.generate(input, opts)
            }
            other => Ok(other?),
        }
    }
}

/// An error and its causes on one line, joined by ": ".
fn error_chain(e: &dyn std::error::Error) -> String {
    let mut out = e.to_string();
    let mut cause = e.source();
    while let Some(c) = cause {
        out.push_str(": ");
        out.push_str(&c.to_string());
        cause = c.source();
    }
    out
}

/// A streaming generation ([`Generator::stream`]): audio chunks in, motion chunks out. Owns
/// what it needs (the generator's model and device, shared), so it is `Send + 'static`: move
/// it to a worker thread and send its [`MotionChunk`]s to the game loop over a channel.
pub struct Stream {
    streamer: s2m_core::windowed::Streamer<Arc<Model>>,
    resampler: s2m_core::audio::StreamingResampler,
    sampler: SharedSampler,
    buf: Vec<f32>,
}

impl std::fmt::Debug for Stream {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Stream")
            .field("emitted_frames", &self.streamer.emitted())
            .finish()
    }
}

impl Stream {
    /// Push mono samples at the stream's rate; returns the motion chunks that became final
    /// (frames in order, `[num_samples, n, 129]` each; often none).
    pub fn push(&mut self, samples: &[f32]) -> Result<Vec<MotionChunk>> {
        self.buf.clear();
        self.resampler.push(samples, &mut self.buf);
        let mut out = Vec::new();
        let buf = std::mem::take(&mut self.buf);
        let r = self.streamer.push(&buf, &mut self.sampler, &mut |c| {
            out.push(c);
            Ok(())
        });
        self.buf = buf;
        r?;
        Ok(out)
    }

    /// The audio has ended: the remaining motion chunks.
    pub fn finish(mut self) -> Result<Vec<MotionChunk>> {
        self.buf.clear();
        self.resampler.finish(&mut self.buf);
        let mut out = Vec::new();
        let buf = std::mem::take(&mut self.buf);
        self.streamer.push(&buf, &mut self.sampler, &mut |c| {
            out.push(c);
            Ok(())
        })?;
        self.streamer.finish(&mut self.sampler, &mut |c| {
            out.push(c);
            Ok(())
        })?;
        Ok(out)
    }

    /// Motion frames handed out so far.
    pub fn emitted_frames(&self) -> usize {
        self.streamer.emitted()
    }
}
