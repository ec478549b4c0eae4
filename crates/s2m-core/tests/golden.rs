//! Golden tests: the CPU path against PyTorch fixtures in `tests/fixtures`, and the audio
//! decoders against the files in `crates/s2m-core/tests/fixtures/audio`, and softmax / LayerNorm
//! against closed forms (`golden/ops.rs`) — one test binary.
//!
//! `tests/golden.rs` + `tests/golden/mod.rs` would be ambiguous for `mod golden;` (E0761),
//! hence the explicit path.

#[path = "golden/mod.rs"]
mod golden;
