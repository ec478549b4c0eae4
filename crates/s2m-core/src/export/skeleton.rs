//! The 44-joint skeleton every rig-based exporter (BVH, glTF, JSON) writes: the SMPL-X pelvis
//! (the root, not predicted, kept at rest) and the 43 predicted joints of SPEC §6, with the
//! SMPL-X parent table restricted to that subset (every predicted joint's SMPL-X ancestors are
//! in it: spine1's parent is the pelvis, each wrist's the elbow, each finger's base the wrist).
//!
//! Space: metres, Y up, the figure facing +Z, its left side at +X — SMPL-X's own frame. The
//! rest pose is SMPL-X's T-pose (arms along ±X, palms down, fingers along ±X, thumbs toward +Z),
//! so a joint's rest rotation is the identity and its local rotation is the predicted one — plus,
//! for the 30 finger joints, the skeleton's hand rest pose ([`Skeleton::hand_mean`]).

use std::io::{Read, Seek};
use std::path::Path;

use ndarray::ArrayD;
use ndarray_npy::{ReadNpyError, ReadNpyExt, ReadableElement};

use super::MOTION_JOINTS;
use super::hand_pose::{FIRST_HAND_JOINT, HAND_JOINTS, relaxed_hand};
use crate::error::{Error, Result};

/// Joints of the exported skeleton: the pelvis and the 43 predicted joints.
pub const SKELETON_JOINTS: usize = 1 + MOTION_JOINTS;

/// The SMPL-X joint of each 3-value group of a motion frame (SPEC §6, `MotionConfig::smplx_joints`).
pub const PREDICTED_SMPLX_JOINTS: [usize; MOTION_JOINTS] = [
    3, 6, 9, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21, // body
    25, 26, 27, 28, 29, 30, 31, 32, 33, 34, 35, 36, 37, 38, 39, // left hand
    40, 41, 42, 43, 44, 45, 46, 47, 48, 49, 50, 51, 52, 53, 54, // right hand
];

/// The SMPL-X kinematic tree, 55 joints (SPEC §6): `SMPLX_PARENTS[j]` is the parent of SMPL-X
/// joint `j`, -1 for the root (pelvis).
pub const SMPLX_PARENTS: [i8; 55] = [
    -1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 15, 15, 15, 20, 25, 26, 20, 28, 29, 20,
    31, 32, 20, 34, 35, 20, 37, 38, 21, 40, 41, 21, 43, 44, 21, 46, 47, 21, 49, 50, 21, 52, 53,
];

/// Joint names, in skeleton order (SMPL-X's names; the finger order is SMPL-X's).
const NAMES: [&str; SKELETON_JOINTS] = [
    "pelvis",
    "spine1",
    "spine2",
    "spine3",
    "neck",
    "left_collar",
    "right_collar",
    "head",
    "left_shoulder",
    "right_shoulder",
    "left_elbow",
    "right_elbow",
    "left_wrist",
    "right_wrist",
    "left_index1",
    "left_index2",
    "left_index3",
    "left_middle1",
    "left_middle2",
    "left_middle3",
    "left_pinky1",
    "left_pinky2",
    "left_pinky3",
    "left_ring1",
    "left_ring2",
    "left_ring3",
    "left_thumb1",
    "left_thumb2",
    "left_thumb3",
    "right_index1",
    "right_index2",
    "right_index3",
    "right_middle1",
    "right_middle2",
    "right_middle3",
    "right_pinky1",
    "right_pinky2",
    "right_pinky3",
    "right_ring1",
    "right_ring2",
    "right_ring3",
    "right_thumb1",
    "right_thumb2",
    "right_thumb3",
];

/// Largest entry of a model file read into memory (bytes, uncompressed). SMPL-X's largest
/// needed entry, `J_regressor` as dense f64, is 55 × 10475 × 8 ≈ 4.6 MB.
const MAX_MODEL_ENTRY_BYTES: u64 = 64 << 20;

