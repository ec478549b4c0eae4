//! Measurements behind the fast CPU path (`ops::gemm` and the fused passes):
//!
//! ```text
//! cargo run --release -p s2m-core --example cpu_kernels -- gemm [threads]   # GFLOP/s per shape
//! cargo run --release -p s2m-core --example cpu_kernels -- erf              # fast erf/GELU error
//! cargo run --release -p s2m-core --example cpu_kernels -- passes           # ns per element
//! cargo run --release -p s2m-core --example cpu_kernels -- layer            # ms per op
//! ```
//!
//! `gemm` times the denoiser's products at the paper config (B = 2, N = 300, so 602 tokens), in
//! GFLOP/s (median / best of 15 rounds): with the `gemm-f32` crate (`ops::gemm`) on feature-major
//! activations, `Yᵀ = W·Xᵀ`, as the fast forward runs them (the tokens split between rayon
//! threads); the same crate on token-major ones, `Y = X·Wᵀ`; and matrixmultiply through
//! ndarray's `dot` (the previous path; its threads follow `MATMUL_NUM_THREADS`, read once per
//! process, so run once per thread count).
//! `layer` times each op of the fast forward's encoder layer alone, on one thread, at the paper
//! config and its shapes (two token blocks of 301, feature-major), in ms per forward (× 8 layers).
//! `erf` compares `ops::erf_f32` with libm's f64 erf on every f32 in [0, 6] (erf is odd) and
//! `ops::gelu_f32` with the f64 reference `ops::gelu` on every 16th f32 in [-20, 20].

use std::time::Instant;

use ndarray::{Array2, ArrayView2, ArrayViewMut2, Axis, s};
use s2m_core::ops::{self, Accum};

fn fill(rows: usize, cols: usize, seed: u32) -> Array2<f32> {
    let mut st = seed;
    Array2::from_shape_fn((rows, cols), |_| {
        st = st.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
        (st >> 8) as f32 / (1u32 << 24) as f32 - 0.5
    })
}

/// Rows of `c` split into `threads` blocks, one `ops::gemm` per block on rayon threads.
fn gemm_split(c: ArrayViewMut2<f32>, a: ArrayView2<f32>, b: ArrayView2<f32>, threads: usize) {
    let rows = c.nrows();
    let block = rows.div_ceil(threads.max(1)).max(1);
    rayon::scope(|sc| {
        let mut rest = c;
        let mut r0 = 0;
        while r0 < rows {
            let r = block.min(rows - r0);
            let (head, tail) = rest.split_at(Axis(0), r);
            rest = tail;
            let a_blk = a.slice(s![r0..r0 + r, ..]);
            sc.spawn(move |_| {
                let _ = ops::gemm(head, a_blk, b, Accum::Replace);
            });
            r0 += r;
        }
    });
}

/// Columns of `c` split into `threads` blocks (the forward's token blocks), one `ops::gemm` each.
fn gemm_split_cols(c: ArrayViewMut2<f32>, a: ArrayView2<f32>, b: ArrayView2<f32>, threads: usize) {
    let cols = c.ncols();
    let block = cols.div_ceil(threads.max(1)).max(1);
    rayon::scope(|sc| {
        let mut rest = c;
        let mut c0 = 0;
        while c0 < cols {
            let w = block.min(cols - c0);
            let (head, tail) = rest.split_at(Axis(1), w);
            rest = tail;
            let b_blk = b.slice(s![.., c0..c0 + w]);
            sc.spawn(move |_| {
                let _ = ops::gemm(head, a, b_blk, Accum::Replace);
            });
            c0 += w;
        }
    });
}

fn time<F: FnMut()>(mut f: F, rounds: usize) -> (f64, f64) {
    for _ in 0..3 {
        f();
    }
    let mut ts: Vec<f64> = (0..rounds)
        .map(|_| {
            let t0 = Instant::now();
            for _ in 0..5 {
                f();
            }
            t0.elapsed().as_secs_f64() / 5.0
        })
        .collect();
    ts.sort_by(f64::total_cmp);
    (ts[ts.len() / 2], ts[0])
}

