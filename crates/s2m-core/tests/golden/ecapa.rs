//! ECAPA-TDNN vs the PyTorch reference (`tests/fixtures/ecapa.safetensors`, tiny model).
//!
//! Bar (SPEC §9): every intermediate and the embedding within max abs 1e-5 of PyTorch float32.

use ndarray::{Array2, Ix1, Ix2};
use s2m_core::config::ModelConfig;
use s2m_core::ecapa_tdnn::EcapaTdnn;
use s2m_core::testing::{Tolerance, assert_close, diff, fixtures_dir};
use s2m_core::weights::WeightsFile;

/// SPEC §9: ECAPA embedding vs the original in float32, max abs.
const TOL: Tolerance = Tolerance::abs(1e-5);

fn load() -> (WeightsFile, WeightsFile) {
    let model = WeightsFile::open(fixtures_dir().join("model_tiny.safetensors")).expect("model_tiny fixture");
    let fx = WeightsFile::open(fixtures_dir().join("ecapa.safetensors")).expect("ecapa fixture");
    (model, fx)
}

fn check(name: &str, actual: &[f32], fx: &WeightsFile, key: &str) {
    let expected = fx.root().get_any(key).expect(key);
    let exp = expected.as_standard_layout();
    let exp = exp.as_slice().expect("standard layout");
    let d = diff(actual, exp);
    eprintln!("ecapa {name}: max abs {:.3e}, rel L2 {:.3e}", d.max_abs, d.rel_l2);
    // max abs <= 1e-5 (SPEC §9, ECAPA vs original float32)
    assert_close(name, actual, exp, expected.shape(), TOL);
}

/// Against the float64 rerun of the reference (`{clip}_f64.{k}`).
fn check_f64(name: &str, actual: &[f32], fx: &WeightsFile, key: &str) {
    let expected = fx.root().get_f64(key).expect(key);
    let exp: Vec<f32> = expected.iter().map(|&v| v as f32).collect();
    let d = diff(actual, &exp);
    eprintln!("ecapa {name} vs float64 reference: max abs {:.3e}", d.max_abs);
    // max abs <= 1e-5 (SPEC §9 bar), here against the exact (float64) reference
    assert_close(name, actual, &exp, expected.shape(), TOL);
}

fn trace_value<'a>(tr: &'a s2m_core::ecapa_tdnn::EcapaTrace, k: &str) -> &'a [f32] {
    let a = match k {
        "mfa" => tr.mfa.as_slice(),
        "asp" => tr.asp.as_slice(),
        "asp_norm" => tr.asp_norm.as_slice(),
        "fc" => tr.fc.as_slice(),
        "embedding" => tr.embedding.as_slice(),
        b => tr.blocks[b.trim_start_matches("blocks.").parse::<usize>().expect("block index")].as_slice(),
    };
    a.expect("standard layout")
}

const KEYS: &[&str] = &[
    "blocks.0",
    "blocks.1",
    "blocks.2",
    "blocks.3",
    "mfa",
    "asp",
    "asp_norm",
    "fc",
    "embedding",
];

#[test]
fn ecapa_intermediates_match_pytorch() {
    let (model, fx) = load();
    let cfg = ModelConfig::from_weights(&model).expect("config");
    let enc = EcapaTdnn::load(&model.root().pp("prosody_encoder"), &cfg.prosody_encoder).expect("load encoder");
    for clip in ["f8", "f40"] {
        let input = fx
            .root()
            .get_any(&format!("{clip}.input"))
            .expect("input")
            .into_dimensionality::<Ix2>()
            .expect("2-D");
        let tr = enc.forward_traced(input.view()).expect("forward");
        assert_eq!(tr.blocks.len(), 4);
        for k in KEYS {
            let key = format!("{clip}.{k}");
            let f64_key = format!("{clip}_f64.{k}");
            // Both references: torch's float32 values and its float64 rerun. (On these fixtures
            // the float32 reference is within 4.6e-6 of the float64 one everywhere; on an
            // earlier set, written on an AVX2 machine, f40's blocks.2/3 and mfa at frame 21 — a
            // LayerNorm over a near-constant frame — were 1.1–1.9e-5 off, so only the float64
            // rerun could serve as the oracle there. Keep the rerun for that reason.)
            check_f64(&key, trace_value(&tr, k), &fx, &f64_key);
            check(&key, trace_value(&tr, k), &fx, &key);
        }
        // The untraced path (what inference runs) against both references, not against the
        // traced call (the two share one body, so comparing them would compare it with itself).
        let plain = enc.forward(input.view()).expect("forward");
        let plain = plain.as_slice().expect("standard layout");
        check_f64(
            &format!("{clip}.embedding (forward)"),
            plain,
            &fx,
            &format!("{clip}_f64.embedding"),
        );
        check(
            &format!("{clip}.embedding (forward)"),
            plain,
            &fx,
            &format!("{clip}.embedding"),
        );
    }
}

