//! s2m-gpu tests, one binary: naga validation of every shader (no GPU needed), parameter
//! struct layouts, then kernel-by-kernel parity against `s2m_core::ops`, the whole denoiser
//! forward against `Mdm::forward`, full guided samples against `CpuSampler`, and the
//! traffic invariants of the sampling loop.
//!
//! GPU tests share one context (software adapters allowed, so lavapipe works) behind a mutex.
//! They are `#[ignore = "needs a GPU adapter …"]`, so a plain `cargo test` lists them as
//! ignored rather than passing them unrun; `-- --include-ignored` runs them, and then a missing
//! adapter is a failure. With `S2M_REQUIRE_GPU=1` (CI) the non-ignored
//! `gpu_tests_run_when_required` also fails when they were not asked for or no adapter exists.
//! Sizes are tiny: lavapipe runs ~1 GFLOP/s.

use std::sync::{Arc, Mutex, MutexGuard, OnceLock};

use ndarray::{Array2, Array3, ArrayView2, Axis, s};
use s2m_core::diffusion::{CpuSampler, Noise, SampleRequest, Sampler, SamplerKind, SpacedSchedule, Spacing, StepCoefs};
use s2m_core::mdm::Mdm;
use s2m_core::ops;
use s2m_core::testing::{
    Rng, Tolerance, assert_close, assert_nmse, assert_rel_l2, denoiser_config, diff, fixtures_dir,
    frame_denoiser_config, random_mdm,
};
use s2m_gpu::kernels::{Act, Kernel, StepParams};
use s2m_gpu::{AdapterPolicy, GpuContext, GpuDenoiser, GpuSampler, shaders};

// ---------------------------------------------------------------- no GPU needed

#[test]
fn every_shader_validates_with_naga() {
    use wgpu::naga;
    let mut sources: Vec<(&str, String)> = shaders::ALL.iter().map(|s| (s.file, s.source())).collect();
    sources.push(("shaders/math.wgsl", shaders::MATH.to_string()));
    for (file, src) in &sources {
        assert!(
            src.trim_start().starts_with("//"),
            "{file}: must open with a header comment"
        );
        let module = naga::front::wgsl::parse_str(src).unwrap_or_else(|e| panic!("{file}: {}", e.emit_to_string(src)));
        naga::valid::Validator::new(
            naga::valid::ValidationFlags::all(),
            naga::valid::Capabilities::default(),
        )
        .validate(&module)
        .unwrap_or_else(|e| panic!("{file}: {}", e.emit_to_string(src)));
    }
    // every file in shaders/ is registered
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shaders");
    for entry in std::fs::read_dir(&dir).unwrap() {
        let name = entry.unwrap().file_name().to_string_lossy().into_owned();
        if name.ends_with(".wgsl") {
            let file = format!("shaders/{name}");
            assert!(
                sources.iter().any(|(f, _)| *f == file),
                "{file} is not registered in s2m_gpu::shaders"
            );
        }
    }
}

/// `(name, byte offset, WGSL scalar type)` of each field of a `#[repr(C)]` parameter struct,
/// in declaration order. Each listed type is checked against the field's real type at compile
/// time; the test checks the list covers the whole struct.
macro_rules! rust_fields {
    ($t:ty { $($f:ident: $ty:ident),* $(,)? }) => {{
        let v = <$t>::default();
        vec![$({
            let _: $ty = v.$f;
            (stringify!($f).to_string(), std::mem::offset_of!($t, $f), stringify!($ty).to_string())
        }),*]
    }};
}

type Fields = Vec<(String, usize, String)>;

/// The members of WGSL struct `name` in `src` as naga lays them out: `(name, offset, type)`,
/// and the struct's size.
fn wgsl_fields(file: &str, src: &str, name: &str) -> (Fields, usize) {
    use wgpu::naga;
    let module = naga::front::wgsl::parse_str(src).unwrap_or_else(|e| panic!("{file}: {}", e.emit_to_string(src)));
    let mut layouter = naga::proc::Layouter::default();
    layouter.update(module.to_ctx()).unwrap();
    let (h, ty) = module
        .types
        .iter()
        .find(|(_, t)| t.name.as_deref() == Some(name))
        .unwrap_or_else(|| panic!("{file}: no struct {name}"));
    let naga::TypeInner::Struct { members, .. } = &ty.inner else {
        panic!("{file}: {name} is not a struct")
    };
    let fields = members
        .iter()
        .map(|m| {
            let ty = match module.types[m.ty].inner {
                naga::TypeInner::Scalar(naga::Scalar { kind, width: 4 }) => match kind {
                    naga::ScalarKind::Uint => "u32",
                    naga::ScalarKind::Sint => "i32",
                    naga::ScalarKind::Float => "f32",
                    k => panic!("{file}: {name}: unexpected scalar kind {k:?}"),
                },
                ref other => panic!("{file}: {name}: member type {other:?} is not a 4-byte scalar"),
            };
            (m.name.clone().unwrap_or_default(), m.offset as usize, ty.to_string())
        })
        .collect();
    (fields, layouter[h].size as usize)
}

/// Every uniform parameter struct: the same fields, in the same order, at the same byte offsets
/// with the same scalar types in Rust (`#[repr(C)]`) and in WGSL (naga's layout), and the same
/// size. (A size check alone passes two swapped fields.)
#[test]
fn parameter_structs_match_wgsl_layout() {
    use s2m_gpu::kernels::*;
    let cases: Vec<(&shaders::Shader, &str, Fields, usize)> = vec![
        (
            &shaders::MATMUL,
            "MatmulParams",
            rust_fields!(MatmulParams {
                m: u32,
                n: u32,
                k: u32,
                _pad: u32
            }),
            size_of::<MatmulParams>(),
        ),
        (
            &shaders::ATTENTION,
            "AttentionParams",
            rust_fields!(AttentionParams {
                seqs: u32,
                len: u32,
                heads: u32,
                head_dim: u32,
                scale: f32,
                window: u32,
                _pad1: u32,
                _pad2: u32,
            }),
            size_of::<AttentionParams>(),
        ),
        (
            &shaders::LAYERNORM,
            "LayerNormParams",
            rust_fields!(LayerNormParams {
                rows: u32,
                d: u32,
                eps: f32,
                _pad: u32
            }),
            size_of::<LayerNormParams>(),
        ),
        (
            &shaders::EMBED,
            "EmbedParams",
            rust_fields!(EmbedParams {
                seqs: u32,
                batch: u32,
                frames: u32,
                d: u32
            }),
            size_of::<EmbedParams>(),
        ),
        (
            &shaders::STEP,
            "StepParams",
            rust_fields!(StepParams {
                kind: u32,
                guided: u32,
                batch: u32,
                frames: u32,
                dim: u32,
                guidance: f32,
                c0: f32,
                c1: f32,
                c2: f32,
                c3: f32,
                c4: f32,
                step: u32,
            }),
            size_of::<StepParams>(),
        ),
        (
            &shaders::ACTIVATIONS,
            "ElementwiseParams",
            rust_fields!(ElementwiseParams {
                len: u32,
                _pad0: u32,
                _pad1: u32,
                _pad2: u32
            }),
            size_of::<ElementwiseParams>(),
        ),
        (
            &shaders::PEAK,
            "PeakParams",
            rust_fields!(PeakParams {
                iters: u32,
                _pad0: u32,
                _pad1: u32,
                _pad2: u32
            }),
            size_of::<PeakParams>(),
        ),
    ];
    for (shader, name, rust, rust_size) in cases {
        // the list names every Rust field: 4-byte fields, no gap, to the end of the struct
        assert_eq!(4 * rust.len(), rust_size, "{name}: the test lists every Rust field");
        let (wgsl, wgsl_size) = wgsl_fields(shader.file, &shader.source(), name);
        assert_eq!(
            wgsl, rust,
            "{name}: WGSL (left) vs Rust (right) fields as (name, offset, type)"
        );
        assert_eq!(wgsl_size, rust_size, "{name}: WGSL size vs Rust size_of");
        assert_eq!(rust_size % 16, 0, "{name}: uniform structs are padded to 16 bytes");
    }
}

