"""Denoiser training: SPEC §5 loss semantics, MDM's positional-encoding dropout, window
preparation, and the toy preset end to end (train, resume, 2-process DDP on gloo, export, and
the Rust CLI generating from the export).

The end-to-end runs use small BEAT2-format files this module writes (3 s of amplitude-modulated
noise each), so they need no shared data. Each run is a subprocess with one torch thread.
"""

import dataclasses
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn

from s2m_export import audio, diffusion, export
from s2m_export.config import SMPLX_JOINTS, preset
from s2m_export.data.clip import Clip
from s2m_export.data import windows as win
from s2m_export.ecapa_tdnn import ECAPA_TDNN
from s2m_export.mdm import MDM, guided
from s2m_export.train import denoiser as dn

from conftest import ROOT, need, need_espeak

SRC = Path(__file__).resolve().parents[1] / "src"
FPS, SR = 30, 16000
CLIPS = ["2_scott_0_1_1", "2_scott_0_2_2", "4_lawrence_0_1_1"]  # 3 s each: all train (< 5 s)
TIMEOUT = 240  # seconds per subprocess: a toy run takes ~5 s (DDP ~10 s) on a free core


def _env() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(SRC) + os.pathsep + env.get("PYTHONPATH", "")
    env["OMP_NUM_THREADS"] = "1"
    return env


def _run(args: list[str], cwd: Path) -> subprocess.CompletedProcess:
    r = subprocess.run(args, cwd=cwd, env=_env(), capture_output=True, text=True,
                       timeout=TIMEOUT, check=False)
    assert r.returncode == 0, f"{' '.join(args)}\nrc {r.returncode}\n{r.stdout}\n{r.stderr[-4000:]}"
    return r


def _train_cmd(data: Path, out: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "s2m_export", "train", "--beat2", str(data), "--preset", "toy",
            "--encoder", "random", "--out", str(out), "--threads", "1", *extra]


def _speechlike(n: int, rng: np.random.Generator) -> np.ndarray:
    """Noise under a 4 Hz syllable envelope with a 130 Hz voiced buzz: loud and quiet spans."""
    t = np.arange(n) / SR
    env = np.clip(np.sin(2 * np.pi * 4 * t + rng.uniform(0, 6)), 0, None) ** 2
    buzz = np.sign(np.sin(2 * np.pi * 130 * t)) * 0.3
    return (0.3 * env * (buzz + 0.5 * rng.standard_normal(n).clip(-3, 3) / 3)).astype(np.float32)


