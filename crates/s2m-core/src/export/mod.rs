//! Writing generated motion for other tools.
//!
//! Input everywhere: motion `[T, 129]` f32 — axis-angle radians, 43 joints × 3 in SPEC §6 order
//! (`MotionConfig::smplx_joints` = SMPL-X joints 3, 6, 9, 12–21, 25–54) — at `fps` frames per
//! second (the model's 30), with `T ≥ 1` and every value finite.
//!
//! | format | file | what it holds | hands |
//! |---|---|---|---|
//! | [`Format::Npy`] | `.npy` | the motion as it is, `[T, 129]` `<f4` | relative to SMPL-X's mean |
//! | [`Format::Npz`] | `.npz` | BEAT2/SMPL-X parameters: `poses [T, 165]` & co ([`npz`]) | relative (SMPL-X adds the mean) |
//! | [`Format::Bvh`] | `.bvh` | 44-joint skeleton, ZXY Euler degrees, metres ([`bvh`]) | rest pose added |
//! | [`Format::Glb`] | `.glb` | glTF 2.0 binary: a skinned figure, its skeleton, one animation ([`gltf`]) | rest pose added |
//! | [`Format::Json`] | `.json` | `"s2m-motion"` v1: skeleton + xyzw quaternions ([`json`]) | rest pose added |
//!
//! The rig formats (BVH, glTF, JSON, and the HTML preview built on JSON) use a [`Skeleton`]:
//! the SMPL-X pelvis (root, kept at rest) plus the 43 predicted joints.
//! [`Skeleton::default_smplx_like`] has offsets of our own making and our relaxed hand
//! ([`hand_pose`]) as the hand rest pose; [`Skeleton::from_smplx_model`] reads the exact offsets
//! and SMPL-X's mean hand from a user-supplied model file. Predicted hand rotations are
//! relative to a mean hand (SPEC §6), so the rig formats write `predicted + rest` for the 90
//! hand values ([`Skeleton::hand_mean`]), as SMPL-X forms its full pose: with the model file
//! exactly SMPL-X's hands, without it natural hands of our own. `.npy` and `.npz` are always the
//! raw predicted values: tools reading them apply SMPL-X with `flat_hand_mean=False`, as for
//! BEAT2. The GLB and the HTML preview draw the same simple figure ([`mesh`]).
//!
//! Every file goes through [`write_atomic`]: written to a temporary file beside it, synced,
//! renamed — whole or not at all.

pub mod bvh;
pub mod gltf;
pub mod hand_pose;
pub mod html;
pub mod json;
pub mod mesh;
pub mod npy;
pub mod npz;
pub mod rotation;
pub mod skeleton;

use std::fs::{File, OpenOptions};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use glam::DQuat;
use ndarray::ArrayView2;

pub use skeleton::Skeleton;

use crate::error::{Error, Result};

/// Joints in a motion frame (SPEC §6).
pub const MOTION_JOINTS: usize = 43;

/// Values in a motion frame: 43 joints × 3 (axis-angle).
pub const MOTION_DIM: usize = 3 * MOTION_JOINTS;

/// The path writers put in `Error::Io` for a failure of the stream they were given;
/// [`write_atomic`] replaces it with the file's path.
pub(crate) const WRITER_PATH: &str = "<writer>";

/// An I/O error of the stream a writer was given.
pub(crate) fn io_err(source: std::io::Error) -> Error {
    Error::Io {
        path: PathBuf::from(WRITER_PATH),
        source,
    }
}

/// An output format, chosen by the file's extension ([`Format::from_path`]).
///
/// Non-exhaustive: formats may be added. The HTML preview ([`html::write_html_page`]) is not one:
/// it embeds the audio as well as the motion, so it has its own writer.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum Format {
    /// `.npy`: the raw motion `[T, 129]` f32.
    Npy,
    /// `.npz`: BEAT2 / SMPL-X parameters ([`npz`]).
    Npz,
    /// `.bvh`: Biovision hierarchy ([`bvh`]).
    Bvh,
    /// `.glb`: binary glTF 2.0 ([`gltf`]).
    Glb,
    /// `.json`: the `"s2m-motion"` v1 schema ([`json`]).
    Json,
}

