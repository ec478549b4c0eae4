"""The one-file model format v1 (weights-export/README.md): write, read, random models."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import torch
from safetensors import safe_open
from torch import Tensor, nn

from .config import FORMAT_VERSION, ModelConfig, preset
from .ecapa_tdnn import ECAPA_TDNN
from .mdm import MDM
from .st import save as save_file

ENCODER_PREFIX = "prosody_encoder."
DENOISER_PREFIX = "denoiser."
STAT_KEYS = ("gcmvn_mean", "gcmvn_std", "motion_mean", "motion_std")


@dataclass
class S2MModel:
    cfg: ModelConfig
    prosody_encoder: ECAPA_TDNN
    denoiser: MDM
    gcmvn_mean: Tensor
    gcmvn_std: Tensor
    motion_mean: Tensor
    motion_std: Tensor

    def eval(self) -> "S2MModel":
        self.prosody_encoder.eval()
        self.denoiser.eval()
        return self

    def train(self, mode: bool = True) -> "S2MModel":
        """Training mode for the denoiser (its dropouts on); the prosody encoder stays frozen
        in eval mode, as the paper freezes its expressivity encoder."""
        self.prosody_encoder.eval()
        self.denoiser.train(mode)
        return self

    def tensors(self, half: bool = False) -> dict[str, Tensor]:
        """Every tensor of the model file, float32; with `half`, the two networks' tensors
        (`prosody_encoder.*`, `denoiser.*`) in float16 and the normalisation statistics still
        float32 (the loaders widen float16 to float32)."""
        out: dict[str, Tensor] = {}
        for k, v in self.prosody_encoder.state_dict().items():
            out[ENCODER_PREFIX + k] = v
        for k, v in self.denoiser.state_dict().items():
            out[DENOISER_PREFIX + k] = v
        out["gcmvn_mean"] = self.gcmvn_mean
        out["gcmvn_std"] = self.gcmvn_std
        out["motion_mean"] = self.motion_mean
        out["motion_std"] = self.motion_std
        net = (ENCODER_PREFIX, DENOISER_PREFIX)
        return {k: v.detach().to(torch.float16 if half and k.startswith(net) else torch.float32)
                .contiguous() for k, v in out.items()}


def randomize_(module: nn.Module, gen: torch.Generator) -> None:
    """Independent random values for every parameter (documented in the README):
    weights U(-a, a) with a = sqrt(3 / fan_in) (unit-variance pre-activations), biases
    0.1*N(0,1), LayerNorm weights 1 + 0.1*N(0,1) and biases 0.1*N(0,1) - so that no two
    layers share values and a gamma/beta or layer mix-up cannot pass a golden test."""
    with torch.no_grad():
        for mod in module.modules():
            for name, p in mod.named_parameters(recurse=False):
                if isinstance(mod, nn.LayerNorm):
                    base = 1.0 if name == "weight" else 0.0
                    p.copy_(base + 0.1 * torch.randn(p.shape, generator=gen))
                elif p.dim() >= 2:
                    fan_in = p.shape[1] * (math.prod(p.shape[2:]) if p.dim() > 2 else 1)
                    a = math.sqrt(3.0 / fan_in)
                    p.copy_((torch.rand(p.shape, generator=gen) * 2 - 1) * a)
                else:
                    p.copy_(0.1 * torch.randn(p.shape, generator=gen))


def random_model(cfg: ModelConfig, seed: int) -> S2MModel:
    """A randomly initialised model. Statistics (random but plausible, documented):
    gcmvn_mean = 8 + 6 U(0,1) (log-mel scale), gcmvn_std = 2 + 2 U(0,1),
    motion_mean = 0.2 N(0,1) rad, motion_std = 0.1 + 0.4 U(0,1) rad."""
    cfg.validate()
    torch.manual_seed(seed)
    gen = torch.Generator().manual_seed(seed)
    enc = ECAPA_TDNN(cfg.prosody_encoder)
    den = MDM(cfg.denoiser)
    randomize_(enc, gen)
    randomize_(den, gen)
    n_mel = cfg.audio.fbank.num_mel_bins
    return S2MModel(
        cfg=cfg,
        prosody_encoder=enc,
        denoiser=den,
        gcmvn_mean=8.0 + 6.0 * torch.rand(n_mel, generator=gen),
        gcmvn_std=2.0 + 2.0 * torch.rand(n_mel, generator=gen),
        motion_mean=0.2 * torch.randn(cfg.motion.dim, generator=gen),
        motion_std=0.1 + 0.4 * torch.rand(cfg.motion.dim, generator=gen),
    ).eval()


def metadata(cfg: ModelConfig) -> dict[str, str]:
    return {
        "format": "s2m",
        "format_version": str(FORMAT_VERSION),
        "config": json.dumps(cfg.to_json_dict(), sort_keys=False, separators=(",", ":")),
    }


def save(model: S2MModel, path: str | Path, half: bool = False) -> None:
    """Write the model file (`half`: the networks' weights in float16, see `tensors`)."""
    model.cfg.validate()
    save_file(model.tensors(half), str(path), metadata=metadata(model.cfg))


def save_tensors(tensors: dict[str, Tensor], cfg: ModelConfig, path: str | Path) -> None:
    """Write a model file from raw tensors (used by the converter); checks nothing but the
    metadata - `load` is the strict check."""
    save_file(
        {k: v.detach().to(torch.float32).contiguous() for k, v in tensors.items()},
        str(path),
        metadata=metadata(cfg),
    )


def read(path: str | Path) -> tuple[dict[str, Tensor], dict[str, str]]:
    tensors: dict[str, Tensor] = {}
    with safe_open(str(path), framework="pt") as f:
        meta = f.metadata() or {}
        for k in f.keys():
            tensors[k] = f.get_tensor(k)
    return tensors, meta


def _load_strict(module: nn.Module, tensors: dict[str, Tensor], prefix: str, path: str) -> None:
    sub = {k[len(prefix):]: v.float() for k, v in tensors.items() if k.startswith(prefix)}
    expected = module.state_dict()
    missing = sorted(set(expected) - set(sub))
    unused = sorted(set(sub) - set(expected))
    if missing or unused:
        raise ValueError(
            f"{path}: {prefix[:-1]} tensors do not match the config: "
            f"missing {[prefix + k for k in missing]}, unused {[prefix + k for k in unused]}"
        )
    for k, v in sub.items():
        if tuple(v.shape) != tuple(expected[k].shape):
            raise ValueError(
                f"{path}: tensor {prefix + k} has shape {list(v.shape)}, "
                f"expected {list(expected[k].shape)}"
            )
    module.load_state_dict(sub, strict=True)


def load(path: str | Path) -> S2MModel:
    """Strict loader: a missing, mis-shaped or unused tensor is an error."""
    path = str(path)
    tensors, meta = read(path)
    if meta.get("format") != "s2m" or meta.get("format_version") != str(FORMAT_VERSION):
        raise ValueError(f"{path}: not an s2m format v{FORMAT_VERSION} file (metadata {meta!r})")
    if "config" not in meta:
        raise ValueError(f"{path}: metadata has no config")
    cfg = ModelConfig.from_json_dict(json.loads(meta["config"]))
    enc = ECAPA_TDNN(cfg.prosody_encoder)
    den = MDM(cfg.denoiser)
    _load_strict(enc, tensors, ENCODER_PREFIX, path)
    _load_strict(den, tensors, DENOISER_PREFIX, path)
    extra = [
        k for k in tensors
        if not k.startswith((ENCODER_PREFIX, DENOISER_PREFIX)) and k not in STAT_KEYS
    ]
    if extra:
        raise ValueError(f"{path}: unused tensors {sorted(extra)}")
    stats = {}
    dims = {"gcmvn_mean": cfg.audio.fbank.num_mel_bins, "gcmvn_std": cfg.audio.fbank.num_mel_bins,
            "motion_mean": cfg.motion.dim, "motion_std": cfg.motion.dim}
    for k in STAT_KEYS:
        if k not in tensors:
            raise ValueError(f"{path}: missing tensor {k}")
        if tuple(tensors[k].shape) != (dims[k],):
            raise ValueError(f"{path}: tensor {k} has shape {list(tensors[k].shape)}, expected [{dims[k]}]")
        stats[k] = tensors[k].float()
    return S2MModel(cfg=cfg, prosody_encoder=enc, denoiser=den, **stats).eval()


def make_random_config(preset_name: str, seed: int, date: str, command: str) -> ModelConfig:
    cfg = preset(preset_name)
    cfg.provenance.seed = seed
    cfg.provenance.date = date
    cfg.provenance.command = command
    cfg.provenance.torch_version = torch.__version__.split("+")[0]
    return cfg


def weights_digest(path: str | Path) -> str:
    """sha256 of what a model file computes with: every tensor (name, dtype, shape, bytes, in
    name order) and the config less its provenance. Stamping metrics or a command into the
    provenance (`finalize`) leaves it unchanged, so `metrics.json` can name the weights that
    ship (tests/test_shipped.py checks that it does)."""
    import hashlib

    h = hashlib.sha256()
    tensors, meta = read(path)
    cfg = json.loads(meta.get("config", "{}"))
    cfg.pop("provenance", None)
    h.update(json.dumps(cfg, sort_keys=True).encode())
    for k in sorted(tensors):
        v = tensors[k].contiguous()
        h.update(f"{k}|{v.dtype}|{list(v.shape)}|".encode())
        h.update(v.view(torch.uint8).numpy().tobytes() if v.numel() else b"")
    return h.hexdigest()
