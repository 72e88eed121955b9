"""Inference latency per action chunk: ARPS against the Fast-WAM-style baseline of the same width
and depth, timed alternately in one process after a warm-up, per stage of `predict_chunk`."""

from __future__ import annotations

import statistics
import time
from dataclasses import replace
from typing import Any

import torch

from models.config import PolicyConfig
from models.policy import STAGES, ArpsPolicy, StageTimer

INSTRUCTION = "pick up the red cube and lift it to the green target"


def _sync(device: torch.device) -> None:
    """Waits for queued CUDA kernels, so that a wall-clock reading covers the work launched."""
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def pick_device(name: str) -> torch.device:
    """`auto` is CUDA when available, else the CPU."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise ValueError(f"device: {name} requested but CUDA is not available")
    return torch.device(name)


def compare_latency(
    cfg: PolicyConfig,
    image_size: int = 64,
    device: str = "cpu",
    warmup: int = 3,
    iters: int = 20,
    seed: int = 0,
) -> dict[str, Any]:
    """Median seconds per chunk (total and per stage) of ARPS and Fast-WAM-style inference models
    built from `cfg` (random weights: latency does not depend on their values), and the ratio
    Fast-WAM / ARPS. On CUDA every reading synchronises the device first and last."""
    dev = pick_device(device)
    variants = {
        "arps": replace(
            cfg, interface="arps", teacher="none", state_loss="both", image_size=image_size
        ),
        "fast_wam": replace(
            cfg,
            image_size=image_size,
            interface="fast_wam",
            teacher="none",
            state_loss="both",
            detach_predictor_input=False,
        ),
    }
    torch.manual_seed(seed)
    models = {
        name: ArpsPolicy(c, inference_only=True).to(dev).eval() for name, c in variants.items()
    }
    gen = torch.Generator().manual_seed(seed)
    frames = torch.randint(
        0, 256, (1, 2, image_size, image_size, 3), dtype=torch.uint8, generator=gen
    )
    proprio = torch.randn(1, cfg.proprio_dim, generator=gen)
    samples: dict[str, list[dict[str, float]]] = {name: [] for name in models}
    for i in range(warmup + iters):
        order = list(models) if i % 2 == 0 else list(models)[::-1]  # alternate who goes first
        for name in order:
            timer = StageTimer(dev)
            _sync(dev)
            start = time.perf_counter()
            models[name].predict_chunk(frames, proprio, [INSTRUCTION], generator=gen, timer=timer)
            _sync(dev)
            total = time.perf_counter() - start
            if i >= warmup:
                samples[name].append({**timer.seconds, "total": total})
    keys = (*STAGES, "total")
    medians = {
        name: {key: statistics.median(s[key] for s in rows) for key in keys}
        for name, rows in samples.items()
    }
    # The spread: 25th and 75th percentiles of every stage.
    quartiles = {
        name: {key: _quartiles([s[key] for s in rows]) for key in keys}
        for name, rows in samples.items()
    }
    return {
        "device": str(dev),
        "threads": torch.get_num_threads(),
        "image_size": image_size,
        "iters": iters,
        "warmup": warmup,
        "video_layers": {name: c.feature_layer for name, c in variants.items()},
        "parameters": {name: sum(p.numel() for p in m.parameters()) for name, m in models.items()},
        "median_s": medians,
        "quartiles_s": quartiles,
        "ratio_fast_wam_over_arps": medians["fast_wam"]["total"] / medians["arps"]["total"],
        "ratio_arps_over_fast_wam": medians["arps"]["total"] / medians["fast_wam"]["total"],
    }


def _quartiles(values: list[float]) -> tuple[float, float]:
    """(25th, 75th) percentile; both the value itself for a single sample."""
    if len(values) < 2:
        return values[0], values[0]
    q = statistics.quantiles(values, n=4, method="inclusive")
    return q[0], q[2]
