"""The host class of a run: what decides which floating-point kernels a training runs.

Two machines give the same weights for one job only when they run the same kernels in the same
order. PyTorch, MKL and oneDNN choose their kernels from the CPU's instruction set at start-up
(and from a few environment variables that cap it), and split reductions by the thread count;
the libraries' versions decide the kernels themselves. A host class is those things:

- `vendor`, `family`, `model`: the CPU (`/proc/cpuinfo`); `model_name` is shown, not compared
  (SKUs of one family and model run the same kernels);
- `isa`: the instruction-set extensions among KERNEL_FLAGS the CPU has;
- `capability`: the ATen kernel set torch chose (`AVX512`, `AVX2`, ...; `ATEN_CPU_CAPABILITY`
  lowers it);
- `env`: the variables of NUMERIC_ENV that are set (the numeric mode, e.g. AVX2 everywhere);
- `threads`: torch's intra-op threads;
- `torch`, `mkl`, `onednn`: the versions.

`host_id` is a short hash of all of it but `model_name`: two runs with one id ran the same
kernels. Nothing here is a path or a host name, so a class can be published.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import platform
import re
from pathlib import Path
from typing import Any

# Extensions that select kernels in ATen, MKL or oneDNN (AVX-512 sub-features pick oneDNN's
# bf16/int8 paths; AMX its tile kernels); present ones are listed, in this order.
KERNEL_FLAGS = (
    "sse4_2", "avx", "avx2", "fma", "f16c", "avx512f", "avx512dq", "avx512bw", "avx512vl",
    "avx512_vnni", "avx512_bf16", "avx512_fp16", "avx_vnni", "amx_tile", "amx_bf16", "amx_int8",
    "amx_fp16",
)  # fmt: skip
# The one flag a label names: the widest kernel family the CPU has.
LABEL_FLAGS = ("amx_bf16", "amx_tile", "avx512_fp16", "avx512_bf16", "avx512_vnni", "avx512f",
               "avx2", "avx", "sse4_2")  # fmt: skip
# Environment variables that cap or fix the kernels the libraries choose: the numeric mode.
NUMERIC_ENV = ("ATEN_CPU_CAPABILITY", "MKL_CBWR", "ONEDNN_MAX_CPU_ISA", "DNNL_MAX_CPU_ISA",
               "MKL_ENABLE_INSTRUCTIONS", "ONEDNN_DEFAULT_FPMATH_MODE")  # fmt: skip
# The numeric mode that `repro-check --mode avx2` and `train --numeric-mode avx2` set: every
# library held to AVX2 kernels with MKL's conditional bit-wise reproducibility.
MODES: dict[str, dict[str, str]] = {
    "native": {},
    "avx2": {"ATEN_CPU_CAPABILITY": "avx2", "MKL_CBWR": "AVX2", "ONEDNN_MAX_CPU_ISA": "AVX2"},
}
UNKNOWN = "unknown"  # the host id of a run recorded before hosts were (or without a training)
UNTRAINED = "untrained"  # the training host of a policy nobody trained (expert, random)
ID_CHARS = 12
COMPARED = ("vendor", "family", "model", "isa", "capability", "env", "threads", "torch", "mkl",
            "onednn")  # fmt: skip


@functools.cache
def cpu_info() -> dict[str, Any]:
    """Vendor, family, model, model name and kernel-selecting flags of this machine's CPU."""
    fields: dict[str, str] = {}
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, value = line.partition(":")
            key = key.strip()
            if key in ("vendor_id", "cpu family", "model", "model name", "flags"):
                fields.setdefault(key, value.strip())
            if not line.strip() and fields:
                break  # the first processor is enough: a host's cores are one class
    except OSError:
        pass
    flags = set(fields.get("flags", "").split())
    return {
        "vendor": fields.get("vendor_id") or platform.machine() or UNKNOWN,
        "model_name": fields.get("model name") or platform.processor() or UNKNOWN,
        "family": _int(fields.get("cpu family")),
        "model": _int(fields.get("model")),
        "isa": [f for f in KERNEL_FLAGS if f in flags],
    }


def _int(text: str | None) -> int | None:
    try:
        return int(text) if text is not None else None
    except ValueError:
        return None


@functools.cache
def library_versions() -> dict[str, str | None]:
    """torch's version and the MKL and oneDNN versions it was built with (torch.__config__)."""
    import torch

    shown = torch.__config__.show()
    mkl = re.search(r"Math Kernel Library Version ([\w.]+)", shown)
    onednn = re.search(r"MKL-DNN v([\w.]+)", shown)
    return {
        "torch": torch.__version__,
        "mkl": mkl.group(1) if mkl else None,
        "onednn": onednn.group(1) if onednn else None,
    }


def host_class(threads: int | None = None) -> dict[str, Any]:
    """This process's host class (see the module docstring); `threads` in place of torch's
    current thread count (a job's count, planned before it sets it). Imports torch."""
    import torch

    cls: dict[str, Any] = {
        **cpu_info(),
        "capability": torch.backends.cpu.get_cpu_capability(),
        "env": {k: os.environ[k] for k in NUMERIC_ENV if os.environ.get(k)},
        "threads": int(threads if threads is not None else torch.get_num_threads()),
        **library_versions(),
    }
    cls["id"] = host_id(cls)
    return cls


def host_id(cls: dict[str, Any]) -> str:
    """The short hash of a class's compared fields: equal ids ran the same kernels."""
    compared = {k: cls.get(k) for k in COMPARED}
    text = json.dumps(compared, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:ID_CHARS]


def mode_of(env: dict[str, str]) -> str:
    """The name of the numeric mode a class's `env` is (`native`, `avx2`), else `custom`."""
    for name, variables in MODES.items():
        if {k: v.lower() for k, v in env.items()} == {k: v.lower() for k, v in variables.items()}:
            return name
    return "custom"


def host_label(cls: dict[str, Any] | None) -> str:
    """A class in a few words: `AuthenticAMD 26/2 avx512_bf16 AVX512 1t torch 2.13.0+cpu` (the
    widest kernel flag, torch's kernel set, the threads),
    with the numeric mode when one is set; `unknown` for None or a class without a CPU."""
    if not cls:
        return UNKNOWN
    top = next((f for f in LABEL_FLAGS if f in cls.get("isa", [])), "-")
    mode = mode_of(cls.get("env") or {})
    parts = [
        str(cls.get("vendor", UNKNOWN)),
        f"{cls.get('family')}/{cls.get('model')}",
        top,
        str(cls.get("capability")),
        f"{cls.get('threads')}t",
        f"torch {cls.get('torch')}",
    ]
    return " ".join(parts) + ("" if mode == "native" else f" mode {mode}")


def differences(a: dict[str, Any], b: dict[str, Any]) -> list[str]:
    """The compared fields where two classes differ, as `field: a -> b`."""
    return [f"{k}: {a.get(k)} -> {b.get(k)}" for k in COMPARED if a.get(k) != b.get(k)]
