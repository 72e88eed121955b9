"""Our ablation deltas beside the ARPS report's, row by row, with a verdict computed by the code.

For every ablation row of the report (Tables 4 and 9, and the Fast-WAM baseline of Table 3) the
comparison gives:

- the report's Δ: the published row minus the published default, in percentage points, for the
  LIBERO in-domain average, the LIBERO-Plus Total and each LIBERO-Plus category;
- our Δ: the table's own Δ vs the `default` row (the difference of per-seed means with Welch's
  interval and p when both rows have seeds, else the paired comparison of checkpoints), for
  in-domain, Total and each category;
- a verdict per measure, from our Δ's interval and its p adjusted for multiplicity
  (Benjamini–Hochberg over every cell of the page that has both figures: the page's family):
  `agrees` (significant, same sign, and the report's Δ inside our interval or nearer 0 than all
  of it), `weaker` (significant, same sign, our interval between 0 and the report's Δ),
  `opposite` (significant, other sign), `not at the report's size` (not significant, the interval
  excludes the report's Δ), `not resolved` (not significant, the interval holds the report's Δ;
  with the smallest difference the test detects at 80 % power), `not run` (no row of ours stands
  in for the report row) or `no report figure`;
- the limits of the reading that the code can see: a row that evaluated the default's own
  checkpoints (its switches resolve to the default's training job at this profile), a teacher
  trained offline on the suite's own demonstrations in place of a pretrained one, one task,
  one seed per row.

The published figures are LIBERO / LIBERO-Plus results of the report, never measurements of
this project; the verdict says whether our measurement on this suite moves the same way.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pandas as pd

from bench.core import stats
from bench.core.vocabulary import BROAD_TEACHERS
from bench.report.inference import benjamini_hochberg
from bench.report.reference import (
    BASELINE_ROWS,
    REFERENCE_LABEL,
    ROW_ORDER,
    TEACHER_ALIASES,
    PublishedRow,
    load_reference,
    published_row_name,
)
from bench.report.table_frames import SEED_FLAG_MARK
from bench.report.table_model import AVERAGE, DEFAULT_ROW, SEEDS, TOTAL, WELCH, AblationTable

AGREES, WEAKER, OPPOSITE = "agrees", "weaker", "opposite"
NOT_AT_SIZE, NOT_RESOLVED = "not at the report's size", "not resolved"
NOT_RUN, NO_FIGURE = "not run", "no report figure"
VERDICTS = (AGREES, WEAKER, OPPOSITE, NOT_AT_SIZE, NOT_RESOLVED, NOT_RUN, NO_FIGURE)
BUILT_IN = ("expert", "random")  # policies that are no checkpoint of a row


def verdict_legend(family: int) -> str:
    """The page's legend, naming its family of `family` tested cells."""
    return (
        "Report Δ: the published row minus the published ARPS default, in points (LIBERO "
        "in-domain average; LIBERO-Plus Total and categories). Ours: the row minus our `default` "
        "row on this suite, with its 95 % interval (not adjusted) and p (s=kvk: Welch over "
        "per-seed rates; s=1vk: one run against the default's k seeds; ckpt: a paired comparison "
        f"of checkpoints), raw and adjusted: p_adj is Benjamini–Hochberg over the {family} cells "
        "of this page that have both figures (the page's family), and significant means "
        f"p_adj < {stats.ALPHA}. Verdict: agrees = significant, same sign, and the report's Δ "
        "inside our interval or nearer 0 than all of it; weaker = significant, same sign, and "
        "our interval between 0 and the report's Δ (the effect is here, smaller); opposite = "
        "significant and of the other sign (or the report's Δ is 0); not at the report's size "
        "= not significant, and our interval excludes the report's Δ (an effect of the report's "
        "size is not here); not resolved = not significant, and the interval holds the report's "
        "Δ, with the smallest difference the test detects (80 % power, two-sided α = 0.05 "
        "before correction; Welch's at the two rows' own between-seed SDs)."
    )


