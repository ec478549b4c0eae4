//! Windowed generation through the facade: audio longer than one window, seams, streaming,
//! cancellation.

use std::ops::ControlFlow;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};

use ndarray::{Array3, s};
use s2m::core::Error as CoreError;
use s2m::core::diffusion::CpuSampler;
use s2m::core::diffusion::SamplerKind;
use s2m::core::pipeline::{AudioInput, GenerateOptions, Model};
use s2m::core::testing::{Tolerance, fixtures_dir};
use s2m::core::windowed::{Progress, Streamer, WindowOptions};
use s2m::{Device, Generator};

fn tiny() -> Model {
    Model::load(fixtures_dir().join("model_tiny.safetensors")).expect("load the fixture model")
}

/// `secs` seconds of 16 kHz speech: assets/hello.wav repeated.
fn speech(secs: f64) -> Vec<f32> {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("assets/hello.wav");
    let hello = s2m::core::pipeline::load_16k(&AudioInput::Path(&path), Default::default()).expect("hello.wav");
    let n = (secs * 16_000.0) as usize;
    hello.iter().copied().cycle().take(n).collect()
}

fn ddim(steps: usize) -> GenerateOptions {
    GenerateOptions {
        sampler: SamplerKind::Ddim { eta: 0.0 },
        steps: Some(steps),
        seed: 5,
        ..GenerateOptions::default()
    }
}

#[test]
fn audio_that_fits_one_window_is_unchanged_by_the_windowing_code() {
    // `generate` samples short audio in one call, without the windowing code; the `Streamer`
    // fed the same audio in pieces (its `finish` samples the one window) must give the same
    // motion bit for bit, whatever window settings it fits under.
    let model = tiny();
    let audio = speech(1.5); // 45 frames < 50 <= 64
    let input = AudioInput::Samples {
        samples: &audio,
        sample_rate: 16_000,
    };
    let mut sampler = CpuSampler::new(&model.denoiser);
    let whole = s2m::core::pipeline::generate(&model, &input, &ddim(4), &mut sampler).unwrap();
    assert_eq!(whole.frames(), 45);
    assert_eq!(whole.windows.len(), 1);
    assert_eq!((whole.windows[0].start, whole.windows[0].end), (0, 45));
    assert_eq!(whole.windows[0].prosody, whole.prosody);
    for window in [None, Some(50)] {
        let opts = GenerateOptions {
            window: WindowOptions {
                window,
                overlap: 10,
                crossfade: 4,
            },
            ..ddim(4)
        };
        let mut streamer = Streamer::new(&model, &opts).unwrap();
        let mut chunks = Vec::new();
        for piece in audio.chunks(7001) {
            streamer
                .push(piece, &mut sampler, &mut |c| {
                    chunks.push(c);
                    Ok(())
                })
                .unwrap();
        }
        assert!(
            chunks.is_empty(),
            "{window:?}: a window was sampled before the audio ended"
        );
        streamer
            .finish(&mut sampler, &mut |c| {
                chunks.push(c);
                Ok(())
            })
            .unwrap();
        let streamed = s2m::core::windowed::collect(&chunks, 1, 129);
        assert_eq!(streamed, whole.data, "{window:?}");
    }
}

#[test]
fn long_audio_is_generated_in_windows_and_streaming_gives_the_same_motion() {
    let model = tiny();
    let audio = speech(9.0); // 270 frames: 1 + ceil((270 - 64) / 48) = 6 windows of 64
    let opts = GenerateOptions {
        num_samples: 2,
        window: WindowOptions {
            window: Some(64),
            overlap: 16,
            crossfade: 6,
        },
        ..ddim(3)
    };
    let windows = Arc::new(AtomicUsize::new(0));
    let seen = Arc::clone(&windows);
    let observed = GenerateOptions {
        observer: Some(Arc::new(move |p: &Progress| {
            assert_eq!(p.windows, Some(6));
            seen.fetch_max(p.window + 1, Ordering::SeqCst);
            ControlFlow::Continue(())
        })),
        ..opts.clone()
    };
    let mut g = Generator::new(model, Device::Cpu).unwrap();
    let input = AudioInput::Samples {
        samples: &audio,
        sample_rate: 16_000,
    };
    let whole = g.generate(&input, &observed).unwrap();
    assert_eq!(whole.data.dim(), (2, 270, 129));
    assert_eq!(windows.load(Ordering::SeqCst), 6, "windows observed");
    assert!(whole.data.iter().all(|v| v.is_finite()));
    // The two samples differ (their own noise in every window).
    assert_ne!(whole.data.slice(s![0, .., ..]), whole.data.slice(s![1, .., ..]));

    // Streaming the same audio in uneven chunks gives exactly the same frames, in order.
    let mut stream = g.stream(&opts, 16_000).unwrap();
    let mut chunks = Vec::new();
    for piece in audio.chunks(7_777) {
        chunks.extend(stream.push(piece).unwrap());
    }
    chunks.extend(stream.finish().unwrap());
    assert!(chunks.len() >= 6, "{} chunks", chunks.len());
    let mut next = 0;
    for c in &chunks {
        assert_eq!(c.start, next, "chunks are contiguous");
        next += c.data.dim().1;
    }
    let streamed = s2m::core::windowed::collect(&chunks, 2, 129);
    assert_eq!(streamed, whole.data, "streamed motion differs from generate()");
}

