// math.wgsl — shared scalar functions (no bindings, no entry points).
//
// Prepended by the Rust shader registry (`s2m_gpu::shaders`) to every program
// that needs an activation: `matmul.wgsl` (fused epilogues) and
// `activations.wgsl` (element-wise test/utility kernels).
//
// WGSL has no erf. `erf_f32` / `gelu_f32` use our own least-squares fits
// (fitted in float64 against mpmath by crates/s2m-gpu/tools/fit_erf.py):
//   |u| small (-0.5 <= u <= 1): erf(u) = u · P(u²), P of degree 6 (rel. fit error 1.4e-9);
//   tails: erfc(u) = exp(-u²) · Q(t), t = 1 / (1 + u/2), Q of degree 9 (rel. fit error 1.6e-9).
// The tail exponent -u² = -x²/2 is formed from x = u·√2 split into a 12-bit head
// (whose square is exact in f32) plus a small correction, so the f32 rounding of
// x/√2 does not get amplified by exp for large |x|.
// Measured on lavapipe against libm (f64): |erf error| <= 1.8e-7; GELU max abs 4.8e-7
// (half an ulp at |x| = 12), relative error <= 1.5e-6 for x > -5 and <= 7e-6 in the far
// negative tail (the device exp).

const FRAC_1_SQRT_2: f32 = 0.70710678118654752;
const SQRT_2: f32 = 1.4142135623730951;

// erf(u) / u for u² = s in [0, 1]
fn erf_small_ratio(s: f32) -> f32 {
    var r = 7.89806637138818e-05;
    r = r * s - 0.000802431169808604;
    r = r * s + 0.005190048820807286;
    r = r * s - 0.026854806017817978;
    r = r * s + 0.11283612364857468;
    r = r * s - 0.37612628836743034;
    r = r * s + 1.1283791665082508;
    return r;
}

// erfc(x / √2) for x >= √2 / 2 (i.e. u = x/√2 >= 0.5). Saturates to the value at x = 14.
fn erfc_tail_of_x(x_in: f32) -> f32 {
    let x = min(x_in, 14.0);
    let u = x * FRAC_1_SQRT_2;
    let t = 1.0 / (1.0 + 0.5 * u);
    var q = -0.07547625005874257;
    q = q * t + 0.35560471165285107;
    q = q * t - 0.6187092581705919;
    q = q * t + 0.4141816792395179;
    q = q * t - 0.11304582075046879;
    q = q * t + 0.23744083855344483;
    q = q * t + 0.23428728696902612;
    q = q * t + 0.2837309958326954;
    q = q * t + 0.2819720652699318;
    q = q * t + 4.0245684608152064e-06;
    // x² = hi² + (x - hi)(x + hi), hi = x with the low 12 mantissa bits cleared: hi² is exact.
    let hi = bitcast<f32>(bitcast<u32>(x) & 0xFFFFF000u);
    return exp(-0.5 * (hi * hi)) * exp(-0.5 * ((x - hi) * (x + hi))) * q;
}

// The error function in f32.
fn erf_f32(u: f32) -> f32 {
    if (u > 1.0) {
        return 1.0 - erfc_tail_of_x(u * SQRT_2);
    }
    if (u < -0.5) {
        return erfc_tail_of_x(-u * SQRT_2) - 1.0;
    }
    return u * erf_small_ratio(u * u);
}

// Exact (erf) GELU, x/2 · (1 + erf(x/√2)) — PyTorch's default, not the tanh form.
// For x < 0 the factor 1 + erf(u) = erfc(|u|) is computed directly (no cancellation).
fn gelu_f32(x: f32) -> f32 {
    let u = x * FRAC_1_SQRT_2;
    var one_plus_erf: f32;
    if (u > 1.0) {
        one_plus_erf = 2.0 - erfc_tail_of_x(x);
    } else if (u < -0.5) {
        one_plus_erf = erfc_tail_of_x(-x);
    } else {
        one_plus_erf = 1.0 + u * erf_small_ratio(u * u);
    }
    return 0.5 * x * one_plus_erf;
}

// SiLU, x · sigmoid(x), in the CPU reference's form x / (1 + exp(-x)).
fn silu_f32(x: f32) -> f32 {
    return x / (1.0 + exp(-x));
}

// Epilogue selector shared by kernels with an `ACT` override.
const ACT_NONE: u32 = 0u;
const ACT_GELU: u32 = 1u;
const ACT_SILU: u32 = 2u;

fn activate(v: f32, act: u32) -> f32 {
    if (act == ACT_GELU) {
        return gelu_f32(v);
    }
    if (act == ACT_SILU) {
        return silu_f32(v);
    }
    return v;
}
