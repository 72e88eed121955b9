"""What a results store holds, one line per run: `perturbation-suite runs --results DIR`.

Like `wandb runs` or `mlflow runs list`: the row (the run's name in the grid), its training
seed, run id, the commit that evaluated it, its status, episodes and errors, success in-domain
and Total (every perturbed variant), the host classes its policy was trained and its episodes
evaluated on (bench/store_hosts.py; `unknown` for a run stored before hosts were, `-` for an
untrained policy), and when it was created. Success rates are over the episodes that did not
end in an error.
"""

from __future__ import annotations

import json
import os
from typing import Any

from bench.core.vocabulary import IN_DOMAIN

COLUMNS = ("row", "seed", "run_id", "commit", "status", "episodes", "errors", "in_domain",
           "total", "train_host", "eval_host", "hosts", "created")  # fmt: skip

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
    (`seed` None for an untrained reference, a rate None where there is no valid episode;
    `train_host` and `eval_host` in words, `hosts` per role the classes, or `unknown` /
    `untrained`)."""
    from bench import store_hosts
    from bench.store import Store

    store = Store(results_dir, create=False)
    try:
        runs = store.runs_df()
        counts = store.query_df(_COUNTS, (IN_DOMAIN, IN_DOMAIN)).set_index("run_id")
        roles, classes = store.run_hosts()
    finally:
        store.close()
    out = []
    for run in runs.itertuples(index=False):
        config = json.loads(run.config_json)
        tally = counts.loc[run.run_id] if run.run_id in counts.index else None
        ids = {r: store_hosts.role_hosts(roles, run.run_id, r) for r in store_hosts.ROLES}
        out.append({
            "row": config.get("row") or run.name, "seed": config.get("seed"),
            "run_id": run.run_id, "commit": run.code_version, "status": run.status,
            "episodes": 0 if tally is None else int(tally["episodes"]),
            "errors": 0 if tally is None else int(tally["errors"]),
            "in_domain": _rate(tally, "in_domain"), "total": _rate(tally, "total"),
            "train_host": store_hosts.summary(ids["train"], classes),
            "eval_host": store_hosts.summary(ids["eval"], classes),
            "hosts": {role: [classes.get(h, h) for h in hs] for role, hs in ids.items()},
            "created": run.created_at,
        })  # fmt: skip
    return out


def _rate(tally: Any, column: str) -> float | None:
    if tally is None or tally[column] is None or tally[column] != tally[column]:  # NaN: none
        return None
    return round(float(tally[column]), 4)


def runs_table(runs: list[dict[str, Any]]) -> str:
    """The runs as an aligned text table (rates in %, `-` where there is none), the host
    columns by class id, with a line per class under the table saying what it is."""
    header = ["row", "seed", "run id", "commit", "status", "episodes", "errors", "in-domain %",
              "Total %", "trained on", "evaluated on", "created"]  # fmt: skip
    lines = [header] + [
        [str(r["row"]), "-" if r["seed"] is None else str(r["seed"]), r["run_id"][:12],
         str(r["commit"] or "-"), r["status"], str(r["episodes"]), str(r["errors"]),
         _percent(r["in_domain"]), _percent(r["total"]), _host_cell(r["hosts"]["train"]),
         _host_cell(r["hosts"]["eval"]), r["created"][:19]]
        for r in runs
    ]  # fmt: skip
    widths = [max(len(line[i]) for line in lines) for i in range(len(header))]
    table = ["  ".join(c.ljust(w) for c, w in zip(line, widths, strict=True)).rstrip()
             for line in lines]  # fmt: skip
    return "\n".join(table + _host_legend(runs))


def _host_cell(hosts: list[Any]) -> str:
    """A role's hosts by id: `412a565eae63`, `unknown`, `-` (untrained), `mixed (2)`."""
    from bench.core.host import UNTRAINED

    if len(hosts) > 1:
        return f"mixed ({len(hosts)})"
    host = hosts[0]
    if isinstance(host, dict):
        return str(host.get("id"))
    return "-" if host == UNTRAINED else str(host)


def _host_legend(runs: list[dict[str, Any]]) -> list[str]:
    """`host 412a565eae63: AuthenticAMD 26/2 ...` for every class the runs name."""
    from bench.core.host import host_label

    seen: dict[str, dict[str, Any]] = {}
    for run in runs:
        for hosts in run["hosts"].values():
            for host in hosts:
                if isinstance(host, dict):
                    seen.setdefault(str(host.get("id")), host)
    return [""] * bool(seen) + [f"host {h}: {host_label(c)}" for h, c in seen.items()]


def _percent(rate: float | None) -> str:
    return "-" if rate is None else f"{100 * rate:.1f}"
