//! `.glb` (binary glTF 2.0) of the 44-joint [`Skeleton`], for Blender, three.js, Babylon.js,
//! game engines and glTF viewers.
//!
//! - One node per joint, named as the skeleton, `translation` = the rest offset (metres, Y up,
//!   facing +Z — glTF's own axes), hierarchy through `children`; node 0 (the pelvis) is the
//!   scene's root.
//! - One skin over all 44 joints (`skeleton` = node 0) with inverse bind matrices (the inverse
//!   of each joint's rest transform: a translation, the rest pose having no rotations), so
//!   importers build an armature. There is no mesh.
//! - One animation, `"s2m"`: a `rotation` channel per joint (the root's is the identity),
//!   `LINEAR`, input = frame times `n / fps` seconds (with min/max), output = unit xyzw
//!   quaternions, consecutive keys of a joint on one hemisphere. Hands include SMPL-X's mean
//!   hand when the skeleton has it.
//! - One buffer (the GLB's BIN chunk): times, then the inverse bind matrices, then each joint's
//!   rotations; every accessor offset is a multiple of 4. Chunks are padded to 4 bytes (JSON
//!   with spaces, BIN with zeros).

use std::io::Write;

use ndarray::ArrayView2;
use serde_json::json;

use super::{Skeleton, check_motion, continuous_rotations, io_err};
use crate::error::{Error, Result};

/// glTF component type FLOAT.
const FLOAT: u32 = 5126;

/// GLB magic (`glTF`), version, and chunk types (`JSON`, `BIN\0`).
const GLB_MAGIC: u32 = 0x4654_6C67;
const GLB_VERSION: u32 = 2;
const CHUNK_JSON: u32 = 0x4E4F_534A;
const CHUNK_BIN: u32 = 0x004E_4942;

