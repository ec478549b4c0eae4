//! Frame-level speech conditioning (`denoiser.frame_features`, ours) vs the PyTorch reference:
//! `tests/fixtures/frames.safetensors` and the tiny frame model `model_tiny_frames.safetensors`
//! ("mfa+energy", 48 + 2 values a frame).
//!
//! Bars: the energy pair and the pooling of the reference's own `mfa` are the same float64
//! arithmetic rounded once, max abs 1e-6 (measured: 0, printed below); the ECAPA on the
//! reference's fbank (the prosody vector and the `mfa` output) SPEC §9's 1e-5 max abs; from the
//! audio (our fbank in front of it) `FRONTEND` (see there); the denoiser with frame inputs (every intermediate, cond, null and CFG, fast and
//! reference paths) SPEC §9's rel L2 1e-5; guided samples and audio → motion the samples'
//! regression bar, rel L2 1e-5 (SPEC §9's contract is 1e-4).

use ndarray::{Array1, Array2, Array3, ArrayView3, Axis, Ix1, Ix2, s, stack};
use s2m_core::config::ModelConfig;
use s2m_core::diffusion::{CpuSampler, Denoise, Noise, SampleRequest, Sampler, SamplerKind, SpacedSchedule, Spacing};
use s2m_core::frame_features::{self, FrameFeatures};
use s2m_core::mdm::{Mdm, Workspace};
use s2m_core::pipeline::{AudioInput, GenerateOptions, Model};
use s2m_core::testing::{Tolerance, assert_close, assert_rel_l2, diff, fixtures_dir};
use s2m_core::weights::WeightsFile;

/// Features computed with the reference's own arithmetic (float64, rounded once), max abs.
const SAME_MATHS: Tolerance = Tolerance::abs(1e-6);
/// SPEC §9: through the ECAPA encoder (embedding, mfa) on the same fbank, max abs vs PyTorch.
const ECAPA: Tolerance = Tolerance::abs(1e-5);
/// Audio → our fbank → ECAPA (the `mfa` output and the features pooled from it), vs PyTorch on
/// torchaudio's float32 fbank: `|a - e| <= 1e-5 + 1e-5·|e|`. The two fbanks differ by float32
/// rounding (SPEC §9's fbank row), and the mfa values (LayerNorm outputs, up to ~5 here) carry
/// that to 1.07e-5 abs at |e| = 3.6 (3e-6 relative; rel L2 1.2e-6), measured, where the same
/// encoder on the reference's own fbank stays within SPEC §9's 1e-5 abs (`ECAPA`). The prosody
/// vector (unit length) is held to `ECAPA` from the audio too. (Measured on the reference fbank:
/// mfa 9.4e-6 max abs, the prosody vector 1.5e-7.)
const FRONTEND: Tolerance = Tolerance { abs: 1e-5, rel: 1e-5 };
/// SPEC §9: denoiser forward (cond, null, CFG) vs PyTorch float32, rel L2.
const DENOISER_REL: f64 = 1e-5;
/// Whole samples vs PyTorch, rel L2: the regression bar of `golden/diffusion.rs` (SPEC §9: 1e-4).
const SAMPLE_REL: f64 = 1e-5;

fn fixture(name: &str) -> WeightsFile {
    let path = fixtures_dir().join(name);
    WeightsFile::open(&path).unwrap_or_else(|e| panic!("fixture {}: {e}", path.display()))
}

struct Fx(WeightsFile);

impl Fx {
    fn open() -> Self {
        Self(fixture("frames.safetensors"))
    }
    fn a1(&self, k: &str) -> Array1<f32> {
        self.0
            .root()
            .get_any(k)
            .expect(k)
            .into_dimensionality::<Ix1>()
            .expect("1-D")
    }
    fn a2(&self, k: &str) -> Array2<f32> {
        self.0
            .root()
            .get_any(k)
            .expect(k)
            .into_dimensionality::<Ix2>()
            .expect("2-D")
    }
    fn a3(&self, k: &str) -> Array3<f32> {
        self.0.root().get_any(k).expect(k).into_dimensionality().expect("3-D")
    }
    fn int(&self, k: &str) -> usize {
        self.0.root().get_i64(k).expect(k)[[0]] as usize
    }
    fn vec(&self, k: &str) -> Vec<f32> {
        self.0.root().get_any(k).expect(k).iter().copied().collect()
    }
}