/// `frontend.fbank` (torchaudio float32 fbank of `frontend.wave`) → gcmvn → ECAPA = `frontend.embedding`.
#[test]
fn ecapa_from_reference_fbank_matches_pytorch() {
    let (model, fx) = load();
    let cfg = ModelConfig::from_weights(&model).expect("config");
    let enc = EcapaTdnn::load(&model.root().pp("prosody_encoder"), &cfg.prosody_encoder).expect("load encoder");
    let mean = model.root().get1("gcmvn_mean", 80).expect("gcmvn_mean");
    let std = model.root().get1("gcmvn_std", 80).expect("gcmvn_std");
    let fbank: Array2<f32> = fx
        .root()
        .get_any("frontend.fbank")
        .expect("fbank")
        .into_dimensionality()
        .expect("2-D");
    let normed = (&fbank - &mean) / &std;
    let e = enc.forward(normed.view()).expect("forward");
    check(
        "frontend.embedding (from frontend.fbank)",
        e.as_slice().expect("std"),
        &fx,
        "frontend.embedding",
    );
    let norm: f32 = e.iter().map(|v| v * v).sum::<f32>().sqrt();
    assert!((norm - 1.0).abs() < 1e-6, "embedding is L2-normalised: ‖e‖ = {norm}");
    // One vector of the configured width, unit length like the reference's (the L2 norm is the
    // encoder's last step in both).
    let want = fx
        .root()
        .get_any("frontend.embedding")
        .expect("e")
        .into_dimensionality::<Ix1>()
        .expect("1-D");
    assert_eq!(e.len(), cfg.prosody_encoder.embed_dim, "embedding width = embed_dim");
    assert_eq!(want.len(), e.len(), "reference embedding width");
    let want_norm = want.iter().map(|v| v * v).sum::<f32>().sqrt();
    assert!((want_norm - 1.0).abs() < 1e-6, "reference ‖e‖ = {want_norm}");
}

#[test]
fn ecapa_rejects_empty_and_non_finite_input() {
    let (model, _) = load();
    let cfg = ModelConfig::from_weights(&model).expect("config");
    let enc = EcapaTdnn::load(&model.root().pp("prosody_encoder"), &cfg.prosody_encoder).expect("load encoder");
    let err = enc
        .forward(Array2::<f32>::zeros((0, 80)).view())
        .expect_err("F = 0")
        .to_string();
    assert!(err.contains("0 frames"), "{err}");
    let mut x = Array2::<f32>::zeros((3, 80));
    x[[1, 7]] = f32::NAN;
    let err = enc.forward(x.view()).expect_err("NaN").to_string();
    assert!(err.contains("non-finite") && err.contains("[1, 7]"), "{err}");
    let err = enc
        .forward(Array2::<f32>::zeros((3, 64)).view())
        .expect_err("width")
        .to_string();
    assert!(err.contains("64 bins"), "{err}");
    // a single frame works (F >= 1)
    enc.forward(Array2::<f32>::zeros((1, 80)).view()).expect("F = 1");
}

/// The whole front end: `frontend.wave` (22.05 kHz) → resample → fbank → gcmvn → ECAPA, against
/// `frontend.embedding` (PyTorch: torchaudio resample + float32 kaldi fbank + the same encoder).
#[test]
fn ecapa_from_wave_matches_pytorch() {
    let (model, fx) = load();
    let cfg = ModelConfig::from_weights(&model).expect("config");
    let enc = EcapaTdnn::load(&model.root().pp("prosody_encoder"), &cfg.prosody_encoder).expect("load encoder");
    let mean = model.root().get1("gcmvn_mean", 80).expect("gcmvn_mean");
    let std = model.root().get1("gcmvn_std", 80).expect("gcmvn_std");
    let wave = fx
        .root()
        .get_any("frontend.wave")
        .expect("wave")
        .iter()
        .copied()
        .collect::<Vec<f32>>();
    let w = s2m_core::audio::Waveform {
        samples: wave,
        sample_rate: 22050,
    };
    let fbank = s2m_core::audio::fbank_from_waveform(&w).expect("fbank");
    let e = enc
        .forward(s2m_core::audio::gcmvn(&fbank, &mean, &std).view())
        .expect("forward");
    check(
        "frontend.embedding (from frontend.wave)",
        e.as_slice().expect("std"),
        &fx,
        "frontend.embedding",
    );
}

/// Audio beyond the encoder's frame limit is refused before any fbank or encoder work.
#[test]
fn prosody_refuses_audio_beyond_the_encoder_limit() {
    let model = s2m_core::pipeline::Model::load(fixtures_dir().join("model_tiny.safetensors")).expect("model");
    let max = s2m_core::pipeline::MAX_ENCODER_FRAMES;
    let n = 400 + 160 * max; // exactly max + 1 frames
    let e = model.prosody(&vec![0.0; n]).expect_err("too long");
    assert!(
        matches!(e, s2m_core::Error::AudioContent(_)) && e.to_string().contains("60001 fbank frames"),
        "{e}"
    );
    assert!(model.prosody(&vec![0.01; 16_000]).is_ok());
}
