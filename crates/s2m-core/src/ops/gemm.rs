//! The fast CPU path's GEMM: [`gemm()`] on f32 ndarray views of any strides.

use ndarray::{ArrayView2, ArrayViewMut2};

use crate::error::{Error, Result};

/// Whether [`gemm()`] overwrites or accumulates into its destination.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Accum {
    /// `c = a · b`.
    Replace,
    /// `c += a · b`.
    Add,
}

/// `c = a · b` or `c += a · b` (see [`Accum`]) for f32 views of any strides, on the calling
/// thread: `a [m, k]`, `b [k, n]` (pass `w.t()` for a PyTorch `[out, in]` weight), `c [m, n]`.
///
/// gemm's f32 kernels (the `gemm-f32` crate; run-time AVX-512 / AVX2+FMA / NEON dispatch),
/// called exactly as the `gemm` umbrella crate calls them. Their reduction order for an
/// element depends only on k, not on the row offset or count, as long as a piece avoids their
/// special small paths: one row (GEMV), at most 256 outputs (dot-product kernels), both m and
/// n ≤ 64 with k > 512 (other k blocking). So callers may split the rows of `c` into pieces of
/// ≥ 16 rows (n ≥ 17, or k ≤ 512 where n ≤ 64) between threads without changing a bit of the
/// result (tested here and in `mdm`).
#[allow(unsafe_code)] // the one call into the raw-pointer GEMM; see SAFETY below
pub fn gemm(mut c: ArrayViewMut2<f32>, a: ArrayView2<f32>, b: ArrayView2<f32>, accum: Accum) -> Result<()> {
    let (m, k) = a.dim();
    let (kb, n) = b.dim();
    if kb != k || c.dim() != (m, n) {
        return Err(Error::InvalidArgument(format!(
            "gemm: [{m}, {k}] · [{kb}, {n}] into {:?}",
            c.shape()
        )));
    }
    if m == 0 || n == 0 {
        return Ok(());
    }
    if k == 0 {
        if accum == Accum::Replace {
            c.fill(0.0);
        }
        return Ok(());
    }
    let (c_rs, c_cs) = (c.strides()[0], c.strides()[1]);
    let (a_rs, a_cs) = (a.strides()[0], a.strides()[1]);
    let (b_rs, b_cs) = (b.strides()[0], b.strides()[1]);
    let (c_ptr, a_ptr, b_ptr) = (c.as_mut_ptr(), a.as_ptr(), b.as_ptr());
    // What gemm 0.19's umbrella `gemm::gemm` does before it calls this same f32 kernel, step for
    // step, so the kernel sees the same problem and gives the same bits: a destination whose
    // columns are closer together than its rows is transposed (cᵀ = bᵀ · aᵀ: the micro-kernel
    // prefers column-major), then a negative stride is flipped to start at the other end.
    let (m, n, mut dst_cs, mut dst_rs, mut lhs, mut lhs_cs, mut lhs_rs, mut rhs, mut rhs_cs, mut rhs_rs) =
        if c_cs.abs() < c_rs.abs() {
            (n, m, c_rs, c_cs, b_ptr, b_rs, b_cs, a_ptr, a_rs, a_cs)
        } else {
            (m, n, c_cs, c_rs, a_ptr, a_cs, a_rs, b_ptr, b_cs, b_rs)
        };
    let mut dst = c_ptr;
    if dst_rs < 0 && m > 0 {
        dst = dst.wrapping_offset((m - 1) as isize * dst_rs);
        dst_rs = -dst_rs;
        lhs = lhs.wrapping_offset((m - 1) as isize * lhs_rs);
        lhs_rs = -lhs_rs;
    }
    if dst_cs < 0 && n > 0 {
        dst = dst.wrapping_offset((n - 1) as isize * dst_cs);
        dst_cs = -dst_cs;
        rhs = rhs.wrapping_offset((n - 1) as isize * rhs_cs);
        rhs_cs = -rhs_cs;
    }
    if lhs_cs < 0 && k > 0 {
        lhs = lhs.wrapping_offset((k - 1) as isize * lhs_cs);
        lhs_cs = -lhs_cs;
        rhs = rhs.wrapping_offset((k - 1) as isize * rhs_rs);
        rhs_rs = -rhs_rs;
    }
    // SAFETY: the kernel reads lhs[i, p] = *(lhs + i·lhs_rs + p·lhs_cs) for i < m, p < k,
    // rhs[p, j] likewise for p < k, j < n, and reads (when read_dst) and writes dst[i, j] for
    // i < m, j < n; nothing else. The pointers and strides are those of ndarray views of exactly
    // these shapes (checked above, none empty), whose every in-shape index addresses an
    // initialised f32 inside the view's allocation (the views' invariant; `as_ptr` is element
    // [0, 0], so negative strides are fine). The re-addressing above keeps that: a transpose
    // swaps m with n, lhs with rhs and each view's two strides (the same elements), and a flip
    // moves a pointer to the last in-shape element along that axis and negates the stride (the
    // same elements, in reverse order), so every `wrapping_offset` lands inside the view.
    // `c` is a mutable view: its elements do not overlap one another, and it cannot overlap
    // `a` or `b`, which are shared borrows alive at the same time. `Parallelism::None` runs on
    // this thread only.
    unsafe {
        gemm_f32::gemm::f32::get_gemm_fn()(
            m,
            n,
            k,
            dst,
            dst_cs,
            dst_rs,
            accum == Accum::Add,
            lhs,
            lhs_cs,
            lhs_rs,
            rhs,
            rhs_cs,
            rhs_rs,
            1.0,
            1.0,
            false,
            false,
            false,
            gemm_common::Parallelism::None,
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ops::tests::rand2;
    use crate::testing::{Tolerance, assert_close};
    use ndarray::{Array2, Axis, s};

    /// The definition, in f64.
    fn naive(a: ArrayView2<f32>, b: ArrayView2<f32>) -> Array2<f32> {
        Array2::from_shape_fn((a.nrows(), b.ncols()), |(i, j)| {
            (0..a.ncols()).map(|p| a[[i, p]] as f64 * b[[p, j]] as f64).sum::<f64>() as f32
        })
    }

    #[test]
    fn gemm_matches_definition_for_any_strides() {
        for &(m, k, n) in &[(1, 1, 1), (7, 5, 3), (37, 129, 64), (64, 512, 33), (3, 300, 301)] {
            let a = rand2(m, k, 1);
            let w = rand2(n, k, 2); // a PyTorch [out, in] weight: b = wᵀ
            let want = naive(a.view(), w.t());
            let mut c = Array2::<f32>::zeros((m, n));
            gemm(c.view_mut(), a.view(), w.t(), Accum::Replace).unwrap();
            // abs 1e-5: f32 sums of <= 512 products of magnitude <= 0.25
            let tol = Tolerance::abs(1e-5);
            assert_close("gemm", c.as_slice().unwrap(), want.as_slice().unwrap(), &[m, n], tol);
            // accumulate, into a strided (transposed) destination
            let mut ct = Array2::<f32>::ones((n, m));
            gemm(ct.view_mut().reversed_axes(), a.view(), w.t(), Accum::Add).unwrap();
            let want1 = want.t().mapv(|v| v + 1.0);
            let got1 = ct.as_standard_layout().to_owned();
            assert_close(
                "gemm add",
                got1.as_slice().unwrap(),
                want1.as_standard_layout().as_slice().unwrap(),
                &[n, m],
                tol,
            );
        }
        // sliced operands (column blocks of a packed matrix, as attention uses them)
        let qkv = rand2(11, 24, 3);
        let (q, kk) = (qkv.slice(s![.., 0..8]), qkv.slice(s![.., 8..16]));
        let mut sc = Array2::<f32>::zeros((11, 11));
        gemm(sc.view_mut(), q, kk.t(), Accum::Replace).unwrap();
        let want = naive(q, kk.t());
        assert_close(
            "gemm sliced",
            sc.as_slice().unwrap(),
            want.as_slice().unwrap(),
            &[11, 11],
            Tolerance::abs(1e-6),
        );
        // k = 0, empty outputs, bad shapes
        let mut c = Array2::<f32>::ones((2, 3));
        gemm(
            c.view_mut(),
            Array2::zeros((2, 0)).view(),
            Array2::zeros((0, 3)).view(),
            Accum::Replace,
        )
        .unwrap();
        assert!(c.iter().all(|&v| v == 0.0));
        gemm(
            Array2::zeros((0, 3)).view_mut(),
            Array2::zeros((0, 4)).view(),
            Array2::zeros((4, 3)).view(),
            Accum::Add,
        )
        .unwrap();
        assert!(
            gemm(
                c.view_mut(),
                Array2::zeros((2, 4)).view(),
                Array2::zeros((5, 3)).view(),
                Accum::Add
            )
            .is_err()
        );
    }

    #[test]
    fn gemm_rows_split_is_bitwise_identical() {
        // What lets the forward split tokens between threads without changing the result: the
        // output rows of X·Wᵀ, or the output columns of W·Xᵀ (the fast forward's layout), cut
        // into pieces of >= 16 (a 1-row product takes gemm's GEMV path, and one of <= 256 output
        // values its dot-product kernels: other orders).
        let (m, k, n) = (301, 1024, 96);
        let a = rand2(m, k, 4);
        let w = rand2(n, k, 5);
        let mut full = Array2::<f32>::zeros((m, n));
        gemm(full.view_mut(), a.view(), w.t(), Accum::Replace).unwrap();
        let at = a.t().as_standard_layout().into_owned(); // Xᵀ [k, m]
        let mut full_t = Array2::<f32>::zeros((n, m));
        gemm(full_t.view_mut(), w.view(), at.view(), Accum::Replace).unwrap();
        for cut in [16, 17, 64, 150, 151, 285] {
            let mut parts = Array2::<f32>::zeros((m, n));
            let (top, bottom) = parts.view_mut().split_at(Axis(0), cut);
            gemm(top, a.slice(s![..cut, ..]), w.t(), Accum::Replace).unwrap();
            gemm(bottom, a.slice(s![cut.., ..]), w.t(), Accum::Replace).unwrap();
            assert_eq!(parts, full, "rows split at {cut}");
            let mut parts = Array2::<f32>::zeros((n, m));
            let (left, right) = parts.view_mut().split_at(Axis(1), cut);
            gemm(left, w.view(), at.slice(s![.., ..cut]), Accum::Replace).unwrap();
            gemm(right, w.view(), at.slice(s![.., cut..]), Accum::Replace).unwrap();
            assert_eq!(parts, full_t, "columns split at {cut}");
        }
    }
}
