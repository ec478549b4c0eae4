//! End-to-end tests of the `s2m` binary: real WAV files, the real fixture model, real .npy output.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use ndarray::{Array1, Array3, ArrayD};
use ndarray_npy::{ReadNpyExt, WriteNpyExt};
use s2m::core::testing::{Tolerance, assert_close, assert_rel_l2, fixtures_dir};

fn s2m(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_s2m"))
        .args(args)
        .output()
        .expect("spawn s2m")
}

/// `s2m generate WAV --model MODEL -o OUT`, then each `(option, value)` of `opts`.
fn generate(wav: &Path, model: &Path, out: &Path, opts: &[(&str, &str)]) -> Output {
    let mut args = vec!["generate", p(wav), "--model", p(model), "-o", p(out)];
    for &(option, value) in opts {
        args.extend([option, value]);
    }
    s2m(&args)
}

fn model() -> PathBuf {
    fixtures_dir().join("model_tiny.safetensors")
}

fn p(path: &Path) -> &str {
    path.to_str().expect("utf-8 temp path")
}

fn write_wav(path: &Path, samples: &[f32], rate: u32) {
    let spec = hound::WavSpec {
        channels: 1,
        sample_rate: rate,
        bits_per_sample: 16,
        sample_format: hound::SampleFormat::Int,
    };
    let mut w = hound::WavWriter::create(path, spec).expect("create wav");
    for &s in samples {
        w.write_sample((s * 32767.0).round() as i16).expect("write sample");
    }
    w.finalize().expect("finalize wav");
}

fn speechy(n: usize, rate: f32) -> Vec<f32> {
    (0..n)
        .map(|i| {
            let t = i as f32 / rate;
            0.3 * (2.0 * std::f32::consts::PI * (140.0 + 60.0 * (3.0 * t).sin()) * t).sin()
                * (0.5 + 0.5 * (7.0 * t).sin())
        })
        .collect()
}

fn read_npy(path: &Path) -> ArrayD<f32> {
    ArrayD::<f32>::read_npy(std::fs::File::open(path).expect("open npy")).expect("read npy")
}

fn fixture_tensor(file: &str, key: &str) -> (Vec<usize>, Vec<f32>) {
    let bytes = std::fs::read(fixtures_dir().join(file)).expect("read fixture");
    let st = safetensors::SafeTensors::deserialize(&bytes).expect("parse fixture");
    let t = st.tensor(key).unwrap_or_else(|e| panic!("{file}: {key}: {e}"));
    assert_eq!(t.dtype(), safetensors::Dtype::F32, "{key} dtype");
    let v = t
        .data()
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect();
    (t.shape().to_vec(), v)
}

#[track_caller]
fn assert_ok(out: &Output) {
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "s2m failed: {stderr}");
    // A successful run at the default log level is silent on stderr (no driver noise either).
    assert!(stderr.trim().is_empty(), "unexpected stderr on success: {stderr}");
}

/// A failing run: non-zero exit, exactly one line on stderr that mentions `needle`, no panic, no output.
#[track_caller]
fn assert_clean_failure(out: &Output, needle: &str, output_file: &Path) {
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "exit code; stderr: {stderr}");
    assert!(!stderr.contains("panicked"), "panic: {stderr}");
    assert_eq!(
        stderr.trim_end().lines().count(),
        1,
        "one-line error expected, got: {stderr}"
    );
    assert!(stderr.contains(needle), "error should mention {needle:?}: {stderr}");
    assert!(!output_file.exists(), "no output file may be written on failure");
    let leftovers: Vec<_> = std::fs::read_dir(output_file.parent().unwrap())
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().contains(".tmp"))
        .collect();
    assert!(leftovers.is_empty(), "temporary files left behind: {leftovers:?}");
}

