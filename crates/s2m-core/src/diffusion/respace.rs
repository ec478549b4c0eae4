//! Timestep respacing (MDM's `diffusion/respace.py`: `space_timesteps` and `SpacedDiffusion`).
//!
//! A respaced schedule keeps a sorted subset S = (S_0 < … < S_{K-1}) of the base steps
//! 0..T-1, rebuilds `β'_j = 1 - ᾱ[S_j]/ᾱ[S_{j-1}]` (`ᾱ[S_{-1}] = 1`) in float64 and re-derives every
//! array from β'. The sampler loop runs j = K-1 … 0 and calls the model with the **original**
//! index S_j (MDM does not rescale timesteps). The plain T-step schedule goes through the same
//! path (β rebuilt from ᾱ, ≤ 3e-13 relative from the raw β), as the reference does.

use super::schedule::{COSINE_S, MAX_BETA, ScheduleArrays, alphas_cumprod, cosine_betas_with};
use crate::{Error, Result};

/// How to pick the kept steps, as the reference's `section_counts` strings spell it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Spacing {
    /// `"ddimK"`: S = range(0, T, s) for the smallest stride s with exactly K elements
    /// (falls back to `Sections([K])` when no stride gives K).
    Ddim(usize),
    /// `"c_0,c_1,…"` (a single `"K"` is one section): T is cut into n near-equal sections and
    /// section i keeps c_i evenly spaced steps.
    Sections(Vec<usize>),
}

/// Which rule produced a [`SpacedSchedule`]'s timesteps.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SpacingRule {
    /// `ddimK` with an exact stride: S = {0, stride, …, (K-1)·stride}.
    DdimStride { stride: usize },
    /// `ddimK` where no stride gives exactly K steps (the reference raises): the section rule
    /// with one section of K steps was used instead.
    DdimFallbackSections,
    /// Section counts.
    Sections,
}

impl Spacing {
    /// Every base step: one section of T.
    pub fn full(steps: usize) -> Self {
        Spacing::Sections(vec![steps])
    }

    /// Parse `"ddim10"`, `"25"` or `"10,15"` (whitespace around numbers is allowed).
    pub fn parse(s: &str) -> Result<Self> {
        let bad = |why: &str| Error::InvalidArgument(format!("timestep spacing {s:?}: {why}"));
        let t = s.trim();
        if t.is_empty() {
            return Err(bad("empty"));
        }
        let num = |p: &str| -> Result<usize> {
            let p = p.trim();
            let v: usize = p.parse().map_err(|_| bad(&format!("{p:?} is not a step count")))?;
            if v == 0 {
                return Err(bad("a step count of 0"));
            }
            Ok(v)
        };
        if let Some(k) = t.strip_prefix("ddim") {
            return Ok(Spacing::Ddim(num(k)?));
        }
        let counts = t.split(',').map(num).collect::<Result<Vec<_>>>()?;
        Ok(Spacing::Sections(counts))
    }

    /// The kept base steps, ascending, and the rule used, for a base schedule of `steps` steps.
    pub fn timesteps(&self, steps: usize) -> Result<(Vec<usize>, SpacingRule)> {
        if steps == 0 {
            return Err(Error::InvalidArgument(
                "timestep spacing: base schedule has no steps".into(),
            ));
        }
        match self {
            Spacing::Ddim(k) => {
                let k = *k;
                if k == 0 {
                    return Err(Error::InvalidArgument(
                        "timestep spacing ddim0: a step count of 0".into(),
                    ));
                }
                if k > steps {
                    return Err(too_many(k, steps));
                }
                // len(range(0, T, s)) = ceil(T / s)
                if let Some(stride) = (1..steps).find(|&s| steps.div_ceil(s) == k) {
                    return Ok(((0..steps).step_by(stride).collect(), SpacingRule::DdimStride { stride }));
                }
                log::info!(
                    "timestep spacing ddim{k}: no stride gives exactly {k} of {steps} steps; \
                     using the section rule with one section of {k}"
                );
                let ts = sections(steps, &[k]).map_err(|e| match e {
                    Error::InvalidArgument(m) => Error::InvalidArgument(format!("ddim{k}: {m}")),
                    e => e,
                })?;
                Ok((ts, SpacingRule::DdimFallbackSections))
            }
            Spacing::Sections(counts) => Ok((sections(steps, counts)?, SpacingRule::Sections)),
        }
    }
}

impl std::fmt::Display for Spacing {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Spacing::Ddim(k) => write!(f, "ddim{k}"),
            Spacing::Sections(c) => {
                let parts: Vec<String> = c.iter().map(|c| c.to_string()).collect();
                write!(f, "{}", parts.join(","))
            }
        }
    }
}