/// The skeleton the rig exporters write: joint 0 is the root, every parent comes before its
/// children, and joint `k ≥ 1` is driven by motion group `k − 1`.
#[derive(Clone, Debug, PartialEq)]
pub struct Skeleton {
    /// Joint names (SMPL-X's: `pelvis`, `spine1`, …, `right_thumb3`).
    pub names: Vec<String>,
    /// Parent of each joint in this skeleton (`None` for the root).
    pub parents: Vec<Option<usize>>,
    /// Rest offset of each joint from its parent, metres, Y up. The root's is its position:
    /// 0.95 m above the floor for [`Skeleton::default_smplx_like`], the SMPL-X pelvis joint in
    /// the model's own coordinates for [`Skeleton::from_smplx_model`].
    pub offsets: Vec<[f32; 3]>,
    /// The SMPL-X joint index of each joint (`[0, 3, 6, 9, …, 54]`).
    pub smplx: Vec<usize>,
    /// The hand rest pose the predicted finger rotations are relative to (axis-angle radians of
    /// SMPL-X joints 25–54 × 3, `hands_meanl` then `hands_meanr`). The rig exporters write
    /// `predicted + hand_mean` for the hand joints, as SMPL-X forms its full pose with
    /// `flat_hand_mean=False` (SPEC §6: predicted hands are relative to the mean).
    /// [`Skeleton::default_smplx_like`] has our relaxed hand ([`super::hand_pose`]);
    /// [`Skeleton::from_smplx_model`] SMPL-X's own mean hand from the model file. `None`: hands
    /// are written as predicted (flat where the prediction equals the mean).
    pub hand_mean: Option<[f32; 90]>,
}

impl Skeleton {
    /// The default skeleton: SMPL-X's structure with offsets of our own making and our relaxed
    /// hand ([`super::hand_pose::relaxed_hand`]) as the hand rest pose.
    ///
    /// The offsets are NOT SMPL-X's (its model is licensed and not redistributable); they are
    /// plausible adult proportions (about 1.73 m tall, arm span ≈ height, upper arm 0.26 m,
    /// forearm 0.25 m, hand ≈ 0.19 m wrist to middle fingertip) written from general
    /// anthropometric tables and rounded to centimetres or millimetres. Heights above the
    /// floor: pelvis 0.95 m, spine joints 1.05 / 1.17 / 1.29 m, the collars at the neck's base
    /// (1.405 m, 2.5 cm either side of the midline, where the collarbones meet the breastbone),
    /// shoulders 1.40 m and 0.18 m out, neck 1.45 m, head joint 1.54 m (the top of the head
    /// about 1.73 m). Use [`Skeleton::from_smplx_model`] for the exact SMPL-X rest pose and
    /// mean hand.
    pub fn default_smplx_like() -> Self {
        // Left-side offsets (parent → joint), metres; the right side mirrors X.
        let left: [(&str, [f32; 3]); 19] = [
            ("collar", [0.025, 0.115, -0.01]),
            ("shoulder", [0.155, -0.005, -0.01]),
            ("elbow", [0.26, -0.01, -0.01]),
            ("wrist", [0.25, 0.005, -0.005]),
            ("index1", [0.095, -0.005, 0.025]),
            ("index2", [0.037, -0.003, 0.0]),
            ("index3", [0.024, -0.002, 0.0]),
            ("middle1", [0.098, -0.004, 0.002]),
            ("middle2", [0.041, -0.003, 0.0]),
            ("middle3", [0.027, -0.002, 0.0]),
            ("pinky1", [0.078, -0.01, -0.038]),
            ("pinky2", [0.026, -0.002, -0.004]),
            ("pinky3", [0.019, -0.002, -0.002]),
            ("ring1", [0.09, -0.007, -0.018]),
            ("ring2", [0.037, -0.003, -0.002]),
            ("ring3", [0.025, -0.002, -0.001]),
            ("thumb1", [0.028, -0.018, 0.03]),
            ("thumb2", [0.03, -0.006, 0.02]),
            ("thumb3", [0.025, -0.004, 0.012]),
        ];
        let offset = |name: &str| -> [f32; 3] {
            let side = |n: &str, mirror: bool| {
                left.iter()
                    .find(|(l, _)| *l == n)
                    .map(|&(_, [x, y, z])| if mirror { [-x, y, z] } else { [x, y, z] })
            };
            let found = match name {
                "pelvis" => Some([0.0, 0.95, 0.0]),
                "spine1" => Some([0.0, 0.1, -0.01]),
                "spine2" => Some([0.0, 0.12, 0.0]),
                "spine3" => Some([0.0, 0.12, 0.01]),
                "neck" => Some([0.0, 0.16, -0.02]),
                "head" => Some([0.0, 0.09, 0.03]),
                _ => match (name.strip_prefix("left_"), name.strip_prefix("right_")) {
                    (Some(n), _) => side(n, false),
                    (_, Some(n)) => side(n, true),
                    _ => None,
                },
            };
            // Every name in NAMES has a row above (a unit test checks that nothing is zero).
            found.unwrap_or([0.0; 3])
        };
        let mut sk = Self::structure();
        sk.offsets = sk.names.iter().map(|n| offset(n)).collect();
        sk.hand_mean = Some(relaxed_hand());
        sk
    }

