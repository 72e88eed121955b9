"""PNG plots of the ablation table: success per category with Wilson whiskers, and success against
perturbation level per category. Rendered with matplotlib's Agg backend (no display needed)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING

import matplotlib

matplotlib.use("Agg")  # headless: plots are files
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

if TYPE_CHECKING:
    from bench.report import AblationTable


def _colours(n: int) -> list:
    """Distinct colours for n runs (tab10, or tab20 beyond ten runs)."""
    cmap = plt.get_cmap("tab10" if n <= 10 else "tab20")
    return [cmap(i % cmap.N) for i in range(n)]


def save_figure(fig: plt.Figure, path: Path) -> Path:
    """Writes a PNG atomically (temporary file, then rename) and closes the figure."""
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp.png")
    fig.savefig(tmp, dpi=120, bbox_inches="tight")
    plt.close(fig)
    os.replace(tmp, path)
    return path


def plot_categories(table: AblationTable, path: Path) -> Path:
    """Grouped bars: one group per category (and Total), one bar per run, 95 % Wilson whiskers."""
    cells = table.cells[table.cells["group"] == "perturbed"]
    columns = [*table.categories, "total"]
    names = list(table.runs["name"])
    width = 0.8 / max(len(names), 1)
    fig, ax = plt.subplots(figsize=(max(8.0, 0.35 * len(columns) * len(names)), 4.5))
    x = np.arange(len(columns))
    colours = _colours(len(names))
    for i, (run_id, name) in enumerate(zip(table.runs["run_id"], names, strict=True)):
        run = cells[cells["run_id"] == run_id].set_index("column").reindex(columns)
        rate = 100 * run["rate"].to_numpy(dtype=float)
        err = 100 * np.abs(np.vstack([run["rate"] - run["ci_low"], run["ci_high"] - run["rate"]]))
        offset = x - 0.4 + (i + 0.5) * width
        ax.bar(offset, rate, width, yerr=err, capsize=2, label=name, color=colours[i])
    ax.set_xticks(x, [c if c != "total" else "Total" for c in columns])
    ax.set_ylabel("success under perturbation (%)")
    ax.set_ylim(0, 105)
    ax.set_title(
        f"Success per perturbation category, 95 % Wilson intervals (suite {table.suite_hash})"
    )
    ax.legend(
        fontsize="small",
        ncol=max(1, len(names) // 10 + 1),
        bbox_to_anchor=(1.01, 1),
        loc="upper left",
    )
    return save_figure(fig, path)


def plot_levels(table: AblationTable, path: Path) -> Path:
    """One panel per category: success against perturbation level, one line per run."""
    categories = table.categories or ["(none)"]
    cols = min(4, len(categories))
    rows = -(-len(categories) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4 * cols, 3.2 * rows), squeeze=False, sharey=True)
    colours = _colours(len(table.runs))
    for ax, category in zip(axes.flat, categories, strict=False):
        sub = table.levels[table.levels["category"] == category]
        runs = zip(table.runs["run_id"], table.runs["name"], colours, strict=True)
        for run_id, name, colour in runs:
            run = sub[(sub["run_id"] == run_id) & (sub["n_valid"] > 0)].sort_values("level")
            if run.empty:
                continue
            err = 100 * np.vstack([run["rate"] - run["ci_low"], run["ci_high"] - run["rate"]])
            ax.errorbar(
                run["level"],
                100 * run["rate"],
                yerr=np.abs(err),
                marker="o",
                capsize=2,
                label=name,
                color=colour,
            )
        ax.set_title(category)
        ax.set_xlabel("level")
        ax.set_ylim(0, 105)
    for ax in axes.flat[len(categories) :]:
        ax.axis("off")
    axes[0][0].set_ylabel("success (%)")
    legend = {}  # label -> handle over every panel: a run may miss the first category
    for ax in axes.flat:
        for handle, label in zip(*ax.get_legend_handles_labels(), strict=True):
            legend.setdefault(label, handle)
    if legend:
        fig.legend(
            list(legend.values()),
            list(legend),
            fontsize="small",
            loc="upper left",
            bbox_to_anchor=(1.0, 1.0),
        )
    fig.suptitle("Success against perturbation level, 95 % Wilson intervals")
    fig.tight_layout()
    return save_figure(fig, path)
