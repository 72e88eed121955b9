"""What a results store holds, one line per run: `perturbation-suite runs --results DIR`.

Like `wandb runs` or `mlflow runs list`: the row (the run's name in the grid), its training
seed, run id, the commit that evaluated it, its status, episodes and errors, success in-domain
and Total (every perturbed variant), and when it was created. Success rates are over the
episodes that did not end in an error.
"""

from __future__ import annotations

import json
import os
from typing import Any

from bench.core.vocabulary import IN_DOMAIN

COLUMNS = ("row", "seed", "run_id", "commit", "status", "episodes", "errors", "in_domain",
           "total", "created")  # fmt: skip

_COUNTS = """
SELECT run_id,
       COUNT(*) AS episodes,
       COUNT(*) - COUNT(success) AS errors,
       AVG(CASE WHEN category = ? THEN success END) AS in_domain,
       AVG(CASE WHEN category != ? AND arm = 'perturbed' THEN success END) AS total
FROM episodes GROUP BY run_id
"""


def list_runs(results_dir: str | os.PathLike[str]) -> list[dict[str, Any]]:
    """Every run of the store at `results_dir`, oldest first, as dicts with COLUMNS' keys
    (`seed` None for an untrained reference, a rate None where there is no valid episode)."""
    from bench.store import Store

    store = Store(results_dir, create=False)
    try:
        runs = store.runs_df()
        counts = store.query_df(_COUNTS, (IN_DOMAIN, IN_DOMAIN)).set_index("run_id")
    finally:
        store.close()
    out = []
    for run in runs.itertuples(index=False):
        config = json.loads(run.config_json)
        tally = counts.loc[run.run_id] if run.run_id in counts.index else None
        out.append({
            "row": config.get("row") or run.name, "seed": config.get("seed"),
            "run_id": run.run_id, "commit": run.code_version, "status": run.status,
            "episodes": 0 if tally is None else int(tally["episodes"]),
            "errors": 0 if tally is None else int(tally["errors"]),
            "in_domain": _rate(tally, "in_domain"), "total": _rate(tally, "total"),
            "created": run.created_at,
        })  # fmt: skip
    return out


def _rate(tally: Any, column: str) -> float | None:
    if tally is None or tally[column] is None or tally[column] != tally[column]:  # NaN: none
        return None
    return round(float(tally[column]), 4)


def runs_table(runs: list[dict[str, Any]]) -> str:
    """The runs as an aligned text table (rates in %, `-` where there is none)."""
    header = ["row", "seed", "run id", "commit", "status", "episodes", "errors", "in-domain %",
              "Total %", "created"]  # fmt: skip
    lines = [header] + [
        [str(r["row"]), "-" if r["seed"] is None else str(r["seed"]), r["run_id"][:12],
         str(r["commit"] or "-"), r["status"], str(r["episodes"]), str(r["errors"]),
         _percent(r["in_domain"]), _percent(r["total"]), r["created"][:19]]
        for r in runs
    ]  # fmt: skip
    widths = [max(len(line[i]) for line in lines) for i in range(len(header))]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(line, widths, strict=True)).rstrip()
                     for line in lines)  # fmt: skip


def _percent(rate: float | None) -> str:
    return "-" if rate is None else f"{100 * rate:.1f}"
