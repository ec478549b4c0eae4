//! The simple figure the GLB ([`super::gltf`]) and the HTML preview ([`super::html`]) draw: a
//! low-poly mannequin generated from the skeleton's rest pose, every vertex rigidly attached to
//! one joint (skin weight 1), so it moves exactly as the joints do.
//!
//! Parts, each a closed surface of revolution (a pole at each end, rings of vertices between):
//! - the torso as four rounded segments of elliptic section, one per spine segment (hips on the
//!   pelvis, the abdomen on `spine1`, the lower chest on `spine2`, the upper chest on `spine3`),
//!   meeting at the spine joints with the same section, so the trunk reads as one piece at
//!   rest and bends at the joints;
//! - the neck, the shoulder girdle (collar → shoulder), the upper arm and the forearm as
//!   capsules (a cylinder with a hemisphere of its own radius at each end; the radius may
//!   differ at the two ends);
//! - the head as an ellipsoid on the head joint, with a small nose on its +Z (front) side so
//!   the facing reads at a glance;
//! - each palm as a flat ellipsoid on the wrist spanning the knuckles, and every finger
//!   segment (and the thumb's base, wrist → `thumb1`) as a thin capsule; the last segment of
//!   each finger runs from its `3` joint 0.8 × that joint's own offset further (as the BVH's
//!   end sites).
//!
//! Sizes are adult proportions of our own (torso 0.27–0.33 m wide and 0.19–0.21 m deep, upper
//! arm 10 cm thick, fingers 1.4–1.9 cm), scaled with the skeleton by the pelvis-to-neck
//! distance (0.50 m on [`super::Skeleton::default_smplx_like`]); lengths come from the
//! skeleton. A joint whose name is not one of SMPL-X's gets a plain capsule from its parent
//! (radius 15% of the bone's length, 5–40 mm), a leaf such a sphere, so any skeleton draws.
//! Colours: the trunk and head light grey, the left arm and hand blue, the right orange, the
//! nose red (the preview's colours).
//!
//! Coordinates are the skeleton's rest pose (metres, Y up, facing +Z): with rest rotations the
//! identity, joint `j`'s skinning transform is `world_j · T(−rest_j)`. Triangles wind
//! counter-clockwise seen from outside (glTF's front faces); normals point out and are unit.

use glam::DVec3;

use super::Skeleton;

/// A triangle mesh in the rest pose, each vertex following one joint.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct BodyMesh {
    /// Vertex positions, metres, in the skeleton's rest frame.
    pub positions: Vec<[f32; 3]>,
    /// Unit outward vertex normals.
    pub normals: Vec<[f32; 3]>,
    /// sRGB colour of each vertex, 0–255.
    pub colors: Vec<[u8; 3]>,
    /// The joint (index into the skeleton) each vertex follows, with weight 1.
    pub joints: Vec<u16>,
    /// Triangles, three vertex indices each, counter-clockwise seen from outside.
    pub indices: Vec<u32>,
}

/// Colours (sRGB): trunk and head, left limbs, right limbs, nose.
const BODY: [u8; 3] = [0xc9, 0xcc, 0xd3];
const LEFT: [u8; 3] = [0x6a, 0xa9, 0xf5];
const RIGHT: [u8; 3] = [0xf5, 0xa2, 0x5a];
const NOSE: [u8; 3] = [0xe8, 0x70, 0x6a];

/// Pelvis-to-neck distance of the default skeleton, metres: sizes are scaled by a skeleton's
/// own distance over this one.
const REFERENCE_TORSO: f64 = 0.50;

/// Sectors (vertices around) and rings (between the poles) of each kind of part.
const TORSO_SEGMENT: (usize, usize) = (20, 4); // rings per end cap
const HEAD: (usize, usize) = (18, 10);
const SMALL: (usize, usize) = (10, 6); // nose, palms
const LIMB: (usize, usize) = (12, 3); // rings per hemisphere
const FINGER: (usize, usize) = (8, 2);

/// Length of a finger's last segment relative to its `3` joint's own offset (as BVH end sites).
const FINGERTIP_SCALE: f64 = 0.8;

impl BodyMesh {
    /// The figure of `skeleton`.
    pub fn for_skeleton(skeleton: &Skeleton) -> Self {
        Self::build(&skeleton.names, &skeleton.parents, &skeleton.offsets)
    }

