//! Test, bench and report support shared by every crate (nothing in the inference path calls
//! it):
//!
//! - comparison helpers for the parity and golden tests (CPU vs PyTorch, GPU vs CPU):
//!   [`Tolerance`], [`assert_close`], [`assert_nmse`], [`assert_rel_l2`], [`diff`],
//!   [`fixtures_dir`];
//! - random-weight models built straight into the structs, for tests that compare two paths
//!   on the same weights and for benches: [`Rng`], [`random_mdm`], [`random_ecapa`], and the
//!   configurations they use ([`denoiser_config`], [`tiny_config`], [`paper_config`],
//!   [`ecapa_base_config`]);
//! - [`gpu_tests_run_when_required`], the body of the one non-ignored test each test binary
//!   with GPU tests carries.
//!
//! Compiled for this crate's unit tests and with the `testing` feature, which the tests,
//! benches and examples of every crate enable through their dev-dependencies, so that they all
//! use one definition; a plain build of the library does not contain it.

use std::fmt::Write as _;

use ndarray::{Array1, Array2, Array3};

use crate::config::{DenoiserConfig, EcapaConfig};
use crate::ecapa_tdnn::{AttentiveStatisticsPooling, EcapaTdnn, Res2NetBlock, SeBlock, SeRes2NetBlock, TdnnBlock};
use crate::mdm::{InputProcess, Mdm, MultiheadAttention, OutputProcess, TimestepEmbedder, TransformerEncoderLayer};
use crate::ops::{Conv1d, LayerNorm, Linear, positional_encoding};

/// With `S2M_REQUIRE_GPU=1` (CI), fail unless this test binary was asked to run its ignored
/// (GPU) tests (`--include-ignored` or `--ignored`) and `adapter` finds a GPU adapter (it returns
/// the reason when none exists); without the variable, do nothing. Each test binary that holds
/// GPU tests calls this from a `#[test] fn gpu_tests_run_when_required`: the check is about that
/// binary's own run, so it cannot live in one binary for all.
pub fn gpu_tests_run_when_required(adapter: impl FnOnce() -> Result<(), String>) {
    if std::env::var("S2M_REQUIRE_GPU").as_deref() != Ok("1") {
        return;
    }
    let args: Vec<String> = std::env::args().collect();
    assert!(
        args.iter().any(|a| a == "--include-ignored" || a == "--ignored"),
        "S2M_REQUIRE_GPU=1 but the GPU tests are ignored in this run: pass `-- --include-ignored` (args {args:?})"
    );
    if let Err(e) = adapter() {
        panic!("S2M_REQUIRE_GPU=1 but no GPU adapter: {e}");
    }
}

/// Element-wise tolerance: `actual` passes at element i when
///
/// `|actual[i] - expected[i]| <= abs + rel * |expected[i]|`
///
/// (the `numpy.isclose` / burn `Tolerance` formula; NaN never passes).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Tolerance {
    pub abs: f64,
    pub rel: f64,
}

impl Tolerance {
    /// Absolute-only tolerance.
    pub const fn abs(abs: f64) -> Self {
        Self { abs, rel: 0.0 }
    }
    /// Relative-only tolerance.
    pub const fn rel(rel: f64) -> Self {
        Self { abs: 0.0, rel }
    }
}

/// Summary statistics of `actual` against `expected`.
#[derive(Clone, Debug)]
pub struct Diff {
    /// max |a - e|
    pub max_abs: f64,
    /// flat index of the worst absolute error
    pub worst_index: usize,
    /// mean |a - e|
    pub mean_abs: f64,
    /// ‖a - e‖₂ / ‖e‖₂ (0 when both are zero)
    pub rel_l2: f64,
    /// Σ(a - e)² / Σe² — normalised mean squared error (0 when both are zero)
    pub nmse: f64,
}

