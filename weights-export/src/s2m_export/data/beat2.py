"""BEAT2 loader: `<root>/smplxflame_30/<name>.npz` (`poses` [T, 165] in SMPL-X joint order,
`mocap_frame_rate` 30) + `<root>/wave16k/<name>.wav` (32-bit float WAV in BEAT2;
read with soundfile, see `clip.read_audio`) -> `Clip`.

The 129 values are SMPL-X joints 3, 6, 9, 12-21 and 25-54 (SPEC §6): columns 3j..3j+2 of
`poses`. The speaker is the second `_`-separated field of the name (`2_scott_0_1_1` ->
`scott`), as BEAT2 names its takes.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .clip import FPS, Clip, DataError, check_motion, load_audio_16k

JOINTS = [3, 6, 9, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21] + list(range(25, 55))
COLUMNS = np.array([3 * j + c for j in JOINTS for c in range(3)])


def motion_from_npz(path: str | Path) -> np.ndarray:
    path = str(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            if "poses" not in z.files:
                raise DataError(f"{path}: no `poses` array (has {sorted(z.files)})")
            poses = np.asarray(z["poses"], dtype=np.float32)
            rate = float(z["mocap_frame_rate"]) if "mocap_frame_rate" in z.files else float(FPS)
    except DataError:
        raise
    except Exception as exc:  # noqa: BLE001 - a damaged .npz fails in many ways (seen:
        # BadZipFile, EOFError, zlib.error, tokenize.TokenError from a damaged header,
        # TypeError from a non-scalar mocap_frame_rate); allow_pickle=False runs no code.
        raise DataError(f"{path}: not a BEAT2 .npz ({type(exc).__name__}: {exc})") from exc
    if poses.ndim != 2 or poses.shape[1] != 165:
        raise DataError(f"{path}: `poses` has shape {list(poses.shape)}, expected [T, 165]")
    if rate != FPS:
        raise DataError(f"{path}: mocap_frame_rate is {rate:g}, expected {FPS}")
    return check_motion(poses[:, COLUMNS], path)


def find_clips(root: str | Path) -> list[tuple[str, Path, Path]]:
    """(speaker, npz, wav) for every `smplxflame_30/*.npz` with its `wave16k/*.wav`."""
    root = Path(root)
    motion_dir = root / "smplxflame_30"
    if not motion_dir.is_dir():
        raise DataError(f"{root}: no smplxflame_30/ folder (BEAT2 data root)")
    out = []
    for npz in sorted(motion_dir.glob("*.npz")):
        wav = root / "wave16k" / (npz.stem + ".wav")
        if not wav.exists():
            raise DataError(f"{npz}: no matching {wav}")
        parts = npz.stem.split("_")
        out.append((parts[1] if len(parts) > 1 else parts[0], npz, wav))
    if not out:
        raise DataError(f"{motion_dir}: no .npz files")
    return out


def load_clip(npz: str | Path, wav: str | Path, speaker: str) -> Clip:
    """One take: motion from the npz, speech from the wav (BEAT2's are 16 kHz IEEE float32;
    integer PCM and other rates load too) trimmed or padded to the motion's length."""
    motion = motion_from_npz(npz)
    return Clip(speaker=speaker, name=Path(npz).stem, audio=load_audio_16k(wav, motion.shape[0]),
                motion=motion, source=str(npz))


def load_dir(root: str | Path) -> list[Clip]:
    return [load_clip(npz, wav, spk) for spk, npz, wav in find_clips(root)]
