"""Convert SeamlessExpressive's ECAPA-TDNN expressivity encoder into our model file.

`python -m s2m_export convert-seamless CKPT --denoiser S2M_FILE -o FILE` writes a complete
format-v1 model: the Seamless encoder (keys verbatim, prefix replaced by `prosody_encoder.`),
Seamless's published gcmvn statistics, and the denoiser + motion statistics + config of an
existing s2m model file (whose `denoiser.prosody_dim` must be 512).

`--encoder-only` instead writes an encoder-only file (`format = "s2m-encoder"`, tensors
`prosody_encoder.*`, `gcmvn_mean`, `gcmvn_std`; config with `audio`, `prosody_encoder`,
`provenance`) for precomputing embeddings; the Rust model loader does not take it.

Checkpoints: `pretssel_melhifigan_wm*.pt` (keys under `encoder_frontend.prosody_encoder.`) or
`m2m_expressive_unity.pt` (under `prosody_encoder_model.`), the state dict optionally nested
under `"model"`. Loaded with `torch.load(weights_only=True)`; `trust_pickle=True` permits full
unpickling for checkpoints that need it (only for files you trust).
"""

from __future__ import annotations

import dataclasses
import datetime
import json
from pathlib import Path

import torch
from torch import Tensor

from .config import FORMAT_VERSION, AudioConfig, EcapaConfig, Provenance
from .ecapa_tdnn import ECAPA_TDNN
from .export import DENOISER_PREFIX, ENCODER_PREFIX, load, read, save_tensors
from .seamless_gcmvn import GCMVN_MEAN, GCMVN_SOURCE, GCMVN_STD
from .st import save as st_save

SEAMLESS_PREFIXES = ("encoder_frontend.prosody_encoder.", "prosody_encoder_model.")
ENCODER_FORMAT = "s2m-encoder"


def gcmvn_stats() -> tuple[Tensor, Tensor]:
    mean = torch.tensor([float(v) for v in GCMVN_MEAN], dtype=torch.float64).float()
    std = torch.tensor([float(v) for v in GCMVN_STD], dtype=torch.float64).float()
    return mean, std


def _state_dict(obj: object, path: str) -> dict[str, Tensor]:
    if isinstance(obj, dict) and "model" in obj and isinstance(obj["model"], dict):
        obj = obj["model"]
    if not isinstance(obj, dict):
        raise ValueError(f"{path}: checkpoint is not a state dict (got {type(obj).__name__})")
    return {k: v for k, v in obj.items() if isinstance(v, Tensor)}


def extract_encoder(state: dict[str, Tensor], path: str = "checkpoint") -> tuple[dict[str, Tensor], str]:
    """The ECAPA-TDNN tensors (prefix stripped) and the prefix found; strict against the
    SeamlessExpressive base config (138 tensors)."""
    for prefix in SEAMLESS_PREFIXES:
        sub = {k[len(prefix):]: v for k, v in state.items() if k.startswith(prefix)}
        if sub:
            break
    else:
        raise ValueError(
            f"{path}: no tensors under {' or '.join(SEAMLESS_PREFIXES)} "
            "(not a pretssel_melhifigan or m2m_expressive_unity checkpoint?)"
        )
    expected = ECAPA_TDNN(EcapaConfig()).state_dict()
    missing = sorted(set(expected) - set(sub))
    unused = sorted(set(sub) - set(expected))
    if missing or unused:
        raise ValueError(f"{path}: encoder tensors under {prefix}: missing {missing}, unexpected {unused}")
    for k, v in sub.items():
        if tuple(v.shape) != tuple(expected[k].shape):
            raise ValueError(
                f"{path}: tensor {prefix}{k} has shape {list(v.shape)}, expected {list(expected[k].shape)}"
            )
    return {k: sub[k].detach().to(torch.float32).contiguous() for k in expected}, prefix


def load_checkpoint(path: str | Path, trust_pickle: bool = False) -> dict[str, Tensor]:
    path = str(path)
    if not Path(path).is_file():
        raise ValueError(f"{path}: no such checkpoint file")
    try:
        obj = torch.load(path, map_location="cpu", weights_only=not trust_pickle)
    except Exception as exc:  # torch raises UnpicklingError, RuntimeError, ...
        hint = "" if trust_pickle else " (if you trust the file, retry with --trust-pickle)"
        raise ValueError(f"{path}: cannot load checkpoint: {exc}{hint}") from exc
    return _state_dict(obj, path)


