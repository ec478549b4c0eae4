//! # s2m — speech in, upper-body and hand motion out
//!
//! The front door for applications: load a model file once, pick a device, generate.
//!
//! ```no_run
//! use s2m::core::pipeline::{AudioInput, GenerateOptions, Model};
//! # fn main() -> Result<(), s2m::Error> {
//! let model = Model::load("model.safetensors")?;
//! let mut generator = s2m::Generator::new(model, s2m::Device::Auto)?;
//! let motion = generator.generate(&AudioInput::Path("speech.wav".as_ref()), &GenerateOptions::default())?;
//! assert_eq!(motion.data.dim().2, 129); // [samples, frames, 129] axis-angle at motion.fps
//! # Ok(()) }
//! ```
//!
//! With the default `bundled-model` feature a small demo model is compiled in:
//! [`bundled_model`] loads it, no file needed.
//!
//! `s2m-core` is the CPU reference path (re-exported as [`core`]), `s2m-gpu` the wgpu path
//! ([`gpu`]). The prosody encoder always runs on the CPU (once per clip); the device choice
//! decides where the guided diffusion loop runs.

#![cfg_attr(not(test), deny(clippy::unwrap_used, clippy::expect_used, clippy::panic))]

pub use s2m_core as core;
/// The array crate of [`Motion::data`](s2m_core::pipeline::Motion) and the other public
/// signatures, re-exported so applications use the same version.
pub use s2m_core::ndarray;
pub use s2m_gpu as gpu;
/// The GPU API of [`gpu`]'s public signatures, re-exported for the same reason.
pub use s2m_gpu::wgpu;

use s2m_core::diffusion::Sampler;
use s2m_core::diffusion::cpu::CpuSampler;
use s2m_core::pipeline::{AudioInput, GenerateOptions, Model, Motion};
use s2m_core::windowed::MotionChunk;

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

/// Whether this build has a bundled model (the `bundled-model` feature, on by default).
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

enum Backend {
    Cpu,
    Gpu(Box<s2m_gpu::GpuSampler>),
}

