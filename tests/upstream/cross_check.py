#!/usr/bin/env python3
"""Upstream cross-check: our PyTorch reference (`s2m_export`) and the Rust CLI (`s2m`) against
the ORIGINAL code, run from checkouts the user supplies (not part of CI; see README.md here).

  1. MDM (GuyTevet/motion-diffusion-model, `--mdm DIR`): our denoiser state dict loaded into
     MDM's own `model/mdm.py` `MDM`, wrapped in its `ClassifierFreeSampleModel`; its
     `SpacedDiffusion` (`diffusion/respace.py`) sampling loops `p_sample_loop` /
     `ddim_sample_loop` with injected noise; compared with `s2m_export` and `s2m generate`.
  2. SeamlessExpressive (facebookresearch/seamless_communication, `--seamless DIR`): our encoder
     state dict in its `models/pretssel/ecapa_tdnn.py` `ECAPA_TDNN`, on the same fbank; compared
     with `s2m_export` and `s2m prosody`.
  3. fbank: torchaudio's kaldi fbank (our reference) and `s2m fbank` against
     kaldi-native-fbank (`pip install kaldi-native-fbank`) on the same 16 kHz samples.

Only the upstream modules needed are imported; unrelated heavy imports are replaced by small
placeholder modules in `sys.modules` (STUBS below says what each is and why). The upstream code
itself is never modified: the per-step noise of the sampling loops is injected by swapping the
`th` (torch) global of MDM's `diffusion/gaussian_diffusion.py` for a proxy whose `randn_like`
returns the next injected draw. Anything that cannot run is reported as "not run: why".

Exit status: 0 when every comparison that ran is within its bar (SPEC §9), 1 otherwise (with
`--strict`, also when anything was not run), 2 on usage errors.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import importlib.util
import io
import json
import math
import os
import platform
import subprocess
import sys
import tempfile
import time
import traceback
import types
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO / "weights-export" / "src"))  # works without `pip install -e` too

from s2m_export import audio as s2m_audio  # noqa: E402
from s2m_export import diffusion as s2m_diffusion  # noqa: E402
from s2m_export import export as s2m_export  # noqa: E402
from s2m_export import noise as s2m_noise  # noqa: E402
from s2m_export.mdm import guided  # noqa: E402

# ---------------------------------------------------------------------------------------------
# Bars (SPEC §9 and tests/README.md). "rel" = relative L2 ‖a − e‖₂ / ‖e‖₂.
BAR_SCHEDULE_MAX_REL = 1e-12
BAR_PE_MAX_ABS = 5e-5
BAR_DENOISER_REL = 1e-5
BAR_SAMPLE_REL = 1e-4
BAR_ECAPA_MAX_ABS = 1e-5
BAR_FBANK_F64_MAX_ABS = 1e-5  # a float32 fbank port vs torchaudio's float64 path
BAR_FBANK_MAX_ABS, BAR_FBANK_MEAN_ABS = 2e-2, 5e-5  # vs knf / torchaudio float32

GUIDANCE = 2.5
# (sampler, kept steps K, eta): MDM spacing "ddimK" for DDIM, section count "K" for DDPM
# (K = 1000: MDM's create_gaussian_diffusion, which keeps all steps).
SAMPLE_RUNS = [
    ("ddpm", 1000, 0.0),
    ("ddpm", 50, 0.0),
    ("ddim", 50, 0.0),
    ("ddim", 50, 0.5),
    ("ddim", 10, 0.0),
    ("ddim", 10, 1.0),
]
FORWARD_TIMESTEPS = (0, 417, 999)
LOOP = {"ddpm": "p_sample_loop", "ddim": "ddim_sample_loop"}

STUBS = {
    "clip": (
        "MDM `model/mdm.py` imports OpenAI CLIP at module level and `MDM.__init__` calls "
        "`clip.load(clip_version)` (downloads ViT weights) for text conditioning. Placeholder: "
        "`clip.load()` returns a parameterless `nn.Module`, `clip.model.convert_weights` does "
        "nothing, `clip.tokenize` raises. Text is never encoded: the prosody vector goes in "
        "through MDM's own cached-embedding path `y['text_embed']`."
    ),
    "model.rotation2xyz": (
        "MDM's `model/rotation2xyz.py` imports `model/smpl.py` (the `smplx` package and SMPL "
        "body-model files under body_models/) and `MDM.__init__` builds `Rotation2xyz`; it only "
        "converts rot6d to joint positions for losses and visualisation. Placeholder: "
        "`Rotation2xyz(device, dataset)` holding a parameterless `smpl_model` `nn.Module` "
        "(MDM's `_apply` / `train` overrides call into it)."
    ),
    "fairseq2, fairseq2.nn, fairseq2.nn.padding": (
        "Seamless `models/pretssel/ecapa_tdnn.py` imports `PaddingMask` and `to_padding_mask` "
        "from fairseq2 0.2, which needs its native library built for an old torch. "
        "Placeholder: `PaddingMask` (a class that refuses construction: it appears only in "
        "annotations and when a mask is passed, and we pass none, as Seamless does), and "
        "`to_padding_mask(seq_lens, S)` = the bool mask `arange(S)[None, :] < seq_lens[:, None]` "
        "(True = a real frame), "
        "fairseq2 0.2's semantics; it runs in `AttentiveStatisticsPooling` for the unmasked "
        "case. The module is loaded from its file, not through `seamless_communication/"
        "__init__.py` (which imports fairseq2's model loaders)."
    ),
}


# ---------------------------------------------------------------------------------------------
# Results


@dataclass
class Row:
    section: str  # "MDM", "Seamless", "fbank"
    model: str  # model label or "—"
    quantity: str
    comparison: str
    inputs: str = ""
    max_abs: float | None = None
    mean_abs: float | None = None
    rel_l2: float | None = None
    max_rel: float | None = None
    bar: str = "—"
    ok: bool | None = None  # None: informational or not run
    note: str = ""  # "not run: ..." or a remark

    def cells(self) -> list[str]:
        def f(v: float | None) -> str:
            if v is None:
                return ""
            return "0" if v == 0 else f"{v:.1e}"

        if self.note.startswith("not run"):
            verdict = "not run"
        else:
            verdict = {True: "ok", False: "**FAIL**", None: "info"}[self.ok]
        return [self.model, self.quantity, self.comparison, self.inputs, f(self.max_abs),
                f(self.mean_abs), f(self.rel_l2), f(self.max_rel), self.bar, verdict, self.note]


@dataclass
class Report:
    rows: list[Row] = field(default_factory=list)
    info: dict[str, str] = field(default_factory=dict)

    def add(self, row: Row) -> Row:
        self.rows.append(row)
        mark = row.cells()[9]
        vals = ", ".join(
            f"{k} {v:.2e}" for k, v in
            (("max abs", row.max_abs), ("mean abs", row.mean_abs), ("rel L2", row.rel_l2),
             ("max rel", row.max_rel)) if v is not None
        )
        print(f"  [{mark}] {row.section} {row.model} {row.quantity} — {row.comparison}"
              f" ({row.inputs}): {vals} {row.note}", flush=True)
        return row

    def not_run(self, section: str, model: str, quantity: str, comparison: str, why: str) -> None:
        self.add(Row(section, model, quantity, comparison, note=f"not run: {why}"))

    def summary(self) -> str:
        """One row per (section, quantity, comparison, bar), worst over the models (for a
        control, which must differ, the smallest difference)."""
        groups: dict[tuple, list[Row]] = {}
        order = {"MDM": 0, "Seamless": 1, "fbank": 2}
        for r in sorted(self.rows, key=lambda r: order[r.section]):  # stable within a section
            # fbank rows are model-independent: their input sets (speech, chirp) stay apart.
            inputs = r.inputs if r.section == "fbank" else ""
            key = (r.section, r.quantity, r.comparison, r.bar, inputs)
            groups.setdefault(key, []).append(r)
        head = ["section", "quantity", "comparison", "inputs", "models", "max abs", "mean abs",
                "rel L2", "max rel", "bar", "verdict"]
        out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]

        for (section, quantity, comparison, bar, _), rs in groups.items():
            pick = min if quantity.startswith("control") else max  # a control must differ

            def mx(rs, k):
                vs = [getattr(r, k) for r in rs if getattr(r, k) is not None]
                return pick(vs) if vs else None

            merged = Row(section, "", quantity, comparison,
                         " / ".join(dict.fromkeys(r.inputs for r in rs if r.inputs)),
                         mx(rs, "max_abs"), mx(rs, "mean_abs"), mx(rs, "rel_l2"), mx(rs, "max_rel"),
                         bar)
            if any(r.note.startswith("not run") for r in rs):
                why = [r.note for r in rs if r.note.startswith("not run")]
                merged.note = "; ".join(dict.fromkeys(why))
            elif any(r.ok is False for r in rs):
                merged.ok = False
            elif all(r.ok for r in rs):
                merged.ok = True
            c = merged.cells()
            models = ", ".join(dict.fromkeys(r.model.split(" (")[0] for r in rs))
            verdict = c[9] if not merged.note else merged.note
            cells = [section, quantity, comparison, c[3], models, *c[4:9], verdict]
            out.append("| " + " | ".join(x.replace("|", "\\|") for x in cells) + " |")
        return "\n".join(out)

    def markdown(self) -> str:
        head = ["model", "quantity", "comparison", "inputs", "max abs", "mean abs", "rel L2",
                "max rel", "bar", "verdict", "note"]
        out = []
        for k, v in self.info.items():
            out.append(f"- {k}: {v}")
        out += ["", "### Summary (worst over the models)", "", self.summary(), ""]
        for section in ("MDM", "Seamless", "fbank"):
            rows = [r for r in self.rows if r.section == section]
            if not rows:
                continue
            out.append(f"### {section}")
            out.append("")
            out.append("| " + " | ".join(head) + " |")
            out.append("|" + "---|" * len(head))
            for r in rows:
                out.append("| " + " | ".join(c.replace("|", "\\|") for c in r.cells()) + " |")
            out.append("")
        return "\n".join(out)


def diff(a: torch.Tensor | np.ndarray, e: torch.Tensor | np.ndarray) -> dict[str, float]:
    """max abs, mean abs and relative L2 of `a` against the expected `e` (float64)."""
    a = torch.as_tensor(np.asarray(a, dtype=np.float64) if isinstance(a, np.ndarray) else a)
    e = torch.as_tensor(np.asarray(e, dtype=np.float64) if isinstance(e, np.ndarray) else e)
    a, e = a.detach().double().reshape(-1), e.detach().double().reshape(-1)
    if a.shape != e.shape:
        raise ValueError(f"shape mismatch: {a.numel()} vs {e.numel()} elements")
    d = (a - e).abs()
    norm = e.norm().item()
    return {
        "max_abs": d.max().item() if d.numel() else 0.0,
        "mean_abs": d.mean().item() if d.numel() else 0.0,
        "rel_l2": (a - e).norm().item() / norm if norm > 0 else (0.0 if d.max() == 0 else math.inf),
    }


def worst(ds: list[dict[str, float]]) -> dict[str, float]:
    """The worst of several comparisons, per metric (mean abs: the largest per-input mean)."""
    return {k: max(d[k] for d in ds) for k in ds[0]}


def git_commit(path: Path, relevant: list[str]) -> str:
    """`<commit>` (+ a note when the files the script imports differ from it)."""
    try:
        head = subprocess.run(["git", "-C", str(path), "rev-parse", "HEAD"], check=True,
                              capture_output=True, text=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown (not a git checkout)"
    st = subprocess.run(["git", "-C", str(path), "status", "--porcelain", "--", *relevant],
                        capture_output=True, text=True).stdout.strip()
    return head + (f" (with local changes: {len(st.splitlines())} files)" if st else "")


# ---------------------------------------------------------------------------------------------
# Placeholder modules (STUBS)


def install_mdm_stubs() -> None:
    import torch.nn as nn

    clip = types.ModuleType("clip")
    clip.__doc__ = "s2m cross_check placeholder for OpenAI CLIP (see STUBS)"

    def _load(name, device="cpu", jit=False):  # noqa: ARG001
        return nn.Module(), None

    def _tokenize(*_a, **_k):
        raise RuntimeError("cross_check placeholder: CLIP text encoding is not available")

    clip.load = _load
    clip.tokenize = _tokenize
    clip.model = types.SimpleNamespace(convert_weights=lambda m: None)
    sys.modules["clip"] = clip

    r2x = types.ModuleType("model.rotation2xyz")
    r2x.__doc__ = "s2m cross_check placeholder for MDM's model/rotation2xyz.py (see STUBS)"

    class Rotation2xyz:
        def __init__(self, device, dataset="amass"):
            self.device, self.dataset = device, dataset
            self.smpl_model = nn.Module()

        def __call__(self, *_a, **_k):
            raise RuntimeError("cross_check placeholder: rot2xyz needs SMPL (not available)")

    r2x.Rotation2xyz = Rotation2xyz
    sys.modules["model.rotation2xyz"] = r2x


def install_fairseq2_stubs() -> None:
    f2 = types.ModuleType("fairseq2")
    f2nn = types.ModuleType("fairseq2.nn")
    pad = types.ModuleType("fairseq2.nn.padding")
    for m in (f2, f2nn, pad):
        m.__doc__ = "s2m cross_check placeholder for fairseq2 (see STUBS)"

    class PaddingMask:  # only an annotation here: no mask is ever passed
        def __init__(self, *_a, **_k):
            raise RuntimeError("cross_check placeholder: padding masks are not supported")

    def to_padding_mask(seq_lens: torch.Tensor, batch_seq_len: int) -> torch.Tensor:
        positions = torch.arange(batch_seq_len, device=seq_lens.device)
        return positions.unsqueeze(0) < seq_lens.unsqueeze(1)  # [N, S], True = real frame

    pad.PaddingMask = PaddingMask
    pad.to_padding_mask = to_padding_mask
    f2.nn = f2nn
    f2nn.padding = pad
    sys.modules.update({"fairseq2": f2, "fairseq2.nn": f2nn, "fairseq2.nn.padding": pad})


class InjectedTorch:
    """Stands in for the `th` global of MDM's gaussian_diffusion.py during one sampling loop:
    everything is torch's, except `randn_like`, which returns the next injected draw."""

    def __init__(self, draws: list[torch.Tensor]):
        self._draws = list(draws)
        self.taken = 0

    def randn_like(self, x: torch.Tensor, **_k) -> torch.Tensor:
        if not self._draws:
            raise RuntimeError("MDM drew more noise than injected")
        z = self._draws.pop(0)
        if tuple(z.shape) != tuple(x.shape):
            raise RuntimeError(f"injected z {tuple(z.shape)} vs x {tuple(x.shape)}")
        self.taken += 1
        return z.to(dtype=x.dtype, device=x.device)

    @property
    def left(self) -> int:
        return len(self._draws)

    def __getattr__(self, name: str):
        return getattr(torch, name)


