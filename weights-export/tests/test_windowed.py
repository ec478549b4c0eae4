"""The windowed sampler: `s2m_export.windowed` (the PyTorch reference, its docstring the
specification) against the Python whole-file sampler, against the Rust loop through the `s2m`
binary (`crates/s2m-core/src/windowed.rs`), and `evaluate`'s windowed rows.

Rust vs the reference: `s2m generate --device cpu` on 5 s of 16 kHz speech-like audio (150
frames) with windows of 1-2 s (4 to 11 windows, so 3 to 10 seams, and in one case a last
window moved earlier), both tiny fixture models, DDIM and DDPM, 1 and 2 samples, a caller's
prosody vector and a seed that wraps. Bar: max abs <= 1e-4 on the denormalised motion (`TOL`,
radians, every sample, frame and value). Measured on a 2-core AMD EPYC VM, debug binary:
1.9e-6 (model_tiny, DDIM-10, 2 samples), 2.7e-6 (model_tiny_frames, DDPM-10), 1.4e-5
(model_tiny_frames, DDIM-8 eta 0.5, --prosody, seed 2^64 - 5; the worst element in window 0,
i.e. float32 rounding of the two implementations, not the seams). Planted once in the
reference (`windowed.generate(_plant=...)`, model_tiny DDIM-10 case): the pinned frames taken
one frame late gives max abs 3.5e-2, the crossfade weights reversed 0.80 - both fail the bar.
"""

import re
import subprocess

import numpy as np
import pytest
import torch

from conftest import FIXTURES, need, need_talkshow
from s2m_export import audio, diffusion, windowed as W
from s2m_export import frame_features as ff
from s2m_export import noise as portable_noise
from s2m_export.export import load
from s2m_export.mdm import guided
from test_train import TIMEOUT, _cli_binary

SR = 16000
TOL = 1e-4  # max abs, denormalised motion (radians): the module docstring's measurement
TINY = FIXTURES / "model_tiny.safetensors"
TINY_FRAMES = FIXTURES / "model_tiny_frames.safetensors"


def _speechlike(n: int, seed: int) -> np.ndarray:
    """Noise under a 4 Hz syllable envelope with a 130 Hz buzz (as test_train's), 16 kHz."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / SR
    env = np.clip(np.sin(2 * np.pi * 4 * t + rng.uniform(0, 6)), 0, None) ** 2
    buzz = np.sign(np.sin(2 * np.pi * 130 * t)) * 0.3
    return (0.3 * env * (buzz + 0.5 * rng.standard_normal(n).clip(-3, 3) / 3)).astype(np.float32)


def _worst(got: np.ndarray, want: np.ndarray, spans) -> tuple[float, str]:
    """Max abs difference and a description of the worst element (sample, frame, value, the
    window(s) holding that frame), with the rel L2."""
    d = np.abs(got.astype(np.float64) - want)
    i = np.unravel_index(int(d.argmax()), d.shape)
    frame = i[-2]
    inside = [k for k, (s, e) in enumerate(spans) if s <= frame < e]
    rel = np.linalg.norm(got - want) / np.linalg.norm(want)
    return float(d.max()), (f"max abs {d.max():.3g} at {tuple(int(v) for v in i)} (frame {frame}, "
                            f"windows {inside}): got {got[i]:.7g}, want {want[i]:.7g}; "
                            f"rel L2 {rel:.3g}")


# --- the reference on its own -------------------------------------------------------------

def test_plan_is_the_rust_streamers():
    # windowed.rs tests: 69 frames, W 20, O 6 -> these five windows.
    assert W.plan(69, 20, 6) == [(0, 20), (14, 34), (28, 48), (42, 62), (49, 69)]
    assert W.plan(20, 20, 6) == [(0, 20)] and W.plan(7, 20, 6) == [(0, 7)]
    assert W.plan(21, 20, 6) == [(0, 20), (1, 21)]
    for n in range(1, 200):
        for w, o in ((20, 6), (48, 24), (30, 18), (5, 4)):
            spans = W.plan(n, w, o)
            assert len(spans) == W.count(w, o, n)
            assert spans[0][0] == 0 and spans[-1][1] == n
            assert all(e - s <= w for s, e in spans)
            # every window overlaps the previous by at least O frames
            assert all(spans[k][0] <= spans[k - 1][1] - o for k in range(1, len(spans)))
    for bad in ((1, 1, 0), (65, 30, 15), (20, 20, 5), (20, 0, 0), (20, 6, 6)):
        with pytest.raises(ValueError):
            W.resolve(64, *bad)
    assert W.window_seed(5, 0) == 5
    assert W.window_seed(2**64 - 1, 1) == (2**64 - 1 + W.WINDOW_SEED_STRIDE) % 2**64


def test_free_sampling_is_diffusion_sample_bit_for_bit():
    """Without a seam the reference's loop is `diffusion.sample` (DDPM and DDIM, eta 0.5)."""
    m = load(TINY)
    e = torch.randn(2, 16, generator=torch.Generator().manual_seed(1))

    def fn(x, t):
        return guided(m.denoiser, x, t, e, 2.5)

    for sampler, spacing in (("ddim", "ddim6"), ("ddpm", "6")):
        sched = diffusion.Schedule.make(spacing)
        nz = torch.from_numpy(portable_noise.batch_noise(3, 2, sched.num_steps, 17))
        want = diffusion.sample(fn, sched, nz, sampler, 0.5)
        got = W.sample_inpainted(fn, sched, nz, sampler, 0.5)
        assert torch.equal(got, want), sampler


