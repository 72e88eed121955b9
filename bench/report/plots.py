"""PNG figures of the ablation table, drawn to go into a paper and to be read at 100 % zoom.

- `ablation_categories.png`: success per category (In-domain avg, each perturbation category,
  Total) as small multiples side by side, rows (configurations) as labelled lines, each with its
  cell's 95 % interval (Student-t over seeds with >= 2 seeds, else Wilson) and, beside it, one
  small hollow point per training seed; with twenty rows a dodged bar chart is unreadable, a dot
  plot with one line per row is not.
- `ablation_levels.png`: success against perturbation level, one small panel per category, one
  line per row (whiskers and per-seed points with few rows, a band for the default with many).
- `ablation_forest.png`: a forest plot of Δ In-domain avg and Δ Total vs the default row with
  the interval of the test the table shows (Welch over seeds, or Newcombe between checkpoints)
  and, for seed-level rows, each seed's rate minus the default's mean, rows grouped by axis.

Titles name the suite by its name and hash (`quick_push (a931d8ea66236fe1)`).

Every figure is at most MAX_WIDTH_PX wide at DPI (save_figure enforces it), uses the same colour
per axis and the same marker and line style per run, and keeps its legend outside the data.
Rendered with matplotlib's Agg backend (no display needed).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # headless: plots are files
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402

from bench.core.files import atomic_path
from bench.report.table_frames import run_label
from bench.report.table_model import AblationTable

DPI = 120
MAX_WIDTH_PX = 2400  # readable on a laptop at 100 % zoom: 20 inches at DPI
MAX_WIDTH_IN = 19.5  # figure widths stay below MAX_WIDTH_PX / DPI with a margin
ROW_IN = 0.25  # height of one run row in the dot and forest plots
FONTS = {
    "font.size": 11,
    "axes.titlesize": 12,
    "axes.labelsize": 11,
    "xtick.labelsize": 10,
    "ytick.labelsize": 10,
    "legend.fontsize": 10,
    "figure.titlesize": 13,
}
MARKERS = ("o", "s", "^", "D", "v", "P", "X")
LINESTYLES = ("-", "--", ":", "-.")
WHISKER_RUNS = 6  # up to this many rows the level lines carry their whiskers and seed points
DEFAULT_COLOUR, REFERENCE_COLOUR = "black", "0.45"
SEED_OFFSET = 0.3  # per-seed points sit this far below their row's interval (rows are 1 apart)


def save_figure(fig: plt.Figure, path: Path, max_width_px: int | None = None) -> Path:
    """Writes a PNG atomically (temporary file, then rename) and closes the figure.

    With `max_width_px`, a figure whose tight bounding box came out wider is saved again at a
    proportionally lower dpi, so no figure of the table exceeds the readable width.
    """
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=DPI, bbox_inches="tight")
        if max_width_px is not None:
            from PIL import Image  # matplotlib's own dependency

            with Image.open(tmp) as image:
                width = image.width
            if width > max_width_px:
                dpi = DPI * max_width_px / width * 0.995
                fig.savefig(tmp, format="png", dpi=dpi, bbox_inches="tight")
    plt.close(fig)
    return path


@contextlib.contextmanager
def _style() -> Iterator[None]:
    """The figures' font sizes and grid, without touching the caller's matplotlib settings."""
    with plt.rc_context({**FONTS, "axes.grid": True, "grid.alpha": 0.3, "grid.linewidth": 0.6}):
        yield


# -- shared layout -------------------------------------------------------------------------------


@dataclass(frozen=True)
class RunStyle:
    """How one run is drawn in every figure."""

    colour: Any
    marker: str
    linestyle: str


def run_styles(table: AblationTable) -> dict[str, RunStyle]:
    """Colour per axis (black for the default, grey for the references), marker and line style
    per row inside its axis, keyed by row name: the same row looks the same in every figure."""
    palette = [c for i, c in enumerate(plt.get_cmap("tab10").colors) if i != 7]  # 7 is grey
    colours: dict[str, Any] = {}
    styles, seen = {}, {}
    for name, axis in zip(table.rows["name"], table.rows["axis"], strict=True):
        if axis not in colours:
            special = {"default": DEFAULT_COLOUR, "reference": REFERENCE_COLOUR}
            colours[axis] = special.get(axis, palette[len(colours) % len(palette)])
        k = seen[axis] = seen.get(axis, -1) + 1
        styles[name] = RunStyle(
            colours[axis], MARKERS[k % len(MARKERS)], LINESTYLES[k % len(LINESTYLES)]
        )
    return styles


@dataclass(frozen=True)
class Row:
    """One line of a dot or forest plot: an axis heading (key None) or a table row."""

    y: int
    label: str
    key: str | None
    """The table row's name, None for a heading."""
    axis: str


