"""Perturbation suites: the YAML schema, validation and deterministic enumeration of variants.

A suite names ManiSkill3 tasks, two cameras, an in-domain split and seven perturbation categories
with graded levels. `Suite.variants()` enumerates stable ids such as `PickCube-v1/camera/L3/007`,
each with its resolved parameters and episode seed. Nothing here imports torch or the simulator.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from bench.core.errors import choices_hint
from bench.core.schema import Checker, join, read_yaml
from bench.core.vocabulary import CATEGORIES, IN_DOMAIN, VIEWS
from bench.tasks import TaskAdapter, get_adapter, import_adapter, register, registered_tasks

CONTROL_MODES = ("pd_ee_delta_pos",)
LANGUAGE_STYLES = ("synonym", "reordered", "verbose", "indirect", "terse")
NOISE_KINDS = ("gaussian_noise", "gaussian_blur", "motion_blur", "fog", "jpeg")
TEXTURES = ("solid", "checker", "stripes", "noise", "wood")
DISTRACTOR_SHAPES = ("box", "sphere", "cylinder")


@dataclass(frozen=True)
class ParamSpec:
    """One perturbation parameter: its kind, range and meaning (also rendered in the README)."""

    kind: str  # "number" | "integer" | "choice" | "choices" | "bool"
    lo: float | None = None
    hi: float | None = None
    choices: tuple[str, ...] = ()
    doc: str = ""


PARAMS: dict[str, dict[str, ParamSpec]] = {
    "camera": {
        "azimuth_deg": ParamSpec(
            "number", 0, 90, doc="orbit about the workspace centre, sign seeded"
        ),
        "elevation_deg": ParamSpec("number", -30, 45, doc="orbit up (+) or down (-)"),
        "distance_scale": ParamSpec("number", 0.5, 3.0, doc="camera-to-target distance factor"),
        "yaw_deg": ParamSpec("number", 0, 20, doc="in-place yaw, sign seeded"),
        "pitch_deg": ParamSpec("number", 0, 20, doc="in-place pitch, sign seeded"),
        "fov_deg": ParamSpec("number", -40, 40, doc="change of the vertical field of view"),
    },
    "robot": {
        "joint_offset_norm": ParamSpec(
            "number", 0, 1.0, doc="L2 norm (rad) of the initial arm-joint offset, seeded direction"
        ),
    },
    "language": {
        "style": ParamSpec("choice", choices=LANGUAGE_STYLES, doc="which rewrite bank is drawn"),
    },
    "light": {
        "ambient": ParamSpec("number", 0, 2, doc="ambient light level (default 0.3)"),
        "intensity": ParamSpec("number", 0, 6, doc="directional light intensity (default 1)"),
        "direction_deg": ParamSpec("number", 0, 85, doc="tilt of the key light from vertical"),
        "color_shift": ParamSpec("number", 0, 1, doc="strength of a seeded colour tint"),
        "shadows": ParamSpec("bool", doc="shadows of the key light on or off"),
        "fill": ParamSpec(
            "number", 0, 2, doc="overhead fill light relative to the key (default 0.5; clean 1)"
        ),
    },
    "background": {
        "table_texture": ParamSpec("choice", choices=TEXTURES, doc="generated table texture"),
        "floor_texture": ParamSpec("choice", choices=TEXTURES, doc="generated floor texture"),
        "color_distance": ParamSpec(
            "number", 0, 1, doc="blend weight of the seeded new colours over the original ones"
        ),
    },
    "noise": {
        "kinds": ParamSpec("choices", choices=NOISE_KINDS, doc="corruptions cycled over variants"),
        "severity": ParamSpec("integer", 1, 5, doc="corruption severity"),
    },
    "layout": {
        "target_displacement_cm": ParamSpec(
            "number", 0, 8, doc="shift of the manipulated object, seeded direction"
        ),
        "distractors": ParamSpec("integer", 0, 5, doc="added distractor primitives"),
    },
}


@dataclass(frozen=True)
class CameraSpec:
    width: int
    height: int


@dataclass(frozen=True)
class TaskSpec:
    """A suite task: the ManiSkill env id, its plain-words instruction and rewrite bank, and the
    adapter that names its objects (bench.tasks)."""

    env_id: str
    instruction: str
    max_episode_steps: int
    control_mode: str
    language_bank: dict[str, tuple[str, ...]]
    adapter: TaskAdapter


@dataclass(frozen=True)
class LevelSpec:
    level: int
    params: dict[str, Any]


@dataclass(frozen=True)
class CategorySpec:
    name: str
    variants_per_level: int
    levels: tuple[LevelSpec, ...]


@dataclass(frozen=True)
class Variant:
    """One episode configuration: a task, a perturbation (or none) and an episode seed.

    `params` are fully resolved (seeded signs, directions, colours, chosen rewrites), so a rollout
    needs nothing else to rebuild the episode.
    """

    id: str
    task: str
    category: str
    level: int
    index: int
    seed: int
    params: dict[str, Any]
    instruction: str

    @property
    def is_clean(self) -> bool:
        return self.category == IN_DOMAIN

    def clean_twin(self) -> Variant:
        """Same task and seed with no perturbation: the matched control arm."""
        return Variant(self.id, self.task, IN_DOMAIN, 0, self.index, self.seed, {}, "")

    def to_dict(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "task": self.task,
            "category": self.category,
            "level": self.level,
            "index": self.index,
            "seed": self.seed,
            "params": self.params,
            "instruction": self.instruction,
        }


@dataclass
class Suite:
    """A parsed, validated suite file."""

    path: Path
    name: str
    description: str
    seed: int
    cameras: dict[str, CameraSpec]
    tasks: dict[str, TaskSpec]
    in_domain_episodes: int
    in_domain_seed_start: int
    train_seed_start: int
    categories: dict[str, CategorySpec]
    raw_hash: str = field(default="")

    def instruction(self, task: str) -> str:
        return self.tasks[task].instruction

    def in_domain(self, task: str | None = None) -> list[Variant]:
        """The in-domain evaluation episodes: clean scenes on fixed seeds."""
        out = []
        for name in self._task_names(task):
            for k in range(self.in_domain_episodes):
                vid = f"{name}/{IN_DOMAIN}/L0/{k:03d}"
                out.append(
                    Variant(
                        vid,
                        name,
                        IN_DOMAIN,
                        0,
                        k,
                        self.in_domain_seed_start + k,
                        {},
                        self.tasks[name].instruction,
                    )
                )
        return out

    def variants(self, task: str | None = None, category: str | None = None) -> list[Variant]:
        """Perturbation variants in a stable order (task, category, level, index)."""
        if category is not None and category not in self.categories:
            known = [IN_DOMAIN, *self.categories]
            raise KeyError(
                f"category {category!r} is not in suite {self.name}{choices_hint(category, known)}"
            )
        out = []
        for name in self._task_names(task):
            for cat in self.categories.values():
                if category is not None and cat.name != category:
                    continue
                for lvl in cat.levels:
                    for k in range(cat.variants_per_level):
                        out.append(self._resolve(name, cat, lvl, k))
        return out

    def all_variants(self, task: str | None = None, category: str | None = None) -> list[Variant]:
        """In-domain episodes (unless a perturbation category is asked for) then perturbations."""
        ind = self.in_domain(task) if category in (None, IN_DOMAIN) else []
        pert = self.variants(task, category) if category != IN_DOMAIN else []
        return ind + pert

    def variant(self, variant_id: str) -> Variant:
        """Looks a variant up by id (raises KeyError with the id when unknown)."""
        parts = variant_id.split("/")
        if len(parts) == 4 and parts[0] in self.tasks:
            cat = parts[1] if parts[1] in self.categories or parts[1] == IN_DOMAIN else None
            for v in self.all_variants(parts[0], cat) if cat else []:
                if v.id == variant_id:
                    return v
        known = [v.id for v in self.all_variants()]
        raise KeyError(
            f"variant {variant_id!r} is not in suite {self.name} ({self.path})"
            f"{choices_hint(variant_id, known)}; `perturbation-suite list {self.path}` lists them"
        )

    def category_map(self) -> dict[str, tuple[str, int]]:
        """The stable variant id -> (category, level) map."""
        return {v.id: (v.category, v.level) for v in self.all_variants()}

    def _task_names(self, task: str | None) -> list[str]:
        if task is None:
            return list(self.tasks)
        if task not in self.tasks:
            hint = choices_hint(task, self.tasks)
            raise KeyError(f"task {task!r} is not in suite {self.name}{hint}")
        return [task]

    def _resolve(self, task: str, cat: CategorySpec, lvl: LevelSpec, k: int) -> Variant:
        vid = f"{task}/{cat.name}/L{lvl.level}/{k:03d}"
        seed = stable_seed(self.seed, vid)
        rng = np.random.default_rng(seed)
        params = RESOLVERS[cat.name](dict(lvl.params), rng, k)
        instruction = self.tasks[task].instruction
        if cat.name == "language":
            bank = self.tasks[task].language_bank[params["style"]]
            params["bank_index"] = k % len(bank)
            instruction = bank[params["bank_index"]]
        return Variant(vid, task, cat.name, lvl.level, k, seed, params, instruction)


def stable_seed(suite_seed: int, variant_id: str) -> int:
    """An episode seed that depends only on the suite seed and the variant id."""
    digest = hashlib.blake2b(f"{suite_seed}:{variant_id}".encode(), digest_size=8).digest()
    return int.from_bytes(digest, "little") % (2**31 - 1)


# ---------------------------------------------------------------------------------------------
# Resolution of level parameters into concrete, seeded episode parameters.


def _sign(rng: np.random.Generator) -> float:
    return float(rng.choice([-1.0, 1.0]))


def _resolve_camera(p: dict[str, Any], rng: np.random.Generator, k: int) -> dict[str, Any]:
    p.setdefault("elevation_deg", 0.0)
    p.setdefault("distance_scale", 1.0)
    p.setdefault("fov_deg", 0.0)
    p["azimuth_deg"] = _sign(rng) * float(p.get("azimuth_deg", 0.0))
    p["yaw_deg"] = _sign(rng) * float(p.get("yaw_deg", 0.0))
    p["pitch_deg"] = _sign(rng) * float(p.get("pitch_deg", 0.0))
    return p


def _resolve_robot(p: dict[str, Any], rng: np.random.Generator, k: int) -> dict[str, Any]:
    direction = rng.normal(size=7)
    p["direction"] = [round(float(x), 6) for x in direction / np.linalg.norm(direction)]
    return p


def _resolve_language(p: dict[str, Any], rng: np.random.Generator, k: int) -> dict[str, Any]:
    return p


def _resolve_light(p: dict[str, Any], rng: np.random.Generator, k: int) -> dict[str, Any]:
    p.setdefault("ambient", 0.3)
    p.setdefault("intensity", 1.0)
    p.setdefault("direction_deg", 45.0)
    p.setdefault("color_shift", 0.0)
    p.setdefault("shadows", True)
    p.setdefault("fill", 0.5)
    p["azimuth_deg"] = round(float(rng.uniform(0, 360)), 3)
    tint = rng.uniform(0, 1, size=3)
    color = 1.0 - p["color_shift"] * (1.0 - tint / tint.max())
    p["color"] = [round(float(c), 4) for c in color]
    return p


def _resolve_background(p: dict[str, Any], rng: np.random.Generator, k: int) -> dict[str, Any]:
    p.setdefault("table_texture", "solid")
    p.setdefault("floor_texture", "solid")
    p.setdefault("color_distance", 0.5)
    for part in ("table", "floor"):
        p[f"{part}_color"] = [round(float(c), 4) for c in rng.uniform(0.05, 0.95, size=3)]
        p[f"{part}_color2"] = [round(float(c), 4) for c in rng.uniform(0.05, 0.95, size=3)]
    p["texture_seed"] = int(rng.integers(0, 2**31 - 1))
    return p


def _resolve_noise(p: dict[str, Any], rng: np.random.Generator, k: int) -> dict[str, Any]:
    kinds = list(p.pop("kinds", NOISE_KINDS))
    p["kind"] = kinds[k % len(kinds)]
    p["noise_seed"] = int(rng.integers(0, 2**31 - 1))
    return p


def _resolve_layout(p: dict[str, Any], rng: np.random.Generator, k: int) -> dict[str, Any]:
    p.setdefault("target_displacement_cm", 0.0)
    p.setdefault("distractors", 0)
    p["displacement_angle_deg"] = round(float(rng.uniform(0, 360)), 3)
    p["distractor_shapes"] = [str(rng.choice(DISTRACTOR_SHAPES)) for _ in range(p["distractors"])]
    p["distractor_colors"] = [
        [round(float(c), 4) for c in rng.uniform(0.1, 0.9, size=3)] for _ in range(p["distractors"])
    ]
    p["placement_seed"] = int(rng.integers(0, 2**31 - 1))
    return p


RESOLVERS = {
    "camera": _resolve_camera,
    "robot": _resolve_robot,
    "language": _resolve_language,
    "light": _resolve_light,
    "background": _resolve_background,
    "noise": _resolve_noise,
    "layout": _resolve_layout,
}


# ---------------------------------------------------------------------------------------------
# Parsing and validation.


def load_suite(path: str | Path) -> Suite:
    """Reads and validates a suite file; any problem raises ConfigError naming the field."""
    path = Path(path)
    raw = read_yaml(path)
    c = Checker(path)
    top = c.mapping(
        raw,
        "",
        required=("name", "tasks", "cameras", "in_domain", "categories"),
        optional=("description", "seed"),
    )
    suite = Suite(
        path=path,
        name=c.string(top["name"], "name"),
        description=str(top.get("description", "")),
        seed=c.integer(top.get("seed", 0), "seed", 0),
        cameras=_parse_cameras(c, top["cameras"]),
        tasks=_parse_tasks(c, top["tasks"]),
        in_domain_episodes=0,
        in_domain_seed_start=0,
        train_seed_start=0,
        categories={},
    )
    ind = c.mapping(
        top["in_domain"],
        "in_domain",
        required=("episodes",),
        optional=("seed_start", "train_seed_start"),
    )
    suite.in_domain_episodes = c.integer(ind["episodes"], "in_domain.episodes", 1, 100_000)
    suite.in_domain_seed_start = c.integer(ind.get("seed_start", 0), "in_domain.seed_start", 0)
    suite.train_seed_start = c.integer(
        ind.get("train_seed_start", 1_000_000), "in_domain.train_seed_start", 0
    )
    suite.categories = _parse_categories(c, top["categories"], suite.tasks)
    suite.raw_hash = suite_hash(_with_task_defaults(raw, suite.tasks))
    return suite


def _with_task_defaults(raw: dict[str, Any], tasks: dict[str, TaskSpec]) -> dict[str, Any]:
    """The document with every task's instruction, bank and step limit that came from its
    adapter written in, so that the hash changes when an adapter's defaults do. A suite that
    spells them out hashes as its own content."""
    filled = {}
    for env_id, entry in raw["tasks"].items():
        spec, entry = tasks[env_id], dict(entry or {})
        entry.setdefault("instruction", spec.instruction)
        entry.setdefault("max_episode_steps", spec.max_episode_steps)
        entry.setdefault("language_bank", {k: list(v) for k, v in spec.language_bank.items()})
        filled[env_id] = entry
    return {**raw, "tasks": filled}


def suite_hash(raw: Any) -> str:
    """Hash of the parsed content (formatting and comments do not change it)."""
    blob = json.dumps(raw, sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


def _parse_cameras(c: Checker, raw: Any) -> dict[str, CameraSpec]:
    cams = c.mapping(raw, "cameras", required=VIEWS)
    out = {}
    for name, spec in cams.items():
        m = c.mapping(spec, f"cameras.{name}", required=("width", "height"))
        out[name] = CameraSpec(
            c.integer(m["width"], f"cameras.{name}.width", 16, 1024),
            c.integer(m["height"], f"cameras.{name}.height", 16, 1024),
        )
    return out


TASK_KEYS = ("adapter", "instruction", "language_bank", "max_episode_steps", "control_mode")


def _parse_tasks(c: Checker, raw: Any) -> dict[str, TaskSpec]:
    tasks = c.mapping(raw, "tasks")
    if not tasks:
        c.fail("tasks", "at least one task")
    out = {}
    for env_id, spec in tasks.items():
        path = f"tasks.{env_id}"
        m = c.mapping({} if spec is None else spec, path, optional=TASK_KEYS)
        adapter = _task_adapter(c, env_id, m.get("adapter"), path)
        out[env_id] = TaskSpec(
            env_id=env_id,
            instruction=c.string(m.get("instruction", adapter.instruction), f"{path}.instruction"),
            max_episode_steps=c.integer(
                m.get("max_episode_steps", adapter.max_episode_steps),
                f"{path}.max_episode_steps",
                1,
                10_000,
            ),
            control_mode=c.string(
                m.get("control_mode", "pd_ee_delta_pos"), f"{path}.control_mode", CONTROL_MODES
            ),
            language_bank=_parse_bank(c, m.get("language_bank", adapter.language_bank), path),
            adapter=adapter,
        )
    return out


def _task_adapter(c: Checker, env_id: str, spec: Any, path: str) -> TaskAdapter:
    """The registered adapter of `env_id`, or the one the suite names by import path (which is
    then registered in this process, so the expert policy finds it)."""
    if spec is None:
        try:
            return get_adapter(env_id)
        except KeyError:
            c.fail(
                path,
                f"a registered task ({', '.join(registered_tasks())}) or an "
                "`adapter: module.path:attr` naming a bench.tasks.TaskAdapter for it",
            )
    where = f"{path}.adapter"
    try:
        adapter = import_adapter(c.string(spec, where))
    except ValueError as err:
        c.fail(where, str(err), spec)
    if adapter.env_id != env_id:
        c.fail(where, f"an adapter for {env_id}", f"{spec} is for {adapter.env_id}")
    return register(adapter, replace=True)


def _parse_bank(c: Checker, raw: Any, path: str) -> dict[str, tuple[str, ...]]:
    bank = c.mapping(raw, f"{path}.language_bank", optional=LANGUAGE_STYLES)
    out = {}
    for style, items in bank.items():
        bp = f"{path}.language_bank.{style}"
        items = list(items) if isinstance(items, tuple) else items  # an adapter's default bank
        out[style] = tuple(c.each(c.sequence(items, bp), bp, c.string))
    return out


def _parse_categories(c: Checker, raw: Any, tasks: dict[str, TaskSpec]) -> dict[str, CategorySpec]:
    cats = c.mapping(raw, "categories", optional=CATEGORIES)
    out = {}
    for name in CATEGORIES:
        if name not in cats:
            continue
        path = f"categories.{name}"
        m = c.mapping(cats[name], path, required=("levels",), optional=("variants_per_level",))
        vpl = c.integer(m.get("variants_per_level", 1), f"{path}.variants_per_level", 1, 10_000)
        levels = [
            _parse_level(c, item, f"{path}.levels[{i}]", name, i)
            for i, item in enumerate(c.sequence(m["levels"], f"{path}.levels"))
        ]
        seen = [lv.level for lv in levels]
        if len(set(seen)) != len(seen):
            c.fail(f"{path}.levels", "distinct level numbers", seen)
        if name == "language":
            _check_language_banks(c, levels, tasks, path)
        out[name] = CategorySpec(name, vpl, tuple(levels))
    return out


def _parse_level(c: Checker, raw: Any, path: str, category: str, position: int) -> LevelSpec:
    specs = PARAMS[category]
    m = c.mapping(raw, path, optional=("level", *specs))
    level = c.integer(m.get("level", position + 1), join(path, "level"), 1, 5)
    params = {k: v for k, v in m.items() if k != "level"}
    if not params:
        c.fail(path, f"at least one parameter of {', '.join(specs)}")
    out: dict[str, Any] = {}
    for key, value in params.items():
        out[key] = _check_param(c, specs[key], value, join(path, key))
    return LevelSpec(level, out)


def _check_param(c: Checker, spec: ParamSpec, value: Any, path: str) -> Any:
    if spec.kind == "number":
        v = c.number(value, path, spec.lo, spec.hi)
        return v if not math.isnan(v) else c.fail(path, "a finite number", value)
    if spec.kind == "integer":
        return c.integer(value, path, int(spec.lo), int(spec.hi))
    if spec.kind == "choice":
        return c.string(value, path, spec.choices)
    if spec.kind == "choices":
        items = c.sequence(value, path)
        return [c.string(v, f"{path}[{i}]", spec.choices) for i, v in enumerate(items)]
    return c.boolean(value, path)


def _check_language_banks(
    c: Checker, levels: list[LevelSpec], tasks: dict[str, TaskSpec], path: str
) -> None:
    for i, lvl in enumerate(levels):
        style = lvl.params.get("style")
        if style is None:
            c.fail(f"{path}.levels[{i}].style", "a rewrite style for the language category")
        for env_id, task in tasks.items():
            if style not in task.language_bank:
                c.fail(
                    f"tasks.{env_id}.language_bank.{style}",
                    f"a bank of rewrites for style {style!r} used by {path}.levels[{i}]",
                )
            for text in task.language_bank[style]:
                if text.strip().lower() == task.instruction.strip().lower():
                    c.fail(
                        f"tasks.{env_id}.language_bank.{style}",
                        "rewrites that differ from the original instruction",
                        text,
                    )


def describe_levels(path: str | Path) -> str:
    """A Markdown table: category, parameter, allowed range, meaning and the value per level."""
    suite = load_suite(path)
    levels = sorted({lv.level for c in suite.categories.values() for lv in c.levels})
    head = "| category | parameter | allowed | meaning | " + " | ".join(f"L{n}" for n in levels)
    lines = [head + " |", "|" + "---|" * (4 + len(levels))]
    for cat in suite.categories.values():
        by_level = {lv.level: lv.params for lv in cat.levels}
        for name, spec in PARAMS[cat.name].items():
            allowed = (
                f"{spec.lo:g}..{spec.hi:g}"
                if spec.kind in ("number", "integer")
                else "true/false"
                if spec.kind == "bool"
                else " / ".join(spec.choices)
            )
            cells = [_fmt(by_level.get(n, {}).get(name, "")) for n in levels]
            lines.append(
                f"| {cat.name} | `{name}` | {allowed} | {spec.doc} | " + " | ".join(cells) + " |"
            )
    return "\n".join(lines)


def _fmt(value: Any) -> str:
    if isinstance(value, list):
        return "all" if set(value) == set(NOISE_KINDS) else ", ".join(map(str, value))
    return f"{value:g}" if isinstance(value, float) else str(value)