/// Compare two equally long slices (a NaN anywhere gives infinite errors).
pub fn diff(actual: &[f32], expected: &[f32]) -> Diff {
    assert_eq!(actual.len(), expected.len(), "diff: length mismatch");
    let (mut max_abs, mut worst, mut sum_abs, mut se, mut ee) = (0f64, 0usize, 0f64, 0f64, 0f64);
    for (i, (&a, &e)) in actual.iter().zip(expected).enumerate() {
        let d = (a as f64 - e as f64).abs();
        let d = if d.is_nan() { f64::INFINITY } else { d };
        if d > max_abs || (i == 0 && d.is_infinite()) {
            max_abs = d;
            worst = i;
        }
        sum_abs += d;
        se += d * d;
        ee += (e as f64) * (e as f64);
    }
    let n = actual.len().max(1) as f64;
    let ratio = |num: f64, den: f64| if num == 0.0 { 0.0 } else { num / den };
    Diff {
        max_abs,
        worst_index: worst,
        mean_abs: sum_abs / n,
        rel_l2: ratio(se.sqrt(), ee.sqrt()),
        nmse: ratio(se, ee),
    }
}

fn unravel(mut i: usize, shape: &[usize]) -> Vec<usize> {
    let mut idx = vec![0; shape.len()];
    for (k, &s) in shape.iter().enumerate().rev() {
        if s > 0 {
            idx[k] = i % s;
            i /= s;
        }
    }
    idx
}

/// Assert element-wise closeness (see [`Tolerance`]). On failure, panics with the
/// name, shape, number of failing elements, the worst element, its index and value pair.
#[track_caller]
pub fn assert_close(name: &str, actual: &[f32], expected: &[f32], shape: &[usize], tol: Tolerance) {
    assert_eq!(
        actual.len(),
        expected.len(),
        "{name}: length {} != expected {} (shape {shape:?})",
        actual.len(),
        expected.len()
    );
    let mut failing = 0usize;
    let mut worst: Option<(usize, f64)> = None;
    for (i, (&a, &e)) in actual.iter().zip(expected).enumerate() {
        let err = (a as f64 - e as f64).abs();
        let bound = tol.abs + tol.rel * (e as f64).abs();
        let excess = if err.is_nan() { f64::INFINITY } else { err - bound };
        if excess > 0.0 {
            failing += 1;
            if worst.is_none_or(|(_, w)| excess > w) {
                worst = Some((i, excess));
            }
        }
    }
    if let Some((i, _)) = worst {
        let d = diff(actual, expected);
        let mut msg = String::new();
        let _ = write!(
            msg,
            "{name} {shape:?}: {failing}/{} elements outside |a-e| <= {:e} + {:e}*|e|; worst at {:?} (flat {i}): actual {} expected {} (|err| {:e}); max abs {:e} at flat {}, nmse {:e}",
            actual.len(),
            tol.abs,
            tol.rel,
            unravel(i, shape),
            actual[i],
            expected[i],
            (actual[i] as f64 - expected[i] as f64).abs(),
            d.max_abs,
            d.worst_index,
            d.nmse
        );
        panic!("{msg}");
    }
}

/// Assert a normalised mean squared error bound, `Σ(a-e)² / Σe² <= max_nmse`;
/// on failure reports the worst element and its index.
#[track_caller]
pub fn assert_nmse(name: &str, actual: &[f32], expected: &[f32], shape: &[usize], max_nmse: f64) {
    let d = diff(actual, expected);
    assert!(
        d.nmse <= max_nmse,
        "{name} {shape:?}: nmse {:e} > {max_nmse:e}; worst at {:?} (flat {}): actual {} expected {} (max abs {:e})",
        d.nmse,
        unravel(d.worst_index, shape),
        d.worst_index,
        actual[d.worst_index],
        expected[d.worst_index],
        d.max_abs
    );
}

/// Assert a relative L2 error bound, `‖a-e‖₂ / ‖e‖₂ <= max_rel` (SPEC §9's "rel").
#[track_caller]
pub fn assert_rel_l2(name: &str, actual: &[f32], expected: &[f32], shape: &[usize], max_rel: f64) {
    let d = diff(actual, expected);
    assert!(
        d.rel_l2 <= max_rel,
        "{name} {shape:?}: rel L2 {:e} > {max_rel:e}; worst at {:?} (flat {}): actual {} expected {} (max abs {:e})",
        d.rel_l2,
        unravel(d.worst_index, shape),
        d.worst_index,
        actual[d.worst_index],
        expected[d.worst_index],
        d.max_abs
    );
}