fn gemm_table(threads: usize) -> Result<(), Box<dyn std::error::Error>> {
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build()?;
    let mm = std::env::var("MATMUL_NUM_THREADS").unwrap_or_else(|_| "all cores".into());
    println!("threads: gemm {threads} (rayon row split), matrixmultiply MATMUL_NUM_THREADS={mm}");
    println!("| product | gemm W·Xᵀ (used) | gemm X·Wᵀ | matrixmultiply X·Wᵀ |");
    println!("|---|---|---|---|");
    // (name, m, k, n, per-head batch): activations [m, k] times a [out = n, in = k] weight
    let linears = [
        ("QKV [602,512]x[512,1536]", 602, 512, 1536),
        ("out_proj [602,512]x[512,512]", 602, 512, 512),
        ("linear1 [602,512]x[512,1024]", 602, 512, 1024),
        ("linear2 [602,1024]x[1024,512]", 602, 1024, 512),
    ];
    for (name, m, k, n) in linears {
        let a = fill(m, k, 1);
        let at = a.t().as_standard_layout().into_owned(); // feature-major Xᵀ [k, m]
        let w = fill(n, k, 2); // PyTorch [out, in]
        let mut c = Array2::<f32>::zeros((m, n));
        let mut ct = Array2::<f32>::zeros((n, m));
        let flop = 2.0 * (m * n * k) as f64;
        let f = pool.install(|| time(|| gemm_split_cols(ct.view_mut(), w.view(), at.view(), threads), 15));
        let g = pool.install(|| time(|| gemm_split(c.view_mut(), a.view(), w.t(), threads), 15));
        let d = time(|| c = a.dot(&w.t()), 15);
        let r = |t: (f64, f64)| format!("{:.0} / {:.0}", flop / t.0 / 1e9, flop / t.1 / 1e9);
        println!("| {name} | {} | {} | {} |", r(f), r(g), r(d));
    }
    // attention, per (sequence, head), 2 sequences x 4 heads, as the forward runs it: from a
    // feature-major qkvᵀ [1536, 301], Sᵀ = K·Qᵀ [301, 301] and Oᵀ = Vᵀ·Pᵀ [128, 301]; and
    // token-major from qkv [301, 1536]: S = Q·Kᵀ, O = P·V
    let (l, hd, heads) = (301usize, 128usize, 4usize);
    let d = heads * hd;
    let qkv = fill(l, 3 * d, 3);
    let qkvt = qkv.t().as_standard_layout().into_owned();
    let mut sc = Array2::<f32>::zeros((l, l));
    let mut o = Array2::<f32>::zeros((l, d));
    let mut ot = Array2::<f32>::zeros((d, l));
    let flop = 2.0 * (l * l * hd) as f64 * (2 * heads) as f64;
    for (name, qk) in [
        ("Q·Kᵀ [301,128]x[128,301] x8", true),
        ("P·V [301,301]x[301,128] x8", false),
    ] {
        let fm = |sc: &mut Array2<f32>, ot: &mut Array2<f32>| {
            for _ in 0..2 {
                for h in 0..heads {
                    let r = h * hd;
                    if qk {
                        let kt = qkvt.slice(s![d + r..d + r + hd, ..]);
                        let _ = ops::gemm(sc.view_mut(), kt.t(), qkvt.slice(s![r..r + hd, ..]), Accum::Replace);
                    } else {
                        let vt = qkvt.slice(s![2 * d + r..2 * d + r + hd, ..]);
                        let _ = ops::gemm(ot.slice_mut(s![r..r + hd, ..]), vt, sc.view(), Accum::Replace);
                    }
                }
            }
        };
        let tm = |sc: &mut Array2<f32>, o: &mut Array2<f32>, mm: bool| {
            for _ in 0..2 {
                for h in 0..heads {
                    let c = h * hd..(h + 1) * hd;
                    let q = qkv.slice(s![.., c.clone()]);
                    let k = qkv.slice(s![.., d + c.start..d + c.end]);
                    let v = qkv.slice(s![.., 2 * d + c.start..2 * d + c.end]);
                    match (qk, mm) {
                        (true, false) => drop(ops::gemm(sc.view_mut(), q, k.t(), Accum::Replace)),
                        (false, false) => drop(ops::gemm(o.slice_mut(s![.., c]), sc.view(), v, Accum::Replace)),
                        (true, true) => *sc = q.dot(&k.t()),
                        (false, true) => o.slice_mut(s![.., c]).assign(&sc.dot(&v)),
                    }
                }
            }
        };
        // one thread: per-head products are what (sequence, head) work items run
        let f = time(|| fm(&mut sc, &mut ot), 15);
        let g = time(|| tm(&mut sc, &mut o, false), 15);
        let dd = time(|| tm(&mut sc, &mut o, true), 15);
        let r = |t: (f64, f64)| format!("{:.0} / {:.0}", flop / t.0 / 1e9, flop / t.1 / 1e9);
        println!("| {name} (1 thread) | {} | {} | {} |", r(f), r(g), r(dd));
    }
    Ok(())
}