#[test]
fn a_stream_at_another_sample_rate_is_resampled() {
    let audio16 = speech(3.0);
    // 48 kHz by zero-order hold is fine for the length check; the content is speech-like.
    let audio48: Vec<f32> = audio16.iter().flat_map(|&v| [v, v, v]).collect();
    let mut g = Generator::new(tiny(), Device::Cpu).unwrap();
    let opts = GenerateOptions {
        window: WindowOptions {
            window: Some(40),
            overlap: 10,
            crossfade: 4,
        },
        ..ddim(2)
    };
    let mut stream = g.stream(&opts, 48_000).unwrap();
    let mut frames = 0;
    for piece in audio48.chunks(4_800) {
        frames += stream
            .push(piece)
            .unwrap()
            .iter()
            .map(|c| c.data.dim().1)
            .sum::<usize>();
    }
    frames += stream.finish().unwrap().iter().map(|c| c.data.dim().1).sum::<usize>();
    assert_eq!(frames, 90);
}

#[test]
fn cancelling_stops_the_generation_with_a_cancelled_error() {
    let audio = speech(6.0);
    let calls = Arc::new(AtomicUsize::new(0));
    let c = Arc::clone(&calls);
    let opts = GenerateOptions {
        window: WindowOptions {
            window: Some(64),
            overlap: 16,
            crossfade: 6,
        },
        observer: Some(Arc::new(move |p: &Progress| {
            c.fetch_add(1, Ordering::SeqCst);
            if p.window == 1 && p.step == 2 {
                ControlFlow::Break(())
            } else {
                ControlFlow::Continue(())
            }
        })),
        ..ddim(4)
    };
    let mut g = Generator::new(tiny(), Device::Cpu).unwrap();
    let e = g
        .generate(
            &AudioInput::Samples {
                samples: &audio,
                sample_rate: 16_000,
            },
            &opts,
        )
        .expect_err("cancelled");
    assert!(matches!(e, s2m::Error::Core(CoreError::Cancelled(_))), "{e}");
    assert_eq!(calls.load(Ordering::SeqCst), 4 + 2, "no step after the cancel");
}

#[test]
fn bad_window_settings_are_refused_before_any_work() {
    let mut g = Generator::new(tiny(), Device::Cpu).unwrap();
    let audio = speech(1.0);
    let input = AudioInput::Samples {
        samples: &audio,
        sample_rate: 16_000,
    };
    for (window, overlap, crossfade) in [(Some(65), 16, 4), (Some(1), 0, 0), (Some(32), 32, 4), (None, 10, 10)] {
        let opts = GenerateOptions {
            window: WindowOptions {
                window,
                overlap,
                crossfade,
            },
            ..ddim(2)
        };
        let e = g.generate(&input, &opts).expect_err("must fail");
        assert!(matches!(e, s2m::Error::Core(CoreError::InvalidArgument(_))), "{e}");
    }
}

/// Spy sampler slope (per frame) and boundary jump (normalised units; see [`SeamSpy`]).
const SPY_SLOPE: f64 = 0.01;
const SPY_JUMP: f64 = 0.02;

