//! The strict loader on the tiny model fixture and on broken copies of it (written into a
//! tempdir with the `safetensors` crate): every failure is an error naming the key / file /
//! field, never a panic, and the strict `finish()` catches extra tensors.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use ndarray::Array3;
use s2m_core::config::ModelConfig;
use s2m_core::ecapa_tdnn::EcapaTdnn;
use s2m_core::mdm::Mdm;
use s2m_core::testing::{assert_rel_l2, diff, fixtures_dir};
use s2m_core::weights::WeightsFile;
use safetensors::tensor::{Dtype, SafeTensors, TensorView};

struct Raw {
    name: String,
    dtype: Dtype,
    shape: Vec<usize>,
    data: Vec<u8>,
}

fn model_path() -> PathBuf {
    fixtures_dir().join("model_tiny.safetensors")
}

fn read_fixture() -> (Vec<Raw>, HashMap<String, String>) {
    let bytes = std::fs::read(model_path()).expect("model_tiny fixture");
    let st = SafeTensors::deserialize(&bytes).expect("parse fixture");
    let (_, meta) = SafeTensors::read_metadata(&bytes).expect("metadata");
    let tensors = st
        .tensors()
        .into_iter()
        .map(|(name, v)| Raw {
            name,
            dtype: v.dtype(),
            shape: v.shape().to_vec(),
            data: v.data().to_vec(),
        })
        .collect();
    (tensors, meta.metadata().clone().expect("fixture has metadata"))
}

fn write(dir: &Path, file: &str, tensors: &[Raw], meta: &HashMap<String, String>) -> PathBuf {
    let views: Vec<(String, TensorView<'_>)> = tensors
        .iter()
        .map(|t| {
            (
                t.name.clone(),
                TensorView::new(t.dtype, t.shape.clone(), &t.data).expect("view"),
            )
        })
        .collect();
    let bytes = safetensors::tensor::serialize(views, Some(meta.clone())).expect("serialize");
    let path = dir.join(file);
    std::fs::write(&path, bytes).expect("write");
    path
}

/// What a model load does: config, both networks, the statistics, then the strict finish.
fn load_model(path: &Path) -> s2m_core::Result<(ModelConfig, EcapaTdnn, Mdm)> {
    let file = WeightsFile::open(path)?;
    let cfg = ModelConfig::from_weights(&file)?;
    let root = file.root();
    let enc = EcapaTdnn::load(&root.pp("prosody_encoder"), &cfg.prosody_encoder)?;
    let mdm = Mdm::load(&root.pp("denoiser"), &cfg.denoiser)?;
    for (k, n) in [
        ("gcmvn_mean", 80),
        ("gcmvn_std", 80),
        ("motion_mean", 129),
        ("motion_std", 129),
    ] {
        root.get1(k, n)?;
    }
    file.finish()?;
    Ok((cfg, enc, mdm))
}

fn err_of(path: &Path) -> String {
    match load_model(path) {
        Ok(_) => panic!("{} loaded but should not", path.display()),
        Err(e) => {
            eprintln!(
                "{}: {e}",
                path.file_name()
                    .map_or_else(String::new, |n| n.to_string_lossy().into_owned())
            );
            e.to_string()
        }
    }
}

fn edit_config(meta: &mut HashMap<String, String>, f: impl FnOnce(&mut serde_json::Value)) {
    let mut cfg: serde_json::Value = serde_json::from_str(&meta["config"]).expect("json");
    f(&mut cfg);
    meta.insert("config".into(), cfg.to_string());
}

#[test]
fn fixture_model_loads_strictly() {
    let (cfg, enc, mdm) = load_model(&model_path()).expect("fixture loads and finish() passes");
    let file = WeightsFile::open(model_path()).expect("open");
    eprintln!(
        "model_tiny: {} tensors, {} parameters (encoder {} in {} tensors, denoiser {} in {} tensors)",
        file.len(),
        file.n_params(),
        file.n_params_under("prosody_encoder."),
        file.n_tensors("prosody_encoder."),
        file.n_params_under("denoiser."),
        file.n_tensors("denoiser.")
    );
    assert_eq!(enc.n_params(), file.n_params_under("prosody_encoder."));
    assert_eq!(mdm.n_params(), file.n_params_under("denoiser."));
    assert_eq!(cfg.denoiser.latent_dim, 32);
    assert_eq!(file.n_params(), enc.n_params() + mdm.n_params() + 2 * 80 + 2 * 129);
}

#[test]
fn missing_tensor_is_named() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (mut t, meta) = read_fixture();
    let key = "denoiser.seqTransEncoder.layers.1.linear2.bias";
    t.retain(|r| r.name != key);
    let err = err_of(&write(dir.path(), "missing.safetensors", &t, &meta));
    assert!(err.contains(&format!("missing tensor `{key}`")), "{err}");
}

