//! `.json`: the `"s2m-motion"` schema, version 1 — the skeleton and per-frame local rotations,
//! for web and game code (and the HTML preview, which embeds exactly this document).
//!
//! ```json
//! {
//!   "format": "s2m-motion",
//!   "version": 1,
//!   "fps": 30,
//!   "frames": T,
//!   "joints": ["pelvis", "spine1", …, "right_thumb3"],
//!   "parents": [-1, 0, 1, …],
//!   "offsets": [[x, y, z], …],
//!   "smplx_joints": [0, 3, 6, …, 54],
//!   "quaternions": [[x, y, z, w,  x, y, z, w,  …], …]
//! }
//! ```
//!
//! - `fps`: frames per second (integer). `frames`: the number of rows of `quaternions` (≥ 1).
//! - `joints`: the 44 joint names; every other array is in this order. Joint 0 is the root.
//! - `parents`: index into `joints` of each joint's parent, `-1` for the root; a parent always
//!   comes before its children, so one forward pass composes world transforms.
//! - `offsets`: rest translation of each joint from its parent, metres, Y up, the figure facing
//!   +Z with its left side at +X (SMPL-X's frame; three.js's and glTF's axes). The root's is its
//!   rest position. The rest pose has no rotations: world(k) = world(parent) · T(offset) · R(q).
//! - `smplx_joints`: the SMPL-X joint index of each joint.
//! - `quaternions`: one row per frame of `4 × joints` numbers, joint after joint, each a unit
//!   quaternion `x, y, z, w` (three.js's and glTF's order) — the joint's LOCAL rotation
//!   relative to its parent; the root's is always the identity `0, 0, 0, 1`. Consecutive frames
//!   of one joint are sign-continuous (dot ≥ 0), so componentwise lerp + normalise works.
//!   Hands include the skeleton's hand rest pose: our relaxed hand by default, SMPL-X's mean
//!   hand when the skeleton came from a SMPL-X model file (see `export`'s module docs).
//!
//! Numbers are f32 printed in their shortest round-tripping form.

use std::io::Write;

use ndarray::ArrayView2;
use serde::Serialize;

use super::{Skeleton, check_motion, continuous_rotations, io_err};
use crate::error::{Error, Result};

/// The `"format"` value.
pub const FORMAT: &str = "s2m-motion";

/// The `"version"` value.
pub const VERSION: u32 = 1;

/// The document, field order as in the schema.
#[derive(Serialize)]
struct Doc<'a> {
    format: &'static str,
    version: u32,
    fps: u32,
    frames: usize,
    joints: &'a [String],
    parents: Vec<i64>,
    offsets: &'a [[f32; 3]],
    smplx_joints: &'a [usize],
    quaternions: Vec<Vec<f32>>,
}

fn doc<'a>(motion: ArrayView2<'_, f32>, fps: u32, skeleton: &'a Skeleton) -> Result<Doc<'a>> {
    check_motion(motion, fps)?;
    skeleton.validate()?;
    let n = skeleton.len();
    let q = continuous_rotations(motion, skeleton);
    Ok(Doc {
        format: FORMAT,
        version: VERSION,
        fps,
        frames: motion.nrows(),
        joints: &skeleton.names,
        parents: skeleton.parents.iter().map(|p| p.map_or(-1, |p| p as i64)).collect(),
        offsets: &skeleton.offsets,
        smplx_joints: &skeleton.smplx,
        quaternions: q
            .chunks_exact(n)
            .map(|frame| frame.iter().flat_map(|q| q.to_array().map(|x| x as f32)).collect())
            .collect(),
    })
}

/// Writes the `"s2m-motion"` JSON of `motion` at `fps` on `skeleton` to `w` (one line, then
/// `\n`).
/// Errors: as [`super::check_motion`] and [`Skeleton::validate`]; `Io` (path `<writer>`).
pub fn write_json(w: &mut dyn Write, motion: ArrayView2<'_, f32>, fps: u32, skeleton: &Skeleton) -> Result<()> {
    let d = doc(motion, fps, skeleton)?;
    serde_json::to_writer(&mut *w, &d).map_err(|e| io_err(e.into()))?;
    w.write_all(b"\n").map_err(io_err)
}

