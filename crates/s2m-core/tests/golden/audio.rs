//! Audio front end vs torchaudio (`tests/fixtures/resample.safetensors`, `fbank.safetensors`).
//!
//! Bars (SPEC §9): resampler max abs 2e-6 (waveform units) against torchaudio's float32 path;
//! fbank max abs 1e-5 nats against torchaudio on a float64 tensor, and max 2e-2 / mean 5e-5 nats
//! against torchaudio's float32 path. Measured errors are printed (`--nocapture`).

use ndarray::{Array1, Array2};
use s2m_core::Error;
use s2m_core::audio::{self, Fbank};
use s2m_core::testing::{Tolerance, assert_close, diff, fixtures_dir};
use safetensors::{Dtype, SafeTensors};

/// A fixture file read into memory; tensors are fetched by key.
struct Fixture {
    name: String,
    bytes: Vec<u8>,
}

impl Fixture {
    fn open(file: &str) -> Self {
        let path = fixtures_dir().join(file);
        let bytes = std::fs::read(&path)
            .unwrap_or_else(|e| panic!("{}: {e} (run `python -m s2m_export make-fixtures`)", path.display()));
        Self {
            name: file.to_owned(),
            bytes,
        }
    }

    /// Tensor `key` as f64 values (from f32, f64 or i64 storage) and its shape.
    fn get(&self, key: &str) -> (Vec<f64>, Vec<usize>) {
        let st = SafeTensors::deserialize(&self.bytes).unwrap_or_else(|e| panic!("{}: {e}", self.name));
        let t = st.tensor(key).unwrap_or_else(|e| panic!("{}: {key}: {e}", self.name));
        let d = t.data();
        let v = match t.dtype() {
            Dtype::F32 => d
                .chunks_exact(4)
                .map(|c| f64::from(f32::from_le_bytes([c[0], c[1], c[2], c[3]])))
                .collect(),
            Dtype::F64 => d
                .chunks_exact(8)
                .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")))
                .collect(),
            Dtype::I64 => d
                .chunks_exact(8)
                .map(|c| i64::from_le_bytes(c.try_into().expect("8 bytes")) as f64)
                .collect(),
            other => panic!("{}: {key}: unexpected dtype {other:?}", self.name),
        };
        (v, t.shape().to_vec())
    }

    fn f32(&self, key: &str) -> (Vec<f32>, Vec<usize>) {
        let (v, s) = self.get(key);
        (v.into_iter().map(|x| x as f32).collect(), s)
    }

    fn f64(&self, key: &str) -> (Vec<f64>, Vec<usize>) {
        self.get(key)
    }
}

/// max |a - e| and mean |a - e| with a float64 expectation (no rounding of the reference).
fn err64(actual: &[f32], expected: &[f64]) -> (f64, usize, f64) {
    assert_eq!(actual.len(), expected.len());
    let mut worst = (0.0f64, 0usize);
    let mut sum = 0.0;
    for (i, (&a, &e)) in actual.iter().zip(expected).enumerate() {
        let d = (f64::from(a) - e).abs();
        let d = if d.is_nan() { f64::INFINITY } else { d };
        if d > worst.0 {
            worst = (d, i);
        }
        sum += d;
    }
    (worst.0, worst.1, sum / actual.len().max(1) as f64)
}

const RESAMPLE_RATES: [u32; 4] = [8000, 22050, 44100, 48000];
const FBANK_CASES: [&str; 5] = ["chirp", "noise_burst", "silence", "clipping", "odd_length"];

#[test]
fn resample_matches_torchaudio() {
    let fx = Fixture::open("resample.safetensors");
    for sr in RESAMPLE_RATES {
        let (x, _) = fx.f32(&format!("sr{sr}.input"));
        let (want, shape) = fx.f32(&format!("sr{sr}.output"));
        let got = audio::resample(&x, sr, 16000).expect("resample");
        assert_eq!(
            got.len(),
            (x.len() * 16000).div_ceil(sr as usize),
            "sr{sr}: integer-ceil length"
        );
        assert_eq!(
            got.len(),
            want.len(),
            "sr{sr}: length vs torchaudio ({} input samples)",
            x.len()
        );
        let d = diff(&got, &want);
        eprintln!(
            "resample sr{sr} -> 16000: {} samples, max abs {:.3e}, mean abs {:.3e}",
            got.len(),
            d.max_abs,
            d.mean_abs
        );
        // max abs <= 2e-6 (SPEC §9: resampler vs torchaudio float32 kernel)
        assert_close(&format!("sr{sr}.output"), &got, &want, &shape, Tolerance::abs(2e-6));
    }
}