    /// The figure of any skeleton given as joint names, parents (before their children) and
    /// rest offsets from the parent (the root's: its position). Names of SMPL-X's joints
    /// (`spine1`, `left_elbow`, `right_index2`, …) get their body part; others a capsule.
    /// At most 65 536 joints; the three slices have one entry per joint.
    pub fn build(names: &[String], parents: &[Option<usize>], offsets: &[[f32; 3]]) -> Self {
        let n = names.len().min(parents.len()).min(offsets.len()).min(1 << 16);
        let mut rest: Vec<DVec3> = Vec::with_capacity(n);
        for k in 0..n {
            let o = DVec3::from_array(offsets[k].map(f64::from));
            let base = parents[k].filter(|&p| p < k).map_or(DVec3::ZERO, |p| rest[p]);
            rest.push(base + o);
        }
        let parent = |k: usize| parents[k].filter(|&p| p < k);
        let find = |name: &str| names[..n].iter().position(|x| x == name);
        let scale = match (find("pelvis"), find("neck")) {
            (Some(a), Some(b)) => (rest[b].distance(rest[a]) / REFERENCE_TORSO).clamp(0.25, 4.0),
            _ => 1.0,
        };
        let s = scale;
        let mut children = vec![Vec::new(); n];
        for k in 0..n {
            if let Some(p) = parent(k) {
                children[p].push(k);
            }
        }
        let mut b = Builder::default();
        for k in 0..n {
            let (side, part) = split_name(&names[k]);
            let limb = match side {
                Some(true) => LEFT,
                Some(false) => RIGHT,
                None => BODY,
            };
            if let Some(p) = parent(k) {
                let (a, e) = (rest[p], rest[k]);
                let j = p as u16; // a segment moves with the joint it starts at
                let half_length = 0.5 * a.distance(e);
                match (part, finger_of(part)) {
                    // Torso: elliptic sections [half width (X), half depth (Z), cap depth] at the
                    // two ends; the upper chest stops short of the neck joint, its top rounding
                    // into the shoulders.
                    ("spine1", _) => b.torso(j, a - (e - a) * 0.2, e, [0.15, 0.105, 0.07], [0.135, 0.095, 0.04], s),
                    ("spine2", _) => b.torso(j, a, e, [0.135, 0.095, 0.04], [0.145, 0.1, 0.04], s),
                    ("spine3", _) => b.torso(j, a, e, [0.145, 0.1, 0.04], [0.16, 0.105, 0.04], s),
                    ("neck", _) => b.torso(j, a, a + (e - a) * 0.72, [0.16, 0.105, 0.04], [0.165, 0.095, 0.05], s),
                    ("collar", _) => {} // inside the upper chest
                    ("head", _) => b.capsule(j, BODY, a, e, 0.055 * s, 0.048 * s, LIMB),
                    ("shoulder", _) => b.capsule(j, BODY, a, e, 0.05 * s, 0.046 * s, LIMB),
                    ("elbow", _) => b.capsule(j, limb, a, e, 0.05 * s, 0.041 * s, LIMB),
                    ("wrist", _) => b.capsule(j, limb, a, e, 0.04 * s, 0.029 * s, LIMB),
                    ("thumb1", _) => b.capsule(j, limb, a, e, 0.017 * s, 0.015 * s, FINGER),
                    ("thumb2", _) => b.capsule(j, limb, a, e, 0.0145 * s, 0.0125 * s, FINGER),
                    ("thumb3", _) => b.capsule(j, limb, a, e, 0.0115 * s, 0.0105 * s, FINGER),
                    (_, Some((_, 1))) => {} // wrist to knuckle: inside the palm
                    (_, Some((w, joint))) => {
                        let r = if joint == 2 { 0.0095 } else { 0.0085 };
                        b.capsule(j, limb, a, e, r * w * s, (r - 0.0007) * w * s, FINGER);
                    }
                    _ => {
                        let r = (0.3 * half_length).clamp(0.005, 0.04);
                        b.capsule(j, limb, a, e, r, r, LIMB);
                    }
                }
            }
            let here = rest[k];
            let up = parent(k).map_or(DVec3::Y, |p| (here - rest[p]).normalize_or(DVec3::Y));
            if part == "wrist" {
                let knuckles: Vec<(usize, &str)> = children[k]
                    .iter()
                    .map(|&c| (c, split_name(&names[c]).1))
                    .filter(|(_, p)| matches!(*p, "index1" | "middle1" | "ring1" | "pinky1"))
                    .collect();
                if !knuckles.is_empty() {
                    let mid = knuckles.iter().map(|&(c, _)| rest[c]).sum::<DVec3>() / knuckles.len() as f64;
                    let at = |name: &str| knuckles.iter().find(|(_, p)| *p == name).map(|&(c, _)| rest[c]);
                    let across = match (at("index1"), at("pinky1")) {
                        (Some(i), Some(p)) => i - p,
                        _ => DVec3::Z,
                    };
                    let axis = (mid - here).normalize_or(DVec3::X);
                    let half = 0.5 * mid.distance(here);
                    let width = 0.5 * (across - axis * across.dot(axis)).length() + 0.012 * s;
                    b.ellipsoid(
                        k as u16,
                        limb,
                        here + axis * half,
                        frame(axis, across),
                        [1.1 * half + 0.005 * s, width, 0.016 * s],
                        SMALL,
                    );
                }
            }
            if !children[k].is_empty() {
                continue;
            }
            // Leaves: the head, the fingertips, or a sphere.
            let j = k as u16;
            if part == "head" {
                let centre = here + up * (0.085 * s) + DVec3::Z * (0.01 * s);
                b.ellipsoid(
                    j,
                    BODY,
                    centre,
                    frame(up, DVec3::X),
                    [0.112 * s, 0.082 * s, 0.098 * s],
                    HEAD,
                );
                let nose = here + up * (0.065 * s) + DVec3::Z * (0.092 * s);
                b.ellipsoid(
                    j,
                    NOSE,
                    nose,
                    frame(DVec3::Z, DVec3::X),
                    [0.028 * s, 0.016 * s, 0.02 * s],
                    SMALL,
                );
            } else if let Some((w, 3)) = finger_of(part) {
                let own = DVec3::from_array(offsets[k].map(f64::from));
                let tip = here + own * FINGERTIP_SCALE;
                let r = if part == "thumb3" { 0.0105 } else { 0.0078 * w };
                b.capsule(j, limb, here, tip, r * s, 0.82 * r * s, FINGER);
            } else {
                let own = DVec3::from_array(offsets[k].map(f64::from)).length();
                let r = (0.3 * own).clamp(0.01, 0.05);
                b.ellipsoid(j, limb, here, frame(up, DVec3::X), [r, r, r], SMALL);
            }
        }
        b.mesh
    }

