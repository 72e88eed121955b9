"""Ablation grids: the YAML schema, its validation and the expansion into report rows.

A grid names the default training configuration, the ablation axes (each a list of named
variants that change one or more switches of the default), optional cartesian products of axes,
baseline rows (trained or not), training seeds, demonstrations per profile and evaluation options.
`Grid.rows()` turns it into the rows of the ablation table: one `Row` per configuration, each
labelled by the axis it belongs to. Nothing here imports torch or the simulator.
"""

from __future__ import annotations

import itertools
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bench.core.errors import ConfigError, UserError
from bench.core.schema import Checker, join, read_yaml
from bench.core.vocabulary import (
    ACTION_OUT_INITS,
    ARCHITECTURES,
    CHUNK,
    EVAL_CATEGORIES,
    FUTURE_TARGETS,
    INTERFACES,
    LAYER_NAMES,
    NO_TEACHER,
    REPLAN,
    STATE_LOSSES,
    STEMS,
    TEACHERS,
)

UNTRAINED_POLICIES = ("expert", "random")  # rows evaluated without training
DEFAULT_ROW = "default"
ROW_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.+-]*")  # row names become directory names
ROW_KEYS = ("name", "report_row")  # reserved keys of an axis variant; the rest are overrides
BASELINE_KEYS = ("name", "axis", "policy", "report_row")


def _choice(choices: tuple[str, ...]) -> Callable[[Checker, Any, str], Any]:
    return lambda c, v, p: c.string(v, p, choices)


def _positive_int(c: Checker, value: Any, path: str) -> int:
    return c.integer(value, path, lo=1)


def _layer(c: Checker, value: Any, path: str) -> int | str:
    if isinstance(value, str):
        return c.string(value, path, LAYER_NAMES)
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        c.fail(path, f"a layer number >= 1 or one of {', '.join(LAYER_NAMES)}", value)
    return value


def _weight(c: Checker, value: Any, path: str) -> float:
    return c.number(value, path, lo=0.0)


# The training switches a grid may set, with their validators. Every ablation axis of the report
# is one of these; `bench.training.trainer.resolve_config` checks the resolved combination at
# planning time.
SWITCHES: dict[str, Callable[[Checker, Any, str], Any]] = {
    "interface": _choice(INTERFACES),
    "teacher": _choice((NO_TEACHER, *TEACHERS)),
    "num_state_tokens": _positive_int,
    "extract_layer": _layer,
    "future_target": _choice(tuple(FUTURE_TARGETS)),
    "state_loss": _choice(STATE_LOSSES),
    "detach_predictor_input": lambda c, v, p: c.boolean(v, p),
    "video_loss_weight": _weight,
    "architecture": _choice(ARCHITECTURES),
    "blind": lambda c, v, p: c.boolean(v, p),
    "stem": _choice(STEMS),
    "action_out_init": _choice(ACTION_OUT_INITS),
    # A training-recipe switch, so that a row can differ from another in its augmentation alone
    # (e.g. `conv_bc_color`); `bench.training.trainer.TrainConfig.augment_color` documents it.
    "augment_color": _weight,  # a number >= 0; the trainer checks < 1 at planning time
    # The schedule as a row switch, for recipe levers (the batch size against the step count):
    # absolute values, the same at every profile, in place of the profile's own.
    "steps": _positive_int,
    "batch_size": _positive_int,
}


@dataclass(frozen=True)
class Row:
    """One row of the ablation table: a configuration, trained per seed unless `policy` is set."""

    name: str
    """Row label in the table, e.g. `states_16`; unique within the grid."""
    axis: str
    """The axis the row varies (`default`, `teacher`, ..., `baseline`, `reference`); the table
    groups rows by it."""
    overrides: dict[str, Any] = field(default_factory=dict)
    """Switches changed from the defaults (empty for the default row and untrained rows)."""
    config: dict[str, Any] = field(default_factory=dict)
    """The defaults with the overrides applied: what is handed to
    `bench.training.trainer.resolve_config`."""
    policy: str | None = None
    """`expert` or `random` for rows evaluated without training, else None (a trained row)."""
    report_row: str | None = None
    """The row of the ARPS report this row stands in for (`reference/arps_report.yaml`), if any."""
    source: str = ""
    """Where the row is defined in the grid file (e.g. `axes.state_capacity[0]`), for errors."""

    @property
    def trained(self) -> bool:
        return self.policy is None

    @property
    def teacher(self) -> str:
        return str(self.config.get("teacher", "none")) if self.trained else "none"


