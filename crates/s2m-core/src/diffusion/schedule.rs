//! The cosine noise schedule and the float64 arrays derived from a β sequence
//! (MDM's `diffusion/gaussian_diffusion.py`: `get_named_beta_schedule("cosine")`,
//! `betas_for_alpha_bar` and `GaussianDiffusion.__init__`).

use crate::{Error, Result};

/// The cosine schedule's offset s (Nichol & Dhariwal).
pub const COSINE_S: f64 = 0.008;
/// The cap on each β.
pub const MAX_BETA: f64 = 0.999;

/// `ᾱ(u) = cos((u + s)/(1 + s) · π/2)²`, evaluated in the reference's order
/// `((u + s) / (1 + s) * π) / 2` (1 + 0.008 is exactly the literal 1.008 MDM writes).
fn cosine_alpha_bar(u: f64, s: f64) -> f64 {
    let c = ((u + s) / (1.0 + s) * std::f64::consts::PI / 2.0).cos();
    c * c
}

/// The cosine schedule's β for `steps` diffusion steps (float64):
/// `β_i = min(1 - ᾱ((i+1)/T) / ᾱ(i/T), 0.999)` with s = 0.008.
///
/// T = 1000: β₀ = 4.128422482196914e-05, β₉₉₉ = 0.999.
pub fn cosine_betas(steps: usize) -> Vec<f64> {
    cosine_betas_with(steps, COSINE_S, MAX_BETA)
}

/// [`cosine_betas`] with an explicit offset `s` and cap `max_beta` (the model config's
/// `cosine_s`, `max_beta`).
pub fn cosine_betas_with(steps: usize, s: f64, max_beta: f64) -> Vec<f64> {
    let t = steps as f64;
    (0..steps)
        .map(|i| {
            let t1 = i as f64 / t;
            let t2 = (i + 1) as f64 / t;
            (1.0 - cosine_alpha_bar(t2, s) / cosine_alpha_bar(t1, s)).min(max_beta)
        })
        .collect()
}

/// `ᾱ = cumprod(1 - β)` as a sequential float64 product (numpy's `cumprod` order).
pub fn alphas_cumprod(betas: &[f64]) -> Vec<f64> {
    let mut acc = 1.0f64;
    betas
        .iter()
        .map(|&b| {
            acc *= 1.0 - b;
            acc
        })
        .collect()
}

/// Every float64 array the samplers read, derived from β exactly as
/// `GaussianDiffusion.__init__` derives them. Index = (spaced) step j.
#[derive(Clone, Debug, PartialEq)]
pub struct ScheduleArrays {
    /// β
    pub betas: Vec<f64>,
    /// α = 1 - β
    pub alphas: Vec<f64>,
    /// ᾱ = cumprod(α)
    pub alphas_cumprod: Vec<f64>,
    /// ᾱ_prev = [1, ᾱ[:-1]]
    pub alphas_cumprod_prev: Vec<f64>,
    /// σ² = β (1 - ᾱ_prev) / (1 - ᾱ)  (σ²₀ = 0)
    pub posterior_variance: Vec<f64>,
    /// ln([σ²₁, σ²₁, σ²₂, ...]) — index 0 uses σ²₁ (σ²₀ = 0 has no log; never reaches a sample)
    pub posterior_log_variance_clipped: Vec<f64>,
    /// β √ᾱ_prev / (1 - ᾱ)
    pub posterior_mean_coef1: Vec<f64>,
    /// (1 - ᾱ_prev) √α / (1 - ᾱ)
    pub posterior_mean_coef2: Vec<f64>,
    /// √(1/ᾱ)
    pub sqrt_recip_alphas_cumprod: Vec<f64>,
    /// √(1/ᾱ - 1)
    pub sqrt_recipm1_alphas_cumprod: Vec<f64>,
}

