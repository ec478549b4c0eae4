"""TalkSHOW loader: `.pkl` SMPL-X fits + `.wav` speech -> `Clip`.

Two layouts are found by `find_clips(root)`:
- the shared clip folder: `<root>/<speaker>/<clip>/<clip>.{pkl,wav}`;
- the full dataset: `<root>/<speaker>/<video>/<clip>/` holding one `.pkl` and the `.wav`
  beside it (TalkSHOW's `<speaker>/<video>/<clip>/<name>.pkl` + `.wav`).

Motion (SPEC §6): body joints 3, 6, 9, 12-21 from `body_pose_axis` [T, 63] (joint j >= 1 in
columns 3(j-1)..3(j-1)+2); hands `hand45 = pca12 @ components[:12]` per side with TalkSHOW's
`hand_component.json` basis, as TalkSHOW's own loader does (SMPL-X `flat_hand_mean=False`
convention, the same as BEAT2's).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from . import safe_pickle
from .clip import Clip, DataError, check_motion, load_audio_16k

BODY_JOINTS = [3, 6, 9, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21]
BODY_COLUMNS = np.array([3 * (j - 1) + c for j in BODY_JOINTS for c in range(3)])


def load_hand_components(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """TalkSHOW's hand PCA basis: (left, right), each [45, 45] (rows are components)."""
    path = str(path)
    try:
        with open(path, encoding="utf-8") as f:
            d = json.load(f)
        left = np.asarray(d["left"], dtype=np.float32)
        right = np.asarray(d["right"], dtype=np.float32)
    except (OSError, json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
        raise DataError(f"{path}: not a hand PCA basis ({type(exc).__name__}: {exc})") from exc
    for side, m in (("left", left), ("right", right)):
        if m.shape != (45, 45) or not np.isfinite(m).all():
            raise DataError(f"{path}: `{side}` must be a finite 45x45 matrix, got {list(m.shape)}")
    return left, right


def _array(d: dict, key: str, path: str) -> np.ndarray:
    if key not in d:
        raise DataError(f"{path}: missing `{key}` (keys: {sorted(map(str, d))[:12]}...)")
    v = d[key]
    if hasattr(v, "detach"):  # torch tensor
        v = v.detach().cpu().numpy()
    try:
        return np.asarray(v, dtype=np.float32)
    except (TypeError, ValueError) as exc:
        raise DataError(f"{path}: `{key}` is not numeric ({exc})") from exc


def read_pkl(path: str | Path) -> dict:
    """Unpickle a TalkSHOW `.pkl` with the restricted unpickler (CPU-only safe)."""
    path = str(path)
    try:
        with open(path, "rb") as f:
            d = safe_pickle.load(f)
    except OSError as exc:
        raise DataError(f"{path}: cannot read ({exc})") from exc
    except Exception as exc:  # noqa: BLE001 - a damaged pickle fails in many ways
        # (seen: UnpicklingError, EOFError, OverflowError from a corrupt length, and
        # AssertionError from torch's loader on a damaged embedded storage); the restricted
        # unpickler has run nothing but allow-listed constructors.
        raise DataError(f"{path}: not a TalkSHOW pickle ({type(exc).__name__}: {exc})") from exc
    if isinstance(d, (list, tuple)) and d and isinstance(d[0], dict):
        # Some TalkSHOW files wrap the dict in a list; TalkSHOW's own loader
        # (data_utils/mesh_dataset.py) takes element 0, and so does this one (any further
        # elements are ignored, as there).
        d = d[0]
    if not isinstance(d, dict):
        raise DataError(f"{path}: expected a dict of SMPL-X parameters (or a list whose first "
                        f"element is one), got {_describe(d)}")
    return d


def _describe(x) -> str:
    if isinstance(x, (list, tuple)):
        inner = f" of {type(x[0]).__name__}" if x else ""
        return f"a {type(x).__name__} of length {len(x)}{inner}"
    return type(x).__name__


def motion_from_pkl(d: dict, left_pca: np.ndarray, right_pca: np.ndarray, path: str) -> np.ndarray:
    body = _array(d, "body_pose_axis", path)
    lh = _array(d, "left_hand_pose", path)
    rh = _array(d, "right_hand_pose", path)
    t = body.shape[0] if body.ndim == 2 else -1
    if body.ndim != 2 or body.shape[1] != 63:
        raise DataError(f"{path}: `body_pose_axis` has shape {list(body.shape)}, expected [T, 63]")
    for key, h in (("left_hand_pose", lh), ("right_hand_pose", rh)):
        if h.ndim != 2 or h.shape[0] != t or h.shape[1] > 45 or h.shape[1] < 1:
            raise DataError(f"{path}: `{key}` has shape {list(h.shape)}, expected [{t}, 12]")
    # k PCA coefficients per side (TalkSHOW: 12) -> 45 axis-angle values: pca_k @ basis[:k]
    left = lh @ left_pca[: lh.shape[1]]
    right = rh @ right_pca[: rh.shape[1]]
    motion = np.concatenate([body[:, BODY_COLUMNS], left, right], axis=1)
    return check_motion(motion, path)


def load_clip(pkl: str | Path, wav: str | Path, hands: tuple[np.ndarray, np.ndarray],
              speaker: str | None = None) -> Clip:
    """One clip: motion from the pkl, audio from the wav (any format `clip.read_audio` reads,
    averaged to mono, resampled to 16 kHz with torchaudio's resampler) trimmed or padded to the
    motion's length."""
    pkl, wav = Path(pkl), Path(wav)
    d = read_pkl(pkl)
    motion = motion_from_pkl(d, hands[0], hands[1], str(pkl))
    a16 = load_audio_16k(wav, motion.shape[0])
    return Clip(speaker=speaker or pkl.parent.parent.name, name=pkl.stem, audio=a16,
                motion=motion, source=str(pkl))


def find_clips(root: str | Path) -> list[tuple[str, Path, Path]]:
    """(speaker, pkl, wav) for every clip under `root`, sorted. Works for both layouts: the
    speaker is the first path component below `root`."""
    root = Path(root)
    if not root.is_dir():
        raise DataError(f"{root}: no such directory (TalkSHOW data root)")
    out = []
    for pkl in sorted(root.rglob("*.pkl")):
        rel = pkl.relative_to(root)
        if len(rel.parts) < 3:
            continue
        wav = pkl.with_suffix(".wav")
        if not wav.exists():
            wavs = sorted(pkl.parent.glob("*.wav"))
            if len(wavs) != 1:
                raise DataError(f"{pkl}: no matching .wav beside it")
            wav = wavs[0]
        out.append((rel.parts[0], pkl, wav))
    if not out:
        raise DataError(f"{root}: no <speaker>/.../<clip>.pkl files found")
    return out


def load_dir(root: str | Path, hand_components: str | Path | None = None) -> list[Clip]:
    """Every clip under `root`; the hand basis defaults to `<root>/hand_component.json`."""
    root = Path(root)
    hc = Path(hand_components) if hand_components else root / "hand_component.json"
    hands = load_hand_components(hc)
    return [load_clip(pkl, wav, hands, speaker) for speaker, pkl, wav in find_clips(root)]
