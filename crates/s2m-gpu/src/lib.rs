//! # s2m-gpu — the denoiser and guided sampling loop on wgpu compute
//!
//! The GPU implementation of [`s2m_core::diffusion::Sampler`]: the MDM denoiser's forward
//! and the CFG + DDPM/DDIM step as WGSL kernels (`shaders/*.wgsl`), the weights resident on
//! the device, one `queue.submit` per diffusion step and one readback at the end.
//!
//! - [`context`]: adapter choice ([`AdapterPolicy`], `WGPU_BACKEND` / `WGPU_ADAPTER_NAME`),
//!   device, error scopes, the one readback helper, traffic counters.
//! - [`shaders`]: the WGSL registry; [`kernels`]: pipelines (built once), parameter structs.
//! - [`weights`]: [`weights::GpuMdm`], the resident weights; [`forward`]: activations and the
//!   recorded launch list ([`GpuDenoiser`]); [`sampler`]: [`GpuSampler`] and its [`SampleStats`].
//!
//! Conventions: row-major f32 everywhere; activations `[rows, features]`; the only layout that
//! differs from PyTorch is a Linear weight, stored transposed `[in, out4]` (rows zero-padded to
//! a multiple of 4 for vec4 loads) on the device (see [`weights::relayout_linear`]). The prosody encoder (ECAPA-TDNN) stays on the CPU: it runs
//! once per clip.

#![cfg_attr(not(test), deny(clippy::unwrap_used, clippy::expect_used, clippy::panic))]

pub mod context;
pub mod error;
pub mod forward;
pub mod kernels;
#[cfg(feature = "testing")]
pub mod ops;
pub mod sampler;
pub mod shaders;
pub mod weights;

pub use context::{AdapterPolicy, Counters, GpuContext, is_software, select_adapter};
pub use error::{Error, Result};
pub use forward::{GpuDenoiser, Shape};
pub use sampler::{GpuSampler, SampleStats};

/// The GPU API of the public signatures, re-exported so users share its version.
pub use wgpu;
