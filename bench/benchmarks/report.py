"""Speed benchmark of the ablation table: build it over a store of synthetic episodes.

The synthetic store looks like a real one: runs named after the report's ablation rows (plus the
Fast-WAM baseline and the scripted oracle), in-domain episodes per task, and perturbed episodes
with their clean twins in seven categories at five levels; about 1 % of the episodes end in an
error. Rows are written with executemany in one transaction per run.
"""

from __future__ import annotations

import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from bench.core.errors import UserError
from bench.core.vocabulary import CATEGORIES, IN_DOMAIN
from bench.report.reference import ROW_ORDER

if TYPE_CHECKING:
    # Imported where used: `benchmark table --help` reads TableBenchmarkArgs' defaults, and the
    # CLI's parser must not pay for numpy, pandas, scipy or matplotlib.
    import numpy as np

    from bench.store import EpisodeRecord, Store

AXES = {
    "default": "default",
    "teacher_none": "teacher",
    "teacher_vggt": "teacher",
    "teacher_dinov2": "teacher",
    "states_16": "state_capacity",
    "states_64": "state_capacity",
    "states_128": "state_capacity",
    "layer_1": "extraction_layer",
    "layer_30": "extraction_layer",
    "present_only": "future_target",
    "near_future_only": "future_target",
    "delta_only": "state_loss",
    "absolute_only": "state_loss",
    "detach_video": "gradient",
    "no_video_loss": "objective",
    "jepa_dense": "interface",
    "fast_wam": "baseline",
    "oracle": "reference",
}
TASKS = ("PickCube-v1", "PushCube-v1", "StackCube-v1", "PullCube-v1")
LEVELS = 5
IN_DOMAIN_FRACTION = 0.1  # share of a run's rows that are in-domain episodes
ERROR_RATE = 0.01


@dataclass
class TableBenchmarkArgs:
    """Arguments of `perturbation-suite benchmark table`."""

    rows: int = 1_000_000
    """Synthetic episode rows in the temporary store (over all runs and both arms)."""
    runs: int = 18
    """Runs (table rows) the episodes are spread over; at most 18 named rows, then numbered."""
    seed: int = 0
    """Seed of the synthetic outcomes."""
    write: bool = False
    """Also time write_table (Markdown, CSV, LaTeX and the three PNG plots)."""
    seeds: int = 1
    """Training seeds per table row: each row is that many runs (its name, `seed` in the config),
    so the seed-level statistics are timed too; the rows are spread over every run."""


def _run_names(n: int) -> list[str]:
    names = [*ROW_ORDER, "oracle"]
    return names[:n] + [f"extra_{i}" for i in range(max(0, n - len(names)))]


def _variants(rows: int) -> list[tuple[str, str, str, str, int, int, float]]:
    """(variant_id, arm, task, category, level, seed, difficulty) of `rows` episodes: in-domain
    episodes first, then perturbed episodes each followed by its clean twin."""
    n_twins = (rows - int(rows * IN_DOMAIN_FRACTION)) // 2
    n_in = rows - 2 * n_twins  # exactly `rows` episodes
    out = []
    for i in range(n_in):
        task = TASKS[i % len(TASKS)]
        out.append((f"{task}/{IN_DOMAIN}/L0/{i:06d}", "perturbed", task, IN_DOMAIN, 0, i, 1.0))
    for i in range(n_twins):
        task, category = TASKS[i % len(TASKS)], CATEGORIES[(i // len(TASKS)) % len(CATEGORIES)]
        level = 1 + (i // (len(TASKS) * len(CATEGORIES))) % LEVELS
        vid = f"{task}/{category}/L{level}/{i:06d}"
        out.append((vid, "perturbed", task, category, level, i, 1 - 0.1 * level))
        out.append((vid, "clean", task, category, level, i, 1.0))
    return out


def _records(rng: np.random.Generator, rows: int, skill: float) -> list[EpisodeRecord]:
    """`rows` synthetic episodes of one run whose success probability is skill x difficulty."""
    import numpy as np

    from bench.store import EpisodeRecord

    variants = _variants(rows)
    difficulty = np.array([v[-1] for v in variants])
    success = rng.random(len(variants)) < skill * difficulty
    errored = rng.random(len(variants)) < ERROR_RATE
    return [
        EpisodeRecord(*v[:-1], None, 0, 0.0, "synthetic error")
        if err
        else EpisodeRecord(*v[:-1], bool(ok), 50, 1.0)
        for v, ok, err in zip(variants, success.tolist(), errored.tolist(), strict=True)
    ]


def fill_synthetic_store(store: Store, rows: int, runs: int, seed: int = 0, seeds: int = 1) -> int:
    """Writes about `rows` synthetic episodes over `runs` table rows of `seeds` runs each (one
    per training seed, the seeds' skills scattered about the row's); returns the rows written."""
    import numpy as np

    rng = np.random.default_rng(seed)
    written, total = 0, runs * seeds
    for i, name in enumerate(_run_names(runs)):
        skill = rng.uniform(0.3, 0.95)
        for s in range(seeds):
            config = {"name": name, "axis": AXES.get(name, "other"), "synthetic": True}
            if seeds > 1:
                config["seed"] = s  # as the grid records a training seed
            run_id = store.ensure_run(name, config, "synthetic", None, "synthetic-suite")
            j = i * seeds + s
            per_run = rows // total + (1 if j < rows % total else 0)
            # One seed keeps the outcomes (and so the timings) of the benchmark before seeds.
            seed_skill = (
                skill if seeds == 1 else float(np.clip(skill + rng.normal(0, 0.05), 0.05, 1))
            )
            written += store.record_episodes(run_id, _records(rng, per_run, seed_skill))
    return written


def benchmark_table(args: TableBenchmarkArgs) -> dict[str, float]:
    """Fills a temporary store and times build_table (and write_table); returns the figures."""
    from bench.report.output import write_table
    from bench.report.table import build_table
    from bench.store import Store

    if args.rows < 1 or args.runs < 1 or args.seeds < 1:
        raise UserError(
            f"--rows, --runs and --seeds must be positive, got {args.rows}, {args.runs} and "
            f"{args.seeds}"
        )
    with tempfile.TemporaryDirectory(prefix="arps-table-bench-") as tmp:
        store = Store(tmp)
        t0 = time.perf_counter()
        written = fill_synthetic_store(store, args.rows, args.runs, args.seed, args.seeds)
        t1, cpu1 = time.perf_counter(), time.process_time()
        table = build_table(store)
        t2, cpu2 = time.perf_counter(), time.process_time()
        figures = {
            "rows": float(written),
            "runs": float(len(table.runs)),
            "table_rows": float(len(table.rows)),
            "generate_s": t1 - t0,
            "build_s": t2 - t1,
            "build_cpu_s": cpu2 - cpu1,
        }
        if args.write:
            write_table(table, Path(tmp) / "out", reference=True)
            figures["write_s"] = time.perf_counter() - t2
        store.close()
    return figures
