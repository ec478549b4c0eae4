//! One reverse-diffusion step: the per-step float32 scalars and the element-wise update.
//!
//! SPEC §4 "float32 use": the reference keeps float64 arrays, casts the element for step j to
//! float32 and does everything after that in float32. [`coefs`] computes the scalars exactly in
//! that order; [`apply`] is the element-wise update every backend mirrors (the GPU kernel uses
//! the same scalars and the same operation order; no fused multiply-add — PyTorch's CPU
//! element-wise kernels round after every operation).

use super::SamplerKind;
use super::respace::SpacedSchedule;

/// The float32 scalars of spaced step j (see [`coefs`] for how each one is computed and
/// [`apply`] for how it is used).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum StepCoefs {
    /// DDPM, fixed small variance (`p_sample`).
    Ddpm {
        /// `f32(posterior_mean_coef1[j])`
        coef1: f32,
        /// `f32(posterior_mean_coef2[j])`
        coef2: f32,
        /// `exp(0.5 · f32(posterior_log_variance_clipped[j]))` in f32 for j > 0; exactly 0 at
        /// j = 0 (the reference's `nonzero_mask · exp(…)`).
        noise_scale: f32,
    },
    /// DDIM (`ddim_sample`).
    Ddim {
        /// `f32(sqrt_recip_alphas_cumprod[j])`
        sqrt_recip_ab: f32,
        /// `f32(sqrt_recipm1_alphas_cumprod[j])`
        sqrt_recipm1_ab: f32,
        /// `sqrt(ab_prev)` in f32, `ab_prev = f32(alphas_cumprod_prev[j])`
        sqrt_ab_prev: f32,
        /// `sqrt(1 - ab_prev - sigma²)` in f32 (`(1 - ab_prev) - sigma·sigma`)
        dir_coef: f32,
        /// `eta · sqrt((1 - ab_prev)/(1 - ab)) · sqrt(1 - ab/ab_prev)` in f32 from `ab = f32(ᾱ[j])`,
        /// `ab_prev`, multiplied left to right; times the nonzero mask (it is 0 at j = 0 anyway,
        /// since ab_prev = 1 there).
        sigma: f32,
    },
}

/// The float32 scalars of spaced step j (0 ≤ j < K) of `schedule` for `kind`.
///
/// # Panics
/// If `j >= schedule.len()` (a caller bug: samplers loop over `0..schedule.len()`).
pub fn coefs(schedule: &SpacedSchedule, kind: SamplerKind, j: usize) -> StepCoefs {
    let a = &schedule.arrays;
    let mask = if j > 0 { 1.0f32 } else { 0.0f32 };
    match kind {
        SamplerKind::Ddpm => {
            let lv = a.posterior_log_variance_clipped[j] as f32;
            StepCoefs::Ddpm {
                coef1: a.posterior_mean_coef1[j] as f32,
                coef2: a.posterior_mean_coef2[j] as f32,
                noise_scale: mask * (0.5f32 * lv).exp(),
            }
        }
        SamplerKind::Ddim { eta } => {
            let ab = a.alphas_cumprod[j] as f32;
            let ab_prev = a.alphas_cumprod_prev[j] as f32;
            let sigma = eta * ((1.0 - ab_prev) / (1.0 - ab)).sqrt() * (1.0 - ab / ab_prev).sqrt();
            StepCoefs::Ddim {
                sqrt_recip_ab: a.sqrt_recip_alphas_cumprod[j] as f32,
                sqrt_recipm1_ab: a.sqrt_recipm1_alphas_cumprod[j] as f32,
                sqrt_ab_prev: ab_prev.sqrt(),
                dir_coef: (1.0 - ab_prev - sigma * sigma).sqrt(),
                sigma: mask * sigma,
            }
        }
    }
}

/// The element-wise step update, in the reference's operation order (every operation
/// rounded to f32, no FMA):
///
/// - DDPM: `out = (coef1·x0 + coef2·x_t) + noise_scale·z`
///   (i.e. `a = coef1*x0; b = coef2*x_t; m = a + b; out = m + noise_scale*z`)
/// - DDIM: `eps = (sqrt_recip_ab·x_t - x0) / sqrt_recipm1_ab;
///   out = (x0·sqrt_ab_prev + dir_coef·eps) + sigma·z`
///
/// `x0` is the (guided) x0 prediction, `x_t` the current sample, `z` the step's standard normal
/// draw (read even when its coefficient is 0, as the reference draws it every step).
/// All slices must have equal length.
pub fn apply(c: &StepCoefs, x0: &[f32], x_t: &[f32], z: &[f32], out: &mut [f32]) {
    debug_assert!(x0.len() == out.len() && x_t.len() == out.len() && z.len() == out.len());
    let it = out.iter_mut().zip(x0).zip(x_t).zip(z);
    match *c {
        StepCoefs::Ddpm {
            coef1,
            coef2,
            noise_scale,
        } => {
            for (((o, &x0), &xt), &z) in it {
                let mean = coef1 * x0 + coef2 * xt;
                *o = mean + noise_scale * z;
            }
        }
        StepCoefs::Ddim {
            sqrt_recip_ab,
            sqrt_recipm1_ab,
            sqrt_ab_prev,
            dir_coef,
            sigma,
        } => {
            for (((o, &x0), &xt), &z) in it {
                let eps = (sqrt_recip_ab * xt - x0) / sqrt_recipm1_ab;
                let mean = x0 * sqrt_ab_prev + dir_coef * eps;
                *o = mean + sigma * z;
            }
        }
    }
}