fn sl<D: ndarray::Dimension>(a: &ndarray::Array<f32, D>) -> &[f32] {
    a.as_slice().expect("standard layout")
}

fn close(name: &str, actual: &[f32], expected: &[f32], shape: &[usize], tol: Tolerance) {
    let d = diff(actual, expected);
    eprintln!("frames {name}: max abs {:.3e}, rel L2 {:.3e}", d.max_abs, d.rel_l2);
    assert_close(name, actual, expected, shape, tol);
}

fn rel(name: &str, actual: &[f32], expected: &[f32], shape: &[usize], bar: f64) {
    let d = diff(actual, expected);
    eprintln!("frames {name}: rel L2 {:.3e}, max abs {:.3e}", d.rel_l2, d.max_abs);
    assert_rel_l2(name, actual, expected, shape, bar);
}

fn frame_model() -> Model {
    Model::load(fixtures_dir().join("model_tiny_frames.safetensors")).expect("model_tiny_frames fixture")
}

#[test]
fn frame_model_loads_and_is_strict_about_embed_frames() {
    let model = frame_model();
    assert_eq!(model.frame_features().unwrap(), Some(FrameFeatures::MfaEnergy));
    let d = &model.config.denoiser;
    assert_eq!((d.frame_features.as_str(), d.frame_dim), ("mfa+energy", 50));
    let lin = model.denoiser.embed_frames.as_ref().expect("embed_frames");
    assert_eq!(lin.weight.dim(), (d.latent_dim, 50));
    // A frame model read as one without: its embed_frames tensors are refused by name.
    let file = fixture("model_tiny_frames.safetensors");
    let mut cfg = ModelConfig::from_weights(&file).expect("config");
    cfg.denoiser.frame_features.clear();
    cfg.denoiser.frame_dim = 0;
    let e = Mdm::load(&file.root().pp("denoiser"), &cfg.denoiser).expect_err("unused embed_frames");
    assert!(
        e.to_string().contains("frame_dim = 0") && e.to_string().contains("`denoiser.embed_frames`"),
        "{e}"
    );
    // An MDM file read as a frame model: the missing tensor is named.
    let file = fixture("model_tiny.safetensors");
    let mut cfg = ModelConfig::from_weights(&file).expect("config");
    cfg.denoiser.frame_features = "energy".into();
    cfg.denoiser.frame_dim = 2;
    let e = Mdm::load(&file.root().pp("denoiser"), &cfg.denoiser).expect_err("missing embed_frames");
    assert!(e.to_string().contains("denoiser.embed_frames.weight"), "{e}");
    // The MDM fixture has no frame features and no embed_frames.
    let plain = Model::load(fixtures_dir().join("model_tiny.safetensors")).expect("model_tiny");
    assert_eq!(plain.frame_features().unwrap(), None);
    assert!(plain.denoiser.embed_frames.is_none());
}

