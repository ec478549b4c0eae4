//! The relaxed hand: the rest pose the rig exporters (BVH, glTF, JSON, the HTML preview) add to
//! the predicted finger rotations when no SMPL-X model file is given. Our own numbers, not
//! SMPL-X's mean hand.
//!
//! Why a rest pose at all: the predicted hand values are relative to SMPL-X's mean hand (the
//! `flat_hand_mean=False` convention of TalkSHOW and BEAT2, SPEC §6), so they describe a hand
//! only once a mean is added. SMPL-X's own mean (`hands_meanl`/`hands_meanr`) is in the
//! licensed model file and is used when the user supplies it ([`super::Skeleton::from_smplx_model`]);
//! without it, adding nothing shows a flat, splayed hand bent backwards wherever the prediction
//! is more open than the mean. This module's hand replaces the mean in that case.
//!
//! The pose: every finger joint flexed about its bending axis by the angle of
//! [`RELAXED_FLEXION_DEG`] — the resting "cascade" of a relaxed hand, a gentle curl that
//! increases from the index to the little finger at the knuckles (MCP 20° → 35°), about 40° at
//! the middle joints (PIP) and about 20° at the fingertip joints (DIP); the thumb opposed 42°
//! at its base (a relaxed thumb rests in front of the index finger, not in the palm's plane as
//! in SMPL-X's flat T-pose), 12° at its MCP and 35° at its IP joint.
//!
//! How they were chosen: the ranges of a relaxed hand in the anatomy literature (resting MCP
//! flexion growing toward the little finger, PIP 30–50°, DIP 10–30°, the thumb partly
//! opposed), rounded to a few degrees, then checked on motion that is relative to the mean hand
//! as the model's is, by the share of frames whose total flexion (the measure of
//! [`flexion_deg`]) stays within [-10°, 100°]:
//! - the 2460 frames of the ten real TalkSHOW clips in `../shared/data`: at least 98.7% for
//!   every one of the 30 joints (median 100%);
//! - the bundled demo model's motion for the three real-speech recordings there (1331 frames):
//!   at least 99.5% for every joint (`crates/s2m-core/tests/export.rs` checks one of them).
//!
//! A first try with the DIP joints at 10–18° left the index and middle fingertips bent backwards
//! past −10° in 6–11% of the real frames, hence 20–22°; a thumb base at 25° and IP at 15° left
//! the thumb bent back past −10° in 2.4% and 10% of them, 42° and 35° in at most 0.5%.
//! Nothing here was read from, fitted to or compared with SMPL-X's model file.
//!
//! Axes, in SMPL-X's rest frame (the joint's local frame at rest: rest rotations are the
//! identity), for the LEFT hand; the right hand mirrors them through the YZ plane (an axis
//! `(x, y, z)` becomes `(x, −y, −z)`):
//! - the four fingers: `−Z`, perpendicular to the T-pose finger direction (+X) and to the palm's
//!   normal (−Y), so a positive angle moves the fingertip toward the palm;
//! - thumb base (`thumb1`): `+X`, the hand's long axis: it swings the thumb (pointing forward
//!   and out, +Z) down under the palm (opposition);
//! - thumb MCP and IP (`thumb2`, `thumb3`): `(0.5, 0.4, −0.77)` normalised, perpendicular to the
//!   thumb's own direction (about `(0.82, −0.16, 0.55)`), so the tip moves toward the palm and
//!   the little finger. It is within 5° of the principal rotation axis of TalkSHOW's thumb-tip
//!   joint in the clips above.
//!
//! Each joint's rest rotation is `angle · axis` as an axis-angle vector, the form SMPL-X's mean
//! hand has, and is added to the predicted axis-angle the same way SMPL-X adds its mean.

use glam::{DQuat, DVec3};

/// SMPL-X joints of the hands: 25–39 the left hand, 40–54 the right, each hand's 15 joints in
/// SMPL-X's order (index, middle, pinky, ring, thumb; joints 1, 2, 3 of each).
pub const FIRST_HAND_JOINT: usize = 25;

/// Hand joints (both hands).
pub const HAND_JOINTS: usize = 30;

/// Relaxed flexion in degrees of each finger's proximal, middle and distal joint (SMPL-X's
/// `<finger>1`, `2`, `3`), in SMPL-X's finger order. See the module docs for how they were
/// chosen.
pub const RELAXED_FLEXION_DEG: [(&str, [f64; 3]); 5] = [
    ("index", [20.0, 38.0, 20.0]),
    ("middle", [25.0, 40.0, 22.0]),
    ("pinky", [35.0, 42.0, 22.0]),
    ("ring", [30.0, 41.0, 22.0]),
    ("thumb", [42.0, 12.0, 35.0]),
];

/// The thumb's MCP/IP bending axis of the left hand, before normalisation (module docs).
const THUMB_AXIS_LEFT: [f64; 3] = [0.5, 0.4, -0.77];

/// Which hand, finger (index into [`RELAXED_FLEXION_DEG`]) and joint (0, 1, 2) SMPL-X joint
/// `smplx` is; `None` outside 25–54.
fn hand_joint(smplx: usize) -> Option<(bool, usize, usize)> {
    let i = smplx.checked_sub(FIRST_HAND_JOINT).filter(|&i| i < HAND_JOINTS)?;
    Some((i < 15, (i % 15) / 3, i % 3))
}