/// Writes the `.glb` of `motion` at `fps` on `skeleton` to `w`.
/// Errors: as [`super::check_motion`] and [`Skeleton::validate`]; `InvalidArgument` when the
/// motion is too long for a GLB (4 GiB); `Io` (path `<writer>`).
pub fn write_glb(w: &mut dyn Write, motion: ArrayView2<'_, f32>, fps: u32, skeleton: &Skeleton) -> Result<()> {
    check_motion(motion, fps)?;
    skeleton.validate()?;
    let t = motion.nrows();
    let n = skeleton.len();
    let too_long = || {
        Error::InvalidArgument(format!(
            "{t} frames do not fit in a .glb (its binary chunk is limited to 4 GiB)"
        ))
    };
    // Byte layout of the BIN chunk (everything f32, so every offset is a multiple of 4).
    let times_len = t.checked_mul(4).ok_or_else(too_long)?;
    let ibm_len = n * 64;
    let rot_len = t.checked_mul(16).ok_or_else(too_long)?;
    let bin_len = rot_len
        .checked_mul(n)
        .and_then(|r| r.checked_add(times_len + ibm_len))
        .filter(|&l| l <= u32::MAX as usize - (1 << 20))
        .ok_or_else(too_long)?;

    let times: Vec<f32> = (0..t).map(|f| (f as f64 / f64::from(fps)) as f32).collect();
    let rest = skeleton.rest_positions();
    let children = skeleton.children();
    let nodes: Vec<serde_json::Value> = (0..n)
        .map(|k| {
            let mut node = json!({"name": skeleton.names[k], "translation": skeleton.offsets[k]});
            if !children[k].is_empty() {
                node["children"] = json!(children[k]);
            }
            node
        })
        .collect();
    let mut accessors = vec![
        json!({"bufferView": 0, "componentType": FLOAT, "count": t, "type": "SCALAR",
               "min": [times[0]], "max": [times[t - 1]]}),
        json!({"bufferView": 1, "componentType": FLOAT, "count": n, "type": "MAT4"}),
    ];
    let mut samplers = Vec::with_capacity(n);
    let mut channels = Vec::with_capacity(n);
    for k in 0..n {
        accessors.push(
            json!({"bufferView": 2, "byteOffset": k * rot_len, "componentType": FLOAT,
                              "count": t, "type": "VEC4"}),
        );
        samplers.push(json!({"input": 0, "output": 2 + k, "interpolation": "LINEAR"}));
        channels.push(json!({"sampler": k, "target": {"node": k, "path": "rotation"}}));
    }
    let doc = json!({
        "asset": {"version": "2.0", "generator": concat!("s2m ", env!("CARGO_PKG_VERSION"))},
        "scene": 0,
        "scenes": [{"name": "s2m", "nodes": [0]}],
        "nodes": nodes,
        "skins": [{"name": "s2m", "joints": (0..n).collect::<Vec<_>>(), "skeleton": 0,
                   "inverseBindMatrices": 1}],
        "animations": [{"name": "s2m", "channels": channels, "samplers": samplers}],
        "accessors": accessors,
        "bufferViews": [
            {"buffer": 0, "byteOffset": 0, "byteLength": times_len},
            {"buffer": 0, "byteOffset": times_len, "byteLength": ibm_len},
            {"buffer": 0, "byteOffset": times_len + ibm_len, "byteLength": rot_len * n},
        ],
        "buffers": [{"byteLength": bin_len}],
    });
    let mut json_chunk = serde_json::to_vec(&doc).map_err(|e| Error::InvalidArgument(format!("glTF JSON: {e}")))?;
    while json_chunk.len() % 4 != 0 {
        json_chunk.push(b' ');
    }
    let total = 12 + 8 + json_chunk.len() + 8 + bin_len;
    let total = u32::try_from(total).map_err(|_| too_long())?;

    let mut head = Vec::with_capacity(28);
    for v in [GLB_MAGIC, GLB_VERSION, total, json_chunk.len() as u32, CHUNK_JSON] {
        head.extend_from_slice(&v.to_le_bytes());
    }
    w.write_all(&head).map_err(io_err)?;
    w.write_all(&json_chunk).map_err(io_err)?;
    let mut bin = Vec::with_capacity(8 + times_len + ibm_len);
    bin.extend_from_slice(&(bin_len as u32).to_le_bytes());
    bin.extend_from_slice(&CHUNK_BIN.to_le_bytes());
    for x in &times {
        bin.extend_from_slice(&x.to_le_bytes());
    }
    for p in &rest {
        // Column-major inverse of the rest transform (a translation by the rest position).
        let m = [
            1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, -p[0], -p[1], -p[2], 1.0,
        ];
        for x in m {
            bin.extend_from_slice(&(x as f32).to_le_bytes());
        }
    }
    w.write_all(&bin).map_err(io_err)?;
    let q = continuous_rotations(motion, skeleton);
    let mut rot = Vec::with_capacity(rot_len);
    for k in 0..n {
        rot.clear();
        for f in 0..t {
            for x in q[f * n + k].to_array() {
                rot.extend_from_slice(&(x as f32).to_le_bytes());
            }
        }
        w.write_all(&rot).map_err(io_err)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::{DQuat, DVec3};

    #[test]
    fn glb_loads_with_the_gltf_crate() {
        let t = 90;
        let m = super::super::tests::motion(t, 33, 1.2);
        let sk = Skeleton::default_smplx_like();
        let mut bytes = Vec::new();
        write_glb(&mut bytes, m.view(), 30, &sk).expect("write");
        assert_eq!(bytes.len() % 4, 0);

        let g = ::gltf::Gltf::from_slice(&bytes).expect("valid glb");
        let blob = g.blob.as_deref().expect("BIN chunk");
        let doc = &g.document;
        let nodes: Vec<_> = doc.nodes().collect();
        assert_eq!(nodes.len(), 44);
        for (k, node) in nodes.iter().enumerate() {
            assert_eq!(node.name(), Some(sk.names[k].as_str()));
            let (tr, rot, scale) = node.transform().decomposed();
            assert_eq!(tr, sk.offsets[k]);
            assert_eq!((rot, scale), ([0.0, 0.0, 0.0, 1.0], [1.0; 3]));
            let kids: Vec<usize> = node.children().map(|c| c.index()).collect();
            assert_eq!(kids, sk.children()[k], "{}", sk.names[k]);
        }
        let scene = doc.default_scene().expect("scene");
        assert_eq!(scene.nodes().map(|n| n.index()).collect::<Vec<_>>(), [0]);

        let skin = doc.skins().next().expect("skin");
        assert_eq!(skin.joints().count(), 44);
        let ibm: Vec<[[f32; 4]; 4]> = skin
            .reader(|_| Some(blob))
            .read_inverse_bind_matrices()
            .expect("ibm")
            .collect();
        let rest = sk.rest_positions();
        for k in 0..44 {
            for c in 0..3 {
                assert!((f64::from(ibm[k][3][c]) + rest[k][c]).abs() < 1e-6);
            }
        }

        let anim = doc.animations().next().expect("animation");
        let channels: Vec<_> = anim.channels().collect();
        assert_eq!(channels.len(), 44, "one channel per joint");
        let mut targets: Vec<usize> = channels.iter().map(|c| c.target().node().index()).collect();
        targets.sort();
        assert_eq!(targets, (0..44).collect::<Vec<_>>());
        let mut worst = 0.0f64;
        for ch in &channels {
            assert_eq!(ch.target().property(), ::gltf::animation::Property::Rotation);
            assert_eq!(ch.sampler().interpolation(), ::gltf::animation::Interpolation::Linear);
            let input = ch.sampler().input();
            assert_eq!(
                (input.min(), input.max()),
                (Some(json!([0.0])), Some(json!([(89.0f64 / 30.0) as f32])))
            );
            let reader = ch.reader(|_| Some(blob));
            let times: Vec<f32> = reader.read_inputs().expect("inputs").collect();
            assert_eq!(times.len(), t);
            for (f, &x) in times.iter().enumerate() {
                assert_eq!(x, (f as f64 / 30.0) as f32);
            }
            let ::gltf::animation::util::ReadOutputs::Rotations(rots) = reader.read_outputs().expect("outputs") else {
                panic!("rotation outputs");
            };
            let k = ch.target().node().index();
            let mut prev = [0.0f32, 0.0, 0.0, 1.0];
            for (f, q) in rots.into_f32().enumerate() {
                let want = if k == 0 {
                    DQuat::IDENTITY
                } else {
                    let aa = |c: usize| f64::from(m[[f, 3 * (k - 1) + c]]);
                    DQuat::from_scaled_axis(DVec3::new(aa(0), aa(1), aa(2)))
                };
                let got = DQuat::from_array(q.map(f64::from));
                // Largest component difference, up to the quaternion's sign.
                let diff = |s: f64| (got - want * s).to_array().iter().fold(0.0f64, |m, x| m.max(x.abs()));
                worst = worst.max(diff(1.0).min(diff(-1.0)));
                assert!((got.length() - 1.0).abs() < 1e-6, "normalised");
                let dot: f32 = (0..4).map(|i| q[i] * prev[i]).sum();
                assert!(f == 0 || dot >= 0.0, "hemisphere-continuous");
                prev = q;
            }
        }
        eprintln!("glb: worst quaternion component difference (up to sign) {worst:.3e}");
        assert!(worst <= 1e-6, "worst {worst:e}");
    }

    #[test]
    fn glb_single_frame_and_layout() {
        let m = super::super::tests::motion(1, 2, 0.2);
        let sk = Skeleton::default_smplx_like();
        let mut bytes = Vec::new();
        write_glb(&mut bytes, m.view(), 30, &sk).expect("write");
        let u32_at = |i: usize| u32::from_le_bytes([bytes[i], bytes[i + 1], bytes[i + 2], bytes[i + 3]]);
        assert_eq!(u32_at(0), GLB_MAGIC);
        assert_eq!(u32_at(4), 2);
        assert_eq!(u32_at(8) as usize, bytes.len());
        let json_len = u32_at(12) as usize;
        assert_eq!(json_len % 4, 0);
        assert_eq!(u32_at(16), CHUNK_JSON);
        let bin_at = 20 + json_len;
        assert_eq!(u32_at(bin_at + 4), CHUNK_BIN);
        assert_eq!(u32_at(bin_at) as usize, bytes.len() - bin_at - 8);
        let g = ::gltf::Gltf::from_slice(&bytes).expect("valid glb");
        for a in g.document.accessors() {
            let view = a.view().expect("view");
            assert_eq!((view.offset() + a.offset()) % 4, 0);
        }
    }
}
