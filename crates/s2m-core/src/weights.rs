//! Strict safetensors weights loader (candle / whisper.cpp style).
//!
//! - [`WeightsFile`] owns the bytes of one `.safetensors` file (read into memory; no mmap, no
//!   `unsafe`) and its parsed header.
//! - [`Weights`] is a cheap prefix view: `file.root().pp("denoiser").pp("seqTransEncoder")
//!   .pp("layers").pp(0)` — the dotted path *is* the safetensors key, so the Rust call tree mirrors
//!   the PyTorch module tree and no renaming table exists.
//! - Getters are shape-checked (`get1`, `get2`, `get3`, `get`) and convert f32 / f16 / bf16 to
//!   f32; any other dtype is an error naming the key and the dtype.
//! - The shape-checked getters also reject NaN / infinite values (naming the key and the index);
//!   `get_any` (fixtures and tools) does not.
//! - Loading is strict both ways: a missing or mis-shaped tensor is an error naming the full key
//!   (and both shapes), and [`WeightsFile::finish`] fails listing every tensor nobody read.
//!
//! Every error is an [`Error::Weights`] whose one-line message starts with the file name.

use std::cell::RefCell;
use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::path::Path;

use ndarray::{Array1, Array2, Array3, ArrayD, IxDyn};
use safetensors::tensor::{Dtype, SafeTensors};

use crate::error::{Error, Result};

/// One tensor's place in the file.
#[derive(Clone, Debug)]
struct Entry {
    dtype: Dtype,
    shape: Vec<usize>,
    /// Byte range in [`WeightsFile::bytes`].
    start: usize,
    end: usize,
}

/// An opened safetensors file: its bytes, header and the set of keys read so far.
#[derive(Debug)]
pub struct WeightsFile {
    /// What errors call the file (its path, or `<memory>`).
    name: String,
    bytes: Vec<u8>,
    metadata: Option<HashMap<String, String>>,
    tensors: BTreeMap<String, Entry>,
    used: RefCell<BTreeSet<String>>,
}

impl WeightsFile {
    /// Read and parse a safetensors file. I/O failures are [`Error::Io`]; a corrupt or
    /// truncated file is an [`Error::Weights`] naming the file.
    pub fn open(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let bytes = std::fs::read(path).map_err(|source| Error::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_bytes_named(bytes, path.display().to_string())
    }

    /// Parse safetensors bytes held in memory (errors call the file `<memory>`).
    pub fn from_bytes(bytes: Vec<u8>) -> Result<Self> {
        Self::from_bytes_named(bytes, "<memory>".to_string())
    }

    /// Parse safetensors bytes; `name` is what error messages call the file.
    pub fn from_bytes_named(bytes: Vec<u8>, name: String) -> Result<Self> {
        let (header_len, meta) = SafeTensors::read_metadata(&bytes).map_err(|e| {
            Error::Weights(format!(
                "{name}: not a valid safetensors file ({e}; {} bytes; truncated or corrupt?)",
                bytes.len()
            ))
        })?;
        let base = 8 + header_len;
        let mut tensors = BTreeMap::new();
        for (key, info) in meta.tensors() {
            let (s, e) = info.data_offsets;
            // `read_metadata` has validated the offsets against the buffer; stay defensive.
            let (start, end) = (base + s, base + e);
            if end > bytes.len() || start > end {
                return Err(Error::Weights(format!(
                    "{name}: tensor `{key}` has data offsets outside the file"
                )));
            }
            tensors.insert(
                key,
                Entry {
                    dtype: info.dtype,
                    shape: info.shape.clone(),
                    start,
                    end,
                },
            );
        }
        Ok(Self {
            name,
            bytes,
            metadata: meta.metadata().clone(),
            tensors,
            used: RefCell::new(BTreeSet::new()),
        })
    }

    /// The file's name as used in error messages.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The `__metadata__` string map, if the file has one.
    pub fn metadata(&self) -> Option<&HashMap<String, String>> {
        self.metadata.as_ref()
    }

    /// A view at the root (empty prefix).
    pub fn root(&self) -> Weights<'_> {
        Weights {
            file: self,
            prefix: String::new(),
        }
    }

    /// All tensor keys, sorted.
    pub fn keys(&self) -> impl Iterator<Item = &str> {
        self.tensors.keys().map(String::as_str)
    }

    /// Number of tensors in the file.
    pub fn len(&self) -> usize {
        self.tensors.len()
    }

    /// True when the file holds no tensors.
    pub fn is_empty(&self) -> bool {
        self.tensors.is_empty()
    }

    /// Total number of elements of all tensors in the file (for `s2m info`).
    pub fn n_params(&self) -> usize {
        self.n_params_under("")
    }