// ---------------------------------------------------------------- GPU harness

static GPU: OnceLock<Result<Arc<GpuContext>, String>> = OnceLock::new();
static SERIAL: Mutex<()> = Mutex::new(());

/// The shared context and the serialisation guard. The GPU tests are `#[ignore]`d (a run
/// without an adapter shows them as ignored, not as passed); run with `--include-ignored`, a
/// missing adapter fails them.
fn gpu(test: &str) -> (MutexGuard<'static, ()>, Arc<GpuContext>) {
    let _ = env_logger::builder().is_test(true).try_init();
    let guard = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let ctx = GPU.get_or_init(|| {
        GpuContext::new(AdapterPolicy::AllowSoftware)
            .map(Arc::new)
            .map_err(|e| e.to_string())
    });
    match ctx {
        Ok(c) => (guard, Arc::clone(c)),
        Err(e) => panic!("{test}: no GPU adapter ({e}); GPU tests need one when run"),
    }
}

/// Not ignored: with `S2M_REQUIRE_GPU=1` (CI) this binary must run its GPU tests and an adapter
/// must exist (the shared check, `testing::gpu_tests_run_when_required`).
#[test]
fn gpu_tests_run_when_required() {
    s2m_core::testing::gpu_tests_run_when_required(|| {
        GpuContext::new(AdapterPolicy::AllowSoftware)
            .map(drop)
            .map_err(|e| e.to_string())
    });
}

/// GPU-vs-CPU regression bar per op and per forward (NMSE). SPEC §9's bar, 1e-7, is the
/// contract, but it is too loose to catch a kernel that is wrong-but-close: a tanh-approximated
/// GELU in the FFN passes it. The kernels differ from the CPU path only in f32 summation order
/// (and the CPU's f64 LayerNorm statistics): lavapipe measures ≤ 1.3e-13 per op and ≤ 1e-13 per
/// forward, and hardware GPUs' exp/erf are within a few ulp, so 1e-11 keeps two orders of margin.
const OP_BAR: f64 = 1e-11;

/// GPU-vs-CPU regression bar for whole guided samples (NMSE). SPEC §9's contract is 1e-6;
/// lavapipe measures ≤ 2.2e-12 (DDIM-10 with CFG 2.5; DDPM-50 1.1e-12): the loop compounds the
/// per-step rounding. With frame features ≤ 3.0e-11 (DDPM-50, CFG 2.5, features of unit scale):
/// the frame embedding's own matmul rounding (GPU and CPU sum in other orders) enters every
/// step; with zero features (the embedding is then exactly the bias on both) it is 3.3e-12.
const SAMPLE_BAR: f64 = 1e-10;

/// [`assert_nmse`] that also prints the measured NMSE and max abs error (for the report).
#[track_caller]
fn nmse_bar(name: &str, got: &[f32], want: &[f32], shape: &[usize], bar: f64) {
    let d = diff(got, want);
    eprintln!(
        "{name}: nmse {:.2e} (bar {bar:.0e}), rel L2 {:.2e}, max abs {:.2e}",
        d.nmse, d.rel_l2, d.max_abs
    );
    assert_nmse(name, got, want, shape, bar);
}

/// [`nmse_bar`] on two arrays of one shape.
#[track_caller]
fn nmse_arrays<D: ndarray::Dimension>(
    name: &str,
    got: &ndarray::Array<f32, D>,
    want: &ndarray::Array<f32, D>,
    bar: f64,
) {
    assert_eq!(got.shape(), want.shape(), "{name}: shape");
    nmse_bar(
        name,
        got.as_slice().unwrap(),
        want.as_slice().unwrap(),
        want.shape(),
        bar,
    );
}

/// The cosine T = 1000 schedule respaced by a spacing string ("ddim10", "50").
fn schedule(spec: &str) -> SpacedSchedule {
    SpacedSchedule::new(1000, &Spacing::parse(spec).unwrap()).unwrap()
}

fn flat<D: ndarray::Dimension>(a: &ndarray::Array<f32, D>) -> Vec<f32> {
    a.iter().copied().collect()
}

// ---------------------------------------------------------------- kernels

#[test]
#[ignore = "needs a GPU adapter (run with --include-ignored)"]
fn matmul_matches_linear_on_ragged_shapes() {
    let (_g, ctx) = gpu("matmul_matches_linear_on_ragged_shapes");
    let mut r = Rng::new(1);
    // (m, in, out): single elements, shapes below / above / not multiples of the 64×64×16 tile;
    // in % 4 == 0 takes the vec4-x variant (16, 32, 20: a partial last k slab), the rest the
    // scalar one; out % 4 != 0 exercises w's zero-padded rows (7, 129, 3, 65)
    for &(m, k, n) in &[
        (1, 1, 1),
        (3, 5, 7),
        (64, 16, 64),
        (65, 17, 129),
        (130, 33, 3),
        (13, 129, 32),
        (1, 32, 96),
        (33, 20, 65),
    ] {
        let x = r.a2(m, k, 1.0);
        let lin = r.linear(k, n);
        let want = lin.forward(x.view());
        let got = s2m_gpu::ops::linear(&ctx, x.view(), lin.weight.view(), lin.bias.view(), Act::None).unwrap();
        // NMSE ≤ OP_BAR; f32 dot products in a different order give ~1e-14
        nmse_arrays(&format!("matmul {m}x{k}x{n}"), &got, &want, OP_BAR);
    }
}

#[test]
#[ignore = "needs a GPU adapter (run with --include-ignored)"]
fn matmul_epilogues_match_cpu_activations() {
    let (_g, ctx) = gpu("matmul_epilogues_match_cpu_activations");
    let mut r = Rng::new(2);
    let (m, k, n) = (37, 24, 70);
    let x = r.a2(m, k, 1.5);
    let lin = r.linear(k, n);
    let pre = lin.forward(x.view());
    for (act, f) in [(Act::Gelu, ops::gelu as fn(f32) -> f32), (Act::Silu, ops::silu)] {
        let want = pre.mapv(f);
        let got = s2m_gpu::ops::linear(&ctx, x.view(), lin.weight.view(), lin.bias.view(), act).unwrap();
        // NMSE ≤ OP_BAR
        nmse_arrays(&format!("matmul+{act:?}"), &got, &want, OP_BAR);
    }
}

