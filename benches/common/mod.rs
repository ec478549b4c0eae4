//! What `benches/cpu.rs` and `benches/gpu.rs` share: the shapes users run and the per-step
//! summary (a module of both bench binaries, not a bench itself: cargo only discovers
//! `benches/*.rs`).
//!
//! The timed call is `Sampler::sample` on a sampler built once: exactly what `s2m generate`
//! runs per 10 s window — batch 1, 300 frames (10 s at 30 fps, one window of the paper
//! config), DDIM η = 0 with the respaced `ddimK` schedule, CFG 2.5 (the conditional and
//! unconditional passes batched), x_T and every step's z drawn from the seed inside the loop
//! by the portable generator.
//!
//! Per guided step = (t(K = 10) − t(K = 2)) / 8: the difference of two whole samples, so
//! the per-call work (x_T, buffers, the GPU's final readback) cancels out.

use std::cell::RefCell;
use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use criterion::measurement::WallTime;
use criterion::{Bencher, Criterion};
use ndarray::Array2;
use s2m_core::config::DenoiserConfig;
use s2m_core::diffusion::{Noise, SampleRequest, Sampler, SamplerKind, SpacedSchedule, Spacing};
use s2m_core::testing::{Rng, paper_config, tiny_config};

/// Motion frames per sample: 10 s at 30 fps.
pub const FRAMES: usize = 300;
/// The CFG scale of every model file (`diffusion.guidance_scale`).
pub const GUIDANCE: f32 = 2.5;
/// The noise seed (`s2m generate --seed 0`).
pub const SEED: u64 = 0;
/// The two sample lengths whose difference gives the per-step time.
pub const STEP_KS: [usize; 2] = [2, 10];
/// The per-sample bench: DDIM-50.
pub const SAMPLE_K: usize = 50;

/// A configuration to bench.
#[derive(Debug)]
pub struct Case {
    /// `tiny` or `paper`.
    pub name: &'static str,
    pub cfg: DenoiserConfig,
}

/// `tiny` always; `paper` (d 512, 8 layers: ~23 GFLOP per guided step) when `S2M_BENCH_PAPER=1`,
/// or by default where a step is fast (`paper_by_default`: a hardware GPU).
pub fn cases(paper_by_default: bool) -> Vec<Case> {
    let paper = match std::env::var("S2M_BENCH_PAPER").as_deref() {
        Ok("1") => true,
        Ok("0") => false,
        _ => paper_by_default,
    };
    let mut v = vec![Case {
        name: "tiny",
        cfg: tiny_config(),
    }];
    if paper {
        v.push(Case {
            name: "paper",
            cfg: paper_config(),
        });
    } else {
        println!("paper config skipped (set S2M_BENCH_PAPER=1 to bench it)");
    }
    v
}

/// The inputs of one request, owned (a [`SampleRequest`] borrows them).
#[derive(Debug)]
pub struct Inputs {
    pub prosody: Array2<f32>,
    pub noise: Noise,
    pub schedule: SpacedSchedule,
}

impl Inputs {
    /// DDIM-`k` for a model with prosody length `prosody_dim`; a fixed random prosody vector.
    pub fn new(prosody_dim: usize, k: usize) -> Self {
        Self {
            prosody: Rng::new(6).a2(1, prosody_dim, 0.05),
            noise: Noise::from_seed(SEED),
            schedule: SpacedSchedule::new(1000, &Spacing::Ddim(k)).expect("ddim schedule"),
        }
    }

    /// The request `s2m generate --sampler ddim --steps K` makes for one 10 s window.
    pub fn request(&self) -> SampleRequest<'_> {
        SampleRequest {
            prosody: self.prosody.view(),
            frames: FRAMES,
            schedule: &self.schedule,
            kind: SamplerKind::Ddim { eta: 0.0 },
            guidance: GUIDANCE,
            noise: &self.noise,
            inpaint: None,
            observer: None,
            frame_features: None,
        }
    }
}

/// Bench id of a K-step sample.
pub fn sample_id(k: usize) -> String {
    format!("sample ddim-{k} (B 1, {FRAMES} frames, CFG)")
}

/// Our own record of every timed call, for the per-step summary (criterion keeps its
/// estimates to itself). Keyed by `group/id`; values are seconds per iteration of each call.
#[derive(Debug, Default)]
pub struct Timings(RefCell<BTreeMap<String, Vec<f64>>>);

