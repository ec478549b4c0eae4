"""Portable, counter-based Gaussian noise: SplitMix64 + Box-Muller (weights-export/README.md).

Element g of a stream with seed `seed` is `normal(seed, g)`; a sample's noise array
`[K+1, N, motion_dim]` is the stream's first (K+1)*N*motion_dim elements in row-major order.
All uint64 arithmetic wraps mod 2^64 (numpy uint64 arrays wrap silently; only Python ints are
masked explicitly).
"""

from __future__ import annotations

import numpy as np

MASK64 = (1 << 64) - 1
GAMMA = 0x9E3779B97F4A7C15
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)


def _mix(z: np.ndarray) -> np.ndarray:
    z = (z ^ (z >> np.uint64(30))) * _M1
    z = (z ^ (z >> np.uint64(27))) * _M2
    return z ^ (z >> np.uint64(31))


def words(seed: int, k: np.ndarray) -> np.ndarray:
    """word(seed, k) = mix(seed + (k + 1) * GAMMA), vectorised over k (uint64)."""
    k = np.asarray(k, dtype=np.uint64)
    s = np.uint64(seed & MASK64)
    with np.errstate(over="ignore"):
        z = s + (k + np.uint64(1)) * np.uint64(GAMMA)
        return _mix(z)


def uniform(w: np.ndarray) -> np.ndarray:
    """((w >> 11) + 0.5) * 2^-53 in float64, strictly inside (0, 1)."""
    return ((w >> np.uint64(11)).astype(np.float64) + 0.5) * (2.0**-53)


def normals(seed: int, count: int, start: int = 0) -> np.ndarray:
    """Elements start .. start+count-1 of the stream, float32."""
    if count < 0 or start < 0:
        raise ValueError("count and start must be non-negative")
    g = np.arange(start, start + count, dtype=np.uint64)
    pair = g >> np.uint64(1)
    u1 = uniform(words(seed, pair * np.uint64(2)))
    u2 = uniform(words(seed, pair * np.uint64(2) + np.uint64(1)))
    r = np.sqrt(-2.0 * np.log(u1))
    theta = 2.0 * np.pi * u2
    even = (g & np.uint64(1)) == 0
    out = np.where(even, r * np.cos(theta), r * np.sin(theta))
    return out.astype(np.float32)


def sample_noise(seed: int, steps: int, frames: int, dim: int = 129) -> np.ndarray:
    """The injected-noise array [steps+1, frames, dim] of one sample: x_T then one z per step."""
    return normals(seed, (steps + 1) * frames * dim).reshape(steps + 1, frames, dim)


def batch_noise(seed: int, batch: int, steps: int, frames: int, dim: int = 129) -> np.ndarray:
    """Sample b uses stream seed `seed + b` (wrapping). Returns [batch, steps+1, frames, dim]."""
    return np.stack(
        [sample_noise((seed + b) & MASK64, steps, frames, dim) for b in range(batch)]
    )