/// What one sampling call (one window) was given and what the spy returned.
struct SpyCall {
    frames: usize,
    prosody: ndarray::Array2<f32>,
    /// `req.inpaint`'s known frames and their forward noise, `[B, P, 129]`.
    inpaint: Option<(Array3<f32>, Array3<f32>)>,
    /// What the spy returned (the window's normalised x0).
    x0: Array3<f32>,
}

/// A sampler that records every request and returns a deterministic, model-like x0 (no
/// denoiser runs). Value d of frame i of sample b, with `σ_d = 1 + d/129`, `β_b = 0.1·b`:
/// - no inpainting: `σ_d·(SPY_SLOPE·i + β_b)`, a ramp;
/// - P inpainted frames: the known frames as given for `i < P`, then the ramp continued from
///   the last known frame plus a jump `σ_d·SPY_JUMP` (a weak model's pinned/free boundary):
///   `known[P-1] + σ_d·(SPY_SLOPE·(i - P + 1) + SPY_JUMP)`.
///
/// So with correct seams the emitted motion is one ramp through every window, bent only by
/// the jumps, each spread by the crossfade over C + 1 frame steps.
#[derive(Default)]
struct SeamSpy {
    calls: Vec<SpyCall>,
}

impl s2m::core::diffusion::Sampler for SeamSpy {
    fn sample(&mut self, req: &s2m::core::diffusion::SampleRequest<'_>) -> s2m::core::Result<Array3<f32>> {
        let (b, n, dim) = (req.batch(), req.frames, 129);
        let sigma = |d: usize| 1.0 + d as f64 / 129.0;
        let mut x0 = Array3::<f32>::zeros((b, n, dim));
        let known = req.inpaint.map(|p| p.known).filter(|k| k.shape()[1] > 0);
        for ((s, i, d), v) in x0.indexed_iter_mut() {
            *v = match &known {
                Some(k) if i < k.shape()[1] => k[[s, i, d]],
                Some(k) => {
                    let p = k.shape()[1];
                    (f64::from(k[[s, p - 1, d]]) + sigma(d) * (SPY_SLOPE * (i - p + 1) as f64 + SPY_JUMP)) as f32
                }
                None => (sigma(d) * (SPY_SLOPE * i as f64 + 0.1 * s as f64)) as f32,
            };
        }
        self.calls.push(SpyCall {
            frames: n,
            prosody: req.prosody.to_owned(),
            inpaint: req.inpaint.map(|p| (p.known.to_owned(), p.eps.to_owned())),
            x0: x0.clone(),
        });
        Ok(x0)
    }
}

/// The window layout of the module docs (`s2m::core::windowed`), computed here on its own:
/// window 0 is `[0, W)`, window k starts at `min(end_{k-1} - O, N - W)`.
fn window_layout(n: usize, w: usize, o: usize) -> Vec<(usize, usize)> {
    let mut out = vec![(0, w.min(n))];
    while out.last().unwrap().1 < n {
        let end = out.last().unwrap().1;
        let start = (end - o).min(n - w);
        out.push((start, start + w));
    }
    out
}

/// 66 frames (2.2 s) of speech in windows of 20 sharing 8, crossfading 4, 2 samples, through
/// the spy: `[0, 20), [12, 32), [24, 44), [36, 56)` and the last, `[46, 66)` (10 shared frames).
/// (C = 4 keeps the planted "4 frames late" slice inside the previous window.)
fn seam_spy_run() -> (Model, SeamSpy, s2m::core::pipeline::Motion, (usize, usize, usize)) {
    let model = tiny();
    let audio = speech(2.2);
    let (w, o, c) = (20, 8, 4);
    let opts = GenerateOptions {
        num_samples: 2,
        window: WindowOptions {
            window: Some(w),
            overlap: o,
            crossfade: c,
        },
        ..ddim(2)
    };
    let input = AudioInput::Samples {
        samples: &audio,
        sample_rate: 16_000,
    };
    let mut spy = SeamSpy::default();
    let m = s2m::core::pipeline::generate(&model, &input, &opts, &mut spy).unwrap();
    assert_eq!(m.data.dim(), (2, 66, 129));
    (model, spy, m, (w, o, c))
}