    /// Names, parents and SMPL-X indices, with zero offsets and no hand mean.
    fn structure() -> Self {
        let smplx: Vec<usize> = std::iter::once(0).chain(PREDICTED_SMPLX_JOINTS).collect();
        let parents = smplx
            .iter()
            .map(|&j| {
                let p = SMPLX_PARENTS[j];
                // p ≥ 0 is a SMPL-X joint in the subset (a unit test checks the closure).
                usize::try_from(p).ok().and_then(|p| smplx.iter().position(|&s| s == p))
            })
            .collect();
        Self {
            names: NAMES.iter().map(|n| n.to_string()).collect(),
            parents,
            offsets: vec![[0.0; 3]; SKELETON_JOINTS],
            smplx,
            hand_mean: None,
        }
    }

    /// The exact SMPL-X rest skeleton and mean hand from a user-supplied model file
    /// (`SMPLX_NEUTRAL.npz` or another gender; SMPL-X's `.npz` release, not the `.pkl`).
    ///
    /// Reads `v_template` `[V, 3]`, `J_regressor` `[55, V]` (dense, f32 or f64), `kintree_table`
    /// `[2, 55]` (any integer type; it must be SMPL-X's tree) and, when present, `hands_meanl`
    /// and `hands_meanr` `[45]` (without them the hand rest pose is our relaxed hand, as for
    /// [`Skeleton::default_smplx_like`]). Rest joints are `J_regressor @ v_template` (in f64); each
    /// offset is joint − parent joint, the root's is the pelvis joint itself. Other entries
    /// (`shapedirs`, `posedirs`, …) are not read.
    ///
    /// Errors: `Io` when the file cannot be opened; `Weights` naming the file and the entry for
    /// anything malformed (not a zip, a key missing, a wrong shape or dtype, a sparse or object
    /// array, a non-finite value, another kinematic tree).
    pub fn from_smplx_model(path: &Path) -> Result<Self> {
        let bad = |msg: String| Error::Weights(format!("{}: {msg}", path.display()));
        let file = std::fs::File::open(path).map_err(|source| Error::Io {
            path: path.to_owned(),
            source,
        })?;
        let mut zip = zip::ZipArchive::new(std::io::BufReader::new(file))
            .map_err(|e| bad(format!("not an .npz (zip) archive: {e}")))?;

        let (shape, v) =
            read_floats(&mut zip, path, "v_template")?.ok_or_else(|| bad("no `v_template` entry".into()))?;
        let nv = match shape[..] {
            [nv, 3] if nv > 0 => nv,
            _ => return Err(bad(format!("v_template has shape {shape:?}, expected [V, 3]"))),
        };
        let (shape, jr) =
            read_floats(&mut zip, path, "J_regressor")?.ok_or_else(|| bad("no `J_regressor` entry".into()))?;
        if shape[..] != [SMPLX_PARENTS.len(), nv] {
            return Err(bad(format!(
                "J_regressor has shape {shape:?}, expected [{}, {nv}] (55 joints × the {nv} \
                 vertices of v_template)",
                SMPLX_PARENTS.len()
            )));
        }
        let (shape, tree) =
            read_ints(&mut zip, path, "kintree_table")?.ok_or_else(|| bad("no `kintree_table` entry".into()))?;
        if shape[..] != [2, SMPLX_PARENTS.len()] {
            return Err(bad(format!("kintree_table has shape {shape:?}, expected [2, 55]")));
        }
        let n = SMPLX_PARENTS.len();
        for j in 0..n {
            let parent = tree[j];
            let expected = i128::from(SMPLX_PARENTS[j]);
            // The root's parent is stored as -1 or as 2^32 − 1 (the original uint32 table).
            let ok = if j == 0 {
                !(0..n as i128).contains(&parent)
            } else {
                parent == expected
            };
            if !ok || tree[n + j] != j as i128 {
                return Err(bad(format!(
                    "kintree_table column {j} is [{parent}, {}], expected [{}, {j}]: not the \
                     SMPL-X kinematic tree of SPEC §6",
                    tree[n + j],
                    if j == 0 { "-1".to_string() } else { expected.to_string() }
                )));
            }
        }

        let hand_mean = match (
            read_floats(&mut zip, path, "hands_meanl")?,
            read_floats(&mut zip, path, "hands_meanr")?,
        ) {
            (None, None) => Some(relaxed_hand()),
            (Some((sl, l)), Some((sr, r))) => {
                if sl[..] != [45] || sr[..] != [45] {
                    return Err(bad(format!(
                        "hands_meanl has shape {sl:?} and hands_meanr {sr:?}, expected [45] each"
                    )));
                }
                let mut mean = [0.0f32; 90];
                for (m, &x) in mean.iter_mut().zip(l.iter().chain(&r)) {
                    *m = x as f32;
                }
                Some(mean)
            }
            _ => {
                return Err(bad(
                    "only one of hands_meanl / hands_meanr is present (need both or neither)".into(),
                ));
            }
        };

        // Rest joints: J = J_regressor @ v_template, [55, 3], f64.
        let joints: Vec<[f64; 3]> = (0..n)
            .map(|j| {
                let row = &jr[j * nv..(j + 1) * nv];
                let mut p = [0.0f64; 3];
                for (w, vert) in row.iter().zip(v.chunks_exact(3)) {
                    for c in 0..3 {
                        p[c] += w * vert[c];
                    }
                }
                p
            })
            .collect();
        let mut sk = Self::structure();
        sk.offsets = sk
            .smplx
            .iter()
            .zip(&sk.parents)
            .map(|(&j, parent)| {
                let origin = parent.map_or([0.0; 3], |p| joints[sk.smplx[p]]);
                let o = |c: usize| (joints[j][c] - origin[c]) as f32;
                [o(0), o(1), o(2)]
            })
            .collect();
        sk.hand_mean = hand_mean;
        sk.validate().map_err(|e| bad(e.to_string()))?;
        Ok(sk)
    }

