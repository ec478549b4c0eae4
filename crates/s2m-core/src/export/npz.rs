//! `.npz` in the BEAT2 / SMPL-X layout (SPEC §6), loadable with `np.load` and by BEAT2 and
//! SMPL-X tooling:
//!
//! | key | dtype | shape | value |
//! |---|---|---|---|
//! | `poses` | `<f4` | `[T, 165]` | full SMPL-X pose: global 0:3, body 3:66, jaw 66:69, eyes 69:75, left hand 75:120, right hand 120:165; SMPL-X joint `j` at `3j..3j+3`; the 43 predicted joints filled, the rest (global orient, legs, jaw, eyes) zero |
//! | `trans` | `<f4` | `[T, 3]` | zeros |
//! | `betas` | `<f4` | `[300]` | zeros (the mean shape) |
//! | `expressions` | `<f4` | `[T, 100]` | zeros |
//! | `model` | `<U9` | `()` | `"smplx2020"` |
//! | `gender` | `<U7` | `()` | `"neutral"` |
//! | `mocap_frame_rate` | `<i8` | `()` | fps (30) |
//!
//! Hand values are the predicted ones, relative to SMPL-X's mean hand, as in BEAT2: load with
//! `flat_hand_mean=False`. Entries are stored uncompressed, as `np.savez` writes them.

use std::io::{Cursor, Write};

use ndarray::ArrayView2;
use zip::write::SimpleFileOptions;

use super::skeleton::PREDICTED_SMPLX_JOINTS;
use super::{check_motion, io_err, npy};
use crate::error::{Error, Result};

/// Values per frame of a full SMPL-X pose (55 joints × 3).
pub const SMPLX_POSE_DIM: usize = 165;

/// Shape coefficients in `betas` (BEAT2's 300).
pub const NUM_BETAS: usize = 300;

/// Expression coefficients per frame in `expressions` (BEAT2's 100).
pub const NUM_EXPRESSIONS: usize = 100;

/// The full SMPL-X pose `[T, 165]` (row-major) of a motion: predicted joint `i` (SMPL-X `j`)
/// at `3j..3j+3`, zeros elsewhere. The caller has checked the motion (129 columns).
pub(crate) fn smplx_poses(motion: ArrayView2<'_, f32>) -> Vec<f32> {
    let mut poses = vec![0.0f32; motion.nrows() * SMPLX_POSE_DIM];
    for (row, out) in motion.rows().into_iter().zip(poses.chunks_exact_mut(SMPLX_POSE_DIM)) {
        for (i, &j) in PREDICTED_SMPLX_JOINTS.iter().enumerate() {
            for c in 0..3 {
                out[3 * j + c] = row[3 * i + c];
            }
        }
    }
    poses
}

