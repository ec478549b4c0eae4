//! Performance report for whatever adapter runs it:
//! `cargo run --release -p s2m-gpu --example report`
//!
//! Prints GFLOP/s per kernel family and per guided diffusion step (the forward over 2B
//! sequences plus CFG and the update, one submit), and the fraction of a peak the report
//! measures itself with `shaders/peak.wgsl` (8 independent FMA chains per invocation); then
//! sweeps the matmul tiles ([`MatmulTile::ALL`], each in its own context) so a card's best tile
//! can be read off and compared with [`MatmulTile::for_adapter`]'s choice.
//!
//! Env: `S2M_REPORT_CONFIG=tiny|paper` (default: paper on hardware, tiny on software
//! adapters), `S2M_REPORT_FRAMES=N`, `S2M_REPORT_BATCH=B`, `S2M_REPORT_TILES=0` (no sweep),
//! `S2M_GPU_MATMUL_TILE` (the first context's tile). Software adapters are allowed.

use std::collections::BTreeMap;
use std::sync::Arc;
use std::time::Instant;

use s2m_core::diffusion::{SpacedSchedule, Spacing};
use s2m_core::testing::{paper_config, random_mdm, tiny_config};
use s2m_gpu::kernels::{Dispatch, Kernel, MatmulTile};
use s2m_gpu::{AdapterPolicy, GpuContext, GpuSampler, Result};

fn env_usize(name: &str, default: usize) -> usize {
    std::env::var(name).ok().and_then(|v| v.parse().ok()).unwrap_or(default)
}

/// Time `f` (which must wait for the device) repeated until ≥ `min_s` seconds; seconds per call.
fn time_per_call(min_s: f64, mut f: impl FnMut() -> Result<()>) -> Result<f64> {
    f()?; // warm-up
    let mut n = 1usize;
    loop {
        let t0 = Instant::now();
        for _ in 0..n {
            f()?;
        }
        let s = t0.elapsed().as_secs_f64();
        if s >= min_s || n >= 1 << 16 {
            return Ok(s / n as f64);
        }
        n = (n * 2)
            .max((n as f64 * min_s / s.max(1e-6)).ceil() as usize)
            .min(1 << 16);
    }
}

fn measure_peak(ctx: &GpuContext) -> Result<f64> {
    let groups = if ctx.is_software() { 64 } else { 4096 };
    let mut iters = 256u32;
    ctx.wait()?;
    s2m_gpu::ops::peak(ctx, groups, iters)?; // warm-up
    loop {
        let s = s2m_gpu::ops::peak(ctx, groups, iters)?;
        let flop = f64::from(groups) * 256.0 * f64::from(iters) * 16.0;
        if s >= 0.25 || iters >= 1 << 24 {
            return Ok(flop / s / 1e9);
        }
        iters *= 2;
    }
}

/// Seconds for one submit of `ds` (recorded into one pass) and a device wait.
fn time_dispatches(ctx: &GpuContext, ds: &[&Dispatch]) -> Result<f64> {
    time_per_call(0.2, || {
        ctx.scoped("report kernel", || {
            let mut enc = ctx
                .device()
                .create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("report") });
            ctx.kernels().encode(&mut enc, ds.iter().copied());
            ctx.submit(enc.finish());
        })?;
        ctx.wait()
    })
}

