"""How the erf constants of `crates/s2m-core/src/ops/simd.rs` (ERF_P, ERF_Q) were fitted.

    python fit_erf_f32.py        (numpy + mpmath; prints the f32 constants and the fit errors)

Two weighted-minimax polynomial fits (Lawson's algorithm: iteratively reweighted least squares
on a dense grid, against mpmath at 40 digits):
  central |x| <= A:      erf(x) = x + x·P(x²), P of degree 5, minimising the abs error of erf;
  tail    A < t <= B:    erfc(t) = exp(t·Q(t) - t), Q of degree 7, minimising the RELATIVE error
                         of erfc (so GELU's negative tail, x/2·erfc(|x|/√2), keeps relative accuracy).
Beyond B erf rounds to ±1 in f32. The Rust example `cpu_kernels erf` measures the f32 result on
every f32 in [0, 6].
"""
import mpmath as mp
import numpy as np

mp.mp.dps = 40
A = 0.921875  # split point (exact in f32)
B = 3.925  # erfc(B) < 3e-8


def lawson(X, y, w, iters=300):
    """Coefficients c minimising max |w·(X c - y)| (approximately)."""
    u = np.ones(len(y)) / len(y)
    for _ in range(iters):
        W = np.sqrt(u) * w
        c, *_ = np.linalg.lstsq(X * W[:, None], y * W, rcond=None)
        e = np.abs(w * (X @ c - y))
        u = u * e
        u /= u.sum()
    return c, e.max()


a = np.linspace(1e-6, A, 4000)
target = np.array([float(mp.erf(mp.mpf(x)) / mp.mpf(x) - 1) for x in a])
cp, ep = lawson(np.stack([(a * a) ** k for k in range(6)], 1), target, a)
t = np.linspace(A, B, 6000)
target = np.array([float(mp.log(mp.erfc(mp.mpf(x))) / mp.mpf(x) + 1) for x in t])
cq, eq = lawson(np.stack([t**k for k in range(8)], 1), target, t)
print("ERF_P =", [float(np.float32(v)) for v in cp], f"(abs fit error of erf {ep:.2e})")
print("ERF_Q =", [float(np.float32(v)) for v in cq], f"(rel fit error of erfc {eq:.2e})")
