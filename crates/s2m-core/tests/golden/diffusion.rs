//! Diffusion golden tests: schedule arrays, the portable noise generator and full guided
//! samples of the tiny model against `tests/fixtures/{schedule,samples}.safetensors`.

use ndarray::{Array2, Array3, Array4, Axis};
use s2m_core::config::ModelConfig;
use s2m_core::diffusion::{CpuSampler, Noise, SampleRequest, Sampler, SamplerKind, SpacedSchedule, Spacing};
use s2m_core::mdm::Mdm;
use s2m_core::noise;
use s2m_core::testing::{assert_rel_l2, diff, fixtures_dir};
use s2m_core::weights::WeightsFile;

fn fixture(name: &str) -> WeightsFile {
    let path = fixtures_dir().join(name);
    WeightsFile::open(&path).unwrap_or_else(|e| panic!("fixture {}: {e}", path.display()))
}

fn f64s(f: &WeightsFile, key: &str) -> Vec<f64> {
    f.root()
        .get_f64(key)
        .unwrap_or_else(|e| panic!("{e}"))
        .iter()
        .copied()
        .collect()
}

fn f32s(f: &WeightsFile, key: &str) -> (Vec<usize>, Vec<f32>) {
    let a = f.root().get_any(key).unwrap_or_else(|e| panic!("{e}"));
    (a.shape().to_vec(), a.iter().copied().collect())
}

fn i64s(f: &WeightsFile, key: &str) -> Vec<i64> {
    f.root()
        .get_i64(key)
        .unwrap_or_else(|e| panic!("{e}"))
        .iter()
        .copied()
        .collect()
}

/// Max relative error `|a - e| / |e|` (0 where both are equal, incl. both infinite) and its index.
fn max_rel(actual: &[f64], expected: &[f64]) -> (f64, usize) {
    assert_eq!(actual.len(), expected.len());
    let mut worst = (0.0f64, 0usize);
    for (i, (&a, &e)) in actual.iter().zip(expected).enumerate() {
        let r = if a == e { 0.0 } else { ((a - e) / e).abs() };
        let r = if r.is_nan() { f64::INFINITY } else { r };
        if r > worst.0 {
            worst = (r, i);
        }
    }
    worst
}

#[test]
fn schedule_arrays_match_reference() {
    let f = fixture("schedule.safetensors");
    let mut overall = 0.0f64;
    for (name, spacing) in [
        ("t1000", Spacing::full(1000)),
        ("ddim10", Spacing::Ddim(10)),
        ("ddim50", Spacing::Ddim(50)),
        ("sec25", Spacing::Sections(vec![25])),
        ("sec10_15", Spacing::Sections(vec![10, 15])),
    ] {
        let s = SpacedSchedule::new(1000, &spacing).unwrap();
        let ts: Vec<i64> = s.timesteps.iter().map(|&t| t as i64).collect();
        assert_eq!(ts, i64s(&f, &format!("{name}.timesteps")), "{name}.timesteps");
        let a = &s.arrays;
        for (key, ours) in [
            ("betas", &a.betas),
            ("alphas_cumprod", &a.alphas_cumprod),
            ("alphas_cumprod_prev", &a.alphas_cumprod_prev),
            ("posterior_variance", &a.posterior_variance),
            ("posterior_log_variance_clipped", &a.posterior_log_variance_clipped),
            ("posterior_mean_coef1", &a.posterior_mean_coef1),
            ("posterior_mean_coef2", &a.posterior_mean_coef2),
            ("sqrt_recip_alphas_cumprod", &a.sqrt_recip_alphas_cumprod),
            ("sqrt_recipm1_alphas_cumprod", &a.sqrt_recipm1_alphas_cumprod),
        ] {
            let want = f64s(&f, &format!("{name}.{key}"));
            let (r, i) = max_rel(ours, &want);
            // metric: max element-wise relative error, float64; bar 1e-12 (same formulas, same order)
            assert!(
                r <= 1e-12,
                "{name}.{key}: max rel {r:e} at [{i}]: ours {} reference {}",
                ours[i],
                want[i]
            );
            overall = overall.max(r);
        }
    }
    eprintln!("schedule arrays: max rel error vs reference {overall:e}");
}