/// The seam mechanism, exactly, on what the sampler saw and what came out (the spy's x0 is
/// known, so nothing here depends on a model or on noise):
/// (a) window k ≥ 1 is asked to inpaint exactly the shared frames before the crossfade,
///     `[s_k, end_{k-1} - C)` (O - C of them; more for the last window, which starts early),
///     with known = the x0 the spy returned for window k-1 at offset `s_k - s_{k-1}`, bit for
///     bit, and forward noise from the documented stream; window 0 inpaints nothing;
/// (b) every emitted frame is `old + w·(new − old)` in a crossfade, `w = (i + 1)/(C + 1)` for
///     its i-th frame, and one window's own output elsewhere (the module docs' formula,
///     evaluated here in f64 from the spy's records), denormalised: max abs error ≤ 1e-6 (the
///     library's f32 blend and denormalisation round twice on values up to 1.4: ~2e-7).
///
/// Planted once each in `Streamer::run_window` (windowed.rs): inpainting off (no
/// `SampleRequest::inpaint`) fails (a): "window 1 is not inpainted"; the crossfade loop removed
/// fails (b): "emitted motion vs old + w·(new − old) …: 4128/17028 elements outside
/// |a-e| <= 1e-6", worst 0.0148 at [0, 52, 110]; the known frames taken 4 frames late
/// (`start - p.start + 4`) fails (a): "window 1: known frames vs window 0's x0 at offset 12
/// [2, 4, 129]: 1032/1032 elements outside", worst 0.080 (4 frames of the ramp). The bundled
/// model's statistic below passes all three.
#[test]
fn each_window_continues_the_previous_windows_x0_and_seams_crossfade_by_the_documented_weights() {
    let (model, spy, m, (w, o, c)) = seam_spy_run();
    let n = m.frames();
    let layout = window_layout(n, w, o);
    assert_eq!(layout, [(0, 20), (12, 32), (24, 44), (36, 56), (46, 66)]);
    assert_eq!(spy.calls.len(), layout.len(), "one sampling call per window");
    assert_eq!(m.windows.len(), layout.len(), "Motion::windows: every window");
    assert_eq!(m.prosody, m.windows[0].prosody, "Motion::prosody is window 0's");
    assert_ne!(m.windows[1].prosody, m.windows[0].prosody, "each window has its own");
    let steps = 2u64;
    for (k, (call, &(s, e))) in spy.calls.iter().zip(&layout).enumerate() {
        assert_eq!(call.frames, e - s, "window {k}: frames");
        // The run reports every window's frames and the prosody vector it was given.
        assert_eq!(
            (m.windows[k].start, m.windows[k].end),
            (s, e),
            "window {k}: Motion::windows"
        );
        assert_eq!(call.prosody.row(0), m.windows[k].prosody, "window {k}: prosody");
        if k == 0 {
            assert!(call.inpaint.is_none(), "window 0 is sampled freely");
            continue;
        }
        let (known, eps) = call
            .inpaint
            .as_ref()
            .unwrap_or_else(|| panic!("window {k} is not inpainted"));
        let (ps, pe) = layout[k - 1];
        let pinned = pe - c - s;
        if k + 1 < layout.len() {
            assert_eq!(pinned, o - c, "window {k}: a regular window pins O - C frames");
        }
        assert_eq!(
            known.dim(),
            (2, pinned, 129),
            "window {k}: known frames [{s}, {})",
            pe - c
        );
        assert_eq!(eps.dim(), known.dim(), "window {k}: forward noise");
        let want = spy.calls[k - 1]
            .x0
            .slice(s![.., s - ps..s - ps + pinned, ..])
            .to_owned();
        s2m::core::testing::assert_close(
            &format!("window {k}: known frames vs window {}'s x0 at offset {}", k - 1, s - ps),
            known.as_slice().unwrap(),
            want.as_slice().unwrap(),
            known.shape(),
            Tolerance::abs(0.0),
        );
        // The forward noise: sample b's stream of the window's seed, after x_T and the steps.
        let seed = 5u64.wrapping_add((k as u64).wrapping_mul(s2m::core::windowed::WINDOW_SEED_STRIDE));
        for b in 0..2 {
            let mut z = vec![0f32; pinned * 129];
            let offset = (steps + 1) * ((e - s) * 129) as u64;
            s2m::core::noise::fill_normals(s2m::core::noise::stream_seed(seed, b), offset, &mut z);
            assert_eq!(
                eps.slice(s![b, .., ..]).iter().copied().collect::<Vec<_>>(),
                z,
                "window {k} sample {b}: forward noise"
            );
        }
    }

    // (b) The emitted motion from the spy's records and the documented formula.
    let owner = |f: usize| {
        (0..layout.len())
            .rev()
            .find(|&k| k == 0 || f >= layout[k - 1].1 - c)
            .unwrap()
    };
    let mut want = Array3::<f32>::zeros(m.data.dim());
    let mut fade_gap: f64 = 0.0;
    for ((b, f, d), v) in want.indexed_iter_mut() {
        let k = owner(f);
        let (s, _) = layout[k];
        let new = f64::from(spy.calls[k].x0[[b, f - s, d]]);
        let x = if k > 0 && f < layout[k - 1].1 {
            let (ps, pe) = layout[k - 1];
            let i = f - (pe - c);
            let wgt = (i + 1) as f64 / (c + 1) as f64;
            let old = f64::from(spy.calls[k - 1].x0[[b, f - ps, d]]);
            fade_gap = fade_gap.max((new - old).abs());
            old + wgt * (new - old)
        } else {
            new
        };
        *v = (x * f64::from(model.motion_std[d]) + f64::from(model.motion_mean[d])) as f32;
    }
    assert!(
        fade_gap > 0.01,
        "the windows differ in every crossfade ({fade_gap}): the check has teeth"
    );
    s2m::core::testing::assert_close(
        "emitted motion vs old + w·(new − old) in crossfades, the window's own x0 elsewhere",
        m.data.as_slice().unwrap(),
        want.as_slice().unwrap(),
        m.data.shape(),
        Tolerance::abs(1e-6),
    );
}