def grouped_rows(table: AblationTable, exclude: frozenset[str] = frozenset()) -> list[Row]:
    """The table's rows top to bottom with a heading line before each axis, as in the table."""
    rows: list[Row] = []
    previous = None
    for name, axis in zip(table.rows["name"], table.rows["axis"], strict=True):
        if name in exclude:
            continue
        if axis != previous:
            rows.append(Row(len(rows), axis.replace("_", " "), None, axis))
            previous = axis
        rows.append(Row(len(rows), run_label(table, name), name, axis))
    return rows


def _row_guides(ax: plt.Axes, rows: list[Row]) -> None:
    """A faint line along every run row and a separator above every axis heading, in each panel,
    so a row can be followed across a wide figure."""
    ax.grid(False, axis="y")
    for row in rows:
        if row.key is not None:
            ax.axhline(row.y, color="0.92", linewidth=0.6, zorder=0)
        elif row.y:
            ax.axhline(row.y - 0.5, color="0.7", linewidth=0.8, zorder=1)


def _label_rows(ax: plt.Axes, rows: list[Row]) -> None:
    """Run names as y tick labels (indented), axis headings bold; the first row on top."""
    ax.set_yticks([r.y for r in rows], [r.label if r.key is None else f"  {r.label}" for r in rows])
    for tick, row in zip(ax.get_yticklabels(), rows, strict=True):
        if row.key is None:
            tick.set_fontweight("bold")
    ax.set_ylim(len(rows) - 0.5, -0.5)
    ax.tick_params(axis="y", length=0)


def _label_width_in(rows: list[Row]) -> float:
    """Room the y tick labels need (inches) at ytick.labelsize: about 0.6 em per character."""
    chars = max((len(r.label) + 2 for r in rows), default=8)
    return 0.6 * FONTS["ytick.labelsize"] / 72 * chars + 0.3


def _rows_height_in(rows: list[Row]) -> float:
    """Figure height of a row plot: the rows plus title, axis labels and a legend below."""
    return ROW_IN * max(len(rows), 4) + 2.0


def _space_panels(fig: plt.Figure) -> None:
    """Room between side-by-side panels, so the last tick label of one ("100") and the first of
    the next ("0") never touch."""
    fig.get_layout_engine().set(wspace=0.06)


def _percent(values: pd.Series) -> np.ndarray:
    return 100 * values.to_numpy(dtype=float)


def _whiskers(centre: Any, low: Any, high: Any) -> np.ndarray:
    """[2, n] distances from the centre to the interval's ends, in percent; rounding can put an
    end a hair past the centre (a rate of 0 with ci_low 0), which matplotlib refuses."""
    centre, low, high = (np.atleast_1d(np.asarray(v, dtype=float)) for v in (centre, low, high))
    return np.clip(100 * np.vstack([centre - low, high - centre]), 0.0, None)


def _message_figure(path: Path, title: str, message: str) -> Path:
    """A small figure that says why there is nothing to plot (so every path always exists)."""
    with _style():
        fig, ax = plt.subplots(figsize=(8, 2.5))
        ax.axis("off")
        ax.text(0.5, 0.5, message, ha="center", va="center", wrap=True)
        fig.suptitle(title)
        return save_figure(fig, path, MAX_WIDTH_PX)


# -- success per category ------------------------------------------------------------------------


def _category_panels(table: AblationTable) -> list[tuple[str, str, str]]:
    """(group, column, title) of the category figure's panels, in table order."""
    panels = [("in_domain", "average", "In-domain avg")] if table.tasks else []
    panels += [("perturbed", c, c) for c in table.categories]
    return panels + ([("perturbed", "total", "Total")] if table.categories else [])


