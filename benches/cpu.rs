//! CPU reference-path benches (criterion): the audio front end, the ECAPA-TDNN encoder at the
//! SeamlessExpressive base config, and one denoiser forward (batch 2 = cond + uncond, 300 frames)
//! at the tiny and the paper configs, and one guided sampler step (the same forward + CFG + update). Models get random weights from
//! `s2m_core::testing` (fixed seeds).
//!
//! `cargo bench --bench cpu -- --warm-up-time 1 --measurement-time 5`

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use s2m_core::testing::{Rng, ecapa_base_config, paper_config, random_ecapa, random_mdm, tiny_config};

/// Speech-like test audio: a gliding tone with a 4 Hz envelope plus a little noise, 16 kHz.
fn audio_16k(seconds: usize, rng: &mut Rng) -> Vec<f32> {
    (0..seconds * 16_000)
        .map(|i| {
            let t = i as f32 / 16_000.0;
            let f0 = 120.0 + 40.0 * (0.5 * t).sin();
            let env = 0.5 + 0.5 * (2.0 * std::f32::consts::PI * 4.0 * t).sin();
            0.3 * env * (2.0 * std::f32::consts::PI * f0 * t).sin() + 0.01 * rng.normal()
        })
        .collect()
}

fn bench_fbank(c: &mut Criterion) {
    let mut rng = Rng::new(1);
    for secs in [10, 60] {
        let audio = audio_16k(secs, &mut rng);
        c.bench_function(&format!("fbank {secs} s (16 kHz)"), |b| {
            b.iter(|| {
                s2m_core::audio::fbank(black_box(&audio))
                    .map(|f| f.nrows())
                    .unwrap_or(0)
            })
        });
    }
}

fn bench_ecapa(c: &mut Criterion) {
    let enc = random_ecapa(ecapa_base_config(), 2);
    eprintln!("ECAPA base: {} parameters", enc.n_params());
    let frames = s2m_core::audio::num_frames(10 * 16_000);
    let x = Rng::new(3).a2(frames, 80, 1.0);
    let mut g = c.benchmark_group("ecapa");
    g.sample_size(10);
    g.bench_function(format!("base, 10 s ({frames} frames)"), |b| {
        b.iter(|| enc.forward(black_box(x.view())).map(|e| e[0]).unwrap_or(0.0))
    });
    g.finish();
}

fn bench_denoiser(c: &mut Criterion) {
    let mut rng = Rng::new(4);
    let mut g = c.benchmark_group("denoiser forward (batch 2, 300 frames)");
    g.sample_size(10);
    for (name, cfg) in [
        ("tiny d32 h2 l2 ff64", tiny_config()),
        ("paper d512 h4 l8 ff1024", paper_config()),
    ] {
        let e = cfg.prosody_dim;
        let mdm = random_mdm(cfg, 5);
        let x = rng.a3(2, 300, 129, 1.0);
        let mut p = rng.a2(2, e, 1.0);
        p.row_mut(1).fill(0.0); // the null condition, as the CFG batch has it
        g.bench_function(name, |b| {
            b.iter(|| {
                mdm.forward(black_box(x.view()), 500, black_box(p.view()))
                    .map(|y| y[[0, 0, 0]])
                    .unwrap_or(0.0)
            })
        });
    }
    g.finish();
}

/// One guided diffusion step as the sampler runs it: a schedule of one kept step, so one
/// `CpuSampler::sample` call is exactly one batched cond+uncond forward (batch 2, 300 frames),
/// the CFG combine, the DDIM update and the noise draw.
fn bench_guided_step(c: &mut Criterion) {
    use s2m_core::diffusion::cpu::CpuSampler;
    use s2m_core::diffusion::respace::Spacing;
    use s2m_core::diffusion::{Noise, SampleRequest, Sampler, SamplerKind, SpacedSchedule};
    let schedule = SpacedSchedule::new(1000, &Spacing::Sections(vec![1])).expect("one-step schedule");
    let mut g = c.benchmark_group("guided step (B 1, CFG batch 2, 300 frames)");
    g.sample_size(10);
    for (name, cfg) in [
        ("tiny d32 h2 l2 ff64", tiny_config()),
        ("paper d512 h4 l8 ff1024", paper_config()),
    ] {
        let prosody = Rng::new(6).a2(1, cfg.prosody_dim, 0.1);
        let mdm = random_mdm(cfg, 7);
        let noise = Noise {
            seed: 8,
            x_t: None,
            z: None,
        };
        let req = SampleRequest {
            prosody: prosody.view(),
            frames: 300,
            schedule: &schedule,
            kind: SamplerKind::Ddim { eta: 0.0 },
            guidance: 2.5,
            noise: &noise,
            inpaint: None,
            observer: None,
        };
        g.bench_function(name, |b| {
            b.iter(|| {
                let mut sampler = CpuSampler::new(&mdm);
                sampler.sample(black_box(&req)).map(|x| x[[0, 0, 0]]).unwrap_or(0.0)
            })
        });
    }
    g.finish();
}

criterion_group!(benches, bench_fbank, bench_ecapa, bench_denoiser, bench_guided_step);
criterion_main!(benches);
