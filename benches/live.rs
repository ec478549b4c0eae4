//! Live mode (`s2m_core::live`): latency, compute and quality of the bundled model's motion
//! when speech is pushed in 40 ms chunks, against the offline (windowed) generation of the same
//! audio. Prints markdown tables (BENCHMARKS.md "Live mode").
//!
//! ```text
//! cargo bench --bench live                       # the sweep, then the default in real time
//! cargo bench --bench live -- --wav FILE --seconds 60 --quick
//! ```
//!
//! The feed: the three recordings in `../shared/data/speech` (LibriSpeech and TalkSHOW speakers
//! the model never heard) one after the other, looped to `--seconds` (default 60), or `--wav`.
//! Each setting is fed on the simulated clock (`s2m_core::live_feed`: each push's measured
//! compute laid on a virtual clock, as a dedicated worker thread sees it), then the default
//! setting once in real time, sleeping until each chunk arrives. Quality on the same audio,
//! three seeds: worst snap (the worst one-frame jump over the median of its ±15 frames,
//! `weights-export` `metrics.snap_ratio`), the timing gap (Pearson r of speech energy and motion
//! speed, 5-frame means, minus the same with the speech's 1 s chunks shuffled, `metrics.timing_r`),
//! and per part the speed (mean |Δx|·30, rad/s) and jitter (mean |Δ²x| / mean |Δx|) over the
//! offline motion's.

use std::path::{Path, PathBuf};

use ndarray::{Array2, s};
use s2m_core::audio::{self, Downmix};
use s2m_core::diffusion::{CpuSampler, SamplerKind};
use s2m_core::live::LiveOptions;
use s2m_core::live_feed::{FeedReport, Pace, Stall, feed};
use s2m_core::pipeline::{AudioInput, GenerateOptions, Model, generate};