#[test]
#[ignore = "needs a GPU adapter (run with --include-ignored)"]
fn erf_and_gelu_match_libm() {
    let (_g, ctx) = gpu("erf_and_gelu_match_libm");
    let xs: Vec<f32> = (0..=24_000).map(|i| -12.0 + i as f32 * 1e-3).collect();
    let erf = s2m_gpu::ops::elementwise(&ctx, Kernel::Erf, &xs).unwrap();
    let want: Vec<f32> = xs.iter().map(|&x| libm::erf(x as f64) as f32).collect();
    // max |erf error| ≤ 3e-7 absolute (fit error 1.6e-9; the rest is f32 rounding near ±1,
    // where an ulp is 6e-8, and the device's exp)
    let d = diff(&erf, &want);
    eprintln!("erf vs libm: max abs {:.2e}", d.max_abs);
    assert_close("erf", &erf, &want, &[xs.len()], Tolerance::abs(3e-7));
    let gelu = s2m_gpu::ops::elementwise(&ctx, Kernel::Gelu, &xs).unwrap();
    // Accurate reference: x/2 · erfc(-x/√2) in f64. (ops::gelu's 1 + erf(x/√2) cancels for
    // x < -5 — in f64 as in PyTorch — so it is only ~1e-16 accurate in absolute terms there.)
    let exact: Vec<f32> = xs
        .iter()
        .map(|&x| (0.5 * x as f64 * libm::erfc(-(x as f64) * std::f64::consts::FRAC_1_SQRT_2)) as f32)
        .collect();
    let d = diff(&gelu, &exact);
    let rel = gelu
        .iter()
        .zip(&exact)
        .filter(|(_, w)| w.abs() > 1e-30)
        .map(|(g, w)| ((g - w) / w).abs())
        .fold(0f32, f32::max);
    eprintln!("gelu vs libm erfc form: max abs {:.2e}, max rel {rel:.2e}", d.max_abs);
    // GELU: |err| ≤ 5e-7 + 4e-6·|gelu| — half an ulp at |x| = 12 (4.8e-7), plus the erfc
    // tail's relative error, dominated by the device exp (a few ulp; 3 + 2|x| ulp allowed by
    // Vulkan); measured max rel on lavapipe printed above
    assert_close("gelu", &gelu, &exact, &[xs.len()], Tolerance { abs: 5e-7, rel: 4e-6 });
    let want: Vec<f32> = xs.iter().map(|&x| ops::gelu(x)).collect();
    // against the CPU path's own GELU: NMSE ≤ 1e-12 (far under the 1e-7 per-op bar)
    nmse_bar("gelu vs ops::gelu", &gelu, &want, &[xs.len()], 1e-12);
    let silu = s2m_gpu::ops::elementwise(&ctx, Kernel::Silu, &xs).unwrap();
    let want: Vec<f32> = xs.iter().map(|&x| ops::silu(x)).collect();
    // SiLU in the CPU's exact form; only exp differs (a few ulp)
    assert_close("silu", &silu, &want, &[xs.len()], Tolerance { abs: 1e-7, rel: 1e-6 });
}

#[test]
#[ignore = "needs a GPU adapter (run with --include-ignored)"]
fn attention_matches_cpu_for_ragged_lengths() {
    let (_g, ctx) = gpu("attention_matches_cpu_for_ragged_lengths");
    let mut r = Rng::new(3);
    // (seqs, len, heads, head_dim, attn_window): lengths below, at and above the 64-key chunk
    // (the resident kernel), and two above ATTENTION_MAX_RESIDENT = 2048 (the online kernel: a
    // partial last chunk, and an exact multiple of 64); each with full attention and banded
    // (windows narrower than a 64-key chunk, so the online kernel meets chunks whose keys are
    // all cut)
    for &(seqs, len, heads, hd) in &[
        (1, 1, 1, 4),
        (2, 7, 2, 16),
        (3, 64, 1, 8),
        (2, 130, 4, 12),
        (1, 70, 2, 128),
        (1, 2049, 1, 4),
        (2, 2112, 1, 8),
    ] {
        for window in [0, 3, 40] {
            let d = heads * hd;
            let qkv = r.a2(seqs * len, 3 * d, 1.0);
            let mut want = Array2::<f32>::zeros((seqs * len, d));
            for sq in 0..seqs {
                let rows = sq * len..(sq + 1) * len;
                let q = qkv.slice(s![rows.clone(), 0..d]);
                let k = qkv.slice(s![rows.clone(), d..2 * d]);
                let v = qkv.slice(s![rows.clone(), 2 * d..3 * d]);
                want.slice_mut(s![rows, ..])
                    .assign(&ops::attention(q, k, v, heads, window));
            }
            let got = s2m_gpu::ops::attention(&ctx, qkv.view(), seqs, heads, window).unwrap();
            // NMSE ≤ OP_BAR; both kernels sum in another order than the CPU, ≤ 8e-13 in practice
            let name = format!("attention s{seqs} l{len} h{heads}x{hd} window {window}");
            nmse_arrays(&name, &got, &want, OP_BAR);
        }
    }
}

#[test]
#[ignore = "needs a GPU adapter (run with --include-ignored)"]
fn layer_norm_residual_matches_cpu() {
    let (_g, ctx) = gpu("layer_norm_residual_matches_cpu");
    let mut r = Rng::new(4);
    for &(rows, d) in &[(1, 1), (3, 7), (50, 32), (9, 200), (2, 512)] {
        let a = r.a2(rows, d, 2.0).mapv(|v| v + 3.0); // offset mean: tests the two-pass variance
        let res = r.a2(rows, d, 1.0);
        let n = r.norm(d, 1e-5);
        let mut want = &a + &res;
        n.forward_inplace(want.view_mut());
        let got = s2m_gpu::ops::layer_norm_residual(&ctx, a.view(), res.view(), n.weight.view(), n.bias.view(), 1e-5)
            .unwrap();
        // NMSE ≤ OP_BAR; f32 statistics vs the CPU's f64
        nmse_arrays(&format!("layernorm {rows}x{d}"), &got, &want, OP_BAR);
    }
}