def test_the_seam_replaces_x_t_before_every_denoiser_call():
    """What the denoiser sees on the first P frames at spaced step j is exactly
    f32(sqrt(abar_j)) known + f32(sqrt(1 - abar_j)) eps, the same eps at every step, drawn
    from the window's streams after x_T and the steps' z."""
    sched = diffusion.Schedule.make("ddim5")
    nz = torch.from_numpy(portable_noise.batch_noise(9, 2, sched.num_steps, 10, 4))
    known = torch.randn(2, 3, 4, generator=torch.Generator().manual_seed(2))
    eps = torch.from_numpy(W.seam_noise(9, 2, sched.num_steps, 10, 3, 4))
    seen = []

    def fn(x, t):
        seen.append((int(t[0]), x.clone()))
        return x

    W.sample_inpainted(fn, sched, nz, "ddim", 0.0, known, eps)
    assert [t for t, _ in seen] == list(sched.timesteps[::-1])
    for (t, x), j in zip(seen, range(sched.num_steps - 1, -1, -1)):
        ab = sched.alphas_cumprod[j]
        want = (torch.tensor(np.sqrt(ab), dtype=torch.float64).float() * known
                + torch.tensor(np.sqrt(1 - ab), dtype=torch.float64).float() * eps)
        assert torch.equal(x[:, :3], want), f"step {j}"
    # eps is the stream after x_T and the K steps' z: [K+1, 10, 4] elements, then P x 4.
    assert np.array_equal(W.seam_noise(9, 2, 5, 10, 3, 4)[1],
                          portable_noise.normals(10, 12, 6 * 10 * 4).reshape(3, 4))


