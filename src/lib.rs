//! # s2m — speech in, upper-body and hand motion out
//!
//! The facade over `s2m-core` (CPU reference path) and `s2m-gpu` (wgpu path).
pub use s2m_core as core;
pub use s2m_gpu as gpu;