impl Format {
    /// Every format, in the order the error message lists their extensions.
    pub const ALL: [Format; 5] = [Format::Npy, Format::Npz, Format::Bvh, Format::Glb, Format::Json];

    /// The file extension (lower case, without the dot).
    pub const fn extension(self) -> &'static str {
        match self {
            Format::Npy => "npy",
            Format::Npz => "npz",
            Format::Bvh => "bvh",
            Format::Glb => "glb",
            Format::Json => "json",
        }
    }

    /// The format of `path` by its extension, case-insensitively (`out.BVH` is BVH).
    /// Errors: `InvalidArgument` naming the path and listing the supported extensions.
    pub fn from_path(path: &Path) -> Result<Format> {
        let ext = path.extension().map(|e| e.to_string_lossy().to_ascii_lowercase());
        if let Some(f) = Format::ALL.into_iter().find(|f| ext.as_deref() == Some(f.extension())) {
            return Ok(f);
        }
        let supported: Vec<String> = Format::ALL.iter().map(|f| format!(".{}", f.extension())).collect();
        Err(Error::InvalidArgument(format!(
            "{}: {}; supported output extensions: {}",
            path.display(),
            match ext {
                Some(e) => format!("unknown extension .{e}"),
                None => "no file extension".to_string(),
            },
            supported.join(", ")
        )))
    }

    /// Whether the format draws a skeleton (and so uses the [`Skeleton`] argument of [`write()`]).
    pub const fn uses_skeleton(self) -> bool {
        matches!(self, Format::Bvh | Format::Glb | Format::Json)
    }
}

impl std::fmt::Display for Format {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.extension())
    }
}

/// Checks what every writer requires: `[T, 129]` with `T ≥ 1`, every value finite, `fps ≥ 1`.
/// Errors: `InvalidArgument` for a shape or fps, `NonFinite` naming the first bad element.
pub fn check_motion(motion: ArrayView2<'_, f32>, fps: u32) -> Result<()> {
    let (frames, dim) = motion.dim();
    if dim != MOTION_DIM {
        return Err(Error::InvalidArgument(format!(
            "motion has {dim} values per frame; export needs {MOTION_DIM} ({MOTION_JOINTS} joints × 3, SPEC §6)"
        )));
    }
    if frames == 0 {
        return Err(Error::InvalidArgument("motion has no frames".into()));
    }
    if fps == 0 {
        return Err(Error::InvalidArgument("fps must be at least 1".into()));
    }
    if let Some(((t, c), v)) = motion.indexed_iter().find(|(_, v)| !v.is_finite()) {
        return Err(Error::NonFinite(format!(
            "motion[{t}, {c}] = {v} (frame {t}, joint group {})",
            c / 3
        )));
    }
    Ok(())
}

/// Local rotation of every skeleton joint in every frame, frame-major (`[t * 44 + k]`): the
/// root the identity, joint `k ≥ 1` the axis-angle of motion group `k − 1` plus the skeleton's
/// hand rest pose ([`Skeleton::hand_mean`]) for the hand joints. The caller has checked the
/// motion and the skeleton.
pub(crate) fn local_rotations(motion: ArrayView2<'_, f32>, skeleton: &Skeleton) -> Vec<DQuat> {
    let n = skeleton.len();
    let means: Vec<[f32; 3]> = (0..n).map(|k| skeleton.mean_of(k)).collect();
    let mut out = Vec::with_capacity(motion.nrows() * n);
    for row in motion.rows() {
        out.push(DQuat::IDENTITY);
        for (k, mean) in means.iter().enumerate().skip(1) {
            let aa = |c: usize| f64::from(row[3 * (k - 1) + c]) + f64::from(mean[c]);
            out.push(rotation::quat_from_axis_angle([aa(0), aa(1), aa(2)]));
        }
    }
    out
}

/// [`local_rotations`] with each joint's keys on one hemisphere (`q_t · q_{t−1} ≥ 0`), for
/// formats that interpolate quaternions.
pub(crate) fn continuous_rotations(motion: ArrayView2<'_, f32>, skeleton: &Skeleton) -> Vec<DQuat> {
    let n = skeleton.len();
    let mut q = local_rotations(motion, skeleton);
    for i in n..q.len() {
        q[i] = rotation::same_hemisphere(q[i], q[i - n]);
    }
    q
}