@dataclass(frozen=True)
class EvalOptions:
    """How every row is evaluated."""

    workers: int = 1
    """Rollout worker processes per evaluation job."""
    categories: tuple[str, ...] | None = None
    """Perturbation categories to evaluate (None: all of the suite's, plus in-domain)."""
    clean_arm: bool = True
    """Also roll out each perturbed variant's clean twin, for paired comparisons."""
    replan: int = REPLAN
    """Actions of each chunk executed before the policy is queried again (LeRobot's
    `n_action_steps`). Fewer means more closed-loop correction and more rendered queries."""


@dataclass(frozen=True)
class Grid:
    """A validated ablation grid file."""

    path: Path
    """The grid file."""
    suite: Path | None
    """Default suite to collect demos on and evaluate against (a CLI flag overrides it)."""
    profile: str
    """Default scale profile (`quick`, `mini`, `paper`; a CLI flag overrides it)."""
    defaults: dict[str, Any]
    """The default training configuration (switch -> value)."""
    axes: dict[str, tuple[Row, ...]]
    """Axis name -> its variant rows, in file order."""
    products: tuple[tuple[str, ...], ...]
    """Groups of axes whose variants are combined as cartesian products."""
    baselines: tuple[Row, ...]
    """Rows outside the axes: other architectures (trained) and references (untrained)."""
    seeds: dict[str, tuple[int, ...]] | tuple[int, ...]
    """Training seeds: one tuple for every profile, or profile -> tuple."""
    demos_per_task: dict[str, int]
    """Profile -> demonstration episodes collected per task."""
    demo_workers: int
    """Worker processes of the collection job."""
    eval: EvalOptions
    """Evaluation options of every row."""
    run_rows: dict[str, tuple[str, ...]] = field(default_factory=dict)
    """Profile -> the row or axis names a run of that profile covers when `--only` is not given
    (a profile without an entry runs every row): the embedded default's time budget fits a few
    rows, the full grid is one `--only all` or another profile away."""
    train: dict[str, dict[str, int | float | bool | str]] = field(default_factory=dict)
    """Profile -> training fields (`steps`, `batch_size`, ...) every trained row of the grid
    uses in place of the profile's: the grid's own budget (many rows share a time budget that
    one `train` command does not)."""

    def train_overrides(self, profile: str) -> dict[str, int | float | bool | str]:
        """The grid's training fields for `profile` (empty: the profile's own)."""
        return dict(self.train.get(profile, {}))

    def selected_rows(self, profile: str, only: tuple[str, ...] = ()) -> list[Row]:
        """The rows a run of `profile` covers: `only` (row or axis names; `all` for every row),
        else the grid's `rows:` entry for the profile, else every row. Unknown names raise
        ConfigError (from the grid file) or UserError (from `--only`)."""
        rows = self.rows()
        if only == ("all",):
            return rows
        names = only or self.run_rows.get(profile, ())
        if not names:
            return rows
        known = {r.name for r in rows} | {r.axis for r in rows}
        unknown = [name for name in names if name not in known]
        if unknown:
            listed = ", ".join(r.name for r in rows)
            if only:
                raise UserError(
                    f"--only {','.join(unknown)}: no such row or axis in {self.path} "
                    f"(rows: {listed}; or `all`)"
                )
            expected = f"row or axis names of the grid ({listed}), got {unknown}"
            raise ConfigError(str(self.path), join("rows", profile), expected)
        return [r for r in rows if r.name in names or r.axis in names]

    def rows(self) -> list[Row]:
        """Every table row: the default, each axis variant, the products, then the baselines."""
        rows = [Row(DEFAULT_ROW, DEFAULT_ROW, {}, dict(self.defaults), source="defaults")]
        for variants in self.axes.values():
            rows.extend(variants)
        for group in self.products:
            rows.extend(self._product_rows(group))
        rows.extend(self.baselines)
        return rows

    def seeds_for(self, profile: str) -> tuple[int, ...]:
        if isinstance(self.seeds, tuple):
            return self.seeds
        if profile not in self.seeds:
            raise ConfigError(str(self.path), "seeds", f"expected an entry for profile {profile!r}")
        return self.seeds[profile]

    def episodes_per_task(self, profile: str) -> int:
        if profile not in self.demos_per_task:
            raise ConfigError(
                str(self.path), "demos.episodes_per_task",
                f"expected an entry for profile {profile!r} (has: {sorted(self.demos_per_task)})",
            )  # fmt: skip
        return self.demos_per_task[profile]

    def _product_rows(self, group: tuple[str, ...]) -> list[Row]:
        rows = []
        index = self.products.index(group)
        for combo in itertools.product(*(self.axes[a] for a in group)):
            overrides: dict[str, Any] = {}
            for variant in combo:
                overrides.update(variant.overrides)
            rows.append(Row(
                name="+".join(v.name for v in combo), axis="+".join(group),
                overrides=overrides, config={**self.defaults, **overrides},
                source=f"products[{index}]",
            ))  # fmt: skip
        return rows


