"""An evaluation's figures for the trackers: read from the results store once it has finished.

The evaluation itself is left as it is (its code versions the evaluation jobs); the command or
grid job that ran it logs the stored run afterwards, so the logged figures are exactly the
store's.
"""

from __future__ import annotations

import os
from typing import Any

from bench.tracking import TrackingOptions, open_tracker


def evaluation_metrics(info: dict[str, Any]) -> dict[str, float]:
    """Success rates of an `eval_info` summary (`bench.store.eval_info`) as scalar tags:
    `success/in_domain`, `success/total` (every perturbed variant), `success/clean` (their clean
    twins), `success/<category>` and `success/<category>/L<level>` (perturbed arm),
    `clean/<category>`, and the episode and error counts."""
    overall = info["overall"]
    out: dict[str, float] = {}
    for key, tag in (("in_domain", "in_domain"), ("perturbed", "total"), ("clean", "clean")):
        rate = overall[key]["success_rate"]
        if rate is not None:
            out[f"success/{tag}"] = float(rate)
    for group in info["per_group"]:
        name, rate = group["group"], group["success_rate"]
        if rate is None or name.startswith("in_domain"):
            continue
        prefix = "success" if group["arm"] == "perturbed" else "clean"
        if "/" in name and prefix == "clean":
            continue  # the clean twins per level add little beside their category
        out[f"{prefix}/{name}"] = float(rate)
    out["episodes/total"] = float(overall["all"]["n_episodes"])
    out["episodes/errors"] = float(overall["all"]["n_errors"])
    return out


def log_evaluation(
    options: TrackingOptions, results_dir: str | os.PathLike[str], run_id: str
) -> dict[str, float]:
    """Logs the stored run's success rates as scalars and the row's switches as
    hyperparameters (the run id goes to the W&B config, not into the HParams columns); returns
    the logged figures."""
    from bench.store import Store, eval_info

    store = Store(results_dir, create=False)
    try:
        info = eval_info(store, run_id)
    finally:
        store.close()
    metrics = evaluation_metrics(info)
    config = {**info["run"]["config"], "run_id": run_id, "policy": info["run"]["policy"]}
    tracker = open_tracker(options, config)
    try:
        tracker.log_summary(options.hparams, metrics, options.step)
    finally:
        tracker.close()
    return metrics
