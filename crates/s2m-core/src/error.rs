//! The one error type of `s2m-core`.

use std::path::PathBuf;

/// Everything that can go wrong in the CPU path. Messages are one line and
/// name the file or tensor involved, so the CLI can print them as they are.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// An operating-system I/O failure on a named file.
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// An audio file we cannot read (not a supported format, truncated, corrupt, unsupported
    /// encoding, a lying header).
    #[error("{path}: {msg}")]
    Audio { path: PathBuf, msg: String },
    /// Audio that decodes but cannot be used (empty, shorter than one fbank frame, too long).
    #[error("{0}")]
    AudioContent(String),
    /// A weights file that cannot be parsed as safetensors, or whose tensors are
    /// missing, mis-shaped, of an unsupported dtype or unused.
    #[error("weights: {0}")]
    Weights(String),
    /// Metadata that is missing, of an unknown format version, or contradicts the tensors.
    #[error("config: {0}")]
    Config(String),
    /// An argument out of range (steps, guidance, eta, frames, noise shape, ...).
    #[error("invalid argument: {0}")]
    InvalidArgument(String),
    /// A NaN or infinity where finite numbers are required.
    #[error("non-finite value: {0}")]
    NonFinite(String),
    /// A broken internal invariant (a shape or buffer that cannot be what it is): a bug in s2m,
    /// never caused by input. Please report it with the message.
    #[error("internal error (a bug in s2m): {0}")]
    Internal(String),
    /// A compute backend behind the [`crate::diffusion::Sampler`] seam failed (for the GPU:
    /// device lost, out of memory, a validation error). `source` is the backend's own error,
    /// typed: downcast it (e.g. to `s2m_gpu::Error`), or print the chain (`{:#}` in anyhow)
    /// for its message, which this variant's own text does not repeat.
    #[error("{backend} sampler failed")]
    Sampler {
        /// Which backend: `"gpu"`, ...
        backend: &'static str,
        #[source]
        source: Box<dyn std::error::Error + Send + Sync + 'static>,
    },
    /// The caller's progress observer asked to stop.
    #[error("cancelled {0}")]
    Cancelled(String),
}

/// `Result` with [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;