/// A statistic with a bar the planted seam bugs cross: on the spy's motion (one ramp, plus a
/// jump J at each window's pinned/free boundary), the worst frame-to-frame step's departure
/// from the ramp's slope, in units of J/(C + 1), the step a correct crossfade spreads the jump
/// into. Correct seams give exactly 1 (up to f32 rounding); bar 1.5. Planted (windowed.rs),
/// measured: crossfade off 5.000 (the whole jump in one step, C + 1 = 5), inpainting off 6.000
/// (window k starts its own ramp, 12 frames of slope behind), known frames 4 frames late 3.000
/// (the jump plus 4 frames of slope).
#[test]
fn seams_on_a_continuous_sampler_step_no_more_than_the_crossfade_spreads_its_jump() {
    let (model, _, m, (_, _, c)) = seam_spy_run();
    let (batch, n, dim) = m.data.dim();
    let unit = SPY_JUMP / (c + 1) as f64;
    let (mut worst, mut at) = (0.0f64, (0, 0, 0));
    for b in 0..batch {
        for d in 0..dim {
            let sigma = 1.0 + d as f64 / 129.0;
            let (mean, std) = (f64::from(model.motion_mean[d]), f64::from(model.motion_std[d]));
            let u = |f: usize| (f64::from(m.data[[b, f, d]]) - mean) / std / sigma;
            for f in 0..n - 1 {
                let dev = (u(f + 1) - u(f) - SPY_SLOPE).abs() / unit;
                if dev > worst {
                    (worst, at) = (dev, (b, f, d));
                }
            }
        }
    }
    eprintln!("seam step on the spy: worst {worst:.3} × J/(C+1) at (sample, frame, value) {at:?}");
    assert!(
        worst <= 1.5,
        "a seam steps {worst:.3} × J/(C+1) at (sample, frame, value) {at:?}; a correct crossfade spreads the jump to 1"
    );
    assert!(worst >= 0.99, "the spy's jumps reach the output ({worst:.3})");
}

/// Mean |x[f+1] - x[f]| over the 129 values, per frame pair, of sample 0.
fn speed(data: &Array3<f32>) -> Vec<f64> {
    let n = data.dim().1;
    (0..n - 1)
        .map(|f| {
            let a = data.slice(s![0, f, ..]);
            let b = data.slice(s![0, f + 1, ..]);
            a.iter()
                .zip(b.iter())
                .map(|(x, y)| f64::from((y - x).abs()))
                .sum::<f64>()
                / 129.0
        })
        .collect()
}