/// The unit bending axis of SMPL-X hand joint `smplx` (25–54) in its rest frame: a positive
/// rotation about it flexes the joint (module docs). `None` for other joints.
pub fn bend_axis(smplx: usize) -> Option<DVec3> {
    let (left, finger, joint) = hand_joint(smplx)?;
    let axis = match (RELAXED_FLEXION_DEG[finger].0, joint) {
        ("thumb", 0) => DVec3::X,
        ("thumb", _) => DVec3::from_array(THUMB_AXIS_LEFT).normalize(),
        _ => DVec3::NEG_Z,
    };
    Some(if left {
        axis
    } else {
        DVec3::new(axis.x, -axis.y, -axis.z)
    })
}

/// The relaxed hand as SMPL-X lays out its mean hand: `hands_meanl` then `hands_meanr`, axis-angle
/// radians of joints 25–54 × 3 (the form of [`super::Skeleton::hand_mean`]).
pub fn relaxed_hand() -> [f32; 90] {
    let mut out = [0.0f32; 90];
    for (i, v) in out.chunks_exact_mut(3).enumerate() {
        let smplx = FIRST_HAND_JOINT + i;
        if let (Some(axis), Some((_, finger, joint))) = (bend_axis(smplx), hand_joint(smplx)) {
            let aa = axis * RELAXED_FLEXION_DEG[finger].1[joint].to_radians();
            v.copy_from_slice(&aa.as_vec3().to_array());
        }
    }
    out
}

/// Flexion of a joint's local rotation `q` about its unit bending `axis`, degrees in
/// (−180°, 180°]: the angle of the twist part of `q`'s swing–twist decomposition about the
/// axis, `2·atan2(q.xyz · axis, q.w)` with `q.w ≥ 0`. Positive is flexion (toward the palm),
/// negative hyperextension; rotations about other axes (spread, roll) do not count.
pub fn flexion_deg(q: DQuat, axis: DVec3) -> f64 {
    let q = if q.w < 0.0 { -q } else { q };
    (2.0 * q.xyz().dot(axis).atan2(q.w)).to_degrees()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn relaxed_hand_is_a_gentle_curl_of_its_own_table() {
        let rest = relaxed_hand();
        for i in 0..HAND_JOINTS {
            let smplx = FIRST_HAND_JOINT + i;
            let (left, finger, joint) = hand_joint(smplx).expect("hand joint");
            let axis = bend_axis(smplx).expect("axis");
            assert!((axis.length() - 1.0).abs() < 1e-12);
            let aa = DVec3::from_array([rest[3 * i], rest[3 * i + 1], rest[3 * i + 2]].map(f64::from));
            let f = flexion_deg(DQuat::from_scaled_axis(aa), axis);
            let want = RELAXED_FLEXION_DEG[finger].1[joint];
            assert!((f - want).abs() < 1e-4, "joint {smplx}: {f} vs {want}");
            // A relaxed curl: every joint flexed, none more than 45°.
            assert!((5.0..=45.0).contains(&f), "joint {smplx}: {f}°");
            // The right hand mirrors the left.
            if !left {
                let l = 3 * (i - 15);
                assert_eq!(rest[3 * i], rest[l]);
                assert_eq!([rest[3 * i + 1], rest[3 * i + 2]], [-rest[l + 1], -rest[l + 2]]);
            }
        }
        // Knuckles curl more from the index to the little finger.
        let mcp = |name: &str| RELAXED_FLEXION_DEG.iter().find(|(n, _)| *n == name).expect("finger").1[0];
        assert!(mcp("index") < mcp("middle") && mcp("middle") < mcp("ring") && mcp("ring") < mcp("pinky"));
        assert!(bend_axis(24).is_none() && bend_axis(55).is_none());
    }

    #[test]
    fn flexion_moves_fingertips_toward_the_palm() {
        // T-pose: the left fingers point +X, the right −X, palms face −Y. A positive angle about
        // the bending axis brings the bone's direction toward −Y (the palm side).
        for (smplx, dir) in [(26, DVec3::X), (41, DVec3::NEG_X)] {
            let axis = bend_axis(smplx).expect("axis");
            let moved = DQuat::from_axis_angle(axis, 0.5) * dir;
            assert!(moved.y < -0.4, "joint {smplx}: {moved}");
            assert!((flexion_deg(DQuat::from_axis_angle(axis, 0.5), axis) - 0.5f64.to_degrees()).abs() < 1e-9);
            assert!((flexion_deg(DQuat::from_axis_angle(axis, -0.2), axis) + 0.2f64.to_degrees()).abs() < 1e-9);
        }
        // The thumb's tip goes down and toward the little finger (−Z on the left).
        let thumb = DVec3::new(0.82, -0.16, 0.55).normalize();
        let moved = DQuat::from_axis_angle(bend_axis(39).expect("axis"), 0.5) * thumb;
        assert!(moved.y < thumb.y - 0.2 && moved.z < thumb.z, "{moved}");
        // Rotations about another axis are not flexion; the sign of q does not matter.
        let roll = DQuat::from_axis_angle(DVec3::X, 0.7);
        assert!(flexion_deg(roll, DVec3::NEG_Z).abs() < 1e-12);
        let q = DQuat::from_axis_angle(DVec3::NEG_Z, 0.3);
        assert!((flexion_deg(-q, DVec3::NEG_Z) - flexion_deg(q, DVec3::NEG_Z)).abs() < 1e-12);
    }
}