/// A model bound to a device, ready to generate many times (GPU weights stay resident).
pub struct Generator {
    model: Model,
    backend: Backend,
    description: String,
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

impl Generator {
    /// Bind `model` to `device`. `Device::Auto` logs which device it chose and why.
    pub fn new(model: Model, device: Device) -> Result<Self> {
        use s2m_gpu::{AdapterPolicy, GpuContext};
        // The GPU sampler on `ctx`, with its description (weights uploaded).
        let gpu = |ctx: GpuContext, model: &Model| -> Result<(Box<s2m_gpu::GpuSampler>, String)> {
            let description = format!("GPU {} ({:?})", ctx.adapter_info().name, ctx.adapter_info().backend);
            let sampler = s2m_gpu::GpuSampler::new(std::sync::Arc::new(ctx), &model.denoiser)?;
            Ok((Box::new(sampler), description))
        };
        let cpu_description = "CPU (s2m-core, gemm kernels)".to_string();
        let (backend, description) = match device {
            Device::Cpu => (Backend::Cpu, cpu_description),
            Device::Gpu => {
                let (s, d) = gpu(GpuContext::new(AdapterPolicy::AllowSoftware)?, &model)?;
                (Backend::Gpu(s), d)
            }
            Device::Auto => match GpuContext::new(AdapterPolicy::HardwareOnly) {
                Err(e) => {
                    log::info!("device auto: no hardware GPU, sampling on the CPU ({e})");
                    (Backend::Cpu, cpu_description)
                }
                // An adapter exists; if the device cannot take the model (out of memory, lost,
                // a limit too small), say so and use the CPU.
                Ok(ctx) => match gpu(ctx, &model) {
                    Ok((s, d)) => (Backend::Gpu(s), d),
                    Err(e) => {
                        log::warn!("device auto: the GPU failed ({e}); sampling on the CPU instead");
                        (Backend::Cpu, cpu_description)
                    }
                },
            },
        };
        Ok(Self {
            model,
            backend,
            description,
            auto: device == Device::Auto,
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
        match &self.backend {
            Backend::Cpu => None,
            Backend::Gpu(g) => Some(g.denoiser().context().adapter_info()),
        }
    }

    /// Start a streaming generation: push audio chunks at `sample_rate` (any rate, mono) as
    /// they arrive, get motion chunks back as windows complete ([`s2m_core::windowed`]).
    /// `opts.window` and `opts.observer` apply; memory stays bounded however long the stream.
    ///
    /// ```no_run
    /// # fn main() -> Result<(), s2m::Error> {
    /// let mut generator = s2m::Generator::new(s2m::bundled_model()?, s2m::Device::Auto)?;
    /// let opts = s2m::core::pipeline::GenerateOptions::default();
    /// let mut stream = generator.stream(&opts, 48_000)?;
    /// # let microphone_chunks: Vec<Vec<f32>> = vec![];
    /// for chunk in microphone_chunks {
    ///     for motion in stream.push(&chunk)? {
    ///         println!("frames {}..{}", motion.start, motion.start + motion.data.dim().1);
    ///     }
    /// }
    /// let tail = stream.finish()?;
    /// # Ok(()) }
    /// ```
    pub fn stream(&mut self, opts: &GenerateOptions, sample_rate: u32) -> Result<Stream<'_>> {
        let Generator { model, backend, .. } = self;
        let streamer = s2m_core::windowed::Streamer::new(model, opts)?;
        let resampler = s2m_core::audio::StreamingResampler::new(sample_rate, s2m_core::audio::SAMPLE_RATE)?;
        let sampler = match backend {
            Backend::Cpu => StreamSampler::Cpu(Box::new(CpuSampler::new(&model.denoiser))),
            Backend::Gpu(g) => StreamSampler::Gpu(g.as_mut()),
        };
        Ok(Stream {
            streamer,
            resampler,
            sampler,
            buf: Vec::new(),
        })
    }

    /// Audio in, motion out (see [`s2m_core::pipeline::generate`]). With `Device::Auto`, a GPU
    /// failure during sampling (device lost, out of memory) is logged as a warning and the
    /// request is run again on the CPU, which this generator then keeps using.
    pub fn generate(&mut self, input: &AudioInput<'_>, opts: &GenerateOptions) -> Result<Motion> {
        let result = match &mut self.backend {
            Backend::Cpu => {
                let mut sampler = CpuSampler::new(&self.model.denoiser);
                return Ok(s2m_core::pipeline::generate(&self.model, input, opts, &mut sampler)?);
            }
            Backend::Gpu(sampler) => {
                let sampler: &mut dyn Sampler = sampler.as_mut();
                s2m_core::pipeline::generate(&self.model, input, opts, sampler)
            }
        };
        match result {
            Err(e @ s2m_core::Error::Sampler { .. }) if self.auto => {
                log::warn!(
                    "device auto: the GPU failed while sampling ({}); continuing on the CPU",
                    error_chain(&e)
                );
                self.backend = Backend::Cpu;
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

enum StreamSampler<'g> {
    Cpu(Box<CpuSampler<'g>>), // boxed: the CPU workspace is large beside a reference
    Gpu(&'g mut s2m_gpu::GpuSampler),
}

impl StreamSampler<'_> {
    fn get(&mut self) -> &mut dyn Sampler {
        match self {
            StreamSampler::Cpu(c) => c.as_mut(),
            StreamSampler::Gpu(g) => *g,
        }
    }
}

/// A streaming generation ([`Generator::stream`]): audio chunks in, motion chunks out.
pub struct Stream<'g> {
    streamer: s2m_core::windowed::Streamer<'g>,
    resampler: s2m_core::audio::StreamingResampler,
    sampler: StreamSampler<'g>,
    buf: Vec<f32>,
}

impl std::fmt::Debug for Stream<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Stream")
            .field("emitted_frames", &self.streamer.emitted())
            .finish()
    }
}

impl Stream<'_> {
    /// Push mono samples at the stream's rate; returns the motion chunks that became final
    /// (frames in order, `[num_samples, n, 129]` each; often none).
    pub fn push(&mut self, samples: &[f32]) -> Result<Vec<MotionChunk>> {
        self.buf.clear();
        self.resampler.push(samples, &mut self.buf);
        let mut out = Vec::new();
        let buf = std::mem::take(&mut self.buf);
        let r = self.streamer.push(&buf, self.sampler.get(), &mut |c| {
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
        let sampler = self.sampler.get();
        self.streamer.push(&buf, sampler, &mut |c| {
            out.push(c);
            Ok(())
        })?;
        self.streamer.finish(sampler, &mut |c| {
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