/// `features.*`: the energy pair and the pooled mfa of a 24-frame window (with a stretch of
/// digital silence, at the -60 dB floor), piece by piece and through [`Model::condition`].
#[test]
fn window_features_match_pytorch() {
    let fx = Fx::open();
    let model = frame_model();
    let wave = fx.vec("features.wave");
    let n = fx.int("features.frames");
    assert_eq!(
        wave.len(),
        frame_features::sample_bound(n),
        "exactly the window's samples"
    );
    let want_energy = fx.a2("features.energy");
    assert!(
        want_energy.column(0).iter().any(|&v| v == -1.0),
        "the fixture reaches the floor"
    );
    let energy = frame_features::energy(&wave, n);
    close("energy", sl(&energy), sl(&want_energy), &[n, 2], SAME_MATHS);
    // Pooling the reference's own mfa output: the same float64 means.
    let mfa = fx.a2("features.mfa");
    let pooled = frame_features::pool_fbank_frames(mfa.view(), n);
    close(
        "pooled (reference mfa)",
        sl(&pooled),
        sl(&fx.a2("features.pooled")),
        pooled.shape(),
        SAME_MATHS,
    );
    // Our encoder on the reference's fbank: one pass for the prosody vector and the mfa output.
    let fbank = fx.a2("features.fbank");
    let normed = s2m_core::audio::gcmvn(&fbank, &model.gcmvn_mean, &model.gcmvn_std);
    let (e_ref, mfa_ref) = model
        .prosody_encoder
        .forward_with_mfa(&mut s2m_core::ecapa_tdnn::EcapaWorkspace::new(), normed.view())
        .expect("encoder");
    close("mfa (reference fbank)", sl(&mfa_ref), sl(&mfa), mfa.shape(), ECAPA);
    let want_e = fx.a1("features.prosody");
    close(
        "prosody (reference fbank)",
        sl(&e_ref),
        sl(&want_e),
        &[e_ref.len()],
        ECAPA,
    );
    // ... and from the audio, through our fbank.
    let ours_fbank = s2m_core::audio::fbank(&wave).expect("fbank");
    let d = diff(sl(&ours_fbank), sl(&fbank));
    eprintln!("frames fbank (ours vs torchaudio float32): max abs {:.3e}", d.max_abs);
    let (e, ours_mfa) = model.prosody_and_mfa(&wave).expect("encoder");
    close("mfa", sl(&ours_mfa), sl(&mfa), mfa.shape(), FRONTEND);
    close("prosody", sl(&e), sl(&want_e), &[e.len()], ECAPA);
    assert_eq!(e, model.prosody(&wave).unwrap(), "the same pass as Model::prosody");
    let cond = model.condition(&wave, n, None).expect("condition");
    assert_eq!(cond.prosody, e);
    let feats = cond.frame_features.expect("frame features");
    let want = fx.a2("features.features");
    assert_eq!(feats.dim(), (n, 50));
    close("features", sl(&feats), sl(&want), &[n, 50], FRONTEND);
    // mfa first, then the energy pair
    assert_eq!(feats.slice(s![.., 48..]), energy);
    // A caller's prosody vector replaces the prosody vector only.
    let other = Array1::from_elem(e.len(), 0.25f32);
    let cond = model.condition(&wave, n, Some(&other)).expect("condition");
    assert_eq!(cond.prosody, other);
    assert_eq!(cond.frame_features.expect("features"), feats);
}

