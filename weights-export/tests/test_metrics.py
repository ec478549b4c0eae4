"""Evaluation metrics against closed-form values (weights-export/src/s2m_export/evaluate)."""

import math

import numpy as np
import pytest

from s2m_export.evaluate import metrics as M
from s2m_export.evaluate.run import compare_table


def _sine_motion(frames=300, freq=1.0, amp=0.2):
    t = np.arange(frames) / M.FPS
    m = np.zeros((frames, 129), np.float32)
    m[:, 0] = amp * np.sin(2 * np.pi * freq * t)  # one body value (joint 0, x)
    m[:, 39] = amp * np.sin(2 * np.pi * freq * t)  # one hand value
    return m


def test_autocorr_of_a_sine():
    # Pearson r of sin(wt) and sin(w(t + 5/30)) is cos(2 pi f 5/30) over whole periods
    # (305 frames: both 300-frame spans hold exactly 10 periods); abs tolerance 1e-3.
    m = _sine_motion(frames=305, freq=1.0)
    st = M.part_stats(m)
    want = math.cos(2 * math.pi * 1.0 * 5 / 30)
    assert abs(st["body"]["autocorr5"] - want) < 1e-3, st["body"]["autocorr5"]
    assert abs(st["hands"]["autocorr5"] - want) < 1e-3


def test_speed_and_range_of_a_sine():
    # Mean |d/dt a sin(wt)| = a w 2/pi for one moving joint; averaged over the 13 body joints.
    # The 5-frame mean scales a 1 Hz sine by sinc-like 0.9781 (|sum cos(w k/30)|/5, k=-2..2).
    a, f = 0.2, 1.0
    m = _sine_motion(freq=f, amp=a)
    gain = sum(math.cos(2 * math.pi * f * k / 30) for k in range(-2, 3)) / 5
    want = a * 2 * math.pi * f * 2 / math.pi * gain / 13
    st = M.part_stats(m)
    assert abs(st["body"]["speed"] - want) / want < 0.02, (st["body"]["speed"], want)  # rel 2%
    # range: (max - min) = 2a for one of 39 values, averaged.
    assert abs(st["body"]["range"] - 2 * a / 39) < 1e-3


def test_jitter_separates_smooth_from_noise():
    rng = np.random.default_rng(0)
    smooth = _sine_motion()
    noise = rng.standard_normal((300, 129)).astype(np.float32)
    # White noise: E|d2| / E|d1| = sqrt(6)/sqrt(2) = 1.732 (Gaussian abs means); rel 5%.
    assert abs(M.part_stats(noise)["body"]["jitter"] - math.sqrt(3)) < 0.09
    assert M.part_stats(smooth)["body"]["jitter"] < 0.3


def test_maxv_var_and_frechet():
    a = np.zeros((10, 129), np.float32)
    b = a.copy()
    b[5, 3] = 0.5
    assert M.max_v([a, b]) == pytest.approx(0.25)  # (0 + 0.5) / 2
    s = np.stack([a, a + 1.0])  # two samples differing by 1 everywhere: variance 0.25
    assert M.sample_variance([s]) == pytest.approx(0.25)
    rng = np.random.default_rng(1)
    x = rng.standard_normal((4000, 4))
    # Same distribution: FGD ~ 0 (sampling noise ~ d/n); shifted mean: + |delta|^2 = 4.
    assert M.fgd(x, rng.standard_normal((4000, 4))) < 0.02
    assert abs(M.fgd(x, x + np.array([1.0, 1.0, 1.0, 1.0])) - 4.0) < 1e-6