#[test]
#[ignore = "needs a GPU adapter (run with --include-ignored)"]
fn step_kernel_mirrors_core_step() {
    let (_g, ctx) = gpu("step_kernel_mirrors_core_step");
    let mut r = Rng::new(5);
    let (batch, frames, dim) = (2usize, 5usize, 129usize);
    let per = frames * dim;
    let sched = schedule("ddim10");
    let ddpm = schedule("50");
    for (guided, kind, sch, j) in [
        (true, SamplerKind::Ddim { eta: 0.0 }, &sched, 7),
        (true, SamplerKind::Ddim { eta: 0.5 }, &sched, 3),
        (false, SamplerKind::Ddim { eta: 1.0 }, &sched, 0),
        (true, SamplerKind::Ddpm, &ddpm, 20),
        (false, SamplerKind::Ddpm, &ddpm, 0),
    ] {
        let seqs = if guided { 2 * batch } else { batch };
        let x0 = r.a3(seqs, frames + 1, dim, 1.0);
        let z = r.a3(batch, frames, dim, 1.0);
        let x = r.a3(batch, frames, dim, 1.0);
        let c: StepCoefs = s2m_core::diffusion::coefs(sch, kind, j);
        let p = StepParams::new(&c, guided, 2.5, batch, frames, dim);
        let got = s2m_gpu::ops::step(&ctx, &p, &flat(&x0), &flat(&z), &flat(&x)).unwrap();
        let mut want = vec![0f32; batch * per];
        let mut g = vec![0f32; per];
        for b in 0..batch {
            let cond = flat(&x0.slice(s![b, 1.., ..]).to_owned());
            let pred = if guided {
                let unc = flat(&x0.slice(s![batch + b, 1.., ..]).to_owned());
                s2m_core::diffusion::cfg(&unc, &cond, 2.5, &mut g);
                g.clone()
            } else {
                cond
            };
            let xb = flat(&x.index_axis(Axis(0), b).to_owned());
            let zb = flat(&z.index_axis(Axis(0), b).to_owned());
            s2m_core::diffusion::apply(&c, &pred, &xb, &zb, &mut want[b * per..(b + 1) * per]);
        }
        // same f32 scalars and operation order: only possible FMA contraction differs, so
        // NMSE ≤ 1e-12 (well under the 1e-7 per-op bar)
        nmse_bar(
            &format!("step {kind:?} guided={guided} j={j}"),
            &got,
            &want,
            &[batch, frames, dim],
            1e-12,
        );
    }
}

// ---------------------------------------------------------------- denoiser and samples

#[test]
#[ignore = "needs a GPU adapter (run with --include-ignored)"]
fn denoiser_forward_matches_mdm() {
    let (_g, ctx) = gpu("denoiser_forward_matches_mdm");
    // (d, heads, layers, ff, E, batch, frames): ragged everything; 70 frames = 71 keys (> 64);
    // d 128 with ONE head of 128 and 300 frames (the paper's 10 s window): the widest head and
    // the longest key loop the kernels see, at a size lavapipe runs in about a second.
    let cases = [
        (32, 2, 2, 64, 16, 2, 12),
        (48, 3, 1, 80, 12, 1, 70),
        (128, 1, 1, 256, 32, 1, 300),
    ];
    for (i, &(d, heads, layers, ff, e, b, n)) in cases.iter().enumerate() {
        let mdm = random_mdm(denoiser_config(d, heads, layers, ff, e), 10 + i as u64);
        let mut r = Rng::new(20 + i as u64);
        let x_t = r.a3(b, n, 129, 1.0);
        let mut prosody = r.a2(b, e, 0.3);
        prosody.row_mut(b - 1).fill(0.0); // a null-condition row
        let mut gpu_den = GpuDenoiser::new(Arc::clone(&ctx), &mdm).unwrap();
        for t in [0usize, 517, 999] {
            let want = mdm.forward(x_t.view(), t, prosody.view()).unwrap();
            let got = gpu_den.forward(x_t.view(), t, prosody.view()).unwrap();
            // NMSE ≤ OP_BAR, held by the whole forward
            let name = format!("forward d{d} h{heads} n{n} t{t}");
            nmse_arrays(&name, &got, &want, OP_BAR);
        }
    }
}

struct SampleCase {
    name: &'static str,
    spacing: &'static str,
    kind: SamplerKind,
    guidance: f32,
    batch: usize,
}

/// DDIM (η = 0) with CFG 2.5: the request most loop tests use.
fn ddim_cfg_request<'a>(
    prosody: ArrayView2<'a, f32>,
    frames: usize,
    schedule: &'a SpacedSchedule,
    noise: &'a Noise,
) -> SampleRequest<'a> {
    SampleRequest {
        prosody,
        frames,
        schedule,
        kind: SamplerKind::Ddim { eta: 0.0 },
        guidance: 2.5,
        noise,
        inpaint: None,
        observer: None,
        frame_features: None,
    }
}

/// One request through `gpu_s` and through [`CpuSampler`]: the samples must agree.
#[track_caller]
fn check_sample(gpu_s: &mut GpuSampler, mdm: &Mdm, name: &str, req: &SampleRequest) {
    let want = CpuSampler::new(mdm).sample(req).unwrap();
    let got = gpu_s.sample(req).unwrap();
    // NMSE ≤ SAMPLE_BAR (SPEC §9's contract is 1e-6; see SAMPLE_BAR)
    nmse_arrays(name, &got, &want, SAMPLE_BAR);
}

fn compare_samples(ctx: &Arc<GpuContext>, mdm: &Mdm, frames: usize, cases: &[SampleCase]) {
    let mut gpu_s = GpuSampler::new(Arc::clone(ctx), mdm).unwrap();
    let mut r = Rng::new(30);
    for c in cases {
        let sched = schedule(c.spacing);
        let prosody = r.a2(c.batch, mdm.cfg.prosody_dim, 0.3);
        let noise = Noise::from_seed(42);
        let req = SampleRequest {
            kind: c.kind,
            guidance: c.guidance,
            ..ddim_cfg_request(prosody.view(), frames, &sched, &noise)
        };
        check_sample(&mut gpu_s, mdm, c.name, &req);
    }
}

#[test]
#[ignore = "needs a GPU adapter (run with --include-ignored)"]
fn guided_samples_match_cpu_sampler() {
    let (_g, ctx) = gpu("guided_samples_match_cpu_sampler");
    let mdm = random_mdm(denoiser_config(32, 2, 2, 64, 16), 7);
    let cases = [
        SampleCase {
            name: "ddim10 eta0 cfg2.5",
            spacing: "ddim10",
            kind: SamplerKind::Ddim { eta: 0.0 },
            guidance: 2.5,
            batch: 2,
        },
        SampleCase {
            name: "ddpm50 cfg2.5",
            spacing: "50",
            kind: SamplerKind::Ddpm,
            guidance: 2.5,
            batch: 1,
        },
        SampleCase {
            name: "ddim10 eta0.5 no-cfg",
            spacing: "ddim10",
            kind: SamplerKind::Ddim { eta: 0.5 },
            guidance: 1.0,
            batch: 2,
        },
    ];
    compare_samples(&ctx, &mdm, 12, &cases);
}