#[test]
fn extra_tensors_are_all_listed() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (mut t, meta) = read_fixture();
    for name in ["denoiser.extra.weight", "prosody_encoder.blocks.1.extra", "zzz_unused"] {
        t.push(Raw {
            name: name.into(),
            dtype: Dtype::F32,
            shape: vec![1],
            data: 1f32.to_le_bytes().to_vec(),
        });
    }
    let err = err_of(&write(dir.path(), "extra.safetensors", &t, &meta));
    assert!(err.contains("3 unused tensors"), "{err}");
    for name in ["denoiser.extra.weight", "prosody_encoder.blocks.1.extra", "zzz_unused"] {
        assert!(err.contains(name), "{err}");
    }
}

#[test]
fn misshaped_tensor_names_key_and_both_shapes() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (mut t, meta) = read_fixture();
    let key = "prosody_encoder.asp.conv.weight";
    let r = t.iter_mut().find(|r| r.name == key).expect("key in fixture");
    assert_eq!(r.shape, vec![48, 8, 1]);
    r.shape = vec![24, 16, 1];
    let err = err_of(&write(dir.path(), "shape.safetensors", &t, &meta));
    assert!(
        err.contains(key) && err.contains("[24, 16, 1]") && err.contains("[48, 8, 1]"),
        "{err}"
    );
}

#[test]
fn metadata_contradicting_shapes_names_both() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (t, mut meta) = read_fixture();
    edit_config(&mut meta, |c| c["denoiser"]["latent_dim"] = 64.into());
    let err = err_of(&write(dir.path(), "latent.safetensors", &t, &meta));
    assert!(
        err.contains("latent_dim") && err.contains("[64, 129]") && err.contains("[32, 129]"),
        "{err}"
    );
    assert!(err.contains("input_process.poseEmbedding.weight"), "{err}");

    let (t, mut meta) = read_fixture();
    edit_config(&mut meta, |c| c["denoiser"]["num_layers"] = 3.into());
    let err = err_of(&write(dir.path(), "layers.safetensors", &t, &meta));
    assert!(err.contains("num_layers = 3") && err.contains("2 layers"), "{err}");

    let (t, mut meta) = read_fixture();
    edit_config(&mut meta, |c| {
        c["prosody_encoder"]["embed_dim"] = 8.into();
        c["denoiser"]["prosody_dim"] = 8.into();
    });
    let err = err_of(&write(dir.path(), "embed.safetensors", &t, &meta));
    assert!(
        err.contains("embed_dim") && err.contains("[8, 96, 1]") && err.contains("[16, 96, 1]"),
        "{err}"
    );
}

#[test]
fn unknown_format_version_and_missing_metadata_are_errors() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (t, mut meta) = read_fixture();
    meta.insert("format_version".into(), "2".into());
    let err = err_of(&write(dir.path(), "v2.safetensors", &t, &meta));
    assert!(
        err.contains("\"2\"") && err.contains("reads: 1") && err.contains("v2.safetensors"),
        "{err}"
    );

    let (t, _) = read_fixture();
    let err = err_of(&write(dir.path(), "nometa.safetensors", &t, &HashMap::new()));
    assert!(err.contains("format"), "{err}");
}

#[test]
fn truncated_file_is_an_error_naming_it() {
    let dir = tempfile::tempdir().expect("tempdir");
    let bytes = std::fs::read(model_path()).expect("fixture");
    let path = dir.path().join("truncated.safetensors");
    std::fs::write(&path, &bytes[..bytes.len() / 2]).expect("write");
    let err = err_of(&path);
    assert!(
        err.contains("truncated.safetensors") && err.contains("not a valid safetensors"),
        "{err}"
    );
    let path = dir.path().join("text.safetensors");
    std::fs::write(&path, "this is not a model").expect("write");
    let err = err_of(&path);
    assert!(err.contains("text.safetensors"), "{err}");
}

