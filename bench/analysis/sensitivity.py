"""Input sensitivity: how much a policy's action chunk depends on each of its inputs.

On held-out training windows, every input is swapped in turn between windows (each window gets
another window's third-person image, wrist image, both images, proprio or instruction) while
everything else, the flow-matching noise included, stays the same. The RMS change of the first
`steps` actions (normalised units, the part a rollout executes before it replans) says how much
the policy reads that input; a blind policy scores exactly 0 on every image swap. The spread of
the context features the action head reads (Z_t for ARPS, the dense tokens for the dense
interfaces, the pooled image features of the conv baseline) says whether they vary across
scenes at all. Every figure carries a 95 % percentile-bootstrap interval over windows.

Works on any model with `predict_chunk(frames, proprio, instructions, noise=...)`; the spread
needs `context_features(frames, proprio, instructions)` and is skipped without it.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import torch

SWAPS = ("third_person", "wrist", "images", "proprio", "instruction")
BOOTSTRAP = 2000
BATCH = 64


@dataclass
class Figure:
    """A mean over windows with its 95 % bootstrap interval."""

    name: str
    mean: float
    lo: float
    hi: float
    n: int

    def text(self) -> str:
        return f"{self.mean:.4f} [{self.lo:.4f}, {self.hi:.4f}]"


@dataclass
class SensitivityReport:
    """Chunk change per swapped input, the change relative to the proprio swap, the spread of
    the context features, and the open-loop error against the demonstrated actions."""

    swaps: dict[str, Figure]
    relative_to_proprio: dict[str, Figure]
    context_spread: Figure | None
    open_loop_mse: Figure
    windows: int
    steps: int
    distinct_instructions: int

    def to_dict(self) -> dict[str, Any]:
        return json.loads(json.dumps(asdict(self)))

    def flat(self, prefix: str = "sens_") -> dict[str, float]:
        """Scalar figures for a metrics line."""
        out = {f"{prefix}{k}": v.mean for k, v in self.swaps.items()}
        out |= {f"{prefix}{k}_rel": v.mean for k, v in self.relative_to_proprio.items()}
        if self.context_spread is not None:
            out[f"{prefix}context_spread"] = self.context_spread.mean
        out[f"{prefix}open_loop_mse"] = self.open_loop_mse.mean
        return out

    def markdown(self) -> str:
        lines = [
            f"Input sensitivity over {self.windows} held-out windows (RMS change of the first "
            f"{self.steps} normalised actions when one input is swapped between windows; "
            "95 % bootstrap intervals over windows)",
            "",
            "| swapped input | chunk change | relative to proprio swap |",
            "|---|---|---|",
        ]
        for name, fig in self.swaps.items():
            rel = self.relative_to_proprio.get(name)
            lines.append(f"| {name} | {fig.text()} | {rel.text() if rel else '—'} |")
        if self.context_spread is not None:
            lines.append(f"\ncontext-feature spread across windows: {self.context_spread.text()}")
        lines.append(
            f"open-loop MSE of the first {self.steps} actions: {self.open_loop_mse.text()}"
        )
        if self.distinct_instructions < 2:
            lines.append(
                "(one distinct instruction among the windows: the instruction swap changes "
                "nothing by construction)"
            )
        return "\n".join(lines)


def draw_windows(dataset: Any, n: int, seed: int = 0) -> dict[str, Any]:
    """n windows of a WindowDataset, drawn without replacement across its episodes: current
    frames [n, 2, H, W, 3], normalised proprio, instructions and the demonstrated actions."""
    rng = np.random.default_rng(seed)
    picks = rng.choice(len(dataset), size=min(n, len(dataset)), replace=False)
    items = [dataset[int(i)] for i in picks]
    return {
        "frames": torch.stack([item["frames"][0] for item in items]),
        "proprio": torch.stack([torch.as_tensor(item["proprio"]) for item in items]),
        "instruction": [item["instruction"] for item in items],
        "actions": torch.stack([torch.as_tensor(item["actions"]) for item in items]),
        "action_pad": torch.stack([torch.as_tensor(item["action_pad"]) for item in items]),
    }


def derangement(n: int, seed: int) -> np.ndarray:
    """A permutation with no fixed point: window i gets the input of window perm[i] != i."""
    order = np.random.default_rng(seed).permutation(n)
    perm = np.empty(n, dtype=np.int64)
    perm[order] = np.roll(order, -1)
    return perm


def swapped(windows: dict[str, Any], what: str, perm: np.ndarray) -> dict[str, Any]:
    out = dict(windows)
    index = torch.from_numpy(perm)
    if what in ("third_person", "wrist", "images"):
        frames = windows["frames"].clone()
        views = {"third_person": [0], "wrist": [1], "images": [0, 1]}[what]
        frames[:, views] = windows["frames"][index][:, views]
        out["frames"] = frames
    elif what == "proprio":
        out["proprio"] = windows["proprio"][index]
    elif what == "instruction":
        out["instruction"] = [windows["instruction"][int(j)] for j in perm]
    else:
        raise ValueError(f"swap: expected one of {SWAPS}, got {what!r}")
    return out


@torch.no_grad()
def _chunks(model: Any, windows: dict[str, Any], noise: torch.Tensor) -> torch.Tensor:
    out = []
    for start in range(0, len(noise), BATCH):
        end = start + BATCH
        out.append(
            model.predict_chunk(
                windows["frames"][start:end],
                windows["proprio"][start:end],
                windows["instruction"][start:end],
                noise=noise[start:end],
            )
            .float()
            .cpu()  # the model may run on a GPU; the figures are computed on the CPU
        )
    return torch.cat(out)


@torch.no_grad()
def _context_spread(model: Any, windows: dict[str, Any]) -> np.ndarray | None:
    """Per-window distance of its context features from their mean over windows (RMS)."""
    if not hasattr(model, "context_features"):
        return None
    feats = []
    for start in range(0, len(windows["instruction"]), BATCH):
        end = start + BATCH
        part = model.context_features(
            windows["frames"][start:end],
            windows["proprio"][start:end],
            windows["instruction"][start:end],
        )
        if part is None:  # a model without visual context (the blind control)
            return None
        feats.append(part.float().cpu())
    x = torch.cat(feats).flatten(1)
    return (x - x.mean(0)).square().mean(1).sqrt().numpy()


def bootstrap(values: np.ndarray, name: str, seed: int = 0) -> Figure:
    values = np.asarray(values, np.float64)
    rng = np.random.default_rng(seed)
    means = values[rng.integers(0, len(values), (BOOTSTRAP, len(values)))].mean(1)
    lo, hi = np.percentile(means, [2.5, 97.5])
    return Figure(name, float(values.mean()), float(lo), float(hi), len(values))


def ratio_bootstrap(num: np.ndarray, den: np.ndarray, name: str, seed: int = 0) -> Figure:
    """mean(num) / mean(den) with windows resampled in pairs."""
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(num), (BOOTSTRAP, len(num)))
    ratios = num[idx].mean(1) / np.maximum(den[idx].mean(1), 1e-12)
    lo, hi = np.percentile(ratios, [2.5, 97.5])
    return Figure(name, float(num.mean() / max(den.mean(), 1e-12)), float(lo), float(hi), len(num))


def measure(
    model: Any,
    windows: dict[str, Any],
    steps: int = 8,
    seed: int = 0,
    swaps: Sequence[str] = SWAPS,
) -> SensitivityReport:
    """The sensitivity report of `model` on `windows` (see `draw_windows`)."""
    n = len(windows["instruction"])
    if n < 2:
        raise ValueError("sensitivity: needs at least two windows to swap inputs between")
    was_training = getattr(model, "training", False)
    if hasattr(model, "eval"):
        model.eval()
    generator = torch.Generator().manual_seed(seed)
    shape = windows["actions"].shape
    noise = torch.randn(shape, generator=generator)
    base = _chunks(model, windows, noise)
    perm = derangement(n, seed)
    changes: dict[str, np.ndarray] = {}
    for what in swaps:
        other = _chunks(model, swapped(windows, what, perm), noise)
        changes[what] = (other - base)[:, :steps].square().mean((1, 2)).sqrt().numpy()
    real = (~windows["action_pad"][:, :steps]).float()
    err = (base - windows["actions"])[:, :steps].square().mean(-1)
    mse = ((err * real).sum(1) / real.sum(1).clamp_min(1.0)).numpy()
    spread = _context_spread(model, windows)
    if was_training and hasattr(model, "train"):
        model.train()
    rel = {}
    if "proprio" in changes:
        rel = {
            k: ratio_bootstrap(v, changes["proprio"], k, seed)
            for k, v in changes.items()
            if k != "proprio"
        }
    return SensitivityReport(
        swaps={k: bootstrap(v, k, seed) for k, v in changes.items()},
        relative_to_proprio=rel,
        context_spread=None if spread is None else bootstrap(spread, "context_spread", seed),
        open_loop_mse=bootstrap(mse, "open_loop_mse", seed),
        windows=n,
        steps=steps,
        distinct_instructions=len(set(windows["instruction"])),
    )
