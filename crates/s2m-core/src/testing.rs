//! Comparison helpers shared by every parity and golden test (CPU vs PyTorch, GPU vs CPU).
//!
//! Public (not `cfg(test)`) so that the integration tests of all crates use one
//! definition; nothing in the inference path calls it.

use std::fmt::Write as _;

/// Element-wise tolerance: `actual` passes at element i when
///
/// `|actual[i] - expected[i]| <= abs + rel * |expected[i]|`
///
/// (the `numpy.isclose` / burn `Tolerance` formula; NaN never passes).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Tolerance {
    pub abs: f64,
    pub rel: f64,
}

impl Tolerance {
    /// Absolute-only tolerance.
    pub const fn abs(abs: f64) -> Self {
        Self { abs, rel: 0.0 }
    }
    /// Relative-only tolerance.
    pub const fn rel(rel: f64) -> Self {
        Self { abs: 0.0, rel }
    }
}

/// Summary statistics of `actual` against `expected`.
#[derive(Clone, Debug)]
pub struct Diff {
    /// max |a - e|
    pub max_abs: f64,
    /// flat index of the worst absolute error
    pub worst_index: usize,
    /// mean |a - e|
    pub mean_abs: f64,
    /// ‖a - e‖₂ / ‖e‖₂ (0 when both are zero)
    pub rel_l2: f64,
    /// Σ(a - e)² / Σe² — normalised mean squared error (0 when both are zero)
    pub nmse: f64,
}

/// Compare two equally long slices (a NaN anywhere gives infinite errors).
pub fn diff(actual: &[f32], expected: &[f32]) -> Diff {
    assert_eq!(actual.len(), expected.len(), "diff: length mismatch");
    let (mut max_abs, mut worst, mut sum_abs, mut se, mut ee) = (0f64, 0usize, 0f64, 0f64, 0f64);
    for (i, (&a, &e)) in actual.iter().zip(expected).enumerate() {
        let d = (a as f64 - e as f64).abs();
        let d = if d.is_nan() { f64::INFINITY } else { d };
        if d > max_abs || (i == 0 && d.is_infinite()) {
            max_abs = d;
            worst = i;
        }
        sum_abs += d;
        se += d * d;
        ee += (e as f64) * (e as f64);
    }
    let n = actual.len().max(1) as f64;
    let ratio = |num: f64, den: f64| if num == 0.0 { 0.0 } else { num / den };
    Diff {
        max_abs,
        worst_index: worst,
        mean_abs: sum_abs / n,
        rel_l2: ratio(se.sqrt(), ee.sqrt()),
        nmse: ratio(se, ee),
    }
}

fn unravel(mut i: usize, shape: &[usize]) -> Vec<usize> {
    let mut idx = vec![0; shape.len()];
    for (k, &s) in shape.iter().enumerate().rev() {
        if s > 0 {
            idx[k] = i % s;
            i /= s;
        }
    }
    idx
}

/// Assert element-wise closeness (see [`Tolerance`]). On failure, panics with the
/// name, shape, number of failing elements, the worst element, its index and value pair.
#[track_caller]
pub fn assert_close(name: &str, actual: &[f32], expected: &[f32], shape: &[usize], tol: Tolerance) {
    assert_eq!(
        actual.len(),
        expected.len(),
        "{name}: length {} != expected {} (shape {shape:?})",
        actual.len(),
        expected.len()
    );
    let mut failing = 0usize;
    let mut worst: Option<(usize, f64)> = None;
    for (i, (&a, &e)) in actual.iter().zip(expected).enumerate() {
        let err = (a as f64 - e as f64).abs();
        let bound = tol.abs + tol.rel * (e as f64).abs();
        let excess = if err.is_nan() { f64::INFINITY } else { err - bound };
        if excess > 0.0 {
            failing += 1;
            if worst.is_none_or(|(_, w)| excess > w) {
                worst = Some((i, excess));
            }
        }
    }
    if let Some((i, _)) = worst {
        let d = diff(actual, expected);
        let mut msg = String::new();
        let _ = write!(
            msg,
            "{name} {shape:?}: {failing}/{} elements outside |a-e| <= {:e} + {:e}*|e|; worst at {:?} (flat {i}): actual {} expected {} (|err| {:e}); max abs {:e} at flat {}, nmse {:e}",
            actual.len(),
            tol.abs,
            tol.rel,
            unravel(i, shape),
            actual[i],
            expected[i],
            (actual[i] as f64 - expected[i] as f64).abs(),
            d.max_abs,
            d.worst_index,
            d.nmse
        );
        panic!("{msg}");
    }
}

/// Assert a normalised mean squared error bound, `Σ(a-e)² / Σe² <= max_nmse`;
/// on failure reports the worst element and its index.
#[track_caller]
pub fn assert_nmse(name: &str, actual: &[f32], expected: &[f32], shape: &[usize], max_nmse: f64) {
    let d = diff(actual, expected);
    assert!(
        d.nmse <= max_nmse,
        "{name} {shape:?}: nmse {:e} > {max_nmse:e}; worst at {:?} (flat {}): actual {} expected {} (max abs {:e})",
        d.nmse,
        unravel(d.worst_index, shape),
        d.worst_index,
        actual[d.worst_index],
        expected[d.worst_index],
        d.max_abs
    );
}

/// Assert a relative L2 error bound, `‖a-e‖₂ / ‖e‖₂ <= max_rel` (SPEC §9's "rel").
#[track_caller]
pub fn assert_rel_l2(name: &str, actual: &[f32], expected: &[f32], shape: &[usize], max_rel: f64) {
    let d = diff(actual, expected);
    assert!(
        d.rel_l2 <= max_rel,
        "{name} {shape:?}: rel L2 {:e} > {max_rel:e}; worst at {:?} (flat {}): actual {} expected {} (max abs {:e})",
        d.rel_l2,
        unravel(d.worst_index, shape),
        d.worst_index,
        actual[d.worst_index],
        expected[d.worst_index],
        d.max_abs
    );
}

/// The workspace's `tests/fixtures` directory (this crate lives at `crates/s2m-core`).
pub fn fixtures_dir() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn diff_metrics() {
        let d = diff(&[1.0, 2.0, 4.0], &[1.0, 2.0, 3.0]);
        assert_eq!(d.max_abs, 1.0);
        assert_eq!(d.worst_index, 2);
        assert!((d.nmse - 1.0 / 14.0).abs() < 1e-12);
    }

    #[test]
    #[should_panic(expected = "worst at [1, 0]")]
    fn assert_close_reports_worst() {
        assert_close(
            "x",
            &[0.0, 0.0, 5.0, 0.0],
            &[0.0, 0.0, 0.0, 0.0],
            &[2, 2],
            Tolerance::abs(1e-3),
        );
    }

    #[test]
    #[should_panic]
    fn nan_never_passes() {
        assert_close("x", &[f32::NAN], &[0.0], &[1], Tolerance::abs(1.0));
    }
}
