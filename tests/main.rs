//! Integration tests of the facade (`s2m::Generator`): the same request on the CPU and on the
//! GPU path gives the same motion. One binary. GPU cases are `#[ignore = "needs a GPU adapter
//! …"]` (listed as ignored, not passed, by a plain `cargo test`); `-- --include-ignored` runs
//! them and a missing adapter fails them. With `S2M_REQUIRE_GPU=1` (CI)
//! `gpu_tests_run_when_required` fails when they were not asked for or no adapter exists.

mod live;
mod windowed;

use std::path::PathBuf;

use s2m::core::testing::{assert_nmse, diff, fixtures_dir};
use s2m::gpu::{AdapterPolicy, GpuContext};
use s2m::{AudioInput, Device, GenerateOptions, Generator, Model, SamplerKind};

fn model() -> Model {
    Model::load(fixtures_dir().join("model_tiny.safetensors")).expect("load the fixture model")
}

fn hello() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("assets/hello.wav")
}

/// GPU vs CPU whole samples through the facade (NMSE of the motion). SPEC §9's contract, 1e-6,
/// passes a tanh-approximated GELU on the GPU; the two paths differ only in f32 summation order
/// (measured on lavapipe: see tests/README.md).
const GPU_VS_CPU_NMSE: f64 = 1e-11;

/// For the `#[ignore]`d GPU tests: panics when no adapter exists (they were asked for).
fn require_gpu(test: &str) {
    if let Err(e) = GpuContext::new(AdapterPolicy::AllowSoftware) {
        panic!("{test}: no GPU adapter ({e}); GPU tests need one when run");
    }
}

/// Not ignored: with `S2M_REQUIRE_GPU=1` (CI) this binary must run its GPU tests and an adapter
/// must exist (the shared check, `testing::gpu_tests_run_when_required`).
#[test]
fn gpu_tests_run_when_required() {
    s2m::core::testing::gpu_tests_run_when_required(|| {
        GpuContext::new(AdapterPolicy::AllowSoftware)
            .map(drop)
            .map_err(|e| e.to_string())
    });
}

#[test]
#[ignore = "needs a GPU adapter (run with --include-ignored)"]
fn cpu_and_gpu_generators_agree() {
    require_gpu("cpu_and_gpu_generators_agree");
    let audio = hello();
    let input = AudioInput::Path(&audio);
    for (kind, steps) in [(SamplerKind::Ddim { eta: 0.5 }, 10), (SamplerKind::Ddpm, 20)] {
        let opts = GenerateOptions {
            sampler: kind,
            steps: Some(steps),
            seed: 3,
            num_samples: 2,
            ..Default::default()
        };
        let cpu = Generator::new(model(), Device::Cpu)
            .unwrap()
            .generate(&input, &opts)
            .unwrap();
        let mut gpu_gen = Generator::new(model(), Device::Gpu).unwrap();
        assert!(
            gpu_gen.backend_description().starts_with("GPU"),
            "{}",
            gpu_gen.backend_description()
        );
        let gpu = gpu_gen.generate(&input, &opts).unwrap();
        assert_eq!(cpu.data.dim(), (2, 47, 129)); // 1.58 s of audio at 30 fps, two samples
        let name = format!("{kind:?} K={steps} GPU vs CPU motion");
        let d = diff(gpu.data.as_slice().unwrap(), cpu.data.as_slice().unwrap());
        eprintln!(
            "{name}: nmse {:.2e}, rel L2 {:.2e}, max abs {:.2e}",
            d.nmse, d.rel_l2, d.max_abs
        );
        assert_nmse(
            &name,
            gpu.data.as_slice().unwrap(),
            cpu.data.as_slice().unwrap(),
            &[2, 47, 129],
            GPU_VS_CPU_NMSE,
        );
    }
}