MEASURES = (("in_domain", AVERAGE, "in-domain"), ("perturbed", TOTAL, "Total"))
"""(group, column, label) of the two headline measures: ours in-domain beside the report's
LIBERO average, ours Total beside its LIBERO-Plus Total."""


@dataclass(frozen=True)
class OurDelta:
    """One Δ of our table (fractions) and the test behind it."""

    delta: float
    low: float
    high: float
    p_value: float
    test: str
    seeds: str
    p_adjusted: float = float("nan")
    """p adjusted within the page's family (NaN: not yet adjusted, the raw p decides)."""


def verdict_of(report_delta: float | None, ours: OurDelta | None) -> str:
    """One of VERDICTS for a report Δ (points) and ours (see the module docstring)."""
    if ours is None:
        return NOT_RUN
    if report_delta is None:
        return NO_FIGURE
    p = ours.p_adjusted if np.isfinite(ours.p_adjusted) else ours.p_value
    if not np.isfinite(p):
        return NOT_RESOLVED  # no variance to test against: the data say nothing
    low, high, mine = 100 * ours.low, 100 * ours.high, 100 * ours.delta
    holds = low <= report_delta <= high
    if p >= stats.ALPHA:
        return NOT_RESOLVED if holds else NOT_AT_SIZE
    if report_delta == 0 or np.sign(report_delta) != np.sign(mine):
        return OPPOSITE  # the report saw no change, or one the other way; ours is resolved
    return AGREES if holds or abs(report_delta) < min(abs(low), abs(high)) else WEAKER


def _report_value(row: PublishedRow, group: str, column: str) -> float | None:
    if group == "in_domain":
        return row.in_domain_average if column == AVERAGE else None
    return row.total if column == TOTAL else row.categories.get(column)


def report_delta(
    reference: dict[str, PublishedRow], key: str, group: str, column: str
) -> float | None:
    """The report's Δ of row `key` vs its default, in points, or None without both figures."""
    row, default = reference.get(key), reference.get(DEFAULT_ROW)
    if row is None or default is None:
        return None
    mine, base = _report_value(row, group, column), _report_value(default, group, column)
    return None if mine is None or base is None else round(mine - base, 1)


def _recorded(table: AblationTable, column: str) -> dict[str, str]:
    """Row name -> the value its runs record in `column` (`teacher`, `report_row`), where any
    does (evaluations written by a grid)."""
    if column not in table.runs:
        return {}
    known = table.runs.dropna(subset=[column])
    return {str(n): str(v) for n, v in zip(known["name"], known[column], strict=True)}


def _our_rows(table: AblationTable) -> dict[str, str]:
    """Report row -> our first row that stands in for it: the row's recorded `report_row`, else
    its name (see bench.report.reference)."""
    out: dict[str, str] = {}
    recorded = _recorded(table, "report_row")
    for name in table.rows["name"]:
        key = recorded.get(name) if recorded.get(name) in ROW_ORDER else published_row_name(name)
        if key is not None and key != DEFAULT_ROW and key not in out:
            out[key] = name
    return out


def default_teacher(table: AblationTable) -> str:
    """The default row's teacher as its runs record it; `jepa-mini` (the grid's default since
    the first tables) where they record none."""
    return _recorded(table, "teacher").get(str(table.default_name), "jepa-mini")


def _teacher_words(teacher: str) -> str:
    """`the offline `jepa-mini``, with what a broad teacher was pretrained on."""
    if teacher in BROAD_TEACHERS:
        return (f"the offline `{teacher}` (pretrained on a corpus of the other built-in tasks, "
                "no episode of the evaluated tasks or value of their levels)")  # fmt: skip
    return f"the offline `{teacher}`"


