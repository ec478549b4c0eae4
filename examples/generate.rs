//! Generate motion from an audio file through the streaming API and print per-joint ranges.
//!
//! ```text
//! cargo run --release --example generate -- speech.wav [--model M.safetensors] [--steps K]
//!                                             [--window FRAMES] [--device cpu|gpu|auto]
//! ```
//!
//! The audio is decoded as a stream (any of WAV, FLAC, MP3, OGG/Vorbis), pushed to a
//! [`s2m::Stream`] one second at a time, and every finished motion chunk only updates the
//! running per-joint ranges, so memory stays flat however long the file is; the last line
//! reports the process's peak resident memory (Linux).

use std::process::ExitCode;

use s2m::core::audio::{SAMPLE_RATE, Stream16k};
use s2m::{Device, Downmix, GenerateOptions, Generator, Model, MotionChunk, SamplerKind, WindowOptions};

fn main() -> ExitCode {
    match run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("generate: error: {e}");
            ExitCode::FAILURE
        }
    }
}

fn run() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let (mut audio, mut model, mut steps, mut window, mut device) = (None, None, None, None, Device::Auto);
    while let Some(a) = args.next() {
        let mut value = || args.next().ok_or_else(|| format!("{a} needs a value"));
        match a.as_str() {
            "--model" => model = Some(value()?),
            "--steps" => steps = Some(value()?.parse()?),
            "--window" => window = Some(value()?.parse()?),
            "--device" => {
                device = match value()?.as_str() {
                    "cpu" => Device::Cpu,
                    "gpu" => Device::Gpu,
                    _ => Device::Auto,
                }
            }
            _ if audio.is_none() => audio = Some(a),
            _ => return Err(format!("unexpected argument {a}").into()),
        }
    }
    let audio = audio.ok_or("usage: generate AUDIO [--model M] [--steps K] [--window FRAMES] [--device D]")?;
    let model = match model {
        Some(m) => Model::load(m)?,
        None => s2m::bundled_model()?,
    };
    let names = model.config.motion.joint_names.clone();
    let opts = GenerateOptions {
        sampler: SamplerKind::Ddim { eta: 0.0 },
        steps, // None: the library's default (DEFAULT_DDIM_STEPS)
        window: WindowOptions {
            window,
            overlap: window.map_or(30, |w: usize| (w / 4).max(2)),
            crossfade: window.map_or(15, |w: usize| (w / 8).max(1)),
        },
        ..GenerateOptions::default()
    };
    let mut generator = Generator::new(model, device)?;
    eprintln!("sampling on {}", generator.backend_description());
    // The file is already resampled to 16 kHz by the decoder stream.
    let mut source = Stream16k::open(audio.as_ref(), Downmix::Average)?;
    let mut stream = generator.stream(&opts, SAMPLE_RATE)?;
    let joints = names.len();
    let mut lo = vec![f32::INFINITY; joints * 3];
    let mut hi = vec![f32::NEG_INFINITY; joints * 3];
    let mut frames = 0usize;
    let mut update = |chunks: Vec<MotionChunk>| {
        for c in chunks {
            for row in c.data.index_axis(ndarray::Axis(0), 0).rows() {
                for (i, &v) in row.iter().enumerate() {
                    lo[i] = lo[i].min(v);
                    hi[i] = hi[i].max(v);
                }
            }
            frames += c.data.dim().1;
        }
    };
    let mut buf = Vec::with_capacity(SAMPLE_RATE as usize);
    loop {
        buf.clear();
        if source.next_chunk(&mut buf, SAMPLE_RATE as usize)? == 0 {
            break;
        }
        update(stream.push(&buf)?);
    }
    update(stream.finish()?);
    println!("{frames} frames ({:.1} s at 30 fps)", frames as f64 / 30.0);
    println!(
        "{:<16} {:>24} {:>24} {:>24}",
        "joint", "x range (rad)", "y range (rad)", "z range (rad)"
    );
    for (j, name) in names.iter().enumerate() {
        let r = |k: usize| format!("{:+.3} .. {:+.3}", lo[3 * j + k], hi[3 * j + k]);
        println!("{name:<16} {:>24} {:>24} {:>24}", r(0), r(1), r(2));
    }
    if let Some(kb) = peak_rss_kib() {
        println!("peak memory: {kb} KiB");
    }
    Ok(())
}

/// Peak resident set size (`VmHWM` of /proc/self/status), Linux only.
fn peak_rss_kib() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    line.split_whitespace().nth(1)?.parse().ok()
}
