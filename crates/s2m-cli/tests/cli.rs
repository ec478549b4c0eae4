//! End-to-end tests of the `s2m` binary: real WAV files, the real fixture model, real .npy output.

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};

use ndarray::{Array1, Array3, ArrayD};
use ndarray_npy::{ReadNpyExt, WriteNpyExt};
use s2m::core::testing::{Tolerance, assert_close, assert_rel_l2, diff, fixtures_dir};

/// Bar for whole samples through the binary vs the PyTorch reference (rel L2 of the motion):
/// 5e-6, about 5× the largest measured (9.3e-7, DDIM-10 η = 1 injected; tests/README.md). SPEC
/// §9's contract, 1e-4, would pass a wrong-but-close step formula.
const CLI_SAMPLE_REL_L2: f64 = 5e-6;

fn s2m(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_s2m"))
        .args(args)
        // The test script sets this for the in-process GPU tests; the binary must stay silent
        // on headless machines on its own (see `quiet_headless_vulkan`), so it does not inherit it.
        .env_remove("NODEVICE_SELECT")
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

/// The fixture's `cli.wave` (16 kHz) as a 32-bit float WAV at `path`: the samples stay exact.
fn write_cli_wave(path: &Path) {
    let (_, wave) = fixture_tensor("samples.safetensors", "cli.wave");
    let spec = hound::WavSpec {
        channels: 1,
        sample_rate: 16000,
        bits_per_sample: 32,
        sample_format: hound::SampleFormat::Float,
    };
    let mut w = hound::WavWriter::create(path, spec).unwrap();
    for &s in &wave {
        w.write_sample(s).unwrap();
    }
    w.finalize().unwrap();
}

/// Audio file → fbank → encoder → seeded guided sampling, all through the binary, against the
/// PyTorch reference run on the same audio with the same seed (`cli.*` in samples.safetensors).
#[test]
fn seeded_generate_from_audio_reproduces_pytorch_end_to_end() {
    let dir = tempfile::tempdir().unwrap();
    let wav = dir.path().join("cli.wav");
    write_cli_wave(&wav);

    let feats = dir.path().join("feats.npy");
    assert_ok(&s2m(&["fbank", p(&wav), "-o", p(&feats)]));
    let (fshape, want) = fixture_tensor("samples.safetensors", "cli.fbank");
    let got = read_npy(&feats);
    assert_eq!(got.shape(), &fshape[..]);
    // max abs <= 2e-2 nats and mean abs <= 5e-5 (SPEC §9, vs torchaudio's float32 path)
    assert_close(
        "cli.fbank",
        got.as_slice().unwrap(),
        &want,
        &fshape,
        Tolerance::abs(2e-2),
    );
    let d = diff(got.as_slice().unwrap(), &want);
    assert!(d.mean_abs <= 5e-5, "cli.fbank mean abs {:.3e} > 5e-5", d.mean_abs);

    let emb = dir.path().join("e.npy");
    assert_ok(&s2m(&["prosody", p(&wav), "--model", p(&model()), "-o", p(&emb)]));
    let (eshape, want) = fixture_tensor("samples.safetensors", "cli.embedding");
    let got = read_npy(&emb);
    eprintln!(
        "cli.fbank: max abs {:.2e}, mean abs {:.2e}; cli.embedding: max abs {:.2e}",
        d.max_abs,
        d.mean_abs,
        diff(got.as_slice().unwrap(), &want).max_abs
    );
    // max abs <= 1e-5 (SPEC §9 ECAPA bar)
    assert_close(
        "cli.embedding",
        got.as_slice().unwrap(),
        &want,
        &eshape,
        Tolerance::abs(1e-5),
    );

    // cli.seed = 42; DDIM-50 η0 and DDPM-1000, CFG 2.5, the portable generator's noise
    for (run, opts) in [
        ("ddim50_eta0", &[("--sampler", "ddim"), ("--steps", "50")][..]),
        ("ddpm1000", &[("--sampler", "ddpm")][..]),
    ] {
        let out = dir.path().join(format!("{run}.npy"));
        let mut all = vec![("--seed", "42"), ("--device", "cpu")];
        all.extend_from_slice(opts);
        assert_ok(&generate(&wav, &model(), &out, &all));
        let (mshape, want) = fixture_tensor("samples.safetensors", &format!("cli.{run}.motion"));
        let got = read_npy(&out);
        assert_eq!(got.shape(), &mshape[..]);
        let d = diff(got.as_slice().unwrap(), &want);
        eprintln!("cli.{run}.motion: rel L2 {:.2e}, max abs {:.2e}", d.rel_l2, d.max_abs);
        // rel L2 <= CLI_SAMPLE_REL_L2 (the encoder's ~1e-7 difference flows through)
        assert_rel_l2(
            &format!("cli.{run}.motion"),
            got.as_slice().unwrap(),
            &want,
            &mshape,
            CLI_SAMPLE_REL_L2,
        );
    }
}

#[test]
fn generate_with_injected_noise_and_prosody_reproduces_pytorch() {
    let dir = tempfile::tempdir().unwrap();
    let wav = dir.path().join("cli.wav");
    // Only the audio's length matters here (the prosody vector is injected).
    write_cli_wave(&wav);
    // η = 0 checks the injected x_T (z is multiplied by σ = 0); η = 1 the injected z as well,
    // in the documented order (every step but the last adds σ_j·z_j).
    for (run, eta) in [("ddim10_injected", "0"), ("ddim10_eta1_injected", "1")] {
        let (nshape, noise) = fixture_tensor("samples.safetensors", &format!("{run}.noise"));
        let (_, prosody) = fixture_tensor("samples.safetensors", &format!("{run}.prosody"));
        let (mshape, expected) = fixture_tensor("samples.safetensors", &format!("{run}.motion"));
        let noise_npy = dir.path().join(format!("{run}.noise.npy"));
        let prosody_npy = dir.path().join(format!("{run}.prosody.npy"));
        Array3::from_shape_vec((nshape[0], nshape[1], nshape[2]), noise)
            .unwrap()
            .write_npy(std::fs::File::create(&noise_npy).unwrap())
            .unwrap();
        Array1::from_vec(prosody)
            .write_npy(std::fs::File::create(&prosody_npy).unwrap())
            .unwrap();
        let out = dir.path().join(format!("{run}.npy"));
        assert_ok(&generate(
            &wav,
            &model(),
            &out,
            &[
                ("--sampler", "ddim"),
                ("--steps", "10"),
                ("--eta", eta),
                ("--noise", p(&noise_npy)),
                ("--prosody", p(&prosody_npy)),
                ("--device", "cpu"),
            ],
        ));
        let got = read_npy(&out);
        assert_eq!(got.shape(), &mshape[..]);
        let d = diff(got.as_slice().unwrap(), &expected);
        eprintln!("cli {run}.motion: rel L2 {:.2e}, max abs {:.2e}", d.rel_l2, d.max_abs);
        // rel L2 <= CLI_SAMPLE_REL_L2 vs the PyTorch reference sampler with the same noise
        assert_rel_l2(
            &format!("cli {run}.motion"),
            got.as_slice().unwrap(),
            &expected,
            &mshape,
            CLI_SAMPLE_REL_L2,
        );
    }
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

/// The `.npy` writers go through the library's `export::write_atomic`: an existing output is
/// replaced whole, and no temporary file is left beside it.
#[test]
fn npy_outputs_replace_an_existing_file_whole_and_leave_no_temporary_file() {
    let dir = tempfile::tempdir().unwrap();
    let wav = dir.path().join("speech.wav");
    write_wav(&wav, &speechy(16000, 16000.0), 16000);
    let out = dir.path().join("out.npy");
    std::fs::write(&out, vec![7u8; 100_000]).unwrap();
    assert_ok(&s2m(&["fbank", p(&wav), "-o", p(&out)]));
    assert_eq!(read_npy(&out).shape(), &[98, 80]);
    // Into a directory that does not exist yet: created.
    let nested = dir.path().join("new/dir/e.npy");
    assert_ok(&s2m(&["prosody", p(&wav), "--model", p(&model()), "-o", p(&nested)]));
    assert_eq!(read_npy(&nested).ndim(), 1);
    for d in [dir.path().to_path_buf(), dir.path().join("new/dir")] {
        let names: Vec<String> = std::fs::read_dir(&d)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .filter(|n| n.contains(".tmp"))
            .collect();
        assert!(names.is_empty(), "{}: temporary files left: {names:?}", d.display());
    }
}

/// Window settings are checked against each other before any work: an error naming the flags
/// and the frame counts, exit 1, no panic, no output file.
#[test]
fn crossfade_and_overlap_are_checked_against_each_other() {
    let dir = tempfile::tempdir().unwrap();
    let wav = dir.path().join("speech.wav");
    write_wav(&wav, &speechy(48_000, 16000.0), 16000); // 3 s: 90 frames, over the 64-frame window
    let out = dir.path().join("m.npy");
    const QUICK: [(&str, &str); 3] = [("--device", "cpu"), ("--steps", "2"), ("--sampler", "ddim")];
    for (flags, needles) in [
        (
            &[("--overlap", "0.5"), ("--crossfade", "0.5")][..],
            &[
                "crossfade = 15 frames must be less than the overlap (15 frames)",
                "--crossfade 0.5 s",
            ][..],
        ),
        (
            &[("--crossfade", "2")][..],
            &["crossfade = 60 frames must be less than the overlap (30 frames)"][..],
        ),
        (
            &[("--window", "1"), ("--overlap", "1")][..],
            &[
                "overlap = 30 frames must be at least 1 and less than the window (30 frames)",
                "--window 1 s",
            ][..],
        ),
        (
            &[("--crossfade", "inf")][..],
            &["--crossfade inf must be a number of seconds"][..],
        ),
    ] {
        let mut opts = QUICK.to_vec();
        opts.extend_from_slice(flags);
        let r = generate(&wav, &model(), &out, &opts);
        assert_clean_failure(&r, "crossfade", &out);
        let stderr = String::from_utf8_lossy(&r.stderr);
        for n in needles {
            assert!(stderr.contains(n), "{flags:?}: the error should say {n:?}: {stderr}");
        }
    }
}

/// `--crossfade` reaches the library: the binary's motion is, bit for bit, the library's with
/// those window settings; without it, a short overlap gets half of it as crossfade (not one
/// inpainted frame, as before).
#[test]
fn crossfade_flag_sets_the_seams_crossfade() {
    use s2m::core::diffusion::{CpuSampler, SamplerKind};
    use s2m::core::pipeline::{AudioInput, GenerateOptions, Model};
    use s2m::core::windowed::WindowOptions;
    let dir = tempfile::tempdir().unwrap();
    let wav = dir.path().join("speech.wav");
    write_wav(&wav, &speechy(48_000, 16000.0), 16000); // 90 frames: 5 windows of 30 sharing 15
    let model_file = model();
    let lib = |crossfade: usize| {
        let model = Model::load(&model_file).unwrap();
        let opts = GenerateOptions {
            sampler: SamplerKind::Ddim { eta: 0.0 },
            steps: Some(2),
            window: WindowOptions {
                window: Some(30),
                overlap: 15,
                crossfade,
            },
            ..GenerateOptions::default()
        };
        let m = s2m::core::pipeline::generate(
            &model,
            &AudioInput::Path(&wav),
            &opts,
            &mut CpuSampler::new(&model.denoiser),
        )
        .unwrap();
        m.data.index_axis(ndarray::Axis(0), 0).to_owned().into_dyn()
    };
    let cli = |extra: &[(&str, &str)], name: &str| {
        let out = dir.path().join(name);
        let mut opts = vec![
            ("--device", "cpu"),
            ("--steps", "2"),
            ("--sampler", "ddim"),
            ("--window", "1"),
            ("--overlap", "0.5"),
        ];
        opts.extend_from_slice(extra);
        assert_ok(&generate(&wav, &model_file, &out, &opts));
        read_npy(&out)
    };
    let fade6 = cli(&[("--crossfade", "0.2")], "c6.npy");
    assert_eq!(fade6.shape(), &[90, 129]);
    assert_eq!(fade6, lib(6), "--crossfade 0.2 is 6 frames");
    assert_eq!(cli(&[("--crossfade", "0")], "c0.npy"), lib(0), "--crossfade 0: none");
    assert_eq!(cli(&[], "default.npy"), lib(7), "default: half the 15-frame overlap");
    assert_ne!(lib(6), lib(7), "the crossfade changes the motion");
}

#[test]
fn info_prints_config_and_provenance() {
    let out = s2m(&["info", p(&model())]);
    assert_ok(&out);
    let text = String::from_utf8_lossy(&out.stdout);
    for needle in [
        "preset:",
        "parameters:",
        "licence:",
        "MDM d=32",
        "condition:   global prosody vector only",
    ] {
        assert!(text.contains(needle), "info output lacks {needle:?}: {text}");
    }
    let out = s2m(&["info", p(&frame_model())]);
    assert_ok(&out);
    let text = String::from_utf8_lossy(&out.stdout);
    let needle = "condition:   global prosody vector + frame features mfa+energy (50 values/frame)";
    assert!(text.contains(needle), "info output lacks {needle:?}: {text}");
}

/// The tiny model with frame features ("mfa+energy").
fn frame_model() -> PathBuf {
    fixtures_dir().join("model_tiny_frames.safetensors")
}

/// `--style ref.wav`: the reference's prosody vector (what `s2m prosody ref.wav` writes) with
/// the speech's timing and frame features, so it equals `--prosody` with that vector, bit for
/// bit; with or without frame features; an unreadable reference is a one-line error.
#[test]
fn generate_with_a_style_reference() {
    let dir = tempfile::tempdir().unwrap();
    let speech = dir.path().join("speech.wav");
    write_wav(&speech, &speechy(24_000, 16_000.0), 16_000); // 1.5 s → 45 frames
    let reference = dir.path().join("reference.wav");
    let other: Vec<f32> = speechy(40_000, 22_050.0).iter().rev().map(|v| 0.5 * v).collect();
    write_wav(&reference, &other, 22_050);
    let flags = [("--steps", "4"), ("--device", "cpu"), ("--seed", "3")];
    for model in [frame_model(), model()] {
        let name = model.file_stem().unwrap().to_string_lossy().to_string();
        let e = dir.path().join(format!("{name}.e.npy"));
        assert_ok(&s2m(&["prosody", p(&reference), "--model", p(&model), "-o", p(&e)]));
        let styled = dir.path().join(format!("{name}.styled.npy"));
        assert_ok(&generate(
            &speech,
            &model,
            &styled,
            &[&flags[..], &[("--style", p(&reference))]].concat(),
        ));
        let injected = dir.path().join(format!("{name}.injected.npy"));
        assert_ok(&generate(
            &speech,
            &model,
            &injected,
            &[&flags[..], &[("--prosody", p(&e))]].concat(),
        ));
        let plain = dir.path().join(format!("{name}.plain.npy"));
        assert_ok(&generate(&speech, &model, &plain, &flags));
        let (styled, injected, plain) = (read_npy(&styled), read_npy(&injected), read_npy(&plain));
        assert_eq!(styled.shape(), &[45, 129], "{name}: the speech's length");
        assert_eq!(
            styled, injected,
            "{name}: --style = --prosody of the reference's vector"
        );
        assert_ne!(styled, plain, "{name}: the style changes the motion");
    }
    // A reference that cannot be read: one line naming it, nothing written.
    let missing = dir.path().join("no-such-reference.wav");
    let out = dir.path().join("never.npy");
    let o = generate(
        &speech,
        &frame_model(),
        &out,
        &[("--style", p(&missing)), ("--device", "cpu")],
    );
    assert_clean_failure(&o, "style reference", &out);
    assert!(String::from_utf8_lossy(&o.stderr).contains("no-such-reference.wav"));
    let garbage = dir.path().join("garbage.wav");
    std::fs::write(&garbage, b"RIFF not really").unwrap();
    let o = generate(
        &speech,
        &frame_model(),
        &out,
        &[("--style", p(&garbage)), ("--device", "cpu")],
    );
    assert_clean_failure(&o, "garbage.wav", &out);
    // --style and --prosody together: a usage error.
    let e = dir.path().join("model_tiny_frames.e.npy");
    let o = generate(
        &speech,
        &frame_model(),
        &out,
        &[("--style", p(&reference)), ("--prosody", p(&e))],
    );
    assert_eq!(o.status.code(), Some(2), "{}", String::from_utf8_lossy(&o.stderr));
}

/// `s2m ARGS` with standard output connected to `stdout` (stderr captured).
fn s2m_with_stdout(args: &[&str], stdout: Stdio) -> Output {
    Command::new(env!("CARGO_BIN_EXE_s2m"))
        .args(args)
        .env_remove("NODEVICE_SELECT")
        .stdout(stdout)
        .stderr(Stdio::piped())
        .output()
        .expect("spawn s2m")
}

#[test]
fn info_to_a_full_device_is_a_one_line_error() {
    if !Path::new("/dev/full").exists() {
        eprintln!("skipped: /dev/full does not exist on this system");
        return;
    }
    for args in [&["info", p(&model())][..], &["info", p(&model()), "--json"][..]] {
        let full = std::fs::OpenOptions::new()
            .write(true)
            .open("/dev/full")
            .expect("open /dev/full");
        let out = s2m_with_stdout(args, Stdio::from(full));
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{args:?}: exit code; stderr: {stderr}");
        assert!(!stderr.contains("panicked"), "{args:?}: panic: {stderr}");
        assert_eq!(stderr.trim_end().lines().count(), 1, "{args:?}: one line: {stderr}");
        assert!(stderr.contains("standard output"), "{args:?}: {stderr}");
    }
}

#[test]
fn info_to_a_closed_pipe_exits_quietly() {
    for args in [&["info", p(&model())][..], &["info", p(&model()), "--json"][..]] {
        // The read end is closed before the child starts, so its first write fails with EPIPE
        // (a `Stdio::piped()` read end dropped after spawning could race the child's write).
        let (reader, writer) = std::io::pipe().expect("pipe");
        drop(reader);
        let out = s2m_with_stdout(args, Stdio::from(writer));
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!stderr.contains("panicked"), "{args:?}: panic: {stderr}");
        assert_eq!(out.status.code(), Some(0), "{args:?}: exit code; stderr: {stderr}");
        assert!(
            stderr.trim().is_empty(),
            "{args:?}: a closed pipe is not an error: {stderr}"
        );
    }
    // The same through `Stdio::piped()` with the read end dropped right after spawning.
    let mut child = Command::new(env!("CARGO_BIN_EXE_s2m"))
        .args(["info", p(&model()), "--json"])
        .env_remove("NODEVICE_SELECT")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn s2m");
    drop(child.stdout.take());
    let out = child.wait_with_output().expect("wait");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!stderr.contains("panicked"), "panic: {stderr}");
    assert_eq!(out.status.code(), Some(0), "exit code; stderr: {stderr}");
}