#[test]
#[ignore = "needs a GPU adapter (run with --include-ignored)"]
fn sampling_loop_traffic_invariants() {
    let (_g, ctx) = gpu("sampling_loop_traffic_invariants");
    let mdm = random_mdm(denoiser_config(32, 2, 1, 64, 16), 8);
    let mut s = GpuSampler::new(Arc::clone(&ctx), &mdm).unwrap();
    let sched = schedule("ddim10");
    let mut r = Rng::new(9);
    let noise = Noise::from_seed(3);
    let mut run = |batch: usize, frames: usize| {
        let prosody = r.a2(batch, 16, 0.3);
        let x = s
            .sample(&ddim_cfg_request(prosody.view(), frames, &sched, &noise))
            .unwrap();
        assert_eq!(x.shape(), &[batch, frames, 129]);
        s.last_stats()
    };
    // ARCHITECTURE "GPU sampling loop": exactly one submit per step, nothing read back until
    // the single final readback. (Equalities: zero submits, a step folded into another or a
    // step's work never submitted must fail.)
    let st = run(2, 12);
    assert_eq!(st.steps, 10, "{st:?}");
    assert_eq!(st.submits, st.steps as u64, "one submit per step: {st:?}");
    assert_eq!(st.max_submits_per_step, 1, "{st:?}");
    assert_eq!(st.bytes_read_back_in_loop, 0, "{st:?}");
    assert_eq!(st.readbacks, 1, "{st:?}");
    // The sample and the step kernel's overflow slot (step.wgsl), in that one readback.
    assert_eq!(st.bytes_read_back, (2 * 12 * 129 * 4 + 4) as u64, "{st:?}");
    assert!(st.allocated);
    // same shape, and a smaller one: no re-allocation; a larger one: re-allocation
    assert!(!run(2, 12).allocated);
    assert!(!run(1, 5).allocated);
    assert!(run(2, 20).allocated);

    // Unguided then guided at the same batch × frames: x is the same size but the forward now
    // runs 2B sequences, so every activation buffer but x/z must grow.
    let mut s = GpuSampler::new(Arc::clone(&ctx), &mdm).unwrap();
    let prosody = Rng::new(10).a2(2, 16, 0.3);
    let mut req = ddim_cfg_request(prosody.view(), 12, &sched, &noise);
    req.guidance = 1.0;
    s.sample(&req).unwrap();
    assert!(s.last_stats().allocated);
    req.guidance = 2.5;
    let want = CpuSampler::new(&mdm).sample(&req).unwrap();
    let got = s.sample(&req).unwrap();
    assert!(s.last_stats().allocated, "{:?}", s.last_stats());
    // NMSE ≤ SAMPLE_BAR (1e-10; measured 1.2e-12)
    nmse_arrays("guided after unguided", &got, &want, SAMPLE_BAR);
}

#[test]
#[ignore = "needs a GPU adapter (run with --include-ignored)"]
fn smaller_then_larger_requests_stay_correct() {
    let (_g, ctx) = gpu("smaller_then_larger_requests_stay_correct");
    let mdm = random_mdm(denoiser_config(32, 2, 1, 64, 16), 11);
    let mut gpu_s = GpuSampler::new(Arc::clone(&ctx), &mdm).unwrap();
    let sched = schedule("ddim10");
    // one sampler across shapes: 12 frames, then 5 (reusing buffers), then 17 (growing);
    // (frames, prosody seed, noise seed)
    for (frames, prosody_seed, noise_seed) in [(12usize, 30u64, 42u64), (5, 5, 1), (17, 17, 1)] {
        let prosody = Rng::new(prosody_seed).a2(1, 16, 0.3);
        let noise = Noise::from_seed(noise_seed);
        let req = ddim_cfg_request(prosody.view(), frames, &sched, &noise);
        check_sample(&mut gpu_s, &mdm, &format!("reused sampler, {frames} frames"), &req);
    }
}

#[test]
#[ignore = "needs a GPU adapter (run with --include-ignored)"]
fn bad_requests_are_errors_not_panics() {
    let (_g, ctx) = gpu("bad_requests_are_errors_not_panics");
    let mdm = random_mdm(denoiser_config(32, 2, 1, 64, 16), 12);
    let mut s = GpuSampler::new(Arc::clone(&ctx), &mdm).unwrap();
    let sched = schedule("ddim10");
    let noise = Noise::from_seed(0);
    let prosody = Array2::<f32>::zeros((1, 15)); // wrong E
    let req = SampleRequest {
        kind: SamplerKind::Ddpm,
        ..ddim_cfg_request(prosody.view(), 4, &sched, &noise)
    };
    let e = s.sample(&req).unwrap_err();
    assert!(e.to_string().contains("prosody"), "{e}");
    let prosody = Array2::<f32>::zeros((1, 16));
    let req = SampleRequest {
        prosody: prosody.view(),
        frames: 5000,
        ..req
    };
    assert!(s.sample(&req).is_err());
    let mut den = GpuDenoiser::new(Arc::clone(&ctx), &mdm).unwrap();
    let x = Array3::<f32>::zeros((1, 3, 128));
    assert!(den.forward(x.view(), 0, prosody.view()).is_err());
    // oversized head width is refused at upload
    let wide = random_mdm(denoiser_config(512, 1, 1, 8, 4), 13);
    assert!(GpuDenoiser::new(Arc::clone(&ctx), &wide).is_err());
}

// ---------------------------------------------------------------- frame features (ours)

/// A random model with frame features (`embed_frames`, Linear(frame_dim, d)): "energy" (2
/// values a frame) or "mfa+energy" (here a 48-channel encoder's 48 + 2).
fn frame_mdm(d: usize, heads: usize, layers: usize, kind: &str, seed: u64) -> Mdm {
    let frame_dim = if kind == "energy" { 2 } else { 50 };
    let mdm = random_mdm(
        frame_denoiser_config(d, heads, layers, 2 * d, 16, kind, frame_dim),
        seed,
    );
    assert!(mdm.embed_frames.is_some());
    mdm
}

