"""Published figures of the ARPS report, and which of them each row of our table sits beside.

The figures are the project's copy of the report's tables (`suites/reference/arps_report.yaml`):
LIBERO in-domain averages and LIBERO-Plus success per category, in percent. They are published
results on LIBERO / LIBERO-Plus, never measurements of this project; reports print them as such.

Row names of our ablation grid follow the report's ablation names (`default`, `teacher_none`,
`states_16`, ...). Where the grid stands a smaller teacher in for a large one, the row name carries
the mini teacher's name and maps to the row of the teacher it stands in for:

| our row                              | published row                  |
|--------------------------------------|--------------------------------|
| `teacher_jepa-mini`, `teacher_jepa-broad`, `teacher_vjepa2` | `default` (V-JEPA2's) |
| `teacher_dino-mini`, `teacher_dino-broad`, `teacher_dinov2` | `teacher_dinov2` |
| `teacher_geom-mini`, `teacher_vggt`  | `teacher_vggt`                 |
| `states_32`, `layer_15`              | `default` (the default's M and layer) |
| `layer_last`                         | `layer_30` (the last of the report's 30 layers) |
| `fast_wam`                           | Fast-WAM (LIBERO-Plus Table 3, LIBERO Table 1) |
| any report ablation name             | itself                         |

Other rows (e.g. `oracle`, the scripted expert) have no published counterpart. A grid row's own
`report_row` (recorded with its evaluations) takes precedence over its name.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import yaml

from bench.core.errors import ConfigError, UserError
from bench.core.paths import REFERENCE_PATH
from bench.core.vocabulary import CATEGORIES

REFERENCE_LABEL = "published LIBERO / LIBERO-Plus figures (ARPS report), not measured here"

TEACHER_ALIASES = {
    "jepa-mini": "vjepa2",
    "dino-mini": "dinov2",
    "geom-mini": "vggt",
    "jepa-broad": "vjepa2",
    "dino-broad": "dinov2",
    "vjepa2": "vjepa2",
    "dinov2": "dinov2",
    "vggt": "vggt",
    "none": "none",
}
"""Teacher name in our row names -> the report's teacher it stands in for."""

ROW_ALIASES = {
    "teacher_vjepa2": "default",
    "states_32": "default",
    "layer_15": "default",
    "layer_last": "layer_30",
}
"""Our row name -> published ablation row, where the names differ (after teacher aliasing)."""

BASELINE_ROWS = {"fast_wam": "Fast-WAM"}
"""Our row name -> method name in the report's `libero_plus` / `libero` tables."""

ROW_ORDER = (
    "default",
    "teacher_none",
    "teacher_vggt",
    "teacher_dinov2",
    "states_16",
    "states_64",
    "states_128",
    "layer_1",
    "layer_30",
    "present_only",
    "near_future_only",
    "delta_only",
    "absolute_only",
    "detach_video",
    "no_video_loss",
    "jepa_dense",
    "fast_wam",
)
"""Published rows in the report's order (Tables 4 and 9, then the Fast-WAM baseline)."""


@dataclass(frozen=True)
class PublishedRow:
    """Published figures of one row, in percent (None where the report gives none)."""

    source: str
    """Where they come from, e.g. `ablations.teacher_dinov2` or `libero_plus.Fast-WAM`."""
    in_domain_average: float | None
    """LIBERO average success (Table 1 / Tables 4 and 9)."""
    categories: dict[str, float]
    """LIBERO-Plus success per perturbation category."""
    total: float | None
    """LIBERO-Plus Total (mean over all 10,030 variants)."""


def _number(value: object, path: Path, field: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(path, field, f"a number (percent), got {value!r}")
    return float(value)


def _section(data: dict, key: str, path: Path) -> dict:
    section = data.get(key)
    if not isinstance(section, dict):
        raise ConfigError(path, key, "a mapping of row name -> figures")
    return section


def _plus_row(figures: object, path: Path, field: str) -> tuple[dict[str, float], float | None]:
    """Categories and total of one LIBERO-Plus entry."""
    if not isinstance(figures, dict):
        raise ConfigError(path, field, "a mapping of category -> percent")
    unknown = set(figures) - set(CATEGORIES) - {"total"}
    if unknown:
        raise ConfigError(
            path, field, f"keys among {CATEGORIES + ('total',)}, got {sorted(unknown)}"
        )
    cats = {c: _number(figures[c], path, f"{field}.{c}") for c in CATEGORIES if c in figures}
    total = _number(figures["total"], path, f"{field}.total") if "total" in figures else None
    return cats, total


def _average(figures: object, path: Path, field: str) -> float | None:
    if figures is None:
        return None
    if not isinstance(figures, dict):
        raise ConfigError(path, field, "a mapping of LIBERO suite -> percent")
    return _number(figures["average"], path, f"{field}.average") if "average" in figures else None


def load_reference(path: str | Path = REFERENCE_PATH) -> dict[str, PublishedRow]:
    """Published rows keyed by our row name (`default`, `teacher_dinov2`, ..., `fast_wam`)."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"published figures not found at {path} (the project's copy of the report)")
    data = yaml.safe_load(path.read_text())
    if not isinstance(data, dict):
        raise ConfigError(path, "", "a mapping with sections `ablations`, `libero_plus`, `libero`")
    rows: dict[str, PublishedRow] = {}
    for name, entry in _section(data, "ablations", path).items():
        field = f"ablations.{name}"
        if not isinstance(entry, dict) or "libero_plus" not in entry:
            raise ConfigError(path, field, "a mapping with `axis`, `libero_plus` and `libero`")
        cats, total = _plus_row(entry["libero_plus"], path, f"{field}.libero_plus")
        average = _average(entry.get("libero"), path, f"{field}.libero")
        rows[name] = PublishedRow(field, average, cats, total)
    plus, libero = _section(data, "libero_plus", path), _section(data, "libero", path)
    for ours, method in BASELINE_ROWS.items():
        if method not in plus:
            raise ConfigError(path, f"libero_plus.{method}", "the published figures of the method")
        cats, total = _plus_row(plus[method], path, f"libero_plus.{method}")
        average = _average(libero.get(method), path, f"libero.{method}")
        rows[ours] = PublishedRow(f"libero_plus.{method}", average, cats, total)
    return rows


def published_row_name(name: str) -> str | None:
    """The published row our row `name` sits beside (see the module's table), or None."""
    if name.startswith("teacher_"):
        teacher = TEACHER_ALIASES.get(name.removeprefix("teacher_"))
        if teacher is None:
            return None
        name = f"teacher_{teacher}"
    name = ROW_ALIASES.get(name, name)
    return name if name in ROW_ORDER else None


def published_for(name: str, reference: dict[str, PublishedRow]) -> PublishedRow | None:
    """The published figures beside our row `name`, or None when the report has no such row."""
    key = published_row_name(name)
    return reference.get(key) if key is not None else None