def _reference_lines(ax: plt.Axes, table: AblationTable, panel: pd.DataFrame) -> None:
    """Vertical lines at the default row's and the blind control's rate in one panel."""
    rates = panel.set_index("name")["rate"]
    lines = (
        (table.default_name, DEFAULT_COLOUR, ":"),
        (table.blind_name, REFERENCE_COLOUR, "--"),
    )
    for name, colour, style in lines:
        if name is not None and name in rates and not np.isnan(rates[name]):
            ax.axvline(100 * rates[name], color=colour, linestyle=style, linewidth=1.2, zorder=1)


def _seed_points(
    ax: plt.Axes, y: float, rates: np.ndarray, style: RunStyle, shift: float = 0.0
) -> None:
    """A row's per-seed values (fractions, minus `shift`) as small hollow points just below its
    interval, so the spread of the seeds is seen beside the pooled interval."""
    ax.plot(100 * (rates - shift), np.full(len(rates), y + SEED_OFFSET), linestyle="",
            marker=style.marker, markersize=3.2, markerfacecolor="white",
            markeredgecolor=style.colour, markeredgewidth=0.9, alpha=0.9, zorder=3)  # fmt: skip


def _seed_rates(table: AblationTable, group: str, column: str) -> dict[str, np.ndarray]:
    """Per row with >= 2 seeds in the cell, its per-seed rates (runs with a valid episode)."""
    s = table.seed_cells
    s = s[(s["group"] == group) & (s["column"] == column) & (s["n_valid"] > 0)]
    rates = {name: g["rate"].to_numpy(dtype=float) for name, g in s.groupby("name", sort=False)}
    return {name: r for name, r in rates.items() if len(r) >= 2}


def _dot_panel(
    ax: plt.Axes,
    table: AblationTable,
    panel: pd.DataFrame,
    rows: list[Row],
    styles: dict,
    seeds: dict[str, np.ndarray],
) -> None:
    """One category: a point with its interval per row, and its seeds' points beside it."""
    for row, cell in _run_rows(panel, rows):
        if cell["n_valid"] == 0:
            continue
        whiskers = (cell["rate"], cell["ci_low"], cell["ci_high"])
        _interval_point(ax, row.y, whiskers, styles[row.key], markersize=5, elinewidth=1.2,
                        capsize=2)  # fmt: skip
        if row.key in seeds:
            _seed_points(ax, row.y, seeds[row.key], styles[row.key])
    _reference_lines(ax, table, panel)
    ax.set_xlim(-3, 103)
    ax.set_xticks([0, 50, 100])
    ax.set_xticks([25, 75], minor=True)
    ax.grid(True, axis="x", which="both")


def _reference_legend(fig: plt.Figure, table: AblationTable, extra: list[Line2D]) -> None:
    """The legend below the panels: what the reference lines and whiskers are."""
    handles = list(extra)
    if table.default_name is not None:
        label = "default row" if table.default_name == "default" else f"{table.default_name} row"
        handles.append(Line2D([], [], color=DEFAULT_COLOUR, linestyle=":", label=label))
    if table.blind_name is not None:
        handles.append(
            Line2D([], [], color=REFERENCE_COLOUR, linestyle="--", label="blind control")
        )
    if handles:
        fig.legend(handles=handles, loc="outside lower center", ncol=len(handles), frameon=False)


