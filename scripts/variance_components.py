"""Where episodes buy power: how the between-seed variance of a row's success rate splits into
evaluation noise and training variance, from a results store, and what more perturbed variants
per seed would buy.

    python scripts/variance_components.py results/arps-ablations-quick [more folders]
        [--train-min 10] [--eval-min-per-episode 0.0053] [--min-seeds 3]
    python scripts/variance_components.py --reevaluated STORE_DIR

`--reevaluated` reads a store of checkpoints evaluated again on more variants per level with
`eval --name ROW_s<seed> --no-clean-arm` (one run per training seed): it prints the components
over all their perturbed variants and over the first five per level (the variants of a suite
with `variants_per_level: 5`, whose ids and seeds the larger suite repeats).

Every seed of a row is evaluated on the same episodes (variant, arm, episode seed), so a row's
outcomes form a seeds x episodes matrix Y. A two-way random-effects model without replication,
y[s, e] = mu + a[s] + b[e] + r[s, e], gives the variance of one seed's rate over n episodes as
var(a) + var(r) / n: the training component var(a) (seeds differ as policies) and the evaluation
component var(r) / n (which episodes this policy happens to solve beyond their difficulty b, the
part that more episodes average away). The residual mean square of Y estimates var(r); the
variance of the seeds' rates minus it over n estimates var(a) (method of moments). The binomial
p (1 - p) / (n - 1) of the seed-spread section is printed beside it: it also counts var(b), the
episodes' own difficulty, which does not vary between seeds on fixed episodes, so it overstates
the evaluation component.

With the components pooled over the rows (weighted by their seeds' degrees of freedom), the SD
of one seed's Total at V perturbed variants is sqrt(var(a) + var(r) / V); Welch's detectable
difference at k v k seeds follows (bench.report.inference), and a seed's cost is its training
plus 2 V + in-domain episodes of evaluation (each perturbed variant has a clean twin). The
detectable difference at a fixed CPU budget scales as d_k * sqrt(cost per seed), printed per
variants-per-level.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.stats import chi2

from bench.report.inference import welch_detectable_difference
from bench.report.selection import select_runs
from bench.store import Store

LEVELS_TIMES_CATEGORIES = 14  # quick_push: 7 categories x 2 levels
IN_DOMAIN = 50  # in-domain episodes per seed in quick_push


def outcome_matrices(folder: Path, min_seeds: int) -> dict[tuple[str, str], np.ndarray]:
    """(row, measure) -> seeds x episodes 0/1 matrix of the episodes every seed has without an
    error; measure is `total` (perturbed arm) or `in-domain`."""
    store = Store(folder, create=False)
    try:
        runs = select_runs(store).runs
        runs = runs[runs["seed"].map(lambda s: s is not None and s == s)]
        episodes = store.episodes_df(list(runs["run_id"]))
    finally:
        store.close()
    seeds = runs[["run_id", "name", "seed"]].rename(columns={"seed": "train_seed"})
    episodes = episodes.merge(seeds, on="run_id")
    perturbed = np.where(episodes["arm"] == "perturbed", "total", "clean")
    episodes["measure"] = np.where(episodes["category"] == "in_domain", "in-domain", perturbed)
    out = {}
    for (name, measure), part in episodes[episodes["measure"] != "clean"].groupby(
        ["name", "measure"]
    ):
        wide = part.pivot_table(index="train_seed", columns=["variant_id", "arm", "seed"],
                                values="success",
                                aggfunc="first").astype(float)  # fmt: skip
        wide = wide.dropna(axis=1)  # an episode that errored for any seed is left out
        if len(wide) >= min_seeds and wide.shape[1] >= 2:
            out[(name, measure)] = wide.to_numpy()
    return out


def components(y: np.ndarray) -> dict[str, float]:
    """The two-way moments of one seeds x episodes matrix (variances of a seed's rate)."""
    k, n = y.shape
    rates = y.mean(axis=1)
    s2 = float(rates.var(ddof=1))
    resid = y - rates[:, None] - y.mean(axis=0)[None, :] + y.mean()
    ms_r = float((resid**2).sum() / ((k - 1) * (n - 1)))
    binomial = float(np.mean(rates * (1 - rates) / (n - 1)))
    return {"seeds": k, "episodes": n, "mean": float(rates.mean()), "s2": s2,
            "evaluation": ms_r / n, "training": s2 - ms_r / n, "binomial": binomial,
            "ms_r": ms_r}  # fmt: skip


def pooled(lines: pd.DataFrame) -> dict[str, float]:
    """Components pooled over rows, weighted by seeds - 1."""
    w = lines["seeds"] - 1
    return {c: float((w * lines[c]).sum() / w.sum()) for c in ("s2", "evaluation", "training",
                                                               "binomial", "ms_r")}  # fmt: skip


def design_table(var_a: float, var_r: float, train_min: float, eval_min: float) -> pd.DataFrame:
    """Per variants-per-level: the SD of one seed's Total, Welch's detectable difference at 3 v 3
    and 6 v 6 seeds, the CPU minutes of one seed and the budget-scaled detectable difference."""
    lines = []
    for per_level in (5, 10, 20, 40, 80):
        v = per_level * LEVELS_TIMES_CATEGORIES
        sd = float(np.sqrt(max(var_a, 0.0) + var_r / v))
        cost = train_min + eval_min * (2 * v + IN_DOMAIN)
        d3 = welch_detectable_difference(sd, 3, sd, 3)
        d6 = welch_detectable_difference(sd, 6, sd, 6)
        lines.append({"variants/level": per_level, "perturbed": v, "SD/seed (pp)": 100 * sd,
                      "d 3v3 (pp)": 100 * d3, "d 6v6 (pp)": 100 * d6, "CPU min/seed": cost,
                      "d 3v3 x sqrt(cost)": 100 * d3 * np.sqrt(cost)})  # fmt: skip
    out = pd.DataFrame(lines)
    out["relative"] = out["d 3v3 x sqrt(cost)"] / out["d 3v3 x sqrt(cost)"].iloc[0]
    return out.round(3)


def reevaluated(folder: Path) -> int:
    """The components of checkpoints evaluated again on more variants (runs named ROW_s<seed>),
    over every perturbed variant and over the first five per level."""
    store = Store(folder, create=False)
    try:
        runs = store.runs_df()
        episodes = store.episodes_df(list(runs["run_id"]))
    finally:
        store.close()
    episodes = episodes.merge(runs[["run_id", "name"]], on="run_id")
    episodes = episodes[(episodes["arm"] == "perturbed") & (episodes["category"] != "in_domain")
                        & episodes["error"].isna()]
    index = episodes["variant_id"].str.rsplit("/", n=1).str[-1].astype(int)
    for label, part in (("every variant", episodes), ("first 5 per level", episodes[index < 5])):
        wide = part.pivot_table(index="name", columns=["variant_id", "seed"], values="success",
                                aggfunc="first").astype(float).dropna(axis=1)  # fmt: skip
        c = components(wide.to_numpy())
        rates = ", ".join(f"{n} {100 * r:.1f}" for n, r in wide.mean(axis=1).items())
        print(f"{label}: {c['seeds']} checkpoints x {c['episodes']} episodes; Total per "
              f"checkpoint {rates}; SD seeds {100 * np.sqrt(c['s2']):.2f}, evaluation "
              f"{100 * np.sqrt(c['evaluation']):.2f}, training variance "
              f"{1e4 * c['training']:+.2f} pp^2, binomial {100 * np.sqrt(c['binomial']):.2f}")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("folders", nargs="*", type=Path)
    parser.add_argument("--reevaluated", type=Path, metavar="STORE_DIR",
                        help="a store of checkpoints evaluated again on more variants per level")
    parser.add_argument("--min-seeds", type=int, default=3)
    parser.add_argument("--train-min", type=float, default=10.0,
                        help="CPU minutes of one training (default 10)")
    parser.add_argument("--eval-min-per-episode", type=float, default=1.0 / 190,
                        help="CPU minutes of one evaluated episode (default 1 min / 190)")
    args = parser.parse_args(argv)
    if args.reevaluated:
        return reevaluated(args.reevaluated)
    lines = []
    for folder in args.folders:
        for (name, measure), y in outcome_matrices(folder, args.min_seeds).items():
            lines.append({"folder": folder.name, "row": name, "measure": measure, **components(y)})
    frame = pd.DataFrame(lines)
    pd.set_option("display.width", 200)
    for measure, part in frame.groupby("measure"):
        shown = part.drop(columns=["measure", "ms_r"]).copy()
        for c in ("s2", "evaluation", "training", "binomial"):
            shown[c] = (100 * np.sqrt(shown[c].clip(lower=0))).round(2)  # as SDs in points
        print(f"\n## {measure}: per row, SDs of one seed's rate in points (training: clipped at 0)")
        print(shown.rename(columns={"s2": "SD seeds"}).to_string(index=False))
        p = pooled(part)
        share = p["evaluation"] / p["s2"] if p["s2"] > 0 else float("nan")
        print(f"pooled over {len(part)} rows ({int((part['seeds'] - 1).sum())} df): SD seeds "
              f"{100 * np.sqrt(p['s2']):.2f}, evaluation {100 * np.sqrt(p['evaluation']):.2f}, "
              f"training {100 * np.sqrt(max(p['training'], 0)):.2f} (variance "
              f"{1e4 * p['training']:+.2f} pp^2), binomial {100 * np.sqrt(p['binomial']):.2f}; "
              f"evaluation share of the between-seed variance {share:.2f}")
        df = int((part["seeds"] - 1).sum())
        low, high = (p["s2"] * df / chi2.ppf(q, df) - p["evaluation"] for q in (0.975, 0.025))
        print(f"training variance, 95 % interval from the pooled seed variance (chi-square, {df} "
              f"df): [{1e4 * low:+.2f}, {1e4 * high:+.2f}] pp^2")
        if measure == "total":
            for label, var_a in (("estimate", p["training"]), ("interval low", low),
                                 ("interval high", high)):  # fmt: skip
                print(f"\n## Total at more variants per level, training variance at its {label} "
                      f"({1e4 * max(var_a, 0):.2f} pp^2)")
                print(design_table(var_a, p["ms_r"], args.train_min,
                                   args.eval_min_per_episode).to_string(index=False))  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
