//! `.glb` (binary glTF 2.0) of the 44-joint [`Skeleton`] and a figure skinned to it, for
//! Blender, three.js, Babylon.js, game engines and glTF viewers.
//!
//! - One node per joint, named as the skeleton, `translation` = the rest offset (metres, Y up,
//!   facing +Z — glTF's own axes), hierarchy through `children`; node 0 (the pelvis) is a root
//!   of the scene.
//! - One skin over all 44 joints (`skeleton` = node 0) with inverse bind matrices (the inverse
//!   of each joint's rest transform: a translation, the rest pose having no rotations), so
//!   importers build an armature.
//! - The figure: node 44, `"s2m_body"`, the scene's other root, with `mesh` 0 and `skin` 0 and no
//!   transform of its own (a skinned mesh is placed by its joints). One mesh of one triangle
//!   primitive ([`BodyMesh`]: capsules and ellipsoids along the bones, about 2500 vertices)
//!   with `POSITION` (rest pose, with min/max), `NORMAL`, `COLOR_0` (linear RGBA, normalised
//!   bytes), `JOINTS_0` (bytes) and `WEIGHTS_0` (normalised bytes: every vertex follows one
//!   joint with weight 1) and `u16` indices; one material, `"s2m_body"` (white base colour times
//!   the vertex colours, not metallic, roughness 0.8).
//! - One animation, `"s2m"`: a `rotation` channel per joint (the root's is the identity),
//!   `LINEAR`, input = frame times `n / fps` seconds (with min/max), output = unit xyzw
//!   quaternions, consecutive keys of a joint on one hemisphere. Hands include the skeleton's
//!   hand rest pose (our relaxed hand, or SMPL-X's mean hand from a model file).
//! - One buffer (the GLB's BIN chunk): times, the inverse bind matrices, the mesh's attributes
//!   and indices, then each joint's rotations; every buffer view starts at a multiple of 4.
//!   Chunks are padded to 4 bytes (JSON with spaces, BIN with zeros).
//!
//! The Khronos glTF validator reports no errors, warnings, infos or hints on these files
//! (`tests/browser/validate-glb.sh`).

use std::io::Write;

use ndarray::ArrayView2;
use serde_json::json;

use super::mesh::BodyMesh;
use super::{Skeleton, check_motion, continuous_rotations, io_err};
use crate::error::{Error, Result};

/// glTF component types FLOAT, UNSIGNED_BYTE, UNSIGNED_SHORT.
const FLOAT: u32 = 5126;
const UNSIGNED_BYTE: u32 = 5121;
const UNSIGNED_SHORT: u32 = 5123;

/// glTF buffer view targets ARRAY_BUFFER (vertex attributes) and ELEMENT_ARRAY_BUFFER (indices).
const ARRAY_BUFFER: u32 = 34962;
const ELEMENT_ARRAY_BUFFER: u32 = 34963;

/// GLB magic (`glTF`), version, and chunk types (`JSON`, `BIN\0`).
const GLB_MAGIC: u32 = 0x4654_6C67;
const GLB_VERSION: u32 = 2;
const CHUNK_JSON: u32 = 0x4E4F_534A;
const CHUNK_BIN: u32 = 0x004E_4942;

/// The mesh's part of the BIN chunk and its accessors, buffer views and primitive.
struct MeshBlock {
    bytes: Vec<u8>,
    views: Vec<serde_json::Value>,
    accessors: Vec<serde_json::Value>,
    primitive: serde_json::Value,
}

/// sRGB byte → linear byte (glTF's vertex colours are linear).
fn linear_byte(c: u8) -> u8 {
    let x = f64::from(c) / 255.0;
    let l = if x <= 0.04045 {
        x / 12.92
    } else {
        ((x + 0.055) / 1.055).powf(2.4)
    };
    (l * 255.0).round() as u8
}

