//! `.bvh` (Biovision hierarchy) of the 44-joint [`Skeleton`], for Blender and other animation
//! tools.
//!
//! - `HIERARCHY`: `ROOT pelvis` with `CHANNELS 6 Xposition Yposition Zposition Zrotation
//!   Xrotation Yrotation`, every other joint `CHANNELS 3 Zrotation Xrotation Yrotation`, an
//!   `End Site` under each leaf (head, finger tips: 0.8 × the leaf's own offset, for display).
//!   Joints are written depth-first, children in skeleton order.
//! - Lengths are METRES (Y up, the figure facing +Z): Blender's importer reads them at its
//!   default scale 1.0, like the BVH files Blender itself exports; tools that assume
//!   centimetres need a scale of 100. The root's `OFFSET` is zero and its position channels
//!   hold its position (the skeleton's root offset, constant: the pelvis stays at rest), which
//!   readers that add `OFFSET` and readers that ignore it both place the same way.
//! - `MOTION`: `Frames: T`, `Frame Time: 1/fps`, one line per frame, the channels in
//!   hierarchy order. Rotations are degrees; a joint's rotation is `R = Rz(z) · Rx(x) · Ry(y)`
//!   — BVH applies channels in the order listed — obtained axis-angle → quaternion → ZXY Euler
//!   in f64 (`x ∈ [-90°, 90°]`; at gimbal lock `y = 0`). Hands include the skeleton's hand
//!   rest pose (our relaxed hand, or SMPL-X's mean hand from a model file). Values have 6
//!   decimals (µm, 1e-6°).

use std::io::Write;

use ndarray::ArrayView2;

use super::rotation::euler_zxy;
use super::{Skeleton, check_motion, io_err, local_rotations};
use crate::error::Result;

/// Length of an `End Site` relative to its leaf joint's own offset.
const END_SITE_SCALE: f32 = 0.8;

/// Writes the BVH of `motion` at `fps` on `skeleton` to `w`.
/// Errors: as [`super::check_motion`] and [`Skeleton::validate`]; `Io` (path `<writer>`).
pub fn write_bvh(w: &mut dyn Write, motion: ArrayView2<'_, f32>, fps: u32, skeleton: &Skeleton) -> Result<()> {
    check_motion(motion, fps)?;
    skeleton.validate()?;
    let children = skeleton.children();
    let mut order = Vec::with_capacity(skeleton.len());
    let mut text = String::from("HIERARCHY\n");
    hierarchy(skeleton, &children, 0, 0, &mut order, &mut text);
    text.push_str(&format!(
        "MOTION\nFrames: {}\nFrame Time: {:.8}\n",
        motion.nrows(),
        1.0 / f64::from(fps)
    ));
    w.write_all(text.as_bytes()).map_err(io_err)?;

    let n = skeleton.len();
    let root = skeleton.offsets[0];
    let q = local_rotations(motion, skeleton);
    let mut line = String::with_capacity(n * 3 * 12 + 40);
    for frame in q.chunks_exact(n) {
        line.clear();
        line.push_str(&format!("{:.6} {:.6} {:.6}", root[0], root[1], root[2]));
        for &k in &order {
            let [z, x, y] = euler_zxy(frame[k]);
            line.push_str(&format!(
                " {:.6} {:.6} {:.6}",
                z.to_degrees(),
                x.to_degrees(),
                y.to_degrees()
            ));
        }
        line.push('\n');
        w.write_all(line.as_bytes()).map_err(io_err)?;
    }
    Ok(())
}

