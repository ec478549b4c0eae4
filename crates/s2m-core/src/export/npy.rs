//! `.npy`: the raw motion `[T, 129]`, dtype `<f4` (little-endian on every platform), C order,
//! format version 1.0 — what `np.load` returns is exactly the model's output.
//!
//! Also the small `.npy` encoder the `.npz` writer uses (f32 arrays, an i64 scalar, a unicode
//! string scalar): numpy's format 1.0, the header padded with spaces to a multiple of 64 bytes
//! and ended by `\n`.

use std::io::Write;

use ndarray::ArrayView2;

use super::{check_motion, io_err};
use crate::error::{Error, Result};

/// Writes `motion` as `.npy` (`[T, 129]` `<f4`) to `w`.
/// Errors: as [`super::check_motion`]; `Io` (path `<writer>`) when `w` fails.
pub fn write_npy(w: &mut dyn Write, motion: ArrayView2<'_, f32>) -> Result<()> {
    // fps is not stored in a .npy; any positive value passes the check.
    check_motion(motion, 1)?;
    let (t, d) = motion.dim();
    w.write_all(&header("<f4", &[t, d])?).map_err(io_err)?;
    write_f32s(w, motion.iter().copied())
}

/// An `.npy` v1.0 header for `descr` (`'<f4'`, `'<i8'`, `'<U9'`, …) and `shape`
/// (`[]` for a scalar), C order.
pub(crate) fn header(descr: &str, shape: &[usize]) -> Result<Vec<u8>> {
    let shape = match shape {
        [] => "()".to_string(),
        [n] => format!("({n},)"),
        dims => format!(
            "({})",
            dims.iter().map(|d| d.to_string()).collect::<Vec<_>>().join(", ")
        ),
    };
    let mut dict = format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape}, }}");
    // magic (6) + version (2) + header length (2) + dict + '\n' ≡ 0 (mod 64).
    while (10 + dict.len() + 1) % 64 != 0 {
        dict.push(' ');
    }
    dict.push('\n');
    let len =
        u16::try_from(dict.len()).map_err(|_| Error::InvalidArgument(format!("npy header of {} bytes", dict.len())))?;
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend_from_slice(&len.to_le_bytes());
    out.extend_from_slice(dict.as_bytes());
    Ok(out)
}

/// f32 values as little-endian bytes, in chunks.
pub(crate) fn write_f32s(w: &mut dyn Write, values: impl Iterator<Item = f32>) -> Result<()> {
    let mut buf = Vec::with_capacity(1 << 14);
    for v in values {
        buf.extend_from_slice(&v.to_le_bytes());
        if buf.len() >= 1 << 14 {
            w.write_all(&buf).map_err(io_err)?;
            buf.clear();
        }
    }
    w.write_all(&buf).map_err(io_err)
}

/// An f32 array of `shape`, C order, from `values` (which must hold the product of `shape`).
pub(crate) fn f32_array(shape: &[usize], values: impl Iterator<Item = f32>) -> Result<Vec<u8>> {
    let mut out = header("<f4", shape)?;
    write_f32s(&mut out, values)?;
    Ok(out)
}

/// A 0-d `<i8` array (what `np.array(30)` saves).
pub(crate) fn i64_scalar(v: i64) -> Result<Vec<u8>> {
    let mut out = header("<i8", &[])?;
    out.extend_from_slice(&v.to_le_bytes());
    Ok(out)
}

/// A 0-d unicode array `<U{n}` (what `np.array("smplx2020")` saves): UTF-32LE code points.
pub(crate) fn str_scalar(s: &str) -> Result<Vec<u8>> {
    let n = s.chars().count().max(1);
    let mut out = header(&format!("<U{n}"), &[])?;
    for c in s.chars() {
        out.extend_from_slice(&u32::from(c).to_le_bytes());
    }
    if s.is_empty() {
        out.extend_from_slice(&[0; 4]);
    }
    Ok(out)
}

/// Largest `.npy` input [`read_f32`] accepts: 1 GiB.
pub const MAX_NPY_BYTES: usize = 1 << 30;

