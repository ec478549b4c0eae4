//! MDM denoiser vs the PyTorch reference (`tests/fixtures/denoiser.safetensors`, tiny model).
//!
//! Bars (SPEC §9 / §3): cond, null and CFG x0 (and every intermediate) rel L2 ≤ 1e-5; the pe
//! table within abs 5e-7, a regression bar under SPEC §3's 5e-5 (see `PE_ABS`).

use ndarray::{Array1, Array2, Array3, Axis, Ix1, Ix2, stack};
use s2m_core::config::ModelConfig;
use s2m_core::mdm::Mdm;
use s2m_core::testing::{Tolerance, assert_close, assert_rel_l2, diff, fixtures_dir};
use s2m_core::weights::WeightsFile;

/// SPEC §9: denoiser forward (cond, null, CFG) vs original MDM float32, rel L2.
const REL: f64 = 1e-5;

/// The pe table vs PyTorch's, max abs: 5e-7, about 8× the measured 6.0e-8 (half an ulp near 1:
/// the same f32 `div` and angles, sin/cos rounded independently) over all 1041 rows the fixture
/// holds (t = 0..999, then every 100th row to 4999). SPEC §3's 5e-5 allows for a torch `exp`
/// one ulp off, which these fixtures do not show; a wrong row is off by ~1.
const PE_ABS: f64 = 5e-7;

struct Fx {
    file: WeightsFile,
}

impl Fx {
    fn a1(&self, k: &str) -> Array1<f32> {
        self.file
            .root()
            .get_any(k)
            .expect(k)
            .into_dimensionality::<Ix1>()
            .expect("1-D")
    }
    fn a2(&self, k: &str) -> Array2<f32> {
        self.file
            .root()
            .get_any(k)
            .expect(k)
            .into_dimensionality::<Ix2>()
            .expect("2-D")
    }
}

fn setup() -> (Mdm, Fx) {
    setup_with(false)
}

/// The tiny model and the denoiser fixture; `band`: the model with the fixture's
/// `band.window` as its `attn_window`.
fn setup_with(band: bool) -> (Mdm, Fx) {
    let model = WeightsFile::open(fixtures_dir().join("model_tiny.safetensors")).expect("model_tiny fixture");
    let mut cfg = ModelConfig::from_weights(&model).expect("config");
    let fx = Fx {
        file: WeightsFile::open(fixtures_dir().join("denoiser.safetensors")).expect("denoiser fixture"),
    };
    if band {
        cfg.denoiser.attn_window = fx.file.root().get_i64("band.window").expect("band.window")[[0]] as usize;
    }
    let mdm = Mdm::load(&model.root().pp("denoiser"), &cfg.denoiser).expect("load denoiser");
    (mdm, fx)
}

/// `x_t`, `t`, `prosody` and the null (zero) prosody vector of the fixture.
fn inputs(fx: &Fx) -> (Array2<f32>, usize, Array1<f32>, Array1<f32>) {
    let prosody = fx.a1("prosody");
    let null = Array1::<f32>::zeros(prosody.len());
    let t = fx.file.root().get_i64("t").expect("t")[[0]] as usize;
    (fx.a2("x_t"), t, prosody, null)
}

fn rel(name: &str, actual: &[f32], expected: &[f32], shape: &[usize]) {
    let d = diff(actual, expected);
    eprintln!("mdm {name}: rel L2 {:.3e}, max abs {:.3e}", d.rel_l2, d.max_abs);
    // rel L2 <= 1e-5 (SPEC §9, denoiser forward vs original MDM float32)
    assert_rel_l2(name, actual, expected, shape, REL);
}

fn sl<D: ndarray::Dimension>(a: &ndarray::Array<f32, D>) -> &[f32] {
    a.as_slice().expect("standard layout")
}