    /// Total number of elements of the tensors whose key starts with `prefix`.
    /// E.g. `n_params_under("prosody_encoder.")` is the expressivity encoder's parameter count.
    pub fn n_params_under(&self, prefix: &str) -> usize {
        self.tensors
            .iter()
            .filter(|(k, _)| k.starts_with(prefix))
            .map(|(_, e)| e.shape.iter().product::<usize>())
            .sum()
    }

    /// Number of tensors whose key starts with `prefix`.
    pub fn n_tensors(&self, prefix: &str) -> usize {
        self.tensors.keys().filter(|k| k.starts_with(prefix)).count()
    }

    /// Keys never read through a getter, sorted.
    pub fn unused_keys(&self) -> Vec<String> {
        let used = self.used.borrow();
        self.tensors.keys().filter(|k| !used.contains(*k)).cloned().collect()
    }

    /// Strictness check after loading: fails listing EVERY tensor that no getter read.
    pub fn finish(&self) -> Result<()> {
        let unused = self.unused_keys();
        if unused.is_empty() {
            return Ok(());
        }
        Err(Error::Weights(format!(
            "{}: {} unused tensor{} (not part of the configured model): {}",
            self.name,
            unused.len(),
            if unused.len() == 1 { "" } else { "s" },
            unused.join(", ")
        )))
    }

    fn entry(&self, key: &str) -> Result<&Entry> {
        self.tensors
            .get(key)
            .ok_or_else(|| Error::Weights(format!("{}: missing tensor `{key}`", self.name)))
    }

    fn raw(&self, e: &Entry) -> &[u8] {
        &self.bytes[e.start..e.end]
    }

    /// Decode a float tensor (f32, f16, bf16) to f32, row-major; marks it used.
    fn decode_f32(&self, key: &str) -> Result<(Vec<usize>, Vec<f32>)> {
        let e = self.entry(key)?;
        let raw = self.raw(e);
        let data: Vec<f32> = match e.dtype {
            Dtype::F32 => raw
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect(),
            Dtype::F16 => raw
                .chunks_exact(2)
                .map(|c| half::f16::from_le_bytes([c[0], c[1]]).to_f32())
                .collect(),
            Dtype::BF16 => raw
                .chunks_exact(2)
                .map(|c| half::bf16::from_le_bytes([c[0], c[1]]).to_f32())
                .collect(),
            other => {
                return Err(Error::Weights(format!(
                    "{}: tensor `{key}` has dtype {other:?}; supported: F32, F16, BF16",
                    self.name
                )));
            }
        };
        self.used.borrow_mut().insert(key.to_string());
        Ok((e.shape.clone(), data))
    }
}

/// A prefix view into a [`WeightsFile`]. `pp` pushes one key segment; getters take the last
/// segment (or a dotted tail) and read `prefix.name`.
#[derive(Clone, Debug)]
pub struct Weights<'a> {
    file: &'a WeightsFile,
    prefix: String,
}

