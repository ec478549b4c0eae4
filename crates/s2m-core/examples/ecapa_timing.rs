//! Milliseconds per ECAPA-TDNN (prosody encoder) forward, the encoder alone, on a real model
//! file and a real clip — what `benches/compare_pytorch.py` times against PyTorch:
//!
//! ```text
//! cargo run --release -p s2m-core --example ecapa_timing -- MODEL.safetensors CLIP.wav OUT_DIR [reps] [threads...]
//! ```
//!
//! Loads the model file (`Model::load`: strict, as the CLI), reads the clip (any format the CLI
//! reads; resampled to 16 kHz), computes the fbank and gcmvn once, then for each thread count
//! (default `2 1`, each in its own rayon pool, as an embedding app would run it) times
//! `EcapaTdnn::forward_with` (the fast path, one reused workspace) after 2 warm-up calls, best
//! and median of `reps` (default 7), and `EcapaTdnn::forward` (a fresh workspace per call, as
//! `Model::prosody` runs it: its allocation and first-touch page faults included); then `forward_reference` (the ndarray oracle; its matmul
//! threads come from `MATMUL_NUM_THREADS`, read once per process, so the caller sets that) the
//! same way unless `S2M_SKIP_REFERENCE=1`. Writes `OUT_DIR/fbank_normed.npy` (`[F, 80]`, the
//! encoder input), `OUT_DIR/prosody_fast.npy` and `OUT_DIR/prosody_reference.npy` (`[E]`), and
//! prints one line per (path, threads): `ecapa path=fast threads=2 frames=998 best_ms=… median_ms=…
//! cpu_best_ms=… reps=…` (`cpu_best_ms`: the least CPU time of one forward, all threads, from
//! `/proc/self/task/*/schedstat`).

use std::path::PathBuf;
use std::time::Instant;

use ndarray::Array1;
use s2m_core::audio::{self, Downmix};
use s2m_core::ecapa_tdnn::EcapaWorkspace;
use s2m_core::pipeline::Model;

/// CPU time of the whole process so far (all threads), in ms: the sum over
/// `/proc/self/task/*/schedstat` of the time on a CPU (ns; Linux). NaN where it is not there.
/// Unlike the wall time it does not grow while another process holds the core.
fn cpu_ms() -> f64 {
    let Ok(tasks) = std::fs::read_dir("/proc/self/task") else {
        return f64::NAN;
    };
    let mut ns = 0u64;
    for t in tasks.flatten() {
        let stat = std::fs::read_to_string(t.path().join("schedstat")).unwrap_or_default();
        ns += stat
            .split_whitespace()
            .next()
            .and_then(|v| v.parse::<u64>().ok())
            .unwrap_or(0);
    }
    ns as f64 / 1e6
}

fn stats(mut ts: Vec<f64>) -> (f64, f64) {
    ts.sort_by(f64::total_cmp);
    (ts[0], ts[ts.len() / 2])
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let usage = "usage: ecapa_timing MODEL.safetensors CLIP.wav OUT_DIR [reps] [threads...]";
    let model_path = PathBuf::from(args.next().ok_or(usage)?);
    let clip = PathBuf::from(args.next().ok_or(usage)?);
    let out_dir = PathBuf::from(args.next().ok_or(usage)?);
    let reps: usize = args.next().map(|v| v.parse()).transpose()?.unwrap_or(7).max(1);
    let mut threads: Vec<usize> = args.map(|v| v.parse()).collect::<Result<_, _>>()?;
    if threads.is_empty() {
        threads = vec![2, 1];
    }
    let skip_reference = std::env::var("S2M_SKIP_REFERENCE").is_ok_and(|v| v == "1");

    let model = Model::load(&model_path)?;
    let samples = audio::load_audio_16k(&clip, Downmix::Average)?;
    let fbank = audio::fbank(&samples)?;
    let x = audio::gcmvn(&fbank, &model.gcmvn_mean, &model.gcmvn_std);
    std::fs::create_dir_all(&out_dir)?;
    ndarray_npy::write_npy(out_dir.join("fbank_normed.npy"), &x)?;
    let enc = &model.prosody_encoder;
    let frames = x.nrows();

    let mut fast: Option<Array1<f32>> = None;
    for &th in &threads {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(th).build()?;
        let ts = pool.install(|| -> Result<_, s2m_core::Error> {
            let mut ws = EcapaWorkspace::new();
            enc.forward_with(&mut ws, x.view())?; // warm-up: buffers, pool, caches
            let mut e = enc.forward_with(&mut ws, x.view())?;
            let mut ts = Vec::with_capacity(reps);
            let mut cpu = Vec::with_capacity(reps);
            for _ in 0..reps {
                let (c0, t0) = (cpu_ms(), Instant::now());
                e = enc.forward_with(&mut ws, x.view())?;
                ts.push(t0.elapsed().as_secs_f64() * 1e3);
                cpu.push(cpu_ms() - c0);
            }
            // `forward` as `Model::prosody` calls it: a fresh workspace every call
            let (mut fresh, mut fresh_cpu) = (Vec::with_capacity(reps), Vec::with_capacity(reps));
            for _ in 0..reps {
                let (c0, t0) = (cpu_ms(), Instant::now());
                enc.forward(x.view())?;
                fresh.push(t0.elapsed().as_secs_f64() * 1e3);
                fresh_cpu.push(cpu_ms() - c0);
            }
            Ok((ts, cpu, fresh, fresh_cpu, e))
        })?;
        let (ts, cpu, fresh, fresh_cpu, e) = ts;
        for (path, ts, cpu) in [("fast", ts, cpu), ("fast-fresh-workspace", fresh, fresh_cpu)] {
            let (best, median) = stats(ts);
            let (cpu_best, _) = stats(cpu);
            println!(
                "ecapa path={path} threads={th} frames={frames} best_ms={best:.2} median_ms={median:.2} cpu_best_ms={cpu_best:.2} reps={reps}"
            );
        }
        if fast.is_none() {
            fast = Some(e);
        }
    }
    if let Some(e) = &fast {
        ndarray_npy::write_npy(out_dir.join("prosody_fast.npy"), e)?;
    }
    if !skip_reference {
        // matrixmultiply's own threads (MATMUL_NUM_THREADS), not rayon's: one line, labelled
        // with that variable's value
        let th = std::env::var("MATMUL_NUM_THREADS").unwrap_or_else(|_| "default".into());
        let mut e = enc.forward_reference(x.view())?;
        let mut ts = Vec::with_capacity(reps);
        let mut cpu = Vec::with_capacity(reps);
        for _ in 0..reps {
            let (c0, t0) = (cpu_ms(), Instant::now());
            e = enc.forward_reference(x.view())?;
            ts.push(t0.elapsed().as_secs_f64() * 1e3);
            cpu.push(cpu_ms() - c0);
        }
        let (best, median) = stats(ts);
        let (cpu_best, _) = stats(cpu);
        println!(
            "ecapa path=reference threads={th} frames={frames} best_ms={best:.2} median_ms={median:.2} cpu_best_ms={cpu_best:.2} reps={reps}"
        );
        ndarray_npy::write_npy(out_dir.join("prosody_reference.npy"), &e)?;
    }
    Ok(())
}