# ---------------------------------------------------------------------------------------------
# Parsing and validation.


def load_grid(path: str | Path) -> Grid:
    """Reads and validates a grid file; any problem raises ConfigError naming the field."""
    path = Path(path)
    c = Checker(path)
    top = c.mapping(
        read_yaml(path), "", required=("defaults", "axes", "demos"),
        optional=(
            "description", "suite", "profile", "seeds", "baselines", "products", "eval", "train",
            "rows",
        ),
    )  # fmt: skip
    defaults = _parse_switches(c, top["defaults"], "defaults")
    axes = _parse_axes(c, top["axes"], defaults)
    baselines = _parse_baselines(c, top.get("baselines", []) or [], defaults)
    products = _parse_products(c, top.get("products", []) or [], axes)
    episodes, demo_workers = _parse_demos(c, top["demos"])
    grid = Grid(
        path=path,
        suite=Path(c.string(top["suite"], "suite")) if top.get("suite") is not None else None,
        profile=c.string(top.get("profile", "quick"), "profile"),
        defaults=defaults,
        axes=axes,
        products=products,
        baselines=baselines,
        seeds=_parse_seeds(c, top.get("seeds", [0])),
        demos_per_task=episodes,
        demo_workers=demo_workers,
        eval=_parse_eval(c, top.get("eval", {}) or {}),
        run_rows=_parse_run_rows(c, top.get("rows", {}) or {}),
        train=_parse_train(c, top.get("train", {}) or {}),
    )
    _check_unique_names(c, grid)
    _check_train_overrides(c, grid)
    for profile in grid.run_rows:
        grid.selected_rows(profile)  # names checked against the rows
    return grid


def _parse_switches(c: Checker, raw: Any, path: str, reserved: tuple[str, ...] = ()) -> dict:
    """The training switches of a mapping (keys in `reserved` are skipped, not checked)."""
    if not isinstance(raw, Mapping):
        c.fail(path, "a mapping of training switches", type(raw).__name__)
    out: dict[str, Any] = {}
    for key, value in raw.items():
        if key in reserved:
            continue
        if key == "seed":
            c.fail(join(path, "seed"), "no seed here: list training seeds under `seeds`")
        if key not in SWITCHES:
            known = ", ".join(sorted(SWITCHES) + sorted(reserved))
            c.fail(join(path, str(key)), f"a known key (known: {known})")
        out[key] = SWITCHES[key](c, value, join(path, key))
    return out


