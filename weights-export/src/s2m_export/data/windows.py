"""Training windows, the train/validation split and normalisation statistics.

- `split(clips)`: the documented split - for every speaker with two or more clips of at least
  `min_val_seconds`, the longest such clip (ties: the first by name) is held out for
  validation; speakers with one clip are train-only. Deterministic, no randomness.
- `windows(clips, length, stride)`: every `length`-frame window starting at 0, stride, 2·stride…
  (clips shorter than `length` give none).
- `stats(clips)`: per-dimension mean and std over every frame of the training clips (std
  floored at `min_std` rad so a near-constant joint does not blow up x0).
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass

import numpy as np

from .clip import Clip


def split(clips: list[Clip], min_val_seconds: float = 5.0) -> tuple[list[Clip], list[Clip]]:
    by_speaker: dict[str, list[Clip]] = defaultdict(list)
    for c in clips:
        by_speaker[c.speaker].append(c)
    train: list[Clip] = []
    val: list[Clip] = []
    for spk in sorted(by_speaker):
        group = sorted(by_speaker[spk], key=lambda c: c.name)
        long = [c for c in group if c.seconds >= min_val_seconds]
        held = max(long, key=lambda c: c.frames) if len(group) >= 2 and long else None
        for c in group:
            (val if c is held else train).append(c)
    return train, val


@dataclass
class Window:
    clip: int  # index into the clip list
    start: int  # first motion frame
    length: int


def windows(clips: list[Clip], length: int, stride: int) -> list[Window]:
    if length < 1 or stride < 1:
        raise ValueError(f"window length {length} and stride {stride} must be >= 1")
    out = []
    for i, c in enumerate(clips):
        for s in range(0, c.frames - length + 1, stride):
            out.append(Window(i, s, length))
    return out


def stats(clips: list[Clip], min_std: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
    if not clips:
        raise ValueError("no training clips for the normalisation statistics")
    allm = np.concatenate([c.motion for c in clips], axis=0).astype(np.float64)
    mean = allm.mean(axis=0)
    std = np.maximum(allm.std(axis=0), min_std)
    return mean.astype(np.float32), std.astype(np.float32)