#[test]
fn steps_beyond_the_models_t_fail_cleanly() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("x.npy");
    // These aborted on a 16 TB allocation and panicked with "capacity overflow".
    for opts in [
        &[("--steps", "2000000000000")][..],
        &[("--sampler", "ddim"), ("--steps", "18446744073709551615")][..],
        &[("--steps", "1001")][..],
        &[("--sampler", "ddim"), ("--steps", "1001")][..],
    ] {
        let r = generate(&hello_wav(), &model(), &out, opts);
        assert_clean_failure(&r, "at most 1000", &out);
        assert!(String::from_utf8_lossy(&r.stderr).contains("steps"), "{opts:?}");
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
    // (file, the file named, the problem named)
    for (wav, name, problem) in [
        (&truncated, "truncated.wav", "truncated: header says"),
        (&not_audio, "notes.wav", "not a supported audio file"),
        (&empty, "empty.wav", "no samples"),
    ] {
        let r = generate(wav, &model(), &out, QUICK);
        assert_clean_failure(&r, name, &out);
        let stderr = String::from_utf8_lossy(&r.stderr);
        assert!(stderr.contains(problem), "error should say {problem:?}: {stderr}");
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
fn eta_without_ddim_is_a_usage_error() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("m.npy");
    let r = generate(
        Path::new("x.wav"),
        &model(),
        &out,
        &[("--sampler", "ddpm"), ("--eta", "0.5")],
    );
    assert_eq!(r.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&r.stderr).contains("--eta applies to --sampler ddim only"));
    assert!(!out.exists());
}