def _parse_row_name(c: Checker, raw: Mapping, path: str) -> str:
    if "name" not in raw:
        c.fail(join(path, "name"), "a row name (e.g. states_16)")
    name = c.string(raw["name"], join(path, "name"))
    if not ROW_NAME.fullmatch(name):
        c.fail(join(path, "name"), "a name of letters, digits, _ . + - (no spaces)", name)
    return name


def _parse_report_row(c: Checker, raw: Mapping, path: str) -> str | None:
    value = raw.get("report_row")
    return None if value is None else c.string(value, join(path, "report_row"))


def _parse_axes(c: Checker, raw: Any, defaults: dict) -> dict[str, tuple[Row, ...]]:
    axes = c.mapping(raw, "axes")
    out: dict[str, tuple[Row, ...]] = {}
    for axis, variants in axes.items():
        if axis in (DEFAULT_ROW, "baseline", "reference") or not ROW_NAME.fullmatch(axis):
            c.fail(join("axes", axis), "an axis name other than default/baseline/reference")
        rows = []
        for i, item in enumerate(c.sequence(variants, join("axes", axis))):
            path = f"axes.{axis}[{i}]"
            if not isinstance(item, Mapping):
                c.fail(path, "a mapping with a name and the switches it changes", item)
            overrides = _parse_switches(c, item, path, reserved=ROW_KEYS)
            if not overrides:
                c.fail(path, "at least one switch changed from the defaults")
            rows.append(Row(
                name=_parse_row_name(c, item, path), axis=axis, overrides=overrides,
                config={**defaults, **overrides}, report_row=_parse_report_row(c, item, path),
                source=path,
            ))  # fmt: skip
        out[axis] = tuple(rows)
    return out


def _parse_baselines(c: Checker, raw: Any, defaults: dict) -> tuple[Row, ...]:
    rows = []
    for i, item in enumerate(c.sequence(raw, "baselines", min_len=0)):
        path = f"baselines[{i}]"
        if not isinstance(item, Mapping):
            c.fail(path, "a mapping with name, axis and either policy or switches", item)
        name = _parse_row_name(c, item, path)
        axis = c.string(item.get("axis", "baseline"), join(path, "axis"))
        policy = item.get("policy")
        overrides = _parse_switches(c, item, path, reserved=BASELINE_KEYS)
        if policy is not None:
            policy = c.string(policy, join(path, "policy"), UNTRAINED_POLICIES)
            if overrides:
                c.fail(join(path, next(iter(overrides))),
                       f"no training switches on an untrained row (policy: {policy})")  # fmt: skip
        rows.append(Row(
            name=name, axis=axis, overrides=overrides,
            config={} if policy else {**defaults, **overrides}, policy=policy,
            report_row=_parse_report_row(c, item, path), source=path,
        ))  # fmt: skip
    return tuple(rows)


def _parse_products(c: Checker, raw: Any, axes: dict) -> tuple[tuple[str, ...], ...]:
    groups = []
    for i, group in enumerate(c.sequence(raw, "products", min_len=0)):
        path = f"products[{i}]"
        names = c.sequence(group, path, min_len=2)
        for j, name in enumerate(names):
            if name not in axes:
                c.fail(f"{path}[{j}]", f"one of the axes ({', '.join(axes)})", name)
        if len(set(names)) != len(names):
            c.fail(path, "distinct axes", names)
        for a, b in itertools.combinations(names, 2):
            shared = {k for v in axes[a] for k in v.overrides} & {
                k for v in axes[b] for k in v.overrides
            }
            if shared:
                c.fail(path, f"axes that set different switches ({a} and {b} both set "
                       f"{', '.join(sorted(shared))})")  # fmt: skip
        groups.append(tuple(names))
    return tuple(groups)


def _parse_seeds(c: Checker, raw: Any) -> dict[str, tuple[int, ...]] | tuple[int, ...]:
    def seed_list(value: Any, path: str) -> tuple[int, ...]:
        seeds = tuple(c.each(c.sequence(value, path), path, lambda v, p: c.integer(v, p, lo=0)))
        if len(set(seeds)) != len(seeds):
            c.fail(path, "distinct seeds", list(seeds))
        return seeds

    if isinstance(raw, Mapping):
        return {str(p): seed_list(v, join("seeds", str(p))) for p, v in raw.items()}
    return seed_list(raw, "seeds")