/// The `"s2m-motion"` JSON as a string (what the HTML preview embeds).
/// Errors: as [`write_json`].
pub fn to_json_string(motion: ArrayView2<'_, f32>, fps: u32, skeleton: &Skeleton) -> Result<String> {
    let d = doc(motion, fps, skeleton)?;
    serde_json::to_string(&d).map_err(|e| Error::InvalidArgument(format!("motion JSON: {e}")))
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::{DQuat, DVec3};
    use serde_json::Value;

    #[test]
    fn json_schema_and_values() {
        let t = 40;
        let m = super::super::tests::motion(t, 44, 1.0);
        let sk = Skeleton::default_smplx_like();
        let mut bytes = Vec::new();
        write_json(&mut bytes, m.view(), 30, &sk).expect("write");
        let v: Value = serde_json::from_slice(&bytes).expect("valid JSON");
        let keys: Vec<&str> = v.as_object().expect("object").keys().map(String::as_str).collect();
        let mut want = vec![
            "format",
            "version",
            "fps",
            "frames",
            "joints",
            "parents",
            "offsets",
            "smplx_joints",
            "quaternions",
        ];
        let mut got = keys.clone();
        got.sort();
        want.sort();
        assert_eq!(got, want, "exactly the schema's keys");
        assert_eq!(v["format"], "s2m-motion");
        assert_eq!(v["version"], 1);
        assert_eq!(v["fps"], 30);
        assert_eq!(v["frames"], t);
        let names: Vec<&str> = v["joints"]
            .as_array()
            .expect("joints")
            .iter()
            .map(|x| x.as_str().expect("name"))
            .collect();
        assert_eq!(names, sk.names);
        let parents: Vec<i64> = v["parents"]
            .as_array()
            .expect("parents")
            .iter()
            .map(|x| x.as_i64().expect("int"))
            .collect();
        assert_eq!(parents[0], -1);
        for (k, &p) in parents.iter().enumerate().skip(1) {
            assert_eq!(Some(p as usize), sk.parents[k]);
            assert!(p >= 0 && (p as usize) < k);
        }
        for k in 0..44 {
            for c in 0..3 {
                assert_eq!(v["offsets"][k][c].as_f64().expect("f") as f32, sk.offsets[k][c]);
            }
        }
        let smplx: Vec<u64> = v["smplx_joints"]
            .as_array()
            .expect("smplx")
            .iter()
            .map(|x| x.as_u64().expect("int"))
            .collect();
        assert_eq!(smplx[..4], [0, 3, 6, 9]);
        assert_eq!(smplx.len(), 44);
        assert_eq!(smplx[43], 54);

        let rows = v["quaternions"].as_array().expect("quaternions");
        assert_eq!(rows.len(), t);
        let mut worst = 0.0f64;
        for (f, row) in rows.iter().enumerate() {
            let row: Vec<f64> = row
                .as_array()
                .expect("row")
                .iter()
                .map(|x| x.as_f64().expect("number"))
                .collect();
            assert_eq!(row.len(), 44 * 4);
            assert_eq!(row[..4], [0.0, 0.0, 0.0, 1.0], "root identity");
            for k in 1..44 {
                // The predicted axis-angle plus the hand rest pose (the relaxed hand here).
                let aa = |c: usize| f64::from(m[[f, 3 * (k - 1) + c]]) + f64::from(sk.mean_of(k)[c]);
                let want = DQuat::from_scaled_axis(DVec3::new(aa(0), aa(1), aa(2))).to_array();
                let got = &row[4 * k..4 * k + 4];
                let diff = |s: f64| (0..4).map(|i| (got[i] - s * want[i]).abs()).fold(0.0, f64::max);
                worst = worst.max(diff(1.0).min(diff(-1.0)));
            }
        }
        eprintln!("json: worst quaternion component difference (up to sign) {worst:.3e}");
        assert!(worst <= 1e-6, "worst {worst:e}");

        // The string form is the same document.
        let s = to_json_string(m.view(), 30, &sk).expect("string");
        assert_eq!(format!("{s}\n").as_bytes(), &bytes[..]);
    }

    #[test]
    fn json_checks_its_input() {
        let sk = Skeleton::default_smplx_like();
        let m = ndarray::Array2::<f32>::zeros((3, 130));
        let mut out = Vec::new();
        assert!(matches!(
            write_json(&mut out, m.view(), 30, &sk),
            Err(Error::InvalidArgument(_))
        ));
        assert!(out.is_empty());
    }
}