    /// Number of vertices.
    pub fn vertex_count(&self) -> usize {
        self.positions.len()
    }

    /// Number of triangles.
    pub fn triangle_count(&self) -> usize {
        self.indices.len() / 3
    }
}

/// `(Some(true) for left_ / Some(false) for right_ / None, the rest of the name)`.
fn split_name(name: &str) -> (Option<bool>, &str) {
    if let Some(p) = name.strip_prefix("left_") {
        (Some(true), p)
    } else if let Some(p) = name.strip_prefix("right_") {
        (Some(false), p)
    } else {
        (None, name)
    }
}

/// A finger joint's thickness factor and joint number (1–3): `index2` → `(1.0, 2)`.
fn finger_of(part: &str) -> Option<(f64, u8)> {
    let (finger, joint) = part.split_at(part.len().checked_sub(1)?);
    let w = match finger {
        "index" | "middle" | "thumb" => 1.0,
        "ring" => 0.95,
        "pinky" => 0.85,
        _ => return None,
    };
    match joint {
        "1" => Some((w, 1)),
        "2" => Some((w, 2)),
        "3" => Some((w, 3)),
        _ => None,
    }
}

/// An orthonormal right-handed frame `(u, v, w = u × v)` with `u` along `axis` and `v` as close
/// to `hint` as is perpendicular to `u` (any perpendicular when `hint` is parallel to `axis`).
fn frame(axis: DVec3, hint: DVec3) -> [DVec3; 3] {
    let u = axis.normalize_or(DVec3::Y);
    let v = (hint - u * hint.dot(u))
        .try_normalize()
        .unwrap_or_else(|| u.any_orthonormal_vector());
    [u, v, u.cross(v)]
}

#[derive(Default)]
struct Builder {
    mesh: BodyMesh,
}

impl Builder {
    fn vertex(&mut self, joint: u16, color: [u8; 3], p: DVec3, n: DVec3) {
        self.mesh.positions.push(p.as_vec3().to_array());
        self.mesh.normals.push(n.normalize().as_vec3().to_array());
        self.mesh.colors.push(color);
        self.mesh.joints.push(joint);
    }

