"""The state-analysis table (tidy rows; Markdown pivots and CSV) and its PNG plots.

One row per (analysis, policy, category, condition, metric). In the Markdown file every metric is
a pivot with one column per policy; the CSV keeps the tidy rows. Files are written to temporary
names and renamed, so a killed run never leaves a half-written table.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # headless: plots are files
import matplotlib.pyplot as plt  # noqa: E402
import pandas as pd  # noqa: E402

from bench.core.files import atomic_write_text
from bench.report.plots import save_figure  # noqa: E402

COLUMNS = ("analysis", "policy", "category", "condition", "metric", "value", "n", "note")
TITLES = {
    ("neighbours", "trajectory_cosine"): "Future-behaviour neighbours: centred trajectory cosine",
    ("invariance", "normalised_distance"): "Invariance: clean-vs-perturbed state distance / "
    "between-scene distance",
    ("invariance", "between_scene_distance"): "Invariance: mean cosine distance between scenes",
    ("invariance", "normalised_chunk_distance"): "Invariance: clean-vs-perturbed action chunk "
    "RMS difference / between-scene difference (same noise)",
    ("invariance", "between_scene_chunk_distance"): "Invariance: mean RMS difference between the "
    "chunks of different scenes",
    ("invariance", "normalised_video_distance"): "Invariance: clean-vs-perturbed distance of the "
    "video expert's H_t (the interface's input) / between-scene distance",
    ("invariance", "between_scene_video_distance"): "Invariance: mean cosine distance between the "
    "H_t of different scenes",
    ("invariance", "success_change_points"): "Invariance: stored success change, perturbed - "
    "clean arm (points)",
    ("noise", "state_rms"): "State noise: state RMS (noise scale of dose 1)",
    ("noise", "success_rate"): "State noise: closed-loop success rate per dose",
    ("noise", "drop_points"): "State noise: success drop, smallest to largest dose (points)",
}


def row(
    analysis: str,
    policy: str,
    metric: str,
    value: float,
    n: int,
    category: str = "",
    condition: str = "",
    note: str = "",
) -> dict[str, Any]:
    """One tidy row of the table."""
    return {
        "analysis": analysis,
        "policy": policy,
        "category": category,
        "condition": condition,
        "metric": metric,
        "value": float(value),
        "n": int(n),
        "note": note,
    }


def markdown(df: pd.DataFrame, header: list[str]) -> str:
    """Every (analysis, metric) as a pivot table, policies as columns, then the notes."""
    lines = ["# State analyses", "", *header, ""]
    for (analysis, metric), part in df.groupby(["analysis", "metric"], sort=False):
        lines += [f"## {TITLES.get((analysis, metric), f'{analysis}: {metric}')}", ""]
        policies = list(dict.fromkeys(part["policy"]))
        keys = list(dict.fromkeys(zip(part["category"], part["condition"], strict=True)))
        cells = {(r.category, r.condition, r.policy): r for r in part.itertuples()}
        lines.append("| category | condition | " + " | ".join(policies) + " |")
        lines.append("|---|---|" + "---|" * len(policies))
        for category, condition in keys:
            values = [_cell(cells.get((category, condition, p))) for p in policies]
            lines.append(f"| {category} | {condition} | " + " | ".join(values) + " |")
        lines.append("")
    notes = sorted({(r.policy, r.note) for r in df.itertuples() if r.note})
    if notes:
        lines += ["## Notes", ""] + [f"- {policy}: {note}" for policy, note in notes] + [""]
    return "\n".join(lines)


def _cell(r: Any) -> str:
    if r is None or math.isnan(r.value):
        return ""
    return f"{r.value:.4g} (n={r.n})"


def write_csv(path: Path, df: pd.DataFrame) -> Path:
    return atomic_write_text(path, df.to_csv(index=False))


def plot_neighbours(df: pd.DataFrame, path: Path) -> Path:
    """One bar per policy, the random baselines as horizontal lines."""
    part = df[(df["analysis"] == "neighbours") & (df["metric"] == "trajectory_cosine")]
    bars = part[~part["policy"].isin(("random_states", "random_neighbour"))]
    fig, ax = plt.subplots(figsize=(max(4.0, 1.2 * len(bars) + 2), 3.8))
    ax.bar(bars["policy"], bars["value"], color="tab:blue")
    for name, style in (("random_states", "--"), ("random_neighbour", ":")):
        for value in part.loc[part["policy"] == name, "value"]:
            ax.axhline(value, color="grey", linestyle=style, label=f"{name} ({value:.2f})")
    ax.set_ylim(min(-0.2, float(part["value"].min()) - 0.05), 1.0)
    ax.set_ylabel("trajectory cosine of the nearest state")
    ax.set_title("Future-behaviour neighbours")
    ax.legend(fontsize="small")
    return save_figure(fig, path)


def plot_invariance(df: pd.DataFrame, path: Path) -> Path:
    """Grouped bars per level / corruption, one bar per policy: the normalised state distance,
    and below it those of the video expert's H_t and of the action chunk when the table has
    them."""
    inv = df[(df["analysis"] == "invariance") & (df["condition"] != "mean")]
    panels = [(m, y) for m, y in (
        ("normalised_distance", "state distance / between-scene"),
        ("normalised_video_distance", "H_t distance / between-scene"),
        ("normalised_chunk_distance", "chunk distance / between-scene"),
    ) if (inv["metric"] == m).any()]  # fmt: skip
    labels = list(dict.fromkeys(
        inv.loc[inv["metric"] == panels[0][0], "category"]
        + " " + inv.loc[inv["metric"] == panels[0][0], "condition"]
    ))  # fmt: skip
    policies = list(dict.fromkeys(inv["policy"]))
    width = 0.8 / max(1, len(policies))
    fig, axes = plt.subplots(
        len(panels), 1, squeeze=False, sharex=True,
        figsize=(max(6.0, 0.5 * len(labels) * max(1, len(policies))), 3.4 * len(panels) + 0.8),
    )  # fmt: skip
    for ax, (metric, ylabel) in zip(axes[:, 0], panels, strict=True):
        part = inv[inv["metric"] == metric]
        for i, policy in enumerate(policies):
            own = part[part["policy"] == policy]
            values = dict(zip(own["category"] + " " + own["condition"], own["value"], strict=True))
            xs = [k - 0.4 + (i + 0.5) * width for k in range(len(labels))]
            ax.bar(xs, [values.get(label, math.nan) for label in labels], width, label=policy)
        ax.axhline(1.0, color="grey", linestyle="--", label="between-scene distance")
        ax.set_ylabel(ylabel)
    axes[-1, 0].set_xticks(range(len(labels)), labels, rotation=60, ha="right", fontsize="small")
    axes[0, 0].set_title("Invariance of the state and the action chunk to re-rendering")
    axes[0, 0].legend(fontsize="small")
    return save_figure(fig, path)


def plot_noise(df: pd.DataFrame, path: Path) -> Path:
    """Success rate against the noise dose, one line per policy (all variants of the set)."""
    part = df[
        (df["analysis"] == "noise") & (df["metric"] == "success_rate") & (df["category"] == "all")
    ]
    fig, ax = plt.subplots(figsize=(5.0, 3.8))
    for policy, own in part.groupby("policy", sort=False):
        doses = [float(c.split()[1]) for c in own["condition"]]
        ax.plot(doses, 100 * own["value"], marker="o", label=policy)
    ax.set_xlabel("noise dose (x state RMS)")
    ax.set_ylabel("success (%)")
    ax.set_ylim(-5, 105)
    ax.set_title("Closed-loop success under state noise")
    ax.legend(fontsize="small")
    return save_figure(fig, path)