# ---------------------------------------------------------------------------------------------
# Inputs


@dataclass
class Clip:
    name: str
    wav16k: Path  # a 16-bit 16 kHz mono WAV every implementation reads
    samples: np.ndarray  # float32 in [-1, 1], exactly the WAV's values
    speech: bool = True  # False for the synthetic chirp


def make_clips(sources: list[Path], synth: bool, tmp: Path) -> list[Clip]:
    """Each source: channel 0 (Seamless's choice), torchaudio-resampled to 16 kHz, written as
    16-bit PCM, read back — so torchaudio, knf and the Rust CLI see identical samples."""
    clips: list[Clip] = []
    for src in sources:
        x, sr = s2m_audio.read_wav(src, channel=0)
        y = s2m_audio.resample(torch.from_numpy(x), sr).numpy()
        out = tmp / f"{src.stem}.16k.wav"
        s2m_audio.write_wav(out, y, 16000)
        clips.append(Clip(src.stem, out, s2m_audio.read_wav(out)[0]))
    if synth:
        # A 3 s chirp 80 Hz -> 7.5 kHz with a noise burst and 0.3 s of digital silence.
        rng = np.random.default_rng(0)
        t = np.arange(48000) / 16000.0
        f0, f1, dur = 80.0, 7500.0, 3.0
        phase = 2 * np.pi * (f0 * t + (f1 - f0) / (2 * dur) * t**2)
        y = 0.4 * np.sin(phase)
        y[20000:24000] += 0.2 * rng.standard_normal(4000)
        y[30000:34800] = 0.0
        out = tmp / "synthetic_chirp.16k.wav"
        s2m_audio.write_wav(out, y.astype(np.float32), 16000)
        clips.append(Clip("synthetic_chirp", out, s2m_audio.read_wav(out)[0], speech=False))
    return clips


