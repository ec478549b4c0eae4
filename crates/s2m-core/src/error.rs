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
    /// A failure of a compute backend that implements [`crate::diffusion::Sampler`].
    #[error("backend: {0}")]
    Backend(String),
    /// The caller's progress observer asked to stop.
    #[error("cancelled {0}")]
    Cancelled(String),
}

/// `Result` with [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;