@pytest.mark.parametrize("model_path", [TINY, TINY_FRAMES], ids=["tiny", "tiny_frames"])
def test_one_window_is_the_whole_file_sampler(model_path):
    """Audio that fits one window: the reference is the whole-file sampler bit for bit -
    prosody (and frame features) of the clip, portable noise of `seed`, guided DDIM, x0 * std
    + mean. A model without frame features reads the whole clip (the partial frame too), one
    with frame features exactly [0, sample_of(N))."""
    m = load(model_path)
    a = _speechlike(SR + 250, 4)  # 30 frames and 250 samples
    n = 30
    got = W.generate(m, a, steps=6, seed=11, num_samples=2)
    assert got.spans == [(0, n)] and got.seams == []
    span = a if not m.cfg.denoiser.frame_features else a[:ff.sample_bound(n)]
    e, mfa = ff.encode(m.prosody_encoder, m.gcmvn_mean, m.gcmvn_std, span)
    kind = m.cfg.denoiser.frame_features
    fr = None
    if kind:
        fr = torch.from_numpy(ff.features(kind, span, n, mfa)).unsqueeze(0).expand(2, -1, -1)
    pros = e.unsqueeze(0).expand(2, -1)
    sched = diffusion.Schedule.make("ddim6")
    nz = torch.from_numpy(portable_noise.batch_noise(11, 2, 6, n))
    with torch.no_grad():
        x0 = diffusion.sample(lambda x, t: guided(m.denoiser, x, t, pros, 2.5, frames=fr),
                              sched, nz, "ddim", 0.0)
    want = (x0 * m.motion_std + m.motion_mean).numpy()
    assert np.array_equal(got.motion, want)


# --- the Rust loop against the reference ----------------------------------------------------

@pytest.fixture(scope="module")
def exe():
    found = _cli_binary()
    need(found is not None, "no s2m binary (cargo build -p s2m-cli)", env="S2M_REQUIRE_CLI")
    return found


def _crossfade_flag(exe) -> str | None:
    """`--crossfade`'s unit ("frames" / "seconds") when this binary has the flag, else None
    (then the CLI's crossfade is `windowed.default_crossfade`)."""
    h = subprocess.run([str(exe), "generate", "--help"], capture_output=True, text=True,
                       timeout=TIMEOUT, check=False).stdout
    m = re.search(r"--crossfade\b(.*?)(?:\n\s*-|\Z)", h, re.S)
    if m is None:
        return None
    return "seconds" if "second" in m.group(1) else "frames"


# (model, sampler, steps, eta, seed, samples, window s, overlap s, crossfade frames or None,
#  prosody override): W / O frames = 30 x seconds; 5 s + 300 samples = 150 frames.
CASES = {
    "tiny-ddim10-2samples": (TINY, "ddim", 10, 0.0, 7, 2, 1.6, 0.8, None, False),
    "frames-ddpm10": (TINY_FRAMES, "ddpm", 10, 0.0, 3, 1, 1.0, 0.6, None, False),
    "frames-ddim8-eta0.5-prosody-bigseed": (TINY_FRAMES, "ddim", 8, 0.5, 2**64 - 5, 1, 2.0, 1.0,
                                            None, True),
}


def _run_both(exe, tmp_path, case, plant: str = ""):
    model_path, sampler, steps, eta, seed, k, win_s, ov_s, _, with_prosody = CASES[case]
    wav = tmp_path / "speech.wav"
    audio.write_wav(wav, _speechlike(5 * SR + 300, 1), SR)
    a, sr = audio.read_wav(wav)  # exactly the samples the binary decodes
    assert sr == SR
    w, o = round(win_s * 30), round(ov_s * 30)
    args = [str(exe), "generate", str(wav), "--model", str(model_path), "-o",
            str(tmp_path / "rust.npy"), "--device", "cpu", "--quiet", "--sampler", sampler,
            "--steps", str(steps), "--seed", str(seed), "--num-samples", str(k),
            "--window", str(win_s), "--overlap", str(ov_s)]
    if sampler == "ddim":
        args += ["--eta", str(eta)]
    unit = _crossfade_flag(exe)
    c = 6 if unit else W.default_crossfade(o)
    if unit:
        args += ["--crossfade", str(c / 30 if unit == "seconds" else c)]
    prosody = None
    if with_prosody:
        v = np.random.default_rng(8).standard_normal(16).astype(np.float32)
        prosody = torch.from_numpy(v / np.linalg.norm(v))
        np.save(tmp_path / "e.npy", prosody.numpy())
        args += ["--prosody", str(tmp_path / "e.npy")]
    r = subprocess.run(args, capture_output=True, text=True, timeout=TIMEOUT, check=False)
    assert r.returncode == 0, r.stderr
    rust = np.load(tmp_path / "rust.npy")
    ref = W.generate(load(model_path), a, sampler=sampler, steps=steps, eta=eta, seed=seed,
                     num_samples=k, window=w, overlap=o, crossfade=c, prosody=prosody,
                     _plant=plant)
    want = ref.motion if k > 1 else ref.motion[0]
    assert rust.shape == want.shape == ((k,) if k > 1 else ()) + (150, 129)
    how = f"--crossfade in {unit}" if unit else "the CLI's default"
    print(f"{case}: W {w}, O {o}, C {c} frames ({how})")
    return rust, want, ref