    /// A closed surface: a pole at `−u`, `rings` rings of `sectors` vertices from `ring(i, φ)`
    /// (`φ` turning from `v` toward `w`), a pole at `+u`.
    #[allow(clippy::too_many_arguments)]
    fn lathe(
        &mut self,
        joint: u16,
        color: [u8; 3],
        u: DVec3,
        lo: DVec3,
        hi: DVec3,
        (sectors, rings): (usize, usize),
        ring: impl Fn(usize, f64) -> (DVec3, DVec3),
    ) {
        let base = self.mesh.positions.len() as u32;
        self.vertex(joint, color, lo, -u);
        for i in 0..rings {
            for j in 0..sectors {
                let (p, n) = ring(i, std::f64::consts::TAU * j as f64 / sectors as f64);
                self.vertex(joint, color, p, n);
            }
        }
        self.vertex(joint, color, hi, u);
        let (s, r) = (sectors as u32, rings as u32);
        let at = |i: u32, j: u32| base + 1 + i * s + j % s;
        let top = base + 1 + r * s;
        let idx = &mut self.mesh.indices;
        for j in 0..s {
            idx.extend_from_slice(&[base, at(0, j + 1), at(0, j)]);
            for i in 0..r - 1 {
                idx.extend_from_slice(&[at(i, j), at(i, j + 1), at(i + 1, j + 1)]);
                idx.extend_from_slice(&[at(i, j), at(i + 1, j + 1), at(i + 1, j)]);
            }
            idx.extend_from_slice(&[top, at(r - 1, j), at(r - 1, j + 1)]);
        }
    }

    /// An ellipsoid at `centre` with semi-axes `radii` along the frame's `u`, `v`, `w`.
    fn ellipsoid(
        &mut self,
        joint: u16,
        color: [u8; 3],
        centre: DVec3,
        f: [DVec3; 3],
        radii: [f64; 3],
        seg: (usize, usize),
    ) {
        let [u, v, w] = f;
        let [ru, rv, rw] = radii;
        let rings = seg.1;
        self.lathe(joint, color, u, centre - u * ru, centre + u * ru, seg, |i, phi| {
            let theta = std::f64::consts::PI * (i + 1) as f64 / (rings + 1) as f64;
            let (st, ct) = theta.sin_cos();
            let (sp, cp) = phi.sin_cos();
            let p = centre - u * (ru * ct) + (v * (rv * cp) + w * (rw * sp)) * st;
            let n = -u * (ct / ru) + (v * (cp / rv) + w * (sp / rw)) * st;
            (p, n)
        });
    }

    /// A capsule from `a` (radius `ra`) to `b` (radius `rb`): a hemisphere at each end joined
    /// by a cylinder (a cone when the radii differ).
    #[allow(clippy::too_many_arguments)]
    fn capsule(&mut self, joint: u16, color: [u8; 3], a: DVec3, b: DVec3, ra: f64, rb: f64, seg: (usize, usize)) {
        self.segment(joint, color, a, b, DVec3::Z, [ra, ra, ra], [rb, rb, rb], seg);
    }

    /// A rounded segment from `a` to `b`: at each end an elliptic section `[rv, rw, cap]` —
    /// semi-axes `rv` along the frame's `v` (nearest `hint`) and `rw` along `w` — closed by a
    /// half ellipsoid reaching `cap` beyond the end, the two ends joined by the straight
    /// surface between their sections (its normals are those of the sections, which is exact
    /// for equal ends and close for the gentle tapers used here).
    #[allow(clippy::too_many_arguments)]
    fn segment(
        &mut self,
        joint: u16,
        color: [u8; 3],
        a: DVec3,
        b: DVec3,
        hint: DVec3,
        end_a: [f64; 3],
        end_b: [f64; 3],
        seg: (usize, usize),
    ) {
        let [u, v, w] = frame(b - a, hint);
        let half = seg.1; // rings per end cap, its section included
        let (lo, hi) = (a - u * end_a[2], b + u * end_b[2]);
        self.lathe(joint, color, u, lo, hi, (seg.0, 2 * half), |i, phi| {
            let (centre, [rv, rw, cap], theta) = if i < half {
                (a, end_a, std::f64::consts::FRAC_PI_2 * (i + 1) as f64 / half as f64)
            } else {
                (
                    b,
                    end_b,
                    std::f64::consts::FRAC_PI_2 * (1.0 + (i - half) as f64 / half as f64),
                )
            };
            let (st, ct) = theta.sin_cos();
            let (sp, cp) = phi.sin_cos();
            let p = centre - u * (cap * ct) + (v * (rv * cp) + w * (rw * sp)) * st;
            let n = -u * (ct / cap) + (v * (cp / rv) + w * (sp / rw)) * st;
            (p, n)
        });
    }

