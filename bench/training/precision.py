"""Mixed precision of a training step: which ops run in bf16, and the autocast region around the
loss.

`precision: bf16` keeps what every mixed-precision stack keeps in fp32: the master weights, the
optimiser state, the losses and the backward's accumulation into the weights' gradients. Only
the forward ops autocast lists run in bf16 (matrix products, convolutions), and only where
bf16 is faster:

- on CUDA, `torch.autocast("cuda", dtype=torch.bfloat16)` as is (tensor cores);
- on the CPU, a short measurement at start (`cpu_speedup`, cached per process) times a
  linear layer and an attention of the model's width forward and backward in both precisions,
  casts included. Matrix products go to bf16 only if that is faster, and attention stays fp32
  where its bf16 kernel is slower (`models.blocks.fp32_attention`). On a core without native
  bf16 (no avx512_bf16 / AMX) bf16 is emulated and far slower, so there the plan is fp32
  throughout and a bf16 run computes exactly what an fp32 run does.

Autocast casts each weight once per step (its cast cache) but each activation at every matrix
product, and the residual stream stays fp32. Keeping activations bf16 from layer to layer would
save those casts; it is not done: on a core with avx512_bf16 the measured `mini` step spends
41 % of its time in fp32 attention and about 10 % in casts, so the casts alone cannot make it
1.4x faster (docs/journal/2026-12-24-mixed-precision.md).

The plan a run started with is recorded in its config.json and reused on resume, so a resumed
run never switches kernels halfway (`TrainConfig.hash` holds `precision`, not the plan).
"""

from __future__ import annotations

import contextlib
import functools
import time
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass
from typing import Any

import torch
import torch.nn.functional as F

from models.blocks import fp32_attention

PRECISIONS = ("fp32", "bf16")
OP_CLASSES = ("matmul", "attention")
# bf16 must beat fp32 by this factor to be chosen: a near tie is not worth a change of numbers
# that a noisy timing could flip from one process to the next.
MIN_SPEEDUP = 1.1
# Alternated timing rounds of the measurement at start: the toy ops take milliseconds, so a best
# of three swung the attention ratio between 0.4 and 1.2 from one process to the next on a
# loaded 2-core host (docs/journal/2026-12-24-mixed-precision.md).
ROUNDS = 7


@dataclass(frozen=True)
class PrecisionPlan:
    """The dtype of each op class in the forward pass, on one device type."""

    precision: str = "fp32"
    device_type: str = "cpu"
    matmul: str = "fp32"
    attention: str = "fp32"

    @property
    def autocasts(self) -> bool:
        return self.matmul == "bf16"

    def to_dict(self) -> dict[str, str]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> PrecisionPlan:
        return cls(**{k: str(data[k]) for k in ("precision", "device_type", "matmul", "attention")})

    @contextlib.contextmanager
    def forward(self) -> Iterator[None]:
        """The region of the forward pass and the loss: a no-op in fp32 (bit-identical to no
        region at all), else bf16 autocast with attention held in fp32 if the plan says so."""
        if not self.autocasts:
            yield
            return
        attention = fp32_attention() if self.attention == "fp32" else contextlib.nullcontext()
        with torch.autocast(self.device_type, dtype=torch.bfloat16), attention:
            yield


def plan_precision(
    precision: str, device: torch.device | str, width: int, threads: int = 1
) -> PrecisionPlan:
    """The plan of a run at `precision` on `device` for a model of `width` channels."""
    device_type = torch.device(device).type
    if precision == "fp32":
        return PrecisionPlan("fp32", device_type)
    if precision not in PRECISIONS:
        raise ValueError(f"precision: expected one of {', '.join(PRECISIONS)}, got {precision!r}")
    if device_type == "cuda":
        return PrecisionPlan(precision, "cuda", matmul="bf16", attention="bf16")
    if cpu_speedup("matmul", width, threads) < MIN_SPEEDUP:
        # Without bf16 matrix products there is nothing to autocast: fp32 throughout.
        return PrecisionPlan(precision, device_type)
    faster = cpu_speedup("attention", width, threads) >= MIN_SPEEDUP
    return PrecisionPlan(precision, device_type, "bf16", "bf16" if faster else "fp32")


def native_cpu_bf16() -> bool:
    """Whether oneDNN has native bf16 kernels on this core (avx512_bf16 or AMX)."""
    return bool(
        torch.backends.mkldnn.is_available() and torch.ops.mkldnn._is_mkldnn_bf16_supported()
    )


def measure_cpu_ops(width: int, threads: int = 1) -> dict[str, float]:
    """`cpu_speedup` of every op class (for reports)."""
    return {op: cpu_speedup(op, width, threads) for op in OP_CLASSES}


@functools.lru_cache(maxsize=16)
def cpu_speedup(op: str, width: int, threads: int = 1) -> float:
    """fp32 time / bf16 time of one op class at `width` on `threads` CPU threads, forward and
    backward, the fp32 -> bf16 casts of the activations included (autocast pays them too); > 1
    means bf16 is faster. `matmul`: a linear layer width -> 4 width over 2,048 rows;
    `attention`: 385 tokens (a quick clip) in heads of 16, batch 4."""
    previous = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        return _speedup(_OPS[op], width)
    finally:
        torch.set_num_threads(previous)


def _inputs(*shape: int) -> torch.Tensor:
    """Random inputs from a private generator: measuring leaves the global RNG alone."""
    return torch.randn(shape, generator=torch.Generator().manual_seed(0))


def _linear_step(width: int, dtype: torch.dtype) -> Callable[[], None]:
    x = _inputs(2048, width)
    weight = _inputs(4 * width, width).requires_grad_()

    def step() -> None:
        F.linear(x.to(dtype), weight.to(dtype)).float().sum().backward()

    return step


def _attention_step(width: int, dtype: torch.dtype) -> Callable[[], None]:
    q = _inputs(4, max(1, width // 16), 385, 16).requires_grad_()

    def step() -> None:
        cast = q.to(dtype)
        F.scaled_dot_product_attention(cast, cast, cast).float().sum().backward()

    return step


_OPS = {"matmul": _linear_step, "attention": _attention_step}


def _speedup(maker: Callable[[int, torch.dtype], Callable[[], None]], width: int) -> float:
    """The median over rounds of fp32 time / bf16 time, the two timed in turn within a round, so
    that a burst of load on the machine lands on both sides of a ratio rather than on one."""
    steps = {dtype: maker(width, dtype) for dtype in (torch.float32, torch.bfloat16)}
    for step in steps.values():
        step()  # warm-up: first-call allocations and kernel selection
    ratios = sorted(
        _time(steps[torch.float32]) / _time(steps[torch.bfloat16]) for _ in range(ROUNDS)
    )
    return ratios[len(ratios) // 2]


def _time(step: Callable[[], None]) -> float:
    start = time.perf_counter()
    step()
    return time.perf_counter() - start
