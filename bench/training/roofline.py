"""How far a training step is from the machine's limit: the step's FLOPs (attention included),
and the best dense matrix-product rate of the device, measured in place by a short GEMM sweep.

torch's `FlopCounterMode` knows the CUDA attention kernels but not the CPU's fused one
(`_scaled_dot_product_flash_attention_for_cpu`, forward and backward), so without help it leaves
out every attention of the step. `count_step_flops` maps those two ops onto the counter's own
SDPA formulas (two matrix products forward, five backward, as for the CUDA kernels).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import torch
from torch.utils import flop_counter

DTYPES = {"fp32": torch.float32, "bf16": torch.bfloat16}
GEMM_SIZES = (64, 128, 256, 512, 1024, 2048)
# Per size, repeat for at least this long; stop growing once one product takes longer than the
# cap (a core without native bf16 emulates it ~50x slower: a 2,048 product would take a minute).
MIN_SECONDS, CALL_CAP_SECONDS = 0.1, 0.25


def _attention_forward(query: Any, key: Any, value: Any, *_: Any, **__: Any) -> int:
    """FLOPs of a fused attention forward from its argument shapes."""
    return flop_counter.sdpa_flop_count(query, key, value)


def _attention_backward(grad_out: Any, query: Any, key: Any, value: Any, *_: Any, **__: Any) -> int:
    return flop_counter.sdpa_backward_flop_count(grad_out, query, key, value)


_aten = torch.ops.aten
CPU_ATTENTION = {  # FlopCounterMode passes these the shapes of the op's arguments
    _aten._scaled_dot_product_flash_attention_for_cpu: _attention_forward,
    _aten._scaled_dot_product_flash_attention_for_cpu_backward: _attention_backward,
}


def count_step_flops(run: Callable[[], Any]) -> dict[str, int]:
    """FLOPs of `run()` (a training step: forward and backward): {"total", "attention"}."""
    counter = flop_counter.FlopCounterMode(display=False, custom_mapping=CPU_ATTENTION)
    with counter:
        run()
    by_op = counter.get_flop_counts().get("Global", {})
    attention = sum(n for op, n in by_op.items() if "attention" in str(op))
    return {"total": int(counter.get_total_flops()), "attention": int(attention)}


def gemm_rates(
    device: torch.device | str = "cpu", threads: int = 1, dtypes: tuple[str, ...] = ("fp32", "bf16")
) -> dict[str, dict[str, float]]:
    """The best square-GEMM rate of each dtype on `device` over `GEMM_SIZES`:
    {dtype: {"gflops": best GFLOP/s, "size": its n}}, at `threads` CPU threads."""
    previous = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        return {name: _best_gemm(torch.device(device), DTYPES[name]) for name in dtypes}
    finally:
        torch.set_num_threads(previous)


def _best_gemm(device: torch.device, dtype: torch.dtype) -> dict[str, float]:
    best = {"gflops": 0.0, "size": 0}
    for n in GEMM_SIZES:
        seconds, call = _time_gemm(n, device, dtype)
        rate = 2 * n**3 / seconds / 1e9
        if rate > best["gflops"]:
            best = {"gflops": round(rate, 2), "size": n}
        if call > CALL_CAP_SECONDS:
            break
    return best


def _time_gemm(n: int, device: torch.device, dtype: torch.dtype) -> tuple[float, float]:
    """(best seconds per product, the first timed call's seconds) of an n x n product."""
    a = torch.randn(n, n, device=device).to(dtype)
    b = torch.randn(n, n, device=device).to(dtype)
    out = torch.empty(n, n, device=device, dtype=dtype)
    torch.mm(a, b, out=out)  # warm-up: packing buffers, kernel selection
    times: list[float] = []
    while sum(times) < MIN_SECONDS or len(times) < 2:
        start = time.perf_counter()
        torch.mm(a, b, out=out)
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        times.append(time.perf_counter() - start)
        if times[0] > CALL_CAP_SECONDS:
            break
    return min(times), times[0]


def limit_report(
    flops: dict[str, int], steps_per_s: float, rates: dict[str, dict[str, float]]
) -> dict[str, Any]:
    """The step's FLOPs, the achieved GFLOP/s and that as a fraction of each GEMM rate."""
    achieved = flops["total"] * steps_per_s / 1e9
    return {
        "flops_per_step": flops["total"],
        "attention_flops_per_step": flops["attention"],
        "achieved_gflops_per_s": round(achieved, 3),
        "gemm_gflops_per_s": {k: v["gflops"] for k, v in rates.items()},
        "fraction_of_gemm": {
            k: round(achieved / v["gflops"], 4) if v["gflops"] else None for k, v in rates.items()
        },
    }
