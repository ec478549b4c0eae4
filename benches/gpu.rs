//! GPU benches: the denoiser forward (2 sequences × 300 frames) and one guided step for batch 1
//! (forward over cond + uncond, CFG, DDPM update, with the step's uniform and z written), tiny
//! and paper configurations — the shapes of the CPU benches in `benches/cpu.rs`.
//!
//! Each iteration submits and WAITS for the device inside the timed region (`iter_custom`).
//! Skips with a message when no hardware adapter exists; `S2M_ALLOW_SOFTWARE=1` allows
//! lavapipe & co. (there the paper configuration is skipped unless `S2M_BENCH_PAPER=1`: one
//! guided step is ~23 GFLOP, tens of seconds on a software rasterizer).
//!
//! `cargo bench --bench gpu`

use std::sync::Arc;
use std::time::{Duration, Instant};

use criterion::Criterion;
use s2m_core::diffusion::{SpacedSchedule, Spacing};
use s2m_core::testing::{paper_config, random_mdm, tiny_config};
use s2m_gpu::{AdapterPolicy, GpuContext, GpuDenoiser, GpuSampler, Shape};

fn flag(name: &str) -> bool {
    std::env::var(name).as_deref() == Ok("1")
}

fn main() {
    let policy = if flag("S2M_ALLOW_SOFTWARE") {
        AdapterPolicy::AllowSoftware
    } else {
        AdapterPolicy::HardwareOnly
    };
    let ctx = match GpuContext::new(policy) {
        Ok(c) => Arc::new(c),
        Err(e) => {
            println!("gpu benches skipped: {e} (set S2M_ALLOW_SOFTWARE=1 to run on a software adapter)");
            return;
        }
    };
    let info = ctx.adapter_info();
    println!(
        "gpu benches on {} ({:?}, {:?})",
        info.name, info.device_type, info.backend
    );
    let mut c = Criterion::default()
        .configure_from_args()
        .sample_size(10)
        .measurement_time(Duration::from_secs(5));
    // The CPU bench's shapes (benches/cpu.rs): a forward over 2 sequences of 300 frames, and a
    // guided step for batch 1 (cond + uncond = the same 2 sequences), tiny and paper configs.
    let (seqs, batch, frames) = (2usize, 1usize, 300usize);
    // A real 1000-step DDPM schedule; step j = 500 (t = 500) is timed.
    let schedule = SpacedSchedule::new(1000, &Spacing::full(1000)).expect("schedule");
    let j = 500usize;
    let t = schedule.timesteps[j];
    for (name, cfg) in [("tiny", tiny_config()), ("paper", paper_config())] {
        if name == "paper" && ctx.is_software() && !flag("S2M_BENCH_PAPER") {
            println!("gpu/paper skipped on a software adapter (set S2M_BENCH_PAPER=1 to run it)");
            continue;
        }
        let mdm = random_mdm(cfg, 1);
        let mut den = GpuDenoiser::new(Arc::clone(&ctx), &mdm).expect("upload");
        den.ensure(Shape {
            batch: seqs,
            seqs,
            frames,
        })
        .expect("workspace");
        c.bench_function(&format!("gpu/{name}/forward_seqs{seqs}_n{frames}"), |b| {
            b.iter_custom(|iters| {
                let t0 = Instant::now();
                for _ in 0..iters {
                    den.run_resident(t).expect("forward");
                }
                t0.elapsed()
            })
        });
        drop(den);
        let mut sampler = GpuSampler::new(Arc::clone(&ctx), &mdm).expect("upload");
        sampler.bench_step(batch, frames, &schedule, j).expect("warm-up");
        c.bench_function(&format!("gpu/{name}/guided_step_b{batch}_cfg_n{frames}"), |b| {
            b.iter_custom(|iters| {
                let t0 = Instant::now();
                for _ in 0..iters {
                    sampler.bench_step(batch, frames, &schedule, j).expect("step");
                }
                t0.elapsed()
            })
        });
    }
    c.final_summary();
}