def default_sources() -> list[Path]:
    srcs = [REPO / "assets" / "hello.wav"]
    shared = REPO.parent / "shared" / "data" / "talkshow-clips"
    srcs += sorted(shared.glob("*/*/*.wav")) if shared.is_dir() else []
    return [p for p in srcs if p.is_file()]


def run_cli(binary: Path, args: list[str]) -> None:
    p = subprocess.run([str(binary), *args], capture_output=True, text=True)
    if p.returncode != 0:
        raise RuntimeError(f"s2m {' '.join(args[:1])} failed ({p.returncode}): {p.stderr.strip()}")


# ---------------------------------------------------------------------------------------------
# 3. fbank


def knf_fbank(samples: np.ndarray) -> np.ndarray:
    """kaldi-native-fbank with SPEC §1's options (its defaults except the dither, which knf
    1.2x sets to 3e-5, and 80 mel bins), on the waveform ×32768."""
    import kaldi_native_fbank as knf

    o = knf.FbankOptions()
    o.frame_opts.samp_freq = 16000
    o.frame_opts.frame_shift_ms = 10.0
    o.frame_opts.frame_length_ms = 25.0
    o.frame_opts.dither = 0.0
    o.frame_opts.preemph_coeff = 0.97
    o.frame_opts.remove_dc_offset = True
    o.frame_opts.window_type = "povey"
    o.frame_opts.round_to_power_of_two = True
    o.frame_opts.snip_edges = True
    o.mel_opts.num_bins = 80
    o.mel_opts.low_freq = 20.0
    o.mel_opts.high_freq = 0.0  # = Nyquist, 8000 Hz
    o.use_energy = False
    o.use_log_fbank = True
    o.use_power = True
    fb = knf.OnlineFbank(o)
    fb.accept_waveform(16000, (samples.astype(np.float32) * 32768.0).tolist())
    fb.input_finished()
    return np.stack([np.asarray(fb.get_frame(i)) for i in range(fb.num_frames_ready)])


def fbank_section(rep: Report, clips: list[Clip], binary: Path | None, tmp: Path) -> dict:
    """Returns {clip name: {"ta32", "ta64", "rust"}} fbanks for the encoder section."""
    fbanks: dict[str, dict[str, np.ndarray]] = {}
    for c in clips:
        w = torch.from_numpy(c.samples)
        fbanks[c.name] = {
            "ta32": s2m_audio.fbank(w).numpy(),
            "ta64": s2m_audio.fbank(w.double()).numpy(),
        }
        if binary is not None:
            out = tmp / f"{c.name}.fbank.npy"
            run_cli(binary, ["fbank", str(c.wav16k), "-o", str(out)])
            fbanks[c.name]["rust"] = np.load(out)
    have_knf = importlib.util.find_spec("kaldi_native_fbank") is not None
    if have_knf:
        for c in clips:
            fbanks[c.name]["knf"] = knf_fbank(c.samples)
    speech = [c for c in clips if c.speech]
    synth = [c for c in clips if not c.speech]
    spk = f"{len(speech)} speech clips"
    both = (BAR_FBANK_MAX_ABS, BAR_FBANK_MEAN_ABS)
    # (label, a, e, group, bar): SPEC §9's knf / float32 bars were measured on real speech; the
    # synthetic chirp has near-empty mel bands where even torchaudio's float32 and float64 paths
    # differ by ~0.6 nats (tests/README.md ¹), so it is reported without a bar there.
    pairs = [
        ("torchaudio kaldi fbank, float32", "ta32", "knf", speech, spk, both),
        ("torchaudio kaldi fbank, float64", "ta64", "knf", speech, spk, both),
        ("`s2m fbank`", "rust", "knf", speech, spk, both),
        ("torchaudio float32", "ta32", "ta64", speech, spk, None),
        ("torchaudio kaldi fbank, float32", "ta32", "knf", synth, "synthetic chirp", None),
        ("`s2m fbank`", "rust", "knf", synth, "synthetic chirp", None),
        ("torchaudio float32", "ta32", "ta64", synth, "synthetic chirp", None),
        ("`s2m fbank`", "rust", "ta64", clips, f"all {len(clips)} clips",
         (BAR_FBANK_F64_MAX_ABS, None)),
    ]
    ref_names = {"knf": "kaldi-native-fbank", "ta64": "torchaudio float64",
                 "ta32": "torchaudio float32"}
    for label, a, e, group, inputs, bar in pairs:
        if not group:
            continue
        comp = f"{label} vs {ref_names[e]}"
        if "knf" in (a, e) and not have_knf:
            rep.not_run("fbank", "—", "log-mel fbank [F, 80]", comp,
                        "kaldi_native_fbank not installed (pip install kaldi-native-fbank)")
            continue
        if "rust" in (a, e) and binary is None:
            rep.not_run("fbank", "—", "log-mel fbank [F, 80]", comp, "no s2m binary")
            continue
        per = []
        for c in group:
            fa, fe = fbanks[c.name][a], fbanks[c.name][e]
            if fa.shape != fe.shape:
                raise RuntimeError(f"{c.name}: {comp}: shapes {fa.shape} vs {fe.shape}")
            per.append(diff(fa, fe))
        w = worst(per)
        if bar is None:
            ok, bar_s = None, "—"
        elif bar[1] is None:
            ok, bar_s = w["max_abs"] <= bar[0], f"max {bar[0]:g}"
        else:
            ok = w["max_abs"] <= bar[0] and w["mean_abs"] <= bar[1]
            bar_s = f"max {bar[0]:g} / mean {bar[1]:g}"
        at = group[max(range(len(per)), key=lambda i: per[i]["max_abs"])].name
        rep.add(Row("fbank", "—", "log-mel fbank [F, 80]", comp, inputs, max_abs=w["max_abs"],
                    mean_abs=w["mean_abs"], rel_l2=w["rel_l2"], bar=bar_s, ok=ok,
                    note=f"worst clip per metric; max abs in {at}" if len(group) > 1 else ""))
    return fbanks


