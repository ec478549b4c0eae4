//! Softmax and LayerNorm (`s2m_core::ops`) against closed-form values computed here in f64.
//!
//! Each checker returns what it found wrong, so the tests also run it on planted wrong
//! implementations (a uniform softmax, a zero or sample-variance LayerNorm) and require it to
//! reject them: a check that a uniform or all-zero output passes is no check.

use ndarray::{Array1, Array2, ArrayView1, ArrayViewMut2};
use s2m_core::ops;

/// Max abs error allowed against the closed form: the ops work in f32 (softmax entirely, LayerNorm
/// after f64 statistics) on O(1) values, so a few f32 ulps (6e-8 each near 1).
const ABS: f64 = 1e-6;

/// The max abs error of `got` against `want`, or `Err` naming the first element farther than
/// [`ABS`].
fn compare(case: &str, got: &[f32], want: &[f64]) -> Result<f64, String> {
    if got.len() != want.len() {
        return Err(format!("{case}: {} values, expected {}", got.len(), want.len()));
    }
    let mut worst = 0f64;
    for (i, (&g, &w)) in got.iter().zip(want).enumerate() {
        let e = (f64::from(g) - w).abs();
        if e.is_nan() || e > ABS {
            return Err(format!(
                "{case}[{i}]: got {g:e}, closed form {w:e} (|err| {e:e} > {ABS:e})"
            ));
        }
        worst = worst.max(e);
    }
    Ok(worst)
}

type Softmax = fn(ArrayViewMut2<f32>);

/// Softmax rows with known answers: `softmax(ln a) = a / Σa` for positive `a`, shift invariance
/// at a large offset (a naive `exp` overflows there), and a vanishing entry.
fn check_softmax(softmax: Softmax) -> Result<f64, String> {
    const E: f64 = std::f64::consts::E;
    let cases: Vec<(&str, Vec<f64>, Vec<f64>)> = vec![
        // ln 1..4 → (1, 2, 3, 4) / 10
        (
            "ln 1..4",
            (1..=4).map(|a| (a as f64).ln()).collect(),
            (1..=4).map(|a| a as f64 / 10.0).collect(),
        ),
        // i·ln 2, i = 0..7 → 2^i / 255
        (
            "powers of two",
            (0..8).map(|i| i as f64 * 2f64.ln()).collect(),
            (0..8).map(|i| 2f64.powi(i) / 255.0).collect(),
        ),
        // (1000, 1001) → (1, e) / (1 + e): exp(1000) overflows f32, so the max must go first
        (
            "offset 1000",
            vec![1000.0, 1001.0],
            vec![1.0 / (1.0 + E), E / (1.0 + E)],
        ),
        // (0, -200, 0) → (1/2, e^-200 ≈ 0, 1/2)
        ("vanishing", vec![0.0, -200.0, 0.0], vec![0.5, 0.0, 0.5]),
        // a single entry → 1
        ("one entry", vec![-3.5], vec![1.0]),
    ];
    let mut worst = 0f64;
    for (case, x, want) in cases {
        // each case as a row of its own, twice (rows are independent)
        let mut a = Array2::<f32>::zeros((2, x.len()));
        for mut row in a.rows_mut() {
            row.assign(&Array1::from_iter(x.iter().map(|&v| v as f32)));
        }
        softmax(a.view_mut());
        for row in a.rows() {
            worst = worst.max(compare(case, row.as_slice().expect("row-major"), &want)?);
        }
    }
    Ok(worst)
}

#[test]
fn softmax_matches_closed_form() {
    let worst = check_softmax(ops::softmax_rows_inplace).unwrap_or_else(|e| panic!("ops::softmax_rows_inplace: {e}"));
    eprintln!("softmax vs closed form: max abs {worst:.2e} (bar {ABS:e})");
}

#[test]
fn softmax_check_rejects_wrong_softmaxes() {
    let uniform: Softmax = |mut x| {
        let n = x.ncols() as f32;
        x.fill(1.0 / n)
    };
    let zeros: Softmax = |mut x| x.fill(0.0);
    let no_normalise: Softmax = |mut x| {
        for mut row in x.rows_mut() {
            let max = row.fold(f32::NEG_INFINITY, |m, &v| m.max(v));
            row.mapv_inplace(|v| (v - max).exp());
        }
    };
    for (name, f) in [("uniform", uniform), ("zeros", zeros), ("unnormalised", no_normalise)] {
        let e = check_softmax(f).expect_err(name);
        eprintln!("softmax check on a planted {name} softmax: {e}");
    }
}

type Norm = fn(ArrayViewMut2<f32>, ArrayView1<f32>, ArrayView1<f32>, f64);

/// Closed-form LayerNorm of one row in f64: `(x - mean) / sqrt(var + eps) · γ + β`, population
/// variance.
fn layer_norm_f64(x: &[f64], gamma: &[f64], beta: &[f64], eps: f64) -> Vec<f64> {
    let n = x.len() as f64;
    let mean = x.iter().sum::<f64>() / n;
    let var = x.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
    x.iter()
        .zip(gamma)
        .zip(beta)
        .map(|((v, g), b)| (v - mean) / (var + eps).sqrt() * g + b)
        .collect()
}

/// One LayerNorm row: input, γ, β, eps and the closed-form output.
struct NormCase {
    name: &'static str,
    x: Vec<f64>,
    gamma: Vec<f64>,
    beta: Vec<f64>,
    eps: f64,
    want: Vec<f64>,
}

