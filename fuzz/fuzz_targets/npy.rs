//! Any bytes as a float32 `.npy` input (`--noise`, `--prosody`).
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = s2m_core::export::npy::read_f32(data, "<fuzz>");
});