impl Timings {
    /// `b.iter_custom` over `routine`, recording each call's time per iteration under `key`.
    /// Only `routine` is inside the timed region.
    pub fn iter(&self, b: &mut Bencher<'_, WallTime>, key: &str, mut routine: impl FnMut()) {
        b.iter_custom(|iters| {
            let t0 = Instant::now();
            for _ in 0..iters {
                routine();
            }
            let dt = t0.elapsed();
            self.0
                .borrow_mut()
                .entry(key.to_owned())
                .or_default()
                .push(dt.as_secs_f64() / iters.max(1) as f64);
            dt
        })
    }

    /// Median seconds per iteration under `key` (warm-up calls included: the same work).
    fn median(&self, key: &str) -> Option<f64> {
        let mut v = self.0.borrow().get(key)?.clone();
        v.sort_by(f64::total_cmp);
        v.get(v.len() / 2).copied()
    }

    /// Print, per group, the guided step (the difference of K = 10 and K = 2, and the 50-step
    /// sample / 50), the per-call overhead and the 50-step sample as measured, in a table.
    pub fn summary(&self, groups: &[String]) {
        if std::env::args().any(|a| a == "--test" || a == "--list") {
            return; // one call each (or none): nothing to summarise
        }
        println!();
        println!(
            "per guided step = (t(ddim-10) - t(ddim-2)) / 8 (per-call work cancels; noise does not), and \
             t(ddim-50) / 50 (per-call work included); medians of the timed calls above"
        );
        println!(
            "| group | ms / guided step (difference) | ms / guided step (t50 / 50) | ms / forward (half) | \
             per-call overhead ms | DDIM-50 sample s | real-time factor (10 s / DDIM-50) |"
        );
        println!("|---|---:|---:|---:|---:|---:|---:|");
        for g in groups {
            let t = |k: usize| self.median(&format!("{g}/{}", sample_id(k)));
            let (Some(t2), Some(t10)) = (t(STEP_KS[0]), t(STEP_KS[1])) else {
                continue;
            };
            let step = (t10 - t2) / (STEP_KS[1] - STEP_KS[0]) as f64;
            let overhead = t2 - STEP_KS[0] as f64 * step;
            let (s50, per50, rtf) = match t(SAMPLE_K) {
                Some(s) => (
                    format!("{s:.3}"),
                    format!("{:.3}", s / SAMPLE_K as f64 * 1e3),
                    format!("{:.1}", FRAMES as f64 / 30.0 / s),
                ),
                None => ("—".into(), "—".into(), "—".into()),
            };
            println!(
                "| {g} | {:.3} | {per50} | {:.3} | {:.3} | {s50} | {rtf} |",
                step * 1e3,
                step * 0.5e3,
                overhead * 1e3
            );
        }
    }
}

/// Measurement settings: flat sampling (10 samples of equal iteration counts; criterion's
/// linear sampling would run a slow sample 55 times), 5 s for tiny, 20 s for paper (a paper
/// DDIM-50 sample takes tens of seconds on 2 CPU cores: the paper CPU group runs ~10 minutes).
pub fn configure(group: &mut criterion::BenchmarkGroup<'_, WallTime>, case: &Case) {
    group.sampling_mode(criterion::SamplingMode::Flat);
    group.sample_size(10);
    if case.name == "paper" {
        group.warm_up_time(Duration::from_secs(1));
        group.measurement_time(Duration::from_secs(20));
    } else {
        group.measurement_time(Duration::from_secs(5));
    }
}

/// One criterion group `name` timing `sampler.sample` at K = 2, 10 and 50 for `case` (the
/// sampler built and warmed outside the timed region); each call's time also goes to `timings`.
pub fn bench_loop(c: &mut Criterion, timings: &Timings, name: &str, case: &Case, sampler: &mut dyn Sampler) {
    let mut g = c.benchmark_group(name);
    configure(&mut g, case);
    for k in [STEP_KS[0], STEP_KS[1], SAMPLE_K] {
        let inputs = Inputs::new(case.cfg.prosody_dim, k);
        let req = inputs.request();
        let id = sample_id(k);
        let key = format!("{name}/{id}");
        g.bench_function(&id, |b| {
            timings.iter(b, &key, || {
                let x = sampler.sample(std::hint::black_box(&req)).expect("sample");
                std::hint::black_box(x[[0, 0, 0]]);
            })
        });
    }
    g.finish();
}