# ---------------------------------------------------------------------------------------------
# 2. Seamless ECAPA_TDNN


def load_seamless_ecapa(seamless: Path):
    models = seamless / "src" / "seamless_communication" / "models"
    # pretssel/ is the expressivity encoder's home; generator/ holds the same class (it differs
    # by one comment); any other ecapa_tdnn.py under models/ as a last resort.
    cands = [models / "pretssel" / "ecapa_tdnn.py", models / "generator" / "ecapa_tdnn.py"]
    cands += sorted(models.glob("**/ecapa_tdnn.py")) if models.is_dir() else []
    path = next((c for c in cands if c.is_file()), None)
    if path is None:
        raise FileNotFoundError(f"no ecapa_tdnn.py under {models} (is --seamless a "
                                "seamless_communication checkout?)")
    install_fairseq2_stubs()
    spec = importlib.util.spec_from_file_location("upstream_seamless_pretssel_ecapa_tdnn", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod, path


def build_seamless_ecapa(mod, model):
    """Seamless's ECAPA_TDNN with our config and state dict (strict), in eval mode, with
    forward hooks capturing the intermediates our `capture` dict names."""
    c = model.cfg.prosody_encoder
    up = mod.ECAPA_TDNN(
        channels=list(c.channels), kernel_sizes=list(c.kernel_sizes), dilations=list(c.dilations),
        attention_channels=c.attention_channels, res2net_scale=c.res2net_scale,
        se_channels=c.se_channels, global_context=c.global_context, groups=[1] * len(c.channels),
        embed_dim=c.embed_dim, input_dim=c.input_dim,
    )
    up.load_state_dict(model.prosody_encoder.state_dict(), strict=True)  # raises on any mismatch
    up.eval()
    captured: dict[str, torch.Tensor] = {}

    def hook(name):
        def f(_m, _i, out):
            captured[name] = out.detach()
        return f

    names = [f"blocks.{i}" for i in range(len(up.blocks))] + ["mfa", "asp", "asp_norm", "fc"]
    for n in names:
        up.get_submodule(n).register_forward_hook(hook(n))
    return up, names, captured


def ecapa_section(rep: Report, label: str, model, mod, clips: list[Clip], fbanks: dict,
                  binary: Path | None, model_path: Path, tmp: Path) -> None:
    c = model.cfg.prosody_encoder
    if c.eps != 1e-12:
        rep.not_run("Seamless", label, "ECAPA", "ours vs Seamless",
                    f"config eps {c.eps} (Seamless hard-codes 1e-12)")
        return
    up, names, captured = build_seamless_ecapa(mod, model)
    rep.add(Row("Seamless", label, "state dict", "ours → Seamless `ECAPA_TDNN`",
                f"{len(model.prosody_encoder.state_dict())} tensors", ok=True,
                note="loaded strict=True, keys verbatim"))

    inter, emb, rust_enc, rust_e2e = {n: [] for n in names}, [], [], []
    for clip in clips:
        fb = torch.from_numpy(fbanks[clip.name]["ta32"])
        x = s2m_audio.gcmvn(fb, model.gcmvn_mean, model.gcmvn_std).unsqueeze(0)
        cap: dict[str, torch.Tensor] = {}
        with torch.no_grad():
            ours = model.prosody_encoder(x, capture=cap)
            theirs = up(x)
        emb.append(diff(ours, theirs))
        for n in names:
            inter[n].append(diff(cap[n], captured[n]))
        if binary is not None and "rust" in fbanks[clip.name]:
            out = tmp / f"{label}.{clip.name}.prosody.npy"
            run_cli(binary, ["prosody", str(clip.wav16k), "--model", str(model_path),
                             "-o", str(out)])
            e_rust = np.load(out)
            if clip.speech:  # the chirp's fbank is ill-conditioned (see fbank_section)
                rust_e2e.append(diff(e_rust, theirs))
            fr = torch.from_numpy(fbanks[clip.name]["rust"]).float()
            xr = s2m_audio.gcmvn(fr, model.gcmvn_mean, model.gcmvn_std).unsqueeze(0)
            with torch.no_grad():
                theirs_r = up(xr)
            rust_enc.append(diff(e_rust, theirs_r))
    inputs = f"{len(clips)} clips, gcmvn(torchaudio f32 fbank)"
    w = worst(emb)
    rep.add(Row("Seamless", label, "embedding [E]", "ours vs Seamless `ECAPA_TDNN`", inputs,
                max_abs=w["max_abs"], rel_l2=w["rel_l2"], bar=f"max abs {BAR_ECAPA_MAX_ABS:g}",
                ok=w["max_abs"] <= BAR_ECAPA_MAX_ABS))
    wi = worst([d for n in names for d in inter[n]])
    rep.add(Row("Seamless", label, "intermediates " + ", ".join(names),
                "ours vs Seamless (forward hooks)", inputs, max_abs=wi["max_abs"],
                rel_l2=wi["rel_l2"], ok=None, note="worst over all"))
    if binary is None:
        rep.not_run("Seamless", label, "embedding [E]", "`s2m prosody` vs Seamless",
                    "no s2m binary")
        return
    w = worst(rust_enc)
    rep.add(Row("Seamless", label, "embedding [E]",
                "`s2m prosody` vs Seamless on the Rust fbank (`s2m fbank` → gcmvn)",
                f"{len(clips)} clips", max_abs=w["max_abs"], rel_l2=w["rel_l2"],
                bar=f"max abs {BAR_ECAPA_MAX_ABS:g}", ok=w["max_abs"] <= BAR_ECAPA_MAX_ABS))
    if not rust_e2e:
        return
    w = worst(rust_e2e)
    rep.add(Row("Seamless", label, "embedding [E]",
                "`s2m prosody` (own fbank) vs Seamless on the torchaudio fbank",
                f"{len(rust_e2e)} speech clips", max_abs=w["max_abs"], rel_l2=w["rel_l2"], ok=None,
                note="end to end: includes the fbank difference"))


# ---------------------------------------------------------------------------------------------
# 1. MDM


@dataclass
class MdmModules:
    mdm: types.ModuleType
    gd: types.ModuleType
    respace: types.ModuleType
    model_util: types.ModuleType
    cfg_model: type
    cfg_where: str


def load_mdm(mdm_dir: Path) -> MdmModules:
    if not (mdm_dir / "model" / "mdm.py").is_file():
        raise FileNotFoundError(f"{mdm_dir}/model/mdm.py not found (is --mdm an MDM checkout?)")
    install_mdm_stubs()
    sys.path.insert(0, str(mdm_dir))
    with contextlib.redirect_stdout(io.StringIO()):
        mdm = importlib.import_module("model.mdm")
        gd = importlib.import_module("diffusion.gaussian_diffusion")
        respace = importlib.import_module("diffusion.respace")
        model_util = importlib.import_module("utils.model_util")
        try:  # what sample/generate.py uses (needs joblib)
            cfg_model = importlib.import_module("utils.sampler_util").ClassifierFreeSampleModel
            where = "utils/sampler_util.py"
        except ImportError:  # the same class without the joblib import
            cfg_model = importlib.import_module("model.cfg_sampler").ClassifierFreeSampleModel
            where = "model/cfg_sampler.py"
    for name, m in (("model.mdm", mdm), ("diffusion.gaussian_diffusion", gd)):
        if not str(Path(m.__file__).resolve()).startswith(str(mdm_dir.resolve())):
            raise ImportError(f"{name} came from {m.__file__}, not from {mdm_dir}")
    return MdmModules(mdm, gd, respace, model_util, cfg_model, where)


MDM_ONLY_KEYS = {"sequence_pos_encoder.pe", "embed_timestep.sequence_pos_encoder.pe"}
RENAMED = {"embed_prosody.weight": "embed_text.weight", "embed_prosody.bias": "embed_text.bias"}


def build_mdm(m: MdmModules, model) -> tuple[torch.nn.Module, torch.nn.Module, dict]:
    """MDM's MDM with arguments matching our config, our weights, wrapped in its CFG model."""
    d = model.cfg.denoiser
    if d.layer_norm_eps != 1e-5 or d.activation != "gelu":
        raise ValueError(f"MDM fixes LayerNorm eps 1e-5 and takes activation; config has "
                         f"eps {d.layer_norm_eps}, activation {d.activation}")
    kwargs = dict(
        modeltype="", njoints=d.motion_dim, nfeats=1, num_actions=1, translation=True,
        pose_rep="rot6d", glob=True, glob_rot=True, latent_dim=d.latent_dim, ff_size=d.ff_size,
        num_layers=d.num_layers, num_heads=d.num_heads, dropout=d.dropout,
        activation=d.activation, data_rep="rot6d", dataset="amass", clip_dim=d.prosody_dim,
        arch="trans_enc", emb_trans_dec=False, clip_version="placeholder",
        cond_mode="text", text_encoder_type="clip",
        cond_mask_prob=model.cfg.diffusion.cond_drop_prob,
        pos_embed_max_len=d.max_len, mask_frames=False, emb_policy="add",
    )
    with contextlib.redirect_stdout(io.StringIO()):
        up = m.mdm.MDM(**kwargs)
    ours = model.denoiser.state_dict()
    mapped = {RENAMED.get(k, k): v for k, v in ours.items()}
    theirs = up.state_dict()
    missing = sorted(set(theirs) - set(mapped))
    unexpected = sorted(set(mapped) - set(theirs))
    if set(missing) != MDM_ONLY_KEYS or unexpected:
        raise RuntimeError(f"key mismatch: MDM-only {missing}, ours-only {unexpected}")
    for k, v in mapped.items():
        if tuple(v.shape) != tuple(theirs[k].shape):
            raise RuntimeError(f"{k}: ours {tuple(v.shape)} vs MDM {tuple(theirs[k].shape)}")
    # MDM's own loader (utils/model_util.py load_model_wo_clip): it drops the two pe buffers
    # from the dict (MDM recomputes them) and asserts nothing else is missing or unexpected.
    full = dict(mapped)
    for k in MDM_ONLY_KEYS:
        full[k] = theirs[k]
    m.model_util.load_model_wo_clip(up, full)
    up.eval()
    cfg = m.cfg_model(up)
    cfg.eval()
    info = {"kwargs": kwargs, "tensors": len(ours)}
    return up, cfg, info


def mdm_x(x: torch.Tensor) -> torch.Tensor:
    """ours [B, N, F] -> MDM [B, F, 1, N] (ours[n, f] = torch[0, f, 0, n])."""
    return x.permute(0, 2, 1).unsqueeze(2).contiguous()


def ours_x(x: torch.Tensor) -> torch.Tensor:
    return x.squeeze(2).permute(0, 2, 1).contiguous()


def mdm_y(prosody: torch.Tensor, frames: int, uncond: bool = False) -> dict:
    """model_kwargs['y'] as MDM's sampler builds it, with the prosody vector as the cached
    text embedding [1, B, E] (MDM's `text_embed` path: embed_text(mask_cond(text_embed)))."""
    b = prosody.shape[0]
    y = {
        "mask": torch.ones(b, 1, 1, frames, dtype=torch.bool),
        "lengths": torch.full((b,), frames, dtype=torch.int64),
        "text_embed": prosody.unsqueeze(0),
        "scale": torch.full((b,), GUIDANCE),
    }
    if uncond:
        y["uncond"] = True
    return y


def mdm_diffusion(m: MdmModules, steps: int, spacing: str):
    gd = m.gd
    if spacing == str(steps):  # all steps: MDM's own factory, exactly as train/sample call it
        args = types.SimpleNamespace(noise_schedule="cosine", diffusion_steps=steps,
                                     sigma_small=True, lambda_vel=0.0, lambda_rcxyz=0.0,
                                     lambda_fc=0.0)
        return m.model_util.create_gaussian_diffusion(args)
    # create_gaussian_diffusion with its `timestep_respacing` set (it hard-codes ''): the same
    # arguments, given to SpacedDiffusion directly.
    return m.respace.SpacedDiffusion(
        use_timesteps=m.respace.space_timesteps(steps, spacing),
        betas=gd.get_named_beta_schedule("cosine", steps, 1.0),
        model_mean_type=gd.ModelMeanType.START_X,
        model_var_type=gd.ModelVarType.FIXED_SMALL,
        loss_type=gd.LossType.MSE,
        rescale_timesteps=False,
    )


def mdm_sample(m: MdmModules, diff_up, cfg, noise: torch.Tensor, prosody: torch.Tensor,
               frames: int, sampler: str, eta: float) -> torch.Tensor:
    """MDM's own loop on the injected noise [K+1, N, F]: x_T as the loop's `noise` argument,
    and z_i returned by the i-th `th.randn_like` call of gaussian_diffusion.py. -> x0 [N, F]."""
    k = noise.shape[0] - 1
    inj = InjectedTorch([mdm_x(noise[1 + i].unsqueeze(0)) for i in range(k)])
    saved = m.gd.th
    m.gd.th = inj
    try:
        kw = dict(noise=mdm_x(noise[0].unsqueeze(0)), clip_denoised=False,
                  model_kwargs={"y": mdm_y(prosody, frames)}, progress=False)
        shape = (1, noise.shape[2], 1, frames)
        if sampler == "ddpm":
            out = diff_up.p_sample_loop(cfg, shape, **kw)
        else:
            out = diff_up.ddim_sample_loop(cfg, shape, eta=eta, **kw)
    finally:
        m.gd.th = saved
    if inj.taken != k or inj.left:
        raise RuntimeError(f"MDM drew {inj.taken} z for {k} steps")
    return ours_x(out)[0]


def mdm_section(rep: Report, label: str, model, m: MdmModules, prosody: torch.Tensor,
                frames: int, seed: int, binary: Path | None, model_path: Path, tmp: Path,
                runs: list[tuple[str, int, float]]) -> None:
    dc = model.cfg.diffusion
    if model.cfg.denoiser.attn_window:
        rep.not_run("MDM", label, "all", "ours vs MDM",
                    f"banded self-attention (attn_window {model.cfg.denoiser.attn_window}, ours) "
                    "has no MDM counterpart; the Rust paths are checked against the reference's "
                    "src_mask by the band.* goldens")
        return
    if (dc.noise_schedule, dc.predict, dc.variance) != ("cosine", "x0", "fixed_small") or \
            dc.cosine_s != 0.008 or dc.max_beta != 0.999:
        rep.not_run("MDM", label, "all", "ours vs MDM",
                    "MDM's cosine schedule is fixed at s = 0.008, max_beta 0.999 (config differs)")
        return
    up, cfg, info = build_mdm(m, model)
    rep.add(Row("MDM", label, "state dict", "ours → MDM `MDM` (cond_mode 'text')",
                f"{info['tensors']} tensors", ok=True,
                note="renamed embed_prosody.* → embed_text.*; MDM-only buffers "
                     "sequence_pos_encoder.pe, embed_timestep.sequence_pos_encoder.pe "
                     "(recomputed by MDM, not loaded); loaded by MDM's load_model_wo_clip"))
    pe_ours = model.denoiser.pe
    pe_mdm = up.sequence_pos_encoder.pe[:, 0, :]
    d = diff(pe_ours, pe_mdm)
    rep.add(Row("MDM", label, "positional table [max_len, d]",
                "ours vs MDM `PositionalEncoding.pe`",
                f"[{pe_ours.shape[0]}, {pe_ours.shape[1]}]", max_abs=d["max_abs"],
                rel_l2=d["rel_l2"], bar=f"max abs {BAR_PE_MAX_ABS:g}",
                ok=d["max_abs"] <= BAR_PE_MAX_ABS))

    # Denoiser forward: cond, null, CFG at a few timesteps.
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(1, frames, model.cfg.motion.dim, generator=g)
    den = model.denoiser
    per = {"cond": [], "null": [], "CFG 2.5": []}
    for t in FORWARD_TIMESTEPS:
        tt = torch.tensor([t])
        with torch.no_grad():
            o_c = den(x, tt, prosody, uncond=False)
            o_n = den(x, tt, prosody, uncond=True)
            o_g = guided(den, x, tt, prosody, GUIDANCE)
            u_c = ours_x(up(mdm_x(x), tt, mdm_y(prosody, frames)))
            u_n = ours_x(up(mdm_x(x), tt, mdm_y(prosody, frames, uncond=True)))
            u_g = ours_x(cfg(mdm_x(x), tt, mdm_y(prosody, frames)))
        per["cond"].append(diff(o_c, u_c))
        per["null"].append(diff(o_n, u_n))
        per["CFG 2.5"].append(diff(o_g, u_g))
    for k, ds in per.items():
        w = worst(ds)
        if k.startswith("CFG"):
            comp = "ours `guided` vs MDM `ClassifierFreeSampleModel`"
        else:
            comp = "ours vs MDM `MDM.forward`" + (" with y['uncond']" if k == "null" else "")
        rep.add(Row("MDM", label, f"denoiser x0, {k}", comp,
                    f"N={frames}, t ∈ {{{', '.join(map(str, FORWARD_TIMESTEPS))}}}",
                    max_abs=w["max_abs"], rel_l2=w["rel_l2"], bar=f"rel {BAR_DENOISER_REL:g}",
                    ok=w["rel_l2"] <= BAR_DENOISER_REL))

    steps = dc.steps
    mean, std = model.motion_mean, model.motion_std
    for sampler, k, eta in runs:
        if k > steps:
            continue
        spacing = f"ddim{k}" if sampler == "ddim" else str(k)
        run = f"{sampler.upper()}-{k}" + (f" η{eta:g}" if sampler == "ddim" else "")
        diff_up = mdm_diffusion(m, steps, spacing)
        sched = s2m_diffusion.Schedule.make(spacing, steps, dc.cosine_s, dc.max_beta)
        # Schedule arrays (float64) and kept timesteps.
        if list(diff_up.timestep_map) != [int(v) for v in sched.timesteps]:
            rep.add(Row("MDM", label, f"schedule {spacing}", "ours vs MDM SpacedDiffusion",
                        ok=False, note="kept timesteps differ"))
            continue
        mr = 0.0
        for name in sched.ARRAYS[1:]:
            a, e = getattr(sched, name), getattr(diff_up, name)
            den_e = np.maximum(np.abs(e), 1e-300)
            mr = max(mr, float(np.max(np.abs(a - e) / den_e)))
        rep.add(Row("MDM", label, f"schedule `{spacing}` ({len(sched.timesteps)} steps)",
                    "ours `Schedule.make` vs MDM `SpacedDiffusion` arrays", "float64, 9 arrays",
                    max_rel=mr, bar=f"max rel {BAR_SCHEDULE_MAX_REL:g}",
                    ok=mr <= BAR_SCHEDULE_MAX_REL))

        noise = torch.from_numpy(s2m_noise.sample_noise(seed, sched.num_steps, frames))
        t0 = time.time()

        def denoise(xx, tt):
            return guided(den, xx, tt, prosody.expand(xx.shape[0], -1), GUIDANCE)

        ours = s2m_diffusion.sample(denoise, sched, noise, sampler, eta)
        t1 = time.time()
        theirs = mdm_sample(m, diff_up, cfg, noise, prosody, frames, sampler, eta)
        t2 = time.time()
        d = diff(ours, theirs)
        rep.add(Row("MDM", label, f"sample x0 {run}",
                    f"ours `diffusion.sample` vs MDM `{LOOP[sampler]}`",
                    f"N={frames}, CFG {GUIDANCE}, noise seed {seed}", max_abs=d["max_abs"],
                    rel_l2=d["rel_l2"], bar=f"rel {BAR_SAMPLE_REL:g}",
                    ok=d["rel_l2"] <= BAR_SAMPLE_REL,
                    note=f"{t1 - t0:.0f} s / {t2 - t1:.0f} s"))
        if (sampler, k) == ("ddpm", 50):
            # Control: the same run with the z draws in reverse order must NOT match, so the
            # rows above do check the documented order (x_T, then the noisiest step's z first).
            rev = torch.cat([noise[:1], noise[1:].flip(0)])
            other = mdm_sample(m, diff_up, cfg, rev, prosody, frames, sampler, eta)
            d = diff(ours, other)
            rep.add(Row("MDM", label, f"control: sample x0 {run}",
                        "ours vs MDM fed the z draws in reverse order (must differ)",
                        f"N={frames}", max_abs=d["max_abs"], rel_l2=d["rel_l2"],
                        bar=f"rel > {BAR_SAMPLE_REL:g}", ok=d["rel_l2"] > BAR_SAMPLE_REL))
        if binary is None:
            rep.not_run("MDM", label, f"sample motion {run}", "`s2m generate` vs MDM",
                        "no s2m binary")
            continue
        wav = tmp / f"frames{frames}.wav"
        if not wav.exists():  # only its length matters: the prosody vector is injected
            s2m_audio.write_wav(wav, 0.01 * np.sin(np.arange(frames * 16000 // 30) * 0.05), 16000)
        np.save(tmp / "noise.npy", noise.numpy())
        np.save(tmp / "prosody.npy", prosody[0].numpy())
        out_npy = tmp / "motion.npy"
        args = ["generate", str(wav), "--model", str(model_path), "-o", str(out_npy),
                "--noise", str(tmp / "noise.npy"), "--prosody", str(tmp / "prosody.npy"),
                "--sampler", sampler, "--steps", str(k), "--guidance", str(GUIDANCE),
                "--device", "cpu", "-q"]
        if sampler == "ddim":
            args += ["--eta", str(eta)]
        t3 = time.time()
        run_cli(binary, args)
        t4 = time.time()
        rust = np.load(out_npy)
        motion_up = theirs * std + mean
        d = diff(rust, motion_up)
        rep.add(Row("MDM", label, f"sample motion {run}",
                    "`s2m generate --noise --prosody` vs MDM x0·std + mean",
                    f"N={frames}, CFG {GUIDANCE}, noise seed {seed}", max_abs=d["max_abs"],
                    rel_l2=d["rel_l2"], bar=f"rel {BAR_SAMPLE_REL:g}",
                    ok=d["rel_l2"] <= BAR_SAMPLE_REL, note=f"{t4 - t3:.0f} s"))


# ---------------------------------------------------------------------------------------------


FIXTURE_RUNS = {  # samples.safetensors run -> (sampler, K, eta, noise source)
    "ddpm1000": ("ddpm", 1000, 0.0, "seed"),
    "ddpm50": ("ddpm", 50, 0.0, "seed"),
    "ddim50_eta0": ("ddim", 50, 0.0, "seed"),
    "ddim50_eta0.5": ("ddim", 50, 0.5, "seed"),
    "ddim10_injected": ("ddim", 10, 0.0, "noise"),
    "ddim10_eta1_injected": ("ddim", 10, 1.0, "noise"),
    "cli.ddpm1000": ("ddpm", 1000, 0.0, "cli"),
    "cli.ddim50_eta0": ("ddim", 50, 0.0, "cli"),
}


def fixtures_section(rep: Report, fx: Path, m: MdmModules | None, sea, skip1000: bool) -> None:
    """The committed golden fixtures (tests/fixtures/, written by our reference) against the
    upstream classes: the fixture inputs through MDM / Seamless vs the fixture outputs."""
    from safetensors.torch import load_file

    label = "fixtures (model_tiny)"
    model = s2m_export.load(fx / "model_tiny.safetensors")
    if sea is not None:
        e = load_file(str(fx / "ecapa.safetensors"))
        up, names, captured = build_seamless_ecapa(sea, model)
        emb, inter = [], []
        for clip in ("f8", "f40"):
            with torch.no_grad():
                out = up(e[f"{clip}.input"].unsqueeze(0))
            emb.append(diff(out, e[f"{clip}.embedding"]))
            inter += [diff(captured[n], e[f"{clip}.{n}"]) for n in names]
        fb = s2m_audio.gcmvn(e["frontend.fbank"], model.gcmvn_mean, model.gcmvn_std)
        with torch.no_grad():
            emb.append(diff(up(fb.unsqueeze(0)), e["frontend.embedding"]))
        w = worst(emb)
        rep.add(Row("Seamless", label, "embedding [E]",
                    "fixture (ecapa.safetensors) vs Seamless on the fixture input",
                    "f8, f40, frontend", max_abs=w["max_abs"], rel_l2=w["rel_l2"],
                    bar=f"max abs {BAR_ECAPA_MAX_ABS:g}", ok=w["max_abs"] <= BAR_ECAPA_MAX_ABS))
        w = worst(inter)
        rep.add(Row("Seamless", label, "intermediates " + ", ".join(names),
                    "fixture vs Seamless (forward hooks)", "f8, f40", max_abs=w["max_abs"],
                    rel_l2=w["rel_l2"], bar=f"max abs {BAR_ECAPA_MAX_ABS:g}",
                    ok=w["max_abs"] <= BAR_ECAPA_MAX_ABS))
    if m is None:
        return
    up, cfg, _ = build_mdm(m, model)
    dn = load_file(str(fx / "denoiser.safetensors"))
    x = dn["x_t"].unsqueeze(0)
    t = dn["t"].reshape(1).long()
    pr = dn["prosody"].unsqueeze(0)
    n = x.shape[1]
    with torch.no_grad():
        outs = {
            "cond": ours_x(up(mdm_x(x), t, mdm_y(pr, n))),
            "null": ours_x(up(mdm_x(x), t, mdm_y(pr, n, uncond=True))),
            "cfg": ours_x(cfg(mdm_x(x), t, mdm_y(pr, n))),
        }
    ds = [diff(outs[k][0], dn[f"{k}.x0"]) for k in outs]
    w = worst(ds)
    rep.add(Row("MDM", label, "denoiser x0, cond / null / CFG 2.5",
                "fixture (denoiser.safetensors) vs MDM `MDM` / `ClassifierFreeSampleModel`",
                f"N={n}, t={int(t)}", max_abs=w["max_abs"], rel_l2=w["rel_l2"],
                bar=f"rel {BAR_DENOISER_REL:g}", ok=w["rel_l2"] <= BAR_DENOISER_REL))
    sm = load_file(str(fx / "samples.safetensors"))
    for run, (sampler, k, eta, src) in FIXTURE_RUNS.items():
        if f"{run}.x0" not in sm or (skip1000 and k == 1000):
            continue
        expected = sm[f"{run}.x0"]
        n = expected.shape[0]
        if src == "noise":
            noise, pr = sm[f"{run}.noise"], sm[f"{run}.prosody"]
        elif src == "cli":
            seed = int(sm["cli.seed"].reshape(-1)[0])
            noise = torch.from_numpy(s2m_noise.sample_noise(seed, k, n))
            pr = sm["cli.embedding"]
        else:
            seed = int(sm[f"{run}.seed"].reshape(-1)[0])
            noise = torch.from_numpy(s2m_noise.sample_noise(seed, k, n))
            pr = sm[f"{run}.prosody"]
        spacing = f"ddim{k}" if sampler == "ddim" else str(k)
        got = mdm_sample(m, mdm_diffusion(m, 1000, spacing), cfg, noise, pr.unsqueeze(0), n,
                         sampler, eta)
        d = diff(got, expected)
        rep.add(Row("MDM", label, f"sample x0 `{run}`",
                    f"fixture (samples.safetensors) vs MDM `{LOOP[sampler]}`",
                    f"N={n}, {sampler.upper()}-{k}" + (f" η{eta:g}" if sampler == "ddim" else ""),
                    max_abs=d["max_abs"], rel_l2=d["rel_l2"], bar=f"rel {BAR_SAMPLE_REL:g}",
                    ok=d["rel_l2"] <= BAR_SAMPLE_REL))


def why(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}"


def make_random_models(presets: list[str], tmp: Path) -> list[tuple[str, Path]]:
    out = []
    for p in presets:
        path = tmp / f"random_{p}.safetensors"
        subprocess.run([sys.executable, "-m", "s2m_export", "export", "--random", "--preset", p,
                        "--seed", "0", "--date", "2026-12-13", "-o", str(path)], check=True,
                       capture_output=True, cwd=REPO,
                       env={**os.environ, "PYTHONPATH": str(REPO / "weights-export" / "src")})
        out.append((f"{p} (random, seed 0)", path))
    return out


def find_binary(arg: str | None) -> tuple[Path | None, str]:
    if arg == "none":
        return None, "not used (--s2m none)"
    cands = [Path(arg)] if arg else [REPO / "target" / d / "s2m" for d in ("release", "debug")]
    for c in cands:
        if c.is_file() and os.access(c, os.X_OK):
            v = subprocess.run([str(c), "--version"], capture_output=True, text=True).stdout.strip()
            mtime = time.strftime("%Y-%m-%d %H:%M", time.localtime(c.stat().st_mtime))
            return c, f"{c} ({v}, built {mtime})"
    return None, f"not found ({', '.join(map(str, cands))}); build with cargo build --release"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--mdm", type=Path, help="checkout of GuyTevet/motion-diffusion-model")
    ap.add_argument("--seamless", type=Path,
                    help="checkout of facebookresearch/seamless_communication")
    ap.add_argument("--model", type=Path, action="append", default=[],
                    help="s2m model file (repeatable); default: random tiny and paper models "
                         "(export --random --seed 0) and assets/models/s2m-demo.safetensors")
    ap.add_argument("--preset", action="append", default=None,
                    help="random presets to make when no --model is given (default tiny, paper)")
    ap.add_argument("--audio", type=Path, action="append", default=[],
                    help="WAV file (repeatable); default assets/hello.wav and the TalkSHOW clips "
                         "in ../shared/data, plus a synthetic chirp")
    ap.add_argument("--no-synthetic", action="store_true", help="leave out the synthetic chirp")
    ap.add_argument("--s2m", help="the s2m binary (default target/release/s2m, then target/debug; "
                                  "'none' to skip the Rust rows)")
    ap.add_argument("--frames", type=int, default=30, help="motion frames per sample (default 30)")
    ap.add_argument("--seed", type=int, default=0, help="portable noise seed (default 0)")
    ap.add_argument("--skip-ddpm1000", action="store_true", help="leave out the 1000-step DDPM run")
    ap.add_argument("--no-fixtures", action="store_true",
                    help="leave out the golden fixtures (tests/fixtures) vs upstream rows")
    ap.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    ap.add_argument("--strict", action="store_true", help="exit 1 when anything was not run")
    ap.add_argument("--markdown", type=Path, help="write the tables here")
    ap.add_argument("--json", type=Path, help="write all rows as JSON here")
    a = ap.parse_args(argv)

    torch.set_num_threads(a.threads)
    rep = Report()
    binary, binfo = find_binary(a.s2m)
    rep.info["s2m binary"] = binfo
    rep.info["host"] = (f"torch {torch.__version__}, numpy {np.__version__}, Python "
                        f"{platform.python_version()}, {platform.machine()} "
                        f"({torch.backends.cpu.get_cpu_capability()}), {a.threads} torch thread(s)")
    try:
        import kaldi_native_fbank as knf
        rep.info["kaldi-native-fbank"] = getattr(knf, "__version__", "installed")
    except ImportError:
        rep.info["kaldi-native-fbank"] = "not installed"
    if a.mdm:
        used = ["model", "diffusion", "utils", "data_loaders"]
        rep.info["MDM"] = f"{a.mdm} at {git_commit(a.mdm, used)}"
    if a.seamless:
        rep.info["Seamless"] = f"{a.seamless} at " + git_commit(
            a.seamless, ["src/seamless_communication/models"])
    for k, v in rep.info.items():
        print(f"{k}: {v}", flush=True)

    with tempfile.TemporaryDirectory(prefix="s2m-upstream-") as td:
        tmp = Path(td)
        if a.model:
            models = [(p.name, p) for p in a.model]
        else:
            models = make_random_models(a.preset or ["tiny", "paper"], tmp)
            demo = REPO / "assets" / "models" / "s2m-demo.safetensors"
            if demo.is_file():
                models.append(("demo (trained, bundled)", demo))
        sources = a.audio or default_sources()
        clips = make_clips(sources, not a.no_synthetic, tmp)
        rep.info["models"] = "; ".join(f"{lbl}: {p.name}" for lbl, p in models)
        rep.info["audio"] = (f"{len(clips)} clips: " + ", ".join(c.name for c in clips)
                             + " (channel 0 → torchaudio resample to 16 kHz → 16-bit WAV)")
        runs = [r for r in SAMPLE_RUNS if not (a.skip_ddpm1000 and r[1] == 1000)]

        print("\n== fbank", flush=True)
        fbanks = fbank_section(rep, clips, binary, tmp)

        print("\n== Seamless ECAPA_TDNN", flush=True)
        sea = None
        if a.seamless is None:
            rep.not_run("Seamless", "—", "ECAPA", "ours vs Seamless",
                        "no --seamless checkout given")
        else:
            try:
                sea, path = load_seamless_ecapa(a.seamless)
                rep.info["Seamless class"] = str(path.relative_to(a.seamless))
            except Exception as exc:  # noqa: BLE001 - reported, not hidden
                rep.not_run("Seamless", "—", "ECAPA", "ours vs Seamless", why(exc))
        loaded = [(lbl, p, s2m_export.load(p)) for lbl, p in models]
        if sea is not None:
            for lbl, p, model in loaded:
                try:
                    ecapa_section(rep, lbl, model, sea, clips, fbanks, binary, p, tmp)
                except Exception as exc:  # noqa: BLE001
                    traceback.print_exc()
                    rep.not_run("Seamless", lbl, "ECAPA", "ours vs Seamless", why(exc))

        print("\n== MDM", flush=True)
        mm = None
        if a.mdm is None:
            rep.not_run("MDM", "—", "denoiser and samplers", "ours vs MDM",
                        "no --mdm checkout given")
        else:
            try:
                mm = load_mdm(a.mdm)
                rep.info["MDM classes"] = (f"model/mdm.py MDM, {mm.cfg_where} "
                                           "ClassifierFreeSampleModel, diffusion/respace.py "
                                           "SpacedDiffusion (utils/model_util.py "
                                           "create_gaussian_diffusion for all 1000 steps)")
            except Exception as exc:  # noqa: BLE001
                traceback.print_exc()
                rep.not_run("MDM", "—", "denoiser and samplers", "ours vs MDM", why(exc))
        if mm is not None:
            for lbl, p, model in loaded:
                # The prosody vector: our encoder's embedding of the first clip.
                with torch.no_grad():
                    fb = torch.from_numpy(fbanks[clips[0].name]["ta32"])
                    e = model.prosody_encoder(
                        s2m_audio.gcmvn(fb, model.gcmvn_mean, model.gcmvn_std).unsqueeze(0))
                frames = min(a.frames, model.cfg.motion.max_frames)
                try:
                    mdm_section(rep, lbl, model, mm, e, frames, a.seed, binary, p, tmp, runs)
                except Exception as exc:  # noqa: BLE001
                    traceback.print_exc()
                    rep.not_run("MDM", lbl, "denoiser and samplers", "ours vs MDM", why(exc))

        fx = REPO / "tests" / "fixtures"
        fx_row = ("MDM", "fixtures", "golden fixtures", "fixture vs upstream")
        if a.no_fixtures:
            pass
        elif not (fx / "model_tiny.safetensors").is_file():
            rep.not_run(*fx_row, f"{fx} has no model_tiny.safetensors")
        elif mm is None and sea is None:
            rep.not_run(*fx_row, "no upstream checkout")
        else:
            print("\n== golden fixtures", flush=True)
            try:
                fixtures_section(rep, fx, mm, sea, a.skip_ddpm1000)
            except Exception as exc:  # noqa: BLE001
                traceback.print_exc()
                rep.not_run(*fx_row, why(exc))

    rep.info["stubs"] = "; ".join(STUBS)
    md = rep.markdown()
    print("\n" + md)
    print("Stubs (placeholder modules in sys.modules):")
    for k, v in STUBS.items():
        print(f"- {k}: {v}")
    if a.markdown:
        a.markdown.write_text(md + "\n")
    if a.json:
        a.json.write_text(json.dumps({"info": rep.info, "stubs": STUBS,
                                      "rows": [r.__dict__ for r in rep.rows]}, indent=1) + "\n")
    failed = [r for r in rep.rows if r.ok is False]
    skipped = [r for r in rep.rows if r.note.startswith("not run")]
    print(f"\n{len(rep.rows)} rows: {len(failed)} over their bar, {len(skipped)} not run")
    return 1 if failed or (a.strict and skipped) else 0


if __name__ == "__main__":
    sys.exit(main())
