"""Frame-level prosody measurements on 16 kHz audio, aligned with the fbank frames (frame f
covers samples [160 f, 160 f + 400)): log-energy (dB), F0 (Hz, 0 when unvoiced) by normalised
autocorrelation in 70-400 Hz, and summary statistics of a span of frames."""

from __future__ import annotations

import numpy as np

HOP, WIN = 160, 400
F0_MIN, F0_MAX = 70.0, 400.0
VOICING = 0.45  # normalised autocorrelation peak needed to call a frame voiced
SILENCE_DB = -45.0  # frames quieter than this (re full scale) count as pauses
OCTAVE_RATIO = 0.9  # a shorter lag wins if its autocorrelation peak is this close to the best

SUMMARY_NAMES = ["log_f0_mean", "log_f0_std", "voiced_frac", "energy_db_mean", "energy_db_std",
                 "pause_frac"]


def frames(x: np.ndarray) -> np.ndarray:
    n = 0 if len(x) < WIN else 1 + (len(x) - WIN) // HOP
    if n == 0:
        return np.zeros((0, WIN), dtype=np.float32)
    idx = np.arange(WIN)[None, :] + HOP * np.arange(n)[:, None]
    return x[idx]


def energy_db(x: np.ndarray) -> np.ndarray:
    f = frames(np.asarray(x, dtype=np.float32))
    rms = np.sqrt(np.mean(f.astype(np.float64) ** 2, axis=1) + 1e-12)
    return (20 * np.log10(rms)).astype(np.float32)


def f0(x: np.ndarray, sr: int = 16000) -> np.ndarray:
    f = frames(np.asarray(x, dtype=np.float32)).astype(np.float64)
    if len(f) == 0:
        return np.zeros(0, dtype=np.float32)
    f = f - f.mean(axis=1, keepdims=True)
    spec = np.fft.rfft(f, n=1024, axis=1)
    ac = np.fft.irfft(np.abs(spec) ** 2, axis=1)[:, :WIN]
    lo, hi = int(sr / F0_MAX), int(sr / F0_MIN)
    # Normalise by the energy of the overlapping parts (unbiased), then pick the lag.
    norm = ac[:, :1] + 1e-9
    seg = ac[:, lo:hi + 1] / norm * (WIN / (WIN - np.arange(lo, hi + 1)))
    # Octave errors: unbiased, every multiple of the period peaks about as high as the period
    # itself (a 200 Hz sine scores the same at lags 80 and 160), so a plain argmax halves F0
    # at random. Take the shortest lag whose local peak reaches OCTAVE_RATIO of the best.
    best = seg.max(axis=1, keepdims=True)
    local = np.ones_like(seg, dtype=bool)
    local[:, 1:] &= seg[:, 1:] >= seg[:, :-1]
    local[:, :-1] &= seg[:, :-1] >= seg[:, 1:]
    cand = local & (seg >= OCTAVE_RATIO * best)
    first = np.where(cand.any(axis=1), cand.argmax(axis=1), seg.argmax(axis=1))
    lag = first + lo
    peak = seg[np.arange(len(seg)), first]
    out = np.where(peak > VOICING, sr / lag, 0.0)
    out[energy_db(x) < SILENCE_DB] = 0.0
    return out.astype(np.float32)


def summary(e_db: np.ndarray, f0_hz: np.ndarray) -> np.ndarray:
    """Six statistics of a span (SUMMARY_NAMES)."""
    voiced = f0_hz > 0
    lf = np.log(f0_hz[voiced]) if voiced.any() else np.array([np.log(120.0)])
    speech = e_db > SILENCE_DB
    es = e_db[speech] if speech.any() else e_db
    return np.array([
        lf.mean(), lf.std() if len(lf) > 1 else 0.0, voiced.mean() if len(voiced) else 0.0,
        es.mean() if len(es) else SILENCE_DB, es.std() if len(es) > 1 else 0.0,
        1.0 - speech.mean() if len(speech) else 1.0,
    ], dtype=np.float32)