/// More kept steps than the base schedule has.
fn too_many(k: usize, steps: usize) -> Error {
    Error::InvalidArgument(format!(
        "timestep spacing: {k} steps requested but the base schedule has T = {steps} (at most {steps} steps)"
    ))
}

/// The section rule of `space_timesteps`: sections of T // n steps, the first T % n one longer;
/// a section of size L from `start` with count c takes `start + round_half_even(cur)` for
/// cur = 0, stride, 2·stride, … (float64 accumulation), stride = 1 if c ≤ 1 else (L-1)/(c-1).
fn sections(steps: usize, counts: &[usize]) -> Result<Vec<usize>> {
    if counts.is_empty() {
        return Err(Error::InvalidArgument("timestep spacing: no sections".into()));
    }
    let n = counts.len();
    if n > steps {
        return Err(Error::InvalidArgument(format!(
            "timestep spacing: {n} sections of a base schedule of T = {steps} steps (at most {steps})"
        )));
    }
    let (size_per, extra) = (steps / n, steps % n);
    let size_of = |i: usize| size_per + usize::from(i < extra);
    // Every count is checked against its section before anything is allocated: the counts come
    // from the user (`--steps`) and may be anything up to usize::MAX.
    let mut total = 0usize;
    for (i, &c) in counts.iter().enumerate() {
        let size = size_of(i);
        if c == 0 {
            return Err(Error::InvalidArgument(format!(
                "timestep spacing: section {i} has a step count of 0"
            )));
        }
        if c > size {
            return Err(if n == 1 {
                too_many(c, steps)
            } else {
                Error::InvalidArgument(format!(
                    "timestep spacing: cannot keep {c} steps of a section of {size} (section {i} of {n}, T = {steps})"
                ))
            });
        }
        // Each count fits its section and the sections add up to T, so this stays ≤ T.
        total = total.checked_add(c).filter(|&t| t <= steps).ok_or_else(|| {
            Error::InvalidArgument(format!(
                "timestep spacing: the section counts add up to more than T = {steps}"
            ))
        })?;
    }
    let mut start = 0usize;
    let mut out = Vec::with_capacity(total);
    for (i, &c) in counts.iter().enumerate() {
        let size = size_of(i);
        let stride = if c <= 1 {
            1.0
        } else {
            (size - 1) as f64 / (c - 1) as f64
        };
        let mut cur = 0.0f64;
        for _ in 0..c {
            // Python's round(): half to even, on the accumulated float (T = 1000, "25" keeps 166, 832).
            out.push(start + cur.round_ties_even() as usize);
            cur += stride;
        }
        start += size;
    }
    // The reference returns a set; the steps are already strictly increasing (stride ≥ 1).
    out.sort_unstable();
    out.dedup();
    Ok(out)
}

/// A respaced schedule: the kept original steps and every float64 array re-derived from β'.
/// Index j (0..K) of every array is spaced step j, whose model timestep is `timesteps[j]`.
#[derive(Clone, Debug, PartialEq)]
pub struct SpacedSchedule {
    /// The original indices S_j, ascending (the model is called with these).
    pub timesteps: Vec<usize>,
    /// Which spacing rule chose them.
    pub rule: SpacingRule,
    /// T of the base schedule.
    pub base_steps: usize,
    /// β' and everything derived from it, indexed by j.
    pub arrays: ScheduleArrays,
}

impl SpacedSchedule {
    /// The cosine schedule of `steps` base steps (T) with the default offset and cap
    /// ([`COSINE_S`], [`MAX_BETA`]), respaced by `spacing`.
    pub fn new(steps: usize, spacing: &Spacing) -> Result<Self> {
        Self::cosine(steps, COSINE_S, MAX_BETA, spacing)
    }

    /// The cosine schedule of `steps` base steps (T) with offset `cosine_s` and cap `max_beta`
    /// (a model config's `diffusion.cosine_s`, `diffusion.max_beta`), respaced by `spacing`.
    /// The spacing is checked against T before the base schedule is built.
    pub fn cosine(steps: usize, cosine_s: f64, max_beta: f64, spacing: &Spacing) -> Result<Self> {
        let (timesteps, rule) = spacing.timesteps(steps)?;
        Self::from_timesteps(&cosine_betas_with(steps, cosine_s, max_beta), timesteps, rule)
    }

