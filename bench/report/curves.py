"""The training-curve figure of a grid: each row's action and video loss over the training
steps, one thin line per seed, drawn from the runs' `metrics.jsonl`.

The curves are found per trained run of the store (of the grid's manifest when there is one):
in a published folder, `curves/<row>_s<seed>-<run_id>.jsonl` (copied there by `publish`); in a
grid's own results folder, the `metrics.jsonl` of the checkpoint the run evaluated. A store
whose runs have no curve anywhere gets no figure (`write_curves` says why instead).
"""

from __future__ import annotations

import json
import math
import os
import shutil
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bench.report.table_model import DEFAULT_ROW

CURVES_DIR = "curves"
FIGURE = "ablation_curves.png"
PANELS = (("action", "action loss"), ("video", "video loss"))
PANEL_COLUMNS = 5
LOSS_COLOURS = {"action": "tab:blue", "video": "tab:orange"}
LOSS_STYLES = {"action": "-", "video": "--"}


@dataclass(frozen=True)
class Curve:
    """One trained run's logged losses."""

    row: str
    seed: int
    run_id: str
    source: Path
    """The metrics.jsonl it was read from."""
    rows: tuple[dict[str, float], ...]
    """Its lines: `step` and every loss term."""
    axis: str = "other"
    """The grid axis of its row (`default` for the default), for the table's row order."""


def curve_name(row: str, seed: int, run_id: str) -> str:
    """The file name of a run's curve in a published folder."""
    return f"{row}_s{seed}-{run_id}.jsonl"


def trained_runs(results_dir: Path) -> list[dict[str, Any]]:
    """Run id, row, axis, seed and policy of each trained run of the store (those of the
    grid's manifest when the folder has one), oldest first."""
    from bench.report.selection import row_axis
    from bench.store import Store

    store = Store(results_dir, create=False)
    try:
        runs = store.runs_df()
    finally:
        store.close()
    chosen = _manifest_runs(results_dir)
    out = []
    for run in runs.itertuples(index=False):
        config = json.loads(run.config_json)
        seed = config.get("seed")
        if seed is None or (chosen is not None and run.run_id not in chosen):
            continue
        row = str(config.get("row") or run.name)
        axis = row_axis(row, config)
        out.append({"run_id": run.run_id, "row": row, "axis": axis, "seed": int(seed),
                    "policy": run.policy})  # fmt: skip
    return out


def _manifest_runs(results_dir: Path) -> set[str] | None:
    path = results_dir / "grid.json"
    try:
        rows = json.loads(path.read_text())["rows"]
    except (OSError, ValueError, KeyError, TypeError):
        return None
    return {r["run_id"] for r in rows if isinstance(r, dict) and r.get("run_id")}


def find_curves(results_dir: str | os.PathLike[str]) -> list[Curve]:
    """The curve of every trained run that has one, published or beside its checkpoint."""
    results_dir = Path(results_dir)
    curves = []
    for run in trained_runs(results_dir):
        published = results_dir / CURVES_DIR / curve_name(run["row"], run["seed"], run["run_id"])
        beside = Path(run["policy"]) / "metrics.jsonl"
        source = published if published.is_file() else beside
        if source.is_file():
            lines = tuple(read_metrics(source))
            if lines:
                curves.append(
                    Curve(run["row"], run["seed"], run["run_id"], source, lines, run["axis"])
                )
    return curves


def read_metrics(path: Path) -> Iterable[dict[str, float]]:
    """The lines of a metrics.jsonl (a line cut by a kill is skipped)."""
    for line in path.read_text().splitlines():
        try:
            row = json.loads(line)
        except ValueError:
            continue
        if isinstance(row, dict) and "step" in row:
            yield row


def copy_curves(results_dir: str | os.PathLike[str], out_dir: str | os.PathLike[str]) -> list[Path]:
    """Copies each trained run's metrics.jsonl into OUT/curves/ (for `publish`); returns the
    copies. Runs whose checkpoint is not on this machine are left out."""
    target = Path(out_dir) / CURVES_DIR
    copies = []
    for curve in find_curves(results_dir):
        if curve.source.parent == target:
            continue
        target.mkdir(parents=True, exist_ok=True)
        copy = target / curve_name(curve.row, curve.seed, curve.run_id)
        shutil.copyfile(curve.source, copy)
        copies.append(copy)
    return copies


def write_curves(
    results_dir: str | os.PathLike[str], out_dir: str | os.PathLike[str] | None = None
) -> tuple[Path | None, str]:
    """Draws OUT/ablation_curves.png from the runs' curves; returns (path, what it shows), or
    (None, why there is no figure) when no run has a curve."""
    curves = find_curves(results_dir)
    if not curves:
        return None, (
            "no training curves: no trained run of the store has a metrics.jsonl (neither "
            f"{CURVES_DIR}/ of a published folder nor its checkpoint on this machine)"
        )
    path = Path(out_dir if out_dir is not None else results_dir) / FIGURE
    draw(curves, path)
    rows = len({c.row for c in curves})
    return path, f"training curves of {len(curves)} runs ({rows} rows) in {path}"