@pytest.mark.parametrize("case", list(CASES))
def test_rust_windowed_loop_matches_the_reference(exe, tmp_path, case):
    rust, want, ref = _run_both(exe, tmp_path, case)
    assert len(ref.spans) >= 3 and len(ref.seams) >= 2, ref.spans
    err, msg = _worst(rust, want, ref.spans)
    print(f"{case}: {len(ref.spans)} windows {ref.spans}; {msg}")
    # max abs <= 1e-4 (radians) on the denormalised motion, every sample, frame and value.
    assert err <= TOL, f"{case}: Rust vs reference {msg}"


@pytest.mark.parametrize("plant", ["late", "reversed"])
def test_a_planted_bug_in_the_reference_fails_the_comparison(exe, tmp_path, plant):
    """The comparison has teeth: a one-frame shift of the pinned frames, or the crossfade
    weights reversed, in the reference puts it far beyond TOL from the binary."""
    rust, want, ref = _run_both(exe, tmp_path, "tiny-ddim10-2samples", plant=plant)
    err, msg = _worst(rust, want, ref.spans)
    print(f"planted {plant!r}: {msg}")
    assert err > TOL, f"planted {plant!r} went unnoticed: {msg}"
    # ... and it is the seams that differ: window 0's frames before its crossfade are untouched.
    first = ref.seams[0].pinned_end
    assert np.abs(rust[..., :first, :] - want[..., :first, :]).max() <= TOL


# --- evaluate's windowed rows ---------------------------------------------------------------

