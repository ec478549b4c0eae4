"""Configuration dataclasses and presets (`tiny`, `demo`, `paper`).

Every number the Rust side needs travels in the model file's `config` JSON
(see weights-export/README.md); `ModelConfig.to_json_dict()` writes it and
`ModelConfig.from_json_dict()` reads it back.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

FORMAT_VERSION = 1

# SPEC §6: the 43 joints (SMPL-X indices) in motion order: body, left hand, right hand.
BODY_JOINTS = [3, 6, 9, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21]
LEFT_HAND_JOINTS = list(range(25, 40))
RIGHT_HAND_JOINTS = list(range(40, 55))
SMPLX_JOINTS = BODY_JOINTS + LEFT_HAND_JOINTS + RIGHT_HAND_JOINTS

_BODY_NAMES = [
    "spine1", "spine2", "spine3", "neck", "left_collar", "right_collar", "head",
    "left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist",
]
_FINGERS = ["index", "middle", "pinky", "ring", "thumb"]


def _hand_names(side: str) -> list[str]:
    return [f"{side}_{finger}{i}" for finger in _FINGERS for i in (1, 2, 3)]


JOINT_NAMES = _BODY_NAMES + _hand_names("left") + _hand_names("right")

# SMPL-X kinematic tree, 55 joints (SPEC §6).
SMPLX_PARENTS = [
    -1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 15, 15,
    15, 20, 25, 26, 20, 28, 29, 20, 31, 32, 20, 34, 35, 20, 37, 38, 21, 40, 41, 21, 43, 44,
    21, 46, 47, 21, 49, 50, 21, 52, 53,
]

assert len(SMPLX_JOINTS) == 43 and len(JOINT_NAMES) == 43 and len(SMPLX_PARENTS) == 55


@dataclass
class FbankConfig:
    """Kaldi fbank options (kaldi-native-fbank / torchaudio names), SPEC §1."""

    num_mel_bins: int = 80
    frame_length: int = 400  # samples (25 ms at 16 kHz)
    frame_shift: int = 160  # samples (10 ms)
    n_fft: int = 512  # round_to_power_of_two
    preemphasis: float = 0.97
    window: str = "povey"
    low_freq: float = 20.0
    high_freq: float = 8000.0
    energy_floor: float = 1.1920928955078125e-07  # FLT_EPSILON, the log floor
    dither: float = 0.0
    snip_edges: bool = True
    remove_dc_offset: bool = True
    use_energy: bool = False
    use_log_fbank: bool = True


@dataclass
class AudioConfig:
    sample_rate: int = 16000
    waveform_scale: float = 32768.0
    fbank: FbankConfig = field(default_factory=FbankConfig)


@dataclass
class EcapaConfig:
    """SeamlessExpressive ECAPA_TDNN hyper-parameters (their argument names)."""

    input_dim: int = 80
    channels: list[int] = field(default_factory=lambda: [512, 512, 512, 512, 1536])
    kernel_sizes: list[int] = field(default_factory=lambda: [5, 3, 3, 3, 1])
    dilations: list[int] = field(default_factory=lambda: [1, 2, 3, 4, 1])
    res2net_scale: int = 8
    se_channels: int = 128
    attention_channels: int = 128
    global_context: bool = True
    embed_dim: int = 512
    eps: float = 1e-12


@dataclass
class DenoiserConfig:
    """MDM hyper-parameters (`latent_dim`, `num_heads`, `num_layers`, `ff_size`)."""

    motion_dim: int = 129  # njoints * nfeats in MDM
    latent_dim: int = 512
    num_heads: int = 4
    num_layers: int = 8
    ff_size: int = 1024
    dropout: float = 0.1
    activation: str = "gelu"
    prosody_dim: int = 512
    max_len: int = 5000
    layer_norm_eps: float = 1e-5
    # Banded self-attention (ours, not MDM's): > 0 lets each motion frame attend only to the
    # frames within ±attn_window of it and to the condition token, which attends to every
    # frame. 0: full attention, as MDM (and omitted from the config JSON, so files without it
    # keep their bytes).
    attn_window: int = 0
    # Frame-level speech conditioning (ours, not MDM's): the speech features of each motion
    # frame (`frame_features`, computed as in `frame_features.py`), `frame_dim` values a frame,
    # go through `embed_frames` (Linear(frame_dim, d)) and are added to that frame's token.
    # "" / 0: off, as MDM (both omitted from the config JSON, so files without it keep their
    # bytes).
    frame_features: str = ""
    frame_dim: int = 0


# The frame-feature sets (`DenoiserConfig.frame_features`): "energy" is the speech level of
# each motion frame relative to the window's loudest, and its change; "mfa+energy" is the
# prosody encoder's frame-level output (its `mfa` layer, channels[-1] values, averaged over the
# fbank frames of each motion frame) followed by the two energy values.
FRAME_FEATURE_SETS = ("energy", "mfa+energy")
ENERGY_FEATURES = 2


def frame_feature_dim(kind: str, mfa_channels: int) -> int:
    if kind == "":
        return 0
    if kind == "energy":
        return ENERGY_FEATURES
    if kind in ("mfa+energy", "mfa-norm+energy"):
        return mfa_channels + ENERGY_FEATURES
    raise ValueError(f"unknown frame_features {kind!r} (expected one of {FRAME_FEATURE_SETS})")


@dataclass
class DiffusionConfig:
    steps: int = 1000
    noise_schedule: str = "cosine"
    cosine_s: float = 0.008
    max_beta: float = 0.999
    predict: str = "x0"
    variance: str = "fixed_small"
    guidance_scale: float = 2.5
    cond_drop_prob: float = 0.1


@dataclass
class MotionConfig:
    fps: int = 30
    dim: int = 129
    representation: str = "axis_angle_radians"
    smplx_joints: list[int] = field(default_factory=lambda: list(SMPLX_JOINTS))
    joint_names: list[str] = field(default_factory=lambda: list(JOINT_NAMES))
    smplx_parents: list[int] = field(default_factory=lambda: list(SMPLX_PARENTS))
    flat_hand_mean: bool = False
    max_frames: int = 300


@dataclass
class Provenance:
    data: str = "random initialisation (no training data)"
    licence: str = "MIT OR Apache-2.0"
    date: str = "1970-01-01"
    command: str = ""
    seed: int | None = None
    torch_version: str = ""
    metrics: str = ""
    commit: str = ""


@dataclass
class ModelConfig:
    preset: str = "paper"
    audio: AudioConfig = field(default_factory=AudioConfig)
    prosody_encoder: EcapaConfig = field(default_factory=EcapaConfig)
    denoiser: DenoiserConfig = field(default_factory=DenoiserConfig)
    diffusion: DiffusionConfig = field(default_factory=DiffusionConfig)
    motion: MotionConfig = field(default_factory=MotionConfig)
    provenance: Provenance = field(default_factory=Provenance)

    def validate(self) -> None:
        e, d = self.prosody_encoder, self.denoiser
        if e.embed_dim != d.prosody_dim:
            raise ValueError(
                f"prosody_encoder.embed_dim {e.embed_dim} != denoiser.prosody_dim {d.prosody_dim}"
            )
        if not 0 <= d.attn_window <= d.max_len:
            raise ValueError(f"denoiser.attn_window {d.attn_window} must be in 0..max_len "
                             f"({d.max_len}; 0 means full attention)")
        want = frame_feature_dim(d.frame_features, e.channels[-1])
        if d.frame_dim != want:
            raise ValueError(f"denoiser.frame_dim {d.frame_dim} != {want}, the size of "
                             f"frame_features {d.frame_features!r}")
        if d.latent_dim % d.num_heads != 0:
            raise ValueError(f"latent_dim {d.latent_dim} not divisible by num_heads {d.num_heads}")
        if d.motion_dim != self.motion.dim:
            raise ValueError(f"denoiser.motion_dim {d.motion_dim} != motion.dim {self.motion.dim}")
        n = len(e.channels)
        if n < 3 or len(e.kernel_sizes) != n or len(e.dilations) != n:
            raise ValueError("prosody_encoder channels/kernel_sizes/dilations lengths differ")
        if any(c % e.res2net_scale for c in e.channels[1:-1]):
            raise ValueError("SE-Res2Net channels must be divisible by res2net_scale")

    def to_json_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"format_version": FORMAT_VERSION}
        out.update(dataclasses.asdict(self))
        # `metrics` and `commit` (trained models only) are omitted when empty, so random and
        # converted files keep their earlier bytes (the fixtures compare byte for byte).
        for k in ("metrics", "commit"):
            if not out["provenance"][k]:
                del out["provenance"][k]
        for k in ("attn_window", "frame_features", "frame_dim"):
            if not out["denoiser"][k]:
                del out["denoiser"][k]
        return out

    @staticmethod
    def from_json_dict(obj: dict[str, Any]) -> "ModelConfig":
        if obj.get("format_version") != FORMAT_VERSION:
            raise ValueError(f"unsupported config format_version {obj.get('format_version')!r}")
        audio = dict(obj["audio"])
        audio["fbank"] = FbankConfig(**audio["fbank"])
        cfg = ModelConfig(
            preset=obj["preset"],
            audio=AudioConfig(**audio),
            prosody_encoder=EcapaConfig(**obj["prosody_encoder"]),
            denoiser=DenoiserConfig(**obj["denoiser"]),
            diffusion=DiffusionConfig(**obj["diffusion"]),
            motion=MotionConfig(**obj["motion"]),
            provenance=Provenance(**obj["provenance"]),
        )
        cfg.validate()
        return cfg


def preset(name: str) -> ModelConfig:
    """`tiny` (fixtures), `demo` (small but usable), `paper` (SPEC §2/§3 sizes)."""
    if name == "tiny":
        cfg = ModelConfig(
            preset="tiny",
            prosody_encoder=EcapaConfig(
                channels=[16, 16, 16, 16, 48], se_channels=8, attention_channels=8, embed_dim=16
            ),
            denoiser=DenoiserConfig(
                latent_dim=32, num_heads=2, num_layers=2, ff_size=64, prosody_dim=16
            ),
            motion=MotionConfig(max_frames=64),
        )
    elif name == "demo":
        cfg = ModelConfig(
            preset="demo",
            prosody_encoder=EcapaConfig(
                channels=[128, 128, 128, 128, 384], se_channels=32, attention_channels=32,
                embed_dim=128,
            ),
            denoiser=DenoiserConfig(
                latent_dim=128, num_heads=4, num_layers=4, ff_size=256, prosody_dim=128
            ),
            motion=MotionConfig(max_frames=300),
        )
    elif name == "paper":
        cfg = ModelConfig(preset="paper")
    else:
        raise ValueError(f"unknown preset {name!r} (expected tiny, demo or paper)")
    cfg.validate()
    return cfg


PRESETS = ("tiny", "demo", "paper")
