"""A byte-deterministic safetensors writer.

`safetensors.torch.save_file` serialises `__metadata__` from a Rust HashMap, so its key order
(and the file's bytes) change from run to run. This writer emits the same format
(8-byte little-endian header length, compact JSON header padded with spaces to a multiple of
8, then the raw little-endian data) with metadata keys sorted and tensors ordered by element
size (largest first, keeping every tensor aligned to its element size) then name - the order
safetensors itself uses. Files are read back with the official `safetensors` library.
"""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np
import torch

_DTYPES = {
    torch.float64: ("F64", "<f8"),
    torch.float32: ("F32", "<f4"),
    torch.float16: ("F16", "<f2"),
    torch.int64: ("I64", "<i8"),
    torch.int32: ("I32", "<i4"),
    torch.uint8: ("U8", "u1"),
    torch.bool: ("BOOL", "?"),
}


def save(tensors: dict[str, torch.Tensor], path: str | Path, metadata: dict[str, str] | None = None) -> None:
    items = []
    for name, t in tensors.items():
        if name == "__metadata__":
            raise ValueError("tensor name __metadata__ is reserved")
        if t.dtype not in _DTYPES:
            raise ValueError(f"tensor {name}: unsupported dtype {t.dtype}")
        code, npdt = _DTYPES[t.dtype]
        arr = np.ascontiguousarray(t.detach().cpu().numpy().astype(npdt, copy=False))
        items.append((-arr.dtype.itemsize, name, code, list(t.shape), arr.tobytes()))
    items.sort(key=lambda it: (it[0], it[1]))
    header: dict[str, object] = {}
    if metadata:
        header["__metadata__"] = {k: str(metadata[k]) for k in sorted(metadata)}
    offset = 0
    for _, name, code, shape, data in items:
        header[name] = {"dtype": code, "shape": shape, "data_offsets": [offset, offset + len(data)]}
        offset += len(data)
    raw = json.dumps(header, separators=(",", ":"), ensure_ascii=True).encode("utf-8")
    raw += b" " * ((8 - len(raw) % 8) % 8)
    with open(path, "wb") as f:
        f.write(struct.pack("<Q", len(raw)))
        f.write(raw)
        for *_, data in items:
            f.write(data)
