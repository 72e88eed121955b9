"""A results store with known outcomes per training seed, for the tests of the ablation table.

`fill_seeds` writes one run per (row, seed) the way the grid does (the run is named after its row,
its config records `axis` and `seed`), with the episodes given as outcome strings: "1" success,
"0" failure, "E" error. Variant i of a cell has id `<task>/<category>/L<level>/<i:03d>` and
episode seed i, so runs of different rows and seeds pair up episode by episode.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

from bench.store import EpisodeRecord, Store

Cell = tuple[str, str, int, str]  # (task, category, level, arm)
SeedOutcomes = Mapping[int | None, Mapping[Cell, str]]  # training seed -> cell -> outcomes


def records(cells: Mapping[Cell, str]) -> list[EpisodeRecord]:
    """The episode records of one run from its outcome strings."""
    out = []
    for (task, category, level, arm), outcomes in cells.items():
        for i, o in enumerate(outcomes):
            success, error = (None, "boom") if o == "E" else (o == "1", None)
            vid = f"{task}/{category}/L{level}/{i:03d}"
            out.append(EpisodeRecord(vid, arm, task, category, level, i, success, 5, 0.1, error))
    return out


def fill_seeds(
    store: Store,
    rows: Mapping[str, tuple[str, SeedOutcomes]],
    suite: str = "suite-s",
    suite_path: str | Path | None = None,
    code_version: str = "commit-a",
    extra_config: Mapping[str, object] | None = None,
) -> dict[tuple[str, int | None], str]:
    """Writes every (row, seed) of `rows` (row name -> (axis, seed -> cells)) as a finished run;
    returns their run ids. A seed of None is a run without a training seed (an untrained
    reference). `extra_config` is added to every run's config (a changed config is a new run)."""
    ids = {}
    for name, (axis, seeds) in rows.items():
        for seed, cells in seeds.items():
            config = {"axis": axis, "row": name, "seed": seed, **(extra_config or {})}
            run_id = store.ensure_run(name, config, "expert", suite_path, suite, code_version)
            store.record_episodes(run_id, records(cells))
            store.set_status(run_id, "done")
            ids[(name, seed)] = run_id
    return ids


def rate_string(k: int, n: int) -> str:
    """n outcomes of which the first k are successes."""
    return "1" * k + "0" * (n - k)


def in_domain(rates: Mapping[int | None, tuple[int, int]], task: str = "A") -> SeedOutcomes:
    """Per seed, one in-domain cell of task `task` with k successes of n: seed -> (k, n)."""
    return {seed: {(task, "in_domain", 0, "perturbed"): rate_string(k, n)}
            for seed, (k, n) in rates.items()}  # fmt: skip