/// `Device::Auto` never samples on a software adapter (lavapipe, WARP, SwiftShader: wgpu's
/// `DeviceType::Cpu`). The adapters are listed here with wgpu itself, not through the call
/// `Device::Auto` makes; the assertion is on the device type of the adapter actually chosen.
/// On a machine whose only adapter is software (CI: lavapipe) the generator must be on the CPU.
#[test]
fn auto_never_picks_a_software_adapter() {
    use s2m::wgpu;
    let instance = wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle().with_env());
    let backends = wgpu::Backends::from_env().unwrap_or(wgpu::Backends::all());
    let infos: Vec<wgpu::AdapterInfo> = pollster::block_on(instance.enumerate_adapters(backends))
        .iter()
        .map(wgpu::Adapter::get_info)
        .collect();
    let listed: Vec<String> = infos
        .iter()
        .map(|i| format!("{} ({:?})", i.name, i.device_type))
        .collect();
    let g = Generator::new(model(), Device::Auto).unwrap();
    match g.adapter_info() {
        Some(info) => assert_ne!(
            info.device_type,
            wgpu::DeviceType::Cpu,
            "Device::Auto chose the software adapter {:?}; adapters: {listed:?}",
            info.name
        ),
        None => {
            let hardware: Vec<&String> = infos
                .iter()
                .zip(&listed)
                .filter(|(i, _)| i.device_type != wgpu::DeviceType::Cpu)
                .map(|(_, l)| l)
                .collect();
            // A hardware adapter that failed to take the model falls back to the CPU (logged);
            // with none, the CPU is the only right answer.
            assert!(
                hardware.is_empty() || g.backend_description().starts_with("CPU"),
                "{}",
                g.backend_description()
            );
        }
    }
    if std::env::var_os("S2M_REQUIRE_GPU").is_some() {
        // CI has lavapipe: the case this test exists for (a software adapter present) is exercised.
        assert!(
            infos.iter().any(|i| i.device_type == wgpu::DeviceType::Cpu),
            "S2M_REQUIRE_GPU is set but no software adapter is listed: {listed:?}"
        );
    }
}

#[test]
fn generator_generates_audio_longer_than_max_frames_in_windows() {
    // 3 s = 90 frames > the fixture's 64: two windows, every frame generated.
    let mut g = Generator::new(model(), Device::Cpu).unwrap();
    let samples: Vec<f32> = (0..16000 * 3).map(|i| 0.1 * (i as f32 * 0.03).sin()).collect();
    let opts = GenerateOptions {
        sampler: SamplerKind::Ddim { eta: 0.0 },
        steps: Some(2),
        ..GenerateOptions::default()
    };
    let m = g
        .generate(
            &AudioInput::Samples {
                samples: &samples,
                sample_rate: 16000,
            },
            &opts,
        )
        .unwrap();
    assert_eq!(m.data.dim(), (1, 90, 129));
}

/// 3 s of hello.wav, looped, at 16 kHz.
fn speech_16k(secs: f64) -> Vec<f32> {
    let hello = s2m::core::pipeline::load_16k(&AudioInput::Path(&hello()), Default::default()).expect("hello.wav");
    hello.iter().copied().cycle().take((secs * 16_000.0) as usize).collect()
}

/// What an app names: the facade's top-level items (a compile check), and a stream that owns
/// what it needs. Planted: an `Rc` field in `Stream` fails to compile here.
#[test]
fn streams_and_generators_can_move_to_other_threads() {
    fn send<T: Send + 'static>() {}
    fn send_sync<T: Send + Sync + 'static>() {}
    send::<s2m::Stream>();
    send::<s2m::MotionChunk>();
    send_sync::<Generator>();
    send_sync::<s2m::SharedSampler>();
    send_sync::<Model>();
    let _: fn(&s2m::Motion, usize, &s2m::Skeleton) -> s2m::core::Result<s2m::ndarray::Array3<f32>> =
        s2m::Motion::local_quaternions;
    let _ = (s2m::WindowOptions::default(), s2m::Format::Json, s2m::Downmix::Average);
    let _: s2m::Result<()> = Err(s2m::Error::NoBundledModel);
}

/// A stream runs on a worker thread and sends its chunks over a channel to the main thread,
/// which meanwhile generates on the same generator: the streamed motion is exactly
/// `generate`'s (the two share the device's sampler, a window at a time; both resample the
/// 48 kHz audio). Planted: `Stream::finish` without the resampler's tail loses the last
/// frames and fails here.
#[test]
fn a_stream_on_a_worker_thread_sends_its_chunks_to_the_main_thread() {
    // 90 frames: windows of 40, 3 of them; 48 kHz by zero-order hold.
    let audio: Vec<f32> = speech_16k(3.0).iter().flat_map(|&v| [v, v, v]).collect();
    let opts = GenerateOptions {
        sampler: SamplerKind::Ddim { eta: 0.0 },
        steps: Some(3),
        seed: 11,
        window: s2m::WindowOptions {
            window: Some(40),
            overlap: 10,
            crossfade: 4,
        },
        ..GenerateOptions::default()
    };
    let input = AudioInput::Samples {
        samples: &audio,
        sample_rate: 48_000,
    };
    let mut g = Generator::new(model(), Device::Cpu).unwrap();
    let mut stream = g.stream(&opts, 48_000).unwrap();
    let (tx, rx) = std::sync::mpsc::channel::<s2m::MotionChunk>();
    let pushed = audio.clone();
    let worker = std::thread::spawn(move || -> s2m::Result<usize> {
        for piece in pushed.chunks(4_800) {
            for c in stream.push(piece)? {
                tx.send(c).expect("receiver alive");
            }
        }
        let frames = stream.emitted_frames();
        for c in stream.finish()? {
            tx.send(c).expect("receiver alive");
        }
        Ok(frames)
    });
    // The main thread keeps using the generator while the worker streams.
    let whole = g.generate(&input, &opts).unwrap();
    let chunks: Vec<s2m::MotionChunk> = rx.iter().collect(); // ends when the worker drops tx
    let before_finish = worker.join().expect("worker panicked").unwrap();
    assert!(
        before_finish > 0 && before_finish < 90,
        "chunks arrived before the end: {before_finish}"
    );
    let mut next = 0;
    for c in &chunks {
        assert_eq!(c.start, next, "chunks in order, contiguous");
        next += c.data.dim().1;
    }
    assert_eq!(next, 90);
    let streamed = s2m::core::windowed::collect(&chunks, 1, 129);
    assert_eq!(streamed, whole.data, "the worker's stream differs from generate()");
}