/// Classifier-free guidance, `out = uncond + scale·(cond - uncond)` in that algebraic form (f32).
pub fn cfg(uncond: &[f32], cond: &[f32], scale: f32, out: &mut [f32]) {
    debug_assert!(uncond.len() == out.len() && cond.len() == out.len());
    for ((o, &u), &c) in out.iter_mut().zip(uncond).zip(cond) {
        *o = u + scale * (c - u);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::diffusion::respace::Spacing;

    fn sched(spec: &str) -> SpacedSchedule {
        SpacedSchedule::new(1000, &Spacing::parse(spec).unwrap()).unwrap()
    }

    #[test]
    fn ddpm_scalars() {
        let s = sched("1000");
        let StepCoefs::Ddpm {
            coef1,
            coef2,
            noise_scale,
        } = coefs(&s, SamplerKind::Ddpm, 500)
        else {
            panic!()
        };
        let a = &s.arrays;
        assert_eq!(coef1, a.posterior_mean_coef1[500] as f32);
        assert_eq!(coef2, a.posterior_mean_coef2[500] as f32);
        let want = a.posterior_variance[500].sqrt();
        assert!((noise_scale as f64 - want).abs() < 1e-6 * want);
        let StepCoefs::Ddpm {
            noise_scale,
            coef1,
            coef2,
        } = coefs(&s, SamplerKind::Ddpm, 0)
        else {
            panic!()
        };
        assert_eq!(noise_scale, 0.0);
        // at j = 0, ᾱ_prev = 1: the mean is x0̂ (coef1 = 1, coef2 = 0)
        assert!((coef1 - 1.0).abs() < 1e-6 && coef2 == 0.0);
    }

    #[test]
    fn ddim_scalars() {
        let s = sched("ddim10");
        let c = coefs(&s, SamplerKind::Ddim { eta: 0.0 }, 5);
        let StepCoefs::Ddim {
            sigma,
            dir_coef,
            sqrt_ab_prev,
            ..
        } = c
        else {
            panic!()
        };
        assert_eq!(sigma, 0.0);
        let abp = s.arrays.alphas_cumprod_prev[5] as f32;
        assert_eq!(dir_coef, (1.0 - abp).sqrt());
        assert_eq!(sqrt_ab_prev, abp.sqrt());
        // η = 1 gives the DDPM posterior standard deviation
        let StepCoefs::Ddim { sigma, .. } = coefs(&s, SamplerKind::Ddim { eta: 1.0 }, 5) else {
            panic!()
        };
        let want = s.arrays.posterior_variance[5].sqrt();
        assert!((sigma as f64 - want).abs() < 1e-5 * want, "{sigma} vs {want}");
        // last step: ᾱ_prev = 1 → σ = 0, dir = 0, x_prev = x0̂
        let c = coefs(&s, SamplerKind::Ddim { eta: 0.5 }, 0);
        let StepCoefs::Ddim {
            sigma,
            dir_coef,
            sqrt_ab_prev,
            ..
        } = c
        else {
            panic!()
        };
        assert_eq!((sigma, dir_coef, sqrt_ab_prev), (0.0, 0.0, 1.0));
        let mut out = [0f32; 2];
        apply(&c, &[0.25, -3.0], &[1.0, 2.0], &[5.0, 5.0], &mut out);
        assert_eq!(out, [0.25, -3.0]);
    }

    #[test]
    fn apply_by_hand() {
        let c = StepCoefs::Ddpm {
            coef1: 0.5,
            coef2: 0.25,
            noise_scale: 2.0,
        };
        let mut out = [0f32; 2];
        apply(&c, &[1.0, 2.0], &[4.0, -4.0], &[0.5, 1.0], &mut out);
        assert_eq!(out, [0.5 + 1.0 + 1.0, 1.0 - 1.0 + 2.0]);
        let c = StepCoefs::Ddim {
            sqrt_recip_ab: 2.0,
            sqrt_recipm1_ab: 0.5,
            sqrt_ab_prev: 0.75,
            dir_coef: 0.5,
            sigma: 0.25,
        };
        apply(&c, &[1.0, 0.0], &[1.0, 1.0], &[4.0, -4.0], &mut out);
        // eps = (2·1 - 1)/0.5 = 2 → 0.75 + 1 + 1 ; eps = 4 → 0 + 2 - 1
        assert_eq!(out, [2.75, 1.0]);
        let mut g = [0f32; 2];
        cfg(&[1.0, 2.0], &[3.0, 2.0], 2.5, &mut g);
        assert_eq!(g, [6.0, 2.0]);
    }
}