/// Writes the BEAT2-layout `.npz` of `motion` at `fps` to `w` (built in memory: a zip needs
/// seeking, and a minute of motion is about 1.2 MB).
/// Errors: as [`super::check_motion`]; `Io` (path `<writer>`) when `w` fails.
pub fn write_npz(w: &mut dyn Write, motion: ArrayView2<'_, f32>, fps: u32) -> Result<()> {
    check_motion(motion, fps)?;
    let t = motion.nrows();
    let zeros = |n: usize| std::iter::repeat_n(0.0f32, n);
    let entries: [(&str, Vec<u8>); 7] = [
        (
            "poses",
            npy::f32_array(&[t, SMPLX_POSE_DIM], smplx_poses(motion).into_iter())?,
        ),
        ("trans", npy::f32_array(&[t, 3], zeros(3 * t))?),
        ("betas", npy::f32_array(&[NUM_BETAS], zeros(NUM_BETAS))?),
        (
            "expressions",
            npy::f32_array(&[t, NUM_EXPRESSIONS], zeros(NUM_EXPRESSIONS * t))?,
        ),
        ("model", npy::str_scalar("smplx2020")?),
        ("gender", npy::str_scalar("neutral")?),
        ("mocap_frame_rate", npy::i64_scalar(i64::from(fps))?),
    ];
    let zip_err = |e: zip::result::ZipError| match e {
        zip::result::ZipError::Io(e) => io_err(e),
        other => Error::InvalidArgument(format!("npz: {other}")),
    };
    let mut zw = zip::ZipWriter::new(Cursor::new(Vec::new()));
    let options = SimpleFileOptions::default()
        .compression_method(zip::CompressionMethod::Stored)
        // Zip64 only where an entry needs it (over 4 GiB), as numpy does.
        .large_file(false);
    for (name, bytes) in &entries {
        zw.start_file(format!("{name}.npy"), options).map_err(zip_err)?;
        zw.write_all(bytes).map_err(io_err)?;
    }
    let bytes = zw.finish().map_err(zip_err)?.into_inner();
    w.write_all(&bytes).map_err(io_err)
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::{Array0, Array1, Array2};
    use ndarray_npy::NpzReader;
    use std::io::Read;

    #[test]
    fn npz_has_the_beat2_layout() {
        let t = 23;
        let m = super::super::tests::motion(t, 11, 0.7);
        let mut bytes = Vec::new();
        write_npz(&mut bytes, m.view(), 30).expect("write");

        let mut npz = NpzReader::new(Cursor::new(&bytes)).expect("zip");
        let mut names = npz.names().expect("names");
        names.sort();
        assert_eq!(
            names,
            [
                "betas",
                "expressions",
                "gender",
                "mocap_frame_rate",
                "model",
                "poses",
                "trans"
            ]
        );
        let poses: Array2<f32> = npz.by_name("poses").expect("poses");
        assert_eq!(poses.dim(), (t, 165));
        let mut filled = [false; 55];
        for (i, &j) in PREDICTED_SMPLX_JOINTS.iter().enumerate() {
            filled[j] = true;
            for c in 0..3 {
                assert_eq!(poses.column(3 * j + c), m.column(3 * i + c), "joint {j}");
            }
        }
        for j in (0..55).filter(|&j| !filled[j]) {
            for c in 0..3 {
                assert!(poses.column(3 * j + c).iter().all(|&x| x == 0.0), "joint {j}");
            }
        }
        // Global orient, legs, jaw and eyes are zero; both hands are filled.
        assert!(!filled[0] && !filled[22] && !filled[23] && !filled[24]);
        assert!(filled[25..55].iter().all(|&f| f));
        let trans: Array2<f32> = npz.by_name("trans").expect("trans");
        assert!(trans.dim() == (t, 3) && trans.iter().all(|&x| x == 0.0));
        let betas: Array1<f32> = npz.by_name("betas").expect("betas");
        assert!(betas.len() == 300 && betas.iter().all(|&x| x == 0.0));
        let ex: Array2<f32> = npz.by_name("expressions").expect("expressions");
        assert!(ex.dim() == (t, 100) && ex.iter().all(|&x| x == 0.0));
        let fps: Array0<i64> = npz.by_name("mocap_frame_rate").expect("fps");
        assert_eq!(fps.into_scalar(), 30);

        // The string scalars, read with zip directly (ndarray-npy has no unicode dtype).
        let mut zip = zip::ZipArchive::new(Cursor::new(&bytes)).expect("zip");
        for (key, want) in [("model", "smplx2020"), ("gender", "neutral")] {
            let mut entry = zip.by_name(&format!("{key}.npy")).expect(key);
            assert_eq!(entry.compression(), zip::CompressionMethod::Stored);
            let mut raw = Vec::new();
            entry.read_to_end(&mut raw).expect("read");
            let data = 10 + usize::from(u16::from_le_bytes([raw[8], raw[9]]));
            let header = std::str::from_utf8(&raw[10..data]).expect("ascii");
            let descr = format!("{{'descr': '<U{}', 'fortran_order': False, 'shape': (), }}", want.len());
            assert!(header.starts_with(&descr), "{key}: {header}");
            let text: String = raw[data..]
                .chunks_exact(4)
                .map(|c| char::from_u32(u32::from_le_bytes([c[0], c[1], c[2], c[3]])).expect("char"))
                .collect();
            assert_eq!(text, want);
        }
    }

    #[test]
    fn npz_checks_its_input() {
        let mut out = Vec::new();
        let mut m = super::super::tests::motion(2, 1, 0.1);
        m[[1, 5]] = f32::NAN;
        assert!(matches!(write_npz(&mut out, m.view(), 30), Err(Error::NonFinite(_))));
        assert!(matches!(
            write_npz(&mut out, m.slice(ndarray::s![..1, ..]), 0),
            Err(Error::InvalidArgument(_))
        ));
        assert!(out.is_empty());
    }
}