def _one_clip_and_tiny_encoder(frames: int, seed: int):
    """One random clip of `frames` frames, a seeded tiny encoder and a flat gcmvn."""
    rng = np.random.default_rng(seed)
    clips = [Clip("a", "a1", _speechlike(frames * SR // FPS, rng),
                  rng.standard_normal((frames, 129)).astype(np.float32), "mem")]
    torch.manual_seed(0)
    enc = ECAPA_TDNN(preset("tiny").prosody_encoder).eval()
    return clips, enc, torch.full((80,), 10.0), torch.full((80,), 3.0)


@pytest.fixture(scope="module")
def beat2_dir(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("beat2")
    (root / "smplxflame_30").mkdir()
    (root / "wave16k").mkdir()
    rng = np.random.default_rng(0)
    for name in CLIPS:
        frames = 90
        # smooth random-walk joint angles around 0 (std well above the 0.01 rad floor)
        poses = (0.02 * np.cumsum(rng.standard_normal((frames, 165)), axis=0)).astype(np.float32)
        np.savez(root / "smplxflame_30" / f"{name}.npz", poses=poses,
                 trans=np.zeros((frames, 3), np.float32), betas=np.zeros(300, np.float32),
                 mocap_frame_rate=np.array(30))
        audio.write_wav(root / "wave16k" / f"{name}.wav", _speechlike(frames * SR // FPS, rng), SR)
    return root


@pytest.fixture(scope="module")
def toy_run(beat2_dir, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("toy") / "run"
    _run(_train_cmd(beat2_dir, out), cwd=SRC.parent)
    return out


def _ck(path: Path) -> dict:
    return torch.load(str(path), map_location="cpu", weights_only=False)


# ------------------------------------------------------------------------------ end to end


def test_toy_train_outputs(toy_run, beat2_dir):
    for f in ("model.safetensors", "checkpoint.pt", "loss.png", "train_report.json"):
        assert (toy_run / f).is_file(), f
    assert (toy_run / "loss.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    ck = _ck(toy_run / "checkpoint.pt")
    assert ck["step"] == 4 and [h["step"] for h in ck["history"]] == [1, 2, 3, 4]
    assert all(np.isfinite(h["loss"]) and h["loss"] > 0 for h in ck["history"])
    assert ck["train_config"]["steps"] == 4 and ck["train_config"]["model_preset"] == "tiny"

    m = export.load(toy_run / "model.safetensors")  # the strict loader
    assert m.cfg.preset == "tiny"
    # toy preset lengths "16,32": max_frames is the longest window
    assert m.cfg.motion.max_frames == 32 and m.cfg.denoiser.max_len >= 33
    assert "3 training clips" in m.cfg.provenance.data and m.cfg.provenance.seed == 0
    # the export is the EMA denoiser of the last checkpoint, bit for bit
    sd = m.denoiser.state_dict()
    assert sd.keys() == ck["ema"].keys()
    for k, v in ck["ema"].items():
        assert torch.equal(sd[k], v.float()), k
    assert not all(torch.equal(ck["ema"][k], ck["model"][k]) for k in ck["ema"])  # EMA != raw
    # motion statistics: per-column mean/std of all training frames, recomputed from the npz
    # files with the SPEC §6 joint list (rtol 1e-5: float64 -> float32)
    cols = [3 * j + c for j in SMPLX_JOINTS for c in range(3)]
    allm = np.concatenate([np.load(beat2_dir / "smplxflame_30" / f"{n}.npz")["poses"][:, cols]
                           for n in CLIPS]).astype(np.float64)
    np.testing.assert_allclose(m.motion_mean.numpy(), allm.mean(0), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(m.motion_std.numpy(), np.maximum(allm.std(0), 0.01), rtol=1e-5)


def test_toy_init_starts_from_a_model_files_denoiser(toy_run, beat2_dir, tmp_path):
    """`--init MODEL`: the run starts from MODEL's (EMA) denoiser weights - with --steps 0 the
    export is that denoiser bit for bit (max abs 0), and the run keeps MODEL's motion
    normalisation, also when MODEL's differs from this run's data (the weights were trained in
    it)."""
    out = tmp_path / "cont"
    src = toy_run / "model.safetensors"
    _run(_train_cmd(beat2_dir, out, "--init", str(src), "--steps", "0"), cwd=SRC.parent)
    got, ref = export.load(out / "model.safetensors"), export.load(src)
    for k, v in ref.denoiser.state_dict().items():
        assert torch.equal(got.denoiser.state_dict()[k], v), k
    _run(_train_cmd(beat2_dir, out, "--init", str(src), "--steps", "2"), cwd=SRC.parent)
    moved = export.load(out / "model.safetensors").denoiser.state_dict()
    assert not torch.equal(moved["output_process.poseFinal.weight"],
                           ref.denoiser.state_dict()["output_process.poseFinal.weight"])
    other = SRC.parents[1] / "tests" / "fixtures" / "model_tiny.safetensors"
    r = _run(_train_cmd(beat2_dir, tmp_path / "x", "--init", str(other), "--steps", "0"),
             cwd=SRC.parent)
    got, theirs = export.load(tmp_path / "x" / "model.safetensors"), export.load(other)
    own = export.load(src)
    assert not torch.equal(theirs.motion_mean, own.motion_mean)  # other data's statistics
    for name in ("motion_mean", "motion_std"):
        assert torch.equal(getattr(got, name), getattr(theirs, name)), name


def test_toy_resume(toy_run, beat2_dir, tmp_path):
    out = tmp_path / "run"
    shutil.copytree(toy_run, out)
    before = _ck(out / "checkpoint.pt")
    r = _run(_train_cmd(beat2_dir, out, "--resume", str(out / "checkpoint.pt"), "--steps", "6"),
             cwd=SRC.parent)
    assert "at step 4" in r.stderr and "after 6 steps" in r.stdout
    ck = _ck(out / "checkpoint.pt")
    assert ck["step"] == 6 and [h["step"] for h in ck["history"]] == [1, 2, 3, 4, 5, 6]
    assert ck["history"][:4] == before["history"]  # the first four entries carried over
    # AdamW continued (its per-parameter step count is 6, not 2)
    assert {float(s["step"]) for s in ck["opt"]["state"].values()} == {6.0}
    assert not torch.equal(ck["ema"]["output_process.poseFinal.weight"],
                           before["ema"]["output_process.poseFinal.weight"])
    assert export.load(out / "model.safetensors").cfg.motion.max_frames == 32


def test_toy_ddp_two_processes(beat2_dir, tmp_path):
    out = tmp_path / "ddp"
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", "2",
           "-m", "s2m_export", "train", "--beat2", str(beat2_dir), "--preset", "toy",
           "--encoder", "random", "--out", str(out), "--threads", "1"]
    _run(cmd, cwd=SRC.parent)
    m = export.load(out / "model.safetensors")
    report = json.loads((out / "train_report.json").read_text())
    assert report["world"] == 2 and report["steps"] == 4
    assert _ck(out / "checkpoint.pt")["step"] == 4
    assert m.cfg.motion.max_frames == 32


def _cli_binary() -> Path | None:
    target = Path(os.environ.get("CARGO_TARGET_DIR", ROOT / "target"))
    found = [p for p in (target / "release" / "s2m", target / "debug" / "s2m") if p.is_file()]
    return max(found, key=lambda p: p.stat().st_mtime) if found else None


def _reference_generate(model_path: Path, wav: Path, steps: int, seed: int) -> np.ndarray:
    """The PyTorch reference of `s2m generate --sampler ddim --steps N --seed S` (eta 0, the
    model's guidance): WAV -> fbank -> gcmvn -> encoder -> guided DDIM on portable noise."""
    m = export.load(model_path)
    x, sr = audio.read_wav(wav)
    fb = audio.frontend(x, sr)
    with torch.no_grad():
        e = m.prosody_encoder(audio.gcmvn(fb, m.gcmvn_mean, m.gcmvn_std).unsqueeze(0))
    frames = len(x) * FPS // sr
    sched = diffusion.Schedule.make(f"ddim{steps}")
    nz = diffusion.portable_sample_noise(seed, sched.num_steps, frames, 129)
    g = m.cfg.diffusion.guidance_scale
    x0 = diffusion.sample(lambda xt, t: guided(m.denoiser, xt, t, e, g), sched, nz, "ddim", 0.0)
    return (x0 * m.motion_std + m.motion_mean).numpy()


def _cli_matches_reference(model: Path, tmp_path: Path) -> Path:
    """`s2m generate` (DDIM-4, CPU) on a 1 s WAV (30 frames <= the toy model's 32) against the
    reference's sample: rel L2 <= 1e-4, SPEC §9's CLI round-trip bar (the Rust CLI's own tests
    measure ~1e-6). Returns the s2m binary."""
    exe = _cli_binary()
    target = os.environ.get("CARGO_TARGET_DIR", ROOT / "target")
    need(exe is not None, f"no s2m binary in {target}/{{release,debug}} "
         "(cargo build --release -p s2m-cli)", env="S2M_REQUIRE_CLI")
    wav = tmp_path / "one_second.wav"
    audio.write_wav(wav, _speechlike(SR, np.random.default_rng(5)), SR)
    out = tmp_path / "x.npy"
    r = subprocess.run([str(exe), "generate", str(wav), "--model", str(model), "-o", str(out),
                        "--sampler", "ddim", "--steps", "4", "--device", "cpu"],
                       capture_output=True, text=True, timeout=TIMEOUT, check=False)
    assert r.returncode == 0, r.stderr
    x = np.load(out)
    assert x.shape == (30, 129) and x.dtype == np.float32 and np.isfinite(x).all()
    ref = _reference_generate(model, wav, steps=4, seed=0)
    assert np.linalg.norm(x - ref) / np.linalg.norm(ref) <= 1e-4
    return exe


def test_rust_cli_generates_from_toy_export(toy_run, tmp_path):
    model = toy_run / "model.safetensors"
    exe = _cli_matches_reference(model, tmp_path)
    # 2 s = 60 frames is over the toy model's 32: generated in overlapping windows, every frame
    long = tmp_path / "two_seconds.wav"
    audio.write_wav(long, _speechlike(2 * SR, np.random.default_rng(6)), SR)
    r = subprocess.run([str(exe), "generate", str(long), "--model", str(model), "-o",
                        str(tmp_path / "y.npy"), "--steps", "2", "--device", "cpu",
                        "--overlap", "0.3"],
                       capture_output=True, text=True, timeout=TIMEOUT, check=False)
    assert r.returncode == 0, r.stderr
    y = np.load(tmp_path / "y.npy")
    assert y.shape == (60, 129) and np.isfinite(y).all()


def test_banded_toy_export_round_trips_through_the_rust_cli(toy_run, beat2_dir, tmp_path):
    """`train --attn-window 3 --init MODEL` (the demo recipe's last stage, at toy size): the
    export carries `attn_window` 3 in its config, its attention is banded (x0 differs from the
    same weights at full attention), and the Rust CLI generates the reference's sample from it
    (rel L2 <= 1e-4, SPEC §9's CLI round-trip bar)."""
    out = tmp_path / "band"
    _run(_train_cmd(beat2_dir, out, "--init", str(toy_run / "model.safetensors"),
                    "--attn-window", "3"), cwd=SRC.parent)
    model = out / "model.safetensors"
    m = export.load(model)
    assert m.cfg.denoiser.attn_window == 3
    g = torch.Generator().manual_seed(0)
    x = torch.randn(1, 30, 129, generator=g)
    p = torch.randn(1, m.cfg.denoiser.prosody_dim, generator=g)
    t = torch.tensor([500])
    with torch.no_grad():
        banded = m.denoiser(x, t, p)
        m.denoiser.cfg.attn_window = 0
        full = m.denoiser(x, t, p)
    assert (banded - full).abs().max() > 1e-3
    _cli_matches_reference(model, tmp_path)


def test_cond_noise_stays_on_the_unit_sphere():
    """`--cond-noise σ`: σ 0 returns the vectors unchanged and draws nothing (the generator's
    next draw is the same); otherwise unit vectors near the originals (mean cosine about
    1/sqrt(1 + σ²·E) for E values), each moved."""
    e = nn.functional.normalize(torch.randn(64, 128, generator=torch.Generator().manual_seed(1)), dim=-1)
    g = torch.Generator().manual_seed(2)
    assert dn.cond_noise(e, 0.0, g) is e
    assert torch.equal(torch.rand(3, generator=g), torch.rand(3, generator=torch.Generator().manual_seed(2)))
    y = dn.cond_noise(e, 0.06, torch.Generator().manual_seed(3))
    assert torch.allclose(y.norm(dim=-1), torch.ones(64), atol=1e-6)
    cos = (y * e).sum(-1)
    want = 1 / (1 + 0.06 ** 2 * 128) ** 0.5
    assert abs(float(cos.mean()) - want) < 0.03 and bool((cos < 1 - 1e-4).all())


# ------------------------------------------------------------------------ loss semantics


def test_velocity_loss_matches_formula():
    g = torch.Generator().manual_seed(0)
    p = torch.randn(3, 7, 129, generator=g)
    t = torch.randn(3, 7, 129, generator=g)
    pn, tn = p.double().numpy(), t.double().numpy()
    # SPEC §5: mean over b, n < N-1 and all 129 features of ((p[n+1]-p[n]) - (t[n+1]-t[n]))^2
    total = 0.0
    for b in range(3):
        for n in range(6):
            total += float((((pn[b, n + 1] - pn[b, n]) - (tn[b, n + 1] - tn[b, n])) ** 2).sum())
    want = total / (3 * 6 * 129)
    got = float(dn.velocity_loss(p, t))
    assert abs(got - want) <= 1e-6 * want  # rel 1e-6: float32 vs this float64 sum
    # a per-feature constant offset has no velocity: loss 0 (abs 1e-10)
    assert float(dn.velocity_loss(p, p + torch.randn(1, 1, 129, generator=g))) < 1e-10


def test_hand_weight_weights_the_hand_values():
    """`--hand-weight w`: each of the 90 hand values' squared errors counts w times a body
    value's, in both losses, normalised by the mean weight (w = 1 is the plain mean)."""
    g = torch.Generator().manual_seed(0)
    p = torch.randn(3, 7, 129, generator=g)
    t = torch.randn(3, 7, 129, generator=g)
    w = torch.ones(129)
    w[39:] = 3.0
    d = ((p.diff(dim=1) - t.diff(dim=1)) ** 2).double()
    body, hands = float(d[..., :39].sum()), float(d[..., 39:].sum())
    want = (body + 3.0 * hands) / (3 * 6 * (39 + 3.0 * 90))
    got = float(dn.velocity_loss(p, t, w))
    assert abs(got - want) <= 1e-6 * want  # rel 1e-6: float32 vs this float64 sum
    # an error in the hands alone counts 3x what the same error in the body alone does
    only_body, only_hands = t.clone(), t.clone()
    only_body[..., :39] += torch.arange(7.0).view(1, 7, 1)
    only_hands[..., 39:78] += torch.arange(7.0).view(1, 7, 1)
    ratio = float(dn.velocity_loss(only_hands, t, w)) / float(dn.velocity_loss(only_body, t, w))
    assert ratio == pytest.approx(3.0, rel=1e-5)
    # through `losses`: the weight reaches the loss (test_losses_semantics checks w = 1)
    model = _tiny_mdm().eval()
    sched = diffusion.Schedule.make("")
    x0 = torch.randn(4, 16, 129, generator=g)
    e = torch.randn(4, 16, generator=g)

    def run(hw):
        with torch.no_grad():
            return dn.losses(model, sched, x0, e, dn.TrainConfig(hand_weight=hw),
                             torch.Generator().manual_seed(5))

    assert not torch.equal(run(1.0)[0], run(3.0)[0])
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="--hand-weight"):
            run(bad)


def _tiny_mdm(dropout: float = 0.0) -> MDM:
    d = preset("tiny").denoiser
    d.dropout = dropout
    torch.manual_seed(0)
    return MDM(d)


class _Spy(nn.Module):
    def __init__(self, m: nn.Module):
        super().__init__()
        self.m = m
        self.calls: list[tuple] = []

    def forward(self, x, t, e, uncond=False):
        out = self.m(x, t, e, uncond=uncond)
        self.calls.append((x, t, e, uncond, out))
        return out


def _alphas_cumprod(steps: int = 1000, s: float = 0.008) -> np.ndarray:
    # Nichol & Dhariwal cosine schedule, betas clipped at 0.999 (SPEC §4), written out here
    f = np.cos(((np.arange(steps + 1) / steps) + s) / (1 + s) * np.pi / 2) ** 2
    return np.cumprod(1 - np.minimum(1 - f[1:] / f[:-1], 0.999))


@pytest.mark.parametrize("drop", [1.0, 0.0, 0.5])
def test_losses_semantics(monkeypatch, drop):
    model = _tiny_mdm().eval()
    spy = _Spy(model)
    seen = {}
    real_q = dn.q_sample

    def q_spy(sched, x0, t, eps):
        seen.update(t=t, eps=eps)
        return real_q(sched, x0, t, eps)

    monkeypatch.setattr(dn, "q_sample", q_spy)
    g = torch.Generator().manual_seed(1)
    b = 64 if drop == 0.5 else 8
    x0 = 3.0 + 0.1 * torch.randn(b, 16, 129, generator=g)
    e = torch.randn(b, 16, generator=g)
    tc = dn.TrainConfig(cond_drop_prob=drop)
    sched = diffusion.Schedule.make("")
    mse, vel = dn.losses(spy, sched, x0, e, tc, torch.Generator().manual_seed(2))
    ((x_t, t, e_in, uncond, x0_hat),) = spy.calls
    mse, vel, x0_hat = mse.detach(), vel.detach(), x0_hat.detach()
    # t ~ U[0, 1000) integers; x_t = sqrt(abar_t) x0 + sqrt(1 - abar_t) eps (abs 1e-5, float32)
    assert t.dtype == torch.int64 and 0 <= int(t.min()) and int(t.max()) < 1000
    assert torch.equal(t, seen["t"])
    ac = torch.from_numpy(_alphas_cumprod()[t.numpy()]).float().view(-1, 1, 1)
    want = ac.sqrt() * x0 + (1 - ac).sqrt() * seen["eps"]
    torch.testing.assert_close(x_t, want, rtol=0, atol=1e-5)
    eps = seen["eps"]
    assert abs(float(eps.mean())) < 0.05 and abs(float(eps.std()) - 1) < 0.05  # N(0, 1) draws
    # the losses are these two means of this model output, exactly as written in SPEC §5
    assert float(mse) == pytest.approx(float((x0_hat - x0).pow(2).mean()), rel=1e-6)
    assert float(vel) == pytest.approx(float(dn.velocity_loss(x0_hat, x0)), rel=1e-6)
    with torch.no_grad():
        null = model(x_t, t, e, uncond=True)
        cond = model(x_t, t, e, uncond=False)
    assert uncond.shape == (b,)
    if drop == 1.0:  # every sample dropped: the model's own unconditional pass, exactly
        assert bool(uncond.all())
        assert torch.equal(x0_hat, null)
        assert torch.equal(null, model(x_t, t, torch.zeros_like(e), uncond=False).detach())
    elif drop == 0.0:
        assert not bool(uncond.any()) and torch.equal(x0_hat, cond)
        assert not torch.allclose(cond, null)  # the condition does change the output
    else:
        assert 0.3 < float(uncond.float().mean()) < 0.7  # p = 0.5 per sample (64 draws)
        u = uncond.bool()
        torch.testing.assert_close(x0_hat[u], null[u], rtol=0, atol=1e-6)
        torch.testing.assert_close(x0_hat[~u], cond[~u], rtol=0, atol=1e-6)


def test_attn_dropout_sets_only_the_attention_weights_dropout():
    """`--attn-dropout 0` (the demo's): the attention is deterministic in train mode while
    the other dropouts (p = 0.5 here) still draw; p < 0 leaves the model's dropout."""
    m = _tiny_mdm(dropout=0.5)
    dn.set_attn_dropout(m, -1.0)
    assert all(layer.self_attn.dropout == 0.5 for layer in m.seqTransEncoder.layers)
    g = torch.Generator().manual_seed(4)
    x = torch.randn(11, 2, m.cfg.latent_dim, generator=g)  # [N+1, B, d], sequence-first
    attn = m.seqTransEncoder.layers[0].self_attn
    m.train()
    with torch.no_grad():
        a, b = attn(x, x, x, need_weights=False)[0], attn(x, x, x, need_weights=False)[0]
    assert not torch.equal(a, b)  # p = 0.5 on the attention weights: draws differ
    dn.set_attn_dropout(m, 0.0)
    for layer in m.seqTransEncoder.layers:
        assert layer.self_attn.dropout == 0.0
        assert layer.dropout.p == layer.dropout1.p == layer.dropout2.p == 0.5
    assert m.pe_dropout.p == 0.5
    with torch.no_grad():
        a, b = attn(x, x, x, need_weights=False)[0], attn(x, x, x, need_weights=False)[0]
    assert torch.equal(a, b)  # p = 0: the same output every call (exact)
    m.eval()
    with torch.no_grad():
        c = attn(x, x, x, need_weights=False)[0]
    torch.testing.assert_close(a, c, rtol=0, atol=1e-6)  # = eval mode (abs 1e-6)


def test_mdm_dropout_after_positional_encoding():
    m = _tiny_mdm(dropout=0.5)
    assert isinstance(m.pe_dropout, nn.Dropout) and m.pe_dropout.p == 0.5
    assert _tiny_mdm(0.0).pe_dropout.p == 0.0
    seen = []
    m.pe_dropout.register_forward_hook(lambda mod, inp, out: seen.append((inp[0], out)))
    g = torch.Generator().manual_seed(3)
    x, e = torch.randn(2, 10, 129, generator=g), torch.randn(2, 16, generator=g)
    t = torch.tensor([5, 700])
    # the sum the dropout must see: [cond token; input frames] + pe[0..N]
    with torch.no_grad():
        token = m.embed_timestep(m.pe[t]) + m.embed_prosody(e)
        seq = torch.cat([token.unsqueeze(1), m.input_process(x)], dim=1).transpose(0, 1)
        want = seq + m.pe[:11].unsqueeze(1)
    m.train()
    with torch.no_grad():
        a, b = m(x, t, e), m(x, t, e)
    assert not torch.equal(a, b)  # train mode: dropout draws differ between calls
    inp, out = seen[0]
    torch.testing.assert_close(inp, want, rtol=0, atol=1e-6)  # input is the pe sum (abs 1e-6)
    kept = out != 0
    # inverted dropout on that sum: zeros, or the sum scaled by 1/(1-p) = 2 (rel 1e-6)
    torch.testing.assert_close(out[kept], 2 * inp[kept], rtol=1e-6, atol=0)
    assert 0.4 < 1 - float(kept.float().mean()) < 0.6  # about half zeroed (704 values)
    m.eval()
    seen.clear()
    with torch.no_grad():
        c, d = m(x, t, e), m(x, t, e)
    assert torch.equal(c, d) and torch.equal(seen[0][0], seen[0][1])  # eval: identity


# ------------------------------------------------------------------------------ prepare


def test_prepare_buckets_normalise_and_mirror():
    rng = np.random.default_rng(0)
    clips = [Clip("a", "a1", _speechlike(40 * SR // FPS, rng),
                  rng.standard_normal((40, 129)).astype(np.float32), "mem"),
             Clip("b", "b1", _speechlike(20 * SR // FPS, rng),
                  rng.standard_normal((20, 129)).astype(np.float32), "mem")]
    cfg = preset("tiny").prosody_encoder
    torch.manual_seed(0)
    enc = ECAPA_TDNN(cfg).eval()
    gm, gs = torch.full((80,), 10.0), torch.full((80,), 3.0)
    tc = dn.TrainConfig(lengths="16,32,64", stride=8, mirror=True)
    p = dn.prepare(clips, enc, gm, gs, tc, log=lambda *_: None)
    # --mirror: the statistics of what the denoiser trains on, the clips and their mirrors
    mean, std = win.motion_stats([c.motion for c in clips] + [dn.mirror(c.motion) for c in clips])
    np.testing.assert_array_equal(p.motion_mean, mean)
    np.testing.assert_array_equal(p.motion_std, std)
    assert not np.array_equal(mean, win.stats(clips)[0])
    assert sorted(p.buckets) == [16, 32]  # no clip holds 64 frames: that bucket is left out
    n16 = len(win.windows(clips, 16, 8))  # 4 + 1
    xs, es, _ = p.buckets[16]
    assert xs.shape == (2 * n16, 16, 129) and es.shape == (2 * n16, 1, cfg.embed_dim)
    assert p.n_windows == 2 * n16 + 2 * len(win.windows(clips, 32, 8))
    # window 1 of clip a starts at frame 8: itself, then its mirror, both normalised (abs 1e-6)
    m = clips[0].motion[8:24]
    np.testing.assert_allclose(xs[2].numpy(), (m - mean) / std, rtol=0, atol=1e-6)
    np.testing.assert_allclose(xs[3].numpy(), (dn.mirror(m) - mean) / std, rtol=0, atol=1e-6)
    # both carry the frozen encoder's embedding of that window's audio
    e = dn.embed(enc, gm, gs, clips[0].audio_span(8, 16))
    assert torch.equal(es[2], es[3]) and torch.allclose(es[2, 0], e, rtol=0, atol=1e-6)
    assert not torch.allclose(es[0], es[2])
    with pytest.raises(ValueError, match="no training windows"):
        dn.prepare(clips, enc, gm, gs, dn.TrainConfig(lengths="64"), log=lambda *_: None)


def test_toy_preset_shape():
    tc = dn.TrainConfig(**dn.PRESETS["toy"])
    assert max(int(x) for x in tc.lengths.split(",")) == 32 and tc.model_preset == "tiny"
    d = dn.denoiser_config(tc, prosody_dim=16, max_frames=32)
    assert d.max_len >= 33 and d.prosody_dim == 16


def test_train_with_a_model_files_encoder(beat2_dir, tmp_path):
    """`--encoder FILE.safetensors` freezes that file's encoder and gcmvn (the path for
    SeamlessExpressive's converted encoder); the export carries them bit for bit."""
    from s2m_export.export import load

    fixture = SRC.parents[1] / "tests" / "fixtures" / "model_tiny.safetensors"
    out = tmp_path / "run"
    cmd = _train_cmd(beat2_dir, out)
    cmd[cmd.index("--encoder") + 1] = str(fixture)
    _run(cmd, cwd=SRC.parent)
    got, ref = load(out / "model.safetensors"), load(fixture)
    # Exact equality (max abs 0): the encoder is frozen and copied, never trained.
    for k, v in ref.prosody_encoder.state_dict().items():
        assert torch.equal(got.prosody_encoder.state_dict()[k], v), k
    assert torch.equal(got.gcmvn_mean, ref.gcmvn_mean) and torch.equal(got.gcmvn_std, ref.gcmvn_std)


def test_speed_perturbation_retimes_motion_and_audio_together():
    assert dn.speed_factors("") == [1.0]
    assert dn.speed_factors("0.8, 1.25,1") == [1.0, 0.8, 1.25]
    with pytest.raises(ValueError, match="outside"):
        dn.speed_factors("3")
    # retime: linear resampling that keeps the first and last frame (abs 1e-6)
    m = np.stack([np.arange(20, dtype=np.float32)] * 129, axis=1)
    r = dn.retime(m, 16)
    np.testing.assert_allclose(r[:, 0], np.linspace(0, 19, 16), rtol=0, atol=1e-5)
    # audio played 1.25x faster: 4/5 of the samples, a 100 Hz tone becomes 125 Hz
    t = np.arange(16000) / SR
    fast = dn.perturbed_audio(np.sin(2 * np.pi * 100 * t).astype(np.float32), 1.25)
    assert abs(len(fast) - 12800) <= 1
    spec = np.abs(np.fft.rfft(fast))
    assert abs(np.argmax(spec) * SR / len(fast) - 125) < 2
    # prepare: each factor adds its windows, retimed to the bucket length
    clips, enc, gm, gs = _one_clip_and_tiny_encoder(60, seed=1)
    plain = dn.prepare(clips, enc, gm, gs, dn.TrainConfig(lengths="16", stride=8), log=lambda *_: None)
    fast = dn.prepare(clips, enc, gm, gs, dn.TrainConfig(lengths="16", stride=8, speed="1.25"),
                      log=lambda *_: None)
    n20 = len(win.windows(clips, 20, 8))
    assert fast.n_windows == plain.n_windows + n20
    xs, _, _ = fast.buckets[16]
    mean, std = win.stats(clips)
    want = (dn.retime(clips[0].motion[0:20], 16) - mean) / std
    np.testing.assert_allclose(xs[plain.n_windows].numpy(), want, rtol=0, atol=1e-5)


def test_low_noise_timesteps_fraction(monkeypatch):
    """`t_low_frac`: that fraction of t is drawn from [0, t_low_max), the rest from [0, T);
    0 (the default) draws exactly what the uniform sampler draws (same generator stream)."""
    seen = {}
    real_q = dn.q_sample

    def q_spy(sched, x0, t, eps):
        seen["t"] = t
        return real_q(sched, x0, t, eps)

    monkeypatch.setattr(dn, "q_sample", q_spy)
    model = _tiny_mdm().eval()
    sched = diffusion.Schedule.make("")
    x0 = torch.zeros(4000, 2, 129)
    e = torch.zeros(4000, 16)
    dn.losses(model, sched, x0, e, dn.TrainConfig(), torch.Generator().manual_seed(3))
    uniform = seen["t"]
    assert torch.equal(uniform, torch.randint(0, 1000, (4000,),
                                              generator=torch.Generator().manual_seed(3)))
    dn.losses(model, sched, x0, e, dn.TrainConfig(t_low_frac=0.3, t_low_max=100),
              torch.Generator().manual_seed(3))
    low = float((seen["t"] < 100).float().mean())
    # expected share below 100: 0.3 + 0.7 * 0.1 = 0.37 (4000 draws: std 0.008, bar 4 std)
    assert abs(low - 0.37) < 0.032, low
    assert int(seen["t"].min()) >= 0 and int(seen["t"].max()) < 1000


def test_gain_embeddings_per_window():
    """`--gain`: each window carries K = 1 + len(gains) prosody vectors, the first of the audio
    as recorded, then of the audio at each gain (clipped to [-1, 1]); the motion is stored once."""
    assert dn.gains_db("") == [0.0] and dn.gains_db("-8, 8,0") == [0.0, -8.0, 8.0]
    with pytest.raises(ValueError, match="outside"):
        dn.gains_db("40")
    clips, enc, gm, gs = _one_clip_and_tiny_encoder(40, seed=2)
    p = dn.prepare(clips, enc, gm, gs, dn.TrainConfig(lengths="16", stride=8, gain="-10,10"),
                   log=lambda *_: None)
    xs, es, _ = p.buckets[16]
    assert xs.shape[0] == es.shape[0] == len(win.windows(clips, 16, 8)) and es.shape[1] == 3
    a = clips[0].audio_span(8, 16)
    for k, g in enumerate([0.0, -10.0, 10.0]):
        want = dn.embed(enc, gm, gs, np.clip(a * 10 ** (g / 20), -1, 1))
        torch.testing.assert_close(es[1, k], want, rtol=0, atol=1e-6)
    assert not torch.allclose(es[1, 0], es[1, 2])  # the encoder hears the gain


def test_prosody_quantiles_rank_within_speaker():
    """Quantiles by rank within each speaker: a higher tone ranks higher in F0, a louder one in
    loudness, less silence higher in pace; a speaker with one span gets 0.5."""
    t = np.arange(SR) / SR

    def tone(hz, amp, silent_frac=0.0):
        a = (amp * np.sin(2 * np.pi * hz * t)).astype(np.float32)
        a[: int(silent_frac * SR)] = 0.0
        return a

    spans = [tone(120, 0.1, 0.5), tone(200, 0.4, 0.0), tone(160, 0.02, 0.25), tone(150, 0.2)]
    q = dn.prosody_quantiles(spans, ["a", "a", "a", "b"])
    np.testing.assert_array_equal(q[:3, 0], [0.0, 1.0, 0.5])  # F0 120 < 160 < 200 Hz
    np.testing.assert_array_equal(q[:3, 1], [0.5, 1.0, 0.0])  # loudness 0.02 < 0.1 < 0.4
    np.testing.assert_array_equal(q[:3, 2], [0.0, 1.0, 0.5])  # silence 50% > 25% > 0%
    np.testing.assert_array_equal(q[3], [0.5, 0.5, 0.5])


def test_synth_voices_add_matched_espeak_vectors():
    """`--synth-voices K`: each window carries 1 + K prosody vectors, the first of its own
    audio (unchanged), then of K espeak-ng stand-ins as long as the window's audio; the motion
    is stored once per window; the same seed gives the same vectors."""
    need_espeak()
    clips, enc, gm, gs = _one_clip_and_tiny_encoder(64, seed=4)
    tc = dn.TrainConfig(lengths="32", stride=16, synth_voices=2)
    plain = dn.prepare(clips, enc, gm, gs, dataclasses.replace(tc, synth_voices=0),
                       log=lambda *_: None)
    p = dn.prepare(clips, enc, gm, gs, tc, log=lambda *_: None)
    xs, es, _ = p.buckets[32]
    assert xs.shape[0] == es.shape[0] == len(win.windows(clips, 32, 16)) and es.shape[1] == 3
    torch.testing.assert_close(xs, plain.buckets[32][0], rtol=0, atol=0)
    torch.testing.assert_close(es[:, 0], plain.buckets[32][1][:, 0], rtol=0, atol=0)
    assert not torch.allclose(es[:, 1], es[:, 0]) and not torch.allclose(es[:, 1], es[:, 2])
    again = dn.prepare(clips, enc, gm, gs, tc, log=lambda *_: None)
    torch.testing.assert_close(again.buckets[32][1], es, rtol=0, atol=0)
    rng = np.random.default_rng(0)
    spans = [clips[0].audio_span(0, 32)]
    (row,) = dn.synthetic_spans(spans, ["a"], 2, rng)
    assert [len(s) for s in row] == [len(spans[0])] * 2 and all(np.abs(s).max() > 0 for s in row)


def test_learning_rate_schedules():
    const = dn.TrainConfig(lr=1e-3, warmup=10, steps=110)
    cos = dataclasses.replace(const, lr_schedule="cosine", lr_min=1e-4)
    # warm-up is linear and the same for both: step s (0-based) gets lr (s + 1) / warmup
    for s in (0, 4, 9):
        assert dn.learning_rate(const, s) == dn.learning_rate(cos, s) == pytest.approx(1e-3 * (s + 1) / 10)
    assert [dn.learning_rate(const, s) for s in (10, 60, 109)] == [1e-3] * 3
    # cosine: lr at the end of warm-up, the midpoint halfway, lr_min at the last step (rel 1e-12)
    assert dn.learning_rate(cos, 10) == pytest.approx(1e-3, rel=1e-12)
    assert dn.learning_rate(cos, 60) == pytest.approx(5.5e-4, rel=1e-12)
    assert dn.learning_rate(cos, 110) == pytest.approx(1e-4, rel=1e-12)
    lrs = [dn.learning_rate(cos, s) for s in range(10, 111)]
    assert all(a >= b for a, b in zip(lrs, lrs[1:]))  # never rises after warm-up
    with pytest.raises(ValueError, match="lr-schedule"):
        dn.learning_rate(dataclasses.replace(const, lr_schedule="linear"), 0)  # a typo fails at once


def test_min_clip_frames_leaves_out_short_clips():
    rng = np.random.default_rng(0)
    clips = [Clip("a", f"a{n}", np.zeros(n * SR // FPS, np.float32),
                  rng.standard_normal((n, 129)).astype(np.float32), "mem") for n in (60, 89, 90, 300)]
    said = []
    kept = dn.training_clips(clips, dn.TrainConfig(min_clip_frames=90), log=said.append)
    assert [c.name for c in kept] == ["a90", "a300"]
    assert len(said) == 2 and "a60" in said[0] and "a89" in said[1]
    assert dn.training_clips(clips, dn.TrainConfig(), log=said.append) == clips  # default: all
    with pytest.raises(ValueError, match="leaves no training clip"):
        dn.training_clips(clips, dn.TrainConfig(min_clip_frames=301), log=said.append)


def test_augment_scale_offset_splice():
    """`augment`: the identity when off; scale keeps each window's mean and multiplies its
    deviation by one factor in [e^-a, e^a]; a splice takes the second part from the next
    window, continuous at the cut (the gap faded out over SPLICE_FADE frames) and exactly
    that window's motion after the fade; offset adds c + d * ramp."""
    g = torch.Generator().manual_seed(0)
    x = torch.randn(6, 60, 129, generator=g).cumsum(1) * 0.1  # smooth-ish walks
    tc = dn.TrainConfig()
    assert torch.equal(dn.augment(x, tc, torch.Generator().manual_seed(1)), x)

    tc = dn.TrainConfig(aug_scale=0.3)
    y = dn.augment(x, tc, torch.Generator().manual_seed(1))
    mu = x.mean(1, keepdim=True)
    torch.testing.assert_close(y.mean(1, keepdim=True), mu, atol=1e-5, rtol=0)
    s = ((y - mu) / (x - mu)).flatten(1)
    assert (s.std(1) < 1e-3).all(), "one scale per window"  # max abs spread of the ratio
    assert (s.mean(1) >= np.exp(-0.3) - 1e-4).all() and (s.mean(1) <= np.exp(0.3) + 1e-4).all()

    tc = dn.TrainConfig(aug_splice=1.0)
    y = dn.augment(x, tc, torch.Generator().manual_seed(1))
    other = torch.roll(x, 1, dims=0)
    for i in range(6):
        changed = (y[i] != x[i]).any(1).nonzero()
        assert len(changed), f"window {i} not spliced with probability 1"
        c = int(changed[0])
        assert 15 <= c < 45, f"cut {c} outside the middle half"
        # continuous: the first spliced frame repeats the last original one (max abs 1e-6)
        assert (y[i, c] - x[i, c - 1]).abs().max() < 1e-6
        tail = y[i, c + dn.SPLICE_FADE:] - other[i, c + dn.SPLICE_FADE:]
        assert tail.abs().max() < 1e-6, "after the fade: exactly the other window"

    tc = dn.TrainConfig(aug_offset=0.5)
    y = dn.augment(x, tc, torch.Generator().manual_seed(1))
    dlt = y - x  # c + d * ramp: linear in the frame index for every value
    torch.testing.assert_close(torch.diff(dlt, n=2, dim=1), torch.zeros(6, 58, 129),
                               atol=1e-5, rtol=0)
    assert 0.3 < float(dlt[:, 30].std()) < 0.7, "offset std near 0.5"

