//! # s2m-gpu — the denoiser and guided sampling loop on wgpu compute