#[test]
fn generate_writes_frames_by_129_and_is_seed_deterministic() {
    let dir = tempfile::tempdir().unwrap();
    let wav = dir.path().join("speech.wav");
    write_wav(&wav, &speechy(22050, 22050.0), 22050); // 1 s → 30 frames
    let run = |seed: &str, out: &Path| {
        assert_ok(&generate(
            &wav,
            &model(),
            out,
            &[
                ("--sampler", "ddim"),
                ("--steps", "10"),
                ("--seed", seed),
                ("--device", "cpu"),
            ],
        ));
        read_npy(out)
    };
    let a = run("7", &dir.path().join("a.npy"));
    let b = run("7", &dir.path().join("b.npy"));
    let c = run("8", &dir.path().join("c.npy"));
    assert_eq!(a.shape(), &[30, 129]);
    assert!(a.iter().all(|v| v.is_finite()));
    assert_eq!(a, b, "same seed must give identical motion");
    assert_ne!(a, c, "another seed must give other motion");
    // Byte-identical files, too.
    assert_eq!(
        std::fs::read(dir.path().join("a.npy")).unwrap(),
        std::fs::read(dir.path().join("b.npy")).unwrap()
    );
}

#[test]
fn generate_with_injected_noise_and_prosody_reproduces_pytorch() {
    let dir = tempfile::tempdir().unwrap();
    let (_, wave) = fixture_tensor("samples.safetensors", "cli.wave");
    let wav = dir.path().join("cli.wav");
    // 32-bit float WAV keeps the fixture audio exact (only its length matters here).
    let spec = hound::WavSpec {
        channels: 1,
        sample_rate: 16000,
        bits_per_sample: 32,
        sample_format: hound::SampleFormat::Float,
    };
    let mut w = hound::WavWriter::create(&wav, spec).unwrap();
    for &s in &wave {
        w.write_sample(s).unwrap();
    }
    w.finalize().unwrap();
    let (nshape, noise) = fixture_tensor("samples.safetensors", "ddim10_injected.noise");
    let (_, prosody) = fixture_tensor("samples.safetensors", "ddim10_injected.prosody");
    let (mshape, expected) = fixture_tensor("samples.safetensors", "ddim10_injected.motion");
    let noise_npy = dir.path().join("noise.npy");
    let prosody_npy = dir.path().join("prosody.npy");
    Array3::from_shape_vec((nshape[0], nshape[1], nshape[2]), noise)
        .unwrap()
        .write_npy(std::fs::File::create(&noise_npy).unwrap())
        .unwrap();
    Array1::from_vec(prosody)
        .write_npy(std::fs::File::create(&prosody_npy).unwrap())
        .unwrap();
    let out = dir.path().join("motion.npy");
    assert_ok(&generate(
        &wav,
        &model(),
        &out,
        &[
            ("--sampler", "ddim"),
            ("--steps", "10"),
            ("--eta", "0"),
            ("--noise", p(&noise_npy)),
            ("--prosody", p(&prosody_npy)),
            ("--device", "cpu"),
        ],
    ));
    let got = read_npy(&out);
    assert_eq!(got.shape(), &mshape[..]);
    // SPEC §9: a DDIM-10 sample matches the original MDM to rel L2 ≤ 1e-4 (measured 3.2e-6).
    assert_rel_l2(
        "cli ddim10_injected motion",
        got.as_slice().unwrap(),
        &expected,
        &mshape,
        1e-4,
    );
}

#[test]
fn fbank_and_prosody_commands_write_arrays() {
    let dir = tempfile::tempdir().unwrap();
    let wav = dir.path().join("speech.wav");
    write_wav(&wav, &speechy(16000, 16000.0), 16000);
    let feats = dir.path().join("feats.npy");
    assert_ok(&s2m(&["fbank", p(&wav), "-o", p(&feats)]));
    let f = read_npy(&feats);
    assert_eq!(f.shape(), &[98, 80]); // 1 + (16000 - 400) / 160
    let e = dir.path().join("e.npy");
    assert_ok(&s2m(&["prosody", p(&wav), "--model", p(&model()), "-o", p(&e)]));
    let e = read_npy(&e);
    assert_eq!(e.ndim(), 1);
    let norm: f32 = e.iter().map(|v| v * v).sum::<f32>().sqrt();
    // The embedding is L2-normalised (f32 rounding only).
    assert_close("prosody norm", &[norm], &[1.0], &[1], Tolerance::abs(1e-5));
}

