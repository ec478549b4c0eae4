"""Refit the erf / erfc coefficients used by shaders/math.wgsl (least squares, relative error).

    .venv/bin/python crates/s2m-gpu/tools/fit_erf.py

small:  erf(u) = u * P(u^2),           u in [0, 1],    P of degree 6
tail:   erfc(u) = exp(-u^2) * Q(t),    u in [0.5, 10], t = 1 / (1 + u/2), Q of degree 9
Prints the coefficients (lowest order first) and the relative fit errors (1.4e-9, 1.6e-9).
"""
import math

import mpmath
import numpy as np

mpmath.mp.dps = 30


def fit(xs, target, basis, deg):
    a = np.vstack([basis**k for k in range(deg + 1)]).T
    c, *_ = np.linalg.lstsq(a / target[:, None], np.ones_like(target), rcond=None)
    return c, float(np.max(np.abs(a @ c / target - 1)))


u = np.cos(np.linspace(0, np.pi, 4000)) * 0.5 + 0.5
u = u[u > 1e-6]
small, e_small = fit(u, np.array([math.erf(v) / v for v in u]), u**2, 6)

lo, hi = 1 / (1 + 0.5 * 10), 1 / (1 + 0.5 * 0.5)
t = np.cos(np.linspace(0, np.pi, 6000)) * 0.5 * (hi - lo) + 0.5 * (hi + lo)
uu = (1 / t - 1) / 0.5
tail, e_tail = fit(uu, np.array([float(mpmath.erfc(v) * mpmath.exp(v * v)) for v in uu]), t, 9)

print("small P (erf(u)/u in u^2):", ", ".join(repr(float(v)) for v in small), f"rel err {e_small:.2e}")
print("tail Q (erfc(u)exp(u^2) in t):", ", ".join(repr(float(v)) for v in tail), f"rel err {e_tail:.2e}")