const CHUNK: usize = 640; // 40 ms at 16 kHz
const SEEDS: [u64; 3] = [0, 1, 2];

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let mut args = std::env::args().skip(1);
    let (mut wav, mut seconds, mut quick) = (None::<PathBuf>, 60.0f64, false);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--wav" => wav = args.next().map(PathBuf::from),
            "--seconds" => seconds = args.next().ok_or("--seconds needs a value")?.parse()?,
            "--quick" => quick = true,
            "--bench" => {}
            _ => return Err(format!("unexpected argument {a}").into()),
        }
    }
    let model = Model::load(root.join("assets/models/s2m-demo.safetensors"))?;
    let speech = match wav {
        Some(p) => load(&p)?,
        None => {
            let dir = root.join("../shared/data/speech");
            let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
                .map_err(|e| {
                    format!(
                        "{}: {e} (the bench reads ../shared/data; or pass --wav FILE)",
                        dir.display()
                    )
                })?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .collect();
            files.sort();
            let mut all = Vec::new();
            for f in &files {
                all.extend(load(f)?);
            }
            all
        }
    };
    let n = (seconds * 16_000.0) as usize;
    let audio16: Vec<f32> = speech.iter().copied().cycle().take(n).collect();
    println!(
        "{} s of speech in {} ms chunks; bundled model; machine: {} CPUs",
        n / 16_000,
        CHUNK / 16,
        std::thread::available_parallelism().map_or(0, |p| p.get())
    );

    // Offline: the windowed generation of the same audio (the CLI's default sampler).
    let offline: Vec<Array2<f32>> = SEEDS
        .iter()
        .map(|&seed| offline_motion(&model, &audio16, seed, false))
        .collect::<Result<_, _>>()?;
    let offline_shuffled: Vec<Array2<f32>> = SEEDS
        .iter()
        .map(|&seed| offline_motion(&model, &audio16, seed, true))
        .collect::<Result<_, _>>()?;
    let off = Quality::of(&audio16, &offline, &offline_shuffled, &offline);
    println!(
        "\n| setting | window | hop | look-ahead | steps | latency p50 s | p95 s | compute s / s audio | worst snap | timing gap | speed body / hands vs offline | jitter body / hands vs offline |"
    );
    println!("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|---|");
    println!(
        "| offline (windowed, DDIM-20) | 300 | - | - | 20 | - | - | - | {:.1} | {:+.3} | 1.00 / 1.00 | 1.00 / 1.00 |",
        off.snap, off.gap
    );
    let d = LiveOptions::default();
    let mut settings: Vec<(&str, LiveOptions, usize)> = vec![("default", d, 10)];
    if !quick {
        settings.extend([
            ("steps 5", d, 5),
            ("steps 20", d, 20),
            ("hop 3", LiveOptions { hop: 3, ..d }, 10),
            ("hop 12", LiveOptions { hop: 12, ..d }, 10),
            (
                "look-ahead 0",
                LiveOptions {
                    lookahead: 0,
                    crossfade: 0,
                    ..d
                },
                10,
            ),
            (
                "look-ahead 6",
                LiveOptions {
                    lookahead: 6,
                    crossfade: 6,
                    ..d
                },
                10,
            ),
            ("window 30", LiveOptions { window: 30, ..d }, 10),
            ("window 60", LiveOptions { window: 60, ..d }, 10),
        ]);
    }
    for (name, lo, steps) in &settings {
        let runs: Vec<FeedReport> = SEEDS
            .iter()
            .map(|&seed| live_feed(&model, &audio16, *lo, *steps, seed, Pace::Simulated, None))
            .collect::<Result<_, _>>()?;
        let shuffled: Vec<Array2<f32>> = SEEDS
            .iter()
            .map(|&seed| {
                live_feed(
                    &model,
                    &shuffle_chunks(&audio16, seed),
                    *lo,
                    *steps,
                    seed,
                    Pace::Simulated,
                    None,
                )
                .map(|r| r.motion)
            })
            .collect::<Result<_, _>>()?;
        let motions: Vec<Array2<f32>> = runs.iter().map(|r| r.motion.clone()).collect();
        let q = Quality::of(&audio16, &motions, &shuffled, &offline);
        let p50 = mean(runs.iter().map(|r| r.latency_quantile(0.5)));
        let p95 = runs.iter().map(|r| r.latency_quantile(0.95)).fold(0.0, f64::max);
        let cps = mean(runs.iter().map(FeedReport::compute_per_second));
        println!(
            "| {name} | {} | {} | {} | {steps} | {p50:.3} | {p95:.3} | {cps:.3} | {:.1} | {:+.3} | {:.2} / {:.2} | {:.2} / {:.2} |",
            lo.window, lo.hop, lo.lookahead, q.snap, q.gap, q.speed[0], q.speed[1], q.jitter[0], q.jitter[1]
        );
    }
    // A stall: 4 s without audio from 20 s in (a third of a shorter feed), then speech again.
    let stall = Stall {
        at: (seconds / 3.0).min(20.0),
        seconds: 4.0,
    };
    let r = live_feed(&model, &audio16, d, 10, 0, Pace::Simulated, Some(stall))?;
    let m = &r.motion;
    let (a, b) = ((stall.at * 30.0) as usize, ((stall.at + stall.seconds) * 30.0) as usize);
    let speed = |x: ndarray::ArrayView2<f32>| part_speed(x, 39, 129);
    println!(
        "\nStall of {} s at {} s (default setting, seed 0): hand speed during it {:.3} rad/s against {:.3} while speaking; worst snap {:.1} over the whole feed, {:.1} within ±1 s of the resume.",
        stall.seconds,
        stall.at,
        speed(m.slice(s![a + 15..b, ..])),
        speed(m.slice(s![..a, ..])),
        snap_ratio(m.view()),
        snap_ratio(m.slice(s![b - 30..b + 30, ..]))
    );
    // The default in real time (what an app sees on this machine).
    let rt = live_feed(&model, &audio16, d, 10, 0, Pace::RealTime, None)?;
    println!(
        "\nReal time, default setting, seed 0: latency p50 {:.3} s, p95 {:.3} s, max {:.3} s over {} chunks; compute {:.3} s per second of audio.",
        rt.latency_quantile(0.5),
        rt.latency_quantile(0.95),
        rt.latency_quantile(1.0),
        rt.latencies.len(),
        rt.compute_per_second()
    );
    Ok(())
}

