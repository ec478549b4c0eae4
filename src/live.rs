//! Live mode through the facade: [`Generator::live`] gives a [`LiveStream`] that takes audio at
//! any rate in small chunks (a microphone, a TTS engine) and returns motion frames within a
//! fraction of a second of the speech (`s2m_core::live`; latency and quality in BENCHMARKS.md
//! "Live mode"). Like [`crate::Stream`] it owns what it needs (the generator's model and
//! device, shared), is `Send + 'static`, and runs on a worker thread.

use std::sync::Arc;

use s2m_core::audio::{SAMPLE_RATE, StreamingResampler};
use s2m_core::live::{LiveOptions, LiveStreamer};
use s2m_core::pipeline::{GenerateOptions, Model};
use s2m_core::windowed::{MotionChunk, SampledWindow};

use crate::{Generator, Result, SharedSampler};

/// A live generation (see the module docs); made by [`Generator::live`].
pub struct LiveStream {
    live: LiveStreamer<Arc<Model>>,
    resampler: StreamingResampler,
    sampler: SharedSampler,
    rate: u32,
    buf: Vec<f32>,
}

impl std::fmt::Debug for LiveStream {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LiveStream")
            .field("emitted_frames", &self.live.emitted())
            .field("options", &self.live.options())
            .finish()
    }
}

impl Generator {
    /// Start a live generation: push mono audio at `sample_rate` as it arrives, get motion
    /// frames back every `live.hop` frames, `live.lookahead` frames behind the audio.
    /// `opts` gives the sampler, steps, guidance, seed and samples (`opts.window` does not
    /// apply); live mode is meant for few steps (`steps: Some(10)`, BENCHMARKS.md).
    pub fn live(&mut self, opts: &GenerateOptions, live: LiveOptions, sample_rate: u32) -> Result<LiveStream> {
        Ok(LiveStream {
            live: LiveStreamer::new(self.shared_model(), opts, live)?,
            resampler: StreamingResampler::new(sample_rate, SAMPLE_RATE)?,
            sampler: self.sampler(),
            rate: sample_rate,
            buf: Vec::new(),
        })
    }
}

impl LiveStream {
    /// Push mono samples at the stream's rate; returns the motion frames that became final
    /// (in order; often none, at most a few hops' worth).
    pub fn push(&mut self, samples: &[f32]) -> Result<Vec<MotionChunk>> {
        self.buf.clear();
        self.resampler.push(samples, &mut self.buf);
        let buf = std::mem::take(&mut self.buf);
        let mut out = Vec::new();
        let r = self.live.push(&buf, &mut self.sampler, &mut |c| {
            out.push(c);
            Ok(())
        });
        self.buf = buf;
        r?;
        Ok(out)
    }

    /// No audio came for `seconds` (the speaker paused, the TTS is between sentences): the
    /// figure keeps moving calmly in the last speech's style and resumes without a jump.
    pub fn push_silence(&mut self, seconds: f64) -> Result<Vec<MotionChunk>> {
        let n = (seconds.max(0.0) * f64::from(self.rate)) as usize;
        let zeros = vec![0.0f32; n.min(self.rate as usize)];
        let mut out = Vec::new();
        let mut left = n;
        while left > 0 {
            let k = left.min(zeros.len());
            out.extend(self.push(&zeros[..k])?);
            left -= k;
        }
        Ok(out)
    }

    /// The audio has ended: the frames still held back (the look-ahead).
    pub fn finish(self) -> Result<Vec<MotionChunk>> {
        Ok(self.finish_with_windows()?.0)
    }

    /// [`LiveStream::finish`], also returning the windows kept since
    /// [`LiveStream::record_windows`] (none if it was not called).
    pub fn finish_with_windows(mut self) -> Result<(Vec<MotionChunk>, Vec<SampledWindow>)> {
        self.buf.clear();
        self.resampler.finish(&mut self.buf);
        let buf = std::mem::take(&mut self.buf);
        let mut out = Vec::new();
        let mut emit = |c| {
            out.push(c);
            Ok(())
        };
        self.live.push(&buf, &mut self.sampler, &mut emit)?;
        self.live.finish(&mut self.sampler, &mut emit)?;
        let windows = self.live.record_windows();
        Ok((out, windows))
    }

    /// Keep every sampled window's frames and prosody vector from now on, returning those kept
    /// so far (`s2m_core::live::LiveStreamer::record_windows`; off by default).
    pub fn record_windows(&mut self) -> Vec<SampledWindow> {
        self.live.record_windows()
    }

    /// Motion frames handed out so far.
    pub fn emitted_frames(&self) -> usize {
        self.live.emitted()
    }

    /// The live settings.
    pub fn options(&self) -> LiveOptions {
        self.live.options()
    }
}