#[test]
fn info_prints_config_and_provenance() {
    let out = s2m(&["info", p(&model())]);
    assert_ok(&out);
    let text = String::from_utf8_lossy(&out.stdout);
    for needle in ["preset:", "parameters:", "licence:", "MDM d=32"] {
        assert!(text.contains(needle), "info output lacks {needle:?}: {text}");
    }
}

#[test]
fn bad_inputs_fail_cleanly_without_output() {
    let dir = tempfile::tempdir().unwrap();
    let good = dir.path().join("good.wav");
    write_wav(&good, &speechy(16000, 16000.0), 16000);
    let bytes = std::fs::read(&good).unwrap();

    let truncated = dir.path().join("truncated.wav");
    std::fs::write(&truncated, &bytes[..bytes.len() / 2]).unwrap();
    let not_audio = dir.path().join("notes.wav");
    std::fs::write(&not_audio, "these are my meeting notes, not a WAV file\n").unwrap();
    let empty = dir.path().join("empty.wav");
    write_wav(&empty, &[], 16000);

    let out = dir.path().join("out.npy");
    // the options of a short CPU run
    const QUICK: &[(&str, &str)] = &[("--device", "cpu"), ("--steps", "2"), ("--sampler", "ddim")];
    for (wav, needle) in [
        (&truncated, "truncated.wav"),
        (&not_audio, "notes.wav"),
        (&empty, "empty.wav"),
    ] {
        let r = generate(wav, &model(), &out, QUICK);
        assert_clean_failure(&r, needle, &out);
    }

    // A weights file missing one tensor: rewrite the fixture model without `denoiser.embed_prosody.bias`.
    let model_bytes = std::fs::read(model()).unwrap();
    let st = safetensors::SafeTensors::deserialize(&model_bytes).unwrap();
    let (_, meta) = safetensors::SafeTensors::read_metadata(&model_bytes).unwrap();
    let missing = "denoiser.embed_prosody.bias";
    let kept: Vec<(String, safetensors::tensor::TensorView<'_>)> =
        st.tensors().into_iter().filter(|(k, _)| k != missing).collect();
    let broken = dir.path().join("broken.safetensors");
    safetensors::serialize_to_file(kept, meta.metadata().clone(), &broken).unwrap();
    let r = generate(&good, &broken, &out, QUICK);
    assert_clean_failure(&r, missing, &out);
    assert!(
        String::from_utf8_lossy(&r.stderr).contains("broken.safetensors"),
        "error names the file"
    );
}

#[test]
fn unknown_flag_is_a_usage_error() {
    let r = s2m(&["generate", "--frobnicate"]);
    assert_eq!(r.status.code(), Some(2));
}

#[test]
fn device_gpu_matches_device_cpu() {
    if let Err(e) = s2m::gpu::GpuContext::new(s2m::gpu::AdapterPolicy::AllowSoftware) {
        assert!(
            std::env::var("S2M_REQUIRE_GPU").as_deref() != Ok("1"),
            "S2M_REQUIRE_GPU=1 but: {e}"
        );
        eprintln!("device_gpu_matches_device_cpu: skipped, no GPU adapter ({e})");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let wav = dir.path().join("speech.wav");
    write_wav(&wav, &speechy(16000, 16000.0), 16000); // 1 s → 30 frames
    let mut outs = Vec::new();
    for device in ["cpu", "gpu"] {
        let out = dir.path().join(format!("{device}.npy"));
        assert_ok(&generate(
            &wav,
            &model(),
            &out,
            &[
                ("--sampler", "ddim"),
                ("--steps", "10"),
                ("--eta", "0.5"),
                ("--seed", "11"),
                ("--device", device),
            ],
        ));
        outs.push(read_npy(&out));
    }
    assert_eq!(outs[0].shape(), outs[1].shape());
    // SPEC §9: GPU vs CPU full sample, NMSE ≤ 1e-6.
    s2m::core::testing::assert_nmse(
        "s2m generate --device gpu vs cpu",
        outs[1].as_slice().unwrap(),
        outs[0].as_slice().unwrap(),
        outs[0].shape(),
        1e-6,
    );
}
