//! CPU reference-path benches (criterion): the audio front end, the ECAPA-TDNN encoder at the
//! SeamlessExpressive base config, and one denoiser forward (batch 2 = cond + uncond, 300 frames)
//! at the tiny and the paper configs. Models get random weights from a fixed-seed generator.
//!
//! `cargo bench --bench cpu -- --warm-up-time 1 --measurement-time 5`

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use ndarray::{Array1, Array2, Array3};
use s2m_core::config::{DenoiserConfig, EcapaConfig};
use s2m_core::ecapa_tdnn::{AttentiveStatisticsPooling, EcapaTdnn, Res2NetBlock, SeBlock, SeRes2NetBlock, TdnnBlock};
use s2m_core::mdm::{InputProcess, Mdm, MultiheadAttention, OutputProcess, TimestepEmbedder, TransformerEncoderLayer};
use s2m_core::ops::{Conv1d, LayerNorm, Linear, positional_encoding};

/// SplitMix64-based uniform numbers in [-1, 1) (fixed seed; not the portable noise stream).
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> f32 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        ((z >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
    }
    fn vec1(&mut self, n: usize, scale: f32) -> Array1<f32> {
        Array1::from_shape_fn(n, |_| self.next() * scale)
    }
    fn linear(&mut self, i: usize, o: usize) -> Linear {
        let s = (1.0 / i as f32).sqrt();
        Linear {
            weight: Array2::from_shape_fn((o, i), |_| self.next() * s),
            bias: self.vec1(o, s),
        }
    }
    fn norm(&mut self, n: usize, eps: f64) -> LayerNorm {
        LayerNorm {
            weight: self.vec1(n, 0.1) + 1.0,
            bias: self.vec1(n, 0.1),
            eps,
        }
    }
    fn conv(&mut self, i: usize, o: usize, k: usize, d: usize) -> Conv1d {
        let s = (1.0 / (i * k) as f32).sqrt();
        Conv1d {
            weight: Array3::from_shape_fn((o, i, k), |_| self.next() * s),
            bias: self.vec1(o, s),
            dilation: d,
            padding: d * (k - 1) / 2,
        }
    }
    fn tdnn(&mut self, i: usize, o: usize, k: usize, d: usize, eps: f64) -> TdnnBlock {
        TdnnBlock {
            conv: self.conv(i, o, k, d),
            norm: self.norm(o, eps),
        }
    }
}