/// A guard against a hard cut only, on the trained model. With seed noise of 4.8–6.1 between
/// seeds it cannot see the seam mechanism: planted in windowed.rs, inpainting off gives 7.26,
/// the crossfade off 4.83 and the known frames 4 frames late 4.21, all under the bar (the
/// exact checks above catch each). Only both off (a hard cut, 21–26) crosses it.
#[test]
fn seams_between_windows_move_no_faster_than_the_inside_of_the_windows() {
    // The bundled (trained) model: a random one moves like noise everywhere and would hide a
    // seam. 8 s in windows of 90 frames (3 s) with 30 frames of overlap: 4 windows, 3 seams.
    let Ok(model) = s2m::bundled_model() else {
        panic!("this test needs the bundled model (default feature `bundled-model`)");
    };
    let audio = speech(8.0);
    let (w, o, c) = (90usize, 30usize, 16usize);
    let opts = GenerateOptions {
        window: WindowOptions {
            window: Some(w),
            overlap: o,
            crossfade: c,
        },
        ..ddim(20)
    };
    let mut g = Generator::new(model, Device::Cpu).unwrap();
    let m = g
        .generate(
            &AudioInput::Samples {
                samples: &audio,
                sample_rate: 16_000,
            },
            &opts,
        )
        .unwrap();
    let n = m.frames();
    assert_eq!(n, 240);
    let v = speed(&m.data);
    // Hand-over frames: the previous window's end (where its frames stop) ± 3 frames.
    let mut ends = vec![];
    let mut end = w;
    while end < n {
        ends.push(end);
        end = (end - o).min(n - w) + w;
    }
    assert_eq!(ends.len(), 3, "seams at {ends:?}");
    let near = |f: usize| ends.iter().any(|&e| f + 3 >= e.saturating_sub(c) && f <= e + 3);
    let inside: Vec<f64> = (0..v.len()).filter(|&f| !near(f)).map(|f| v[f]).collect();
    let mean_inside = inside.iter().sum::<f64>() / inside.len() as f64;
    let (worst_f, worst) = (0..v.len())
        .filter(|&f| near(f))
        .map(|f| (f, v[f]))
        .fold((0, 0.0), |acc, x| if x.1 > acc.1 { x } else { acc });
    // Bar: 8× the mean speed inside the windows. Measured with the bundled model of 2026-12-22
    // (banded attention): 4.8 (each window's own prosody vector shifts its resting pose, which
    // the crossfade spreads over 16 frames); inpainting alone (crossfade 0) 9.1; neither
    // inpainting nor crossfade (a hard cut between independent windows) 26. (The previous,
    // slower full-attention model: 6.0, 7.9 and 61.)
    let ratio = worst / mean_inside;
    eprintln!("seam speed: worst {worst:.5} at frame {worst_f}, inside mean {mean_inside:.5}, ratio {ratio:.2}");
    assert!(
        ratio <= 8.0,
        "seam at frame {worst_f} moves {ratio:.2}× the inside mean ({worst:.5} vs {mean_inside:.5}); seams {ends:?}"
    );
}

/// Peak memory of `examples/generate` on `secs` seconds of 16 kHz speech-like noise (KiB).
fn example_peak_kib(dir: &std::path::Path, secs: u64) -> (u64, usize) {
    let wav = dir.join(format!("{secs}s.wav"));
    let spec = hound::WavSpec {
        channels: 1,
        sample_rate: 16_000,
        bits_per_sample: 16,
        sample_format: hound::SampleFormat::Int,
    };
    let mut w = hound::WavWriter::create(&wav, spec).unwrap();
    let mut state = 0x1234_5678u32;
    for i in 0..secs * 16_000 {
        state ^= state << 13;
        state ^= state >> 17;
        state ^= state << 5;
        // Syllable-like bursts: noise under a 4 Hz envelope.
        let env = ((i as f32 / 16_000.0 * 4.0 * std::f32::consts::TAU).sin()).max(0.0);
        w.write_sample(((state >> 20) as i32 - 2048) as i16 * (env * 6.0) as i16)
            .unwrap();
    }
    w.finalize().unwrap();
    let exe = std::env::current_exe().unwrap();
    let example = exe.parent().unwrap().parent().unwrap().join("examples/generate");
    assert!(
        example.is_file(),
        "{} missing: `cargo test` builds the examples",
        example.display()
    );
    let model = fixtures_dir().join("model_tiny.safetensors");
    let out = std::process::Command::new(&example)
        .arg(&wav)
        .args([
            "--model",
            model.to_str().unwrap(),
            "--steps",
            "1",
            "--window",
            "64",
            "--device",
            "cpu",
        ])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8_lossy(&out.stdout);
    let frames: usize = text.split_whitespace().next().unwrap().parse().unwrap();
    let peak = text
        .lines()
        .find_map(|l| l.strip_prefix("peak memory: "))
        .and_then(|l| l.trim_end_matches(" KiB").parse().ok())
        .expect("peak memory line (Linux)");
    std::fs::remove_file(&wav).unwrap();
    (peak, frames)
}