/// The workspace's `tests/fixtures` directory (this crate lives at `crates/s2m-core`).
pub fn fixtures_dir() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures")
}

// ---------------------------------------------------------------- random-weight models

/// A denoiser config (motion 129, max_len 5000, LayerNorm eps 1e-5, GELU, dropout 0.1).
pub fn denoiser_config(d: usize, heads: usize, layers: usize, ff: usize, prosody: usize) -> DenoiserConfig {
    DenoiserConfig {
        motion_dim: 129,
        latent_dim: d,
        num_heads: heads,
        num_layers: layers,
        ff_size: ff,
        dropout: 0.1,
        activation: "gelu".into(),
        prosody_dim: prosody,
        max_len: 5000,
        layer_norm_eps: 1e-5,
        attn_window: 0,
        frame_features: String::new(),
        frame_dim: 0,
    }
}

/// [`denoiser_config`] with frame features `kind` ("energy" or "mfa+energy") of `frame_dim`
/// values per frame (for "mfa+energy", the encoder's `channels[-1] + 2`).
pub fn frame_denoiser_config(
    d: usize,
    heads: usize,
    layers: usize,
    ff: usize,
    prosody: usize,
    kind: &str,
    frame_dim: usize,
) -> DenoiserConfig {
    DenoiserConfig {
        frame_features: kind.into(),
        frame_dim,
        ..denoiser_config(d, heads, layers, ff, prosody)
    }
}

/// The tiny preset's denoiser shape (d 32, 2 heads, 2 layers, ff 64, prosody 16).
pub fn tiny_config() -> DenoiserConfig {
    denoiser_config(32, 2, 2, 64, 16)
}

/// The paper's denoiser (d 512, 4 heads, 8 layers, ff 1024, prosody 512).
pub fn paper_config() -> DenoiserConfig {
    denoiser_config(512, 4, 8, 1024, 512)
}

/// SeamlessExpressive's base ECAPA-TDNN (SPEC §2: 7,177,408 parameters).
pub fn ecapa_base_config() -> EcapaConfig {
    EcapaConfig {
        input_dim: 80,
        channels: vec![512, 512, 512, 512, 1536],
        kernel_sizes: vec![5, 3, 3, 3, 1],
        dilations: vec![1, 2, 3, 4, 1],
        res2net_scale: 8,
        se_channels: 128,
        attention_channels: 128,
        global_context: true,
        embed_dim: 512,
        eps: 1e-12,
    }
}

/// Deterministic standard normals from the portable generator ([`crate::noise::normal`]),
/// drawn in order `k = 1, 2, ...`, and random layers built from them.
#[derive(Debug)]
pub struct Rng {
    seed: u64,
    k: u64,
}

impl Rng {
    /// A stream with this seed.
    pub fn new(seed: u64) -> Self {
        Self { seed, k: 0 }
    }
    /// The next standard normal.
    pub fn normal(&mut self) -> f32 {
        self.k += 1;
        crate::noise::normal(self.seed, self.k)
    }
    /// `[n]` normals × `scale`.
    pub fn a1(&mut self, n: usize, scale: f32) -> Array1<f32> {
        Array1::from_shape_fn(n, |_| self.normal() * scale)
    }
    /// `[r, c]` normals × `scale`.
    pub fn a2(&mut self, r: usize, c: usize, scale: f32) -> Array2<f32> {
        Array2::from_shape_fn((r, c), |_| self.normal() * scale)
    }
    /// `[a, b, c]` normals × `scale`.
    pub fn a3(&mut self, a: usize, b: usize, c: usize, scale: f32) -> Array3<f32> {
        Array3::from_shape_fn((a, b, c), |_| self.normal() * scale)
    }
    /// A Linear(i, o) with weights ~ N(0, 1/i) and biases ~ N(0, 0.01).
    pub fn linear(&mut self, i: usize, o: usize) -> Linear {
        Linear {
            weight: self.a2(o, i, 1.0 / (i as f32).sqrt()),
            bias: self.a1(o, 0.1),
        }
    }
    /// A LayerNorm(d) with γ ≈ 1, β ≈ 0 (± 0.1).
    pub fn norm(&mut self, d: usize, eps: f64) -> LayerNorm {
        LayerNorm {
            weight: self.a1(d, 0.1).mapv(|v| 1.0 + v),
            bias: self.a1(d, 0.1),
            eps,
        }
    }
    /// A Conv1d(i, o, kernel k, dilation d, "same" padding) with weights ~ N(0, 1/(i·k)) and
    /// biases ~ N(0, 0.01).
    pub fn conv(&mut self, i: usize, o: usize, k: usize, d: usize) -> Conv1d {
        let scale = 1.0 / ((i * k) as f32).sqrt();
        Conv1d {
            weight: Array3::from_shape_fn((o, i, k), |_| self.normal() * scale),
            bias: self.a1(o, 0.1),
            dilation: d,
            padding: d * (k - 1) / 2,
        }
    }
    /// A TDNN block: [`Rng::conv`] then [`Rng::norm`].
    pub fn tdnn(&mut self, i: usize, o: usize, k: usize, d: usize, eps: f64) -> TdnnBlock {
        TdnnBlock {
            conv: self.conv(i, o, k, d),
            norm: self.norm(o, eps),
        }
    }
}

