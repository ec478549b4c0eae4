//! CPU benches (criterion): what `s2m generate --device cpu` runs.
//!
//! - `cpu/{tiny,paper}`: the real sampling loop, `CpuSampler::sample` (the sampler built once,
//!   outside the timed region) for one 10 s window — batch 1, 300 frames, DDIM η 0, CFG 2.5
//!   with cond + uncond batched, x_T and each z drawn from the seed inside the loop — at
//!   K = 2, 10 and 50 steps. Inside the timed region: exactly one `sample` call (its input
//!   buffers, the noise draws, K batched forwards, K CFG + DDIM updates). The summary at the end
//!   gives the guided step as (t(K=10) − t(K=2)) / 8 and the 50-step sample as measured.
//! - the front end users also run once per clip: fbank of 10 s and 60 s, and the ECAPA-TDNN
//!   encoder at SeamlessExpressive's base size on 10 s.
//!
//! The paper configuration runs with `S2M_BENCH_PAPER=1` (a DDIM-50 sample is tens of seconds on
//! 2 cores). Models get random weights from `s2m_core::testing` (fixed seeds). The thread count
//! follows `RAYON_NUM_THREADS` (the denoiser and the ECAPA encoder), as ARCHITECTURE.md says.
//!
//! `S2M_BENCH_PAPER=1 cargo bench --bench cpu` — BENCHMARKS.md has the numbers.

mod common;

use std::hint::black_box;

use common::Timings;
use criterion::Criterion;
use s2m_core::diffusion::CpuSampler;
use s2m_core::testing::{Rng, ecapa_base_config, random_ecapa, random_mdm};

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
    let frames = s2m_core::audio::num_frames(10 * 16_000);
    let x = Rng::new(3).a2(frames, 80, 1.0);
    let mut g = c.benchmark_group("ecapa");
    g.sample_size(10);
    g.bench_function(format!("base, 10 s ({frames} frames)"), |b| {
        b.iter(|| enc.forward(black_box(x.view())).map(|e| e[0]).unwrap_or(0.0))
    });
    g.finish();
}

/// The sampling loop at K = 2, 10, 50 for each configuration; returns the group names.
fn bench_sampling(c: &mut Criterion, timings: &Timings) -> Vec<String> {
    let mut groups = Vec::new();
    for case in common::cases(false) {
        let mdm = random_mdm(case.cfg.clone(), 7);
        let mut sampler = CpuSampler::new(&mdm);
        let name = format!("cpu/{}", case.name);
        common::bench_loop(c, timings, &name, &case, &mut sampler);
        groups.push(name);
    }
    groups
}

fn main() {
    let mut c = Criterion::default().configure_from_args();
    let timings = Timings::default();
    bench_fbank(&mut c);
    bench_ecapa(&mut c);
    let groups = bench_sampling(&mut c, &timings);
    c.final_summary();
    timings.summary(&groups);
}