/// `den.*`: one denoiser call with frame features, cond (the features embedded) and null (zero
/// features: `embed_frames.bias` on every frame), through the traced fast path, the reference
/// path and one batched call, then CFG.
#[test]
fn frame_denoiser_matches_pytorch() {
    let fx = Fx::open();
    let model = frame_model();
    let mdm = &model.denoiser;
    let (x_t, prosody, frames) = (fx.a2("den.x_t"), fx.a1("den.prosody"), fx.a2("den.frames"));
    let null = Array1::<f32>::zeros(prosody.len());
    let t = fx.int("den.t");
    let (n, d) = (x_t.nrows(), mdm.cfg.latent_dim);
    let cond_emb = mdm
        .frame_embedding(frames.view().insert_axis(Axis(0)))
        .expect("frame embedding")
        .index_axis_move(Axis(0), 0);
    rel(
        "den.cond.frame_emb",
        sl(&cond_emb),
        sl(&fx.a2("den.cond.frame_emb")),
        &[n, d],
        DENOISER_REL,
    );
    let bias = &mdm.embed_frames.as_ref().expect("embed_frames").bias;
    let null_emb = bias.broadcast((n, d)).expect("broadcast").to_owned();
    assert_eq!(
        null_emb,
        fx.a2("den.null.frame_emb"),
        "null frames: embed_frames(0) = bias"
    );
    for (name, e, fe) in [("cond", &prosody, &cond_emb), ("null", &null, &null_emb)] {
        let tr = mdm
            .forward_traced_with_frames(x_t.view(), t, e.view(), Some(fe.view()))
            .expect("forward");
        let key = |k: &str| format!("den.{name}.{k}");
        rel(
            &key("token"),
            sl(&tr.token),
            sl(&fx.a1(&key("token"))),
            &[d],
            DENOISER_REL,
        );
        rel(
            &key("input"),
            sl(&tr.input),
            sl(&fx.a2(&key("input"))),
            &[n + 1, d],
            DENOISER_REL,
        );
        for (i, l) in tr.layers.iter().enumerate() {
            let k = key(&format!("layers.{i}"));
            rel(&k, sl(l), sl(&fx.a2(&k)), &[n + 1, d], DENOISER_REL);
        }
        rel(&key("x0"), sl(&tr.x0), sl(&fx.a2(&key("x0"))), &[n, 129], DENOISER_REL);
        let reference = mdm
            .forward_reference_with_frames(
                x_t.view().insert_axis(Axis(0)),
                t,
                e.view().insert_axis(Axis(0)),
                Some(fe.view().insert_axis(Axis(0))),
            )
            .expect("reference forward");
        rel(
            &format!("{} (reference path)", key("x0")),
            reference.as_slice().expect("std"),
            sl(&fx.a2(&key("x0"))),
            &[n, 129],
            DENOISER_REL,
        );
    }
    // Cond and null as one batch of two (the sampler's call), then CFG 2.5.
    let xb: Array3<f32> = stack(Axis(0), &[x_t.view(), x_t.view()]).expect("stack");
    let pb: Array2<f32> = stack(Axis(0), &[prosody.view(), null.view()]).expect("stack");
    let fb: Array3<f32> = stack(Axis(0), &[cond_emb.view(), null_emb.view()]).expect("stack");
    let out = mdm
        .forward_with_frames(xb.view(), t, pb.view(), Some(fb.view()))
        .expect("batched");
    let (c, u) = (
        out.index_axis(Axis(0), 0).to_owned(),
        out.index_axis(Axis(0), 1).to_owned(),
    );
    let cfg = &u + &((&c - &u) * 2.5f32);
    rel(
        "den.cfg.x0",
        sl(&cfg),
        sl(&fx.a2("den.cfg.x0")),
        &[n, 129],
        DENOISER_REL,
    );
    // The frame features matter here: without them (zero features everywhere) the cond x0 is
    // far from the reference.
    let zeroed = mdm
        .forward_traced_with_frames(x_t.view(), t, prosody.view(), Some(null_emb.view()))
        .expect("forward");
    let apart = diff(sl(&zeroed.x0), sl(&fx.a2("den.cond.x0"))).rel_l2;
    assert!(apart > 1e-2, "frame features move cond x0 by only {apart:.2e}");
}

/// A planted bug for the sampler test: the null branch gets no frame embedding at all (zero
/// instead of `embed_frames.bias`), as if the null rows' features were dropped, not zeroed.
struct NullWithoutBias<'a>(&'a Mdm);

impl Denoise for NullWithoutBias<'_> {
    fn denoise(
        &self,
        x_t: ArrayView3<'_, f32>,
        t: usize,
        prosody: ndarray::ArrayView2<'_, f32>,
        frame_emb: Option<ArrayView3<'_, f32>>,
    ) -> s2m_core::Result<Array3<f32>> {
        self.0.forward_with_frames(x_t, t, prosody, frame_emb)
    }
    fn denoise_into(
        &self,
        x_t: ArrayView3<'_, f32>,
        t: usize,
        prosody: ndarray::ArrayView2<'_, f32>,
        frame_emb: Option<ArrayView3<'_, f32>>,
        ws: &mut Workspace,
        out: &mut [f32],
    ) -> s2m_core::Result<()> {
        self.0.forward_into_with_frames(ws, x_t, t, prosody, frame_emb, out)
    }
    fn motion_dim(&self) -> usize {
        self.0.cfg.motion_dim
    }
    fn prosody_dim(&self) -> usize {
        self.0.cfg.prosody_dim
    }
    fn frame_dim(&self) -> usize {
        self.0.cfg.frame_dim
    }
    fn frame_embedding(&self, feats: ArrayView3<'_, f32>) -> s2m_core::Result<Array3<f32>> {
        self.0.frame_embedding(feats)
    }
    fn null_frame_embedding(&self) -> s2m_core::Result<Array1<f32>> {
        Ok(Array1::zeros(self.0.cfg.latent_dim))
    }
}

