"""Training windows, the train/validation split and normalisation statistics.

- `split(clips)`: the documented split - for every speaker with two or more clips of at least
  `min_val_seconds`, the longest such clip (ties: the first by name) is held out for
  validation; speakers with one clip are train-only. Deterministic, no randomness.
- `split_csv(clips, rows)`: BEAT2's own split (`train_test_split.csv`, read by `read_split_csv`)
  instead - `train --split beat2-csv`, so numbers can be set beside published ones.
- `windows(clips, length, stride)`: every `length`-frame window starting at 0, stride, 2·stride…
  (clips shorter than `length` give none).
- `stats(clips)` / `motion_stats(motions)`: per-dimension mean and std over every frame (std
  floored at `min_std` rad so a near-constant joint does not blow up x0). The trainer passes
  the training clips' motion and, with `--mirror`, its mirrored copies
  (`train.denoiser.normalisation_stats`).
"""

from __future__ import annotations

import csv
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .clip import Clip, DataError

# BEAT2's `train_test_split.csv`: a header `id,type`, one row per take (`2_scott_0_1_1`); the
# types PantoMatrix's loaders know. `additional` takes are only trained on there with its
# `additional_data` option; here they are never used (nor are `test` takes, which are
# evaluation's).
SPLIT_TYPES = ("train", "val", "test", "additional")
SPLIT_CHOICES = ("longest", "beat2-csv")  # `train --split`; "longest" is `split` above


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


def read_split_csv(path: str | Path) -> dict[str, str]:
    """BEAT2's `train_test_split.csv` -> {take id: type}. Refused (DataError naming the file):
    no `id` / `type` column, an empty id, a type outside SPLIT_TYPES, an id listed twice with
    two types."""
    path = str(path)
    try:
        with open(path, encoding="utf-8-sig", newline="") as f:
            reader = csv.DictReader(f)
            fields = [c.strip() for c in (reader.fieldnames or [])]
            if "id" not in fields or "type" not in fields:
                raise DataError(f"{path}: expected the columns `id,type` (BEAT2's "
                                f"train_test_split.csv), got {fields}")
            reader.fieldnames = fields
            rows: dict[str, str] = {}
            for line, row in enumerate(reader, start=2):
                take, kind = (row.get("id") or "").strip(), (row.get("type") or "").strip()
                if not take and not kind:
                    continue  # a blank line
                if not take:
                    raise DataError(f"{path}:{line}: empty id")
                if kind not in SPLIT_TYPES:
                    raise DataError(f"{path}:{line}: {take}: type {kind!r} is not one of "
                                    f"{', '.join(SPLIT_TYPES)}")
                if rows.get(take, kind) != kind:
                    raise DataError(f"{path}:{line}: {take} is listed as {rows[take]} and as "
                                    f"{kind}")
                rows[take] = kind
    except OSError as exc:
        raise DataError(f"{path}: cannot read the split file ({exc})") from exc
    except (UnicodeDecodeError, csv.Error) as exc:
        raise DataError(f"{path}: not a CSV split file ({type(exc).__name__}: {exc})") from exc
    return rows


def split_csv(clips: list[Clip], rows: dict[str, str], where: str = "the split file"
              ) -> dict[str, list[Clip]]:
    """Clips by their type in `rows` ({take id: type}, `read_split_csv`), matched by clip
    name (BEAT2's take id is the file stem), each list sorted by (speaker, name). Every clip
    must be listed (a DataError names the first few that are not): a clip left out silently
    would change the data behind a number meant to sit beside published ones. Rows without a
    loaded clip are fine (a download of some speakers only)."""
    missing = sorted(f"{c.speaker}/{c.name}" for c in clips if c.name not in rows)
    if missing:
        more = f" and {len(missing) - 5} more" if len(missing) > 5 else ""
        raise DataError(f"{where}: does not list {len(missing)} loaded clip(s): "
                        f"{', '.join(missing[:5])}{more}")
    out: dict[str, list[Clip]] = {k: [] for k in SPLIT_TYPES}
    for c in sorted(clips, key=lambda c: (c.speaker, c.name)):
        out[rows[c.name]].append(c)
    return out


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
    """`motion_stats` of the clips' motion."""
    if not clips:
        raise ValueError("no training clips for the normalisation statistics")
    return motion_stats([c.motion for c in clips], min_std)


def motion_stats(motions: list[np.ndarray], min_std: float = 0.01
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Per-column mean and std (population, floored at `min_std`) over every frame of
    `motions` ([T_i, 129] each), in float64, returned as float32."""
    if not motions:
        raise ValueError("no training motion for the normalisation statistics")
    allm = np.concatenate(motions, axis=0).astype(np.float64)
    mean = allm.mean(axis=0)
    std = np.maximum(allm.std(axis=0), min_std)
    return mean.astype(np.float32), std.astype(np.float32)