#[test]
fn pe_table_matches_pytorch() {
    let (mdm, fx) = setup();
    // `pe` [N+1, d]: the rows the sequence uses in the denoiser fixture.
    let pe = fx.a2("pe");
    let ours = mdm.pe.slice(ndarray::s![0..pe.nrows(), ..]).to_owned();
    let d = diff(sl(&ours), sl(&pe));
    eprintln!("mdm pe (rows 0..{}): max abs {:.3e}", pe.nrows(), d.max_abs);
    assert_close("pe", sl(&ours), sl(&pe), pe.shape(), Tolerance::abs(PE_ABS));
    // `pe_table` [R, d] at `pe_table.rows`: every timestep row (t = 0..999) and every 100th row
    // up to max_len - 1.
    let rows = fx.file.root().get_i64("pe_table.rows").expect("pe_table.rows");
    let table = fx.a2("pe_table");
    assert_eq!(rows.len(), table.nrows(), "pe_table rows");
    assert!(
        (0..1000).all(|t| rows.iter().any(|&r| r == t)),
        "pe_table holds every timestep row"
    );
    assert_eq!(
        *rows.iter().last().expect("rows") as usize,
        mdm.pe.nrows() - 1,
        "last row"
    );
    let ours = ndarray::stack(
        Axis(0),
        &rows.iter().map(|&r| mdm.pe.row(r as usize)).collect::<Vec<_>>(),
    )
    .expect("stack rows");
    let d = diff(sl(&ours), sl(&table));
    eprintln!(
        "mdm pe_table ({} rows up to {}): max abs {:.3e} at row {} col {}",
        rows.len(),
        mdm.pe.nrows() - 1,
        d.max_abs,
        rows[d.worst_index / table.ncols()],
        d.worst_index % table.ncols()
    );
    assert_close("pe_table", sl(&ours), sl(&table), table.shape(), Tolerance::abs(PE_ABS));
}

/// Cond and null in one batched call (as the CFG sampler does) vs `{prefix}cond.x0` and
/// `{prefix}null.x0`, then CFG 2.5 vs `{prefix}cfg.x0`.
fn batched_and_cfg(mdm: &Mdm, fx: &Fx, prefix: &str) {
    let (x_t, t, prosody, null) = inputs(fx);
    let n = x_t.nrows();
    let xb: Array3<f32> = stack(Axis(0), &[x_t.view(), x_t.view()]).expect("stack");
    let pb: Array2<f32> = stack(Axis(0), &[prosody.view(), null.view()]).expect("stack");
    let out = mdm.forward(xb.view(), t, pb.view()).expect("batched forward");
    let (cond, uncond) = (
        out.index_axis(Axis(0), 0).to_owned(),
        out.index_axis(Axis(0), 1).to_owned(),
    );
    for (name, got) in [("cond", &cond), ("null", &uncond)] {
        let k = format!("{prefix}{name}.x0");
        rel(&format!("batched {k}"), sl(got), sl(&fx.a2(&k)), &[n, 129]);
    }
    let cfg = &uncond + &((&cond - &uncond) * 2.5f32);
    let k = format!("{prefix}cfg.x0");
    rel(&k, sl(&cfg), sl(&fx.a2(&k)), &[n, 129]);
}

#[test]
fn denoiser_cond_null_and_cfg_match_pytorch() {
    let (mdm, fx) = setup();
    let (x_t, t, prosody, null) = inputs(&fx);
    let (n, d) = (x_t.nrows(), mdm.cfg.latent_dim);

    for (name, e) in [("cond", &prosody), ("null", &null)] {
        let tr = mdm.forward_traced(x_t.view(), t, e.view()).expect("forward");
        rel("time_emb", sl(&tr.time_emb), sl(&fx.a1("time_emb")), &[d]);
        rel(
            &format!("{name}.token"),
            sl(&tr.token),
            sl(&fx.a1(&format!("{name}.token"))),
            &[d],
        );
        rel(
            &format!("{name}.input"),
            sl(&tr.input),
            sl(&fx.a2(&format!("{name}.input"))),
            &[n + 1, d],
        );
        assert_eq!(tr.layers.len(), mdm.cfg.num_layers);
        for (i, l) in tr.layers.iter().enumerate() {
            let k = format!("{name}.layers.{i}");
            rel(&k, sl(l), sl(&fx.a2(&k)), &[n + 1, d]);
        }
        rel(
            &format!("{name}.x0"),
            sl(&tr.x0),
            sl(&fx.a2(&format!("{name}.x0"))),
            &[n, 129],
        );
    }
    // The null token is exactly embed_prosody.bias + time embedding (SPEC §8.2).
    let tr = mdm.forward_traced(x_t.view(), t, null.view()).expect("forward");
    assert_eq!(tr.token, &mdm.embed_prosody.bias + &tr.time_emb);

    batched_and_cfg(&mdm, &fx, "");
}