/// The CPU generator keeps one sampler workspace and the model one encoder workspace: a second
/// call of the same shape grows neither, and the motion is identical (also to a fresh
/// generator's). Planted: a fresh `CpuBuffers` handed to each call makes `grew` 2, dropping
/// them after the call leaves 0 bytes kept; a fresh `EcapaWorkspace` per encoder pass leaves
/// the model's at 0 bytes.
#[test]
fn a_cpu_generator_reuses_its_workspaces_bit_for_bit() {
    let audio = hello();
    let input = AudioInput::Path(&audio);
    let opts = GenerateOptions {
        sampler: SamplerKind::Ddim { eta: 0.0 },
        steps: Some(4),
        num_samples: 2,
        ..GenerateOptions::default()
    };
    let mut g = Generator::new(model(), Device::Cpu).unwrap();
    assert_eq!(g.cpu_workspace_stats(), Some((0, 0)));
    let first = g.generate(&input, &opts).unwrap();
    let (bytes, grew) = g.cpu_workspace_stats().unwrap();
    assert!(bytes > 0, "the generator kept the sampler's buffers");
    assert_eq!(grew, 1);
    let (enc_bytes, enc_grew) = g.model().encoder_workspace_stats();
    assert!(enc_bytes > 0, "the model kept the encoder's buffers");
    assert_eq!(enc_grew, 1);
    let second = g.generate(&input, &opts).unwrap();
    assert_eq!(
        g.cpu_workspace_stats(),
        Some((bytes, 1)),
        "no growth on the second call"
    );
    assert_eq!(g.model().encoder_workspace_stats(), (enc_bytes, 1));
    assert_eq!(first.data, second.data);
    assert_eq!(first.prosody, second.prosody);
    let fresh = Generator::new(model(), Device::Cpu)
        .unwrap()
        .generate(&input, &opts)
        .unwrap();
    assert_eq!(fresh.data, first.data, "as a fresh generator gives");
}

/// `Motion::local_quaternions` and `MotionChunk::local_quaternions` give the `.json` export's
/// quaternions (within the JSON test's 1e-6), on the skeleton's joints. Planted: `w, x, y, z`
/// order fails here.
#[test]
fn local_quaternions_are_the_json_exports() {
    let audio = hello();
    let opts = GenerateOptions {
        sampler: SamplerKind::Ddim { eta: 0.0 },
        steps: Some(3),
        num_samples: 2,
        ..GenerateOptions::default()
    };
    let motion = Generator::new(model(), Device::Cpu)
        .unwrap()
        .generate(&AudioInput::Path(&audio), &opts)
        .unwrap();
    let skeleton = s2m::Skeleton::default_smplx_like();
    assert_eq!((skeleton.names.len(), skeleton.parents.len()), (44, 44));
    assert_eq!(skeleton.parents[0], None, "the root");
    for b in 0..2 {
        let q = motion.local_quaternions(b, &skeleton).unwrap();
        assert_eq!(q.dim(), (motion.frames(), 44, 4));
        let json =
            s2m::core::export::json::to_json_string(motion.data.index_axis(s2m::ndarray::Axis(0), b), 30, &skeleton)
                .unwrap();
        let v: serde_json::Value = serde_json::from_str(&json).unwrap();
        let rows = v["quaternions"].as_array().unwrap();
        assert_eq!(rows.len(), motion.frames());
        assert_eq!(v["joints"].as_array().unwrap().len(), 44);
        for (f, row) in rows.iter().enumerate() {
            for (i, x) in row.as_array().unwrap().iter().enumerate() {
                let want = x.as_f64().unwrap();
                let got = f64::from(q[[f, i / 4, i % 4]]);
                assert!(
                    (got - want).abs() <= 1e-6,
                    "sample {b} frame {f} joint {} component {}: {got} vs {want}",
                    i / 4,
                    i % 4
                );
            }
        }
        // A chunk of the same frames gives the same rotations.
        let chunk = s2m::MotionChunk {
            start: 0,
            data: motion.data.clone(),
        };
        assert_eq!(chunk.local_quaternions(b, &skeleton).unwrap(), q);
    }
    assert!(motion.local_quaternions(2, &skeleton).is_err(), "sample out of range");
}

