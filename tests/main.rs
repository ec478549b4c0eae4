//! Integration tests of the facade (`s2m::Generator`): the same request on the CPU and on the
//! GPU path gives the same motion. One binary; GPU cases skip with a printed reason when no
//! adapter exists, unless `S2M_REQUIRE_GPU=1` (CI) turns that into a failure.

mod windowed;

use std::path::PathBuf;

use s2m::core::diffusion::SamplerKind;
use s2m::core::pipeline::{AudioInput, GenerateOptions, Model};
use s2m::core::testing::{assert_nmse, fixtures_dir};
use s2m::gpu::{AdapterPolicy, GpuContext};
use s2m::{Device, Generator};

fn model() -> Model {
    Model::load(fixtures_dir().join("model_tiny.safetensors")).expect("load the fixture model")
}

fn hello() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("assets/hello.wav")
}

/// Whether a GPU test may run; prints why not, or panics when `S2M_REQUIRE_GPU=1`.
fn gpu_available(test: &str) -> bool {
    match GpuContext::new(AdapterPolicy::AllowSoftware) {
        Ok(_) => true,
        Err(e) => {
            assert!(
                std::env::var("S2M_REQUIRE_GPU").as_deref() != Ok("1"),
                "{test}: S2M_REQUIRE_GPU=1 but: {e}"
            );
            eprintln!("{test}: skipped, no GPU adapter ({e})");
            false
        }
    }
}

#[test]
fn cpu_and_gpu_generators_agree() {
    if !gpu_available("cpu_and_gpu_generators_agree") {
        return;
    }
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
        // SPEC §9: GPU vs CPU full sample, NMSE ≤ 1e-6.
        assert_nmse(
            &format!("{kind:?} K={steps} GPU vs CPU motion"),
            gpu.data.as_slice().unwrap(),
            cpu.data.as_slice().unwrap(),
            &[2, 47, 129],
            1e-6,
        );
    }
}

#[test]
fn auto_never_picks_a_software_adapter() {
    let g = Generator::new(model(), Device::Auto).unwrap();
    let hardware = GpuContext::new(AdapterPolicy::HardwareOnly).is_ok();
    if hardware {
        assert!(
            g.backend_description().starts_with("GPU"),
            "{}",
            g.backend_description()
        );
    } else {
        assert!(
            g.backend_description().starts_with("CPU"),
            "{}",
            g.backend_description()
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
