//! The one error type of `s2m-gpu`.

/// Everything that can go wrong on the GPU path. Messages are one line and name the kernel,
/// buffer or adapter involved.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A failure of the CPU-side code this crate builds on (weights, config, arguments, noise).
    #[error(transparent)]
    Core(#[from] s2m_core::Error),
    /// No adapter satisfies the request (none at all, none matching `WGPU_ADAPTER_NAME`, or
    /// only software adapters under [`crate::AdapterPolicy::HardwareOnly`]).
    #[error("no GPU adapter: {0}")]
    NoAdapter(String),
    /// The adapter refused to create a device.
    #[error("requesting a device on adapter {adapter:?}: {message}")]
    RequestDevice { adapter: String, message: String },
    /// A wgpu validation error captured by an error scope (a bug in this crate, or a shape
    /// that exceeds the device's limits).
    #[error("wgpu validation error in {context}: {message}")]
    Validation { context: String, message: String },
    /// The device ran out of memory.
    #[error("GPU out of memory in {context}")]
    OutOfMemory { context: String },
    /// An internal error of wgpu or the driver.
    #[error("wgpu internal error in {context}: {message}")]
    Internal { context: String, message: String },
    /// Mapping a buffer for readback, or waiting for the device, failed.
    #[error("reading back {label}: {message}")]
    Readback { label: String, message: String },
    /// A shape or size the kernels cannot handle on this device (e.g. head_dim > 256, a buffer
    /// larger than `max_storage_buffer_binding_size`).
    #[error("unsupported on this device: {0}")]
    Unsupported(String),
    /// An argument out of range or of the wrong length.
    #[error("invalid argument: {0}")]
    InvalidArgument(String),
}

/// `Result` with [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

impl From<Error> for s2m_core::Error {
    /// The [`s2m_core::diffusion::Sampler`] seam speaks the core error: a wrapped core error is
    /// unwrapped, an invalid argument stays one, everything else becomes
    /// [`s2m_core::Error::Sampler`] with backend `"gpu"` and this error, typed, as its source
    /// (`source.downcast_ref::<s2m_gpu::Error>()` gets it back).
    fn from(e: Error) -> Self {
        match e {
            Error::Core(c) => c,
            Error::InvalidArgument(m) => s2m_core::Error::InvalidArgument(m),
            other => s2m_core::Error::Sampler {
                backend: "gpu",
                source: Box::new(other),
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::error::Error as _;

    #[test]
    fn the_sampler_seam_keeps_the_gpu_error_typed() {
        let e: s2m_core::Error = Error::OutOfMemory {
            context: "forward".into(),
        }
        .into();
        let s2m_core::Error::Sampler { backend, source } = &e else {
            panic!("{e:?}")
        };
        assert_eq!(*backend, "gpu");
        assert!(
            matches!(source.downcast_ref::<Error>(), Some(Error::OutOfMemory { context }) if context == "forward"),
            "{source:?}"
        );
        // The cause is the chain's next link, not repeated in the message.
        assert_eq!(e.to_string(), "gpu sampler failed");
        assert_eq!(
            e.source().map(|c| c.to_string()).as_deref(),
            Some("GPU out of memory in forward")
        );
        // Core errors and invalid arguments cross the seam as themselves.
        let e: s2m_core::Error = Error::Core(s2m_core::Error::NonFinite("x".into())).into();
        assert!(matches!(e, s2m_core::Error::NonFinite(_)), "{e:?}");
        let e: s2m_core::Error = Error::InvalidArgument("y".into()).into();
        assert!(matches!(e, s2m_core::Error::InvalidArgument(_)), "{e:?}");
    }
}