fn main() -> Result<()> {
    env_logger::init();
    let ctx = Arc::new(GpuContext::new(AdapterPolicy::AllowSoftware)?);
    let info = ctx.adapter_info().clone();
    let software = ctx.is_software();
    let which = std::env::var("S2M_REPORT_CONFIG").unwrap_or_else(|_| if software { "tiny" } else { "paper" }.into());
    let cfg = if which == "paper" {
        paper_config()
    } else {
        tiny_config()
    };
    let batch = env_usize("S2M_REPORT_BATCH", 2);
    let frames = env_usize("S2M_REPORT_FRAMES", if which == "paper" { 300 } else { 64 });
    println!("# s2m-gpu performance report");
    println!();
    println!(
        "adapter: {} ({:?}, {:?}; driver {} {}){}",
        info.name,
        info.device_type,
        info.backend,
        info.driver,
        info.driver_info,
        if software { " — software rasterizer" } else { "" }
    );
    println!(
        "config: {which} (d {}, {} heads, {} layers, ff {}, prosody {}), batch {batch}, {frames} frames, CFG on ({} sequences)",
        cfg.latent_dim,
        cfg.num_heads,
        cfg.num_layers,
        cfg.ff_size,
        cfg.prosody_dim,
        2 * batch
    );
    let peak = measure_peak(&ctx)?;
    println!("measured peak (peak.wgsl, f32 FMA): {peak:.1} GFLOP/s");
    println!("matmul tile: {}", ctx.kernels().matmul_tile());
    println!();

    let ctx_tile = ctx.kernels().matmul_tile();
    let mdm = random_mdm(cfg, 1);
    let mut sampler = GpuSampler::new(Arc::clone(&ctx), &mdm)?;
    // A real 1000-step DDPM schedule; the timed step is j = 500 (its t is 500).
    let schedule = SpacedSchedule::new(1000, &Spacing::full(1000)).map_err(s2m_gpu::Error::Core)?;
    let j = 500;
    sampler.bench_step(batch, frames, &schedule, j)?;
    let den = sampler.denoiser();
    let ws = den
        .workspace()
        .ok_or_else(|| s2m_gpu::Error::InvalidArgument("no workspace".into()))?;
    let plan = &ws.plan;

    // Group the step's launches by label; time each group alone (all its launches of one step).
    let mut groups: BTreeMap<&str, (Vec<&Dispatch>, f64)> = BTreeMap::new();
    let mut order: Vec<&str> = Vec::new();
    for (d, (label, flops)) in plan.dispatches.iter().zip(&plan.costs) {
        let e = groups.entry(label).or_insert_with(|| {
            order.push(label);
            (Vec::new(), 0.0)
        });
        e.0.push(d);
        e.1 += flops;
    }
    println!("| kernel | launches/step | GFLOP/step | ms/step | GFLOP/s | % of peak |");
    println!("|---|---:|---:|---:|---:|---:|");
    let mut sum_ms = 0.0;
    for label in &order {
        let (ds, flops) = &groups[label];
        let s = time_dispatches(&ctx, ds)?;
        sum_ms += s * 1e3;
        let (gf, pct) = if *flops > 0.0 {
            let g = flops / s / 1e9;
            (format!("{g:.2}"), format!("{:.1}", 100.0 * g / peak))
        } else {
            ("—".into(), "—".into())
        };
        println!(
            "| {label} | {} | {:.4} | {:.3} | {gf} | {pct} |",
            ds.len(),
            flops / 1e9,
            s * 1e3
        );
    }
    let fwd = time_per_call(0.3, || den.run_resident(schedule.timesteps[j]))?;
    let flops = plan.forward_flops;
    let launches = plan.dispatches.len();
    println!(
        "| **forward (2B seq., 1 submit)** | {} | {:.4} | {:.3} | {:.2} | {:.1} |",
        plan.forward_len,
        flops / 1e9,
        fwd * 1e3,
        flops / fwd / 1e9,
        100.0 * flops / fwd / 1e9 / peak
    );
    // The real per-step work: step uniform and z generated and written, forward, CFG + update.
    let step = time_per_call(0.3, || sampler.bench_step(batch, frames, &schedule, j))?;
    println!(
        "| **guided step (z + uniform written, 1 submit)** | {} | {:.4} | {:.3} | {:.2} | {:.1} |",
        launches,
        flops / 1e9,
        step * 1e3,
        flops / step / 1e9,
        100.0 * flops / step / 1e9 / peak
    );
    println!();
    println!(
        "sum of per-kernel times {sum_ms:.3} ms/step (each group timed alone, incl. one submit+wait each); \
         FLOPs count 2 per multiply-add in matmuls and attention (QKᵀ and PV)"
    );

    // Tile sweep (skip with S2M_REPORT_TILES=0): every tile the kernels support, each in its own
    // context, timing the step's matmul launches and the whole guided step.
    if std::env::var("S2M_REPORT_TILES").as_deref() == Ok("0") {
        return Ok(());
    }
    println!();
    println!("| matmul tile | matmul launches ms/step | matmul GFLOP/s | % of peak | guided step ms |");
    println!("|---|---:|---:|---:|---:|");
    for tile in MatmulTile::ALL {
        let ctx = match GpuContext::with_matmul_tile(AdapterPolicy::AllowSoftware, tile) {
            Ok(c) => Arc::new(c),
            Err(e) => {
                println!("| {tile} | not run: {e} | | | |");
                continue;
            }
        };
        let mut sampler = GpuSampler::new(Arc::clone(&ctx), &mdm)?;
        sampler.bench_step(batch, frames, &schedule, j)?;
        let ws = sampler
            .denoiser()
            .workspace()
            .ok_or_else(|| s2m_gpu::Error::InvalidArgument("no workspace".into()))?;
        let (mut mm, mut mm_flops) = (Vec::new(), 0.0);
        for (d, (_, flops)) in ws.plan.dispatches.iter().zip(&ws.plan.costs) {
            if matches!(d.kernel, Kernel::Matmul { .. }) {
                mm.push(d);
                mm_flops += flops;
            }
        }
        let s = time_dispatches(&ctx, &mm)?;
        let step = time_per_call(0.3, || sampler.bench_step(batch, frames, &schedule, j))?;
        let g = mm_flops / s / 1e9;
        println!(
            "| {tile}{} | {:.3} | {g:.2} | {:.1} | {:.3} |",
            if tile == ctx_tile { " (chosen)" } else { "" },
            s * 1e3,
            100.0 * g / peak,
            step * 1e3
        );
    }
    Ok(())
}
