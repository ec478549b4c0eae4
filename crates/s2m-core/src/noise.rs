//! The portable noise generator: SplitMix64 words, Box–Muller normals.
//!
//! A contract shared with the Python reference (`s2m_export.noise`, see
//! `weights-export/README.md`) and with any GPU kernel: counter-based, so the
//! g-th normal of a stream can be computed on its own, anywhere.
//!
//! ```text
//! GAMMA = 0x9E3779B97F4A7C15                     (all u64 arithmetic wrapping)
//! mix(z):   z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9
//!           z = (z ^ (z >> 27)) * 0x94D049BB133111EB
//!           z ^ (z >> 31)
//! word(seed, k)  = mix(seed + (k + 1) * GAMMA)   (k-th output of SplitMix64 seeded with `seed`)
//! uniform(w)     = ((w >> 11) + 0.5) * 2^-53     (float64)
//! normal(seed, g): k = g / 2; u1 = uniform(word(seed, 2k)); u2 = uniform(word(seed, 2k + 1))
//!           r = sqrt(-2 ln u1); θ = 2π u2        (float64)
//!           f32(g even ? r cos θ : r sin θ)
//! ```
//!
//! **Draw order** (what the samplers consume). One sample of N frames, 129 values per frame,
//! sampled with K kept diffusion steps, owns the stream `[K+1, N, 129]` (row-major) whose flat
//! element g is `normal(seed_b, g)`:
//! - row 0 is x_T (`[N, 129]`, frame-major);
//! - row 1 + i is the z of the i-th step *in loop order*: i = 0 is the noisiest step
//!   (spaced index j = K-1), i = K-1 is the last step (j = 0), whose z is drawn but never used.
//!
//! Sample b of a batch generated with seed s uses the stream seed `s + b` (wrapping; see
//! [`stream_seed`]), so sample b of a batch equals a single-sample run with seed `s + b`.
//!
//! (`uniform` is inside (0, 1] rather than strictly inside (0, 1): for `w >> 11 = 2^53 - 1`
//! the addition of 0.5 rounds to 2^53 and u = 1, giving r = 0 — harmless, and what numpy
//! computes too. It is never 0, so `ln` stays finite.)

/// The SplitMix64 increment (the golden ratio in 64-bit fixed point).
pub const GAMMA: u64 = 0x9E37_79B9_7F4A_7C15;