    /// Number of joints (44).
    pub fn len(&self) -> usize {
        self.names.len()
    }

    /// Always false for a valid skeleton (it has 44 joints).
    pub fn is_empty(&self) -> bool {
        self.names.is_empty()
    }

    /// Children of each joint, in joint order.
    pub fn children(&self) -> Vec<Vec<usize>> {
        let mut children = vec![Vec::new(); self.parents.len()];
        for (k, p) in self.parents.iter().enumerate() {
            if let Some(p) = *p
                && p < children.len()
            {
                children[p].push(k);
            }
        }
        children
    }

    /// Rest position of every joint (metres): the sum of the offsets down from the root.
    /// Requires a valid skeleton (parents before children).
    pub fn rest_positions(&self) -> Vec<[f64; 3]> {
        let mut pos: Vec<[f64; 3]> = Vec::with_capacity(self.offsets.len());
        for (k, o) in self.offsets.iter().enumerate() {
            let base = match self.parents.get(k).copied().flatten() {
                Some(p) if p < pos.len() => pos[p],
                _ => [0.0; 3],
            };
            pos.push([
                base[0] + f64::from(o[0]),
                base[1] + f64::from(o[1]),
                base[2] + f64::from(o[2]),
            ]);
        }
        pos
    }

    /// The hand rest pose's axis-angle of skeleton joint `k` (zero for non-hand joints or
    /// without a [`Skeleton::hand_mean`]).
    pub(crate) fn mean_of(&self, k: usize) -> [f32; 3] {
        match (&self.hand_mean, self.smplx.get(k)) {
            (Some(mean), Some(&j)) if (FIRST_HAND_JOINT..FIRST_HAND_JOINT + HAND_JOINTS).contains(&j) => {
                let i = 3 * (j - FIRST_HAND_JOINT);
                [mean[i], mean[i + 1], mean[i + 2]]
            }
            _ => [0.0; 3],
        }
    }

