//! Integration tests of the facade (`s2m::Generator`): the same request on the CPU and on the
//! GPU path gives the same motion. One binary. GPU cases are `#[ignore = "needs a GPU adapter
//! …"]` (listed as ignored, not passed, by a plain `cargo test`); `-- --include-ignored` runs
//! them and a missing adapter fails them. With `S2M_REQUIRE_GPU=1` (CI)
//! `gpu_tests_run_when_required` fails when they were not asked for or no adapter exists.

mod windowed;

use std::path::PathBuf;

use s2m::core::diffusion::SamplerKind;
use s2m::core::pipeline::{AudioInput, GenerateOptions, Model};
use s2m::core::testing::{assert_nmse, diff, fixtures_dir};
use s2m::gpu::{AdapterPolicy, GpuContext};
use s2m::{Device, Generator};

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