    /// Respace a base schedule given by its β.
    pub fn with_betas(base_betas: &[f64], spacing: &Spacing) -> Result<Self> {
        let (timesteps, rule) = spacing.timesteps(base_betas.len())?;
        Self::from_timesteps(base_betas, timesteps, rule)
    }

    /// Respace a base schedule to an explicit, strictly increasing list of kept steps.
    pub fn from_timesteps(base_betas: &[f64], timesteps: Vec<usize>, rule: SpacingRule) -> Result<Self> {
        let t = base_betas.len();
        if timesteps.is_empty() {
            return Err(Error::InvalidArgument("timestep spacing: no steps kept".into()));
        }
        if timesteps.windows(2).any(|w| w[0] >= w[1]) || timesteps[timesteps.len() - 1] >= t {
            return Err(Error::InvalidArgument(format!(
                "timestep spacing: kept steps must be strictly increasing and below {t}"
            )));
        }
        let ac = alphas_cumprod(base_betas);
        let mut last = 1.0f64;
        let betas = timesteps
            .iter()
            .map(|&s| {
                let b = 1.0 - ac[s] / last;
                last = ac[s];
                b
            })
            .collect();
        Ok(Self {
            timesteps,
            rule,
            base_steps: t,
            arrays: ScheduleArrays::from_betas(betas)?,
        })
    }

    /// K, the number of kept steps.
    pub fn len(&self) -> usize {
        self.timesteps.len()
    }

