//! Milliseconds per denoiser forward at the paper config on `[2, 300, 129]` (one guided step:
//! cond + uncond batched), random weights, for each thread count given (default `1 2`):
//!
//! ```text
//! cargo run --release -p s2m-core --example denoiser_timing -- [reps] [threads...]
//! ```
//!
//! Each count runs in its own rayon pool (`ThreadPool::install`, as an embedding app would);
//! 2 warm-up forwards, then `reps` timed ones (default 9): median, min and max of the wall time,
//! and the process CPU time per forward (Linux `/proc/self/stat`; all threads together, so at
//! 1 thread it shows what the forward costs when other processes take the core away part of the
//! time). Other processes on the machine move these numbers; repeat and look at the spread.

use std::time::Instant;

use ndarray::{Array2, Array3};
use s2m_core::mdm::Workspace;
use s2m_core::testing::{paper_config, random_mdm};

/// User + system CPU time of this process so far, in ms (NaN where `/proc` is not there).
fn cpu_ms() -> f64 {
    let Ok(stat) = std::fs::read_to_string("/proc/self/stat") else {
        return f64::NAN;
    };
    // fields after the parenthesised command name; utime and stime are fields 14 and 15
    let rest = stat.rsplit_once(')').map_or("", |(_, r)| r);
    let f: Vec<&str> = rest.split_whitespace().collect(); // f[0] is field 3 (the state)
    let tick = |i: usize| f.get(i).and_then(|v| v.parse::<f64>().ok());
    // clock ticks of 10 ms (USER_HZ = 100 on Linux)
    tick(11).zip(tick(12)).map_or(f64::NAN, |(u, s)| (u + s) * 10.0)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let reps: usize = args.next().map(|v| v.parse()).transpose()?.unwrap_or(9).max(1);
    let mut threads: Vec<usize> = args.map(|v| v.parse()).collect::<Result<_, _>>()?;
    if threads.is_empty() {
        threads = vec![1, 2];
    }
    let mdm = random_mdm(paper_config(), 0);
    let (b, n) = (2usize, 300usize);
    let x = Array3::from_shape_fn((b, n, 129), |(i, j, k)| {
        (((i * 7 + j * 13 + k * 31) % 97) as f32 / 48.5) - 1.0
    });
    let mut p = Array2::from_shape_fn((b, 512), |(i, j)| (((i * 5 + j * 11) % 53) as f32 / 26.5) - 1.0);
    p.row_mut(1).fill(0.0); // the null condition, as the guided sampler batches it
    let mut out = vec![0f32; x.len()];
    for th in threads {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(th).build()?;
        let mut ts = pool.install(|| -> Result<Vec<f64>, s2m_core::Error> {
            let mut ws = Workspace::new();
            for _ in 0..2 {
                mdm.forward_into(&mut ws, x.view(), 500, p.view(), &mut out)?;
            }
            let mut ts = Vec::with_capacity(reps + 1);
            let cpu0 = cpu_ms();
            for _ in 0..reps {
                let t0 = Instant::now();
                mdm.forward_into(&mut ws, x.view(), 500, p.view(), &mut out)?;
                ts.push(t0.elapsed().as_secs_f64() * 1e3);
            }
            ts.push((cpu_ms() - cpu0) / reps as f64);
            Ok(ts)
        })?;
        let cpu = ts.pop().unwrap_or(f64::NAN);
        ts.sort_by(f64::total_cmp);
        // 11.6 GFLOP per sequence at N = 300 (SPEC §3), two sequences
        let flop = 2.0 * 11.58e9;
        println!(
            "rust threads={th}: median {:.1} ms  min {:.1}  max {:.1}  cpu {cpu:.1} ms/forward  (n={reps}; {:.0} GFLOP/s at the median)",
            ts[ts.len() / 2],
            ts[0],
            ts[ts.len() - 1],
            flop / ts[ts.len() / 2] / 1e6
        );
    }
    Ok(())
}