def our_delta(table: AblationTable, name: str, group: str, column: str) -> OurDelta | None:
    """The Δ vs default the table shows for one cell, or None where it has none."""
    line = _delta_line(table, name, group, column)
    if line is None or pd.isna(line["delta"]):
        return None
    n, k = int(line["n_seeds"]), int(line["n_seeds_reference"])
    flag = SEED_FLAG_MARK if line.get("seed_flag") else ""
    seeds = f"s={n}v{k}{flag}" if line["test"] in (WELCH, SEEDS) else "ckpt"
    return OurDelta(float(line["delta"]), float(line["delta_ci_low"]),
                    float(line["delta_ci_high"]), float(line["p_value"]), str(line["test"]),
                    seeds)  # fmt: skip


def _delta_line(table: AblationTable, name: str, group: str, column: str) -> pd.Series | None:
    d = table.deltas
    if d.empty:
        return None
    hit = d[(d["name"] == name) & (d["group"] == group) & (d["column"] == column)]
    return None if hit.empty else hit.iloc[0]


def detectable_difference(table: AblationTable, name: str, group: str, column: str) -> float:
    """Smallest difference (fraction) the test of `name` vs default in one cell detects with
    80 % power (the table's `detectable`: Welch's at the two rows' own between-seed SDs, the
    one-vs-seeds t, or McNemar between checkpoints); NaN where it has none."""
    line = _delta_line(table, name, group, column)
    if line is None or "detectable" not in line or pd.isna(line["detectable"]):
        return float("nan")
    return float(line["detectable"])


def _same_checkpoint_as_default(table: AblationTable, name: str) -> bool:
    """Whether every seed of `name` evaluated the default's own checkpoint (the grid runs an
    identical training job once, e.g. layer_1 where the default's middle layer is layer 1)."""
    runs = table.runs[table.runs["policy"].notna() & ~table.runs["policy"].isin(BUILT_IN)]
    mine = runs[runs["name"] == name].set_index("seed")["policy"]
    base = runs[runs["name"] == table.default_name].set_index("seed")["policy"]
    shared = [s for s in mine.index if s in base.index]
    return bool(shared) and all(mine[s] == base[s] for s in shared)


def row_limits(table: AblationTable, key: str, name: str | None) -> list[str]:
    """What limits the reading of one report row here, as far as the table shows it."""
    if name is None:
        return []
    limits: list[str] = []
    teacher = name.removeprefix("teacher_") if name.startswith("teacher_") else None
    if teacher is not None and teacher.endswith("-mini") and teacher in TEACHER_ALIASES:
        limits.append(
            f"`{teacher}` is a small teacher trained offline on this suite's own demonstrations "
            f"in place of the pretrained {TEACHER_ALIASES[teacher]}: it tests the mechanism, "
            "not the report's claim about that teacher"
        )
    if teacher in BROAD_TEACHERS:
        limits.append(
            f"`{teacher}` is a small teacher pretrained offline on a corpus of the other "
            f"built-in tasks (far broader than the demonstrations, far narrower than the "
            f"report's) in place of the pretrained {TEACHER_ALIASES[teacher]}"
        )
    if name == "teacher_none":
        limits.append(
            f"no teacher, against a default aligned to {_teacher_words(default_teacher(table))}"
            ": it tests whether this small teacher's alignment helps, not the report's claim "
            "about pretrained V-JEPA2"
        )
    if table.default_name is not None and _same_checkpoint_as_default(table, name):
        limits.append(
            "it evaluates the default's own checkpoints (at this profile its switches resolve "
            "to the default's training job): its Δ is not an effect of the switch"
        )
    if key in BASELINE_ROWS:
        limits.append("a baseline of the report's Table 3, not an ablation of its Table 4")
    return limits