impl ScheduleArrays {
    /// Derive every array from β. β must be non-empty, finite and in (0, 1].
    pub fn from_betas(betas: Vec<f64>) -> Result<Self> {
        if betas.is_empty() {
            return Err(Error::InvalidArgument("diffusion schedule: no steps".into()));
        }
        if let Some((i, b)) = betas.iter().enumerate().find(|&(_, &b)| !(b > 0.0 && b <= 1.0)) {
            return Err(Error::InvalidArgument(format!(
                "diffusion schedule: beta[{i}] = {b} is not in (0, 1]"
            )));
        }
        let alphas: Vec<f64> = betas.iter().map(|&b| 1.0 - b).collect();
        let ac = alphas_cumprod(&betas);
        let acp: Vec<f64> = std::iter::once(1.0).chain(ac[..ac.len() - 1].iter().copied()).collect();
        let n = betas.len();
        let mut pv = Vec::with_capacity(n);
        let mut c1 = Vec::with_capacity(n);
        let mut c2 = Vec::with_capacity(n);
        let mut sr = Vec::with_capacity(n);
        let mut srm1 = Vec::with_capacity(n);
        for i in 0..n {
            let (b, a, abar, abar_prev) = (betas[i], alphas[i], ac[i], acp[i]);
            // Operation order as numpy evaluates the reference expressions, left to right.
            pv.push(b * (1.0 - abar_prev) / (1.0 - abar));
            c1.push(b * abar_prev.sqrt() / (1.0 - abar));
            c2.push((1.0 - abar_prev) * a.sqrt() / (1.0 - abar));
            sr.push((1.0 / abar).sqrt());
            srm1.push((1.0 / abar - 1.0).sqrt());
        }
        // log(append(pv[1], pv[1:])); a one-step schedule has no σ²₁: its only σ² (0) is never used.
        let lv: Vec<f64> = (0..n)
            .map(|i| pv.get(i.max(1)).copied().unwrap_or(pv[0]).ln())
            .collect();
        Ok(Self {
            betas,
            alphas,
            alphas_cumprod: ac,
            alphas_cumprod_prev: acp,
            posterior_variance: pv,
            posterior_log_variance_clipped: lv,
            posterior_mean_coef1: c1,
            posterior_mean_coef2: c2,
            sqrt_recip_alphas_cumprod: sr,
            sqrt_recipm1_alphas_cumprod: srm1,
        })
    }

    /// Number of steps.
    pub fn len(&self) -> usize {
        self.betas.len()
    }

    /// Always false (a schedule has at least one step).
    pub fn is_empty(&self) -> bool {
        self.betas.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cosine_check_values() {
        let b = cosine_betas(1000);
        assert_eq!(b.len(), 1000);
        // SPEC §4 check values; the float64 computation is expected to reproduce them to the last bit
        // (same libm cos as CPython), so compare at 1 ulp-ish relative.
        assert!(
            (b[0] - 4.128422482196914e-05).abs() <= 4.128422482196914e-05 * 1e-15,
            "beta0 {:e}",
            b[0]
        );
        assert_eq!(b[999], 0.999);
        let ac = alphas_cumprod(&b);
        assert!(
            (ac[999] - 2.4287669070348567e-09).abs() <= 2.4287669070348567e-09 * 1e-13,
            "abar999 {:e}",
            ac[999]
        );
        assert!(b.windows(2).all(|w| w[0] <= w[1]), "cosine betas increase");
    }

    #[test]
    fn derived_arrays_identities() {
        let s = ScheduleArrays::from_betas(cosine_betas(1000)).unwrap();
        assert_eq!(s.alphas_cumprod_prev[0], 1.0);
        assert_eq!(s.posterior_variance[0], 0.0);
        assert_eq!(s.posterior_log_variance_clipped[0], s.posterior_variance[1].ln());
        assert_eq!(s.posterior_log_variance_clipped[1], s.posterior_variance[1].ln());
        for i in [0usize, 1, 500, 999] {
            // (√(1/ᾱ))² - 1 = (√(1/ᾱ - 1))²
            let lhs = s.sqrt_recip_alphas_cumprod[i].powi(2) - 1.0;
            let rhs = s.sqrt_recipm1_alphas_cumprod[i].powi(2);
            assert!((lhs - rhs).abs() <= 1e-9 * rhs.abs().max(1.0), "i {i}: {lhs} vs {rhs}");
            // noise-free x_t = √ᾱ_t·x0 has posterior mean √ᾱ_{t-1}·x0: coef1 + coef2·√ᾱ_t = √ᾱ_{t-1}
            let m = s.posterior_mean_coef1[i] + s.posterior_mean_coef2[i] * s.alphas_cumprod[i].sqrt();
            assert!((m - s.alphas_cumprod_prev[i].sqrt()).abs() < 1e-9, "i {i}: {m}");
        }
    }

    #[test]
    fn rejects_bad_betas() {
        assert!(ScheduleArrays::from_betas(vec![]).is_err());
        assert!(ScheduleArrays::from_betas(vec![0.1, f64::NAN]).is_err());
        assert!(ScheduleArrays::from_betas(vec![0.0]).is_err());
        assert!(ScheduleArrays::from_betas(vec![1.5]).is_err());
        let one = ScheduleArrays::from_betas(vec![0.5]).unwrap();
        assert_eq!(one.posterior_variance, vec![0.0]);
    }
}