fn load(p: &Path) -> Result<Vec<f32>, Box<dyn std::error::Error>> {
    Ok(s2m_core::pipeline::load_16k(&AudioInput::Path(p), Downmix::Average)?)
}

fn opts(steps: usize, seed: u64) -> GenerateOptions {
    GenerateOptions {
        sampler: SamplerKind::Ddim { eta: 0.0 },
        steps: Some(steps),
        seed,
        ..GenerateOptions::default()
    }
}

fn live_feed(
    model: &Model,
    a16: &[f32],
    lo: LiveOptions,
    steps: usize,
    seed: u64,
    pace: Pace,
    stall: Option<Stall>,
) -> Result<FeedReport, Box<dyn std::error::Error>> {
    let mut sampler = CpuSampler::new(&model.denoiser);
    Ok(feed(
        model,
        &mut sampler,
        &opts(steps, seed),
        lo,
        a16,
        CHUNK,
        pace,
        stall,
        &mut |_, _| {},
    )?)
}

fn offline_motion(
    model: &Model,
    a16: &[f32],
    seed: u64,
    shuffled: bool,
) -> Result<Array2<f32>, Box<dyn std::error::Error>> {
    let a = if shuffled {
        shuffle_chunks(a16, seed)
    } else {
        a16.to_vec()
    };
    let mut sampler = CpuSampler::new(&model.denoiser);
    let input = AudioInput::Samples {
        samples: &a,
        sample_rate: audio::SAMPLE_RATE,
    };
    let o = GenerateOptions {
        seed,
        ..GenerateOptions::default()
    };
    let m = generate(model, &input, &o, &mut sampler)?;
    Ok(m.data.index_axis(ndarray::Axis(0), 0).to_owned())
}

struct Quality {
    snap: f64,
    gap: f64,
    speed: [f64; 2],
    jitter: [f64; 2],
}

impl Quality {
    /// Worst snap over the runs, mean timing gap, and speed / jitter per part over `reference`'s.
    fn of(a16: &[f32], runs: &[Array2<f32>], shuffled: &[Array2<f32>], reference: &[Array2<f32>]) -> Self {
        let snap = runs.iter().map(|m| snap_ratio(m.view())).fold(0.0, f64::max);
        let gap = mean(
            runs.iter()
                .zip(shuffled)
                .map(|(m, ms)| timing_r(a16, m) - timing_r(a16, ms)),
        );
        let parts = [(0, 39), (39, 129)];
        let ratio = |f: &dyn Fn(ndarray::ArrayView2<f32>, usize, usize) -> f64, (lo, hi): (usize, usize)| {
            mean(runs.iter().map(|m| f(m.view(), lo, hi))) / mean(reference.iter().map(|m| f(m.view(), lo, hi)))
        };
        Self {
            snap,
            gap,
            speed: parts.map(|p| ratio(&part_speed, p)),
            jitter: parts.map(|p| ratio(&part_jitter, p)),
        }
    }
}

fn mean(v: impl Iterator<Item = f64>) -> f64 {
    let (s, n) = v.fold((0.0, 0usize), |(s, n), x| (s + x, n + 1));
    s / n as f64
}

/// Per-frame norm of x[n+1] − x[n] over all values.
fn jumps(m: ndarray::ArrayView2<f32>) -> Vec<f64> {
    (1..m.nrows())
        .map(|n| {
            m.row(n)
                .iter()
                .zip(m.row(n - 1))
                .map(|(a, b)| f64::from(a - b).powi(2))
                .sum::<f64>()
                .sqrt()
        })
        .collect()
}