#[test]
#[ignore = "needs a GPU adapter (run with --include-ignored)"]
fn frame_feature_forward_matches_mdm() {
    let (_g, ctx) = gpu("frame_feature_forward_matches_mdm");
    // (d, heads, layers, kind, batch, frames): both feature sets; 70 frames = 71 keys (> 64);
    // the last sequence of each batch is a null one (zero prosody, zero features: its frames
    // get embed_frames.bias)
    let cases = [(32, 2, 2, "energy", 2, 12), (48, 3, 1, "mfa+energy", 3, 70)];
    for (i, &(d, heads, layers, kind, b, n)) in cases.iter().enumerate() {
        let mdm = frame_mdm(d, heads, layers, kind, 40 + i as u64);
        let fd = mdm.cfg.frame_dim;
        let mut r = Rng::new(50 + i as u64);
        let x_t = r.a3(b, n, 129, 1.0);
        let mut prosody = r.a2(b, 16, 0.3);
        prosody.row_mut(b - 1).fill(0.0);
        let mut feats = r.a3(b, n, fd, 1.0);
        feats.index_axis_mut(Axis(0), b - 1).fill(0.0);
        let femb = mdm.frame_embedding(feats.view()).unwrap();
        let mut den = GpuDenoiser::new(Arc::clone(&ctx), &mdm).unwrap();
        for t in [0usize, 517, 999] {
            let want = mdm
                .forward_with_frames(x_t.view(), t, prosody.view(), Some(femb.view()))
                .unwrap();
            let got = den
                .forward_with_frame_features(x_t.view(), t, prosody.view(), Some(feats.view()))
                .unwrap();
            // NMSE ≤ OP_BAR, as the forward without frame features
            nmse_arrays(&format!("frame forward {kind} d{d} n{n} t{t}"), &got, &want, OP_BAR);
        }
        // The features reach the output: other features give another x0̂ (far beyond the bar).
        let other = r.a3(b, n, fd, 1.0);
        let moved = den
            .forward_with_frame_features(x_t.view(), 517, prosody.view(), Some(other.view()))
            .unwrap();
        let base = den
            .forward_with_frame_features(x_t.view(), 517, prosody.view(), Some(feats.view()))
            .unwrap();
        let d = diff(moved.as_slice().unwrap(), base.as_slice().unwrap());
        assert!(d.nmse > 1e-4, "{kind}: the frame features do not move x0̂: {d:?}");
        // A frame model needs its features, of the right shape.
        let e = den.forward(x_t.view(), 517, prosody.view()).unwrap_err();
        assert!(e.to_string().contains("none given"), "{e}");
        let short = r.a3(b, n, fd - 1, 1.0);
        let e = den
            .forward_with_frame_features(x_t.view(), 517, prosody.view(), Some(short.view()))
            .unwrap_err();
        assert!(e.to_string().contains(&format!("expected [{b}, {n}, {fd}]")), "{e}");
    }
    // ... and a model without them takes none.
    let mdm = random_mdm(denoiser_config(32, 2, 1, 64, 16), 45);
    let mut den = GpuDenoiser::new(Arc::clone(&ctx), &mdm).unwrap();
    let (x_t, prosody, feats) = (
        Array3::<f32>::zeros((1, 4, 129)),
        Array2::<f32>::zeros((1, 16)),
        Array3::<f32>::zeros((1, 4, 2)),
    );
    let e = den
        .forward_with_frame_features(x_t.view(), 0, prosody.view(), Some(feats.view()))
        .unwrap_err();
    assert!(e.to_string().contains("takes none"), "{e}");
}

#[test]
#[ignore = "needs a GPU adapter (run with --include-ignored)"]
fn frame_feature_samples_match_cpu_sampler() {
    let (_g, ctx) = gpu("frame_feature_samples_match_cpu_sampler");
    // Guided runs put the frame embedding on the conditional sequences and embed_frames.bias on
    // the unconditional ones (the device computes the first once per call, the kernel reads the
    // second); the unguided one has no unconditional half.
    let cases = [
        SampleCase {
            name: "frames ddim10 eta0 cfg2.5",
            spacing: "ddim10",
            kind: SamplerKind::Ddim { eta: 0.0 },
            guidance: 2.5,
            batch: 2,
        },
        SampleCase {
            name: "frames ddpm50 cfg2.5",
            spacing: "50",
            kind: SamplerKind::Ddpm,
            guidance: 2.5,
            batch: 1,
        },
        SampleCase {
            name: "frames ddim10 eta0.5 no-cfg",
            spacing: "ddim10",
            kind: SamplerKind::Ddim { eta: 0.5 },
            guidance: 1.0,
            batch: 2,
        },
    ];
    for (kind, frames, seed) in [("mfa+energy", 12, 60u64), ("energy", 17, 61)] {
        let mdm = frame_mdm(32, 2, 2, kind, seed);
        let mut gpu_s = GpuSampler::new(Arc::clone(&ctx), &mdm).unwrap();
        let mut r = Rng::new(seed + 10);
        for c in &cases {
            let sched = schedule(c.spacing);
            let prosody = r.a2(c.batch, 16, 0.3);
            let feats = r.a3(c.batch, frames, mdm.cfg.frame_dim, 1.0);
            let noise = Noise::from_seed(42);
            let req = SampleRequest {
                kind: c.kind,
                guidance: c.guidance,
                frame_features: Some(feats.view()),
                ..ddim_cfg_request(prosody.view(), frames, &sched, &noise)
            };
            check_sample(&mut gpu_s, &mdm, &format!("{} ({kind})", c.name), &req);
        }
        // A frame model's request without features, or with the wrong shape, is an error.
        let (sched, noise, prosody) = (schedule("ddim10"), Noise::from_seed(0), Array2::<f32>::zeros((1, 16)));
        let req = ddim_cfg_request(prosody.view(), frames, &sched, &noise);
        let e = gpu_s.sample(&req).unwrap_err();
        assert!(e.to_string().contains("conditioned on frame features"), "{e}");
        let short = Array3::<f32>::zeros((1, frames - 1, mdm.cfg.frame_dim));
        let req = SampleRequest {
            frame_features: Some(short.view()),
            ..req
        };
        let e = gpu_s.sample(&req).unwrap_err();
        assert!(e.to_string().contains("frame features have shape"), "{e}");
    }
    // A model without frame features refuses them.
    let plain = random_mdm(denoiser_config(32, 2, 1, 64, 16), 65);
    let (sched, noise, prosody) = (schedule("ddim10"), Noise::from_seed(0), Array2::<f32>::zeros((1, 16)));
    let feats = Array3::<f32>::zeros((1, 4, 2));
    let req = SampleRequest {
        frame_features: Some(feats.view()),
        ..ddim_cfg_request(prosody.view(), 4, &sched, &noise)
    };
    let e = GpuSampler::new(Arc::clone(&ctx), &plain)
        .unwrap()
        .sample(&req)
        .unwrap_err();
    assert!(e.to_string().contains("without frame features"), "{e}");
}

#[test]
#[ignore = "needs a GPU adapter (run with --include-ignored)"]
fn frame_feature_sampling_loop_traffic_invariants() {
    let (_g, ctx) = gpu("frame_feature_sampling_loop_traffic_invariants");
    let mdm = frame_mdm(32, 2, 1, "mfa+energy", 62);
    let fd = mdm.cfg.frame_dim;
    let mut s = GpuSampler::new(Arc::clone(&ctx), &mdm).unwrap();
    let sched = schedule("ddim10");
    let mut r = Rng::new(63);
    let noise = Noise::from_seed(3);
    let mut run = |s: &mut GpuSampler, batch: usize, frames: usize| {
        let prosody = r.a2(batch, 16, 0.3);
        let feats = r.a3(batch, frames, fd, 1.0);
        let req = SampleRequest {
            frame_features: Some(feats.view()),
            ..ddim_cfg_request(prosody.view(), frames, &sched, &noise)
        };
        let x = s.sample(&req).unwrap();
        assert_eq!(x.shape(), &[batch, frames, 129]);
        s.last_stats()
    };
    // As `sampling_loop_traffic_invariants`: the frame embedding (computed once per call, at the
    // head of the first step's submit) adds no submit, no readback and no per-step launch.
    let st = run(&mut s, 2, 12);
    assert_eq!(st.steps, 10, "{st:?}");
    assert_eq!(st.submits, st.steps as u64, "one submit per step: {st:?}");
    assert_eq!(st.max_submits_per_step, 1, "{st:?}");
    assert_eq!(st.bytes_read_back_in_loop, 0, "{st:?}");
    assert_eq!(st.readbacks, 1, "{st:?}");
    assert_eq!(st.bytes_read_back, (2 * 12 * 129 * 4 + 4) as u64, "{st:?}");
    assert!(st.allocated);
    let plan = &s.denoiser().workspace().unwrap().plan;
    assert_eq!(plan.per_call.len(), 1, "the frame embedding: one matmul per call");
    // the per-step list has exactly the launches of the same model without frame features
    let plain = random_mdm(denoiser_config(32, 2, 1, 64, 16), 62);
    let mut p = GpuSampler::new(Arc::clone(&ctx), &plain).unwrap();
    let prosody = Rng::new(64).a2(2, 16, 0.3);
    p.sample(&ddim_cfg_request(prosody.view(), 12, &sched, &noise)).unwrap();
    let plain_plan = &p.denoiser().workspace().unwrap().plan;
    assert!(plain_plan.per_call.is_empty());
    assert_eq!(plan.dispatches.len(), plain_plan.dispatches.len());
    assert_eq!(plan.forward_len, plain_plan.forward_len);
    assert_eq!(p.last_stats(), st, "the same traffic as without frame features");
    // same shape, and a smaller one: no re-allocation; a larger one: re-allocation
    assert!(!run(&mut s, 2, 12).allocated);
    assert!(!run(&mut s, 1, 5).allocated);
    assert!(run(&mut s, 2, 20).allocated);
}

