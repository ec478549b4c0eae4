"""Frame-level speech features (`DenoiserConfig.frame_features`, ours): what the denoiser is told
about the speech at each motion frame, so that motion can follow the speech's timing while the
prosody vector carries its style. The Rust side (`s2m_core::frame_features`) computes the same
numbers; this module is its specification.

A window of N motion frames reads the 16 kHz samples of those frames, `[b(0), b(N))` with
`b(n) = n * 16000 // 30` (`Clip.audio_span`), and nothing else.

- energy (2 values): level(n) = 10 log10(mean(x^2) + 1e-10) dB over the samples of frames
  n-1, n, n+1 (`[b(max(n-1, 0)), min(b(n+2), S))`, float64); rel(n) = max(level(n) - max_m
  level(m), -60) (the window's loudest frame is 0 dB, so the microphone's gain does not matter);
  values rel(n)/30 + 1 and (rel(min(n+1, N-1)) - rel(max(n-1, 0)))/20.
- mfa (channels[-1] values): the prosody encoder's frame-level output (its `mfa` layer, before
  attentive statistics pooling) on the window's fbank (100 frames a second), averaged over the
  fbank frames f in [10n // 3, 10(n+1) // 3) of motion frame n (clamped to the F frames there
  are; a motion frame past the last fbank frame takes the last), in float64.

"mfa+energy" is the mfa values followed by the two energy values. "mfa-norm+energy" standardises
each pooled mfa channel over the window's N frames first: (x - mean) / sqrt(var + 1e-4), the
population variance, in float64 (`standardise`).
"""

from __future__ import annotations

import numpy as np
import torch

from . import audio as audio_io

SAMPLE_RATE, FPS = 16000, 30
FLOOR_DB = -60.0


def sample_bound(n: int) -> int:
    return n * SAMPLE_RATE // FPS


def energy(a16: np.ndarray, frames: int) -> np.ndarray:
    """[frames, 2] float32: relative level and its change (module docstring)."""
    x = np.asarray(a16, dtype=np.float64)
    s = len(x)
    level = np.empty(frames, dtype=np.float64)
    for n in range(frames):
        lo, hi = sample_bound(max(n - 1, 0)), min(sample_bound(n + 2), s)
        seg = x[lo:hi] if hi > lo else x[:0]
        ms = float(np.mean(seg * seg)) if len(seg) else 0.0
        level[n] = 10.0 * np.log10(ms + 1e-10)
    rel = np.maximum(level - level.max(), FLOOR_DB)
    nxt = rel[np.minimum(np.arange(frames) + 1, frames - 1)]
    prv = rel[np.maximum(np.arange(frames) - 1, 0)]
    return np.stack([rel / 30.0 + 1.0, (nxt - prv) / 20.0], axis=1).astype(np.float32)


def pool_fbank_frames(h: np.ndarray, frames: int) -> np.ndarray:
    """[C, F] frame-level encoder output -> [frames, C] float32 (module docstring)."""
    c, f = h.shape
    out = np.empty((frames, c), dtype=np.float32)
    hd = h.astype(np.float64)
    for n in range(frames):
        f0, f1 = (10 * n) // 3, (10 * (n + 1)) // 3
        f1 = min(f1, f)
        f0 = min(f0, f - 1)
        f1 = max(f1, f0 + 1)
        out[n] = hd[:, f0:f1].mean(axis=1)
    return out


@torch.no_grad()
def encode(encoder, g_mean: torch.Tensor, g_std: torch.Tensor, a16: np.ndarray
           ) -> tuple[torch.Tensor, np.ndarray]:
    """One prosody-encoder pass: (prosody vector [E], mfa output [C, F])."""
    fb = audio_io.fbank(torch.from_numpy(np.ascontiguousarray(a16, dtype=np.float32)))
    cap: dict = {}
    e = encoder(((fb - g_mean) / g_std).unsqueeze(0), capture=cap)[0]
    return e, cap["mfa"][0].numpy()


NORM_EPS = 1e-4


def standardise(p: np.ndarray) -> np.ndarray:
    """[N, C] -> each column minus its mean over the N frames, over sqrt(its population
    variance + NORM_EPS) (float64 inside, float32 out)."""
    x = p.astype(np.float64)
    mu = x.mean(axis=0, keepdims=True)
    var = ((x - mu) ** 2).mean(axis=0, keepdims=True)
    return ((x - mu) / np.sqrt(var + NORM_EPS)).astype(np.float32)


def features(kind: str, a16: np.ndarray, frames: int, mfa: np.ndarray | None = None) -> np.ndarray:
    """[frames, frame_dim] float32 of a window's audio `a16` (exactly its frames' samples);
    `mfa` is the encoder's [C, F] output on that audio (needed for "mfa+energy")."""
    en = energy(a16, frames)
    if kind == "energy":
        return en
    if kind in ("mfa+energy", "mfa-norm+energy"):
        if mfa is None:
            raise ValueError(f"frame_features {kind!r} needs the encoder's mfa output")
        pooled = pool_fbank_frames(mfa, frames)
        if kind == "mfa-norm+energy":
            pooled = standardise(pooled)
        return np.concatenate([pooled, en], axis=1)
    raise ValueError(f"unknown frame_features {kind!r}")


def of_audio(model, a16: np.ndarray, frames: int) -> tuple[torch.Tensor, np.ndarray | None]:
    """The prosody vector and (for a model with frame features) the [frames, frame_dim]
    features of a window, from exactly its frames' samples; features None when the model has
    none."""
    span = np.asarray(a16[: sample_bound(frames)], dtype=np.float32)
    e, mfa = encode(model.prosody_encoder, model.gcmvn_mean, model.gcmvn_std, span)
    kind = model.cfg.denoiser.frame_features
    return e, (features(kind, span, frames, mfa) if kind else None)