/// SplitMix64's output mixing function (Stafford's "Mix13").
#[inline]
pub fn mix(z: u64) -> u64 {
    let z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    let z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The k-th output (k = 0, 1, ...) of SplitMix64 seeded with `seed`.
#[inline]
pub fn word(seed: u64, k: u64) -> u64 {
    mix(seed.wrapping_add(k.wrapping_add(1).wrapping_mul(GAMMA)))
}

/// A float64 uniform from the top 53 bits of a word: `((w >> 11) + 0.5) · 2^-53`.
#[inline]
pub fn uniform(w: u64) -> f64 {
    // 2^-53 exactly; `(w >> 11) as f64` is exact (53 bits), the `+ 0.5` rounds half to even.
    const TWO_POW_M53: f64 = 1.0 / 9_007_199_254_740_992.0;
    ((w >> 11) as f64 + 0.5) * TWO_POW_M53
}

/// Both Box–Muller normals of pair k of a stream: `(r cos θ, r sin θ)` in float64.
#[inline]
fn pair(seed: u64, k: u64) -> (f64, f64) {
    let u1 = uniform(word(seed, 2 * k));
    let u2 = uniform(word(seed, 2 * k + 1));
    let r = (-2.0 * u1.ln()).sqrt();
    // (2π)·u2, as numpy evaluates `2 * np.pi * u2` left to right (2π is exact: π times 2).
    let theta = 2.0 * std::f64::consts::PI * u2;
    (r * theta.cos(), r * theta.sin())
}

/// The g-th standard normal of the stream `seed` (even g: the cosine half of pair g/2, odd g:
/// the sine half).
pub fn normal(seed: u64, g: u64) -> f32 {
    let (c, s) = pair(seed, g / 2);
    if g.is_multiple_of(2) { c as f32 } else { s as f32 }
}

/// Fill `out` with `normal(seed, start + i)` for i = 0..out.len(), computing each pair once.
pub fn fill_normals(seed: u64, start: u64, out: &mut [f32]) {
    let mut i = 0usize;
    // An odd start begins with the sine half of a pair.
    if start % 2 == 1 && !out.is_empty() {
        out[0] = pair(seed, start / 2).1 as f32;
        i = 1;
    }
    while i < out.len() {
        let (c, s) = pair(seed, (start + i as u64) / 2);
        out[i] = c as f32;
        if let Some(o) = out.get_mut(i + 1) {
            *o = s as f32;
        }
        i += 2;
    }
}

/// The stream seed of sample b of a batch generated with seed s: `s + b`, wrapping.
#[inline]
pub fn stream_seed(seed: u64, b: usize) -> u64 {
    seed.wrapping_add(b as u64)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// SplitMix64 reference outputs for seed 0 (the published sequence of
    /// `splitmix64` seeded with 0: e220a8397b1dcdaf, 6e789e6aa1b965f4, 06c45d188009454f).
    #[test]
    fn splitmix64_words() {
        assert_eq!(word(0, 0), 0xE220_A839_7B1D_CDAF);
        assert_eq!(word(0, 1), 0x6E78_9E6A_A1B9_65F4);
        assert_eq!(word(0, 2), 0x06C4_5D18_8009_454F);
    }

    /// First normals of seeds 0 and 42, pinned from an independent pure-Python evaluation
    /// of the README formulas (integers + `math`), bit-exact as f32.
    #[test]
    fn pinned_first_values() {
        let got: Vec<u32> = (0..6).map(|g| normal(0, g).to_bits()).collect();
        assert_eq!(
            got,
            PINNED_SEED0,
            "seed 0: {:?}",
            (0..6).map(|g| normal(0, g)).collect::<Vec<_>>()
        );
        let got: Vec<u32> = (0..6).map(|g| normal(42, g).to_bits()).collect();
        assert_eq!(
            got,
            PINNED_SEED42,
            "seed 42: {:?}",
            (0..6).map(|g| normal(42, g)).collect::<Vec<_>>()
        );
    }

    // -0.45275775, 0.20776604, 2.650606, -0.4904228, -0.9886041, 1.8721014
    const PINNED_SEED0: [u32; 6] = [
        0xBEE7_CFDD,
        0x3E54_C09F,
        0x4029_A387,
        0xBEFB_18B3,
        0xBF7D_1529,
        0x3FEF_A105,
    ];
    // 0.41471976, 0.65268123, -0.89188623, 1.3268336, 1.729593, -1.8834168
    const PINNED_SEED42: [u32; 6] = [
        0x3ED4_5626,
        0x3F27_161E,
        0xBF64_52A8,
        0x3FA9_D5AF,
        0x3FDD_634E,
        0xBFF1_13CD,
    ];

    #[test]
    fn fill_matches_pointwise() {
        for &(start, len) in &[(0u64, 0usize), (0, 1), (0, 7), (1, 1), (1, 6), (3, 9), (1000, 33)] {
            let mut v = vec![f32::NAN; len];
            fill_normals(7, start, &mut v);
            for (i, &x) in v.iter().enumerate() {
                assert_eq!(
                    x.to_bits(),
                    normal(7, start + i as u64).to_bits(),
                    "start {start} i {i}"
                );
            }
        }
    }

    #[test]
    fn moments_are_standard() {
        let mut v = vec![0f32; 200_000];
        fill_normals(123, 0, &mut v);
        let n = v.len() as f64;
        let mean = v.iter().map(|&x| x as f64).sum::<f64>() / n;
        let var = v.iter().map(|&x| (x as f64 - mean).powi(2)).sum::<f64>() / n;
        assert!(mean.abs() < 0.01, "mean {mean}");
        assert!((var - 1.0).abs() < 0.01, "var {var}");
    }

    #[test]
    fn stream_seed_wraps() {
        assert_eq!(stream_seed(u64::MAX, 1), 0);
        assert_eq!(stream_seed(5, 3), 8);
    }
}
