//! Live mode through the facade (`s2m::LiveStream`): owned and `Send`, on a worker thread it
//! gives exactly s2m-core's `LiveStreamer` result; on the GPU the same motion as on the CPU.

use std::sync::mpsc;

use s2m::core::diffusion::CpuSampler;
use s2m::core::live::LiveStreamer;
use s2m::core::testing::assert_nmse;
use s2m::core::windowed::collect;
use s2m::{Device, GenerateOptions, Generator, LiveOptions, LiveStream, MotionChunk};

use super::{GPU_VS_CPU_NMSE, model, require_gpu};

fn speech(n: usize) -> Vec<f32> {
    (0..n)
        .map(|i| {
            let t = i as f32 / 16_000.0;
            (0.5 + 0.5 * (std::f32::consts::TAU * 3.0 * t).sin()) * 0.3 * (std::f32::consts::TAU * 150.0 * t).sin()
        })
        .collect()
}

fn live() -> LiveOptions {
    LiveOptions {
        window: 30,
        hop: 4,
        lookahead: 2,
        crossfade: 2,
        context: 40,
        prosody_every: 10,
        ..LiveOptions::default()
    }
}

fn opts() -> GenerateOptions {
    GenerateOptions {
        steps: Some(4),
        seed: 3,
        ..GenerateOptions::default()
    }
}

/// A live stream is `Send + 'static`: it can be moved to a worker thread.
#[test]
fn live_streams_can_move_to_other_threads() {
    fn assert_send<T: Send + 'static>() {}
    assert_send::<LiveStream>();
}

/// 2 s pushed in 20 ms chunks on a worker thread, chunks sent to the main thread as they come:
/// exactly (bit for bit) the frames of s2m-core's `LiveStreamer` on the same audio.
#[test]
fn a_live_stream_on_a_worker_thread_equals_the_core_streamer() {
    let audio = speech(32_000);
    let mut g = Generator::new(model(), Device::Cpu).unwrap();
    let mut stream = g.live(&opts(), live(), 16_000).unwrap();
    let (tx, rx) = mpsc::channel::<MotionChunk>();
    let feed = audio.clone();
    let worker = std::thread::spawn(move || -> s2m::Result<()> {
        for piece in feed.chunks(320) {
            for c in stream.push(piece)? {
                tx.send(c).expect("main thread");
            }
        }
        for c in stream.finish()? {
            tx.send(c).expect("main thread");
        }
        Ok(())
    });
    let got: Vec<MotionChunk> = rx.iter().collect();
    worker.join().unwrap().unwrap();
    let m = model();
    let mut core = LiveStreamer::new(&m, &opts(), live()).unwrap();
    let mut sampler = CpuSampler::new(&m.denoiser);
    let mut want = Vec::new();
    for piece in audio.chunks(320) {
        core.push(piece, &mut sampler, &mut |c| {
            want.push(c);
            Ok(())
        })
        .unwrap();
    }
    core.finish(&mut sampler, &mut |c| {
        want.push(c);
        Ok(())
    })
    .unwrap();
    assert_eq!(collect(&got, 1, 129), collect(&want, 1, 129));
    assert_eq!(got.iter().map(|c| c.data.dim().1).sum::<usize>(), 60);
}

/// The live stream on the GPU (lavapipe) gives the CPU's motion (NMSE, the facade's GPU bar).
#[test]
#[ignore = "needs a GPU adapter (run with --include-ignored)"]
fn a_live_stream_on_the_gpu_matches_the_cpu() {
    require_gpu("a_live_stream_on_the_gpu_matches_the_cpu");
    let audio = speech(24_000);
    let run = |device| {
        let mut g = Generator::new(model(), device).unwrap();
        let mut s = g.live(&opts(), live(), 16_000).unwrap();
        let mut chunks = Vec::new();
        for piece in audio.chunks(640) {
            chunks.extend(s.push(piece).unwrap());
        }
        chunks.extend(s.finish().unwrap());
        collect(&chunks, 1, 129)
    };
    let (gpu, cpu) = (run(Device::Gpu), run(Device::Cpu));
    assert_nmse(
        "live GPU vs CPU",
        gpu.as_slice().unwrap(),
        cpu.as_slice().unwrap(),
        &[1, 45, 129],
        GPU_VS_CPU_NMSE,
    );
}