    /// Always false (at least one step is kept).
    pub fn is_empty(&self) -> bool {
        self.timesteps.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::diffusion::schedule::cosine_betas;

    fn ts(spec: &str) -> (Vec<usize>, SpacingRule) {
        Spacing::parse(spec).unwrap().timesteps(1000).unwrap()
    }

    #[test]
    fn parse_forms() {
        assert_eq!(Spacing::parse("ddim10").unwrap(), Spacing::Ddim(10));
        assert_eq!(Spacing::parse("25").unwrap(), Spacing::Sections(vec![25]));
        assert_eq!(Spacing::parse("10, 15").unwrap(), Spacing::Sections(vec![10, 15]));
        for bad in [
            "", " ", "ddim", "ddim0", "0", "10,,5", "10,0", "x", "-3", "ddimx", "1.5",
        ] {
            assert!(Spacing::parse(bad).is_err(), "{bad:?} should fail");
        }
        assert_eq!(Spacing::parse("ddim10").unwrap().to_string(), "ddim10");
        assert_eq!(Spacing::parse("10,15").unwrap().to_string(), "10,15");
    }

    #[test]
    fn ddim_strides() {
        let (t, r) = ts("ddim10");
        assert_eq!(r, SpacingRule::DdimStride { stride: 100 });
        assert_eq!(t, (0..10).map(|i| i * 100).collect::<Vec<_>>());
        let (t, r) = ts("ddim50");
        assert_eq!(r, SpacingRule::DdimStride { stride: 20 });
        assert_eq!((t[0], t[49], t.len()), (0, 980, 50));
        // smallest stride: K = 334 → stride 3 (ceil(1000/3) = 334)
        let (t, r) = ts("ddim334");
        assert_eq!(r, SpacingRule::DdimStride { stride: 3 });
        assert_eq!(t.len(), 334);
        let (t, r) = ts("ddim1000");
        assert_eq!(r, SpacingRule::DdimStride { stride: 1 });
        assert_eq!(t.len(), 1000);
    }

    #[test]
    fn ddim_fallback() {
        for k in [1usize, 37, 41, 43] {
            let (t, r) = ts(&format!("ddim{k}"));
            assert_eq!(r, SpacingRule::DdimFallbackSections, "ddim{k}");
            assert_eq!(t, ts(&k.to_string()).0);
            assert_eq!(t.len(), k);
        }
        assert_eq!(ts("ddim1").0, vec![0]);
        assert!(Spacing::Ddim(1001).timesteps(1000).is_err());
    }

    #[test]
    fn sections_round_half_even() {
        let (t, r) = ts("25");
        assert_eq!(r, SpacingRule::Sections);
        assert_eq!(t.len(), 25);
        // stride 999/24 = 41.625: 4·41.625 = 166.5 → 166, 20·41.625 = 832.5 → 832
        assert!(t.contains(&166) && !t.contains(&167));
        assert!(t.contains(&832) && !t.contains(&833));
        assert_eq!((t[0], t[24]), (0, 999));
        let (t, _) = ts("10,15");
        assert_eq!(t.len(), 25);
        assert_eq!((t[0], t[9], t[10], t[24]), (0, 499, 500, 999));
        // 1000 = 3 sections of 333, the first 334
        let (t, _) = ts("1,1,1");
        assert_eq!(t, vec![0, 334, 667]);
        assert_eq!(ts("1000").0, (0..1000).collect::<Vec<_>>());
    }

    #[test]
    fn sections_errors() {
        assert!(Spacing::Sections(vec![]).timesteps(1000).is_err());
        assert!(Spacing::Sections(vec![0]).timesteps(1000).is_err());
        assert!(Spacing::Sections(vec![1001]).timesteps(1000).is_err());
        assert!(Spacing::Sections(vec![500, 501]).timesteps(1000).is_err());
        assert!(Spacing::Sections(vec![500, 500]).timesteps(1000).is_ok());
    }

    #[test]
    fn step_counts_beyond_t_are_refused_before_allocating() {
        // These used to reach `Vec::with_capacity(sum)`: 16 TB (abort) and "capacity overflow".
        for sp in [
            Spacing::Sections(vec![2_000_000_000_000]),
            Spacing::Sections(vec![usize::MAX]),
            Spacing::Ddim(usize::MAX),
            Spacing::Ddim(1001),
            Spacing::Sections(vec![1001]),
        ] {
            let e = sp.timesteps(1000).expect_err(&sp.to_string()).to_string();
            assert!(e.contains("at most 1000 steps"), "{sp}: {e}");
            assert!(SpacedSchedule::new(1000, &sp).is_err(), "{sp}");
        }
        for sp in [
            Spacing::Sections(vec![usize::MAX, usize::MAX]),
            Spacing::Sections(vec![500, usize::MAX]),
            Spacing::Sections(vec![usize::MAX, 1]),
            Spacing::Sections(vec![1; 1001]),
        ] {
            let e = sp.timesteps(1000).expect_err("must fail").to_string();
            assert!(e.contains("T = 1000"), "{e}");
        }
        assert_eq!(Spacing::Ddim(1000).timesteps(1000).unwrap().0.len(), 1000);
        assert_eq!(Spacing::Sections(vec![1; 1000]).timesteps(1000).unwrap().0.len(), 1000);
    }

    #[test]
    fn cosine_offset_and_cap_are_used() {
        let full = Spacing::full(1000);
        let default = SpacedSchedule::new(1000, &full).unwrap();
        // The defaults given explicitly are the same schedule, to the bit.
        assert_eq!(
            SpacedSchedule::cosine(1000, COSINE_S, MAX_BETA, &full).unwrap(),
            default
        );
        assert_eq!(SpacedSchedule::cosine(1000, 0.008, 0.999, &full).unwrap(), default);
        let s = SpacedSchedule::cosine(1000, 0.02, 0.999, &full).unwrap();
        assert_ne!(s.arrays.betas, default.arrays.betas);
        let b0 = cosine_betas_with(1000, 0.02, 0.999)[0];
        assert!(
            (s.arrays.betas[0] - b0).abs() <= 1e-15 * b0,
            "{} vs {b0}",
            s.arrays.betas[0]
        );
        // A lower cap clips the last steps' β (rebuilt from ᾱ, so within rounding of the cap).
        let capped = SpacedSchedule::cosine(1000, COSINE_S, 0.5, &full).unwrap();
        let last = capped.arrays.betas[999];
        assert!((last - 0.5).abs() < 1e-9, "{last}");
        assert_eq!(default.arrays.betas[999], 0.999);
    }

    #[test]
    fn spaced_betas() {
        let base = cosine_betas(1000);
        let full = SpacedSchedule::with_betas(&base, &Spacing::full(1000)).unwrap();
        for (a, b) in full.arrays.betas.iter().zip(&base) {
            assert!((a - b).abs() <= 3e-13 * b, "rebuilt beta {a} vs {b}");
        }
        let ac = alphas_cumprod(&base);
        let s = SpacedSchedule::with_betas(&base, &Spacing::Ddim(10)).unwrap();
        assert_eq!(s.arrays.betas[0], 1.0 - ac[0]);
        assert_eq!(s.arrays.betas[1], 1.0 - ac[100] / ac[0]);
        for (j, &t) in s.timesteps.iter().enumerate() {
            let r = s.arrays.alphas_cumprod[j] / ac[t];
            assert!((r - 1.0).abs() < 1e-12, "abar' at j {j}");
        }
        assert!(SpacedSchedule::from_timesteps(&base, vec![5, 5], SpacingRule::Sections).is_err());
        assert!(SpacedSchedule::from_timesteps(&base, vec![1000], SpacingRule::Sections).is_err());
    }
}