def _parse_demos(c: Checker, raw: Any) -> tuple[dict[str, int], int]:
    demos = c.mapping(raw, "demos", required=("episodes_per_task",), optional=("workers",))
    per = c.mapping(demos["episodes_per_task"], "demos.episodes_per_task")
    if not per:
        c.fail("demos.episodes_per_task", "at least one profile -> episode count")
    episodes = {
        str(p): c.integer(n, join("demos.episodes_per_task", str(p)), 1) for p, n in per.items()
    }
    return episodes, c.integer(demos.get("workers", 1), "demos.workers", 1, 256)


def _parse_run_rows(c: Checker, raw: Any) -> dict[str, tuple[str, ...]]:
    """`rows: {profile: [row or axis name, ...]}`."""
    per = c.mapping(raw, "rows")
    out: dict[str, tuple[str, ...]] = {}
    for profile, names in per.items():
        path = join("rows", str(profile))
        out[str(profile)] = tuple(c.each(c.sequence(names, path), path, c.string))
    return out


GRID_TRAIN_FIELDS = {
    "steps": int,
    "batch_size": int,
    "snapshot_every": int,
    "lr": float,
    "ema": bool,
    "augment_color": float,
    "precision": str,
}


def _parse_train(c: Checker, raw: Any) -> dict[str, dict[str, int | float | bool | str]]:
    """`train: {profile: {field: value}}`, fields from GRID_TRAIN_FIELDS."""
    per = c.mapping(raw, "train")
    out: dict[str, dict[str, int | float | bool | str]] = {}
    for profile, fields_ in per.items():
        path = join("train", str(profile))
        entry = c.mapping(fields_, path, optional=tuple(GRID_TRAIN_FIELDS))
        out[str(profile)] = {k: _train_field(c, k, v, join(path, k)) for k, v in entry.items()}
    return out


def _train_field(c: Checker, name: str, value: Any, path: str) -> int | float | bool | str:
    kind = GRID_TRAIN_FIELDS[name]
    if kind is str:  # precision, the only text field
        from bench.training.precision import PRECISIONS

        return c.string(value, path, PRECISIONS)
    if kind is bool:
        return c.boolean(value, path)
    if kind is int:
        return c.integer(value, path, 0 if name == "snapshot_every" else 1)
    return c.number(value, path, lo=0.0)


def _parse_eval(c: Checker, raw: Any) -> EvalOptions:
    ev = c.mapping(raw, "eval", optional=("workers", "categories", "clean_arm", "replan"))
    categories = ev.get("categories")
    if categories is not None:
        path = "eval.categories"
        categories = tuple(
            c.each(c.sequence(categories, path), path, lambda v, p: c.string(v, p, EVAL_CATEGORIES))
        )
    return EvalOptions(
        workers=c.integer(ev.get("workers", 1), "eval.workers", 1, 256),
        categories=categories,
        clean_arm=c.boolean(ev.get("clean_arm", True), "eval.clean_arm"),
        replan=c.integer(ev.get("replan", REPLAN), "eval.replan", 1, CHUNK),
    )


def _check_train_overrides(c: Checker, grid: Grid) -> None:
    """A field set both grid-wide (`train:`) and by a row would be decided silently by one of
    them; the grid must say it once."""
    for profile, fields_ in grid.train.items():
        for row in grid.rows():
            both = sorted(set(fields_) & set(row.config))
            if both:
                c.fail(
                    join(join("train", profile), both[0]),
                    f"a field no row sets ({row.name!r} at {row.source} sets {both[0]} itself)",
                )


def _check_unique_names(c: Checker, grid: Grid) -> None:
    seen: dict[str, str] = {}
    for row in grid.rows():
        if row.name in seen:
            also = seen[row.name]
            c.fail(
                join(row.source, "name"), f"a unique row name ({row.name!r} is also used at {also})"
            )
        seen[row.name] = row.source