def draw(curves: list[Curve], path: Path) -> Path:
    """One panel per row in the table's order: its action and video loss over the steps, one
    thin line per seed, on a log scale shared by every panel, and the default's seeds in grey
    behind each other row's, so a row that converged differently stands out. One panel each
    because a grid's 20 rows in one axes share ten colours and hide under their legend."""
    from bench.report.plots import plt, save_figure

    rows = _row_order(curves)
    keys = [k for k, _ in PANELS if any(k in line for c in curves for line in c.rows)]
    ncols = min(PANEL_COLUMNS, len(rows))
    nrows = math.ceil(len(rows) / ncols)
    # Under four panels a row is too narrow for the title and the legend side by side: the
    # legend goes on a line of its own below the title.
    narrow = ncols < 4
    header = 0.55 if narrow else 0.3  # inches above the panels
    fig, axes = plt.subplots(nrows, ncols, figsize=(2.6 * ncols, 2.1 * nrows + header),
                             sharex=True, sharey=True, squeeze=False)  # fmt: skip
    base = [c for c in curves if c.row == DEFAULT_ROW]
    for ax, row in zip(axes.flat, rows, strict=False):
        mine = [c for c in curves if c.row == row]
        if row != DEFAULT_ROW:
            _plot_losses(ax, base, keys, grey=True)
        _plot_losses(ax, mine, keys, grey=False)
        _log_scale(ax)
        seeds = ", ".join(str(s) for s in sorted(c.seed for c in mine))
        ax.set_title(f"{row} (seeds {seeds})", fontsize=8)
        ax.grid(True, which="major", alpha=0.3)
        ax.tick_params(which="both", labelsize=7)
    for ax in list(axes.flat)[len(rows) :]:
        ax.set_visible(False)
    _label_axes(axes, nrows, ncols, len(rows))
    handles = [
        plt.Line2D([], [], color=LOSS_COLOURS[k], linestyle=LOSS_STYLES[k], label=f"{k} loss")
        for k in keys
    ]
    if base:
        handles.append(plt.Line2D([], [], color="0.7", label="default's seeds (grey)"))
    height = fig.get_figheight()
    below_title = (0.0, 1 - 0.25 / height) if narrow else (1.0, 1.0)
    fig.legend(handles=handles, loc="upper left" if narrow else "upper right", fontsize=8,
               frameon=False, ncol=len(handles), bbox_to_anchor=below_title)  # fmt: skip
    fig.suptitle("Training curves: one thin line per seed", fontsize=10, x=0.01, ha="left")
    fig.tight_layout(rect=(0, 0, 1, 1 - header / height))
    return save_figure(fig, path)


def _row_order(curves: list[Curve]) -> list[str]:
    """The rows in the ablation table's order (bench.report.selection.row_sort_key)."""
    from bench.report.selection import row_sort_key

    axes = {c.row: c.axis for c in curves}
    return sorted(axes, key=lambda row: row_sort_key(axes[row], row))


def _plot_losses(ax: Any, curves: list[Curve], keys: list[str], grey: bool) -> None:
    for curve in curves:
        for key in keys:
            points = [(line["step"], line[key]) for line in curve.rows if key in line]
            if not points:
                continue
            steps, values = zip(*points, strict=True)
            colour = "0.78" if grey else LOSS_COLOURS[key]
            ax.plot(steps, values, color=colour, linestyle=LOSS_STYLES[key],
                    linewidth=0.6 if grey else 0.8, alpha=1.0 if grey else 0.85,
                    zorder=1 if grey else 2)  # fmt: skip


def _log_scale(ax: Any) -> None:
    from matplotlib.ticker import FuncFormatter

    ax.set_yscale("log")
    ax.yaxis.set_major_formatter(FuncFormatter(lambda value, _: f"{value:.3g}"))
    ax.yaxis.set_minor_formatter(FuncFormatter(_minor_label))


def _label_axes(axes: Any, nrows: int, ncols: int, used: int) -> None:
    """Step labels under the lowest panel of each column, loss labels left of each row."""
    for i, ax in enumerate(axes.flat[:used]):
        row, col = divmod(i, ncols)
        if col == 0:
            ax.set_ylabel("loss (log)", fontsize=8)
        if row == nrows - 1 or i + ncols >= used:
            ax.set_xlabel("training step", fontsize=8)
            ax.xaxis.set_tick_params(labelbottom=True)


def _minor_label(value: float, _: object) -> str:
    """A log axis' minor tick labelled only at 2 and 5 times a power of ten: every label of
    0.02..0.09 would print on top of its neighbours."""
    if value <= 0:
        return ""
    mantissa = value / 10 ** math.floor(math.log10(value))
    return f"{value:.3g}" if round(mantissa) in (2, 5) else ""