/// The `ROOT`/`JOINT` block of joint `k` at `depth`, appending `k` and its descendants to
/// `order` (the channel order of every frame line).
fn hierarchy(sk: &Skeleton, children: &[Vec<usize>], k: usize, depth: usize, order: &mut Vec<usize>, out: &mut String) {
    let pad = "\t".repeat(depth);
    order.push(k);
    if depth == 0 {
        out.push_str(&format!("ROOT {}\n{{\n", sk.names[k]));
        out.push_str("\tOFFSET 0.000000 0.000000 0.000000\n");
        out.push_str("\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n");
    } else {
        let o = sk.offsets[k];
        out.push_str(&format!("{pad}JOINT {}\n{pad}{{\n", sk.names[k]));
        out.push_str(&format!("{pad}\tOFFSET {:.6} {:.6} {:.6}\n", o[0], o[1], o[2]));
        out.push_str(&format!("{pad}\tCHANNELS 3 Zrotation Xrotation Yrotation\n"));
    }
    if children[k].is_empty() {
        let o = sk.offsets[k];
        let len = o.iter().map(|x| x * x).sum::<f32>().sqrt();
        // A zero-length leaf (a degenerate model file) still gets a visible tip.
        let tip = if len > 1e-4 {
            o.map(|x| END_SITE_SCALE * x)
        } else {
            [0.0, 0.02, 0.0]
        };
        out.push_str(&format!(
            "{pad}\tEnd Site\n{pad}\t{{\n{pad}\t\tOFFSET {:.6} {:.6} {:.6}\n{pad}\t}}\n",
            tip[0], tip[1], tip[2]
        ));
    }
    for &c in &children[k] {
        hierarchy(sk, children, c, depth + 1, order, out);
    }
    out.push_str(&format!("{pad}}}\n"));
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::export::rotation::quat_from_axis_angle;
    use glam::{DMat3, DQuat};

    /// What a reader needs from a BVH: joints in file order with their offsets and channels,
    /// and the frames.
    struct Parsed {
        names: Vec<String>,
        parents: Vec<Option<usize>>,
        offsets: Vec<[f64; 3]>,
        channels: Vec<Vec<String>>,
        end_sites: usize,
        frame_time: f64,
        frames: Vec<Vec<f64>>,
    }

    /// A small, strict BVH parser (whitespace tokens, braces checked).
    fn parse(text: &str) -> Parsed {
        let mut tok = text.split_whitespace().peekable();
        let mut next = || tok.next().expect("unexpected end of file").to_string();
        let num = |s: String| -> f64 { s.parse().unwrap_or_else(|_| panic!("number: {s:?}")) };
        assert_eq!(next(), "HIERARCHY");
        let mut p = Parsed {
            names: vec![],
            parents: vec![],
            offsets: vec![],
            channels: vec![],
            end_sites: 0,
            frame_time: 0.0,
            frames: vec![],
        };
        // Stack of open blocks: Some(joint) or None for an End Site.
        let mut stack: Vec<Option<usize>> = vec![];
        let mut first = true;
        loop {
            let t = next();
            match t.as_str() {
                "ROOT" | "JOINT" => {
                    assert_eq!(t == "ROOT", first, "ROOT first, then JOINTs");
                    first = false;
                    p.names.push(next());
                    p.parents.push(stack.iter().rev().find_map(|s| *s));
                    assert_eq!(next(), "{");
                    assert_eq!(next(), "OFFSET");
                    p.offsets.push([num(next()), num(next()), num(next())]);
                    assert_eq!(next(), "CHANNELS");
                    let n: usize = next().parse().expect("channel count");
                    p.channels.push((0..n).map(|_| next()).collect());
                    stack.push(Some(p.names.len() - 1));
                }
                "End" => {
                    assert_eq!(next(), "Site");
                    assert_eq!(next(), "{");
                    assert_eq!(next(), "OFFSET");
                    let _ = [num(next()), num(next()), num(next())];
                    assert_eq!(next(), "}");
                    p.end_sites += 1;
                }
                "}" => {
                    stack.pop().expect("unbalanced }");
                    if stack.is_empty() {
                        break;
                    }
                }
                other => panic!("unexpected token {other:?}"),
            }
        }
        assert_eq!(next(), "MOTION");
        assert_eq!(next(), "Frames:");
        let frames: usize = next().parse().expect("frames");
        assert_eq!(next(), "Frame");
        assert_eq!(next(), "Time:");
        p.frame_time = num(next());
        let per_frame: usize = p.channels.iter().map(Vec::len).sum();
        for _ in 0..frames {
            p.frames.push((0..per_frame).map(|_| num(next())).collect());
        }
        assert!(tok.next().is_none(), "trailing data");
        p
    }

    /// The rotation a joint's channels describe, applied in the order they are listed.
    fn matrix_from_channels(names: &[String], values: &[f64]) -> DMat3 {
        names.iter().zip(values).fold(DMat3::IDENTITY, |m, (c, &deg)| {
            let a = deg.to_radians();
            match c.as_str() {
                "Xrotation" => m * DMat3::from_rotation_x(a),
                "Yrotation" => m * DMat3::from_rotation_y(a),
                "Zrotation" => m * DMat3::from_rotation_z(a),
                _ => m,
            }
        })
    }

    fn max_entry_diff(a: DMat3, b: DMat3) -> f64 {
        (a - b).to_cols_array().iter().fold(0.0, |m, x| m.max(x.abs()))
    }

    /// Writes, parses back and compares every joint's rotation matrix with the source
    /// axis-angle's (plus the skeleton's hand rest pose). Returns the worst entry
    /// difference, its frame and joint.
    fn round_trip(motion: &ndarray::Array2<f32>, sk: &Skeleton) -> (f64, usize, String) {
        let mut bytes = Vec::new();
        write_bvh(&mut bytes, motion.view(), 30, sk).expect("write");
        let p = parse(std::str::from_utf8(&bytes).expect("utf-8"));
        assert_eq!(p.names.len(), 44);
        assert_eq!(p.end_sites, 11, "head + 10 finger tips");
        assert!((p.frame_time - 1.0 / 30.0).abs() < 1e-8);
        assert_eq!(p.frames.len(), motion.nrows());
        assert_eq!(
            p.channels[0],
            [
                "Xposition",
                "Yposition",
                "Zposition",
                "Zrotation",
                "Xrotation",
                "Yrotation"
            ]
        );
        let mut worst = (0.0f64, 0usize, String::new());
        for (f, values) in p.frames.iter().enumerate() {
            let mut at = 0;
            for (i, name) in p.names.iter().enumerate() {
                let chans = &p.channels[i];
                let vals = &values[at..at + chans.len()];
                at += chans.len();
                let k = sk.names.iter().position(|n| n == name).expect("known joint");
                let want = if k == 0 {
                    // Root: at rest, positioned at its offset.
                    for (v, o) in vals.iter().zip(sk.offsets[0]) {
                        assert!((v - f64::from(o)).abs() < 1e-6);
                    }
                    DMat3::IDENTITY
                } else {
                    let mean = sk.mean_of(k);
                    let aa = |c: usize| f64::from(motion[[f, 3 * (k - 1) + c]]) + f64::from(mean[c]);
                    DMat3::from_quat(DQuat::from_scaled_axis(glam::DVec3::new(aa(0), aa(1), aa(2))))
                };
                let d = max_entry_diff(matrix_from_channels(chans, vals), want);
                if d > worst.0 {
                    worst = (d, f, name.clone());
                }
            }
        }
        worst
    }

    #[test]
    fn bvh_hierarchy_matches_the_skeleton() {
        let sk = Skeleton::default_smplx_like();
        let m = super::super::tests::motion(2, 5, 0.3);
        let mut bytes = Vec::new();
        write_bvh(&mut bytes, m.view(), 30, &sk).expect("write");
        let p = parse(std::str::from_utf8(&bytes).expect("utf-8"));
        for (i, name) in p.names.iter().enumerate() {
            let k = sk.names.iter().position(|n| n == name).expect("joint");
            let parent = p.parents[i].map(|pi| p.names[pi].clone());
            assert_eq!(parent, sk.parents[k].map(|pk| sk.names[pk].clone()), "{name}");
            let want = if k == 0 { [0.0; 3] } else { sk.offsets[k] };
            for (got, want) in p.offsets[i].iter().zip(want) {
                assert!((got - f64::from(want)).abs() <= 5e-7, "{name}");
            }
            if k > 0 {
                assert_eq!(p.channels[i], ["Zrotation", "Xrotation", "Yrotation"]);
            }
        }
    }

    #[test]
    fn bvh_rotations_match_the_axis_angles() {
        // 8 hard rows (zero, tiny, ±π, beyond π, gimbal lock) then random rotations up to
        // several radians.
        let m = super::super::tests::motion(200, 21, 1.5);
        let (worst, frame, joint) = round_trip(&m, &Skeleton::default_smplx_like());
        eprintln!("bvh: worst matrix entry difference {worst:.3e} (frame {frame}, {joint})");
        assert!(worst <= 1e-4, "worst {worst:e} at frame {frame}, {joint}");
    }

    #[test]
    fn bvh_adds_the_mean_hand() {
        let mut sk = Skeleton::default_smplx_like();
        let mut mean = [0.0f32; 90];
        for (i, x) in mean.iter_mut().enumerate() {
            *x = 0.05 * ((i % 7) as f32 - 3.0);
        }
        sk.hand_mean = Some(mean);
        let m = super::super::tests::motion(20, 8, 0.6);
        let (worst, frame, joint) = round_trip(&m, &sk);
        assert!(worst <= 1e-4, "worst {worst:e} at frame {frame}, {joint}");
        // And the mean really changes the hands: zero motion gives the mean hand's rotation.
        let zero = ndarray::Array2::<f32>::zeros((1, 129));
        let mut bytes = Vec::new();
        write_bvh(&mut bytes, zero.view(), 30, &sk).expect("write");
        let p = parse(std::str::from_utf8(&bytes).expect("utf-8"));
        let i = p.names.iter().position(|n| n == "left_index1").expect("joint");
        let at: usize = p.channels[..i].iter().map(Vec::len).sum();
        let got = matrix_from_channels(&p.channels[i], &p.frames[0][at..at + 3]);
        let q = quat_from_axis_angle([f64::from(mean[0]), f64::from(mean[1]), f64::from(mean[2])]);
        assert!(max_entry_diff(got, DMat3::from_quat(q)) < 1e-6);
        assert!(max_entry_diff(got, DMat3::IDENTITY) > 0.01);
    }

    #[test]
    fn bvh_checks_its_input() {
        let sk = Skeleton::default_smplx_like();
        let mut out = Vec::new();
        let m = ndarray::Array2::<f32>::zeros((0, 129));
        assert!(write_bvh(&mut out, m.view(), 30, &sk).is_err());
        let mut bad = sk.clone();
        bad.names[3] = "spine 3".into();
        let m = ndarray::Array2::<f32>::zeros((1, 129));
        assert!(write_bvh(&mut out, m.view(), 30, &bad).is_err());
        assert!(out.is_empty());
    }
}