// ---------------------------------------------------------------- golden fixtures

#[test]
#[ignore = "needs a GPU adapter (run with --include-ignored)"]
fn fixture_model_forward_matches_golden_and_cpu() {
    let model = fixtures_dir().join("model_tiny.safetensors");
    let golden = fixtures_dir().join("denoiser.safetensors");
    // A missing fixture is a failure, not a skip.
    let file = s2m_core::weights::WeightsFile::open(&model).unwrap_or_else(|e| panic!("fixture: {e}"));
    let g = s2m_core::weights::WeightsFile::open(&golden).unwrap_or_else(|e| panic!("fixture: {e}"));
    let (_g, ctx) = gpu("fixture_model_forward_matches_golden_and_cpu");
    let mut cfg = s2m_core::config::ModelConfig::from_weights(&file).unwrap();
    let root = g.root();
    let x_t = root.get_any("x_t").unwrap();
    let n = x_t.shape()[0];
    let x_t = x_t.into_shape_with_order((1, n, 129)).unwrap();
    let t = root.get_i64("t").unwrap()[[0]] as usize;
    let e = root.get1("prosody", cfg.denoiser.prosody_dim).unwrap();
    let mut prosody = Array2::<f32>::zeros((2, e.len()));
    prosody.row_mut(0).assign(&e);
    let x2 = ndarray::concatenate(Axis(0), &[x_t.view(), x_t.view()]).unwrap();
    // Full attention (MDM), then the same weights banded (`band.*`, attn_window = band.window).
    let band = root.get_i64("band.window").unwrap()[[0]] as usize;
    for (window, prefix) in [(0, ""), (band, "band.")] {
        cfg.denoiser.attn_window = window;
        let mdm = Mdm::load(&file.root().pp("denoiser"), &cfg.denoiser).unwrap();
        let mut den = GpuDenoiser::new(Arc::clone(&ctx), &mdm).unwrap();
        let got = den.forward(x2.view(), t, prosody.view()).unwrap();
        let cpu = mdm.forward(x2.view(), t, prosody.view()).unwrap();
        // GPU vs CPU: NMSE ≤ OP_BAR
        nmse_arrays(
            &format!("fixture forward (window {window}) GPU vs CPU"),
            &got,
            &cpu,
            OP_BAR,
        );
        for (i, key) in ["cond.x0", "null.x0"].iter().enumerate() {
            let key = format!("{prefix}{key}");
            let want = root.get2(&key, [n, 129]).unwrap();
            let g = got.index_axis(Axis(0), i).to_owned();
            // vs PyTorch: rel L2 ≤ 1e-5 (SPEC §9 denoiser-forward bar)
            let d = diff(g.as_slice().unwrap(), want.as_slice().unwrap());
            eprintln!("fixture {key} GPU vs PyTorch: rel L2 {:.2e} (bar 1e-5)", d.rel_l2);
            assert_rel_l2(
                &format!("fixture {key}"),
                g.as_slice().unwrap(),
                want.as_slice().unwrap(),
                &[n, 129],
                1e-5,
            );
        }
    }
}

