"""A restricted unpickler for foreign pickles (TalkSHOW's `.pkl` files).

`pickle.load` on a file you did not write runs whatever callables the file names. This one
resolves only an allow-list of globals: builtin containers, numpy array reconstruction and
torch tensor rebuilding. Torch storages embedded by `torch.save`'s legacy path
(`torch.storage._load_from_bytes`) are loaded with `torch.load(weights_only=True,
map_location="cpu")`, which is itself restricted and maps CUDA storages to the CPU - so files
saved on a GPU machine load on a CPU-only one.
"""

from __future__ import annotations

import collections
import io
import pickle
from typing import Any, BinaryIO

import numpy as np


def _load_storage_bytes(b: bytes) -> Any:
    import torch

    return torch.load(io.BytesIO(b), map_location="cpu", weights_only=True)


def _allowed() -> dict[tuple[str, str], Any]:
    import codecs

    import torch
    import torch._utils

    from numpy._core import multiarray

    return {
        ("collections", "OrderedDict"): collections.OrderedDict,
        ("_codecs", "encode"): codecs.encode,
        ("builtins", "set"): set,
        ("builtins", "frozenset"): frozenset,
        ("builtins", "slice"): slice,
        ("builtins", "complex"): complex,
        ("numpy.core.multiarray", "_reconstruct"): multiarray._reconstruct,
        ("numpy._core.multiarray", "_reconstruct"): multiarray._reconstruct,
        ("numpy.core.multiarray", "scalar"): multiarray.scalar,
        ("numpy._core.multiarray", "scalar"): multiarray.scalar,
        ("numpy", "ndarray"): np.ndarray,
        ("numpy", "dtype"): np.dtype,
        ("torch._utils", "_rebuild_tensor_v2"): torch._utils._rebuild_tensor_v2,
        ("torch._utils", "_rebuild_parameter"): torch._utils._rebuild_parameter,
        ("torch", "Size"): torch.Size,
        ("torch.storage", "_load_from_bytes"): _load_storage_bytes,
    }


class RestrictedUnpickler(pickle.Unpickler):
    """Unpickler that refuses every global outside the allow-list (`UnpicklingError`)."""

    def __init__(self, f: BinaryIO):
        super().__init__(f)
        self._allow = _allowed()

    def find_class(self, module: str, name: str) -> Any:
        try:
            return self._allow[(module, name)]
        except KeyError:
            raise pickle.UnpicklingError(
                f"global {module}.{name} is not allowed in this file"
            ) from None

    def persistent_load(self, pid: Any) -> Any:
        raise pickle.UnpicklingError(f"persistent id {pid!r} is not allowed in this file")


def load(f: BinaryIO) -> Any:
    return RestrictedUnpickler(f).load()
