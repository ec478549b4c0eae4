"""Datasets: loaders from files to `Clip` (16 kHz mono audio + motion [T, 129] at 30 fps),
training windows and normalisation statistics.

- `talkshow`: TalkSHOW `.pkl` + `.wav` (restricted unpickler; CUDA tensors load on a CPU).
- `beat2`: BEAT2 `smplxflame_30/*.npz` + `wave16k/*.wav`.
- `windows`: fixed-length windows with a stride, the documented train/validation split and
  the per-dimension statistics stored in an exported model.
"""

from .clip import Clip, DataError

__all__ = ["Clip", "DataError"]
