"""Content hashes that name no path, no time and no machine: of weights (the tensors of a
safetensors file: name, dtype, shape and bytes, in name order, whatever the header's layout) and
of many hashes at once. `bench.repro.artifacts` hashes every artefact of a job with them.

The safetensors reader here is the format's own few lines (an 8-byte header length, a JSON
header of offsets, the data), so hashing weights needs neither torch nor the weights in memory
at once.
"""

from __future__ import annotations

import hashlib
import json
import struct
from pathlib import Path
from typing import Any

from bench.core.errors import UserError

DIGEST_CHARS = 16
_CHUNK = 1 << 20


def _short(digest: Any) -> str:
    return digest.hexdigest()[:DIGEST_CHARS]


def safetensors_digest(path: str | Path) -> str:
    """The hash of a safetensors file's tensors (name, dtype, shape, bytes; by name)."""
    path = Path(path)
    try:
        with path.open("rb") as f:
            (size,) = struct.unpack("<Q", f.read(8))
            header = json.loads(f.read(size))
            base = 8 + size
            digest = hashlib.sha256()
            for name in sorted(k for k in header if k != "__metadata__"):
                entry = header[name]
                start, end = entry["data_offsets"]
                digest.update(f"{name}\0{entry['dtype']}\0{entry['shape']}\0".encode())
                f.seek(base + start)
                left = end - start
                while left > 0:
                    block = f.read(min(_CHUNK, left))
                    if not block:
                        raise ValueError("the file ends inside a tensor")
                    digest.update(block)
                    left -= len(block)
    except (OSError, ValueError, KeyError, struct.error) as err:
        raise UserError(f"{path}: not a readable safetensors file ({err})") from None
    return _short(digest)


def combined(parts: dict[str, str]) -> str:
    """One hash of many (key -> digest): equal exactly when every key and digest is."""
    text = json.dumps(sorted(parts.items()), separators=(",", ":"))
    return _short(hashlib.sha256(text.encode()))


# safetensors' dtype names of torch's dtypes, so that tensors in memory hash as their file does.
_DTYPES = {"float64": "F64", "float32": "F32", "float16": "F16", "bfloat16": "BF16",
           "int64": "I64", "int32": "I32", "int16": "I16", "int8": "I8", "uint8": "U8",
           "bool": "BOOL"}  # fmt: skip


def tensors_digest(tensors: dict[str, Any]) -> str:
    """`safetensors_digest` of torch tensors in memory: the hash their safetensors file has."""
    import torch

    digest = hashlib.sha256()
    for name in sorted(tensors):
        t = tensors[name].detach().cpu().contiguous()
        dtype = _DTYPES[str(t.dtype).removeprefix("torch.")]
        digest.update(f"{name}\0{dtype}\0{list(t.shape)}\0".encode())
        digest.update(t.reshape(-1).view(torch.uint8).numpy().tobytes())
    return _short(digest)


def checkpoint_digest(checkpoint: str | Path) -> str | None:
    """The hash of a checkpoint's inference weights (None without model.safetensors)."""
    weights = Path(checkpoint) / "model.safetensors"
    return safetensors_digest(weights) if weights.is_file() else None