#[test]
fn noise_head_matches_reference() {
    let f = fixture("samples.safetensors");
    let seed = i64s(&f, "noise.seed")[0] as u64;
    let (_, want) = f32s(&f, "noise.head");
    let mut ours = vec![0f32; want.len()];
    noise::fill_normals(seed, 0, &mut ours);
    let max_ulp = ours
        .iter()
        .zip(&want)
        .map(|(a, e)| (a.to_bits() as i64 - e.to_bits() as i64).unsigned_abs())
        .max();
    // metric: bit distance (ulp) of each f32; bar 0 — bit-exact (measured: 0 ulp on all 64)
    assert_eq!(
        max_ulp,
        Some(0),
        "noise.head: ours {:?}\nreference {:?}",
        &ours[..8],
        &want[..8]
    );
    for (g, &w) in want.iter().enumerate() {
        assert_eq!(
            noise::normal(seed, g as u64).to_bits(),
            w.to_bits(),
            "normal({seed}, {g})"
        );
    }
}

/// The tiny model's denoiser and config.
fn tiny() -> (Mdm, ModelConfig) {
    let file = fixture("model_tiny.safetensors");
    let cfg = ModelConfig::from_weights(&file).unwrap_or_else(|e| panic!("{e}"));
    let mdm = Mdm::load(&file.root().pp("denoiser"), &cfg.denoiser).unwrap_or_else(|e| panic!("{e}"));
    (mdm, cfg)
}

/// How a test feeds a fixture's injected noise `[K+1, N, 129]` to the sampler.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Injected {
    /// The portable generator's noise for `{run}.seed`.
    No,
    /// `{run}.noise` as stored: x_T, then z in loop order.
    AsStored,
    /// x_T as stored, the K z arrays in reverse order (a planted sampler bug).
    ZReversed,
    /// x_T as stored, every z zero (a planted sampler bug: z dropped).
    ZZero,
}

/// Run one fixture sample; returns its x0 (flat) and the fixture's shape `[N, 129]`.
fn run_sample(run: &str, spacing: &Spacing, kind: SamplerKind, injected: Injected) -> (Vec<f32>, Vec<usize>) {
    let (mdm, cfg) = tiny();
    let f = fixture("samples.safetensors");
    let (shape, _) = f32s(&f, &format!("{run}.x0"));
    let (frames, dim) = (shape[0], shape[1]);
    let (_, prosody) = f32s(&f, &format!("{run}.prosody"));
    let prosody = Array2::from_shape_vec((1, prosody.len()), prosody).unwrap();
    let schedule = SpacedSchedule::new(cfg.diffusion.steps, spacing).unwrap();
    let noise = if injected == Injected::No {
        Noise::from_seed(i64s(&f, &format!("{run}.seed"))[0] as u64)
    } else {
        let (nshape, v) = f32s(&f, &format!("{run}.noise"));
        assert_eq!(nshape, [schedule.len() + 1, frames, dim], "{run}.noise shape");
        let all = Array3::from_shape_vec((schedule.len() + 1, frames, dim), v).unwrap();
        let x_t = all.index_axis(Axis(0), 0).to_owned().insert_axis(Axis(0));
        let mut z: Array4<f32> = all.slice(ndarray::s![1.., .., ..]).to_owned().insert_axis(Axis(0));
        match injected {
            Injected::ZReversed => z.invert_axis(Axis(1)),
            Injected::ZZero => z.fill(0.0),
            _ => {}
        }
        Noise {
            seed: 0,
            x_t: Some(x_t),
            z: Some(z),
        }
    };
    let req = SampleRequest {
        prosody: prosody.view(),
        frames,
        schedule: &schedule,
        kind,
        guidance: cfg.diffusion.guidance_scale,
        noise: &noise,
        inpaint: None,
        observer: None,
        frame_features: None,
    };
    let x0 = CpuSampler::new(&mdm)
        .sample(&req)
        .unwrap_or_else(|e| panic!("{run}: {e}"));
    (x0.iter().copied().collect(), shape)
}