def _clips(n_clips: int, frames: int):
    from s2m_export.data.clip import Clip

    rng = np.random.default_rng(3)
    out = []
    for i in range(n_clips):
        t = np.arange(frames) / 30.0
        mot = (0.2 * np.sin(2 * np.pi * (0.5 + i) * t)[:, None]
               * rng.standard_normal(129)[None]).astype(np.float32)
        out.append(Clip("spk", f"c{i}", _speechlike(frames * SR // 30, 10 + i), mot, "mem"))
    return out


def test_evaluate_windowed_section_on_the_tiny_model():
    """`windowed_section` on two 64-frame clips with windows of 24 (overlap 8, crossfade 4:
    4 windows, 3 seams each): every metric is finite, the seams are the plan's, and the
    markdown shows the windowed column beside the whole-clip one."""
    from s2m_export.evaluate import autoencoder as aem
    from s2m_export.evaluate import run as R

    m = load(TINY)
    clips = _clips(2, 64)
    ec = R.EvalConfig(steps=2, samples=2, window=24, overlap=8, crossfade=4)
    mean, std = m.motion_mean.numpy(), m.motion_std.numpy()
    ae = aem.train_ae(aem.windows_of([(c.motion - mean) / std for c in clips], stride=4),
                      steps=2, seed=0, log=lambda s: None)

    def codes(ms):
        return aem.codes(ae, aem.windows_of([(x - mean) / std for x in ms], stride=8))

    whole = []
    for i, c in enumerate(clips):
        e, f = R.condition_of(m, c.audio_span(0, 64), 64)
        whole.append(R.generate(m, e, 64, ec, ec.seed + i, f))
    wd = R.windowed_section(m, clips, ec, whole, codes, [c.motion for c in clips],
                            log=lambda s: None)
    assert (wd["window"], wd["overlap"], wd["crossfade"]) == (24, 8, 4)
    assert W.plan(64, 24, 8) == [(0, 24), (16, 40), (32, 56), (40, 64)]
    for r in wd["validation"].values():
        assert (r["windows"], r["seams"]) == (4, 3)
        for col in ("windowed", "whole"):
            assert all(np.isfinite(v) for v in r[col].values()), r[col]
    for k, v in {**wd["summary"], **wd["whole_clip"]}.items():
        assert np.isfinite(v), k
    # The reference's own motion is what was measured (seed ec.seed + i, clip i).
    run = W.generate(m, clips[1].audio_span(0, 64), steps=2, seed=1, num_samples=2,
                     window=24, overlap=8, crossfade=4)
    from s2m_export.evaluate import metrics as M
    jumps = [j for s in run.seams for j in s.jumps]
    assert jumps == [*range(19, 24), *range(35, 40), *range(51, 56)]
    want = np.mean([M.snap_ratio_at(x, jumps) for x in run.motion])
    assert wd["validation"]["val spk/c1"]["windowed"]["seam_jump"] == pytest.approx(want, rel=1e-12)
    res = {"summary": {"FGD": 1.0, "Var": 0.1, "MaxV": 0.2, "beat_align": 0.3,
                       "energy_speed_r": 0.0},
           "validation": {"val spk/c0": {"generated": {"hands": {"speed": 0.5}}}},
           "windowed": wd}
    md = "\n".join(R.windowed_markdown(res))
    assert "windows of 24 frames, overlap 8, crossfade 4" in md
    assert "| seam_jump |" in md and "| val spk/c0 | 4 |" in md


def test_snap_ratio_at_the_seams():
    """`snap_ratio_at` is `snap_ratio`'s ratio at the given jumps only: a planted step is found
    at its own index and not at others."""
    from s2m_export.evaluate import metrics as M

    t = np.arange(300) / 30.0
    m = (0.3 * np.sin(2 * np.pi * 0.7 * t)[:, None] * np.ones(129)[None]).astype(np.float32)
    m[150:, 60] += 1.0
    assert M.snap_ratio_at(m, [149]) == pytest.approx(M.snap_ratio(m), rel=1e-12)
    assert M.snap_ratio_at(m, range(10, 20)) < 2.0
    assert np.isnan(M.snap_ratio_at(m, [400]))


def test_evaluate_runs_windowed_on_real_clips(tmp_path):
    """`evaluate` end to end with `window` set (tiny model, real clips, 1 voice): the windowed
    section is in metrics.json and metrics.md, and its clips have seams."""
    import json

    from s2m_export.data import talkshow
    from s2m_export.evaluate import run as R
    from conftest import need_espeak

    clips = talkshow.load_dir(need_talkshow())
    need_espeak()
    ec = R.EvalConfig(steps=2, samples=1, ae_steps=2, voices=("en-us+m3",), text="Hello there.",
                      window=40, overlap=12)
    res = R.evaluate(str(TINY), clips, ec, tmp_path, log=lambda s: None)
    wd = json.loads((tmp_path / "metrics.json").read_text())["windowed"]
    assert (wd["window"], wd["overlap"], wd["crossfade"]) == (40, 12, 6)  # default crossfade min(15, 12 // 2)
    assert all(r["seams"] >= 1 for r in wd["validation"].values())
    assert set(wd["validation"]) == set(res["validation"])
    assert "Windowed generation of the validation clips" in (tmp_path / "metrics.md").read_text()