#[test]
fn peak_memory_is_flat_in_audio_length_one_minute_vs_one_hour() {
    let dir = tempfile::tempdir().unwrap();
    let (short, short_frames) = example_peak_kib(dir.path(), 60);
    let (long, long_frames) = example_peak_kib(dir.path(), 3600);
    assert_eq!((short_frames, long_frames), (1800, 108_000));
    // Bar: the 1-hour run may use at most 16 MiB more than the 1-minute run. Holding the
    // hour's 16 kHz samples alone would take 220 MiB, its motion 53 MiB.
    eprintln!("peak RSS: 1 min {short} KiB, 1 h {long} KiB");
    assert!(
        long <= short + 16 * 1024,
        "peak memory grows with the audio: 1 min {short} KiB, 1 h {long} KiB"
    );
}

#[test]
#[ignore = "needs a GPU adapter (run with --include-ignored)"]
fn windowed_generation_on_the_gpu_matches_the_cpu() {
    // Inpainting writes the pinned frames into the GPU's sample buffer every step; the seams
    // and the crossfade must come out as on the CPU.
    super::require_gpu("windowed_generation_on_the_gpu_matches_the_cpu");
    let audio = speech(4.0); // 120 frames: 3 windows of 64 with 16 shared
    let input = AudioInput::Samples {
        samples: &audio,
        sample_rate: 16_000,
    };
    let opts = GenerateOptions {
        num_samples: 2,
        window: WindowOptions {
            window: Some(64),
            overlap: 16,
            crossfade: 6,
        },
        ..ddim(4)
    };
    let cpu = Generator::new(tiny(), Device::Cpu)
        .unwrap()
        .generate(&input, &opts)
        .unwrap();
    let gpu = Generator::new(tiny(), Device::Gpu)
        .unwrap()
        .generate(&input, &opts)
        .unwrap();
    assert_eq!(cpu.data.dim(), (2, 120, 129));
    // NMSE ≤ 1e-11, as the single-window facade test (a tanh GELU on the GPU gives ~1e-8).
    s2m::core::testing::assert_nmse(
        "windowed GPU vs CPU motion",
        gpu.data.as_slice().unwrap(),
        cpu.data.as_slice().unwrap(),
        &[2, 120, 129],
        1e-11,
    );
}

/// A guidance scale of 1e38 overflows f32 in the loop: an error naming the step, never a file
/// of NaNs. ddim4 keeps steps 0, 250, 500, 750; the loop starts at 750, where x0 is still
/// finite (about 1e38), and the update of the next step overflows.
fn assert_overflow_names_the_step(device: Device) {
    let audio = speech(1.0);
    let input = AudioInput::Samples {
        samples: &audio,
        sample_rate: 16_000,
    };
    let opts = GenerateOptions {
        guidance: Some(1e38),
        ..ddim(4)
    };
    let e = Generator::new(tiny(), device)
        .unwrap()
        .generate(&input, &opts)
        .expect_err("must overflow");
    let msg = e.to_string();
    assert!(
        matches!(e, s2m::Error::Core(CoreError::NonFinite(_))),
        "{device:?}: {msg}"
    );
    assert!(msg.contains("overflowed at step t = 500"), "{device:?}: {msg}");
}

#[test]
fn overflow_in_the_cpu_sampling_loop_is_an_error_naming_the_step() {
    assert_overflow_names_the_step(Device::Cpu);
}

#[test]
#[ignore = "needs a GPU adapter (run with --include-ignored)"]
fn overflow_in_the_gpu_sampling_loop_is_an_error_naming_the_step() {
    super::require_gpu("overflow_in_the_gpu_sampling_loop_is_an_error_naming_the_step");
    assert_overflow_names_the_step(Device::Gpu);
}