#[test]
fn resample_kernel_matches_torchaudio() {
    let fx = Fixture::open("resample.safetensors");
    for sr in RESAMPLE_RATES {
        let r = audio::Resampler::new(sr, 16000).expect("resampler");
        let (width, _) = fx.get(&format!("sr{sr}.width"));
        assert_eq!(r.width() as f64, width[0], "sr{sr}: kernel width");
        let (rows, _) = fx.get(&format!("sr{sr}.kernel_rows"));
        let (want, shape) = fx.f32(&format!("sr{sr}.kernel"));
        let taps = shape[1];
        for (i, &j) in rows.iter().enumerate() {
            let got = r.dense_phase(j as usize).expect("phase");
            assert_eq!(got.len(), taps, "sr{sr} phase {j}: taps");
            let want_row = &want[i * taps..(i + 1) * taps];
            let d = diff(&got, want_row);
            eprintln!("resample kernel sr{sr} phase {j}: max abs {:.3e}", d.max_abs);
            // max abs <= 1e-7 (two f32 ulps of the largest taps, ~0.6): the same f32 operations
            // in the same order, but torch's vectorised sin/cos and libm's round differently on
            // a few taps (measured ≤ 6.0e-8, a 1-ulp sin difference amplified near multiples of
            // π); torchaudio's clamped taps are ~1e-22 there and 0 here. The output bar (2e-6)
            // is what these feed.
            assert_close(
                &format!("sr{sr}.kernel[{j}]"),
                &got,
                want_row,
                &[taps],
                Tolerance::abs(1e-7),
            );
        }
    }
}

#[test]
fn mel_banks_match_torchaudio() {
    let fx = Fixture::open("fbank.safetensors");
    let (want, shape) = fx.f32("mel_banks");
    assert_eq!(shape, [80, 256]);
    let got: Vec<f32> = audio::mel_banks().into_iter().flatten().collect();
    let d = diff(&got, &want);
    eprintln!("mel banks vs torchaudio: max abs {:.3e}", d.max_abs);
    // bit-exact (max abs 0): the same f32 operations in the same order, with a correctly
    // rounded log (see `fft_bin_log_terms`; the fixtures come from a CPU whose torch.log is)
    assert_close("mel_banks", &got, &want, &shape, Tolerance::abs(0.0));
}

#[test]
fn fbank_matches_torchaudio_float64() {
    let fx = Fixture::open("fbank.safetensors");
    let mut fb = Fbank::new();
    for case in FBANK_CASES {
        let (wave, _) = fx.f32(&format!("{case}.wave"));
        let (want, shape) = fx.f64(&format!("{case}.fbank_f64"));
        let got = fb.compute(&wave);
        assert_eq!(vec![got.nrows(), got.ncols()], shape, "{case}: shape");
        let got = got.as_slice().expect("standard layout");
        let (max, at, mean) = err64(got, &want);
        eprintln!(
            "fbank {case} vs torchaudio float64: max abs {max:.3e} at [{}, {}], mean abs {mean:.3e}",
            at / 80,
            at % 80
        );
        // max abs <= 1e-5 nats (SPEC §9: fbank vs torchaudio on a float64 tensor). The
        // reference's float64 values are rounded to f32 for the helper (adds <= 9.5e-7 here).
        let want32: Vec<f32> = want.iter().map(|&v| v as f32).collect();
        assert_close(&format!("{case}.fbank_f64"), got, &want32, &shape, Tolerance::abs(1e-5));
        assert!(max <= 1e-5, "{case}: max abs {max:e} vs the float64 values");
    }
}

