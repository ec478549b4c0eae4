//! Live mode: feed a recording to a live stream at real-time pace, as a microphone or a TTS
//! engine would, and print the latency of the motion.
//!
//! ```text
//! cargo run --release --example live -- assets/hello.wav [--model M.safetensors]
//!                                        [--chunk-ms 40] [--loop SECONDS] [--steps 10]
//! ```
//!
//! Every `--chunk-ms` of audio is pushed when it has "arrived" (the feeder sleeps until then);
//! the motion frames come back continuously, a progress line shows how far it got, and the
//! last lines give the latency percentiles (from a chunk's push to the return of the motion
//! for its audio) and the compute per second of audio. `--loop S` repeats the file to S
//! seconds (`--loop 60` for a one-minute feed).
//!
//! To drive it from a live source instead, keep a `LiveStreamer` (and its sampler) on a worker
//! thread and push what the source delivers:
//!
//! ```text
//! let mut live = LiveStreamer::new(&model, &opts, LiveOptions::default())?;
//! let mut sampler = CpuSampler::new(&model.denoiser);
//! // In the microphone / TTS callback's thread (samples resampled to 16 kHz mono):
//! live.push(&samples_16k, &mut sampler, &mut |chunk| { to_game_loop.send(chunk)?; Ok(()) })?;
//! // When the source goes quiet for a while, keep the figure alive:
//! live.push_silence(samples_of_the_gap, &mut sampler, &mut emit)?;
//! ```

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

use s2m::core::audio::Downmix;
use s2m::core::diffusion::{CpuSampler, SamplerKind};
use s2m::core::live::LiveOptions;
use s2m::core::live_feed::{Pace, feed};
use s2m::core::pipeline::{AudioInput, GenerateOptions, Model, load_16k};

fn main() -> ExitCode {
    match run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("live: error: {e}");
            ExitCode::FAILURE
        }
    }
}

fn run() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let (mut audio, mut model, mut chunk_ms, mut looped, mut steps) = (None, None, 40usize, None::<f64>, 10usize);
    while let Some(a) = args.next() {
        let mut value = || args.next().ok_or_else(|| format!("{a} needs a value"));
        match a.as_str() {
            "--model" => model = Some(value()?),
            "--chunk-ms" => chunk_ms = value()?.parse()?,
            "--loop" => looped = Some(value()?.parse()?),
            "--steps" => steps = value()?.parse()?,
            _ if audio.is_none() => audio = Some(PathBuf::from(a)),
            _ => return Err(format!("unexpected argument {a}").into()),
        }
    }
    let audio = audio.ok_or("usage: live AUDIO [--model M] [--chunk-ms 40] [--loop SECONDS] [--steps 10]")?;
    if !(1..=1000).contains(&chunk_ms) {
        return Err("--chunk-ms must be 1..=1000".into());
    }
    let model = Model::load(model.map_or_else(
        || PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("assets/models/s2m-demo.safetensors"),
        PathBuf::from,
    ))?;
    let mut a16 = load_16k(&AudioInput::Path(&audio), Downmix::Average)?;
    if let Some(s) = looped {
        let n = (s * 16_000.0) as usize;
        a16 = a16.iter().copied().cycle().take(n).collect();
    }
    let opts = GenerateOptions {
        sampler: SamplerKind::Ddim { eta: 0.0 },
        steps: Some(steps),
        ..GenerateOptions::default()
    };
    let live = LiveOptions::for_model(&model);
    let mut sampler = CpuSampler::new(&model.denoiser);
    let total = a16.len() as f64 / 16_000.0;
    let mut err = std::io::stderr();
    let report = feed(
        &model,
        &mut sampler,
        &opts,
        live,
        &a16,
        chunk_ms * 16,
        Pace::RealTime,
        None,
        &mut |fed, frames| {
            let _ = write!(
                err,
                "\rlive: {fed:5.1} / {total:.1} s of audio pushed, {frames:5} frames out"
            );
        },
    )?;
    eprintln!();
    println!(
        "{} frames from {:.1} s of audio in {chunk_ms} ms chunks (window {} frames, hop {}, look-ahead {}, DDIM-{steps})",
        report.motion.nrows(),
        report.audio,
        live.window,
        live.hop,
        live.lookahead
    );
    println!(
        "latency: p50 {:.3} s, p95 {:.3} s, max {:.3} s over {} chunks",
        report.latency_quantile(0.5),
        report.latency_quantile(0.95),
        report.latency_quantile(1.0),
        report.latencies.len()
    );
    println!(
        "compute: {:.3} s of CPU wall time per second of audio",
        report.compute_per_second()
    );
    Ok(())
}
