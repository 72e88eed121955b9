"""The `--device cpu|cuda|auto` option of the torch commands (train, teacher-train, cache, eval,
latency, run) and where it leads.

`cpu` is the default everywhere; `auto` is CUDA when torch finds a GPU, else the CPU; `cuda` on a
machine without one is a UserError naming the option (the CLI exits 2 with its message). torch is
imported only when a device is resolved, so building the parser stays cheap.
"""

from __future__ import annotations

import argparse
from typing import Any

from bench.core.errors import UserError

DEVICE_CHOICES = ("cpu", "cuda", "auto")
DEVICE_HELP = "torch device: cpu (default), cuda, or auto (cuda when a GPU is available, else cpu)"


def add_device_option(parser: argparse.ArgumentParser, help: str = DEVICE_HELP) -> None:
    """Adds `--device {cpu,cuda,auto}` (default cpu) to a subcommand's parser."""
    parser.add_argument("--device", choices=DEVICE_CHOICES, default="cpu", help=help)


def resolve_device(name: str | None, option: str = "--device") -> str:
    """`cpu`, `cuda` or `cuda:N` for the option value `name` (None is `cpu`; `auto` picks).

    Raises UserError naming `option` when CUDA is asked for and torch cannot use it, or when
    `name` is not a device this harness runs on.
    """

    value = (name or "cpu").strip().lower()
    if value == "cpu":
        return value
    import torch

    if value == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if value != "cuda" and not (value.startswith("cuda:") and value[5:].isdigit()):
        raise UserError(f"{option} {name}: expected one of {', '.join(DEVICE_CHOICES)}")
    if not torch.cuda.is_available():
        raise UserError(f"{option} {name}: {_no_cuda_reason(torch)}; use {option} cpu, or "
                        f"{option} auto to fall back to the CPU")  # fmt: skip
    index = int(value[5:]) if ":" in value else 0
    if index >= torch.cuda.device_count():
        raise UserError(f"{option} {name}: only {torch.cuda.device_count()} CUDA device(s)")
    return value


def _no_cuda_reason(torch: Any) -> str:
    if torch.version.cuda is None:
        return f"this torch ({torch.__version__}) is built without CUDA"
    return "CUDA is not available (torch finds no GPU)"


def device_label(device: str) -> str:
    """What to record about where a run ran: `cpu`, or `cuda:0 (NVIDIA H100 80GB HBM3)`."""
    if not device.startswith("cuda"):
        return device
    import torch

    index = int(device[5:]) if ":" in device else torch.cuda.current_device()
    return f"cuda:{index} ({torch.cuda.get_device_name(index)})"


def synchronize(device: str | Any) -> None:
    """Waits for the device's queued kernels (CUDA runs asynchronously); a no-op on the CPU."""
    if str(device).startswith("cuda"):
        import torch

        torch.cuda.synchronize(device)
