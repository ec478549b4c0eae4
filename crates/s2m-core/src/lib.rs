//! # s2m-core — the reference CPU path
//!
//! Speech in, upper-body and hand motion out. This crate is the specification
//! path: readable ndarray code that every faster path is tested against.
//! It knows nothing of GPUs, argv or terminals.
//!
//! Conventions (see `shared/SPEC.md` and `ARCHITECTURE.md`):
//! - Row-major, frame-major arrays: motion `[frames, 129]`, fbank `[frames, 80]`.
//! - PyTorch layouts are kept: Linear weights `[out, in]`, Conv1d `[out, in, k]`.
//! - Waveforms are f32 mono in [-1, 1]; the fbank sees them scaled by 2^15.
//! - Angles are radians (axis-angle), motion runs at the model's fps (30).

#![cfg_attr(not(test), deny(clippy::unwrap_used, clippy::expect_used, clippy::panic))]

pub mod audio;
pub mod config;
pub mod diffusion;
pub mod ecapa_tdnn;
pub mod error;
pub mod export;
pub mod frame_features;
pub mod live;
// Replaying a recording into a live stream and measuring latency (examples/live.rs,
// benches/live.rs): test support like `testing`, behind the same feature.
#[cfg(any(test, feature = "testing"))]
pub mod live_feed;
pub mod mdm;
// The model file and its conditioning, then the options; `pipeline` and `windowed` re-export
// them (model <- options <- windowed <- pipeline: no module imports one above it).
mod model;
pub mod noise;
pub mod ops;
mod options;
pub mod pipeline;
// Test support (assertion helpers that panic by design, seeded random models): compiled only
// for this crate's unit tests and with the non-default `testing` feature (tests, benches and
// examples enable it through their dev-dependencies); never part of an inference build.
#[cfg(any(test, feature = "testing"))]
#[allow(clippy::panic, clippy::unwrap_used, clippy::expect_used)]
pub mod testing;
pub mod weights;
pub mod windowed;

pub use error::{Error, Result};
/// The array crate of the public signatures, re-exported so users share its version.
pub use ndarray;
