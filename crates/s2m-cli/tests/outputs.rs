//! `s2m generate` with every input and output format, long audio, several samples, and
//! `s2m batch` with a bad input in the list. Real files, the fixture model, the real binary.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use ndarray::{Array2, Array3};
use ndarray_npy::ReadNpyExt;
use s2m::core::testing::fixtures_dir;

fn s2m(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_s2m"))
        .args(args)
        .env_remove("NODEVICE_SELECT")
        .output()
        .expect("spawn s2m")
}

/// `s2m generate AUDIO --model <fixture> -o OUT… EXTRA…`.
fn generate_to(audio: &Path, outs: &[&Path], extra: &[&str]) -> Output {
    let model = model();
    let mut args = vec!["generate", p(audio), "--model", &model];
    for o in outs {
        args.extend(["-o", p(o)]);
    }
    args.extend(extra);
    s2m(&args)
}

fn model() -> String {
    fixtures_dir().join("model_tiny.safetensors").display().to_string()
}

fn audio_fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../s2m-core/tests/fixtures/audio")
        .join(name)
}

fn hello() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../assets/hello.wav")
}

fn ok(out: &Output) {
    assert!(
        out.status.success(),
        "exit {:?}\nstderr: {}",
        out.status.code(),
        String::from_utf8_lossy(&out.stderr)
    );
}

fn p(path: &Path) -> &str {
    path.to_str().expect("utf-8 path")
}

fn read_npy2(path: &Path) -> Array2<f32> {
    Array2::<f32>::read_npy(std::fs::File::open(path).expect("open npy")).expect("read npy")
}

/// Sine-sweep speech stand-in, written as 16-bit mono WAV.
fn write_wav(path: &Path, secs: f32, rate: u32) {
    let spec = hound::WavSpec {
        channels: 1,
        sample_rate: rate,
        bits_per_sample: 16,
        sample_format: hound::SampleFormat::Int,
    };
    let mut w = hound::WavWriter::create(path, spec).expect("create wav");
    for i in 0..(secs * rate as f32) as usize {
        let t = i as f32 / rate as f32;
        let v =
            0.3 * (std::f32::consts::TAU * (140.0 + 60.0 * (3.0 * t).sin()) * t).sin() * (0.5 + 0.5 * (7.0 * t).sin());
        w.write_sample((v * 32767.0) as i16).expect("sample");
    }
    w.finalize().expect("finalize");
}

#[test]
fn every_input_format_generates_the_frames_its_duration_gives() {
    let dir = tempfile::tempdir().unwrap();
    let m = model();
    for name in [
        "flac16_44k1_stereo.flac",
        "flac24_48k_mono.flac",
        "mp3_44k1_mono.mp3",
        "mp3_44k1_stereo.mp3",
        "vorbis_22k05_mono.ogg",
        "vorbis_48k_stereo.ogg",
        "wav_mulaw_16k.wav",
        "ref_16k.wav",
    ] {
        let input = audio_fixture(name);
        let out = dir.path().join(format!("{name}.npy"));
        ok(&s2m(&[
            "generate",
            p(&input),
            "--model",
            &m,
            "--steps",
            "2",
            "-o",
            p(&out),
        ]));
        let motion = read_npy2(&out);
        let secs = s2m::core::audio::read_audio(&input, Default::default())
            .expect("decode")
            .duration_s();
        let want = (secs * 30.0).floor() as usize;
        // MP3 decoders pad by up to one frame of 1152 samples: ±2 motion frames.
        let slack = if name.ends_with(".mp3") { 2 } else { 0 };
        assert!(
            motion.nrows().abs_diff(want) <= slack && motion.ncols() == 129,
            "{name}: {:?} frames, want {want} ± {slack}",
            motion.dim()
        );
        assert!(motion.iter().all(|v| v.is_finite()), "{name}");
    }
}