def test_beat_align_and_onsets():
    sr, frames = 16000, 90
    audio = np.zeros(frames * sr // 30, np.float32)
    rng = np.random.default_rng(2)
    for f in (20, 50):  # two bursts starting at frames 20 and 50
        s = f * sr // 30
        audio[s:s + 3000] = 0.3 * rng.standard_normal(3000)
    on = M.audio_onsets(audio, frames)
    assert set(on.tolist()) <= {19, 20, 21, 49, 50, 51} and len(on) == 2, on
    m = np.zeros((frames, 129), np.float32)
    # speed minima exactly at the onsets -> score near 1; shifted by 9 frames -> near 0
    t = np.arange(frames)
    m[:, 0] = np.cumsum(np.abs(np.sin(np.pi * (t - 20) / 30))) * 0.01
    near = M.beat_align(audio, m)
    m2 = np.zeros_like(m)
    m2[:, 0] = np.cumsum(np.abs(np.sin(np.pi * (t - 35) / 30))) * 0.01
    assert near > 0.6 > M.beat_align(audio, m2), (near, M.beat_align(audio, m2))


def test_compare_table_rows():
    res = {"summary": {"FGD": 1.0, "Var": 0.1, "MaxV": 0.2, "beat_align": 0.5},
           "validation": {"v": {"generated": {"body": {"speed": 1.0, "autocorr5": 0.9, "jitter": 0.3},
                                              "hands": {"speed": 2.0, "autocorr5": 0.8, "jitter": 1.5}},
                                "real": {"body": {"speed": 2.0, "jitter": 0.6},
                                         "hands": {"speed": 4.0, "jitter": 1.0}}}},
           "unseen": {"calm": {"hands": {"speed": 0.1}}, "excited": {"hands": {"speed": 0.3}}}}
    t = compare_table([("a", res)])
    assert "| a | 1.00 | 0.1000 | 0.2000 | 0.500 | 0.50 | 0.50 | 1.50 | 0.80 | 0.100 / 0.300 / - |" in t


def test_low_noise_fidelity_against_copy_and_mean():
    """`low_noise_fidelity` on a real model file whose denoiser is swapped for two closed forms:
    returning x_t unchanged (x0 MSE == copy MSE exactly; at t = 1 the hand speed of x_t is the
    clip's, within the noise sqrt(1 - abar_1) ~ 1e-3 adds) and returning 0, the normalised mean
    (x0 MSE == mean(x0^2); hand speed 0)."""
    import torch
    from torch import nn

    from s2m_export.data.clip import Clip
    from s2m_export.export import load
    from s2m_export.evaluate.run import low_noise_fidelity
    from conftest import ROOT

    model = load(ROOT / "tests" / "fixtures" / "model_tiny.safetensors")
    n = min(60, model.cfg.motion.max_frames)
    t = np.arange(n) / 30.0
    motion = (0.3 * np.sin(2 * np.pi * 1.5 * t)[:, None] * np.linspace(0.5, 1.5, 129)[None]
              ).astype(np.float32)
    audio = (0.1 * np.sin(2 * np.pi * 220 * np.arange(n * 16000 // 30) / 16000)).astype(np.float32)
    clip = Clip("s", "c", audio, motion, "mem")

    class Copy(nn.Module):
        def forward(self, x, t, e, uncond=False):
            return x

    class Zero(nn.Module):
        def forward(self, x, t, e, uncond=False):
            return torch.zeros_like(x)

    model.denoiser = Copy()
    f = low_noise_fidelity(model, [clip], seed=0)
    assert set(f) == {"1", "100", "300", "900"}
    for v in f.values():
        assert v["mse"] == v["copy_mse"]
    assert abs(f["1"]["hand_speed_ratio"] - 1) < 0.05  # bar: 5 % (measured 2.3e-4 at t = 1)
    assert f["1"]["copy_mse"] < f["100"]["copy_mse"] < f["300"]["copy_mse"]
    model.denoiser = Zero()
    f = low_noise_fidelity(model, [clip], seed=0)
    x0 = (torch.from_numpy(motion) - model.motion_mean) / model.motion_std
    assert f["1"]["mse"] == pytest.approx(float(x0.pow(2).mean()), rel=1e-6)
    assert f["1"]["hand_speed_ratio"] == 0.0  # the mean pose is constant: speed exactly 0


def test_fidelity_train_rows_leave_out_the_clips_training_left_out():
    """`fidelity_rows` with `min_clip_frames`: the train rows cover only the clips at least that
    long. With the denoiser returning 0, a row's x0 MSE is the mean of its clips' mean x0^2, so
    a short clip of large motion left in would move it (rel 1e-6)."""
    import torch
    from torch import nn

    from s2m_export.data.clip import Clip
    from s2m_export.export import load
    from s2m_export.evaluate.run import EvalConfig, fidelity_rows
    from conftest import ROOT

    model = load(ROOT / "tests" / "fixtures" / "model_tiny.safetensors")

    def clip(name, n, amp):
        t = np.arange(n) / 30.0
        m = (amp * np.sin(2 * np.pi * t)[:, None] * np.ones(129)[None]).astype(np.float32)
        a = (0.1 * np.sin(2 * np.pi * 220 * np.arange(n * 16000 // 30) / 16000)).astype(np.float32)
        return Clip("s", name, a, m, name)

    class Zero(nn.Module):
        def forward(self, x, t, e, uncond=False):
            return torch.zeros_like(x)

    model.denoiser = Zero()
    n = min(60, model.cfg.motion.max_frames)
    long, short = clip("long", n, 0.3), clip("short", n // 2, 3.0)
    x0 = (torch.from_numpy(long.motion) - model.motion_mean) / model.motion_std
    f = fidelity_rows(model, [long, short], [long], EvalConfig(min_clip_frames=n), log=lambda m: None)
    assert f["train"]["1"]["mse"] == pytest.approx(float(x0.pow(2).mean()), rel=1e-6)
    assert f["train"] == f["validation"]
    f = fidelity_rows(model, [long, short], [long], EvalConfig(), log=lambda m: None)
    assert f["train"]["1"]["mse"] > 2 * f["validation"]["1"]["mse"], "default: every clip"


def test_evaluate_reports_each_voice_and_takes_other_voices(tmp_path):
    """`evaluate --voices`: the unseen calm and excited rows are the means over the voices
    asked for, and each voice has its own row (the per-voice spread is larger than some bars'
    margins: weights-export/README.md, "How much the voice and the draw matter"). Tiny model,
    real clips, 1 sample."""
    from s2m_export.data import talkshow
    from s2m_export.evaluate import run as R
    from conftest import ROOT, need_espeak, need_talkshow

    root = need_talkshow()
    need_espeak()
    clips = talkshow.load_dir(root)
    voices = ("en-gb-scotland+m1", "en-029+f4")
    ec = R.EvalConfig(steps=2, samples=1, ae_steps=2, voices=voices, text="Hello there, friend.")
    res = R.evaluate(str(ROOT / "tests" / "fixtures" / "model_tiny.safetensors"), clips, ec,
                     tmp_path, log=lambda m: None)
    pv = res["unseen_per_voice"]
    assert set(pv) == {"calm", "excited"} and all(tuple(pv[s]) == voices for s in pv)
    for style in ("calm", "excited"):
        for part in ("body", "hands"):
            mean = np.mean([pv[style][v][part]["speed"] for v in voices])
            # equal samples per voice: the style's row is the mean of its voices' (rel 1e-9)
            assert res["unseen"][style][part]["speed"] == pytest.approx(mean, rel=1e-9)
    md = (tmp_path / "metrics.md").read_text()
    for v in voices:
        assert f"| {v} | " in md
    assert res["config"]["voices"] == voices
    # --seed 1 draws the unseen inputs' noise afresh (seed 0 keeps the committed draws)
    ec1 = R.EvalConfig(**{**ec.__dict__, "seed": 1})
    res1 = R.evaluate(str(ROOT / "tests" / "fixtures" / "model_tiny.safetensors"), clips, ec1,
                      tmp_path / "seed1", log=lambda m: None)
    assert res1["unseen"]["calm"]["hands"]["speed"] != res["unseen"]["calm"]["hands"]["speed"]
    assert res1["unseen"]["null"]["hands"]["speed"] != res["unseen"]["null"]["hands"]["speed"]


def test_snap_ratio_finds_an_isolated_jump():
    """A smooth sine has no snap (ratio near 1); one value stepping by 1 rad between two frames
    and staying there is a snap of about (step / local step) - planted at frame 150."""
    m = _sine_motion()
    base = M.snap_ratio(m)
    assert base < 2.0
    m2 = m.copy()
    m2[150:, 60] += 1.0
    d = np.linalg.norm(np.diff(m2, axis=0), axis=1)
    assert M.snap_ratio(m2) == pytest.approx(d[149] / np.median(d[134:165]), rel=1e-9)
    assert M.snap_ratio(m2) > 20


def test_chunk_shuffle_leaves_no_chunk_in_place():
    rng = np.random.default_rng(0)
    a = np.repeat(np.arange(5, dtype=np.float32), 16000)[:-100]  # 5 chunks, the last partial
    for _ in range(20):
        s = M.shuffle_chunks(a, rng)
        assert len(s) == len(a) and sorted(np.unique(s)) == list(range(5))
        starts = [s[i * 16000] for i in range(4)]
        assert all(v != i for i, v in enumerate(starts)), starts


def test_timing_r_rewards_motion_on_the_speech():
    """Motion whose speed follows the speech's envelope scores high; the same motion against
    the chunk-shuffled speech scores about zero."""
    frames = 300
    t = np.arange(frames * 16000 // 30) / 16000
    env = (np.sin(2 * np.pi * 0.7 * t) > 0.3).astype(np.float32)
    a = (0.3 * env * np.sin(2 * np.pi * 200 * t)).astype(np.float32)
    rms = M.frame_rms(a, frames)
    m = np.zeros((frames, 129))
    m[:, 0] = np.cumsum(rms)  # speed = the speech's level
    assert M.timing_r(a, m) > 0.9
    r = [M.timing_r(M.shuffle_chunks(a, np.random.default_rng(s)), m) for s in range(10)]
    assert abs(np.mean(r)) < 0.3


def test_prominent_minima_ignore_small_dips():
    s = np.array([5, 4, 3, 4, 5, 4.9, 5, 4, 1, 4, 5], dtype=float)
    assert M.prominent_minima(s, 1.5).tolist() == [2, 8]
    assert M.prominent_minima(s, 2.5).tolist() == [8]
    assert M.prominent_minima(s, 0.05).tolist() == [2, 5, 8]
