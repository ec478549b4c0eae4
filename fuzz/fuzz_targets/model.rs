//! Any bytes as a model file: safetensors header, metadata config, tensors, strict loading.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = s2m_core::pipeline::Model::from_bytes(data.to_vec(), "<fuzz>");
});
