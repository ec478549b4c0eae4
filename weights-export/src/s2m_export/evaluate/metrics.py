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
    return _align(audio_onsets(a16, m.shape[0]), motion_beats(m), sigma_frames)


def _align(speech: np.ndarray, motion: np.ndarray, sigma_frames: float) -> float:
    """Mean over the speech beats of exp(-d²/(2σ²)), d the frames to the nearest motion beat;
    NaN when either list is empty."""
    if len(speech) == 0 or len(motion) == 0:
        return float("nan")
    d = np.abs(speech[:, None] - motion[None, :]).min(1)
    return float(np.exp(-(d ** 2) / (2 * sigma_frames ** 2)).mean())


def energy_speed_corr(a16: np.ndarray, m: np.ndarray) -> float:
    s = joint_speed(smooth(m)).mean(1)
    e = audio_energy_30fps(a16, m.shape[0])[1:]
    if s.std() == 0 or e.std() == 0:
        return float("nan")
    return float(np.corrcoef(e, s)[0, 1])


# --- timing, snaps and prominent beats (the frame-conditioning issue) ----------------------

def _moving_mean(v: np.ndarray, k: int = SMOOTH) -> np.ndarray:
    return np.convolve(v, np.ones(k) / k, mode="valid") if len(v) >= k else v


def frame_rms(a16: np.ndarray, frames: int) -> np.ndarray:
    """RMS of each motion frame's own samples [n·16000//30, (n+1)·16000//30) (float64)."""
    x = np.asarray(a16, dtype=np.float64)
    out = np.zeros(frames)
    for n in range(frames):
        seg = x[n * 16000 // FPS:(n + 1) * 16000 // FPS]
        out[n] = np.sqrt(np.mean(seg * seg)) if len(seg) else 0.0
    return out


def motion_speed(m: np.ndarray) -> np.ndarray:
    """[T] norm over the 129 values of x[n] - x[n-1] (speed[0] = speed[1])."""
    d = np.linalg.norm(np.diff(m.astype(np.float64), axis=0), axis=1)
    return np.concatenate([d[:1], d]) if len(d) else np.zeros(len(m))


def timing_r(a16: np.ndarray, m: np.ndarray) -> float:
    """Pearson r between the speech's energy (RMS at 30 fps, 5-frame mean) and the motion's
    speed (5-frame mean), frame by frame."""
    e = _moving_mean(frame_rms(a16, m.shape[0]))
    s = _moving_mean(motion_speed(m))
    if e.std() == 0 or s.std() == 0:
        return float("nan")
    return float(np.corrcoef(e, s)[0, 1])


def chunk_derangement(n_chunks: int, rng: np.random.Generator) -> np.ndarray:
    """A permutation of n_chunks (≥ 2) that leaves no chunk in place."""
    if n_chunks < 2:
        raise ValueError("shuffling needs at least two chunks")
    while True:
        p = rng.permutation(n_chunks)
        if not (p == np.arange(n_chunks)).any():
            return p


def shuffle_chunks(a16: np.ndarray, rng: np.random.Generator, chunk: int = 16000) -> np.ndarray:
    """The audio with its 1 s chunks in a random order, none left in place (a last partial
    chunk is shuffled with the others); the same length."""
    bounds = list(range(0, len(a16), chunk)) + [len(a16)]
    parts = [a16[bounds[i]:bounds[i + 1]] for i in range(len(bounds) - 1)]
    p = chunk_derangement(len(parts), rng)
    return np.concatenate([parts[i] for i in p]).astype(np.float32)


def snap_ratio(m: np.ndarray, half: int = 15) -> float:
    """The worst one-frame jump (norm over the 129 values of x[n+1] - x[n]) divided by the
    median jump over its ±`half`-frame neighbourhood (itself included)."""
    d = np.linalg.norm(np.diff(m.astype(np.float64), axis=0), axis=1)
    if len(d) == 0:
        return float("nan")
    worst = 0.0
    for n in range(len(d)):
        med = np.median(d[max(0, n - half):n + half + 1])
        if med > 0:
            worst = max(worst, d[n] / med)
        elif d[n] > 0:
            return float("inf")
    return float(worst)


def snap_ratio_at(m: np.ndarray, jumps, half: int = 15) -> float:
    """`snap_ratio` over the jumps d[n] = |x[n+1] - x[n]| at the indices `jumps` only (e.g. a
    windowed run's seams, `windowed.Seam.jumps`), each over the median jump of its ±`half`
    neighbourhood of ALL jumps; nan when no index is inside the motion."""
    d = np.linalg.norm(np.diff(m.astype(np.float64), axis=0), axis=1)
    worst = float("nan")
    for n in jumps:
        if not 0 <= n < len(d):
            continue
        med = np.median(d[max(0, n - half):n + half + 1])
        r = d[n] / med if med > 0 else (float("inf") if d[n] > 0 else 0.0)
        worst = r if np.isnan(worst) else max(worst, r)
    return float(worst)


# Prominent beats: speech beats are peaks of the 5-frame-mean speech level (dB) that stand at
# least SPEECH_BEAT_DB above their surroundings (stressed syllables); motion beats are peaks of
# the smoothed whole-body speed that stand at least MOTION_BEAT_PROMINENCE × the clip's median
# speed above theirs (gesture strokes). Chosen on the real clips against chunk-shuffled speech
# (weights-export/RESULTS.md, "Beat alignment"): every local minimum of the speed (`beat_align`)
# scores real motion about as high as shuffled audio; these do not.
SPEECH_BEAT_DB = 3.0
MOTION_BEAT_PROMINENCE = 1.0


def prominent_minima(s: np.ndarray, prominence: float) -> np.ndarray:
    """Indices of local minima of s whose prominence (the lower of the highest points on each
    side before s drops below the minimum again, less the minimum) is at least `prominence`."""
    out = []
    for n in range(1, len(s) - 1):
        if not (s[n] < s[n - 1] and s[n] <= s[n + 1]):
            continue
        left = n
        hl = s[n]
        while left > 0 and s[left - 1] >= s[n]:
            left -= 1
            hl = max(hl, s[left])
        right = n
        hr = s[n]
        while right < len(s) - 1 and s[right + 1] >= s[n]:
            right += 1
            hr = max(hr, s[right])
        if min(hl, hr) - s[n] >= prominence:
            out.append(n)
    return np.array(out, dtype=np.int64)


def prominent_beats(m: np.ndarray) -> np.ndarray:
    """Motion beats: prominent peaks of the smoothed whole-body speed (see above)."""
    s = joint_speed(smooth(m)).mean(1)
    return prominent_minima(-s, MOTION_BEAT_PROMINENCE * float(np.median(s))) + 1


def speech_beats(a16: np.ndarray, frames: int) -> np.ndarray:
    """Speech beats: prominent peaks of the 5-frame-mean level (dB) of each motion frame's
    samples (see above), as motion-frame indices."""
    level = 10 * np.log10(frame_rms(a16, frames) ** 2 + 1e-10)
    return prominent_minima(-_moving_mean(level), SPEECH_BEAT_DB) + SMOOTH // 2


def beat_align_prominent(a16: np.ndarray, m: np.ndarray, sigma_frames: float = 3.0) -> float:
    """For each speech beat exp(-d²/(2σ²)), d the frames to the nearest motion beat (σ 0.1 s),
    averaged; both beats prominent (see above). NaN without beats."""
    return _align(speech_beats(a16, m.shape[0]), prominent_beats(m), sigma_frames)
