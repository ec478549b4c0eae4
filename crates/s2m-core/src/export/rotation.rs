//! Rotation maths shared by the exporters, in f64 on [`glam`] types.
//!
//! Conventions: axis-angle vectors are radians (direction = axis, length = angle, right-handed);
//! quaternions are unit `xyzw`; matrices act on column vectors (`v' = R v`); Euler angles follow
//! BVH's `Zrotation Xrotation Yrotation` channel order, `R = Rz(z) · Rx(x) · Ry(y)` (intrinsic
//! Z, then X, then Y — glam's `EulerRot::ZXY`).

use glam::{DMat3, DQuat};

/// Below this angle (radians) `sin(θ/2)/θ` and `cos(θ/2)` come from their Taylor series: the
/// division by a tiny θ is avoided, and the truncation error (θ⁴/3840 < 3e-20) is far below
/// f64 precision.
const SMALL_ANGLE: f64 = 1e-4;

/// When `cos x` (the Euler X angle) is below this, ZXY is treated as gimbal-locked. The
/// general formula's error grows like 1e-16 / cos x and the locked formula's like 2 cos x, so
/// 1e-8 balances them at about 2e-8 in any matrix entry.
const GIMBAL_COS: f64 = 1e-8;

/// The unit quaternion of an axis-angle vector `v` (radians). `|v| = 0` gives the identity
/// exactly; tiny angles use the series, so nothing divides by a small number. Angles beyond π
/// are fine (the quaternion simply has `w < 0`).
pub fn quat_from_axis_angle(v: [f64; 3]) -> DQuat {
    let t2 = v[0] * v[0] + v[1] * v[1] + v[2] * v[2];
    if t2 == 0.0 {
        return DQuat::IDENTITY;
    }
    let t = t2.sqrt();
    // k = sin(θ/2) / θ, w = cos(θ/2).
    let (k, w) = if t < SMALL_ANGLE {
        (0.5 - t2 / 48.0, 1.0 - t2 / 8.0)
    } else {
        let (s, c) = (0.5 * t).sin_cos();
        (s / t, c)
    };
    normalized(DQuat::from_xyzw(k * v[0], k * v[1], k * v[2], w))
}

/// `q / |q|` without glam's (feature-gated) zero-length assertion; a zero quaternion, which
/// the callers never produce, stays the identity.
pub fn normalized(q: DQuat) -> DQuat {
    let n = q.length();
    if n > 0.0 && n.is_finite() {
        q / n
    } else {
        DQuat::IDENTITY
    }
}

/// Euler angles `[z, x, y]` (radians) with `R(q) = Rz(z) · Rx(x) · Ry(y)`:
/// `x ∈ [-π/2, π/2]`, `z, y ∈ (-π, π]`. At gimbal lock (`|x| = π/2`) only `z ± y` is
/// determined; `y = 0` is chosen.
pub fn euler_zxy(q: DQuat) -> [f64; 3] {
    let m = DMat3::from_quat(q);
    // glam is column-major: r(i, j) = row i, column j = m.col(j)[i].
    let r = |i: usize, j: usize| m.col(j)[i];
    // Rz·Rx·Ry = | cz·cy − sz·sx·sy   −sz·cx   cz·sy + sz·sx·cy |
    //            | sz·cy + cz·sx·sy    cz·cx   sz·sy − cz·sx·cy |
    //            |     −cx·sy            sx         cx·cy       |
    let cx = r(0, 1).hypot(r(1, 1));
    let x = r(2, 1).atan2(cx);
    let [z, y] = if cx > GIMBAL_COS {
        [(-r(0, 1)).atan2(r(1, 1)), (-r(2, 0)).atan2(r(2, 2))]
    } else {
        // cx = 0: r(0,0) = cos(z ± y), r(1,0) = sin(z ± y) (+ for sx = 1, − for sx = −1).
        [r(1, 0).atan2(r(0, 0)), 0.0]
    };
    // `+ 0.0` turns −0 into 0, so the identity prints as `0.000000`, not `-0.000000`.
    [z + 0.0, x + 0.0, y + 0.0]
}

/// Flip the sign of `q` when that brings it closer to `prev` (`q·prev < 0`): the same rotation,
/// but consecutive keys of one joint stay on one hemisphere, so componentwise interpolation
/// does not take the long way round.
pub fn same_hemisphere(q: DQuat, prev: DQuat) -> DQuat {
    if q.dot(prev) < 0.0 { -q } else { q }
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::{DVec3, EulerRot};

    fn mat_diff(a: DMat3, b: DMat3) -> f64 {
        (0..3)
            .flat_map(|j| (0..3).map(move |i| (j, i)))
            .map(|(j, i)| (a.col(j)[i] - b.col(j)[i]).abs())
            .fold(0.0, f64::max)
    }

    #[test]
    fn zero_and_tiny_angles() {
        assert_eq!(quat_from_axis_angle([0.0; 3]), DQuat::IDENTITY);
        for &t in &[1e-30, 1e-12, 1e-6, 9.9e-5, 1e-4, 1.01e-4, 1e-3] {
            let v = DVec3::new(0.3, -0.5, 0.8).normalize() * t;
            let q = quat_from_axis_angle(v.to_array());
            // Reference: glam's normalise-then-sin/cos path, accurate for these angles in f64.
            let r = DQuat::from_axis_angle(v.normalize(), t);
            let d = (q - r).length();
            assert!(d < 1e-15, "angle {t}: |q − ref| = {d:e}");
            assert!((q.length() - 1.0).abs() < 1e-15);
        }
    }

    #[test]
    fn euler_zxy_round_trips_including_gimbal_lock() {
        let id = euler_zxy(DQuat::IDENTITY);
        assert!(id.iter().all(|a| *a == 0.0 && a.is_sign_positive()), "{id:?}");
        let mut worst = 0.0f64;
        let pi = std::f64::consts::PI;
        let angles = [-pi + 1e-5, -2.0, -0.7, 0.0, 0.3, 1.5, pi - 1e-5, pi];
        let xs = [
            -std::f64::consts::FRAC_PI_2,
            -std::f64::consts::FRAC_PI_2 + 1e-9,
            -1.2,
            0.0,
            0.9,
            std::f64::consts::FRAC_PI_2 - 1e-7,
            std::f64::consts::FRAC_PI_2 - 1e-12,
            std::f64::consts::FRAC_PI_2,
        ];
        for &z in &angles {
            for &x in &xs {
                for &y in &angles {
                    let q = DQuat::from_euler(EulerRot::ZXY, z, x, y);
                    let [ez, ex, ey] = euler_zxy(q);
                    let back = DMat3::from_rotation_z(ez) * DMat3::from_rotation_x(ex) * DMat3::from_rotation_y(ey);
                    worst = worst.max(mat_diff(back, DMat3::from_quat(q)));
                }
            }
        }
        eprintln!("euler_zxy: worst matrix entry difference {worst:.3e}");
        assert!(worst < 1e-7, "worst matrix entry difference {worst:e}");
    }
}