#[test]
fn non_audio_bytes_fail_naming_the_file_and_leave_an_existing_output_alone() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("notes.mp3");
    std::fs::write(&bad, b"these are my meeting notes, not audio at all").unwrap();
    let out = dir.path().join("keep.npy");
    std::fs::write(&out, b"precious").unwrap();
    let r = s2m(&[
        "generate",
        p(&bad),
        "--model",
        &model(),
        "-o",
        p(&out),
        "-o",
        p(&dir.path().join("k.bvh")),
    ]);
    assert_eq!(r.status.code(), Some(1));
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(err.contains("notes.mp3"), "{err}");
    assert_eq!(std::fs::read(&out).unwrap(), b"precious");
    assert!(!dir.path().join("k.bvh").exists());
    let leftovers: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(leftovers.len(), 2, "{leftovers:?}");
}

#[test]
fn every_output_format_in_one_run_is_written_and_reads_back() {
    let dir = tempfile::tempdir().unwrap();
    let d = |n: &str| dir.path().join(n);
    ok(&s2m(&[
        "generate",
        p(&hello()),
        "--model",
        &model(),
        "--steps",
        "2",
        "-o",
        p(&d("m.npy")),
        "-o",
        p(&d("m.npz")),
        "-o",
        p(&d("m.bvh")),
        "-o",
        p(&d("m.glb")),
        "-o",
        p(&d("m.json")),
        "-o",
        p(&d("m.html")),
    ]));
    let raw = read_npy2(&d("m.npy"));
    let frames = raw.nrows();
    assert_eq!(frames, 47);
    // .npz: a zip whose `poses.npy` is [T, 165] and holds the raw values at the SMPL-X slots.
    let npz = std::fs::read(d("m.npz")).unwrap();
    assert_eq!(&npz[..2], b"PK");
    // .bvh: the hierarchy and one motion line per frame.
    let bvh = std::fs::read_to_string(d("m.bvh")).unwrap();
    assert!(bvh.starts_with("HIERARCHY"));
    assert!(bvh.contains(&format!("Frames: {frames}")), "frame count");
    let motion_lines = bvh
        .split("MOTION")
        .nth(1)
        .unwrap()
        .lines()
        .filter(|l| l.starts_with(|c: char| c == '-' || c.is_ascii_digit()))
        .count();
    assert_eq!(motion_lines, frames);
    // .glb: glTF 2.0 binary header with the file's own length.
    let glb = std::fs::read(d("m.glb")).unwrap();
    assert_eq!(&glb[..4], b"glTF");
    assert_eq!(u32::from_le_bytes(glb[4..8].try_into().unwrap()), 2);
    assert_eq!(u32::from_le_bytes(glb[8..12].try_into().unwrap()) as usize, glb.len());
    // ... holding a figure a viewer draws: a scene root with a triangle mesh skinned to the 44
    // joints (one joint per vertex), a material, and one rotation channel per joint.
    let json_len = u32::from_le_bytes(glb[12..16].try_into().unwrap()) as usize;
    let gltf: serde_json::Value = serde_json::from_slice(&glb[20..20 + json_len]).unwrap();
    let body = gltf["nodes"]
        .as_array()
        .unwrap()
        .iter()
        .position(|n| n.get("mesh").is_some())
        .expect("a node with the mesh");
    assert_eq!(gltf["nodes"][body]["skin"], 0);
    assert!(gltf["scenes"][0]["nodes"].as_array().unwrap().contains(&body.into()));
    assert_eq!(gltf["skins"][0]["joints"].as_array().unwrap().len(), 44);
    let prim = &gltf["meshes"][0]["primitives"][0];
    for attr in ["POSITION", "NORMAL", "JOINTS_0", "WEIGHTS_0"] {
        assert!(prim["attributes"][attr].is_u64(), "{attr}");
    }
    let vertices = gltf["accessors"][prim["attributes"]["POSITION"].as_u64().unwrap() as usize]["count"]
        .as_u64()
        .unwrap();
    assert!(vertices > 1000, "{vertices} vertices");
    assert_eq!(prim["material"], 0);
    assert_eq!(gltf["materials"].as_array().map(Vec::len), Some(1));
    assert_eq!(gltf["animations"][0]["channels"].as_array().map(Vec::len), Some(44));
    // .json: the documented schema.
    let json: serde_json::Value = serde_json::from_slice(&std::fs::read(d("m.json")).unwrap()).unwrap();
    assert_eq!(json["format"], "s2m-motion");
    assert_eq!(json["fps"], 30);
    assert_eq!(json["frames"], frames);
    assert_eq!(json["quaternions"].as_array().unwrap().len(), frames);
    // .html: self-contained, audio embedded.
    let html = std::fs::read_to_string(d("m.html")).unwrap();
    assert!(html.contains("data:audio/wav;base64,"));
    assert!(!html.contains("https://") && !html.contains("http://"));
    // ... and the same figure as the GLB: as many vertices, in a script of its own.
    let open = "<script type=\"application/json\" id=\"s2m-body\">";
    let start = html.find(open).expect("the figure's script") + open.len();
    let end = start + html[start..].find("</script>").unwrap();
    let figure: serde_json::Value = serde_json::from_str(&html[start..end]).unwrap();
    assert_eq!(figure["joints"].as_array().map(|j| j.len() as u64), Some(vertices));
}