/// The tiny frame model (`model_tiny_frames`, "mfa+energy") against PyTorch's goldens in
/// `frames.safetensors` (tests/fixtures/README.md) and against the CPU: the forward of `den.*`
/// (cond and null batched: the null sequence has zero prosody and zero features), and two
/// guided runs — `ddim10_eta1.*` (DDIM-10, η 1, CFG 2.5, injected noise) and `e2e.*` (DDIM-10,
/// η 0, the portable generator's noise, the prosody and features PyTorch computed from audio).
#[test]
#[ignore = "needs a GPU adapter (run with --include-ignored)"]
fn frame_fixture_model_matches_golden_and_cpu() {
    let model = fixtures_dir().join("model_tiny_frames.safetensors");
    let golden = fixtures_dir().join("frames.safetensors");
    // A missing fixture is a failure, not a skip.
    let file = s2m_core::weights::WeightsFile::open(&model).unwrap_or_else(|e| panic!("fixture: {e}"));
    let g = s2m_core::weights::WeightsFile::open(&golden).unwrap_or_else(|e| panic!("fixture: {e}"));
    let (_g, ctx) = gpu("frame_fixture_model_matches_golden_and_cpu");
    let cfg = s2m_core::config::ModelConfig::from_weights(&file).unwrap();
    let mdm = Mdm::load(&file.root().pp("denoiser"), &cfg.denoiser).unwrap();
    let (e, fd) = (cfg.denoiser.prosody_dim, cfg.denoiser.frame_dim);
    assert!(fd > 0, "the fixture model has frame features");
    let root = g.root();
    let n = root.get_any("den.x_t").unwrap().shape()[0];

    let x_t = root.get2("den.x_t", [n, 129]).unwrap().insert_axis(Axis(0));
    let t = root.get_i64("den.t").unwrap()[[0]] as usize;
    let x2 = ndarray::concatenate(Axis(0), &[x_t.view(), x_t.view()]).unwrap();
    let mut prosody = Array2::<f32>::zeros((2, e));
    prosody.row_mut(0).assign(&root.get1("den.prosody", e).unwrap());
    let mut feats = Array3::<f32>::zeros((2, n, fd));
    feats
        .index_axis_mut(Axis(0), 0)
        .assign(&root.get2("den.frames", [n, fd]).unwrap());
    let mut den = GpuDenoiser::new(Arc::clone(&ctx), &mdm).unwrap();
    let got = den
        .forward_with_frame_features(x2.view(), t, prosody.view(), Some(feats.view()))
        .unwrap();
    let femb = mdm.frame_embedding(feats.view()).unwrap();
    let cpu = mdm
        .forward_with_frames(x2.view(), t, prosody.view(), Some(femb.view()))
        .unwrap();
    // GPU vs CPU: NMSE ≤ OP_BAR
    nmse_arrays("frame fixture forward GPU vs CPU", &got, &cpu, OP_BAR);
    for (i, key) in ["den.cond.x0", "den.null.x0"].iter().enumerate() {
        let want = root.get2(key, [n, 129]).unwrap();
        let g = got.index_axis(Axis(0), i).to_owned();
        // vs PyTorch: rel L2 ≤ 1e-5 (SPEC §9 denoiser-forward bar)
        let d = diff(g.as_slice().unwrap(), want.as_slice().unwrap());
        eprintln!("fixture {key} GPU vs PyTorch: rel L2 {:.2e} (bar 1e-5)", d.rel_l2);
        assert_rel_l2(key, g.as_slice().unwrap(), want.as_slice().unwrap(), &[n, 129], 1e-5);
    }

    let sched = SpacedSchedule::new(cfg.diffusion.steps, &Spacing::Ddim(10)).unwrap();
    let k = sched.len();
    let all = root.get_any("ddim10_eta1.noise").unwrap();
    assert_eq!(all.shape(), [k + 1, n, 129], "ddim10_eta1.noise");
    let all = all.into_shape_with_order((k + 1, n, 129)).unwrap();
    let injected = Noise {
        seed: 0,
        x_t: Some(all.index_axis(Axis(0), 0).to_owned().insert_axis(Axis(0))),
        z: Some(all.slice(s![1.., .., ..]).to_owned().insert_axis(Axis(0))),
    };
    let seeded = Noise::from_seed(root.get_i64("e2e.seed").unwrap()[[0]] as u64);
    let mut gpu_s = GpuSampler::new(Arc::clone(&ctx), &mdm).unwrap();
    // (run, its features' key, DDIM η, noise)
    let runs = [
        ("ddim10_eta1", "ddim10_eta1.frames", 1.0, &injected),
        ("e2e", "e2e.features", 0.0, &seeded),
    ];
    for (run, fkey, eta, noise) in runs {
        let prosody = root.get1(&format!("{run}.prosody"), e).unwrap().insert_axis(Axis(0));
        let feats = root.get2(fkey, [n, fd]).unwrap().insert_axis(Axis(0));
        let req = SampleRequest {
            kind: SamplerKind::Ddim { eta },
            guidance: cfg.diffusion.guidance_scale,
            frame_features: Some(feats.view()),
            ..ddim_cfg_request(prosody.view(), n, &sched, noise)
        };
        let got = gpu_s.sample(&req).unwrap();
        let cpu = CpuSampler::new(&mdm).sample(&req).unwrap();
        // GPU vs CPU: NMSE ≤ SAMPLE_BAR
        nmse_arrays(&format!("frame fixture {run} GPU vs CPU"), &got, &cpu, SAMPLE_BAR);
        let want = root.get2(&format!("{run}.x0"), [n, 129]).unwrap();
        let d = diff(got.as_slice().unwrap(), want.as_slice().unwrap());
        eprintln!("fixture {run}.x0 GPU vs PyTorch: rel L2 {:.2e} (bar 1e-5)", d.rel_l2);
        // vs PyTorch: rel L2 ≤ 1e-5, the golden sample tests' regression bar (SPEC §9: 1e-4)
        assert_rel_l2(
            &format!("{run}.x0"),
            got.as_slice().unwrap(),
            want.as_slice().unwrap(),
            &[1, n, 129],
            1e-5,
        );
    }
}

// ---------------------------------------------------------------- matmul tiles

/// Every matmul tile (`MatmulTile::ALL`, the per-adapter choices and `S2M_GPU_MATMUL_TILE`'s
/// values) gives BIT-IDENTICAL results: each output is accumulated over k in the same order
/// whatever the tile, so a tile can be chosen for speed alone. Checked on ragged matmuls (tile
/// edges in both dimensions, both x-load variants) and on a whole guided sample, each tile in
/// its own context against the shared context's tile, and against the CPU (NMSE ≤ OP_BAR).
/// A tile whose edge handling drops or double-counts a row or a column fails the equality.
#[test]
#[ignore = "needs a GPU adapter (run with --include-ignored)"]
fn every_matmul_tile_gives_identical_results() {
    use s2m_gpu::kernels::MatmulTile;
    let (_g, ctx) = gpu("every_matmul_tile_gives_identical_results");
    let mut r = Rng::new(31);
    let shapes = [(1, 1, 1), (65, 17, 129), (130, 33, 3), (33, 20, 65), (70, 64, 200)];
    let inputs: Vec<_> = shapes
        .iter()
        .map(|&(m, k, n)| (r.a2(m, k, 1.0), r.linear(k, n)))
        .collect();
    let run_linears = |c: &GpuContext| -> Vec<Array2<f32>> {
        inputs
            .iter()
            .map(|(x, lin)| s2m_gpu::ops::linear(c, x.view(), lin.weight.view(), lin.bias.view(), Act::Gelu).unwrap())
            .collect()
    };
    let mdm = random_mdm(denoiser_config(32, 2, 2, 64, 16), 32);
    let sched = schedule("ddim4");
    let prosody = Rng::new(33).a2(2, 16, 0.3);
    let noise = Noise::from_seed(34);
    let run_sample = |c: &Arc<GpuContext>| -> Array3<f32> {
        let mut s = GpuSampler::new(Arc::clone(c), &mdm).unwrap();
        s.sample(&ddim_cfg_request(prosody.view(), 70, &sched, &noise)).unwrap()
    };
    let base_tile = ctx.kernels().matmul_tile();
    let base = run_linears(&ctx);
    for (((x, lin), got), &(m, k, n)) in inputs.iter().zip(&base).zip(&shapes) {
        let want = lin.forward(x.view()).mapv(ops::gelu);
        nmse_arrays(
            &format!("matmul+gelu {m}x{k}x{n}, tile {base_tile}"),
            got,
            &want,
            OP_BAR,
        );
    }
    let base_sample = run_sample(&ctx);
    let mut tried = 0;
    for tile in MatmulTile::ALL {
        if tile == base_tile {
            continue;
        }
        let c = Arc::new(GpuContext::with_matmul_tile(AdapterPolicy::AllowSoftware, tile).unwrap());
        assert_eq!(c.kernels().matmul_tile(), tile);
        for ((got, want), &(m, k, n)) in run_linears(&c).iter().zip(&base).zip(&shapes) {
            let d = diff(got.as_slice().unwrap(), want.as_slice().unwrap());
            // bit-identical: max abs difference exactly 0
            assert!(
                d.max_abs == 0.0,
                "matmul {m}x{k}x{n}: tile {tile} differs from tile {base_tile}: {d:?}"
            );
        }
        let got = run_sample(&c);
        let d = diff(got.as_slice().unwrap(), base_sample.as_slice().unwrap());
        assert!(
            d.max_abs == 0.0,
            "guided sample: tile {tile} differs from tile {base_tile}: {d:?}"
        );
        tried += 1;
    }
    assert_eq!(tried, MatmulTile::ALL.len() - 1);
}
