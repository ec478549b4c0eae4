//! GPU benches (criterion): what `s2m generate --device gpu` runs, in the shapes of
//! `benches/cpu.rs`.
//!
//! `gpu/{tiny,paper}`: the real sampling loop, `GpuSampler::sample` (weights uploaded and the
//! sampler built once, outside the timed region; one untimed call allocates the workspace) for
//! one 10 s window — batch 1, 300 frames, DDIM η 0, CFG 2.5 (cond + uncond batched), x_T and
//! each z drawn on the host from the seed — at K = 2, 10 and 50 steps. Inside the timed region:
//! exactly one `sample` call: x_T and the prosody rows written, K steps of (step scalars and z
//! written, one submit), at most two steps in flight, and the single final readback (which
//! waits for the device). The summary at the end gives the guided step as
//! (t(K=10) − t(K=2)) / 8 and the 50-step sample as measured.
//!
//! Skips with the reason when no hardware adapter exists; `S2M_ALLOW_SOFTWARE=1` allows
//! lavapipe & co., where the paper configuration runs only with `S2M_BENCH_PAPER=1` (one guided
//! step is ~23 GFLOP: seconds on a software rasterizer). On a hardware adapter it runs unless
//! `S2M_BENCH_PAPER=0`.
//!
//! `cargo bench --bench gpu`

mod common;

use std::sync::Arc;

use common::{Inputs, Timings};
use criterion::Criterion;
use s2m_core::diffusion::Sampler;
use s2m_core::testing::random_mdm;
use s2m_gpu::{AdapterPolicy, GpuContext, GpuSampler};

fn main() {
    let policy = if std::env::var("S2M_ALLOW_SOFTWARE").as_deref() == Ok("1") {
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
    let mut c = Criterion::default().configure_from_args();
    let timings = Timings::default();
    let mut groups = Vec::new();
    for case in common::cases(!ctx.is_software()) {
        let mdm = random_mdm(case.cfg.clone(), 7);
        let mut sampler = GpuSampler::new(Arc::clone(&ctx), &mdm).expect("upload");
        // Untimed: allocate the workspace for (B 1, 300 frames), as a second call finds it.
        let warm = Inputs::new(case.cfg.prosody_dim, 1);
        sampler.sample(&warm.request()).expect("warm-up sample");
        let name = format!("gpu/{}", case.name);
        common::bench_loop(&mut c, &timings, &name, &case, &mut sampler);
        groups.push(name);
    }
    c.final_summary();
    timings.summary(&groups);
}