/// Not ignored: with `S2M_REQUIRE_GPU=1` (CI) this binary must run its GPU tests and an adapter
/// must exist (the shared check, `testing::gpu_tests_run_when_required`).
#[test]
fn gpu_tests_run_when_required() {
    s2m::core::testing::gpu_tests_run_when_required(|| {
        s2m::gpu::GpuContext::new(s2m::gpu::AdapterPolicy::AllowSoftware)
            .map(drop)
            .map_err(|e| e.to_string())
    });
}

/// GPU vs CPU whole samples through the binary (NMSE of the motion). SPEC §9's contract, 1e-6,
/// passes a tanh-approximated GELU on the GPU; the paths differ only in f32 summation order.
const GPU_VS_CPU_NMSE: f64 = 1e-11;

#[test]
#[ignore = "needs a GPU adapter (run with --include-ignored)"]
fn device_gpu_matches_device_cpu() {
    if let Err(e) = s2m::gpu::GpuContext::new(s2m::gpu::AdapterPolicy::AllowSoftware) {
        panic!("no GPU adapter ({e}); GPU tests need one when run");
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
    let d = diff(outs[1].as_slice().unwrap(), outs[0].as_slice().unwrap());
    eprintln!(
        "s2m generate --device gpu vs cpu: nmse {:.2e}, rel L2 {:.2e}, max abs {:.2e}",
        d.nmse, d.rel_l2, d.max_abs
    );
    s2m::core::testing::assert_nmse(
        "s2m generate --device gpu vs cpu",
        outs[1].as_slice().unwrap(),
        outs[0].as_slice().unwrap(),
        outs[0].shape(),
        GPU_VS_CPU_NMSE,
    );
}

/// An edit of one tensor's raw bytes: its key and the edit.
type TensorEdit<'a> = (&'a str, &'a dyn Fn(&mut Vec<u8>));

/// The fixture model rewritten: `edit_config` changes the metadata's config JSON, `edit_tensor`
/// the raw bytes of one tensor.
fn rewritten_model(path: &Path, edit_config: impl FnOnce(&mut serde_json::Value), edit_tensor: Option<TensorEdit<'_>>) {
    let bytes = std::fs::read(model()).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let mut meta = meta.metadata().clone().unwrap();
    let mut cfg: serde_json::Value = serde_json::from_str(&meta["config"]).unwrap();
    edit_config(&mut cfg);
    meta.insert("config".into(), cfg.to_string());
    let owned: Vec<(String, safetensors::Dtype, Vec<usize>, Vec<u8>)> = st
        .tensors()
        .into_iter()
        .map(|(k, t)| {
            let mut data = t.data().to_vec();
            if let Some((key, f)) = &edit_tensor
                && k == *key
            {
                f(&mut data);
            }
            (k, t.dtype(), t.shape().to_vec(), data)
        })
        .collect();
    let views: Vec<(String, safetensors::tensor::TensorView<'_>)> = owned
        .iter()
        .map(|(k, d, s, b)| {
            (
                k.clone(),
                safetensors::tensor::TensorView::new(*d, s.clone(), b).unwrap(),
            )
        })
        .collect();
    safetensors::serialize_to_file(views, Some(meta), path).unwrap();
}

#[test]
fn hostile_models_fail_at_load_naming_file_and_cause() {
    let dir = tempfile::tempdir().unwrap();
    let good = dir.path().join("good.wav");
    write_wav(&good, &speechy(16000, 16000.0), 16000);
    let out = dir.path().join("out.npy");
    const QUICK: &[(&str, &str)] = &[("--device", "cpu"), ("--steps", "2"), ("--sampler", "ddim")];

    // A max_len of 10^12 used to allocate the pe table (10^12 × d floats) and abort.
    let huge = dir.path().join("huge_max_len.safetensors");
    rewritten_model(&huge, |c| c["denoiser"]["max_len"] = 1_000_000_000_000u64.into(), None);
    for r in [generate(&good, &huge, &out, QUICK), s2m(&["info", p(&huge)])] {
        assert_clean_failure(&r, "huge_max_len.safetensors", &out);
        assert!(String::from_utf8_lossy(&r.stderr).contains("max_len"));
    }

    // A NaN weight is refused at load, naming the tensor (it used to surface as an anonymous
    // "denoiser input x_t" NaN; `s2m prosody` wrote a NaN embedding).
    let nan = dir.path().join("nan.safetensors");
    let key = "prosody_encoder.fc.weight";
    rewritten_model(
        &nan,
        |_| {},
        Some((key, &|b| b[..4].copy_from_slice(&f32::NAN.to_le_bytes()))),
    );
    let e = dir.path().join("e.npy");
    for (r, o) in [
        (generate(&good, &nan, &out, QUICK), &out),
        (s2m(&["prosody", p(&good), "--model", p(&nan), "-o", p(&e)]), &e),
    ] {
        assert_clean_failure(&r, key, o);
        assert!(String::from_utf8_lossy(&r.stderr).contains("nan.safetensors"));
    }

    // gcmvn_std = 0 would divide the fbank by zero.
    let zero = dir.path().join("zero_std.safetensors");
    rewritten_model(&zero, |_| {}, Some(("gcmvn_std", &|b| b.fill(0))));
    assert_clean_failure(&generate(&good, &zero, &out, QUICK), "gcmvn_std", &out);
}

#[test]
fn hostile_audio_and_arguments_fail_before_allocating() {
    let dir = tempfile::tempdir().unwrap();
    let good = dir.path().join("good.wav");
    write_wav(&good, &speechy(16000, 16000.0), 16000);
    let out = dir.path().join("out.npy");
    const QUICK: &[(&str, &str)] = &[("--device", "cpu"), ("--steps", "2"), ("--sampler", "ddim")];

    // A header claiming 10 hours of 16-bit mono over 1 s of data: refused from the header.
    let mut bytes = std::fs::read(&good).unwrap();
    assert_eq!(&bytes[36..40], b"data");
    bytes[40..44].copy_from_slice(&(10 * 3600 * 16000 * 2u32).to_le_bytes());
    let ten_h = dir.path().join("ten_hours.wav");
    std::fs::write(&ten_h, &bytes).unwrap();
    // generate streams long audio, so it finds the file truncated; fbank reads whole files and
    // refuses the claimed length.
    for (r, why) in [
        (generate(&ten_h, &model(), &out, QUICK), "truncated"),
        (s2m(&["fbank", p(&ten_h), "-o", p(&out)]), "too long"),
    ] {
        assert_clean_failure(&r, "ten_hours.wav", &out);
        assert!(
            String::from_utf8_lossy(&r.stderr).contains(why),
            "{}",
            String::from_utf8_lossy(&r.stderr)
        );
    }

    // 640000 samples at 1 Hz would resample to 1.02e10 samples (41 GB) and abort.
    let slow = dir.path().join("one_hz.wav");
    write_wav(&slow, &vec![0.1; 640_000], 1);
    for r in [
        generate(&slow, &model(), &out, QUICK),
        s2m(&["fbank", p(&slow), "-o", p(&out)]),
    ] {
        assert_clean_failure(&r, "one_hz.wav", &out);
        assert!(String::from_utf8_lossy(&r.stderr).contains("too long"));
    }

    // Too-short audio names the file too.
    let short = dir.path().join("short.wav");
    write_wav(&short, &speechy(300, 16000.0), 16000);
    assert_clean_failure(&generate(&short, &model(), &out, QUICK), "short.wav", &out);
    assert_clean_failure(&s2m(&["fbank", p(&short), "-o", p(&out)]), "short.wav", &out);

    // --num-samples 100000 used to allocate gigabytes and abort.
    let mut opts = QUICK.to_vec();
    opts.push(("--num-samples", "100000"));
    assert_clean_failure(&generate(&good, &model(), &out, &opts), "num_samples", &out);

    // A .npy header claiming 10^11 × 129 floats over 1 KiB of data.
    let npy = dir.path().join("lying.npy");
    let mut h = "{'descr': '<f4', 'fortran_order': False, 'shape': (100000000000, 129), }".to_string();
    while !(10 + h.len() + 1).is_multiple_of(64) {
        h.push(' ');
    }
    h.push('\n');
    let mut b = b"\x93NUMPY\x01\x00".to_vec();
    b.extend_from_slice(&(h.len() as u16).to_le_bytes());
    b.extend_from_slice(h.as_bytes());
    b.extend_from_slice(&[0; 1024]);
    std::fs::write(&npy, b).unwrap();
    for flag in ["--noise", "--prosody"] {
        let mut opts = QUICK.to_vec();
        opts.push((flag, p(&npy)));
        assert_clean_failure(&generate(&good, &model(), &out, &opts), "lying.npy", &out);
    }

    // An output path that is a directory (or names one) fails before any work.
    let sub = dir.path().join("sub");
    std::fs::create_dir(&sub).unwrap();
    for o in [p(&sub).to_string(), format!("{}/new/", p(dir.path()))] {
        let r = generate(&good, &model(), Path::new(&o), QUICK);
        let stderr = String::from_utf8_lossy(&r.stderr);
        assert_eq!(r.status.code(), Some(1), "{stderr}");
        assert!(stderr.contains("directory") && !stderr.contains("panicked"), "{stderr}");
        assert!(
            sub.read_dir().unwrap().next().is_none(),
            "nothing written into the directory"
        );
    }
}

/// The README's main command's clip.
fn hello_wav() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/hello.wav")
}

#[test]
fn info_without_a_model_describes_the_bundled_model() {
    let out = s2m(&["info"]);
    assert_ok(&out);
    let text = String::from_utf8_lossy(&out.stdout);
    for needle in [
        &format!("file:        {}", s2m::BUNDLED_MODEL_NAME)[..],
        "parameters:",
        "data:",
        "licence:",
    ] {
        assert!(text.contains(needle), "info output lacks {needle:?}: {text}");
    }
    let json = s2m(&["info", "--json"]);
    assert_ok(&json);
    let cfg: serde_json::Value = serde_json::from_slice(&json.stdout).expect("info --json is JSON");
    assert!(cfg["provenance"]["licence"].is_string(), "{cfg}");
}

#[test]
fn generate_without_a_model_uses_the_bundled_model() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("x.npy");
    let wav = hello_wav();
    assert_ok(&s2m(&[
        "generate",
        p(&wav),
        "-o",
        p(&out),
        "--sampler",
        "ddim",
        "--steps",
        "10",
        "--device",
        "cpu",
    ]));
    let model = s2m::bundled_model().expect("bundled model");
    let samples = s2m::core::audio::load_audio_16k(&wav, s2m::core::audio::Downmix::Average).unwrap();
    let frames = model.frames_for(samples.len());
    assert!(frames > 0);
    let motion = read_npy(&out); // float32 by type
    assert_eq!(motion.shape(), &[frames, 129]);
    assert!(motion.iter().all(|v| v.is_finite()), "non-finite motion");
}

#[test]
fn prosody_without_a_model_uses_the_bundled_model() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("e.npy");
    assert_ok(&s2m(&["prosody", p(&hello_wav()), "-o", p(&out)]));
    let e = read_npy(&out);
    let dim = s2m::bundled_model()
        .expect("bundled model")
        .config
        .prosody_encoder
        .embed_dim;
    assert_eq!(e.shape(), &[dim]);
    let norm: f32 = e.iter().map(|v| v * v).sum::<f32>().sqrt();
    assert_close("bundled prosody norm", &[norm], &[1.0], &[1], Tolerance::abs(1e-5));
}

#[test]
fn output_path_is_checked_before_loading_the_bundled_model() {
    let dir = tempfile::tempdir().unwrap();
    let r = s2m(&["generate", p(&hello_wav()), "-o", p(dir.path())]);
    let stderr = String::from_utf8_lossy(&r.stderr);
    assert_eq!(r.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("directory") && !stderr.contains("panicked"), "{stderr}");
}