/// Lays out `mesh` at `offset` bytes into the buffer, its views numbered from `first_view` and
/// its accessors from `first_accessor`. The mesh has fewer than 65 536 vertices and every joint
/// index is below 256 (the skeleton has 44).
fn mesh_block(mesh: &BodyMesh, offset: usize, first_view: usize, first_accessor: usize) -> MeshBlock {
    let nv = mesh.vertex_count();
    let mut bytes = Vec::with_capacity(nv * 36 + mesh.indices.len() * 2 + 2);
    let mut views = Vec::new();
    let mut view = |bytes: &mut Vec<u8>, start: usize, target: u32| {
        views.push(
            json!({"buffer": 0, "byteOffset": offset + start, "byteLength": bytes.len() - start,
                          "target": target}),
        );
        while !bytes.len().is_multiple_of(4) {
            bytes.push(0);
        }
    };
    let (mut lo, mut hi) = ([f32::INFINITY; 3], [f32::NEG_INFINITY; 3]);
    let start = bytes.len();
    for p in &mesh.positions {
        for c in 0..3 {
            lo[c] = lo[c].min(p[c]);
            hi[c] = hi[c].max(p[c]);
            bytes.extend_from_slice(&p[c].to_le_bytes());
        }
    }
    view(&mut bytes, start, ARRAY_BUFFER);
    let start = bytes.len();
    for n in &mesh.normals {
        for x in n {
            bytes.extend_from_slice(&x.to_le_bytes());
        }
    }
    view(&mut bytes, start, ARRAY_BUFFER);
    let start = bytes.len();
    for &j in &mesh.joints {
        bytes.extend_from_slice(&[j as u8, 0, 0, 0]);
    }
    view(&mut bytes, start, ARRAY_BUFFER);
    let start = bytes.len();
    for _ in 0..nv {
        bytes.extend_from_slice(&[255, 0, 0, 0]);
    }
    view(&mut bytes, start, ARRAY_BUFFER);
    let start = bytes.len();
    for c in &mesh.colors {
        bytes.extend_from_slice(&[linear_byte(c[0]), linear_byte(c[1]), linear_byte(c[2]), 255]);
    }
    view(&mut bytes, start, ARRAY_BUFFER);
    let start = bytes.len();
    for &i in &mesh.indices {
        bytes.extend_from_slice(&(i as u16).to_le_bytes());
    }
    view(&mut bytes, start, ELEMENT_ARRAY_BUFFER);

    let v = |k: usize| first_view + k;
    let accessors = vec![
        json!({"bufferView": v(0), "componentType": FLOAT, "count": nv, "type": "VEC3", "min": lo, "max": hi}),
        json!({"bufferView": v(1), "componentType": FLOAT, "count": nv, "type": "VEC3"}),
        json!({"bufferView": v(2), "componentType": UNSIGNED_BYTE, "count": nv, "type": "VEC4"}),
        json!({"bufferView": v(3), "componentType": UNSIGNED_BYTE, "normalized": true, "count": nv, "type": "VEC4"}),
        json!({"bufferView": v(4), "componentType": UNSIGNED_BYTE, "normalized": true, "count": nv, "type": "VEC4"}),
        json!({"bufferView": v(5), "componentType": UNSIGNED_SHORT, "count": mesh.indices.len(), "type": "SCALAR"}),
    ];
    let a = |k: usize| first_accessor + k;
    let primitive = json!({
        "attributes": {"POSITION": a(0), "NORMAL": a(1), "JOINTS_0": a(2), "WEIGHTS_0": a(3), "COLOR_0": a(4)},
        "indices": a(5),
        "material": 0,
        "mode": 4,
    });
    MeshBlock {
        bytes,
        views,
        accessors,
        primitive,
    }
}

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
    let mesh = BodyMesh::for_skeleton(skeleton);
    if mesh.vertex_count() > usize::from(u16::MAX) {
        return Err(Error::InvalidArgument(format!(
            "the figure has {} vertices; a .glb's u16 indices address 65 535",
            mesh.vertex_count()
        )));
    }
    // Byte layout of the BIN chunk (every view starts at a multiple of 4).
    let times_len = t.checked_mul(4).ok_or_else(too_long)?;
    let ibm_len = n * 64;
    let block = mesh_block(&mesh, times_len + ibm_len, 2, 2);
    let rot_at = times_len + ibm_len + block.bytes.len();
    let rot_len = t.checked_mul(16).ok_or_else(too_long)?;
    let bin_len = rot_len
        .checked_mul(n)
        .and_then(|r| r.checked_add(rot_at))
        .filter(|&l| l <= u32::MAX as usize - (1 << 20))
        .ok_or_else(too_long)?;

    let times: Vec<f32> = (0..t).map(|f| (f as f64 / f64::from(fps)) as f32).collect();
    let rest = skeleton.rest_positions();
    let children = skeleton.children();
    let mut nodes: Vec<serde_json::Value> = (0..n)
        .map(|k| {
            let mut node = json!({"name": skeleton.names[k], "translation": skeleton.offsets[k]});
            if !children[k].is_empty() {
                node["children"] = json!(children[k]);
            }
            node
        })
        .collect();
    nodes.push(json!({"name": "s2m_body", "mesh": 0, "skin": 0}));
    let mut accessors = vec![
        json!({"bufferView": 0, "componentType": FLOAT, "count": t, "type": "SCALAR",
               "min": [times[0]], "max": [times[t - 1]]}),
        json!({"bufferView": 1, "componentType": FLOAT, "count": n, "type": "MAT4"}),
    ];
    accessors.extend(block.accessors);
    let rot_view = 2 + block.views.len();
    let first_rot = accessors.len();
    let mut samplers = Vec::with_capacity(n);
    let mut channels = Vec::with_capacity(n);
    for k in 0..n {
        accessors.push(
            json!({"bufferView": rot_view, "byteOffset": k * rot_len, "componentType": FLOAT,
                              "count": t, "type": "VEC4"}),
        );
        samplers.push(json!({"input": 0, "output": first_rot + k, "interpolation": "LINEAR"}));
        channels.push(json!({"sampler": k, "target": {"node": k, "path": "rotation"}}));
    }
    let mut views = vec![
        json!({"buffer": 0, "byteOffset": 0, "byteLength": times_len}),
        json!({"buffer": 0, "byteOffset": times_len, "byteLength": ibm_len}),
    ];
    views.extend(block.views);
    views.push(json!({"buffer": 0, "byteOffset": rot_at, "byteLength": rot_len * n}));
    let doc = json!({
        "asset": {"version": "2.0", "generator": concat!("s2m ", env!("CARGO_PKG_VERSION"))},
        "scene": 0,
        "scenes": [{"name": "s2m", "nodes": [0, n]}],
        "nodes": nodes,
        "skins": [{"name": "s2m", "joints": (0..n).collect::<Vec<_>>(), "skeleton": 0,
                   "inverseBindMatrices": 1}],
        "meshes": [{"name": "s2m_body", "primitives": [block.primitive]}],
        "materials": [{"name": "s2m_body", "pbrMetallicRoughness": {
            "baseColorFactor": [1.0, 1.0, 1.0, 1.0], "metallicFactor": 0.0, "roughnessFactor": 0.8}}],
        "animations": [{"name": "s2m", "channels": channels, "samplers": samplers}],
        "accessors": accessors,
        "bufferViews": views,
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
    let mut bin = Vec::with_capacity(8 + rot_at);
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
    bin.extend_from_slice(&block.bytes);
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
        assert_eq!(nodes.len(), 45, "44 joints and the figure");
        for (k, node) in nodes[..44].iter().enumerate() {
            assert_eq!(node.name(), Some(sk.names[k].as_str()));
            let (tr, rot, scale) = node.transform().decomposed();
            assert_eq!(tr, sk.offsets[k]);
            assert_eq!((rot, scale), ([0.0, 0.0, 0.0, 1.0], [1.0; 3]));
            let kids: Vec<usize> = node.children().map(|c| c.index()).collect();
            assert_eq!(kids, sk.children()[k], "{}", sk.names[k]);
        }
        let scene = doc.default_scene().expect("scene");
        assert_eq!(scene.nodes().map(|n| n.index()).collect::<Vec<_>>(), [0, 44]);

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
                    // The predicted axis-angle plus the hand rest pose (the relaxed hand here).
                    let aa = |c: usize| f64::from(m[[f, 3 * (k - 1) + c]]) + f64::from(sk.mean_of(k)[c]);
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

    /// The figure: a root node with the mesh and the skin (no transform of its own), one
    /// triangle primitive whose attributes read back as [`BodyMesh::for_skeleton`] wrote
    /// them — positions and normals exactly, linear colours, one joint per vertex with
    /// weight 1 — and one material.
    #[test]
    fn glb_has_a_skinned_figure() {
        let m = super::super::tests::motion(10, 5, 0.3);
        let sk = Skeleton::default_smplx_like();
        let mut bytes = Vec::new();
        write_glb(&mut bytes, m.view(), 30, &sk).expect("write");
        let g = ::gltf::Gltf::from_slice(&bytes).expect("valid glb");
        let blob = g.blob.as_deref().expect("BIN chunk");
        let doc = &g.document;
        let body = doc.nodes().nth(44).expect("figure node");
        assert_eq!(body.name(), Some("s2m_body"));
        assert_eq!(
            body.transform().decomposed(),
            ([0.0; 3], [0.0, 0.0, 0.0, 1.0], [1.0; 3])
        );
        assert_eq!(body.skin().map(|s| s.index()), Some(0));
        let mesh = body.mesh().expect("mesh");
        assert_eq!((doc.meshes().count(), doc.materials().count()), (1, 1));
        let prims: Vec<_> = mesh.primitives().collect();
        assert_eq!(prims.len(), 1);
        let prim = &prims[0];
        assert_eq!(prim.mode(), ::gltf::mesh::Mode::Triangles);
        assert_eq!(prim.material().index(), Some(0));
        let want = BodyMesh::for_skeleton(&sk);
        let r = prim.reader(|_| Some(blob));
        let pos: Vec<[f32; 3]> = r.read_positions().expect("POSITION").collect();
        let nrm: Vec<[f32; 3]> = r.read_normals().expect("NORMAL").collect();
        let idx: Vec<u32> = r.read_indices().expect("indices").into_u32().collect();
        let joints: Vec<[u16; 4]> = r.read_joints(0).expect("JOINTS_0").into_u16().collect();
        let weights: Vec<[f32; 4]> = r.read_weights(0).expect("WEIGHTS_0").into_f32().collect();
        let colors: Vec<[u8; 4]> = r.read_colors(0).expect("COLOR_0").into_rgba_u8().collect();
        assert_eq!(
            (pos, nrm, idx),
            (want.positions.clone(), want.normals.clone(), want.indices.clone())
        );
        for (v, (j, w)) in joints.iter().zip(&weights).enumerate() {
            assert_eq!(*j, [want.joints[v], 0, 0, 0], "vertex {v}");
            assert_eq!(*w, [1.0, 0.0, 0.0, 0.0], "vertex {v}");
        }
        for (c, s) in colors.iter().zip(&want.colors) {
            assert_eq!(c[..3], s.map(linear_byte), "linear colours");
            assert_eq!(c[3], 255);
        }
        let bb = prim.bounding_box();
        assert!(bb.max[1] > 1.7 && bb.min[1] < 0.9, "{bb:?}");
        eprintln!(
            "glb figure: {} vertices, {} triangles; {} bytes for 10 frames",
            want.vertex_count(),
            want.triangle_count(),
            bytes.len()
        );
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