def table_limits(table: AblationTable) -> list[str]:
    """Limits of every row's reading: tasks, seeds, the teacher every row shares."""
    tasks = "one task" if len(table.tasks) == 1 else f"{len(table.tasks)} tasks"
    out = [f"{tasks} ({', '.join(table.tasks)}) against LIBERO's 40 tasks and LIBERO-Plus' 10,030 "
           "variants"]  # fmt: skip
    sizes = _image_sizes(table)
    if sizes:
        out.append(f"images of {sizes} (the suite's cameras)")
    seeds = table.rows.loc[table.rows["name"] != "oracle", "n_runs"]
    if not seeds.empty and int(seeds.min()) < 2:
        out.append("a row with one training seed is compared as a checkpoint (ckpt), which says "
                   "nothing about its configuration")  # fmt: skip
    if "default" in set(table.rows["name"]):
        out.append(f"the default's teacher is {_teacher_words(default_teacher(table))} where "
                   "the report's is the pretrained V-JEPA2")  # fmt: skip
    return out


def _image_sizes(table: AblationTable) -> str | None:
    """The cameras' sizes of the suite the runs were evaluated on ("64 × 64 px"), if its file
    is at hand (a published folder's runs name it relative to the repository root)."""
    import yaml

    paths = table.runs["suite_path"].dropna().unique() if "suite_path" in table.runs else []
    for path in paths:
        try:
            cameras = yaml.safe_load(Path(path).read_text())["cameras"]
            sizes = sorted({f"{c['width']} × {c['height']} px" for c in cameras.values()})
        except (OSError, yaml.YAMLError, KeyError, TypeError, AttributeError):
            continue
        return ", ".join(sizes)
    return None


def verdict_frame(table: AblationTable) -> pd.DataFrame:
    """One tidy line per report row and measure (in-domain, Total, each category), our p
    adjusted by Benjamini–Hochberg over the page's family (the cells with both figures)."""
    reference, ours = load_reference(), _our_rows(table)
    measures = [*MEASURES, *(("perturbed", c, c) for c in table.categories)]
    cells = []
    for key in ROW_ORDER:
        if key == DEFAULT_ROW:
            continue
        name = ours.get(key)
        limits = "; ".join(row_limits(table, key, name))
        for group, column, label in measures:
            theirs = report_delta(reference, key, group, column)
            mine = our_delta(table, name, group, column) if name else None
            cells.append((key, name, limits, group, column, label, theirs, mine))
    in_family = [c[6] is not None and c[7] is not None for c in cells]
    raw = [c[7].p_value if tested else np.nan for c, tested in zip(cells, in_family, strict=True)]
    adjusted = benjamini_hochberg(raw)
    lines = []
    for (key, name, limits, group, column, label, theirs, mine), p_adj, tested in zip(
        cells, adjusted, in_family, strict=True
    ):
        if mine is not None:
            mine = replace(mine, p_adjusted=float(p_adj))
        detect = detectable_difference(table, name, group, column) if name else np.nan
        lines.append({
            "report_row": key, "row": name, "measure": label, "group": group,
            "column": column, "report_delta": theirs,
            "delta": None if mine is None else 100 * mine.delta,
            "ci_low": None if mine is None else 100 * mine.low,
            "ci_high": None if mine is None else 100 * mine.high,
            "p_value": None if mine is None else mine.p_value,
            "p_adjusted": None if mine is None or not np.isfinite(p_adj) else float(p_adj),
            "in_family": tested and mine is not None and np.isfinite(mine.p_value),
            "test": None if mine is None else mine.test,
            "seeds": None if mine is None else mine.seeds,
            "verdict": verdict_of(theirs, mine),
            "detectable": None if not np.isfinite(detect) else 100 * detect,
            "limits": limits,
        })  # fmt: skip
    return pd.DataFrame(lines)


def _pp(value: float | None) -> str:
    return "—" if value is None or pd.isna(value) else f"{value:+.1f}"


def _ours_text(line: pd.Series) -> str:
    if line["delta"] is None or pd.isna(line["delta"]):
        return "—"
    adjusted = line.get("p_adjusted")
    p_adj = "" if adjusted is None or pd.isna(adjusted) else f" p_adj={adjusted:.2g}"
    return (f"{line['delta']:+.1f} [{line['ci_low']:+.1f}, {line['ci_high']:+.1f}] "
            f"p={line['p_value']:.2g}{p_adj} {line['seeds']}")  # fmt: skip