    /// Checks what the exporters rely on (the fields are public, so a caller may have edited
    /// them): 44 joints with the SPEC §6 SMPL-X indices `[0, 3, 6, …, 54]` in that order,
    /// parents equal to SMPL-X's restricted to them, unique names of `[A-Za-z0-9_.-]`
    /// (BVH tokens), finite offsets and hand mean. Errors are `InvalidArgument`/`NonFinite`.
    pub fn validate(&self) -> Result<()> {
        let bad = |msg: String| Error::InvalidArgument(format!("skeleton: {msg}"));
        let n = self.names.len();
        if n != SKELETON_JOINTS || self.parents.len() != n || self.offsets.len() != n || self.smplx.len() != n {
            return Err(bad(format!(
                "{} names, {} parents, {} offsets, {} SMPL-X indices; expected {SKELETON_JOINTS} of each",
                n,
                self.parents.len(),
                self.offsets.len(),
                self.smplx.len()
            )));
        }
        let expected = Self::structure();
        if self.smplx != expected.smplx {
            return Err(bad(format!(
                "SMPL-X indices {:?}, expected {:?} (the pelvis, then SPEC §6's joints)",
                self.smplx, expected.smplx
            )));
        }
        if self.parents != expected.parents {
            return Err(bad(format!(
                "parents {:?} are not SMPL-X's {:?}",
                self.parents, expected.parents
            )));
        }
        for (k, name) in self.names.iter().enumerate() {
            let ok_chars = name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.'));
            if name.is_empty() || !ok_chars {
                return Err(bad(format!("joint {k} name {name:?} must be non-empty [A-Za-z0-9_.-]")));
            }
            if self.names[..k].contains(name) {
                return Err(bad(format!("joint name {name:?} appears twice")));
            }
        }
        if let Some((k, o)) = self
            .offsets
            .iter()
            .enumerate()
            .find(|(_, o)| !o.iter().all(|x| x.is_finite()))
        {
            return Err(Error::NonFinite(format!(
                "skeleton offset of {} is {o:?}",
                self.names[k]
            )));
        }
        if let Some(mean) = &self.hand_mean
            && let Some(i) = mean.iter().position(|x| !x.is_finite())
        {
            return Err(Error::NonFinite(format!("skeleton hand_mean[{i}] is {}", mean[i])));
        }
        Ok(())
    }
}

impl Default for Skeleton {
    /// [`Skeleton::default_smplx_like`].
    fn default() -> Self {
        Self::default_smplx_like()
    }
}

/// The bytes of entry `key` (`key.npy`, or `key` as np.load also accepts), or `None` when the
/// archive has no such entry; the claimed size is checked before anything is read.
fn read_entry<R: Read + Seek>(zip: &mut zip::ZipArchive<R>, path: &Path, key: &str) -> Result<Option<Vec<u8>>> {
    let bad = |msg: String| Error::Weights(format!("{}: {key}: {msg}", path.display()));
    let name = [format!("{key}.npy"), key.to_string()]
        .into_iter()
        .find(|n| zip.index_for_name(n).is_some());
    let Some(name) = name else {
        return Ok(None);
    };
    let entry = zip
        .by_name(&name)
        .map_err(|e| bad(format!("cannot read the entry: {e}")))?;
    if entry.size() > MAX_MODEL_ENTRY_BYTES {
        return Err(bad(format!(
            "entry of {} bytes is larger than the {MAX_MODEL_ENTRY_BYTES} bytes allowed",
            entry.size()
        )));
    }
    let mut bytes = Vec::with_capacity(entry.size() as usize);
    // `take` guards against a size field that lies.
    entry
        .take(MAX_MODEL_ENTRY_BYTES + 1)
        .read_to_end(&mut bytes)
        .map_err(|e| bad(format!("cannot read the entry: {e}")))?;
    if bytes.len() as u64 > MAX_MODEL_ENTRY_BYTES {
        return Err(bad(format!(
            "entry is larger than the {MAX_MODEL_ENTRY_BYTES} bytes allowed"
        )));
    }
    Ok(Some(bytes))
}

/// The shape and type descriptor of an `.npy` entry, after checking that the element count it
/// claims fits in the bytes that follow the header (so reading it allocates at most 8× the
/// entry's size).
fn npy_shape(bytes: &[u8], bad: &dyn Fn(String) -> Error) -> Result<(Vec<usize>, String)> {
    let mut rest = bytes;
    let header =
        ndarray_npy::npy::header::Header::from_reader(&mut rest).map_err(|e| bad(format!("not an .npy array: {e}")))?;
    header
        .shape
        .iter()
        .try_fold(1usize, |a, &d| a.checked_mul(d))
        .filter(|&c| c <= rest.len())
        .ok_or_else(|| {
            bad(format!(
                "shape {:?} claims more elements than its {} data bytes hold",
                header.shape,
                rest.len()
            ))
        })?;
    Ok((header.shape, header.type_descriptor.to_string()))
}

/// `Some(array)` when the entry's dtype is `T`, `None` when it is another dtype.
fn try_read<T: ReadableElement>(bytes: &[u8], bad: &dyn Fn(String) -> Error) -> Result<Option<ArrayD<T>>> {
    match ArrayD::<T>::read_npy(bytes) {
        Ok(a) => Ok(Some(a)),
        Err(ReadNpyError::WrongDescriptor(_)) => Ok(None),
        Err(e) => Err(bad(format!("cannot read the array: {e}"))),
    }
}

