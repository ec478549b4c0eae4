//! Test, bench and report support (not used by inference): random denoisers built straight
//! into [`Mdm`] and the configurations the benches use.

use ndarray::{Array1, Array2};
use s2m_core::config::DenoiserConfig;
use s2m_core::mdm::{InputProcess, Mdm, MultiheadAttention, OutputProcess, TimestepEmbedder, TransformerEncoderLayer};
use s2m_core::ops::{self, LayerNorm, Linear};

/// A denoiser config (motion 129, max_len 5000, eps 1e-5, GELU).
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
    }
}

/// The tiny preset's shape (d 32, 2 heads, 2 layers, ff 64, prosody 16).
pub fn tiny_config() -> DenoiserConfig {
    denoiser_config(32, 2, 2, 64, 16)
}

/// The paper's denoiser (d 512, 4 heads, 8 layers, ff 1024, prosody 512).
pub fn paper_config() -> DenoiserConfig {
    denoiser_config(512, 4, 8, 1024, 512)
}

/// Deterministic standard normals from the portable generator.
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
        s2m_core::noise::normal(self.seed, self.k)
    }
    /// `[n]` normals × `scale`.
    pub fn a1(&mut self, n: usize, scale: f32) -> Array1<f32> {
        Array1::from_shape_fn(n, |_| self.normal() * scale)
    }
    /// `[r, c]` normals × `scale`.
    pub fn a2(&mut self, r: usize, c: usize, scale: f32) -> Array2<f32> {
        Array2::from_shape_fn((r, c), |_| self.normal() * scale)
    }
    /// A Linear(i, o) with weights ~ N(0, 1/i) and biases ~ N(0, 0.01).
    pub fn linear(&mut self, i: usize, o: usize) -> Linear {
        let sc = 1.0 / (i as f32).sqrt();
        Linear {
            weight: self.a2(o, i, sc),
            bias: self.a1(o, 0.1),
        }
    }
    /// A LayerNorm(d) with γ ≈ 1, β ≈ 0 (± 0.1), eps 1e-5.
    pub fn norm(&mut self, d: usize) -> LayerNorm {
        LayerNorm {
            weight: self.a1(d, 0.1).mapv(|v| 1.0 + v),
            bias: self.a1(d, 0.1),
            eps: 1e-5,
        }
    }
}

/// A random MDM of `cfg`, built directly into the struct (PyTorch-like init scales).
pub fn random_mdm(cfg: DenoiserConfig, seed: u64) -> Mdm {
    let mut r = Rng::new(seed);
    let (d, m, e, ff) = (cfg.latent_dim, cfg.motion_dim, cfg.prosody_dim, cfg.ff_size);
    let layers = (0..cfg.num_layers)
        .map(|_| TransformerEncoderLayer {
            self_attn: MultiheadAttention {
                in_proj_weight: r.a2(3 * d, d, 1.0 / (d as f32).sqrt()),
                in_proj_bias: r.a1(3 * d, 0.1),
                out_proj: r.linear(d, d),
                num_heads: cfg.num_heads,
            },
            linear1: r.linear(d, ff),
            linear2: r.linear(ff, d),
            norm1: r.norm(d),
            norm2: r.norm(d),
        })
        .collect();
    Mdm {
        input_process: InputProcess {
            pose_embedding: r.linear(m, d),
        },
        embed_timestep: TimestepEmbedder {
            time_embed_0: r.linear(d, d),
            time_embed_2: r.linear(d, d),
        },
        embed_prosody: r.linear(e, d),
        layers,
        output_process: OutputProcess {
            pose_final: r.linear(d, m),
        },
        pe: ops::positional_encoding(cfg.max_len, d),
        cfg,
    }
}