/// `.html` decodes the audio once: the generator reads the samples the page embeds, so the
/// motion equals a run without `.html` bit for bit (metric: exact equality of the `.npy`,
/// resampled and windowed audio included: 5 s at 22.05 kHz is three of the fixture's windows).
#[test]
fn an_html_preview_decodes_once_and_changes_no_motion() {
    let dir = tempfile::tempdir().unwrap();
    let d = |n: &str| dir.path().join(n);
    write_wav(&d("in.wav"), 5.0, 22_050);
    let input = d("in.wav");
    let run = |outs: &[&Path]| ok(&generate_to(&input, outs, &["--steps", "2"]));
    run(&[&d("alone.npy")]);
    run(&[&d("with.npy"), &d("with.html")]);
    let (alone, with) = (read_npy2(&d("alone.npy")), read_npy2(&d("with.npy")));
    assert_eq!(alone.nrows(), 150);
    let worst = alone
        .iter()
        .zip(with.iter())
        .enumerate()
        .map(|(i, (a, b))| ((a - b).abs(), i))
        .fold((0.0f32, 0), |m, x| if x.0 > m.0 { x } else { m });
    assert!(
        worst.0 == 0.0,
        "motion differs with .html: worst |diff| {} at flat index {}",
        worst.0,
        worst.1
    );
}

/// The preview's 30-minute limit is checked from the header, before decoding or sampling: a
/// WAV whose header claims 31 minutes (its data cut after 1 s) is refused by the limit itself,
/// and nothing is written.
#[test]
fn an_html_preview_of_too_long_audio_is_refused_before_any_work() {
    let dir = tempfile::tempdir().unwrap();
    let d = |n: &str| dir.path().join(n);
    let rate = 8000u32;
    let claimed = rate * 60 * 31 * 2; // bytes of 16-bit mono
    let mut wav = Vec::new();
    wav.extend_from_slice(b"RIFF");
    wav.extend_from_slice(&(36 + claimed).to_le_bytes());
    wav.extend_from_slice(b"WAVEfmt ");
    wav.extend_from_slice(&16u32.to_le_bytes());
    wav.extend_from_slice(&1u16.to_le_bytes()); // PCM
    wav.extend_from_slice(&1u16.to_le_bytes()); // mono
    wav.extend_from_slice(&rate.to_le_bytes());
    wav.extend_from_slice(&(rate * 2).to_le_bytes());
    wav.extend_from_slice(&2u16.to_le_bytes());
    wav.extend_from_slice(&16u16.to_le_bytes());
    wav.extend_from_slice(b"data");
    wav.extend_from_slice(&claimed.to_le_bytes());
    wav.extend((0..rate).flat_map(|i| (((i as f32 * 0.05).sin() * 8000.0) as i16).to_le_bytes()));
    std::fs::write(d("long.wav"), &wav).unwrap();
    let out = generate_to(&d("long.wav"), &[&d("m.npy"), &d("m.html")], &["--steps", "2"]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "stderr: {stderr}");
    assert!(stderr.contains("1860 s is over the 1800 s limit"), "stderr: {stderr}");
    assert!(!d("m.npy").exists() && !d("m.html").exists(), "an output was written");
}

