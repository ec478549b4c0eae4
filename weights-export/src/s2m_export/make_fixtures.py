"""Golden fixtures for the Rust tests: `python -m s2m_export make-fixtures [--out DIR]`.

Writes exactly the files and keys of tests/fixtures/README.md. Deterministic: fixed seeds,
fixed provenance date, single-threaded torch, audio synthesised here.
"""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from . import audio, diffusion, noise
from . import frame_features as ff
from .config import frame_feature_dim
from .export import S2MModel, make_random_config, random_model, save
from .mdm import guided
from .st import save as save_file

FIXTURE_DATE = "2026-12-13"
MODEL_SEED = 0
N_FRAMES = 12
GUIDANCE = 2.5
NOISE_SEED = 1234
RUN_SEEDS = {"ddpm1000": 7, "ddim50_eta0": 8, "ddim50_eta0.5": 9, "ddpm50": 10}
DDPM50_PROSODY_SEED = 43  # own torch.Generator, so the earlier runs' prosody draws are unchanged
INJECTED_SEED = 2024  # torch.Generator seed for ddim10_injected.noise
# ddim10_eta1_injected (DDIM η = 1, injected noise): own generators for its noise and prosody,
# drawn after every other run, so adding it left the earlier keys unchanged.
ETA1_NOISE_SEED = 2025
ETA1_PROSODY_SEED = 44
CLI_SEED = 42
DENOISER_T = 417
# denoiser.safetensors `band.*`: the same weights and inputs with banded self-attention
# (`attn_window`, ours), narrow enough that N_FRAMES = 12 frames are cut.
BAND_WINDOW = 3
# denoiser.safetensors `pe_table`: every row a timestep embedding reads (t = 0..999, which also
# covers every sequence position of a window up to 999 frames), then every 100th row to max_len.
PE_TABLE_DENSE = 1000
PE_TABLE_STRIDE = 100
RESAMPLE_RATES = (8000, 22050, 44100, 48000)
MODEL_COMMAND = "python -m s2m_export export --random --preset tiny --seed 0 --date " + FIXTURE_DATE
# model_tiny_frames.safetensors / frames.safetensors: the tiny preset with frame-level speech
# conditioning (`frame_features`, ours). Files of their own, written after every other file,
# so adding them left every earlier file and key byte-identical.
FRAME_KIND = "mfa+energy"
FRAME_MODEL_COMMAND = ("python -m s2m_export make-fixtures (tiny preset, frame_features "
                       f"{FRAME_KIND}, random weights, seed {MODEL_SEED})")
FEATURES_FRAMES = 24  # frames.safetensors `features.*`: 0.8 s of audio with a silent stretch
FRAMES_DEN_SEED = 61  # torch.Generator of `den.*` (x_t, prosody, frame features)
FRAMES_ETA1_SEED = 62  # torch.Generator of `ddim10_eta1.*` (noise, prosody, frame features)
FRAMES_E2E_SEED = 42  # portable noise seed of `e2e.*`
FRAMES_E2E_EXTRA = 300  # samples past b(N) in `e2e.wave`: a frame model must not read them

FILES = (
    "model_tiny.safetensors", "resample.safetensors", "fbank.safetensors", "ecapa.safetensors",
    "denoiser.safetensors", "schedule.safetensors", "samples.safetensors",
    "model_tiny_frames.safetensors", "frames.safetensors",
)