impl<'a> Weights<'a> {
    /// Push a key segment: `w.pp("layers").pp(3)` reads keys under `…layers.3.`.
    pub fn pp(&self, segment: impl std::fmt::Display) -> Weights<'a> {
        let prefix = if self.prefix.is_empty() {
            segment.to_string()
        } else {
            format!("{}.{}", self.prefix, segment)
        };
        Weights {
            file: self.file,
            prefix,
        }
    }

    /// The file this view reads.
    pub fn file(&self) -> &'a WeightsFile {
        self.file
    }

    /// The dotted prefix of this view (`""` at the root).
    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    /// The full key of `name` under this prefix.
    pub fn key(&self, name: &str) -> String {
        if self.prefix.is_empty() {
            name.to_string()
        } else {
            format!("{}.{}", self.prefix, name)
        }
    }

    /// Whether the tensor `prefix.name` exists.
    pub fn contains(&self, name: &str) -> bool {
        self.file.tensors.contains_key(&self.key(name))
    }

    /// Whether any tensor key starts with `prefix.name.` (a sub-module exists).
    pub fn contains_prefix(&self, name: &str) -> bool {
        let p = format!("{}.", self.key(name));
        self.file
            .tensors
            .range(p.clone()..)
            .next()
            .is_some_and(|(k, _)| k.starts_with(&p))
    }

    /// The shape of `prefix.name` without reading it (does not mark it used).
    pub fn shape(&self, name: &str) -> Result<&'a [usize]> {
        let key = self.key(name);
        Ok(self.file.entry(&key)?.shape.as_slice())
    }

    fn checked(&self, name: &str, expected: &[usize]) -> Result<Vec<f32>> {
        let key = self.key(name);
        let found = self.file.entry(&key)?.shape.clone();
        if found != expected {
            return Err(Error::Weights(format!(
                "{}: tensor `{key}` has shape {found:?}, expected {expected:?}",
                self.file.name
            )));
        }
        let v = self.file.decode_f32(&key)?.1;
        // A model weight that is NaN or infinite can only give NaN motion: refuse it at load,
        // naming the tensor, rather than failing mid-sampling with an anonymous non-finite value.
        if let Some(i) = v.iter().position(|x| !x.is_finite()) {
            return Err(Error::Weights(format!(
                "{}: tensor `{key}` holds {} at flat index {i}; model weights must be finite (corrupt file?)",
                self.file.name, v[i]
            )));
        }
        Ok(v)
    }

    /// Read a 1-D tensor of length `n`.
    pub fn get1(&self, name: &str, n: usize) -> Result<Array1<f32>> {
        Ok(Array1::from_vec(self.checked(name, &[n])?))
    }

    /// Read a 2-D tensor of the given shape.
    pub fn get2(&self, name: &str, shape: [usize; 2]) -> Result<Array2<f32>> {
        let v = self.checked(name, &shape)?;
        Array2::from_shape_vec(shape, v).map_err(|e| self.shape_err(name, e))
    }

    /// Read a 3-D tensor of the given shape.
    pub fn get3(&self, name: &str, shape: [usize; 3]) -> Result<Array3<f32>> {
        let v = self.checked(name, &shape)?;
        Array3::from_shape_vec(shape, v).map_err(|e| self.shape_err(name, e))
    }

    /// Read a tensor of any rank with the given shape.
    pub fn get(&self, name: &str, shape: &[usize]) -> Result<ArrayD<f32>> {
        let v = self.checked(name, shape)?;
        ArrayD::from_shape_vec(IxDyn(shape), v).map_err(|e| self.shape_err(name, e))
    }

    /// Read a float tensor of whatever shape it has (for fixtures and tools; model loaders use
    /// the shape-checked getters).
    pub fn get_any(&self, name: &str) -> Result<ArrayD<f32>> {
        let (shape, v) = self.file.decode_f32(&self.key(name))?;
        ArrayD::from_shape_vec(IxDyn(&shape), v).map_err(|e| self.shape_err(name, e))
    }

    /// Read an F64 tensor of any shape as f64 (fixtures only; not a model dtype).
    pub fn get_f64(&self, name: &str) -> Result<ArrayD<f64>> {
        let key = self.key(name);
        let e = self.file.entry(&key)?;
        if e.dtype != Dtype::F64 {
            return Err(Error::Weights(format!(
                "{}: tensor `{key}` has dtype {:?}, expected F64",
                self.file.name, e.dtype
            )));
        }
        let v = self
            .file
            .raw(e)
            .chunks_exact(8)
            .map(|c| f64::from_le_bytes(c.try_into().unwrap_or([0; 8])))
            .collect();
        self.file.used.borrow_mut().insert(key);
        ArrayD::from_shape_vec(IxDyn(&e.shape), v).map_err(|err| self.shape_err(name, err))
    }

    /// Read an I64 tensor of any shape (fixtures only; not a model dtype).
    pub fn get_i64(&self, name: &str) -> Result<ArrayD<i64>> {
        let key = self.key(name);
        let e = self.file.entry(&key)?;
        if e.dtype != Dtype::I64 {
            return Err(Error::Weights(format!(
                "{}: tensor `{key}` has dtype {:?}, expected I64",
                self.file.name, e.dtype
            )));
        }
        let v = self
            .file
            .raw(e)
            .chunks_exact(8)
            .map(|c| i64::from_le_bytes(c.try_into().unwrap_or([0; 8])))
            .collect();
        self.file.used.borrow_mut().insert(key);
        ArrayD::from_shape_vec(IxDyn(&e.shape), v).map_err(|err| self.shape_err(name, err))
    }

    fn shape_err(&self, name: &str, e: ndarray::ShapeError) -> Error {
        Error::Weights(format!("{}: tensor `{}`: {e}", self.file.name, self.key(name)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use safetensors::tensor::TensorView;

    fn file_with(tensors: &[(&str, Dtype, Vec<usize>, Vec<u8>)]) -> WeightsFile {
        let views: Vec<(String, TensorView<'_>)> = tensors
            .iter()
            .map(|(k, d, s, b)| (k.to_string(), TensorView::new(*d, s.clone(), b).expect("view")))
            .collect();
        let bytes = safetensors::tensor::serialize(views, None).expect("serialize");
        WeightsFile::from_bytes(bytes).expect("parse")
    }

    fn f32_bytes(v: &[f32]) -> Vec<u8> {
        v.iter().flat_map(|x| x.to_le_bytes()).collect()
    }

    #[test]
    fn prefix_path_is_key_and_shapes_are_checked() {
        let f = file_with(&[
            (
                "a.b.0.weight",
                Dtype::F32,
                vec![2, 3],
                f32_bytes(&[1., 2., 3., 4., 5., 6.]),
            ),
            ("a.b.0.bias", Dtype::F32, vec![2], f32_bytes(&[7., 8.])),
        ]);
        let w = f.root().pp("a").pp("b").pp(0);
        assert_eq!(w.key("weight"), "a.b.0.weight");
        let m = w.get2("weight", [2, 3]).expect("get2");
        assert_eq!(m[[1, 2]], 6.0);
        let err = w.get1("bias", 3).expect_err("shape").to_string();
        assert!(
            err.contains("a.b.0.bias") && err.contains("[2]") && err.contains("[3]"),
            "{err}"
        );
        let err = f.finish().expect_err("bias unused").to_string();
        assert!(err.contains("a.b.0.bias") && !err.contains("a.b.0.weight"), "{err}");
        w.get1("bias", 2).expect("bias");
        f.finish().expect("all used");
        let err = w.get1("missing", 1).expect_err("missing").to_string();
        assert!(err.contains("missing tensor `a.b.0.missing`"), "{err}");
        assert!(f.root().pp("a").contains_prefix("b"));
        assert!(!f.root().pp("a").contains_prefix("c"));
        assert_eq!(f.n_params(), 8);
        assert_eq!(f.n_params_under("a.b.0.w"), 6);
    }

    #[test]
    fn half_types_convert_and_others_are_rejected() {
        let h: Vec<u8> = [1.5f32, -2.0]
            .iter()
            .flat_map(|&x| half::f16::from_f32(x).to_le_bytes())
            .collect();
        let b: Vec<u8> = [0.25f32, 3.0]
            .iter()
            .flat_map(|&x| half::bf16::from_f32(x).to_le_bytes())
            .collect();
        let f = file_with(&[
            ("h", Dtype::F16, vec![2], h),
            ("b", Dtype::BF16, vec![2], b),
            ("i", Dtype::I32, vec![1], vec![0, 0, 0, 0]),
        ]);
        assert_eq!(f.root().get1("h", 2).expect("f16").to_vec(), vec![1.5, -2.0]);
        assert_eq!(f.root().get1("b", 2).expect("bf16").to_vec(), vec![0.25, 3.0]);
        let err = f.root().get1("i", 1).expect_err("i32").to_string();
        assert!(err.contains("`i`") && err.contains("I32"), "{err}");
    }

    #[test]
    fn non_finite_weights_are_rejected_by_the_checked_getters() {
        for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
            let f = file_with(&[("l.weight", Dtype::F32, vec![2, 2], f32_bytes(&[1., 2., bad, 4.]))]);
            let err = f
                .root()
                .pp("l")
                .get2("weight", [2, 2])
                .expect_err("non-finite")
                .to_string();
            assert!(
                err.contains("<memory>") && err.contains("`l.weight`") && err.contains("index 2"),
                "{err}"
            );
            // Tools reading fixtures may still see the raw values.
            assert!(!f.root().get_any("l.weight").expect("get_any")[[1, 0]].is_finite());
        }
        // f16 overflows to infinity on decode are caught as well.
        let h: Vec<u8> = [half::f16::INFINITY, half::f16::ONE]
            .iter()
            .flat_map(|x| x.to_le_bytes())
            .collect();
        let f = file_with(&[("h", Dtype::F16, vec![2], h)]);
        assert!(f.root().get1("h", 2).is_err());
        // A correctly shaped F64 tensor is refused by dtype (not reinterpreted).
        let f = file_with(&[("d", Dtype::F64, vec![2], vec![0; 16])]);
        let err = f.root().get1("d", 2).expect_err("f64").to_string();
        assert!(err.contains("`d`") && err.contains("F64"), "{err}");
    }

    #[test]
    fn corrupt_and_truncated_bytes_are_errors() {
        let f = file_with(&[("x", Dtype::F32, vec![4], f32_bytes(&[1., 2., 3., 4.]))]);
        let good = f.bytes.clone();
        for bad in [
            good[..good.len() - 3].to_vec(),
            good[..5].to_vec(),
            b"hello world, not safetensors".to_vec(),
        ] {
            let err = WeightsFile::from_bytes_named(bad, "m.safetensors".into())
                .expect_err("bad")
                .to_string();
            assert!(
                err.contains("m.safetensors") && err.contains("not a valid safetensors"),
                "{err}"
            );
        }
        let err = WeightsFile::open("/nonexistent/dir/m.safetensors")
            .expect_err("io")
            .to_string();
        assert!(err.contains("/nonexistent/dir/m.safetensors"), "{err}");
    }
}