/// Writes `motion` to `path` in `format`, through [`write_atomic`]. `skeleton` is used by
/// the rig formats only ([`Format::uses_skeleton`]).
///
/// Errors: `InvalidArgument`/`NonFinite` for bad motion, fps or skeleton (checked before the
/// file system is touched), `Io` naming the path.
pub fn write(path: &Path, format: Format, motion: ArrayView2<'_, f32>, fps: u32, skeleton: &Skeleton) -> Result<()> {
    check_motion(motion, fps)?;
    if format.uses_skeleton() {
        skeleton.validate()?;
    }
    write_atomic(path, |w| match format {
        Format::Npy => npy::write_npy(w, motion),
        Format::Npz => npz::write_npz(w, motion, fps),
        Format::Bvh => bvh::write_bvh(w, motion, fps, skeleton),
        Format::Glb => gltf::write_glb(w, motion, fps, skeleton),
        Format::Json => json::write_json(w, motion, fps, skeleton),
    })
}

/// Distinguishes temporary files of one process.
static TEMP_COUNTER: AtomicU64 = AtomicU64::new(0);

/// Removes the temporary file unless disarmed (also when `write` panics).
struct TempGuard {
    path: PathBuf,
    armed: bool,
}

impl Drop for TempGuard {
    fn drop(&mut self) {
        if self.armed {
            let _ = std::fs::remove_file(&self.path);
        }
    }
}

/// Runs `write` on a buffered temporary file in `path`'s directory
/// (`.NAME.PID.N.tmp`), flushes and fsyncs it, then renames it onto `path`: `path` ends up
/// whole or not at all. On any error (or a panic in `write`) the temporary file is removed
/// and a file already at `path` is left untouched. The directory must exist.
///
/// Errors: `InvalidArgument` when `path` has no file name or is a directory or other
/// non-file; `Io` naming the path (an `Io` error that `write` returns for its stream, path
/// `<writer>`, is given `path`); `write`'s own errors as they are.
pub fn write_atomic(path: &Path, write: impl FnOnce(&mut dyn Write) -> Result<()>) -> Result<()> {
    let name = path
        .file_name()
        .ok_or_else(|| Error::InvalidArgument(format!("{}: not a file path", path.display())))?;
    if let Ok(meta) = std::fs::metadata(path)
        && !meta.is_file()
    {
        return Err(Error::InvalidArgument(format!(
            "{}: exists and is not a regular file (outputs are written to a temporary file and renamed)",
            path.display()
        )));
    }
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    let io = |p: &Path| {
        let p = p.to_owned();
        move |source| Error::Io { path: p, source }
    };
    let (tmp, file) = create_temp(dir, &name.to_string_lossy()).map_err(io(path))?;
    let mut guard = TempGuard { path: tmp, armed: true };
    let mut w = BufWriter::new(file);
    write(&mut w).map_err(|e| match e {
        Error::Io { path: p, source } if p.as_os_str() == WRITER_PATH => Error::Io {
            path: path.to_owned(),
            source,
        },
        other => other,
    })?;
    w.flush().map_err(io(path))?;
    let file = w.into_inner().map_err(|e| io(path)(e.into_error()))?;
    file.sync_all().map_err(io(path))?;
    drop(file);
    std::fs::rename(&guard.path, path).map_err(io(path))?;
    guard.armed = false;
    // Make the rename itself durable where directories can be synced (best effort).
    if let Ok(d) = File::open(dir) {
        let _ = d.sync_all();
    }
    Ok(())
}