fn erf_error() {
    let (mut worst, mut at) = (0f64, 0f32);
    let mut bits = 0u32;
    loop {
        let x = f32::from_bits(bits);
        if x > 6.0 {
            break;
        }
        let e = (ops::erf_f32(x) as f64 - libm::erf(x as f64)).abs();
        if e > worst {
            (worst, at) = (e, x);
        }
        bits += 1;
    }
    println!("erf_f32: max abs error {worst:.3e} at x = {at} (every f32 in [0, 6], {bits} values)");
    let (mut worst_abs, mut at_abs, mut worst_rel, mut at_rel) = (0f64, 0f32, 0f64, 0f32);
    let mut n = 0u64;
    for sign in [0u32, 0x8000_0000] {
        let mut bits = 0u32;
        loop {
            let x = f32::from_bits(bits | sign);
            if x.abs() > 20.0 {
                break;
            }
            let want = ops::gelu(x) as f64;
            let got = ops::gelu_f32(x) as f64;
            let e = (got - want).abs();
            let scaled = e / (x.abs() as f64).max(1.0);
            if scaled > worst_abs {
                (worst_abs, at_abs) = (scaled, x);
            }
            if x > -5.0 && want != 0.0 && e / want.abs() > worst_rel {
                (worst_rel, at_rel) = (e / want.abs(), x);
            }
            bits += 16;
            n += 1;
        }
    }
    println!(
        "gelu_f32 vs ops::gelu: max abs error / max(1, |x|) {worst_abs:.3e} at x = {at_abs}; \
         max rel error for x > -5 {worst_rel:.3e} at x = {at_rel} ({n} values in [-20, 20])"
    );
}

fn passes() {
    // feature-major, as the forward keeps them: [features, tokens]
    let (tokens, d, ff, keys) = (602usize, 512usize, 1024usize, 301usize);
    let bias = fill(1, ff, 4).into_raw_vec_and_offset().0;
    let g = fill(1, d, 5).into_raw_vec_and_offset().0;
    let mut h = fill(ff, tokens, 6);
    let t = time(|| ops::feature_bias_gelu(h.view_mut(), &bias), 9).0;
    println!(
        "bias + GELU       [1024, 602]: {:.2} ns/element",
        t * 1e9 / (tokens * ff) as f64
    );
    let mut x = fill(d, tokens, 7);
    let mut stats = vec![0f64; 2 * tokens];
    let t = time(
        || ops::feature_bias_layer_norm(x.view_mut(), &bias[..d], &g, &bias[..d], 1e-5, &mut stats),
        9,
    )
    .0;
    println!(
        "bias + LayerNorm  [512, 602]:  {:.2} ns/element",
        t * 1e9 / (tokens * d) as f64
    );
    let mut sc = fill(keys, keys, 8).into_raw_vec_and_offset().0;
    let (mut mx, mut sum) = (vec![0f32; keys], vec![0f64; keys]);
    let t = time(
        || ops::scaled_softmax_columns(&mut sc, keys, 0.088, &mut mx, &mut sum),
        9,
    )
    .0;
    println!(
        "scale + softmax   [301, 301]:  {:.2} ns/element",
        t * 1e9 / (keys * keys) as f64
    );
    let mut v = fill(ff, tokens, 9);
    let t = time(|| v.mapv_inplace(ops::gelu), 3).0;
    println!(
        "reference GELU (libm f64 erf, scalar): {:.2} ns/element",
        t * 1e9 / (tokens * ff) as f64
    );
}