def plot_categories(table: AblationTable, path: Path) -> Path:
    """Small multiples, one panel per category (In-domain avg, categories, Total) side by side:
    each table row a labelled line with its success and 95 % interval (t over seeds, or Wilson
    with one seed), and its seeds' own rates as small hollow points beside it."""
    panels = _category_panels(table)
    if not panels:
        return _message_figure(path, "Success per category", "no episodes to plot")
    rows, styles = grouped_rows(table), run_styles(table)
    label_in = _label_width_in(rows)
    panel_in = min(2.0, (MAX_WIDTH_IN - label_in) / len(panels))
    with _style():
        fig, axes = plt.subplots(
            1,
            len(panels),
            sharey=True,
            squeeze=False,
            layout="constrained",
            figsize=(label_in + panel_in * len(panels), _rows_height_in(rows)),
        )
        for ax, (group, column, title) in zip(axes[0], panels, strict=True):
            cells = table.cells[(table.cells["group"] == group) & (table.cells["column"] == column)]
            seeds = _seed_rates(table, group, column)
            _dot_panel(ax, table, cells, rows, styles, seeds)
            _row_guides(ax, rows)
            ax.set_title(title)
        _label_rows(axes[0][0], rows)
        _space_panels(fig)
        # An axes label, not fig.supxlabel: constrained layout stacks the legend below it.
        axes[0][len(panels) // 2].set_xlabel("success (%)")
        _reference_legend(fig, table, _interval_handles(table, "success"))
        fig.suptitle(f"Success per perturbation category ({table.suite_label})")
        return save_figure(fig, path, MAX_WIDTH_PX)


def _interval_handles(table: AblationTable, what: str) -> list[Line2D]:
    """Legend entries of the interval (its kind depends on the seeds) and of a seed's point."""
    if not table.has_seeds:
        return [Line2D([], [], color="0.3", marker="o", label=f"{what}, 95 % Wilson interval")]
    label = f"{what}: mean of seeds, 95 % t interval (Wilson with one seed)"
    seed = Line2D([], [], color="0.3", marker="o", linestyle="", markersize=3.2,
                  markerfacecolor="white", label="one training seed")  # fmt: skip
    return [Line2D([], [], color="0.3", marker="o", label=label), seed]


# -- success against level -----------------------------------------------------------------------


def _level_seed_points(ax: plt.Axes, seeds: pd.DataFrame, x_shift: float, style: RunStyle) -> None:
    """A row's per-seed rates at each level (hollow points), where it has >= 2 seeds there."""
    seeds = seeds[seeds["n_valid"] > 0]
    several = seeds.groupby("level")["rate"].transform("size") >= 2
    seeds = seeds[several]
    ax.plot(seeds["level"].to_numpy(dtype=float) + x_shift, _percent(seeds["rate"]),
            linestyle="", marker=style.marker, markersize=3.0, markerfacecolor="white",
            markeredgecolor=style.colour, markeredgewidth=0.8, alpha=0.8, zorder=2)  # fmt: skip


def _level_lines(
    ax: plt.Axes, table: AblationTable, category: str, styles: dict, whiskers: bool
) -> None:
    """One category panel: a line per row over the levels (whiskers and the seeds' points, or
    the default's band)."""
    sub = table.levels[table.levels["category"] == category]
    names = list(table.rows["name"])
    for k, name in enumerate(names):
        run = sub[(sub["name"] == name) & (sub["n_valid"] > 0)].sort_values("level")
        if run.empty:
            continue
        style, is_default = styles[name], name == table.default_name
        x, y = run["level"].to_numpy(dtype=float), _percent(run["rate"])
        line = {
            "color": style.colour,
            "marker": style.marker,
            "linestyle": style.linestyle,
            "linewidth": 2.2 if is_default else 1.3,
            "markersize": 4.5,
            "zorder": 4 if is_default else 3,
            "label": run_label(table, name),
        }
        if whiskers:
            dodge = (k - (len(names) - 1) / 2) * 0.04
            err = _whiskers(run["rate"], run["ci_low"], run["ci_high"])
            ax.errorbar(x + dodge, y, yerr=err, capsize=2, elinewidth=0.9, **line)
            s = table.seed_levels
            _level_seed_points(ax, s[(s["name"] == name) & (s["category"] == category)], dodge,
                               style)  # fmt: skip
            continue
        ax.plot(x, y, **line)
        if is_default:
            ax.fill_between(
                x,
                _percent(run["ci_low"]),
                _percent(run["ci_high"]),
                color=style.colour,
                alpha=0.12,
                linewidth=0,
                zorder=2,
            )


def _run_legend(fig: plt.Figure, axes: np.ndarray) -> None:
    """One legend right of the panels with every run once, in table order."""
    legend: dict[str, Any] = {}  # label -> handle over every panel: a run may miss one category
    for ax in axes.flat:
        for handle, label in zip(*ax.get_legend_handles_labels(), strict=True):
            legend.setdefault(label, handle)
    if legend:
        ncol = 1 if len(legend) <= 24 else 2
        fig.legend(list(legend.values()), list(legend), loc="outside right upper", ncol=ncol)


def plot_levels(table: AblationTable, path: Path) -> Path:
    """One small panel per category: success against perturbation level, one line per row."""
    if not table.categories or table.levels.empty:
        return _message_figure(path, "Success against level", "no perturbed episodes to plot")
    categories, styles = table.categories, run_styles(table)
    cols = min(4, len(categories))
    rows = -(-len(categories) // cols)
    n_rows = len(table.rows)
    whiskers = n_rows <= WHISKER_RUNS
    legend_in = 2.6 if n_rows <= 24 else 5.0
    width = min(MAX_WIDTH_IN, 3.4 * cols + legend_in)
    height = max(3.3 * rows + 1.0, 0.24 * min(n_rows, 24) + 1.5)
    levels = sorted(set(table.levels["level"]))
    with _style():
        fig, axes = plt.subplots(
            rows,
            cols,
            figsize=(width, height),
            squeeze=False,
            sharex=True,
            sharey=True,
            layout="constrained",
        )
        for ax, category in zip(axes.flat, categories, strict=False):
            _level_lines(ax, table, category, styles, whiskers)
            ax.set_title(category)
            ax.set_ylim(-3, 103)
            ax.set_xticks(levels)
        for ax in axes.flat[len(categories) :]:
            ax.axis("off")
        for col in range(cols):  # tick labels under the lowest panel of every column
            lowest = (len(categories) - 1 - col) // cols
            axes[lowest][col].xaxis.set_tick_params(labelbottom=True)
        fig.supxlabel("perturbation level")
        fig.supylabel("success under perturbation (%)")
        _run_legend(fig, axes)
        interval = "95 % t interval over seeds" if table.has_seeds else "95 % Wilson interval"
        what = (
            f"whiskers: {interval}" + (", hollow points: seeds" if table.has_seeds else "")
            if whiskers
            else f"band: the default row's {interval}"
        )
        # Two lines: one would run into the legend in a figure of one or two panels.
        fig.suptitle(f"Success against perturbation level, {table.suite_label}\n({what})")
        return save_figure(fig, path, MAX_WIDTH_PX)


# -- forest plot of the paired differences -------------------------------------------------------


FOREST_PANELS = (("in_domain", "average", "Δ In-domain avg"), ("perturbed", "total", "Δ Total"))


def _forest_limits(deltas: pd.DataFrame, points: list[np.ndarray]) -> tuple[float, float]:
    """Shared x limits (percentage points): every interval, every seed's point and 0, padded, on
    a 10 pp grid, so the two panels compare on one scale without empty space on one side."""
    values = [deltas["delta_ci_low"].to_numpy(dtype=float),
              deltas["delta_ci_high"].to_numpy(dtype=float), *points, np.zeros(1)]  # fmt: skip
    every = np.concatenate(values)
    low, high = 100 * np.nanmin(every), 100 * np.nanmax(every)
    return float(10 * np.floor((low - 3) / 10)), float(10 * np.ceil((high + 3) / 10))


def _run_rows(frame: pd.DataFrame, rows: list[Row]) -> Iterator[tuple[Row, pd.Series]]:
    """(row, its line of `frame`, keyed by `name`) for every table row that `frame` has."""
    by_name = frame.set_index("name")
    for row in rows:
        if row.key is not None and row.key in by_name.index:
            yield row, by_name.loc[row.key]


def _interval_point(
    ax: plt.Axes, y: float, whiskers: tuple[float, float, float], style: RunStyle, **kw: Any
) -> None:
    """A row's point at 100 x value with its (low, high) interval as a horizontal whisker."""
    value, low, high = whiskers
    ax.errorbar([100 * value], [y], xerr=_whiskers(value, low, high), fmt=style.marker,
                color=style.colour, zorder=3, **kw)  # fmt: skip


def _forest_seeds(table: AblationTable, group: str, column: str) -> dict[str, np.ndarray]:
    """Per row compared at the seed level in one cell, each seed's rate minus the default's mean
    of seeds: the points whose mean is the row's Δ."""
    d = table.deltas
    welch = d[(d["group"] == group) & (d["column"] == column) & (d["test"] == "welch")]
    if welch.empty:
        return {}
    cells = table.cells
    default = cells[(cells["name"] == table.default_name) & (cells["group"] == group)
                    & (cells["column"] == column)]["seed_mean"]  # fmt: skip
    seeds = _seed_rates(table, group, column)
    mean = float(default.iloc[0])
    return {name: seeds[name] - mean for name in welch["name"] if name in seeds}


def _forest_panel(
    ax: plt.Axes, deltas: pd.DataFrame, rows: list[Row], styles: dict, seeds: dict
) -> None:
    """One column: each row's Δ vs the default with the interval of its test (filled when
    the adjusted p < 0.05, as the table's `*`), and its seeds' points beside it."""
    for row, d in _run_rows(deltas, rows):
        if pd.isna(d["delta"]):
            continue
        style = styles[row.key]
        face = style.colour if d.get("significant_adjusted", d["significant"]) else "white"
        whiskers = (d["delta"], d["delta_ci_low"], d["delta_ci_high"])
        _interval_point(ax, row.y, whiskers, style, markersize=6, markerfacecolor=face,
                        elinewidth=1.4, capsize=2.5)  # fmt: skip
        if row.key in seeds:
            _seed_points(ax, row.y, seeds[row.key], style)
    ax.axvline(0, color="black", linewidth=1.0, zorder=2)
    ax.grid(True, axis="x")


def _forest_handles(table: AblationTable) -> list[Line2D]:
    """What the forest plot's whiskers, fills and hollow points are."""
    if table.has_seeds:
        interval = "Welch 95 % interval over seeds (one run: t vs seeds; Newcombe, ckpt)"
    else:
        interval = "Newcombe 95 % interval (paired, checkpoints)"
    handles = [
        Line2D([], [], color="0.3", marker="o", linestyle="-", label=interval),
        Line2D([], [], color="0.3", marker="o", linestyle="", label="adjusted p < 0.05 (*)"),
        Line2D([], [], color="0.3", marker="o", linestyle="", markerfacecolor="white",
               label="adjusted p ≥ 0.05"),
    ]  # fmt: skip
    if table.has_seeds:
        label = f"a seed − {table.default_name or 'default'} mean"
        handles.append(Line2D([], [], color="0.3", marker="o", linestyle="", markersize=3.2,
                              markerfacecolor="white", label=label))  # fmt: skip
    return handles


def plot_forest(table: AblationTable, path: Path) -> Path:
    """Forest plot: Δ In-domain avg and Δ Total vs the default row per row (Welch interval over
    seeds, or the paired Newcombe interval between checkpoints), two panels side by side, rows
    grouped by axis, a vertical line at 0, the seeds' points beside seed-level rows."""
    versus = table.default_name or "default"
    title = "Difference vs the default row" if versus == "default" else f"Difference vs {versus!r}"
    if table.default_name is None or table.deltas.empty:
        return _message_figure(path, title, "no run named 'default': no differences")
    rows = grouped_rows(table, exclude=frozenset({table.default_name}))
    styles = run_styles(table)
    panels = [p for p in FOREST_PANELS if p[1] in table.columns(p[0])]
    seeds = {(g, c): _forest_seeds(table, g, c) for g, c, _ in panels}
    d = table.deltas
    shown = d[d["delta"].notna() & d["column"].isin([p[1] for p in panels])]
    points = [v for by_row in seeds.values() for v in by_row.values()]
    limits = _forest_limits(shown[shown["group"].isin([p[0] for p in panels])], points)
    label_in = _label_width_in(rows)
    with _style():
        fig, axes = plt.subplots(
            1,
            len(panels),
            sharey=True,
            sharex=True,
            squeeze=False,
            layout="constrained",
            figsize=(min(MAX_WIDTH_IN, label_in + 4.8 * len(panels)), _rows_height_in(rows)),
        )
        for ax, (group, column, label) in zip(axes[0], panels, strict=True):
            sub = d[(d["group"] == group) & (d["column"] == column)]
            _forest_panel(ax, sub, rows, styles, seeds[(group, column)])
            _row_guides(ax, rows)
            ax.set_title(label)
            ax.set_xlabel(f"Δ success vs {table.default_name} (pp)")
        axes[0][0].set_xlim(*limits)
        _label_rows(axes[0][0], rows)
        _space_panels(fig)
        handles = _forest_handles(table)
        fig.legend(handles=handles, loc="outside lower center", ncol=len(handles), frameon=False)
        fig.suptitle(f"{title} ({table.suite_label})")
        return save_figure(fig, path, MAX_WIDTH_PX)