/// `band.*`: the same weights with banded self-attention (`attn_window` = `band.window`, ours,
/// not MDM's) vs the PyTorch reference's boolean `src_mask`: every layer and x0 of cond, null,
/// and CFG, through the traced (reference) path and the batched fast path, rel L2 ≤ 1e-5 as
/// the full-attention goldens. The window cuts these 12 frames: the banded x0 is checked to be
/// far from the full-attention one, so a mask that is ignored fails.
#[test]
fn banded_denoiser_matches_pytorch() {
    let (mdm, fx) = setup_with(true);
    let (x_t, t, prosody, null) = inputs(&fx);
    let (n, d) = (x_t.nrows(), mdm.cfg.latent_dim);
    for (name, e) in [("cond", &prosody), ("null", &null)] {
        let tr = mdm.forward_traced(x_t.view(), t, e.view()).expect("forward");
        for (i, l) in tr.layers.iter().enumerate() {
            let k = format!("band.{name}.layers.{i}");
            rel(&k, sl(l), sl(&fx.a2(&k)), &[n + 1, d]);
        }
        let k = format!("band.{name}.x0");
        rel(&k, sl(&tr.x0), sl(&fx.a2(&k)), &[n, 129]);
        // The band matters here: banded vs full-attention x0 differ by far more than the bar.
        let full = fx.a2(&format!("{name}.x0"));
        let apart = diff(sl(&tr.x0), sl(&full)).rel_l2;
        assert!(
            apart > 0.1,
            "band.{name}.x0 is only {apart:.2e} (rel L2) from full attention"
        );
    }
    batched_and_cfg(&mdm, &fx, "band.");
}

#[test]
fn denoiser_rejects_bad_inputs() {
    let (mdm, fx) = setup();
    let x = fx.a2("x_t").insert_axis(Axis(0));
    let p = fx.a1("prosody").insert_axis(Axis(0));
    let err = mdm.forward(x.view(), 5000, p.view()).expect_err("t").to_string();
    assert!(err.contains("timestep 5000"), "{err}");
    let err = mdm
        .forward(Array3::<f32>::zeros((1, 0, 129)).view(), 3, p.view())
        .expect_err("N = 0")
        .to_string();
    assert!(err.contains("0 frames"), "{err}");
    let err = mdm
        .forward(Array3::<f32>::zeros((1, 5000, 129)).view(), 3, p.view())
        .expect_err("N")
        .to_string();
    assert!(err.contains("5000 frames"), "{err}");
    let err = mdm
        .forward(x.view(), 3, Array2::<f32>::zeros((2, 16)).view())
        .expect_err("B")
        .to_string();
    assert!(err.contains("prosody has shape [2, 16]"), "{err}");
    let mut bad = x.clone();
    bad[[0, 4, 100]] = f32::INFINITY;
    let err = mdm.forward(bad.view(), 3, p.view()).expect_err("inf").to_string();
    assert!(err.contains("non-finite") && err.contains("x_t[0, 4, 100]"), "{err}");
    let mut badp = p.clone();
    badp[[0, 2]] = f32::NAN;
    let err = mdm.forward(x.view(), 3, badp.view()).expect_err("nan").to_string();
    assert!(err.contains("prosody[0, 2]"), "{err}");
}