/// An application's own wgpu device and queue (made here through `s2m::wgpu`, as an engine
/// would): the generator samples on it (no second device), within the GPU-vs-CPU bar, and the
/// device still works for the application afterwards. Planted: `from_wgpu` building a CPU
/// backend fails the adapter check; opening its own device (`GpuContext::new`) the device
/// check.
#[test]
#[ignore = "needs a GPU adapter (run with --include-ignored)"]
fn a_generator_on_the_applications_wgpu_device_matches_the_cpu() {
    use s2m::wgpu;
    require_gpu("a_generator_on_the_applications_wgpu_device_matches_the_cpu");
    let instance = wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle().with_env());
    let backends = wgpu::Backends::from_env().unwrap_or(wgpu::Backends::all());
    let adapters = pollster::block_on(instance.enumerate_adapters(backends));
    let infos: Vec<wgpu::AdapterInfo> = adapters.iter().map(wgpu::Adapter::get_info).collect();
    let name = std::env::var("WGPU_ADAPTER_NAME").ok();
    let (index, _) = s2m::gpu::select_adapter(&infos, AdapterPolicy::AllowSoftware, name.as_deref()).unwrap();
    let adapter = &adapters[index];
    // The adapter's limits, with one a compute library never reads set to a value of our own:
    // a mark by which the device s2m samples on is known to be this one (wgpu compares
    // devices by an id that another instance's device can share).
    let mark = 1234;
    let limits = wgpu::Limits {
        max_texture_dimension_1d: mark,
        ..adapter.limits()
    };
    let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
        label: Some("the application's device"),
        required_limits: limits,
        ..Default::default()
    }))
    .unwrap();
    assert_eq!(device.limits().max_texture_dimension_1d, mark);
    let info = adapter.get_info();
    let mut gpu = Generator::from_wgpu(model(), device.clone(), queue.clone(), info.clone()).unwrap();
    assert_eq!(gpu.adapter_info(), Some(&info), "{}", gpu.backend_description());
    let ctx = gpu.gpu_context().expect("a GPU generator");
    assert_eq!(
        ctx.device().limits().max_texture_dimension_1d,
        mark,
        "s2m samples on the application's device"
    );
    let submits = ctx.counters().submits;
    let audio = hello();
    let input = AudioInput::Path(&audio);
    let opts = GenerateOptions {
        sampler: SamplerKind::Ddim { eta: 0.5 },
        steps: Some(10),
        seed: 3,
        num_samples: 2,
        ..Default::default()
    };
    let on_device = gpu.generate(&input, &opts).unwrap();
    let ctx = gpu.gpu_context().unwrap();
    assert!(
        ctx.counters().submits >= submits + 10,
        "the steps were submitted on this queue"
    );
    let cpu = Generator::new(model(), Device::Cpu)
        .unwrap()
        .generate(&input, &opts)
        .unwrap();
    assert_nmse(
        "from_wgpu GPU vs CPU motion",
        on_device.data.as_slice().unwrap(),
        cpu.data.as_slice().unwrap(),
        &[2, 47, 129],
        GPU_VS_CPU_NMSE,
    );
    // The application's device is still its own: it records and submits its own work.
    let buf = device.create_buffer(&wgpu::BufferDescriptor {
        label: Some("the application's buffer"),
        size: 256,
        usage: wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    });
    queue.write_buffer(&buf, 0, &[1u8; 256]);
    queue.submit(std::iter::empty());
    // A stream on the application's device gives the same motion as its generate().
    let mut stream = gpu.stream(&opts, 16_000).unwrap();
    let samples = s2m::core::pipeline::load_16k(&input, Default::default()).unwrap();
    let mut chunks = stream.push(&samples).unwrap();
    chunks.extend(stream.finish().unwrap());
    assert_eq!(s2m::core::windowed::collect(&chunks, 2, 129), on_device.data);
}