/// The worst one-frame jump over the median jump of its ±15-frame neighbourhood.
fn snap_ratio(m: ndarray::ArrayView2<f32>) -> f64 {
    let d = jumps(m);
    let mut worst = 0.0f64;
    for n in 0..d.len() {
        let mut w: Vec<f64> = d[n.saturating_sub(15)..(n + 16).min(d.len())].to_vec();
        w.sort_by(f64::total_cmp);
        let k = w.len();
        let med = if k % 2 == 1 {
            w[k / 2]
        } else {
            0.5 * (w[k / 2 - 1] + w[k / 2])
        };
        if med > 0.0 {
            worst = worst.max(d[n] / med);
        } else if d[n] > 0.0 {
            return f64::INFINITY;
        }
    }
    worst
}

fn moving_mean(v: &[f64]) -> Vec<f64> {
    if v.len() < 5 {
        return v.to_vec();
    }
    v.windows(5).map(|w| w.iter().sum::<f64>() / 5.0).collect()
}

/// Pearson r of the speech's RMS per motion frame and the motion's speed, 5-frame means.
fn timing_r(a16: &[f32], m: &Array2<f32>) -> f64 {
    let frames = m.nrows();
    let rms: Vec<f64> = (0..frames)
        .map(|n| {
            let seg = &a16[(n * 16_000 / 30).min(a16.len())..((n + 1) * 16_000 / 30).min(a16.len())];
            if seg.is_empty() {
                0.0
            } else {
                (seg.iter().map(|&x| f64::from(x).powi(2)).sum::<f64>() / seg.len() as f64).sqrt()
            }
        })
        .collect();
    let mut sp = jumps(m.view());
    if let Some(&first) = sp.first() {
        sp.insert(0, first);
    }
    let (e, v) = (moving_mean(&rms), moving_mean(&sp));
    let (me, mv) = (mean(e.iter().copied()), mean(v.iter().copied()));
    let cov: f64 = e.iter().zip(&v).map(|(a, b)| (a - me) * (b - mv)).sum();
    let (se, sv) = (
        e.iter().map(|a| (a - me).powi(2)).sum::<f64>().sqrt(),
        v.iter().map(|b| (b - mv).powi(2)).sum::<f64>().sqrt(),
    );
    cov / (se * sv)
}

/// The audio with its 1 s chunks in a random order, none left in place (seeded).
fn shuffle_chunks(a16: &[f32], seed: u64) -> Vec<f32> {
    let parts: Vec<&[f32]> = a16.chunks(16_000).collect();
    let mut state = seed.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut next = move || {
        state = state
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        (state >> 33) as usize
    };
    loop {
        let mut p: Vec<usize> = (0..parts.len()).collect();
        for i in (1..p.len()).rev() {
            p.swap(i, next() % (i + 1));
        }
        if p.iter().enumerate().all(|(i, &j)| i != j) {
            return p.iter().flat_map(|&i| parts[i].iter().copied()).collect();
        }
    }
}

/// Mean |x[n+1] − x[n]|·30 over values lo..hi (rad/s).
fn part_speed(m: ndarray::ArrayView2<f32>, lo: usize, hi: usize) -> f64 {
    let x = m.slice(s![.., lo..hi]);
    let d1: f64 = (1..x.nrows())
        .map(|n| {
            x.row(n)
                .iter()
                .zip(x.row(n - 1))
                .map(|(a, b)| f64::from((a - b).abs()))
                .sum::<f64>()
        })
        .sum();
    30.0 * d1 / ((x.nrows() - 1) * (hi - lo)) as f64
}

/// Mean |x[n+2] − 2x[n+1] + x[n]| / mean |x[n+1] − x[n]| over values lo..hi.
fn part_jitter(m: ndarray::ArrayView2<f32>, lo: usize, hi: usize) -> f64 {
    let x = m.slice(s![.., lo..hi]);
    let d2: f64 = (2..x.nrows())
        .map(|n| {
            x.row(n)
                .iter()
                .zip(x.row(n - 1))
                .zip(x.row(n - 2))
                .map(|((a, b), c)| f64::from((a - 2.0 * b + c).abs()))
                .sum::<f64>()
        })
        .sum();
    let d2 = d2 / ((x.nrows() - 2) * (hi - lo)) as f64;
    d2 / (part_speed(m, lo, hi) / 30.0)
}