/// A random MDM of `cfg`, built directly into the struct (PyTorch-like init scales). With
/// `cfg.frame_dim` > 0 it has `embed_frames`, drawn after every other layer (so the other
/// weights are those of the same config without frame features).
pub fn random_mdm(cfg: DenoiserConfig, seed: u64) -> Mdm {
    let mut r = Rng::new(seed);
    let (d, m, e, ff, eps) = (
        cfg.latent_dim,
        cfg.motion_dim,
        cfg.prosody_dim,
        cfg.ff_size,
        cfg.layer_norm_eps,
    );
    let layers = (0..cfg.num_layers)
        .map(|_| TransformerEncoderLayer {
            self_attn: MultiheadAttention {
                in_proj_weight: r.a2(3 * d, d, 1.0 / (d as f32).sqrt()),
                in_proj_bias: r.a1(3 * d, 0.1),
                out_proj: r.linear(d, d),
                num_heads: cfg.num_heads,
                window: cfg.attn_window,
            },
            linear1: r.linear(d, ff),
            linear2: r.linear(ff, d),
            norm1: r.norm(d, eps),
            norm2: r.norm(d, eps),
        })
        .collect();
    let input_process = InputProcess {
        pose_embedding: r.linear(m, d),
    };
    let embed_timestep = TimestepEmbedder {
        time_embed_0: r.linear(d, d),
        time_embed_2: r.linear(d, d),
    };
    let embed_prosody = r.linear(e, d);
    let output_process = OutputProcess {
        pose_final: r.linear(d, m),
    };
    Mdm {
        input_process,
        embed_timestep,
        embed_prosody,
        embed_frames: (cfg.frame_dim > 0).then(|| r.linear(cfg.frame_dim, d)),
        layers,
        output_process,
        pe: positional_encoding(cfg.max_len, d),
        cfg,
    }
}

/// A random ECAPA-TDNN of `cfg`, built directly into the struct with the shapes
/// [`EcapaTdnn::load`] expects.
pub fn random_ecapa(cfg: EcapaConfig, seed: u64) -> EcapaTdnn {
    let mut r = Rng::new(seed);
    let (ch, k, d, eps) = (&cfg.channels, &cfg.kernel_sizes, &cfg.dilations, cfg.eps);
    let n = ch.len();
    let se_blocks = (1..n - 1)
        .map(|i| {
            let c = ch[i] / cfg.res2net_scale;
            SeRes2NetBlock {
                tdnn1: r.tdnn(ch[i - 1], ch[i], 1, 1, eps),
                res2net_block: Res2NetBlock {
                    blocks: (0..cfg.res2net_scale - 1)
                        .map(|_| r.tdnn(c, c, k[i], d[i], eps))
                        .collect(),
                    scale: cfg.res2net_scale,
                },
                tdnn2: r.tdnn(ch[i], ch[i], 1, 1, eps),
                se_block: SeBlock {
                    conv1: r.conv(ch[i], cfg.se_channels, 1, 1),
                    conv2: r.conv(cfg.se_channels, ch[i], 1, 1),
                },
                shortcut: (ch[i - 1] != ch[i]).then(|| r.conv(ch[i - 1], ch[i], 1, 1)),
            }
        })
        .collect();
    let c = ch[n - 1];
    let asp_in = if cfg.global_context { 3 * c } else { c };
    EcapaTdnn {
        blocks0: r.tdnn(cfg.input_dim, ch[0], k[0], d[0], eps),
        se_blocks,
        mfa: r.tdnn(c, c, k[n - 1], d[n - 1], eps),
        asp: AttentiveStatisticsPooling {
            tdnn: r.tdnn(asp_in, cfg.attention_channels, 1, 1, eps),
            conv: r.conv(cfg.attention_channels, c, 1, 1),
            global_context: cfg.global_context,
            eps,
        },
        asp_norm: r.norm(2 * c, eps),
        fc: r.conv(2 * c, cfg.embed_dim, 1, 1),
        cfg,
    }
}