fn layer_ops() -> Result<(), Box<dyn std::error::Error>> {
    let (d, ff, l, heads, blocks) = (512usize, 1024usize, 301usize, 4usize, 2usize);
    let (hd, tokens) = (d / heads, blocks * l);
    let w_in = fill(3 * d, d, 1);
    let w_out = fill(d, d, 2);
    let w1 = fill(ff, d, 3);
    let w2 = fill(d, ff, 4);
    let bias = fill(1, 3 * d, 5).into_raw_vec_and_offset().0;
    let g = vec![1.0f32; d];
    let mut x = fill(d, tokens, 6);
    let mut qkv = Array2::<f32>::zeros((3 * d, tokens));
    let mut attn = fill(d, tokens, 7);
    let mut h = Array2::<f32>::zeros((ff, tokens));
    let mut p = vec![0f32; l * l];
    let (mut mx, mut sum, mut st) = (vec![0f32; l], vec![0f64; l], vec![0f64; 2 * l]);
    let blk = |b: usize| b * l..(b + 1) * l;
    let mut rows: Vec<(&str, f64)> = Vec::new();
    let mut run = |name: &'static str, f: &mut dyn FnMut()| rows.push((name, time(f, 9).1 * 8.0 * 1e3));
    run("QKV GEMM (W·Xᵀ)", &mut || {
        for b in 0..blocks {
            let _ = ops::gemm(
                qkv.slice_mut(s![.., blk(b)]),
                w_in.view(),
                x.slice(s![.., blk(b)]),
                Accum::Replace,
            );
        }
    });
    run("QKV bias", &mut || ops::add_feature_bias(qkv.view_mut(), &bias));
    run("scores GEMM Sᵀ = K·Qᵀ", &mut || {
        for (b, h) in (0..blocks).flat_map(|b| (0..heads).map(move |h| (b, h))) {
            let kt = qkv.slice(s![d + h * hd..d + (h + 1) * hd, blk(b)]);
            let qt = qkv.slice(s![h * hd..(h + 1) * hd, blk(b)]);
            let sc = ndarray::ArrayViewMut2::from_shape((l, l), &mut p[..]);
            let _ = sc.map(|sc| ops::gemm(sc, kt.t(), qt, Accum::Replace));
        }
    });
    run("scale + softmax", &mut || {
        for _ in 0..blocks * heads {
            ops::scaled_softmax_columns(&mut p, l, 0.088, &mut mx, &mut sum);
        }
    });
    run("P·V GEMM Oᵀ = Vᵀ·Pᵀ", &mut || {
        for (b, h) in (0..blocks).flat_map(|b| (0..heads).map(move |h| (b, h))) {
            let vt = qkv.slice(s![2 * d + h * hd..2 * d + (h + 1) * hd, blk(b)]);
            let pv = ArrayView2::from_shape((l, l), &p[..]);
            let o = attn.slice_mut(s![h * hd..(h + 1) * hd, blk(b)]);
            let _ = pv.map(|pv| ops::gemm(o, vt, pv, Accum::Replace));
        }
    });
    run("out_proj GEMM (+= into x)", &mut || {
        for b in 0..blocks {
            let _ = ops::gemm(
                x.slice_mut(s![.., blk(b)]),
                w_out.view(),
                attn.slice(s![.., blk(b)]),
                Accum::Add,
            );
        }
    });
    run("bias + residual + LayerNorm (x2)", &mut || {
        for b in 0..2 * blocks {
            ops::feature_bias_layer_norm(
                x.slice_mut(s![.., blk(b % blocks)]),
                &bias[..d],
                &g,
                &bias[..d],
                1e-5,
                &mut st,
            );
        }
    });
    run("linear1 GEMM", &mut || {
        for b in 0..blocks {
            let _ = ops::gemm(
                h.slice_mut(s![.., blk(b)]),
                w1.view(),
                x.slice(s![.., blk(b)]),
                Accum::Replace,
            );
        }
    });
    run("bias + GELU", &mut || ops::feature_bias_gelu(h.view_mut(), &bias[..ff]));
    run("linear2 GEMM (+= into x)", &mut || {
        for b in 0..blocks {
            let _ = ops::gemm(
                x.slice_mut(s![.., blk(b)]),
                w2.view(),
                h.slice(s![.., blk(b)]),
                Accum::Add,
            );
        }
    });
    let total: f64 = rows.iter().map(|r| r.1).sum();
    println!("| op (1 thread, best of 9, × 8 layers) | ms per forward | share |");
    println!("|---|---|---|");
    for (name, ms) in &rows {
        println!("| {name} | {ms:.1} | {:.0}% |", 100.0 * ms / total);
    }
    println!("| sum | {total:.1} | |");
    Ok(())
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    match args.next().as_deref() {
        Some("gemm") => gemm_table(args.next().map(|v| v.parse()).transpose()?.unwrap_or(1)),
        Some("erf") => {
            erf_error();
            Ok(())
        }
        Some("passes") => {
            passes();
            Ok(())
        }
        Some("layer") => layer_ops(),
        _ => Err("usage: cpu_kernels gemm [threads] | erf | passes | layer".into()),
    }
}