def _verdict_text(line: pd.Series) -> str:
    if line["verdict"] == NOT_RESOLVED and line["detectable"] is not None \
            and not pd.isna(line["detectable"]):  # fmt: skip
        detect = line["detectable"]
        return f"not resolved (detects {'none' if detect > 100 else f'±{detect:.1f}'})"
    return str(line["verdict"])


def headline_frame(verdicts: pd.DataFrame) -> pd.DataFrame:
    """The display table: one line per report row, in-domain and Total side by side."""
    out = []
    for key, part in verdicts.groupby("report_row", sort=False):
        by = {m: part[part["measure"] == m].iloc[0] for _, _, m in MEASURES}
        first = by["in-domain"]
        out.append({
            "Report row": key,
            "Our row": "—" if pd.isna(first["row"]) else first["row"],
            "Report Δ LIBERO avg": _pp(first["report_delta"]),
            "Ours Δ in-domain": _ours_text(first),
            "Verdict (in-domain)": _verdict_text(first),
            "Report Δ LIBERO-Plus Total": _pp(by["Total"]["report_delta"]),
            "Ours Δ Total": _ours_text(by["Total"]),
            "Verdict (Total)": _verdict_text(by["Total"]),
        })  # fmt: skip
    return pd.DataFrame(out)


def category_frame(verdicts: pd.DataFrame, categories: list[str]) -> pd.DataFrame:
    """Per report row (that we ran) and category: the report's Δ, ours and the verdict."""
    ran = verdicts[verdicts["row"].notna() & verdicts["measure"].isin(categories)]
    return pd.DataFrame({
        "Report row": ran["report_row"],
        "Category": ran["measure"],
        "Report Δ": [_pp(v) for v in ran["report_delta"]],
        "Ours Δ": [_ours_text(line) for _, line in ran.iterrows()],
        "Verdict": [_verdict_text(line) for _, line in ran.iterrows()],
    })  # fmt: skip


def tally(verdicts: pd.DataFrame, measure: str) -> str:
    """`3 agrees, 1 opposite, 9 not resolved, ...`: the verdicts of one measure."""
    counts = verdicts.loc[verdicts["measure"] == measure, "verdict"].value_counts()
    return ", ".join(f"{counts[v]} {v}" for v in VERDICTS if v in counts)


def verdict_markdown(table: AblationTable, verdicts: pd.DataFrame) -> list[str]:
    """The Markdown page of the comparison (ablation_reference.md), as lines."""
    from bench.report.markdown import markdown_table

    rows = verdicts["report_row"].nunique()
    family = int(verdicts["in_family"].sum()) if "in_family" in verdicts else 0
    md = [f"# Against the ARPS report, row by row ({table.suite_label})", "",
          verdict_legend(family), "", f"Report figures: {REFERENCE_LABEL}.", ""]  # fmt: skip
    md += [
        f"- {label} over {rows} report rows: {tally(verdicts, label)}" for _, _, label in MEASURES
    ]
    md += ["", "## In-domain and Total", "", markdown_table(headline_frame(verdicts)), "",
           "## What limits the reading", ""]  # fmt: skip
    md += [f"- every row: {limit}" for limit in table_limits(table)]
    missing = [
        k for k, part in verdicts.groupby("report_row", sort=False) if part["row"].isna().all()
    ]
    if missing:
        md.append(f"- not run here: {', '.join(missing)}")
    for key, part in verdicts.groupby("report_row", sort=False):
        if part["row"].notna().any() and part["limits"].iloc[0]:
            md.append(f"- {key}: {part['limits'].iloc[0]}")
    cats = category_frame(verdicts, table.categories)
    if not cats.empty:
        md += ["", "## Per category", "", markdown_table(cats)]
    return md + [""]