/// LayerNorm rows with known answers. `[1, 2, 3, 4]` normalises to `(±1.5, ±0.5) / √1.25`
/// (written out, not only through [`layer_norm_f64`]); then γ and β, a large offset (the
/// variance must be taken about the mean), a constant row (→ β), and eps = 1.
fn check_layer_norm(norm: Norm) -> Result<f64, String> {
    let s = 1.25f64.sqrt();
    let four = [-1.5 / s, -0.5 / s, 0.5 / s, 1.5 / s];
    let cases = [
        NormCase {
            name: "1..4",
            x: vec![1.0, 2.0, 3.0, 4.0],
            gamma: vec![1.0; 4],
            beta: vec![0.0; 4],
            eps: 0.0,
            want: four.to_vec(),
        },
        NormCase {
            name: "1..4, γ β",
            x: vec![1.0, 2.0, 3.0, 4.0],
            gamma: vec![1.0, 2.0, 0.5, -1.0],
            beta: vec![0.0, 1.0, -1.0, 0.5],
            eps: 0.0,
            want: vec![four[0], 2.0 * four[1] + 1.0, 0.5 * four[2] - 1.0, -four[3] + 0.5],
        },
        NormCase {
            name: "1e4 + 1..4",
            x: vec![10001.0, 10002.0, 10003.0, 10004.0],
            gamma: vec![1.0; 4],
            beta: vec![0.0; 4],
            eps: 0.0,
            want: four.to_vec(),
        },
        NormCase {
            name: "constant row",
            x: vec![7.0; 5],
            gamma: vec![1.0, -2.0, 3.0, 0.5, 1.0],
            beta: vec![0.25, -0.5, 1.0, 2.0, -3.0],
            eps: 1e-5,
            want: vec![0.25, -0.5, 1.0, 2.0, -3.0],
        },
        // mean 0, var 1, eps 1 → ±1/√2
        NormCase {
            name: "eps 1",
            x: vec![1.0, -1.0],
            gamma: vec![1.0; 2],
            beta: vec![0.0; 2],
            eps: 1.0,
            want: vec![std::f64::consts::FRAC_1_SQRT_2, -std::f64::consts::FRAC_1_SQRT_2],
        },
    ];
    let mut worst = 0f64;
    for NormCase {
        name: case,
        x,
        gamma: g,
        beta: b,
        eps,
        want,
    } in cases
    {
        let generic = layer_norm_f64(&x, &g, &b, eps);
        compare(&format!("{case} (closed form vs f64 formula)"), &to32(&generic), &want)
            .expect("the test's own closed forms agree");
        let mut a = Array2::<f32>::zeros((2, x.len()));
        for mut row in a.rows_mut() {
            row.assign(&Array1::from(to32(&x)));
        }
        let (g32, b32) = (Array1::from(to32(&g)), Array1::from(to32(&b)));
        norm(a.view_mut(), g32.view(), b32.view(), eps);
        for row in a.rows() {
            worst = worst.max(compare(case, row.as_slice().expect("row-major"), &want)?);
        }
    }
    Ok(worst)
}

fn to32(v: &[f64]) -> Vec<f32> {
    v.iter().map(|&x| x as f32).collect()
}

#[test]
fn layer_norm_matches_closed_form() {
    let worst = check_layer_norm(ops::layer_norm_inplace).unwrap_or_else(|e| panic!("ops::layer_norm_inplace: {e}"));
    eprintln!("LayerNorm vs closed form: max abs {worst:.2e} (bar {ABS:e})");
    let via_copy: Norm = |mut x, g, b, eps| {
        let y = ops::layer_norm(x.view(), g, b, eps);
        x.assign(&y);
    };
    check_layer_norm(via_copy).unwrap_or_else(|e| panic!("ops::layer_norm: {e}"));
    let layer: Norm = |x, g, b, eps| {
        ops::LayerNorm {
            weight: g.to_owned(),
            bias: b.to_owned(),
            eps,
        }
        .forward_inplace(x)
    };
    check_layer_norm(layer).unwrap_or_else(|e| panic!("ops::LayerNorm::forward_inplace: {e}"));
}

#[test]
fn layer_norm_check_rejects_wrong_norms() {
    let zeros: Norm = |mut x, _, _, _| x.fill(0.0);
    let identity: Norm = |_, _, _, _| {};
    let sample_variance: Norm = |mut x, g, b, eps| {
        for mut row in x.rows_mut() {
            let n = row.len() as f64;
            let mean = row.iter().map(|&v| f64::from(v)).sum::<f64>() / n;
            let var = row.iter().map(|&v| (f64::from(v) - mean).powi(2)).sum::<f64>() / (n - 1.0);
            for ((v, &g), &b) in row.iter_mut().zip(g).zip(b) {
                *v = ((f64::from(*v) - mean) / (var + eps).sqrt()) as f32 * g + b;
            }
        }
    };
    let no_affine: Norm = |x, g, b, eps| {
        let (ones, zeros) = (Array1::ones(g.len()), Array1::zeros(b.len()));
        ops::layer_norm_inplace(x, ones.view(), zeros.view(), eps)
    };
    for (name, f) in [
        ("zero", zeros),
        ("identity", identity),
        ("sample-variance", sample_variance),
        ("γ/β-ignoring", no_affine),
    ] {
        let e = check_layer_norm(f).expect_err(name);
        eprintln!("LayerNorm check on a planted {name} LayerNorm: {e}");
    }
}
