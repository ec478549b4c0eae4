"""Motion metrics (SPEC §7 and the realism statistics of the training issue).

Conventions: motion is [T, 129] axis-angle radians at 30 fps in SPEC §6 order; "body" is
columns 0:39 (13 joints), "hands" 39:129 (30 joints).
- speed: mean over frames and joints of the per-joint angular speed |x[n+1] - x[n]|_2 * fps
  (rad/s) of the motion smoothed by a centred 5-frame moving average (SMOOTH) - 50-70% of the
  real clips' raw hand speed is video-fit jitter, so raw speed would reward noise.
- range: mean over the part's values of (max - min) over the clip (rad).
- jitter: mean |x[n+2] - 2x[n+1] + x[n]| / mean |x[n+1] - x[n]| on the raw motion.
- autocorr5: mean over the part's values (those that move) of the Pearson correlation between
  x[n] and x[n+5] on the raw motion.
- MaxV: max over frames and values of |x[n+1] - x[n]|, averaged over sequences (SPEC §7).
- Var: variance across samples, averaged over frames and values, then over inputs (SPEC §7).
- FGD: Fréchet distance between Gaussian fits of autoencoder codes (SPEC §7).
"""

from __future__ import annotations

import numpy as np

FPS = 30
SMOOTH = 5
PARTS = {"body": slice(0, 39), "hands": slice(39, 129)}


def smooth(m: np.ndarray, k: int = SMOOTH) -> np.ndarray:
    if m.shape[0] < k:
        return m
    kernel = np.ones(k) / k
    pad = np.pad(m, ((k // 2, k - 1 - k // 2), (0, 0)), mode="edge")
    return np.stack([np.convolve(pad[:, j], kernel, mode="valid") for j in range(m.shape[1])], 1)


def joint_speed(m: np.ndarray) -> np.ndarray:
    """[T-1, J] per-joint angular speed (rad/s)."""
    d = np.diff(m, axis=0).reshape(m.shape[0] - 1, -1, 3)
    return np.linalg.norm(d, axis=2) * FPS


def autocorr(m: np.ndarray, lag: int = 5) -> float:
    a, b = m[:-lag], m[lag:]
    a = a - a.mean(0)
    b = b - b.mean(0)
    den = np.sqrt((a * a).sum(0) * (b * b).sum(0))
    ok = den > 1e-12
    if not ok.any():
        return float("nan")
    return float(((a * b).sum(0)[ok] / den[ok]).mean())


def part_stats(m: np.ndarray) -> dict[str, dict[str, float]]:
    """speed, range, jitter, autocorr5 for body and hands."""
    out = {}
    sm = smooth(m)
    for part, sl in PARTS.items():
        x = m[:, sl]
        d1 = np.abs(np.diff(x, axis=0)).mean()
        d2 = np.abs(np.diff(x, n=2, axis=0)).mean() if x.shape[0] > 2 else float("nan")
        out[part] = {
            "speed": float(joint_speed(sm[:, sl]).mean()),
            "range": float((x.max(0) - x.min(0)).mean()),
            "jitter": float(d2 / d1) if d1 > 0 else float("nan"),
            "autocorr5": autocorr(x),
        }
    return out


def max_v(seqs: list[np.ndarray]) -> float:
    return float(np.mean([np.abs(np.diff(s, axis=0)).max() for s in seqs]))


def sample_variance(samples: list[np.ndarray]) -> float:
    """samples: per input an array [K, T, D] of K samples; SPEC §7 Var."""
    return float(np.mean([s.var(axis=0).mean() for s in samples]))


def frechet(mu1: np.ndarray, s1: np.ndarray, mu2: np.ndarray, s2: np.ndarray) -> float:
    """||mu1 - mu2||^2 + tr(S1 + S2 - 2 (S1 S2)^(1/2)), the matrix root by eigendecomposition
    of the symmetric S1^(1/2) S2 S1^(1/2) (same trace, numerically stable)."""
    def sqrtm_psd(a):
        w, v = np.linalg.eigh((a + a.T) / 2)
        return (v * np.sqrt(np.clip(w, 0, None))) @ v.T

    r1 = sqrtm_psd(s1)
    mid = sqrtm_psd(r1 @ s2 @ r1)
    return float(((mu1 - mu2) ** 2).sum() + np.trace(s1) + np.trace(s2) - 2 * np.trace(mid))


def fgd(real_codes: np.ndarray, gen_codes: np.ndarray) -> float:
    def fit(c):
        return c.mean(0), np.cov(c, rowvar=False) + 1e-6 * np.eye(c.shape[1])

    return frechet(*fit(real_codes), *fit(gen_codes))


# --- audio-motion synchrony -------------------------------------------------------------

def audio_energy_30fps(a16: np.ndarray, frames: int) -> np.ndarray:
    """RMS energy (dB) of 16 kHz audio in windows centred on the motion frames."""
    hop = 16000 // FPS
    out = np.empty(frames, dtype=np.float64)
    for n in range(frames):
        seg = a16[max(0, n * hop - hop): n * hop + 2 * hop]
        out[n] = 10 * np.log10(np.mean(seg.astype(np.float64) ** 2) + 1e-10) if len(seg) else -100
    return out


def audio_onsets(a16: np.ndarray, frames: int) -> np.ndarray:
    """Frames with a speech onset: local maxima of the positive energy flux (dB per frame) of
    at least 2 dB, in frames within 40 dB of the loudest, at least 5 frames apart."""
    e = audio_energy_30fps(a16, frames)
    flux = np.maximum(np.diff(e, prepend=e[0]), 0)
    loud = e > e.max() - 40
    out: list[int] = []
    for n in range(1, frames - 1):
        if flux[n] >= 2.0 and loud[n] and flux[n] >= flux[n - 1] and flux[n] >= flux[n + 1]:
            if not out or n - out[-1] >= 5:
                out.append(n)
    return np.array(out, dtype=np.int64)


def motion_beats(m: np.ndarray) -> np.ndarray:
    """Local minima of the smoothed whole-body speed (the gesture's stroke ends)."""
    s = joint_speed(smooth(m)).mean(1)
    return np.array([n for n in range(1, len(s) - 1) if s[n] < s[n - 1] and s[n] <= s[n + 1]],
                    dtype=np.int64)


def beat_align(a16: np.ndarray, m: np.ndarray, sigma_frames: float = 3.0) -> float:
    """Mean over audio onsets of exp(-d^2 / (2 sigma^2)), d = frames to the nearest motion
    beat (sigma 0.1 s). NaN without onsets."""
    on = audio_onsets(a16, m.shape[0])
    mb = motion_beats(m)
    if len(on) == 0 or len(mb) == 0:
        return float("nan")
    d = np.abs(on[:, None] - mb[None, :]).min(1)
    return float(np.exp(-(d ** 2) / (2 * sigma_frames ** 2)).mean())


def energy_speed_corr(a16: np.ndarray, m: np.ndarray) -> float:
    s = joint_speed(smooth(m)).mean(1)
    e = audio_energy_30fps(a16, m.shape[0])[1:]
    if s.std() == 0 or e.std() == 0:
        return float("nan")
    return float(np.corrcoef(e, s)[0, 1])