/// A float entry (f64 or f32) as its shape and its f64 values in row-major order, all finite;
/// `None` when the archive has no such entry.
fn read_floats<R: Read + Seek>(
    zip: &mut zip::ZipArchive<R>,
    path: &Path,
    key: &str,
) -> Result<Option<(Vec<usize>, Vec<f64>)>> {
    let bad = |msg: String| Error::Weights(format!("{}: {key}: {msg}", path.display()));
    let Some(bytes) = read_entry(zip, path, key)? else {
        return Ok(None);
    };
    let (shape, descr) = npy_shape(&bytes, &bad)?;
    let values: Vec<f64> = if let Some(a) = try_read::<f64>(&bytes, &bad)? {
        a.iter().copied().collect()
    } else if let Some(a) = try_read::<f32>(&bytes, &bad)? {
        a.iter().map(|&x| f64::from(x)).collect()
    } else {
        return Err(bad(format!(
            "dtype {descr} is not f4 or f8 (a sparse or object array? store it dense: \
             np.asarray(x.todense()))"
        )));
    };
    if let Some(i) = values.iter().position(|x| !x.is_finite()) {
        return Err(bad(format!("element {i} is {}", values[i])));
    }
    Ok(Some((shape, values)))
}

/// An integer entry (any of numpy's integer dtypes) as its shape and values (i128 holds every
/// one); `None` when the archive has no such entry.
fn read_ints<R: Read + Seek>(
    zip: &mut zip::ZipArchive<R>,
    path: &Path,
    key: &str,
) -> Result<Option<(Vec<usize>, Vec<i128>)>> {
    let bad = |msg: String| Error::Weights(format!("{}: {key}: {msg}", path.display()));
    let Some(bytes) = read_entry(zip, path, key)? else {
        return Ok(None);
    };
    let (shape, descr) = npy_shape(&bytes, &bad)?;
    macro_rules! each_int {
        ($($t:ty),*) => {
            $(
                if let Some(a) = try_read::<$t>(&bytes, &bad)? {
                    return Ok(Some((shape, a.iter().map(|&x| i128::from(x)).collect())));
                }
            )*
        };
    }
    each_int!(i64, u32, i32, u64, i16, u16, i8, u8);
    Err(bad(format!("dtype {descr} is not an integer type")))
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::{Array1, Array2};
    use ndarray_npy::NpzWriter;

    #[test]
    fn structure_is_smplx_restricted_to_the_subset() {
        let sk = Skeleton::default_smplx_like();
        sk.validate().expect("default skeleton is valid");
        assert_eq!(sk.len(), 44);
        assert_eq!(sk.parents[0], None);
        for k in 1..sk.len() {
            let p = sk.parents[k].expect("only the root has no parent");
            assert!(p < k, "parent of {} comes after it", sk.names[k]);
            assert_eq!(
                i64::from(SMPLX_PARENTS[sk.smplx[k]]),
                sk.smplx[p] as i64,
                "{}",
                sk.names[k]
            );
        }
        let name = |k: usize| sk.names[k].as_str();
        let parent_name = |n: &str| {
            let k = sk.names.iter().position(|x| x == n).expect("name");
            name(sk.parents[k].expect("parent"))
        };
        assert_eq!(parent_name("spine1"), "pelvis");
        assert_eq!(parent_name("left_collar"), "spine3");
        assert_eq!(parent_name("head"), "neck");
        assert_eq!(parent_name("right_wrist"), "right_elbow");
        assert_eq!(parent_name("left_thumb1"), "left_wrist");
        assert_eq!(parent_name("right_ring3"), "right_ring2");
    }

    #[test]
    fn default_offsets_are_plausible() {
        let sk = Skeleton::default_smplx_like();
        for (k, o) in sk.offsets.iter().enumerate() {
            let len = o.iter().map(|x| x * x).sum::<f32>().sqrt();
            assert!((0.015..1.0).contains(&len), "{}: |offset| = {len}", sk.names[k]);
        }
        let pos = sk.rest_positions();
        let at = |n: &str| pos[sk.names.iter().position(|x| x == n).expect("name")];
        // Left is +X, mirrored right, head above the shoulders, thumbs forward (+Z).
        assert!(at("left_wrist")[0] > 0.6 && (at("left_wrist")[0] + at("right_wrist")[0]).abs() < 1e-6);
        assert!(at("head")[1] > at("left_shoulder")[1]);
        assert!(at("left_thumb3")[2] > at("left_wrist")[2]);
        let span = at("left_middle3")[0] - at("right_middle3")[0];
        assert!((1.5..1.8).contains(&span), "span to the middle3 joints {span}");
        // The collars start at the neck's base, near the midline, not at mid-chest.
        for side in ["left", "right"] {
            let collar = at(&format!("{side}_collar"));
            assert!(
                (at("neck")[1] - collar[1]).abs() < 0.06
                    && collar[1] > at("spine3")[1] + 0.08
                    && collar[0].abs() < 0.05,
                "{side} collar at {collar:?}"
            );
        }
        assert_eq!(sk.hand_mean, Some(relaxed_hand()), "the relaxed hand by default");
    }

    /// SMPL-X-shaped arrays of the synthetic model file: v_template, J_regressor (joint j
    /// averages vertices j, j+1, j+2), hands means.
    fn synthetic(nv: usize) -> (Array2<f64>, Array2<f64>, Array1<f64>, Array1<f64>) {
        let v = Array2::from_shape_fn((nv, 3), |(i, c)| {
            crate::noise::uniform(crate::noise::word(7, (3 * i + c) as u64)) - 0.5
        });
        let mut jr = Array2::zeros((55, nv));
        for j in 0..55 {
            for d in 0..3 {
                jr[[j, (j + d) % nv]] = 1.0 / 3.0;
            }
        }
        let hl = Array1::from_shape_fn(45, |i| 0.01 * i as f64);
        let hr = Array1::from_shape_fn(45, |i| -0.02 * i as f64);
        (v, jr, hl, hr)
    }

    fn kintree_u32() -> Array2<u32> {
        Array2::from_shape_fn((2, 55), |(r, j)| {
            if r == 1 {
                j as u32
            } else if j == 0 {
                u32::MAX
            } else {
                SMPLX_PARENTS[j] as u32
            }
        })
    }

    #[test]
    fn from_smplx_model_reads_offsets_and_mean_hand() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("SMPLX_NEUTRAL.npz");
        let nv = 64;
        let (v, jr, hl, hr) = synthetic(nv);
        let mut npz = NpzWriter::new(std::fs::File::create(&path).expect("create"));
        npz.add_array("v_template", &v).expect("add");
        npz.add_array("J_regressor", &jr).expect("add");
        npz.add_array("kintree_table", &kintree_u32()).expect("add");
        npz.add_array("hands_meanl", &hl).expect("add");
        npz.add_array("hands_meanr", &hr).expect("add");
        npz.add_array("shapedirs", &Array2::<f64>::zeros((3, 3))).expect("add");
        npz.finish().expect("finish");

        let sk = Skeleton::from_smplx_model(&path).expect("load");
        let joint = |j: usize| -> [f64; 3] {
            let mut p = [0.0; 3];
            for d in 0..3 {
                for c in 0..3 {
                    p[c] += v[[(j + d) % nv, c]] / 3.0;
                }
            }
            p
        };
        let mut worst = 0.0f64;
        for k in 0..sk.len() {
            let j = sk.smplx[k];
            let origin = sk.parents[k].map_or([0.0; 3], |p| joint(sk.smplx[p]));
            for ((got, at), from) in sk.offsets[k].iter().zip(joint(j)).zip(origin) {
                worst = worst.max((f64::from(*got) - (at - from)).abs());
            }
        }
        eprintln!("from_smplx_model: worst offset error {worst:.3e} m");
        assert!(worst < 1e-7, "worst offset error {worst:e}");
        let mean = sk.hand_mean.expect("hand mean");
        for i in 0..45 {
            assert_eq!(mean[i], hl[i] as f32);
            assert_eq!(mean[45 + i], hr[i] as f32);
        }
        // Skeleton joint of SMPL-X 25 (left_index1) gets hands_meanl[0..3].
        let k = sk.smplx.iter().position(|&j| j == 25).expect("joint 25");
        assert_eq!(sk.mean_of(k), [0.0, 0.01, 0.02]);
        assert_eq!(sk.mean_of(1), [0.0; 3]);
    }

    #[test]
    fn from_smplx_model_without_mean_hand_and_f32_i64() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("m.npz");
        let (v, jr, _, _) = synthetic(10);
        let tree = kintree_u32().mapv(|x| if x == u32::MAX { -1i64 } else { i64::from(x) });
        let mut npz = NpzWriter::new_with_options(
            std::fs::File::create(&path).expect("create"),
            zip::write::SimpleFileOptions::default().compression_method(zip::CompressionMethod::Deflated),
        );
        npz.add_array("v_template", &v.mapv(|x| x as f32)).expect("add");
        npz.add_array("J_regressor", &jr.mapv(|x| x as f32)).expect("add");
        npz.add_array("kintree_table", &tree).expect("add");
        npz.finish().expect("finish");
        let sk = Skeleton::from_smplx_model(&path).expect("load");
        // No mean hand in the file: our relaxed hand, as for the default skeleton.
        assert_eq!(sk.hand_mean, Some(relaxed_hand()));
        sk.validate().expect("valid");
    }

    #[test]
    fn malformed_model_files_are_errors_naming_them() {
        let dir = tempfile::tempdir().expect("tempdir");
        let (v, jr, hl, _) = synthetic(10);
        let write = |name: &str, f: &dyn Fn(&mut NpzWriter<std::fs::File>)| {
            let path = dir.path().join(name);
            let mut npz = NpzWriter::new(std::fs::File::create(&path).expect("create"));
            f(&mut npz);
            npz.finish().expect("finish");
            path
        };
        let err = |path: &Path| Skeleton::from_smplx_model(path).expect_err("must fail").to_string();
        let full = |npz: &mut NpzWriter<std::fs::File>| {
            npz.add_array("v_template", &v).expect("add");
            npz.add_array("J_regressor", &jr).expect("add");
        };
        let cases: Vec<(std::path::PathBuf, &str)> = vec![
            (write("no_tree.npz", &|n| full(n)), "no `kintree_table`"),
            (
                write("bad_tree.npz", &|n| {
                    full(n);
                    let mut t = kintree_u32();
                    t[[0, 20]] = 3;
                    n.add_array("kintree_table", &t).expect("add");
                }),
                "kintree_table column 20",
            ),
            (
                write("bad_jr.npz", &|n| {
                    n.add_array("v_template", &v).expect("add");
                    n.add_array("J_regressor", &Array2::<f64>::zeros((55, 9))).expect("add");
                    n.add_array("kintree_table", &kintree_u32()).expect("add");
                }),
                "J_regressor has shape [55, 9]",
            ),
            (
                write("nan.npz", &|n| {
                    let mut v = v.clone();
                    v[[3, 1]] = f64::NAN;
                    n.add_array("v_template", &v).expect("add");
                }),
                "v_template: element 10 is NaN",
            ),
            (
                write("one_hand.npz", &|n| {
                    full(n);
                    n.add_array("kintree_table", &kintree_u32()).expect("add");
                    n.add_array("hands_meanl", &hl).expect("add");
                }),
                "only one of hands_meanl",
            ),
            (
                write("int_v.npz", &|n| {
                    n.add_array("v_template", &Array2::<i32>::zeros((10, 3))).expect("add");
                }),
                "v_template: dtype",
            ),
        ];
        for (path, want) in &cases {
            let e = err(path);
            assert!(
                e.contains(want) && e.contains(&*path.to_string_lossy()),
                "{e:?} should name {path:?} and say {want:?}"
            );
        }

        // Not a zip at all; an entry with an object dtype (a pickled sparse matrix); a header
        // that claims far more elements than the entry holds.
        let garbage = dir.path().join("garbage.npz");
        std::fs::write(&garbage, b"definitely not a zip file").expect("write");
        assert!(err(&garbage).contains("not an .npz"));
        for (name, header) in [
            (
                "object.npz",
                "{'descr': '|O', 'fortran_order': False, 'shape': (10, 3), }",
            ),
            (
                "huge.npz",
                "{'descr': '<f8', 'fortran_order': False, 'shape': (1000000000, 3), }",
            ),
        ] {
            let path = dir.path().join(name);
            let mut npy = b"\x93NUMPY\x01\x00".to_vec();
            let mut h = header.to_string();
            while (10 + h.len() + 1) % 64 != 0 {
                h.push(' ');
            }
            h.push('\n');
            npy.extend_from_slice(&(h.len() as u16).to_le_bytes());
            npy.extend_from_slice(h.as_bytes());
            npy.extend_from_slice(&[0u8; 240]);
            let mut zw = zip::ZipWriter::new(std::fs::File::create(&path).expect("create"));
            zw.start_file("v_template.npy", zip::write::SimpleFileOptions::default())
                .expect("start");
            std::io::Write::write_all(&mut zw, &npy).expect("write");
            zw.finish().expect("finish");
            let e = err(&path);
            assert!(e.contains("v_template"), "{e}");
            eprintln!("{name}: {e}");
        }
        let missing = dir.path().join("missing.npz");
        assert!(matches!(Skeleton::from_smplx_model(&missing), Err(Error::Io { .. })));
    }
}