/// `ddim10_eta1.*`: DDIM-10, η = 1, CFG 2.5, injected x_T and z, with frame features.
#[test]
fn frame_sample_ddim10_eta1_injected_matches_pytorch() {
    let fx = Fx::open();
    let model = frame_model();
    let all = fx.a3("ddim10_eta1.noise");
    let (k1, n, dim) = all.dim();
    let schedule = SpacedSchedule::new(model.config.diffusion.steps, &Spacing::Ddim(10)).expect("schedule");
    assert_eq!(k1, schedule.len() + 1);
    let noise = Noise {
        seed: 0,
        x_t: Some(all.index_axis(Axis(0), 0).to_owned().insert_axis(Axis(0))),
        z: Some(all.slice(s![1.., .., ..]).to_owned().insert_axis(Axis(0))),
    };
    let prosody = fx.a1("ddim10_eta1.prosody").insert_axis(Axis(0));
    let frames = fx.a2("ddim10_eta1.frames").insert_axis(Axis(0));
    let req = SampleRequest {
        prosody: prosody.view(),
        frames: n,
        schedule: &schedule,
        kind: SamplerKind::Ddim { eta: 1.0 },
        guidance: model.config.diffusion.guidance_scale,
        noise: &noise,
        inpaint: None,
        observer: None,
        frame_features: Some(frames.view()),
    };
    let x0 = CpuSampler::new(&model.denoiser).sample(&req).expect("sample");
    let want = fx.a2("ddim10_eta1.x0");
    rel("ddim10_eta1.x0", sl(&x0), sl(&want), &[n, dim], SAMPLE_REL);
    let motion = s2m_core::pipeline::denormalise(&x0, &model.motion_mean, &model.motion_std);
    rel(
        "ddim10_eta1.motion",
        sl(&motion),
        sl(&fx.a2("ddim10_eta1.motion")),
        &[n, dim],
        SAMPLE_REL,
    );
    // The comparison can fail: a null branch without embed_frames.bias lands far outside.
    let bug = CpuSampler::new(&NullWithoutBias(&model.denoiser))
        .sample(&req)
        .expect("sample");
    let r = diff(sl(&bug), sl(&want)).rel_l2;
    eprintln!("ddim10_eta1 with the null branch's bias dropped: x0 rel L2 {r:e}");
    assert!(r > 1e3 * SAMPLE_REL, "the planted null-branch bug gives rel L2 {r:e}");
}

/// `e2e.*`: audio → motion through [`s2m_core::pipeline::generate`]: one window of 12 frames
/// whose audio runs 300 samples past them (a frame model reads exactly [0, b(12))), the
/// prosody vector and features of one encoder pass, DDIM-10 (η = 0) from the portable noise.
#[test]
fn frame_model_generates_from_audio_as_pytorch() {
    let fx = Fx::open();
    let model = frame_model();
    let wave = fx.vec("e2e.wave");
    let want_x0 = fx.a2("e2e.x0");
    let n = want_x0.nrows();
    assert!(
        wave.len() > frame_features::sample_bound(n),
        "the fixture runs past the frames"
    );
    let cond = model
        .condition(&wave[..frame_features::sample_bound(n)], n, None)
        .expect("condition");
    close(
        "e2e.prosody",
        sl(&cond.prosody),
        sl(&fx.a1("e2e.prosody")),
        &[cond.prosody.len()],
        ECAPA,
    );
    let feats = cond.frame_features.expect("features");
    close(
        "e2e.features",
        sl(&feats),
        sl(&fx.a2("e2e.features")),
        feats.shape(),
        FRONTEND,
    );
    let opts = GenerateOptions {
        sampler: SamplerKind::Ddim { eta: 0.0 },
        steps: Some(10),
        seed: fx.int("e2e.seed") as u64,
        ..GenerateOptions::default()
    };
    let input = AudioInput::Samples {
        samples: &wave,
        sample_rate: 16000,
    };
    let motion =
        s2m_core::pipeline::generate(&model, &input, &opts, &mut CpuSampler::new(&model.denoiser)).expect("generate");
    assert_eq!(motion.frames(), n);
    assert_eq!(motion.prosody, cond.prosody, "Motion::prosody is the window's");
    let want = fx.a2("e2e.motion");
    rel("e2e.motion", sl(&motion.sample(0)), sl(&want), &[n, 129], SAMPLE_REL);
}