    /// One torso part on `joint` from `a` to `b`, its ends `[half width (X), half depth (Z),
    /// cap depth]` in metres of the reference figure, times `scale`. The upper end's section is
    /// drawn 3% inside the one given, so where the next part starts with the same section the
    /// two surfaces do not coincide (no depth fighting at rest).
    fn torso(&mut self, joint: u16, a: DVec3, b: DVec3, end_a: [f64; 3], end_b: [f64; 3], scale: f64) {
        let ea = end_a.map(|x| x * scale);
        let eb = [0.97 * end_b[0] * scale, 0.97 * end_b[1] * scale, end_b[2] * scale];
        self.segment(joint, BODY, a, b, DVec3::X, ea, eb, TORSO_SEGMENT);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn v3(a: [f32; 3]) -> DVec3 {
        DVec3::from_array(a.map(f64::from))
    }

    #[test]
    fn default_figure_is_closed_outward_and_sized_like_a_person() {
        let sk = Skeleton::default_smplx_like();
        let m = BodyMesh::for_skeleton(&sk);
        let nv = m.vertex_count();
        eprintln!("body mesh: {nv} vertices, {} triangles", m.triangle_count());
        assert!((1000..20_000).contains(&nv), "{nv} vertices");
        assert_eq!(m.indices.len() % 3, 0);
        assert!(m.normals.len() == nv && m.colors.len() == nv && m.joints.len() == nv);
        assert!(m.indices.iter().all(|&i| (i as usize) < nv));
        for n in &m.normals {
            assert!((v3(*n).length() - 1.0).abs() < 1e-5);
        }
        // Every triangle faces out (counter-clockwise seen from outside: its geometric normal
        // agrees with its vertices' normals) and none is degenerate.
        for t in m.indices.chunks_exact(3) {
            let [a, b, c] = [0, 1, 2].map(|i| v3(m.positions[t[i] as usize]));
            let face = (b - a).cross(c - a);
            assert!(face.length() > 1e-10, "degenerate triangle {t:?}");
            let nsum: DVec3 = t.iter().map(|&i| v3(m.normals[i as usize])).sum();
            assert!(face.dot(nsum) > 0.0, "triangle {t:?} faces inward");
        }
        // Every triangle's vertices follow the same joint (rigid parts).
        for t in m.indices.chunks_exact(3) {
            assert!(t.iter().all(|&i| m.joints[i as usize] == m.joints[t[0] as usize]));
        }
        // Sized like the skeleton: 0.85–0.95 m from the hips to the top of the head, arms
        // spanning fingertip to fingertip ~1.75 m, a torso ~0.3 m wide and ~0.2 m deep.
        let lo = m.positions.iter().fold(DVec3::INFINITY, |a, &p| a.min(v3(p)));
        let hi = m.positions.iter().fold(DVec3::NEG_INFINITY, |a, &p| a.max(v3(p)));
        let size = hi - lo;
        eprintln!("body mesh: bounds {lo:.3} .. {hi:.3}");
        assert!((1.70..1.78).contains(&hi.y), "top of the head at {} m", hi.y);
        assert!((0.80..0.90).contains(&lo.y), "bottom of the hips at {} m", lo.y);
        assert!((1.7..1.9).contains(&size.x), "span {} m", size.x);
        assert!((0.18..0.30).contains(&size.z), "depth {} m", size.z);
        // Every joint carries a part (a collar its shoulder girdle, a finger's base joint its
        // first segment).
        let used: std::collections::BTreeSet<u16> = m.joints.iter().copied().collect();
        for (k, name) in sk.names.iter().enumerate() {
            assert!(used.contains(&(k as u16)), "{name} carries no part");
        }
    }

    #[test]
    fn any_skeleton_draws() {
        let names: Vec<String> = ["root", "a", "b</script>"].map(String::from).to_vec();
        let m = BodyMesh::build(
            &names,
            &[None, Some(0), Some(1)],
            &[[0.0, 1.0, 0.0], [0.0, 0.2, 0.0], [0.0, 0.3, 0.0]],
        );
        assert!(m.triangle_count() > 0);
        let used: std::collections::BTreeSet<u16> = m.joints.iter().copied().collect();
        assert_eq!(used.into_iter().collect::<Vec<_>>(), [0, 1, 2]);
        // Mismatched slices draw what they can; nothing panics.
        let m = BodyMesh::build(&names, &[None], &[[0.0; 3]; 3]);
        assert!(m.triangle_count() > 0);
    }
}