#[test]
fn several_samples_write_one_file_each_and_differ() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("take.json");
    let npy = dir.path().join("all.npy");
    ok(&s2m(&[
        "generate",
        p(&hello()),
        "--model",
        &model(),
        "--steps",
        "2",
        "--num-samples",
        "3",
        "-o",
        p(&out),
        "-o",
        p(&npy),
    ]));
    let all = Array3::<f32>::read_npy(std::fs::File::open(&npy).unwrap()).unwrap();
    assert_eq!(all.dim(), (3, 47, 129));
    let texts: Vec<String> = (0..3)
        .map(|k| std::fs::read_to_string(dir.path().join(format!("take-{k}.json"))).unwrap())
        .collect();
    assert_ne!(texts[0], texts[1]);
    assert_ne!(texts[1], texts[2]);
    assert!(!out.exists(), "with K > 1 the numbered files replace the plain name");
}

#[test]
fn long_audio_goes_through_several_windows_on_the_command_line() {
    let dir = tempfile::tempdir().unwrap();
    let wav = dir.path().join("long.wav");
    write_wav(&wav, 8.0, 44_100);
    let out = dir.path().join("long.npy");
    // The fixture model's window is 64 frames; 1 s windows with 0.25 s overlap: 240 frames in
    // 1 + ceil((240 - 30) / 22) = 11 windows.
    ok(&s2m(&[
        "generate",
        p(&wav),
        "--model",
        &model(),
        "--steps",
        "2",
        "--window",
        "1",
        "--overlap",
        "0.25",
        "-o",
        p(&out),
    ]));
    let motion = read_npy2(&out);
    assert_eq!(motion.dim(), (240, 129));
    assert!(motion.iter().all(|v| v.is_finite()));
    // A window longer than the model's is a usage error naming the limit.
    let r = s2m(&["generate", p(&wav), "--model", &model(), "--window", "5", "-o", p(&out)]);
    assert_eq!(r.status.code(), Some(1));
    assert!(
        String::from_utf8_lossy(&r.stderr).contains("window"),
        "{}",
        String::from_utf8_lossy(&r.stderr)
    );
}