/// Parse a float32 `.npy` file held in memory (`name` for error messages): any shape, C or
/// Fortran order. The header's shape is checked against the bytes actually present before the
/// array is allocated, so a corrupt header cannot ask for terabytes. Errors are
/// [`Error::InvalidArgument`] naming `name`.
pub fn read_f32(bytes: &[u8], name: &str) -> Result<ndarray::ArrayD<f32>> {
    use ndarray_npy::ReadNpyExt;
    let bad = |why: String| Error::InvalidArgument(format!("{name}: {why}"));
    if bytes.len() > MAX_NPY_BYTES {
        return Err(bad(format!(
            "{} bytes is larger than the {MAX_NPY_BYTES} bytes accepted for a .npy input",
            bytes.len()
        )));
    }
    // The header length field (2 bytes in format 1.x, 4 in 2.x/3.x) is checked against the
    // bytes present first: the parser allocates it before reading (a 20-byte file claiming a
    // 4 GB header was an out-of-memory abort, found by fuzz/npy).
    let (len_at, len_size) = match bytes.get(6) {
        Some(1) => (8, 2),
        Some(2 | 3) => (8, 4),
        _ => {
            return Err(bad(
                "not a .npy file (no \\x93NUMPY magic or an unknown format version)".into(),
            ));
        }
    };
    if bytes.get(..6) != Some(b"\x93NUMPY".as_slice()) || bytes.len() < len_at + len_size {
        return Err(bad(
            "not a .npy file (no \\x93NUMPY magic, or cut inside the header)".into()
        ));
    }
    let header_len = bytes[len_at..len_at + len_size]
        .iter()
        .rev()
        .fold(0usize, |acc, &b| (acc << 8) | usize::from(b));
    if header_len > bytes.len() - len_at - len_size {
        return Err(bad(format!(
            "the .npy header claims {header_len} header bytes but the file holds {} (truncated or corrupt)",
            bytes.len()
        )));
    }
    let mut rest = bytes;
    let header = ndarray_npy::npy::header::Header::from_reader(&mut rest)
        .map_err(|e| bad(format!("not a float32 .npy array ({e})")))?;
    let fits = header
        .shape
        .iter()
        .try_fold(4usize, |acc, &d| acc.checked_mul(d))
        .is_some_and(|n| n <= rest.len());
    if !fits {
        return Err(bad(format!(
            "the .npy header claims shape {:?} (float32) but the file holds only {} data bytes (truncated or corrupt)",
            header.shape,
            rest.len()
        )));
    }
    ndarray::ArrayD::<f32>::read_npy(bytes).map_err(|e| bad(format!("not a float32 .npy array ({e})")))
}

#[cfg(test)]
mod tests {

    #[test]
    fn read_f32_refuses_a_header_length_past_the_end_before_allocating_it() {
        // fuzz/npy's out-of-memory input: format 3.0 claiming a 0xF8F8F8F8-byte header.
        let mut bytes = b"\x93NUMPY\x03\x00".to_vec();
        bytes.extend_from_slice(&0xF8F8_F8F8u32.to_le_bytes());
        bytes.extend_from_slice(b"{'descr': '<f4'");
        let e = super::read_f32(&bytes, "hostile.npy").expect_err("must fail");
        assert!(
            e.to_string().contains("hostile.npy") && e.to_string().contains("header bytes"),
            "{e}"
        );
        for cut in [
            b"".as_slice(),
            b"\x93NUMPY",
            b"\x93NUMPY\x01\x00\x10",
            b"NOTNPY\x01\x00\x00\x00",
        ] {
            assert!(super::read_f32(cut, "cut.npy").is_err());
        }
        // A real one still reads.
        let mut ok = Vec::new();
        super::write_npy(&mut ok, ndarray::Array2::<f32>::ones((2, 129)).view()).unwrap();
        assert_eq!(super::read_f32(&ok, "ok.npy").unwrap().shape(), &[2, 129]);
    }
    use super::*;
    use ndarray::{Array0, Array2};
    use ndarray_npy::ReadNpyExt;

    #[test]
    fn npy_round_trips_exactly() {
        let m = super::super::tests::motion(17, 3, 0.8);
        let mut bytes = Vec::new();
        write_npy(&mut bytes, m.view()).expect("write");
        assert_eq!(&bytes[..10], b"\x93NUMPY\x01\x00\x76\x00");
        assert_eq!((10 + 0x76) % 64, 0);
        assert!(
            std::str::from_utf8(&bytes[10..128])
                .expect("ascii header")
                .starts_with("{'descr': '<f4', 'fortran_order': False, 'shape': (17, 129), }")
        );
        assert_eq!(bytes.len(), 128 + 17 * 129 * 4);
        let back = Array2::<f32>::read_npy(&bytes[..]).expect("read");
        assert_eq!(back, m, "bit-exact");
    }

    #[test]
    fn npy_checks_its_input() {
        let mut out = Vec::new();
        assert!(write_npy(&mut out, Array2::<f32>::zeros((2, 3)).view()).is_err());
        assert!(out.is_empty());
    }

    #[test]
    fn scalars_read_back() {
        let v = Array0::<i64>::read_npy(&i64_scalar(30).expect("i64")[..]).expect("read");
        assert_eq!(v.into_scalar(), 30);
        let s = str_scalar("smplx2020").expect("str");
        let data = 10 + usize::from(u16::from_le_bytes([s[8], s[9]]));
        assert_eq!(data % 64, 0);
        let text = std::str::from_utf8(&s[10..data]).expect("ascii");
        assert!(text.starts_with("{'descr': '<U9', 'fortran_order': False, 'shape': (), }"));
        assert!(text.ends_with(" \n"));
        assert_eq!(s.len(), data + 9 * 4);
        assert_eq!(&s[data..data + 4], &[b's', 0, 0, 0]);
    }
}