#[test]
fn fbank_matches_torchaudio_float32() {
    let fx = Fixture::open("fbank.safetensors");
    let mut fb = Fbank::new();
    for case in FBANK_CASES {
        let (wave, _) = fx.f32(&format!("{case}.wave"));
        let (want, shape) = fx.f32(&format!("{case}.fbank_f32"));
        let (exact, _) = fx.f64(&format!("{case}.fbank_f64"));
        let got = fb.compute(&wave);
        let got = got.as_slice().expect("standard layout");
        let d = diff(got, &want);
        // How far torchaudio's own float32 path is from its float64 path on the same input.
        let (ref_max, ref_at, ref_mean) = err64(&want, &exact);
        eprintln!(
            "fbank {case} vs torchaudio float32: max abs {:.3e} at [{}, {}], mean abs {:.3e} (torchaudio f32 vs f64 itself: max {ref_max:.3e} at [{}, {}], mean {ref_mean:.3e})",
            d.max_abs,
            d.worst_index / 80,
            d.worst_index % 80,
            d.mean_abs,
            ref_at / 80,
            ref_at % 80
        );
        if ref_max <= 2e-2 && ref_mean <= 5e-5 {
            // max abs <= 2e-2 and mean abs <= 5e-5 nats (SPEC §9: fbank vs float32 torchaudio)
            assert_close(&format!("{case}.fbank_f32"), got, &want, &shape, Tolerance::abs(2e-2));
            assert!(d.mean_abs <= 5e-5, "{case}: mean abs {:e} > 5e-5", d.mean_abs);
        } else {
            // The float32 reference is itself outside the SPEC §9 float32 bar of its own float64
            // path (the chirp: a pure tone leaves bands ~1e-12 of the peak power, below float32
            // FFT rounding noise), so it cannot be an oracle at that bar, and nothing is compared
            // against it here. (A fallback "no farther from it than torchaudio's float64 output,
            // + 1e-5" used to stand here; it follows from `fbank_matches_torchaudio_float64`'s
            // 1e-5 by the triangle inequality, so it could not fail on its own.) The chirp is
            // held by the float64 test; any other case landing here is a failure.
            assert_eq!(
                case, "chirp",
                "{case}: torchaudio's float32 fbank is {ref_max:e} (max) / {ref_mean:e} (mean) from its float64 path"
            );
        }
    }
}

#[test]
fn short_clip_is_rejected() {
    let fx = Fixture::open("fbank.safetensors");
    let (wave, _) = fx.f32("short.wave");
    assert!(wave.len() < 400);
    let e = audio::fbank(&wave).expect_err("short clip must be rejected");
    assert!(matches!(e, Error::AudioContent(_)), "{e}");
    eprintln!("short.wave ({} samples): {e}", wave.len());
    let w = audio::Waveform {
        samples: wave,
        sample_rate: 16000,
    };
    assert!(matches!(audio::fbank_from_waveform(&w), Err(Error::AudioContent(_))));
}

#[test]
fn gcmvn_matches_reference() {
    let fx = Fixture::open("fbank.safetensors");
    let model = Fixture::open("model_tiny.safetensors");
    let (input, shape) = fx.f32("gcmvn.input");
    let (want, _) = fx.f32("gcmvn.output");
    let (mean, _) = model.f32("gcmvn_mean");
    let (std, _) = model.f32("gcmvn_std");
    let x = Array2::from_shape_vec((shape[0], shape[1]), input).expect("shape");
    let got = audio::gcmvn(&x, &Array1::from(mean), &Array1::from(std));
    let got = got.as_slice().expect("standard layout");
    let d = diff(got, &want);
    eprintln!("gcmvn: max abs {:.3e}", d.max_abs);
    // max abs <= 1e-6 (same float32 operations as the reference: (x - mean) / std)
    assert_close("gcmvn.output", got, &want, &shape, Tolerance::abs(1e-6));
}

#[test]
fn frontend_fixture_runs_through_the_pipeline_function() {
    // `frontend.wave` (22.05 kHz) -> resample -> fbank, against the float32 reference chain.
    let fx = Fixture::open("ecapa.safetensors");
    let (wave, _) = fx.f32("frontend.wave");
    let (want, shape) = fx.f32("frontend.fbank");
    let w = audio::Waveform {
        samples: wave,
        sample_rate: 22050,
    };
    let got = audio::fbank_from_waveform(&w).expect("fbank");
    assert_eq!(vec![got.nrows(), got.ncols()], shape);
    let got = got.as_slice().expect("standard layout");
    let d = diff(got, &want);
    eprintln!(
        "frontend (22.05 kHz) fbank vs torchaudio float32 chain: max abs {:.3e}, mean abs {:.3e}",
        d.max_abs, d.mean_abs
    );
    // max abs <= 2e-2 and mean abs <= 5e-5 nats (SPEC §9: fbank vs float32 torchaudio; the
    // resampler's <= 2e-6 input difference is included)
    assert_close("frontend.fbank", got, &want, &shape, Tolerance::abs(2e-2));
    assert!(d.mean_abs <= 5e-5, "mean abs {:e}", d.mean_abs);
}