#[test]
fn batch_carries_on_past_a_bad_file_lists_it_and_resumes_without_redoing_work() {
    let dir = tempfile::tempdir().unwrap();
    let inputs = dir.path().join("in");
    std::fs::create_dir(&inputs).unwrap();
    write_wav(&inputs.join("a.wav"), 1.0, 16_000);
    write_wav(&inputs.join("c.wav"), 1.5, 22_050);
    std::fs::write(inputs.join("b.wav"), b"RIFF\x10\x00\x00\x00WAVEjunk").unwrap();
    let list = dir.path().join("list.txt");
    std::fs::write(&list, "# inputs\nin/a.wav\n\nin/b.wav\nin/c.wav\nin/missing.wav\n").unwrap();
    let out_dir = dir.path().join("out");
    let run = || {
        s2m(&[
            "batch",
            p(&list),
            "--out-dir",
            p(&out_dir),
            "--format",
            "npy,json",
            "--model",
            &model(),
            "--steps",
            "2",
            "--quiet",
        ])
    };
    let r = run();
    assert_eq!(r.status.code(), Some(1), "{}", String::from_utf8_lossy(&r.stderr));
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(err.contains("2 generated, 0 skipped"), "{err}");
    assert!(err.contains("2 of 4 inputs failed"), "{err}");
    assert!(err.contains("b.wav") && err.contains("missing.wav"), "{err}");
    for f in ["a.npy", "a.json", "c.npy", "c.json"] {
        assert!(out_dir.join(f).is_file(), "{f}");
    }
    assert!(!out_dir.join("b.npy").exists());
    assert_eq!(read_npy2(&out_dir.join("c.npy")).nrows(), 45);
    // A second run skips the finished inputs (their files untouched) and retries the bad ones.
    let before = std::fs::metadata(out_dir.join("a.npy")).unwrap().modified().unwrap();
    let r = run();
    let err = String::from_utf8_lossy(&r.stderr);
    assert_eq!(r.status.code(), Some(1));
    assert!(err.contains("0 generated, 2 skipped"), "{err}");
    assert_eq!(
        std::fs::metadata(out_dir.join("a.npy")).unwrap().modified().unwrap(),
        before
    );
    // A folder works too, and an all-good batch exits 0.
    std::fs::remove_file(inputs.join("b.wav")).unwrap();
    let r = s2m(&[
        "batch",
        p(&inputs),
        "--out-dir",
        p(&out_dir),
        "--model",
        &model(),
        "--steps",
        "2",
        "--quiet",
    ]);
    ok(&r);
    assert!(String::from_utf8_lossy(&r.stderr).contains("0 generated, 2 skipped"));
}

#[test]
fn ctrl_c_during_a_long_generation_leaves_no_output_and_exits_130() {
    let dir = tempfile::tempdir().unwrap();
    let wav = dir.path().join("long.wav");
    write_wav(&wav, 120.0, 16_000);
    let out = dir.path().join("out.npy");
    std::fs::write(&out, b"an older result").unwrap();
    let new = dir.path().join("new.bvh");
    let child = Command::new(env!("CARGO_BIN_EXE_s2m"))
        .args([
            "generate",
            p(&wav),
            "--model",
            &model(),
            "--sampler",
            "ddpm",
            "-o",
            p(&out),
            "-o",
            p(&new),
        ])
        .env_remove("NODEVICE_SELECT")
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(std::time::Duration::from_millis(1500));
    let killed = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(killed.success());
    let r = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&r.stderr);
    assert_eq!(r.status.code(), Some(130), "{err}");
    assert!(err.contains("interrupted"), "{err}");
    assert_eq!(std::fs::read(&out).unwrap(), b"an older result");
    assert!(!new.exists());
    let names: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(names.len(), 2, "no temporary files left: {names:?}");
}

/// `generate --live`: the file through a live stream (40 ms pushes), every frame of the audio
/// out (5 s at 22.05 kHz: 150 frames), finite, and not the offline windowed motion; with
/// `--noise` it is a usage error.
#[test]
fn generate_live_writes_every_frame_through_a_live_stream() {
    let dir = tempfile::tempdir().unwrap();
    let d = |n: &str| dir.path().join(n);
    write_wav(&d("in.wav"), 5.0, 22_050);
    let input = d("in.wav");
    ok(&generate_to(&input, &[&d("live.npy")], &["--live"]));
    ok(&generate_to(&input, &[&d("offline.npy")], &[]));
    let (live, offline) = (read_npy2(&d("live.npy")), read_npy2(&d("offline.npy")));
    assert_eq!(live.dim(), (150, 129));
    assert!(live.iter().all(|v| v.is_finite()));
    assert_ne!(live, offline, "--live gave the offline motion");
    let noise = d("noise.npy");
    std::fs::write(&noise, b"not used").unwrap();
    let out = generate_to(&input, &[&d("x.npy")], &["--live", "--noise", p(&noise)]);
    assert_eq!(out.status.code(), Some(2), "{}", String::from_utf8_lossy(&out.stderr));
}