/// Run one fixture sample and compare its x0 (and motion) with the reference.
fn check_run(run: &str, spacing: Spacing, kind: SamplerKind, injected: Injected) {
    let model = fixture("model_tiny.safetensors");
    let f = fixture("samples.safetensors");
    let (ours, shape) = run_sample(run, &spacing, kind, injected);
    let (_, want_x0) = f32s(&f, &format!("{run}.x0"));
    let dim = shape[1];
    let d = diff(&ours, &want_x0);
    eprintln!(
        "{run}: x0 rel L2 {:e}, max abs {:e} (flat {})",
        d.rel_l2, d.max_abs, d.worst_index
    );
    // metric: rel L2 of the normalised sample vs PyTorch. SPEC §9's bar is 1e-4 (measured 3.2e-6
    // there, on a real model); on the tiny fixture model the runs agree to ≤ 9.8e-7, so this holds
    // a 10× tighter regression bar: a wrong-but-close step formula (a variance or η term off by
    // a few 1e-6) would pass 1e-4.
    assert_rel_l2(&format!("{run}.x0"), &ours, &want_x0, &shape, SAMPLE_REL_L2);

    let mean = model.root().get1("motion_mean", dim).unwrap();
    let std = model.root().get1("motion_std", dim).unwrap();
    let motion: Vec<f32> = ours
        .iter()
        .enumerate()
        .map(|(i, &v)| v * std[i % dim] + mean[i % dim])
        .collect();
    let (_, want_motion) = f32s(&f, &format!("{run}.motion"));
    // metric: rel L2 of x0·std + mean vs PyTorch; the same regression bar (SPEC §9: 1e-4)
    assert_rel_l2(&format!("{run}.motion"), &motion, &want_motion, &shape, SAMPLE_REL_L2);
}

/// Regression bar for whole samples vs PyTorch (rel L2): 1e-5, ten times the largest measured
/// (9.8e-7, DDPM-50); SPEC §9's contract is 1e-4.
const SAMPLE_REL_L2: f64 = 1e-5;

#[test]
fn sample_ddpm1000() {
    check_run("ddpm1000", Spacing::full(1000), SamplerKind::Ddpm, Injected::No);
}

#[test]
fn sample_ddim50_eta0() {
    check_run(
        "ddim50_eta0",
        Spacing::Ddim(50),
        SamplerKind::Ddim { eta: 0.0 },
        Injected::No,
    );
}

#[test]
fn sample_ddim50_eta05() {
    check_run(
        "ddim50_eta0.5",
        Spacing::Ddim(50),
        SamplerKind::Ddim { eta: 0.5 },
        Injected::No,
    );
}

/// η = 0: z is multiplied by σ = 0, so this checks the injected x_T only.
#[test]
fn sample_ddim10_injected() {
    check_run(
        "ddim10_injected",
        Spacing::Ddim(10),
        SamplerKind::Ddim { eta: 0.0 },
        Injected::AsStored,
    );
}

/// η = 1 with injected x_T and z: every step but the last adds σ_j·z_j, so the z order counts.
#[test]
fn sample_ddim10_eta1_injected() {
    let (run, kind) = ("ddim10_eta1_injected", SamplerKind::Ddim { eta: 1.0 });
    check_run(run, Spacing::Ddim(10), kind, Injected::AsStored);
    // The comparison can fail: the sampler bugs "z consumed in reverse order" and "z dropped"
    // land far outside the bar (measured rel L2 of x0 vs PyTorch printed below).
    let want = f32s(&fixture("samples.safetensors"), &format!("{run}.x0")).1;
    for bug in [Injected::ZReversed, Injected::ZZero] {
        let (x0, _) = run_sample(run, &Spacing::Ddim(10), kind, bug);
        let r = diff(&x0, &want).rel_l2;
        eprintln!("{run} with {bug:?}: x0 rel L2 {r:e}");
        assert!(
            r > 1e3 * SAMPLE_REL_L2,
            "{run}: {bug:?} gives rel L2 {r:e}, within 1000× the bar"
        );
    }
}

#[test]
fn sample_ddpm50() {
    // DDPM respaced by one section of 50 (SPEC §9 lists DDPM-50).
    check_run("ddpm50", Spacing::Sections(vec![50]), SamplerKind::Ddpm, Injected::No);
}