# ----------------------------------------------------------------------------- audio synthesis
def _speechlike(n: int, sr: int, seed: int, f0: float = 140.0) -> np.ndarray:
    """Harmonic buzz with a wandering pitch, syllable-rate amplitude modulation and a little
    breath noise; float64 in about [-0.6, 0.6]."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / sr
    pitch = f0 * (1.0 + 0.15 * np.sin(2 * np.pi * 1.3 * t + rng.uniform(0, 6)))
    phase = 2 * np.pi * np.cumsum(pitch) / sr
    x = sum((0.5 / h) * np.sin(h * phase + rng.uniform(0, 6)) for h in range(1, 12)
            if h * f0 * 1.2 < sr / 2)
    env = 0.5 + 0.5 * np.sin(2 * np.pi * 4.0 * t + rng.uniform(0, 6)) ** 2
    return 0.5 * x * env + 0.01 * rng.standard_normal(n)


def _f32(x: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(x, dtype=np.float32)


def fbank_cases() -> dict[str, np.ndarray]:
    sr = 16000
    rng = np.random.default_rng(11)
    t = np.arange(8000) / sr
    chirp = 0.5 * np.sin(2 * np.pi * (100.0 * t + 0.5 * (4000.0 - 100.0) / t[-1] * t**2))
    burst = 1e-3 * rng.standard_normal(8000)
    burst[2000:3600] += 0.25 * rng.standard_normal(1600)
    burst = np.clip(burst, -1.0, 1.0)
    silence = np.zeros(4000)
    tc = np.arange(6000) / sr
    clipping = np.clip(2.0 * np.sin(2 * np.pi * 220.0 * tc) + 0.05 * rng.standard_normal(6000), -1, 1)
    odd = _speechlike(7777, sr, 12)  # (7777 - 400) % 160 != 0
    short = _speechlike(399, sr, 13)  # < one frame: must be rejected
    return {
        "chirp": _f32(chirp), "noise_burst": _f32(burst), "silence": _f32(silence),
        "clipping": _f32(clipping), "odd_length": _f32(odd), "short": _f32(short),
    }


# ----------------------------------------------------------------------------- per file
def _t(x: np.ndarray | Tensor) -> Tensor:
    return torch.as_tensor(x).detach().contiguous().clone()


def _save(tensors: dict[str, Tensor], path: Path, what: str) -> None:
    meta = {
        "generator": "python -m s2m_export make-fixtures",
        "what": what,
        "torch_version": torch.__version__.split("+")[0],
        "date": FIXTURE_DATE,
    }
    save_file({k: _t(v) for k, v in tensors.items()}, str(path), metadata=meta)


def make_resample() -> dict[str, Tensor]:
    out: dict[str, Tensor] = {}
    for i, sr in enumerate(RESAMPLE_RATES):
        n = sr // 4 + 13 + 2 * i  # odd-ish lengths, not multiples of the rate ratio
        x = _f32(_speechlike(n, sr, 100 + i) + 0.3 * np.sin(2 * np.pi * 3000.0 * np.arange(n) / sr))
        xt = torch.from_numpy(x)
        out[f"sr{sr}.input"] = xt
        out[f"sr{sr}.output"] = audio.resample(xt, sr, 16000)
        # The key intermediate: torchaudio's dense polyphase kernel [n, 2·width + o] (reduced
        # ratio o:n). Whole kernels reach 590 KB (22.05 kHz: 320 × 459), so four phase rows.
        kernel, width = audio.resample_kernel(sr, 16000)
        n_out = kernel.shape[0]
        rows = sorted({r for r in (0, 1, n_out // 2, n_out - 1) if r < n_out})
        out[f"sr{sr}.kernel_rows"] = torch.tensor(rows, dtype=torch.int64)
        out[f"sr{sr}.kernel"] = kernel[rows]
        out[f"sr{sr}.width"] = torch.tensor([width], dtype=torch.int64)
    return out


def make_fbank(model: S2MModel) -> dict[str, Tensor]:
    out: dict[str, Tensor] = {}
    cases = fbank_cases()
    for name in ("chirp", "noise_burst", "silence", "clipping", "odd_length"):
        w = torch.from_numpy(cases[name])
        out[f"{name}.wave"] = w
        out[f"{name}.fbank_f64"] = audio.fbank(w.double())  # torchaudio's float64 path
        out[f"{name}.fbank_f32"] = audio.fbank(w)
    out["short.wave"] = torch.from_numpy(cases["short"])
    # The key intermediate: torchaudio's float32 mel filter matrix [80, 256].
    out["mel_banks"] = audio.mel_banks()
    g_in = out["odd_length.fbank_f32"]
    out["gcmvn.input"] = g_in
    out["gcmvn.output"] = audio.gcmvn(g_in, model.gcmvn_mean, model.gcmvn_std)
    return out


def make_ecapa(model: S2MModel) -> dict[str, Tensor]:
    out: dict[str, Tensor] = {}
    enc = model.prosody_encoder
    enc64 = copy.deepcopy(enc).double()
    for clip, frames, seed in (("f8", 8, 21), ("f40", 40, 22)):
        n = 400 + (frames - 1) * 160
        fb = audio.fbank(torch.from_numpy(_f32(_speechlike(n, 16000, seed, f0=110 + seed))))
        assert fb.shape[0] == frames
        x = audio.gcmvn(fb, model.gcmvn_mean, model.gcmvn_std)
        cap: dict[str, Tensor] = {}
        with torch.no_grad():
            emb = enc(x.unsqueeze(0), capture=cap)
        out[f"{clip}.input"] = x
        keys = [f"blocks.{i}" for i in range(len(enc.blocks))] + ["mfa", "asp", "asp_norm", "fc"]
        for k in keys:
            out[f"{clip}.{k}"] = cap[k][0]
        out[f"{clip}.embedding"] = emb[0]
        # float64 rerun: the same weights and the same (float32) input, both cast to float64. The
        # float32 intermediates of some frames are ill-conditioned (LayerNorm of a near-constant
        # frame), so the Rust golden test compares against these where they exist.
        cap64: dict[str, Tensor] = {}
        with torch.no_grad():
            emb64 = enc64(x.double().unsqueeze(0), capture=cap64)
        for k in keys:
            out[f"{clip}_f64.{k}"] = cap64[k][0]
        out[f"{clip}_f64.embedding"] = emb64[0]
    sr = 22050
    wave = _f32(_speechlike(9001, sr, 23, f0=190.0))
    fb = audio.frontend(wave, sr)
    with torch.no_grad():
        emb = enc(audio.gcmvn(fb, model.gcmvn_mean, model.gcmvn_std).unsqueeze(0))
    out["frontend.wave"] = torch.from_numpy(wave)
    out["frontend.fbank"] = fb
    out["frontend.embedding"] = emb[0]
    return out


def _unit(gen: torch.Generator, dim: int) -> Tensor:
    v = torch.randn(dim, generator=gen)
    return v / v.norm()


def make_denoiser(model: S2MModel) -> dict[str, Tensor]:
    den = model.denoiser
    gen = torch.Generator().manual_seed(31)
    x_t = torch.randn(N_FRAMES, den.cfg.motion_dim, generator=gen)
    prosody = _unit(gen, den.cfg.prosody_dim)
    t = torch.tensor([DENOISER_T], dtype=torch.int64)
    out: dict[str, Tensor] = {"x_t": x_t, "t": t, "prosody": prosody}
    caps = {}
    with torch.no_grad():
        for name, unc in (("cond", False), ("null", True)):
            cap: dict[str, Tensor] = {}
            den(x_t.unsqueeze(0), t, prosody.unsqueeze(0), uncond=unc, capture=cap)
            caps[name] = cap
        cfg_x0 = guided(den, x_t.unsqueeze(0), t, prosody.unsqueeze(0), GUIDANCE)[0]
    out["pe"] = caps["cond"]["pe"]
    out["time_emb"] = caps["cond"]["time_emb"][0]
    out["cond.token"] = caps["cond"]["token"][0]
    out["null.token"] = caps["null"]["token"][0]
    for name in ("cond", "null"):
        out[f"{name}.input"] = caps[name]["input"][0]
        for i in range(den.cfg.num_layers):
            out[f"{name}.layers.{i}"] = caps[name][f"layers.{i}"][0]
        out[f"{name}.x0"] = caps[name]["x0"][0]
    out["cfg.x0"] = cfg_x0
    max_len = den.cfg.max_len
    rows = sorted(set(range(min(PE_TABLE_DENSE, max_len)))
                  | set(range(PE_TABLE_DENSE, max_len, PE_TABLE_STRIDE)) | {max_len - 1})
    out["pe_table.rows"] = torch.tensor(rows, dtype=torch.int64)
    out["pe_table"] = den.pe[rows]
    # New keys only (after every earlier one): the model with attn_window = BAND_WINDOW.
    band = copy.deepcopy(den)
    band.cfg.attn_window = BAND_WINDOW
    out["band.window"] = torch.tensor([BAND_WINDOW], dtype=torch.int64)
    with torch.no_grad():
        for name, unc in (("cond", False), ("null", True)):
            cap = {}
            band(x_t.unsqueeze(0), t, prosody.unsqueeze(0), uncond=unc, capture=cap)
            for i in range(den.cfg.num_layers):
                out[f"band.{name}.layers.{i}"] = cap[f"layers.{i}"][0]
            out[f"band.{name}.x0"] = cap["x0"][0]
        out["band.cfg.x0"] = guided(band, x_t.unsqueeze(0), t, prosody.unsqueeze(0), GUIDANCE)[0]
    return out


SCHEDULES = {"t1000": "", "ddim10": "ddim10", "ddim50": "ddim50", "sec25": "25", "sec10_15": "10,15"}


def make_schedule() -> dict[str, Tensor]:
    out: dict[str, Tensor] = {}
    for name, spacing in SCHEDULES.items():
        s = diffusion.Schedule.make(spacing)
        for k in diffusion.Schedule.ARRAYS:
            out[f"{name}.{k}"] = torch.from_numpy(np.ascontiguousarray(getattr(s, k)))
    return out


def run_sampler(
    model: S2MModel, prosody: Tensor, noise_arr: Tensor, spacing: str, sampler: str, eta: float
) -> Tensor:
    sched = diffusion.Schedule.make(spacing)
    den = model.denoiser
    p = prosody.unsqueeze(0)

    def denoise(x: Tensor, t: Tensor) -> Tensor:
        return guided(den, x, t, p, GUIDANCE)

    return diffusion.sample(denoise, sched, noise_arr, sampler=sampler, eta=eta)


RUNS = {
    "ddpm1000": ("", "ddpm", 0.0),
    "ddim50_eta0": ("ddim50", "ddim", 0.0),
    "ddim50_eta0.5": ("ddim50", "ddim", 0.5),
}
# Run after the others, with its own prosody generator (keeps the earlier keys unchanged).
LATE_RUNS = {"ddpm50": ("50", "ddpm", 0.0)}


def make_samples(model: S2MModel) -> dict[str, Tensor]:
    out: dict[str, Tensor] = {}
    dim = model.cfg.motion.dim
    e = model.cfg.denoiser.prosody_dim
    out["noise.seed"] = torch.tensor([NOISE_SEED], dtype=torch.int64)
    out["noise.head"] = torch.from_numpy(noise.normals(NOISE_SEED, 64))
    gen = torch.Generator().manual_seed(41)
    def seeded_run(run, spacing, sampler, eta, prosody):
        seed = RUN_SEEDS[run]
        steps = diffusion.Schedule.make(spacing).num_steps
        nz = diffusion.portable_sample_noise(seed, steps, N_FRAMES, dim)
        x0 = run_sampler(model, prosody, nz, spacing, sampler, eta)
        out[f"{run}.seed"] = torch.tensor([seed], dtype=torch.int64)
        out[f"{run}.prosody"] = prosody
        out[f"{run}.x0"] = x0
        out[f"{run}.motion"] = x0 * model.motion_std + model.motion_mean

    for run, (spacing, sampler, eta) in RUNS.items():
        seeded_run(run, spacing, sampler, eta, _unit(gen, e))
    ig = torch.Generator().manual_seed(INJECTED_SEED)
    inj = torch.randn(11, N_FRAMES, dim, generator=ig)
    prosody = _unit(gen, e)
    x0 = run_sampler(model, prosody, inj, "ddim10", "ddim", 0.0)
    out["ddim10_injected.noise"] = inj
    out["ddim10_injected.prosody"] = prosody
    out["ddim10_injected.x0"] = x0
    out["ddim10_injected.motion"] = x0 * model.motion_std + model.motion_mean
    # CLI round trip: 12 frames of 16 kHz audio (frames = samples * 30 / 16000).
    n = N_FRAMES * 16000 // 30
    wave = _f32(_speechlike(n, 16000, 51, f0=120.0))
    fb = audio.frontend(wave, 16000)
    with torch.no_grad():
        emb = model.prosody_encoder(audio.gcmvn(fb, model.gcmvn_mean, model.gcmvn_std).unsqueeze(0))[0]
    out["cli.wave"] = torch.from_numpy(wave)
    out["cli.fbank"] = fb
    out["cli.embedding"] = emb
    out["cli.seed"] = torch.tensor([CLI_SEED], dtype=torch.int64)
    for run in ("ddpm1000", "ddim50_eta0"):
        spacing, sampler, eta = RUNS[run]
        steps = diffusion.Schedule.make(spacing).num_steps
        nz = diffusion.portable_sample_noise(CLI_SEED, steps, N_FRAMES, dim)
        x0 = run_sampler(model, emb, nz, spacing, sampler, eta)
        out[f"cli.{run}.x0"] = x0
        out[f"cli.{run}.motion"] = x0 * model.motion_std + model.motion_mean
    pg = torch.Generator().manual_seed(DDPM50_PROSODY_SEED)
    for run, (spacing, sampler, eta) in LATE_RUNS.items():
        seeded_run(run, spacing, sampler, eta, _unit(pg, e))
    # DDIM η = 1 with injected noise: σ_j > 0 on every step but the last, so each z_j enters x
    # (ddim10_injected runs η = 0, where z is multiplied by σ = 0 and only x_T matters).
    ig1 = torch.Generator().manual_seed(ETA1_NOISE_SEED)
    inj1 = torch.randn(11, N_FRAMES, dim, generator=ig1)
    prosody = _unit(torch.Generator().manual_seed(ETA1_PROSODY_SEED), e)
    x0 = run_sampler(model, prosody, inj1, "ddim10", "ddim", 1.0)
    out["ddim10_eta1_injected.noise"] = inj1
    out["ddim10_eta1_injected.prosody"] = prosody
    out["ddim10_eta1_injected.x0"] = x0
    out["ddim10_eta1_injected.motion"] = x0 * model.motion_std + model.motion_mean
    return out


def frame_model() -> S2MModel:
    """The tiny preset with `frame_features` FRAME_KIND (random weights, seed MODEL_SEED)."""
    cfg = make_random_config("tiny", MODEL_SEED, FIXTURE_DATE, FRAME_MODEL_COMMAND)
    cfg.denoiser.frame_features = FRAME_KIND
    cfg.denoiser.frame_dim = frame_feature_dim(FRAME_KIND, cfg.prosody_encoder.channels[-1])
    return random_model(cfg, MODEL_SEED)


def _frames_audio(n: int, seed: int) -> np.ndarray:
    """Speech-like 16 kHz audio with a stretch of digital silence (frames at the -60 dB floor)
    and a quieter stretch, float32."""
    x = _speechlike(n, 16000, seed, f0=130.0)
    x[n // 3: n // 3 + 2400] = 0.0
    x[2 * n // 3:] *= 0.05
    return _f32(x)


def make_frames(model: S2MModel) -> dict[str, Tensor]:
    """frame-feature goldens of `model` (a frame model): the features of a window's audio, one
    denoiser call with frame inputs, a guided run with injected noise, and audio end to end."""
    out: dict[str, Tensor] = {}
    den = model.denoiser
    enc, gm, gs = model.prosody_encoder, model.gcmvn_mean, model.gcmvn_std
    kind = model.cfg.denoiser.frame_features
    fdim = model.cfg.denoiser.frame_dim
    # features.*: exactly the window's samples [b(0), b(N)).
    n = FEATURES_FRAMES
    wave = _frames_audio(ff.sample_bound(n), 71)
    e, mfa = ff.encode(enc, gm, gs, wave)
    out["features.wave"] = torch.from_numpy(wave)
    out["features.frames"] = torch.tensor([n], dtype=torch.int64)
    out["features.fbank"] = audio.fbank(torch.from_numpy(wave))  # the encoder's input, raw
    out["features.energy"] = torch.from_numpy(ff.energy(wave, n))
    out["features.mfa"] = torch.from_numpy(np.ascontiguousarray(mfa))
    out["features.pooled"] = torch.from_numpy(ff.pool_fbank_frames(mfa, n))
    out["features.features"] = torch.from_numpy(ff.features(kind, wave, n, mfa))
    out["features.prosody"] = e
    # den.*: one call, cond and null, and CFG, at t = DENOISER_T.
    gen = torch.Generator().manual_seed(FRAMES_DEN_SEED)
    x_t = torch.randn(N_FRAMES, den.cfg.motion_dim, generator=gen)
    prosody = _unit(gen, den.cfg.prosody_dim)
    frames = torch.randn(N_FRAMES, fdim, generator=gen)
    t = torch.tensor([DENOISER_T], dtype=torch.int64)
    out.update({"den.x_t": x_t, "den.t": t, "den.prosody": prosody, "den.frames": frames})
    with torch.no_grad():
        for name, unc in (("cond", False), ("null", True)):
            cap: dict[str, Tensor] = {}
            den(x_t.unsqueeze(0), t, prosody.unsqueeze(0), uncond=unc, capture=cap,
                frames=frames.unsqueeze(0))
            out[f"den.{name}.frame_emb"] = cap["frame_emb"][0]
            out[f"den.{name}.token"] = cap["token"][0]
            out[f"den.{name}.input"] = cap["input"][0]
            for i in range(den.cfg.num_layers):
                out[f"den.{name}.layers.{i}"] = cap[f"layers.{i}"][0]
            out[f"den.{name}.x0"] = cap["x0"][0]
        out["den.cfg.x0"] = guided(den, x_t.unsqueeze(0), t, prosody.unsqueeze(0), GUIDANCE,
                                   frames=frames.unsqueeze(0))[0]
    dim = model.cfg.motion.dim

    def run(prosody: Tensor, frames: Tensor, nz: Tensor, spacing: str, eta: float) -> Tensor:
        sched = diffusion.Schedule.make(spacing)
        p, f = prosody.unsqueeze(0), frames.unsqueeze(0)
        return diffusion.sample(lambda x, t: guided(den, x, t, p, GUIDANCE, frames=f), sched, nz,
                                sampler="ddim", eta=eta)

    # ddim10_eta1.*: DDIM-10, eta 1, CFG 2.5, injected noise (every z but the last enters x).
    gen = torch.Generator().manual_seed(FRAMES_ETA1_SEED)
    nz = torch.randn(11, N_FRAMES, dim, generator=gen)
    prosody = _unit(gen, den.cfg.prosody_dim)
    frames = torch.randn(N_FRAMES, fdim, generator=gen)
    x0 = run(prosody, frames, nz, "ddim10", 1.0)
    out.update({"ddim10_eta1.noise": nz, "ddim10_eta1.prosody": prosody,
                "ddim10_eta1.frames": frames, "ddim10_eta1.x0": x0,
                "ddim10_eta1.motion": x0 * model.motion_std + model.motion_mean})
    # e2e.*: audio of N_FRAMES frames and FRAMES_E2E_EXTRA samples more, conditioned as
    # `of_audio` does (one encoder pass over exactly [0, b(N))), DDIM-10 eta 0 from the
    # portable generator's noise of FRAMES_E2E_SEED.
    wave = _f32(_speechlike(ff.sample_bound(N_FRAMES) + FRAMES_E2E_EXTRA, 16000, 72, f0=150.0))
    e, f = ff.of_audio(model, wave, N_FRAMES)
    steps = diffusion.Schedule.make("ddim10").num_steps
    nz = diffusion.portable_sample_noise(FRAMES_E2E_SEED, steps, N_FRAMES, dim)
    x0 = run(e, torch.from_numpy(f), nz, "ddim10", 0.0)
    out.update({"e2e.wave": torch.from_numpy(wave), "e2e.seed": torch.tensor([FRAMES_E2E_SEED]),
                "e2e.prosody": e, "e2e.features": torch.from_numpy(f), "e2e.x0": x0,
                "e2e.motion": x0 * model.motion_std + model.motion_mean})
    return out


def make_fixtures(out_dir: str | Path) -> list[Path]:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(1)
    torch.use_deterministic_algorithms(True)
    cfg = make_random_config("tiny", MODEL_SEED, FIXTURE_DATE, MODEL_COMMAND)
    model = random_model(cfg, MODEL_SEED)
    written = []
    p = out / "model_tiny.safetensors"
    save(model, p)
    written.append(p)
    jobs = (
        ("resample", lambda: make_resample(), "torchaudio.functional.resample to 16 kHz"),
        ("fbank", lambda: make_fbank(model), "torchaudio kaldi fbank (80 mel, dither 0), gcmvn"),
        ("ecapa", lambda: make_ecapa(model), "ECAPA-TDNN intermediates (tiny model)"),
        ("denoiser", lambda: make_denoiser(model), "MDM denoiser intermediates (tiny model)"),
        ("schedule", lambda: make_schedule(), "cosine schedule, respaced, float64"),
        ("samples", lambda: make_samples(model), "DDPM/DDIM samples, CFG 2.5 (tiny model)"),
    )
    for name, fn, what in jobs:
        p = out / f"{name}.safetensors"
        _save(fn(), p, what)
        written.append(p)
    # After every earlier file (its own model and generators): the frame-feature fixtures.
    fmodel = frame_model()
    p = out / "model_tiny_frames.safetensors"
    save(fmodel, p)
    written.append(p)
    p = out / "frames.safetensors"
    _save(make_frames(fmodel), p, f"frame features ({FRAME_KIND}) and the frame model (tiny)")
    written.append(p)
    return written


def describe(paths: list[Path]) -> str:
    lines = [f"{p.name:28s} {p.stat().st_size:>9d} bytes" for p in paths]
    total = sum(p.stat().st_size for p in paths)
    lines.append(f"{'total':28s} {total:>9d} bytes")
    return "\n".join(lines)


def config_json(path: str | Path) -> dict:
    from safetensors import safe_open

    with safe_open(str(path), framework="pt") as f:
        return json.loads((f.metadata() or {})["config"])