/// A new temporary file in `dir` (never an existing one: `create_new`).
fn create_temp(dir: &Path, name: &str) -> std::io::Result<(PathBuf, File)> {
    let pid = std::process::id();
    loop {
        let n = TEMP_COUNTER.fetch_add(1, Ordering::Relaxed);
        let tmp = dir.join(format!(".{name}.{pid}.{n}.tmp"));
        match OpenOptions::new().write(true).create_new(true).open(&tmp) {
            Ok(f) => return Ok((tmp, f)),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists && n < u64::MAX => continue,
            Err(e) => return Err(e),
        }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use ndarray::Array2;

    /// Seeded motion `[t, 129]`: normals × `scale` radians, with a few hard rows — zero,
    /// tiny, near ±π, beyond π and gimbal-lock cases for ZXY — when `t` ≥ 8.
    pub(crate) fn motion(t: usize, seed: u64, scale: f32) -> Array2<f32> {
        let mut m = Array2::zeros((t, MOTION_DIM));
        if let Some(s) = m.as_slice_mut() {
            crate::noise::fill_normals(seed, 0, s);
        }
        m.mapv_inplace(|x| x * scale);
        if t >= 8 {
            let pi = std::f32::consts::PI;
            let lock = |z: f64, x: f64, y: f64| -> [f32; 3] {
                let q = DQuat::from_euler(glam::EulerRot::ZXY, z, x, y);
                let (axis, angle) = q.to_axis_angle();
                (axis * angle).as_vec3().to_array()
            };
            for k in 0..MOTION_JOINTS {
                let rows: [[f32; 3]; 8] = [
                    [0.0; 3],
                    [1e-7, -2e-8, 3e-9],
                    [pi - 1e-5, 0.0, 0.0],
                    [0.0, -(pi - 1e-6), 0.0],
                    [0.577 * pi, 0.577 * pi, 0.577 * pi],
                    [0.0, 0.0, 1.5 * pi],
                    lock(0.4, std::f64::consts::FRAC_PI_2, -1.1),
                    lock(-2.5, -std::f64::consts::FRAC_PI_2 + 1e-6, 0.3),
                ];
                for (r, v) in rows.iter().enumerate() {
                    for c in 0..3 {
                        m[[r, 3 * k + c]] = v[c];
                    }
                }
            }
        }
        m
    }

    #[test]
    fn format_from_path() {
        for (p, f) in [
            ("a.npy", Format::Npy),
            ("dir/b.NPZ", Format::Npz),
            ("c.Bvh", Format::Bvh),
            ("x.y.glb", Format::Glb),
            ("/tmp/m.JSON", Format::Json),
        ] {
            assert_eq!(Format::from_path(Path::new(p)).expect(p), f);
        }
        for p in ["a.fbx", "noext", "a.npy.bak", ".json"] {
            let e = Format::from_path(Path::new(p)).expect_err(p);
            let msg = e.to_string();
            assert!(matches!(e, Error::InvalidArgument(_)), "{msg}");
            assert!(
                msg.contains(p) && msg.contains(".npy, .npz, .bvh, .glb, .json"),
                "{msg}"
            );
        }
    }

    #[test]
    fn check_motion_rejects_bad_input() {
        let ok = motion(3, 1, 0.5);
        check_motion(ok.view(), 30).expect("valid");
        let e = |m: &Array2<f32>, fps: u32| check_motion(m.view(), fps).expect_err("invalid");
        assert!(matches!(e(&Array2::zeros((3, 128)), 30), Error::InvalidArgument(_)));
        assert!(matches!(e(&Array2::zeros((0, 129)), 30), Error::InvalidArgument(_)));
        assert!(matches!(e(&ok, 0), Error::InvalidArgument(_)));
        let mut nan = ok.clone();
        nan[[2, 40]] = f32::NAN;
        let err = e(&nan, 30);
        assert!(matches!(err, Error::NonFinite(_)) && err.to_string().contains("motion[2, 40]"));
        let mut inf = ok.clone();
        inf[[0, 0]] = f32::INFINITY;
        assert!(matches!(e(&inf, 30), Error::NonFinite(_)));
        // The file writer refuses before touching the file system.
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("x.bvh");
        let sk = Skeleton::default_smplx_like();
        for f in Format::ALL {
            assert!(write(&path, f, nan.view(), 30, &sk).is_err());
        }
        assert_eq!(std::fs::read_dir(dir.path()).expect("dir").count(), 0);
        // So does a rig format with a broken skeleton.
        let mut broken = sk.clone();
        broken.parents.swap(3, 4);
        let err = write(&path, Format::Bvh, ok.view(), 30, &broken).expect_err("broken");
        assert!(matches!(err, Error::InvalidArgument(_)), "{err}");
        write(&path, Format::Npy, ok.view(), 30, &broken).expect("npy ignores the skeleton");
    }

    fn entries(dir: &Path) -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(dir)
            .expect("dir")
            .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    }

    #[test]
    fn write_atomic_replaces_whole_files() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("out.txt");
        write_atomic(&path, |w| w.write_all(b"first").map_err(io_err)).expect("write");
        assert_eq!(std::fs::read(&path).expect("read"), b"first");
        write_atomic(&path, |w| w.write_all(b"second").map_err(io_err)).expect("write");
        assert_eq!(std::fs::read(&path).expect("read"), b"second");
        assert_eq!(entries(dir.path()), ["out.txt"]);
    }

    #[test]
    fn write_atomic_failure_leaves_the_old_file_and_no_temp() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("out.bin");
        std::fs::write(&path, b"old contents").expect("write");

        // The writer fails half-way (after writing more than BufWriter's buffer).
        let err = write_atomic(&path, |w| {
            w.write_all(&vec![7u8; 100_000]).map_err(io_err)?;
            Err(Error::InvalidArgument("planted failure".into()))
        })
        .expect_err("fails");
        assert!(err.to_string().contains("planted failure"));
        assert_eq!(std::fs::read(&path).expect("read"), b"old contents");
        assert_eq!(entries(dir.path()), ["out.bin"]);

        // The writer's stream errors are reported with the file's path.
        let err = write_atomic(&path, |_| Err(io_err(std::io::Error::other("disk on fire")))).expect_err("fails");
        match &err {
            Error::Io { path: p, .. } => assert_eq!(p, &path),
            other => panic!("expected Io, got {other}"),
        }
        assert_eq!(std::fs::read(&path).expect("read"), b"old contents");
        assert_eq!(entries(dir.path()), ["out.bin"]);

        // A panicking writer leaves no temporary file either.
        let caught = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            let _ = write_atomic(&path, |w| {
                w.write_all(b"partial").map_err(io_err)?;
                panic!("writer panicked");
            });
        }));
        assert!(caught.is_err());
        assert_eq!(std::fs::read(&path).expect("read"), b"old contents");
        assert_eq!(entries(dir.path()), ["out.bin"]);

        // A directory at the path, or a missing directory, is an error and creates nothing.
        let sub = dir.path().join("sub");
        std::fs::create_dir(&sub).expect("mkdir");
        let e = write_atomic(&sub, |_| Ok(())).expect_err("directory");
        assert!(matches!(e, Error::InvalidArgument(_)), "{e}");
        let e = write_atomic(&dir.path().join("nope/x.npy"), |_| Ok(())).expect_err("no dir");
        assert!(matches!(e, Error::Io { .. }), "{e}");
        assert_eq!(entries(dir.path()), ["out.bin", "sub"]);
    }

    /// Writes every format through [`write`]. With `S2M_EXPORT_SAMPLES_DIR` set, the files
    /// are written there and kept, for checks by hand (numpy, Blender, a glTF viewer).
    #[test]
    fn write_every_format() {
        let tmp = tempfile::tempdir().expect("tempdir");
        let dir = std::env::var_os("S2M_EXPORT_SAMPLES_DIR")
            .map(PathBuf::from)
            .unwrap_or_else(|| tmp.path().to_owned());
        // Smooth motion: a slow sway of every joint, 2 s at 30 fps.
        let t = 60;
        let m = Array2::from_shape_fn((t, MOTION_DIM), |(f, c)| {
            let phase = 0.37 * c as f32;
            0.3 * (2.0 * std::f32::consts::PI * f as f32 / 30.0 + phase).sin()
        });
        let sk = Skeleton::default_smplx_like();
        for f in Format::ALL {
            let path = dir.join(format!("sample.{}", f.extension()));
            write(&path, f, m.view(), 30, &sk).expect("write");
            let len = std::fs::metadata(&path).expect("written").len();
            assert!(len > 1000, "{}: {len} bytes", path.display());
        }
    }
}
