"""State-noise intervention: Gaussian noise of `dose` x the state RMS added to Z_t at inference.

Closed loop (`bench.sim.rollout.run_episode`) on a stratified variant set: `per_category`
variants of the in-domain split and of each perturbation category of the suite, evenly spaced
over tasks and levels (`stratified_variants`); the same set, with the suite's fixed seeds, at every
dose. The state RMS is measured over the neighbour samples of the dataset
(`bench.analysis.states.state_rms`).
Noise is seeded per episode (`StateNoisePolicy`), so dose 0 is exactly the unperturbed policy.

Reported per policy: success per dose (all variants, and per category) and the drop in points
from the smallest to the largest dose, per category and over all variants. Episodes that end in
an error are left out of the rates and counted in a note.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd

from bench.analysis.output import row
from bench.analysis.states import StateNoisePolicy
from bench.core.vocabulary import IN_DOMAIN, REPLAN
from bench.policies.checkpoint import CheckpointPolicy
from bench.sim.env import EnvPool
from bench.sim.rollout import run_episode
from bench.suite import Suite, Variant

DOSES = (0.0, 0.25, 0.5, 1.0)
EPISODE_COLUMNS = (
    "policy",
    "dose",
    "variant_id",
    "task",
    "category",
    "level",
    "seed",
    "success",
    "steps",
    "error",
)


def stratified_variants(suite: Suite, per_category: int) -> list[Variant]:
    """`per_category` variants of the in-domain split and of every category of the suite, spread
    over tasks and levels (in the suite's order)."""
    out = []
    for c, category in enumerate((IN_DOMAIN, *suite.categories)):
        pool = suite.in_domain() if category == IN_DOMAIN else suite.variants(category=category)
        picked = _spread(pool, per_category, c)
        out += sorted(picked, key=pool.index)
    return out


def _spread(pool: list[Variant], k: int, rotation: int) -> list[Variant]:
    """The first k variants of a round robin over the (task, level) cells of `pool`, one
    member of each cell per round. Cells are ordered by diagonals of the task x level grid (task j
    with level j, then level j + 1, ...), so the first picks differ in both task and level;
    `rotation` shifts the grid so that consecutive categories start at other cells."""
    tasks = list(dict.fromkeys(v.task for v in pool))
    levels = sorted({v.level for v in pool})
    cells: dict[tuple[int, int], list[Variant]] = {}
    for v in pool:
        cells.setdefault((tasks.index(v.task), levels.index(v.level)), []).append(v)

    def diagonal(cell: tuple[int, int]) -> tuple[int, int]:
        task = (cell[0] - rotation) % len(tasks)
        return ((cell[1] - task - rotation) % len(levels), task)

    order = sorted(cells, key=diagonal)
    rounds = max(len(members) for members in cells.values())
    # Round r takes member (r + j) of the j-th cell: within a cell every member comes once, and
    # the first round does not always take index 0 (noise kinds cycle with the index).
    sequence = [
        cells[c][(r + j) % len(cells[c])]
        for r in range(rounds)
        for j, c in enumerate(order)
        if r < len(cells[c])
    ]
    return sequence[:k]


def dose_label(dose: float) -> str:
    return f"dose {dose:g}"


def run_noise(
    policies: dict[str, CheckpointPolicy],
    rms: dict[str, float],
    variants: list[Variant],
    doses: tuple[float, ...],
    pool: EnvPool,
    replan: int = REPLAN,
    echo: Any = print,
) -> pd.DataFrame:
    """Every (variant, policy, dose) episode; one row each (EPISODE_COLUMNS)."""
    records = []
    for k, variant in enumerate(variants):
        env = pool.get(variant.task)  # variants outermost: each scene is built once for all runs
        for name, policy in policies.items():
            outcomes = []
            for dose in doses:
                noisy = StateNoisePolicy(policy, dose, rms[name])
                out = run_episode(env, noisy, variant, replan=replan)
                outcomes.append("E" if out.error else "S" if out.success else "F")
                records.append(
                    {
                        "policy": name,
                        "dose": float(dose),
                        "variant_id": variant.id,
                        "task": variant.task,
                        "category": variant.category,
                        "level": variant.level,
                        "seed": variant.seed,
                        "success": out.success,
                        "steps": out.steps,
                        "error": out.error,
                    }
                )
            echo(f"noise [{k + 1}/{len(variants)}] {variant.id} {name}: {''.join(outcomes)}")
    return pd.DataFrame(records, columns=list(EPISODE_COLUMNS))


def noise_rows(
    episodes: pd.DataFrame, rms: dict[str, float], doses: tuple[float, ...], rms_samples: int
) -> list[dict]:
    """Success per dose and category (and over all), the drop at the largest dose, the RMS."""
    rows = []
    lo, hi = min(doses), max(doses)
    for name, own in episodes.groupby("policy", sort=False):
        errors = int(own["error"].notna().sum())
        note = f"{errors} episodes ended in an error (left out)" if errors else ""
        rows.append(row("noise", name, "state_rms", rms[name], rms_samples, note=note))
        valid = own[own["error"].isna()].assign(success=lambda d: d["success"].astype(float))
        groups = [("all", valid), *valid.groupby("category", sort=False)]
        for category, part in groups:
            rate = part.groupby("dose")["success"].agg(["mean", "size"])
            for dose in doses:
                value, n = (
                    (rate.loc[dose, "mean"], rate.loc[dose, "size"])
                    if dose in rate.index
                    else (np.nan, 0)
                )
                rows.append(
                    row("noise", name, "success_rate", value, n, category, dose_label(dose))
                )
            if lo in rate.index and hi in rate.index and hi > lo:
                drop = 100.0 * (rate.loc[lo, "mean"] - rate.loc[hi, "mean"])
                n = int(min(rate.loc[lo, "size"], rate.loc[hi, "size"]))
                rows.append(row("noise", name, "drop_points", drop, n, category, dose_label(hi)))
    return rows