#[test]
fn f16_model_loads_and_runs() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (mut t, meta) = read_fixture();
    for r in &mut t {
        assert_eq!(r.dtype, Dtype::F32);
        r.data = r
            .data
            .chunks_exact(4)
            .flat_map(|c| half::f16::from_f32(f32::from_le_bytes([c[0], c[1], c[2], c[3]])).to_le_bytes())
            .collect();
        r.dtype = Dtype::F16;
    }
    let (_, enc16, mdm16) = load_model(&write(dir.path(), "f16.safetensors", &t, &meta)).expect("f16 loads");
    let (_, enc32, mdm32) = load_model(&model_path()).expect("f32 loads");
    let fbank = ndarray::Array2::from_shape_fn((20, 80), |(i, j)| ((i * 7 + j * 3) % 11) as f32 / 5.0 - 1.0);
    let e16 = enc16.forward(fbank.view()).expect("f16 encoder");
    let e32 = enc32.forward(fbank.view()).expect("f32 encoder");
    let x = Array3::from_shape_fn((1, 6, 129), |(_, i, j)| ((i * 5 + j) % 13) as f32 / 6.0 - 1.0);
    let p = e32.clone().insert_axis(ndarray::Axis(0));
    let y16 = mdm16.forward(x.view(), 500, p.view()).expect("f16 denoiser");
    let y32 = mdm32.forward(x.view(), 500, p.view()).expect("f32 denoiser");
    let (de, dy) = (
        diff(e16.as_slice().expect("std"), e32.as_slice().expect("std")),
        diff(y16.as_slice().expect("std"), y32.as_slice().expect("std")),
    );
    eprintln!(
        "f16 vs f32 weights: embedding rel L2 {:.3e}, x0 rel L2 {:.3e}",
        de.rel_l2, dy.rel_l2
    );
    // rel L2 <= 1e-2: weights rounded to f16 (11-bit mantissa, ~5e-4 relative each); a sanity
    // check that the conversion is right, not a parity bar.
    assert_rel_l2(
        "f16 embedding",
        e16.as_slice().expect("std"),
        e32.as_slice().expect("std"),
        &[16],
        1e-2,
    );
    assert_rel_l2(
        "f16 x0",
        y16.as_slice().expect("std"),
        y32.as_slice().expect("std"),
        &[6 * 129],
        1e-2,
    );
    // The f16 file's values are what got loaded: each weight is its f32 value rounded to f16,
    // exactly (f16 → f32 is exact), and the outputs moved.
    let round = |a: f32| half::f16::from_f32(a).to_f32();
    let pairs: [(&str, Vec<f32>, Vec<f32>); 4] = [
        (
            "denoiser.embed_prosody.weight",
            mdm16.embed_prosody.weight.iter().copied().collect(),
            mdm32.embed_prosody.weight.iter().copied().collect(),
        ),
        (
            "denoiser.seqTransEncoder.layers.0.self_attn.in_proj_weight",
            mdm16.layers[0].self_attn.in_proj_weight.iter().copied().collect(),
            mdm32.layers[0].self_attn.in_proj_weight.iter().copied().collect(),
        ),
        (
            "denoiser.seqTransEncoder.layers.0.norm1.weight",
            mdm16.layers[0].norm1.weight.to_vec(),
            mdm32.layers[0].norm1.weight.to_vec(),
        ),
        (
            "denoiser.output_process.poseFinal.bias",
            mdm16.output_process.pose_final.bias.to_vec(),
            mdm32.output_process.pose_final.bias.to_vec(),
        ),
    ];
    for (key, w16, w32) in &pairs {
        assert_eq!(w16.len(), w32.len(), "{key}");
        let rounded: Vec<f32> = w32.iter().map(|&v| round(v)).collect();
        assert!(
            w16.iter().zip(&rounded).all(|(a, b)| a.to_bits() == b.to_bits()),
            "{key}: f16 load is not the f32 value rounded to f16"
        );
        assert!(w16 != w32, "{key}: no weight changed by the f16 rounding");
    }
    assert!(
        de.rel_l2 > 0.0 && dy.rel_l2 > 0.0,
        "f16 weights gave bit-identical outputs"
    );
}