def _provenance(ckpt: str, prefix: str, date: str | None, extra: str) -> dict:
    return {
        "data": (
            f"prosody encoder: SeamlessExpressive ECAPA-TDNN from {Path(ckpt).name} "
            f"(keys under {prefix}); gcmvn: {GCMVN_SOURCE}{extra}"
        ),
        "licence": "prosody encoder: SeamlessExpressive licence (gated, non-commercial)",
        "date": date or datetime.date.today().isoformat(),
        "command": "python -m s2m_export convert-seamless",
        "seed": None,
        "torch_version": torch.__version__.split("+")[0],
    }


def convert_state(
    state: dict[str, Tensor], out: str | Path, denoiser: str | Path | None, ckpt_name: str,
    date: str | None = None,
) -> None:
    enc, prefix = extract_encoder(state, ckpt_name)
    mean, std = gcmvn_stats()
    if denoiser is None:
        cfg = {
            "format_version": FORMAT_VERSION,
            "preset": "seamless-encoder",
            "prosody_encoder": dataclasses.asdict(EcapaConfig()),
            "provenance": _provenance(ckpt_name, prefix, date, ""),
        }
        cfg["audio"] = dataclasses.asdict(AudioConfig())
        tensors = {ENCODER_PREFIX + k: v for k, v in enc.items()}
        tensors["gcmvn_mean"] = mean
        tensors["gcmvn_std"] = std
        st_save(tensors, out, metadata={
            "format": ENCODER_FORMAT, "format_version": str(FORMAT_VERSION),
            "config": json.dumps(cfg, separators=(",", ":")),
        })
        return
    base = load(denoiser)  # strict: a valid s2m model file
    if base.cfg.denoiser.prosody_dim != 512:
        raise ValueError(
            f"{denoiser}: denoiser.prosody_dim is {base.cfg.denoiser.prosody_dim}; "
            "the Seamless encoder produces 512"
        )
    cfg = base.cfg
    cfg.prosody_encoder = EcapaConfig()
    prov = _provenance(ckpt_name, prefix, date, f"; denoiser: {Path(denoiser).name} ({cfg.provenance.data})")
    cfg.provenance = Provenance(**prov)
    cfg.validate()
    tensors = {ENCODER_PREFIX + k: v for k, v in enc.items()}
    tensors.update(
        {k: v for k, v in base.tensors().items() if k.startswith(DENOISER_PREFIX)}
    )
    tensors["gcmvn_mean"] = mean
    tensors["gcmvn_std"] = std
    tensors["motion_mean"] = base.motion_mean
    tensors["motion_std"] = base.motion_std
    save_tensors(tensors, cfg, out)


def convert(
    ckpt: str | Path, out: str | Path, denoiser: str | Path | None = None, date: str | None = None,
    encoder_only: bool = False, trust_pickle: bool = False,
) -> None:
    if denoiser is None and not encoder_only:
        raise ValueError("convert-seamless needs --denoiser S2M_FILE (or --encoder-only)")
    if denoiser is not None and encoder_only:
        raise ValueError("--denoiser and --encoder-only exclude each other")
    state = load_checkpoint(ckpt, trust_pickle)
    convert_state(state, out, denoiser, str(ckpt), date)


def load_encoder(path: str | Path) -> tuple[ECAPA_TDNN, Tensor, Tensor]:
    """Read an encoder-only file (strict)."""
    tensors, meta = read(path)
    if meta.get("format") != ENCODER_FORMAT:
        raise ValueError(f"{path}: not an {ENCODER_FORMAT} file")
    cfg = EcapaConfig(**json.loads(meta["config"])["prosody_encoder"])
    enc = ECAPA_TDNN(cfg)
    sub = {k[len(ENCODER_PREFIX):]: v for k, v in tensors.items() if k.startswith(ENCODER_PREFIX)}
    enc.load_state_dict(sub, strict=True)
    return enc.eval(), tensors["gcmvn_mean"], tensors["gcmvn_std"]