/// A RIFF/WAVE file of these chunks, each padded to an even size, the RIFF size right (for
/// tests that lay out WAV chunks by hand).
pub fn riff<D: AsRef<[u8]>>(chunks: &[(&[u8; 4], D)]) -> Vec<u8> {
    let mut body = b"WAVE".to_vec();
    for (id, data) in chunks {
        let data = data.as_ref();
        body.extend_from_slice(*id);
        body.extend_from_slice(&(data.len() as u32).to_le_bytes());
        body.extend_from_slice(data);
        if data.len() % 2 == 1 {
            body.push(0);
        }
    }
    let mut b = b"RIFF".to_vec();
    b.extend_from_slice(&(body.len() as u32).to_le_bytes());
    b.extend(body);
    b
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn diff_metrics() {
        let d = diff(&[1.0, 2.0, 4.0], &[1.0, 2.0, 3.0]);
        assert_eq!(d.max_abs, 1.0);
        assert_eq!(d.worst_index, 2);
        assert!((d.nmse - 1.0 / 14.0).abs() < 1e-12);
    }

    #[test]
    #[should_panic(expected = "worst at [1, 0]")]
    fn assert_close_reports_worst() {
        assert_close(
            "x",
            &[0.0, 0.0, 5.0, 0.0],
            &[0.0, 0.0, 0.0, 0.0],
            &[2, 2],
            Tolerance::abs(1e-3),
        );
    }

    #[test]
    fn random_models_are_deterministic_and_run() {
        let mdm = random_mdm(tiny_config(), 1);
        let again = random_mdm(tiny_config(), 1);
        assert_eq!(mdm.embed_prosody.weight, again.embed_prosody.weight);
        assert_ne!(
            mdm.embed_prosody.weight,
            random_mdm(tiny_config(), 2).embed_prosody.weight
        );
        let mut r = Rng::new(3);
        let x = r.a3(2, 5, 129, 1.0);
        let p = r.a2(2, 16, 0.3);
        let y = mdm.forward(x.view(), 10, p.view()).unwrap();
        assert!(y.iter().all(|v| v.is_finite()));
        // a small encoder with a shortcut (16 → 24 channels) and without global context
        let cfg = EcapaConfig {
            input_dim: 80,
            channels: vec![16, 24, 24, 48],
            kernel_sizes: vec![5, 3, 3, 1],
            dilations: vec![1, 2, 3, 1],
            res2net_scale: 4,
            se_channels: 8,
            attention_channels: 8,
            global_context: false,
            embed_dim: 12,
            eps: 1e-12,
        };
        cfg.validate().unwrap();
        let enc = random_ecapa(cfg, 4);
        assert!(enc.se_blocks[0].shortcut.is_some() && enc.se_blocks[1].shortcut.is_none());
        let e = enc.forward(r.a2(40, 80, 1.0).view()).unwrap();
        assert_eq!(e.len(), 12);
        assert!(e.iter().all(|v| v.is_finite()));
    }

    #[test]
    fn random_base_ecapa_has_the_spec_parameter_count() {
        // SPEC §2: SeamlessExpressive's base encoder has 7,177,408 parameters
        assert_eq!(random_ecapa(ecapa_base_config(), 5).n_params(), 7_177_408);
    }

    #[test]
    #[should_panic]
    fn nan_never_passes() {
        assert_close("x", &[f32::NAN], &[0.0], &[1], Tolerance::abs(1.0));
    }
}
