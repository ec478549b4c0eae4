//! Feeding a recording to a [`LiveStreamer`] as a microphone would, and measuring latency:
//! what `examples/live.rs` and `benches/live.rs` share. Behind the `testing` feature, like
//! [`crate::testing`]: not part of an inference build.
//!
//! Latency of a chunk: from the moment it is pushed (its audio has all arrived: chunk i of
//! `n` samples is pushed at `(i + 1)·n / 16000` s after the stream's start) to the moment the
//! last motion frame whose first sample lies in the chunk is returned. Two clocks:
//! - [`Pace::RealTime`]: the feeder sleeps until each chunk's arrival time and reads the wall
//!   clock (what an app sees, on this machine, with whatever else runs on it);
//! - [`Pace::Simulated`]: no sleeping; each push's compute time is measured and laid on a
//!   virtual clock (a push starts at its chunk's arrival or when the previous push finished,
//!   whichever is later), which is what a dedicated worker thread would see — minutes of
//!   audio are measured in seconds.

use std::time::{Duration, Instant};

use ndarray::{Array2, Axis};

use crate::diffusion::Sampler;
use crate::error::Result;
use crate::live::{LiveOptions, LiveStreamer};
use crate::model::Model;
use crate::options::GenerateOptions;
use crate::windowed::{MotionChunk, collect};

/// Which clock a feed runs on (module docs).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Pace {
    RealTime,
    Simulated,
}

/// A stall in a feed: `seconds` of no audio from `at` seconds into the recording, during which
/// the feeder advances the stream with [`LiveStreamer::push_silence`] chunk by chunk.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Stall {
    pub at: f64,
    pub seconds: f64,
}

/// What a feed measured.
#[derive(Debug)]
pub struct FeedReport {
    /// Per chunk with a frame starting in it: latency in seconds (module docs).
    pub latencies: Vec<f64>,
    /// Seconds spent inside `push`/`push_silence`/`finish`.
    pub compute: f64,
    /// Seconds of audio fed (stalls included).
    pub audio: f64,
    /// The motion of sample 0, `[frames, 129]`, denormalised.
    pub motion: Array2<f32>,
    /// The 16 kHz audio the motion was made from (stalls as zeros), for quality metrics.
    pub audio_16k: Vec<f32>,
}

impl FeedReport {
    /// The q-quantile (0..=1) of the latencies (nearest rank), seconds; NaN when none.
    pub fn latency_quantile(&self, q: f64) -> f64 {
        let mut v = self.latencies.clone();
        if v.is_empty() {
            return f64::NAN;
        }
        v.sort_by(f64::total_cmp);
        let i = ((q * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1;
        v[i]
    }

    /// Compute seconds per second of audio.
    pub fn compute_per_second(&self) -> f64 {
        self.compute / self.audio
    }
}

/// Feed `audio_16k` to a live streamer in chunks of `chunk` samples on `pace`'s clock, with an
/// optional stall, calling `progress(seconds fed, frames out)` after every push.
#[allow(clippy::too_many_arguments)]
pub fn feed(
    model: &Model,
    sampler: &mut dyn Sampler,
    opts: &GenerateOptions,
    live: LiveOptions,
    audio_16k: &[f32],
    chunk: usize,
    pace: Pace,
    stall: Option<Stall>,
    progress: &mut dyn FnMut(f64, usize),
) -> Result<FeedReport> {
    let sr = f64::from(crate::audio::SAMPLE_RATE);
    let fps = model.config.motion.fps as usize;
    let mut st = LiveStreamer::new(model, opts, live)?;
    // The fed signal, stall included: (samples or None for silence) per chunk.
    let stall_at = stall.map(|s| ((s.at * sr) as usize).min(audio_16k.len()));
    let stall_len = stall.map_or(0, |s| (s.seconds * sr) as usize);
    let mut pieces: Vec<Option<&[f32]>> = Vec::new();
    let (head, tail) = audio_16k.split_at(stall_at.unwrap_or(audio_16k.len()));
    pieces.extend(head.chunks(chunk).map(Some));
    pieces.extend(std::iter::repeat_n(None, stall_len.div_ceil(chunk)));
    pieces.extend(tail.chunks(chunk).map(Some));
    let mut fed: Vec<f32> = Vec::with_capacity(audio_16k.len() + stall_len);
    let mut chunks: Vec<MotionChunk> = Vec::new();
    // Return time of every frame, seconds on the feed's clock.
    let mut returned: Vec<f64> = Vec::new();
    let mut arrivals: Vec<(u64, u64, f64)> = Vec::new(); // (first sample, end sample, arrival)
    let (t0, mut busy_until, mut compute) = (Instant::now(), 0.0f64, 0.0f64);
    let mut silence_left = stall_len;
    for piece in &pieces {
        let n = piece.map_or(chunk.min(silence_left), <[f32]>::len);
        silence_left -= if piece.is_none() { n } else { 0 };
        let first = fed.len() as u64;
        match piece {
            Some(p) => fed.extend_from_slice(p),
            None => fed.extend(std::iter::repeat_n(0.0, n)),
        }
        let arrival = fed.len() as f64 / sr;
        arrivals.push((first, fed.len() as u64, arrival));
        if pace == Pace::RealTime {
            let wait = arrival - t0.elapsed().as_secs_f64();
            if wait > 0.0 {
                std::thread::sleep(Duration::from_secs_f64(wait));
            }
        }
        let before = chunks.len();
        let t = Instant::now();
        let mut emit = |c: MotionChunk| {
            chunks.push(c);
            Ok(())
        };
        match piece {
            Some(p) => st.push(p, sampler, &mut emit)?,
            None => st.push_silence(n, sampler, &mut emit)?,
        }
        let d = t.elapsed().as_secs_f64();
        compute += d;
        let done = match pace {
            Pace::RealTime => t0.elapsed().as_secs_f64(),
            Pace::Simulated => {
                busy_until = busy_until.max(arrival) + d;
                busy_until
            }
        };
        for c in &chunks[before..] {
            returned.extend(std::iter::repeat_n(done, c.data.dim().1));
        }
        progress(arrival, st.emitted());
    }
    let before = chunks.len();
    let t = Instant::now();
    st.finish(sampler, &mut |c| {
        chunks.push(c);
        Ok(())
    })?;
    compute += t.elapsed().as_secs_f64();
    let end = match pace {
        Pace::RealTime => t0.elapsed().as_secs_f64(),
        Pace::Simulated => busy_until.max(fed.len() as f64 / sr) + t.elapsed().as_secs_f64(),
    };
    for c in &chunks[before..] {
        returned.extend(std::iter::repeat_n(end, c.data.dim().1));
    }
    // Per chunk: the last frame whose first sample lies in it.
    let sample_of = |f: usize| (f as u128 * sr as u128 / fps as u128) as u64;
    let mut latencies = Vec::new();
    let mut f = 0usize;
    for &(a, b, arrival) in &arrivals {
        let mut last = None;
        while f < returned.len() && sample_of(f) < b {
            if sample_of(f) >= a {
                last = Some(f);
            }
            f += 1;
        }
        if let Some(l) = last {
            latencies.push(returned[l] - arrival);
        }
    }
    let motion = collect(&chunks, opts.num_samples, model.config.motion.dim)
        .index_axis(Axis(0), 0)
        .to_owned();
    Ok(FeedReport {
        latencies,
        compute,
        audio: fed.len() as f64 / sr,
        motion,
        audio_16k: fed,
    })
}