/// SeamlessExpressive's base ECAPA-TDNN (SPEC §2: 7,177,408 parameters).
fn ecapa_base_config() -> EcapaConfig {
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

fn random_ecapa(cfg: &EcapaConfig, rng: &mut Rng) -> EcapaTdnn {
    let (ch, k, d, eps) = (&cfg.channels, &cfg.kernel_sizes, &cfg.dilations, cfg.eps);
    let n = ch.len();
    let se_blocks = (1..n - 1)
        .map(|i| {
            let c = ch[i] / cfg.res2net_scale;
            SeRes2NetBlock {
                tdnn1: rng.tdnn(ch[i - 1], ch[i], 1, 1, eps),
                res2net_block: Res2NetBlock {
                    blocks: (0..cfg.res2net_scale - 1)
                        .map(|_| rng.tdnn(c, c, k[i], d[i], eps))
                        .collect(),
                    scale: cfg.res2net_scale,
                },
                tdnn2: rng.tdnn(ch[i], ch[i], 1, 1, eps),
                se_block: SeBlock {
                    conv1: rng.conv(ch[i], cfg.se_channels, 1, 1),
                    conv2: rng.conv(cfg.se_channels, ch[i], 1, 1),
                },
                shortcut: None,
            }
        })
        .collect();
    let c = ch[n - 1];
    EcapaTdnn {
        blocks0: rng.tdnn(cfg.input_dim, ch[0], k[0], d[0], eps),
        se_blocks,
        mfa: rng.tdnn(c, c, k[n - 1], d[n - 1], eps),
        asp: AttentiveStatisticsPooling {
            tdnn: rng.tdnn(3 * c, cfg.attention_channels, 1, 1, eps),
            conv: rng.conv(cfg.attention_channels, c, 1, 1),
            global_context: true,
            eps,
        },
        asp_norm: rng.norm(2 * c, eps),
        fc: rng.conv(2 * c, cfg.embed_dim, 1, 1),
        cfg: cfg.clone(),
    }
}

fn denoiser_config(d: usize, heads: usize, layers: usize, ff: usize, prosody: usize) -> DenoiserConfig {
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

fn random_mdm(cfg: &DenoiserConfig, rng: &mut Rng) -> Mdm {
    let (d, m, e) = (cfg.latent_dim, cfg.motion_dim, cfg.prosody_dim);
    let layers = (0..cfg.num_layers)
        .map(|_| {
            let s = (1.0 / d as f32).sqrt();
            TransformerEncoderLayer {
                self_attn: MultiheadAttention {
                    in_proj_weight: Array2::from_shape_fn((3 * d, d), |_| rng.next() * s),
                    in_proj_bias: rng.vec1(3 * d, s),
                    out_proj: rng.linear(d, d),
                    num_heads: cfg.num_heads,
                },
                linear1: rng.linear(d, cfg.ff_size),
                linear2: rng.linear(cfg.ff_size, d),
                norm1: rng.norm(d, cfg.layer_norm_eps),
                norm2: rng.norm(d, cfg.layer_norm_eps),
            }
        })
        .collect();
    Mdm {
        input_process: InputProcess {
            pose_embedding: rng.linear(m, d),
        },
        embed_timestep: TimestepEmbedder {
            time_embed_0: rng.linear(d, d),
            time_embed_2: rng.linear(d, d),
        },
        embed_prosody: rng.linear(e, d),
        layers,
        output_process: OutputProcess {
            pose_final: rng.linear(d, m),
        },
        pe: positional_encoding(cfg.max_len, d),
        cfg: cfg.clone(),
    }
}

/// Speech-like test audio: a gliding tone with a 4 Hz envelope plus a little noise, 16 kHz.
fn audio_16k(seconds: usize, rng: &mut Rng) -> Vec<f32> {
    (0..seconds * 16_000)
        .map(|i| {
            let t = i as f32 / 16_000.0;
            let f0 = 120.0 + 40.0 * (0.5 * t).sin();
            let env = 0.5 + 0.5 * (2.0 * std::f32::consts::PI * 4.0 * t).sin();
            0.3 * env * (2.0 * std::f32::consts::PI * f0 * t).sin() + 0.01 * rng.next()
        })
        .collect()
}

fn bench_fbank(c: &mut Criterion) {
    let mut rng = Rng(1);
    for secs in [10, 60] {
        let audio = audio_16k(secs, &mut rng);
        c.bench_function(&format!("fbank {secs} s (16 kHz)"), |b| {
            b.iter(|| {
                s2m_core::audio::fbank(black_box(&audio))
                    .map(|f| f.nrows())
                    .unwrap_or(0)
            })
        });
    }
}

fn bench_ecapa(c: &mut Criterion) {
    let mut rng = Rng(2);
    let cfg = ecapa_base_config();
    let enc = random_ecapa(&cfg, &mut rng);
    eprintln!("ECAPA base: {} parameters", enc.n_params());
    let frames = s2m_core::audio::num_frames(10 * 16_000);
    let x = Array2::from_shape_fn((frames, 80), |_| rng.next());
    let mut g = c.benchmark_group("ecapa");
    g.sample_size(10);
    g.bench_function(format!("base, 10 s ({frames} frames)"), |b| {
        b.iter(|| enc.forward(black_box(x.view())).map(|e| e[0]).unwrap_or(0.0))
    });
    g.finish();
}

fn bench_denoiser(c: &mut Criterion) {
    let mut rng = Rng(3);
    let mut g = c.benchmark_group("denoiser forward (batch 2, 300 frames)");
    g.sample_size(10);
    for (name, cfg) in [
        ("tiny d32 h2 l2 ff64", denoiser_config(32, 2, 2, 64, 16)),
        ("paper d512 h4 l8 ff1024", denoiser_config(512, 4, 8, 1024, 512)),
    ] {
        let mdm = random_mdm(&cfg, &mut rng);
        let x = Array3::from_shape_fn((2, 300, 129), |_| rng.next());
        let mut p = Array2::from_shape_fn((2, cfg.prosody_dim), |_| rng.next());
        p.row_mut(1).fill(0.0); // the null condition, as the CFG batch has it
        g.bench_function(name, |b| {
            b.iter(|| {
                mdm.forward(black_box(x.view()), 500, black_box(p.view()))
                    .map(|y| y[[0, 0, 0]])
                    .unwrap_or(0.0)
            })
        });
    }
    g.finish();
}

criterion_group!(benches, bench_fbank, bench_ecapa, bench_denoiser);
criterion_main!(benches);
