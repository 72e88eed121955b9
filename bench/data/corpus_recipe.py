"""The pretraining corpus's recipe, and the scene ranges it samples clear of the evaluated suite.

A broad teacher (`jepa-broad`, `dino-broad`) is pretrained on video of the built-in tasks other
than the evaluated suite's, under visual randomisation (camera, light, table and floor, distractor
objects). For its verdicts to mean anything, no corpus scene may be a test scene: the corpus
never records an evaluated task, and every randomised value keeps clear of every level of the
evaluated suite. "Clear of" is defined per parameter, from the values the suite itself resolves
for its variants (`Suite.variants()`, every task and level):

- **a number a level sets** (camera azimuth, elevation, distance, yaw, pitch, field of view;
  ambient, key intensity, tilt, colour shift and fill of the light; the table/floor colour
  distance; the displacement and the number of distractors): the corpus samples from its own
  range with an open window of half-width `m` removed around every level value, where
  `m = margin x` the smallest gap between distinct values of {the unperturbed scene's value} and
  the level values (a quarter of the step from clean to the first level, by default). Where the
  suite draws the sign per variant (azimuth, yaw, pitch), magnitudes are compared;
- **a choice a level sets** (table and floor texture): the levels' values are left out of the
  choices;
- **a value the suite draws per variant from the level's seed** (the light's azimuth and tint,
  the table, floor and distractor colours, the texture and placement seeds): no corpus value
  lies within a tolerance of any evaluated variant's (1 degree, 0.03 per colour channel, or
  equality for seeds);
- **free**: where every value occurs at some test level, exclusion would forbid the parameter
  altogether (the key light's shadows are on at one level and off at the other; boxes, spheres
  and cylinders all occur as distractors). Such a parameter varies freely: a corpus scene still
  differs from every level in each of its numeric parameters.

Categories the corpus does not randomise (robot, noise, language) are left as the task builds
them. A scene factor left clean (`clean_share` of the time) is the unperturbed scene, which is
no level. `bench.data.corpus` records every sampled value with its episode; `violations` checks
a record against the suite.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from bench.core.errors import UserError
from bench.suite import DISTRACTOR_SHAPES, TEXTURES, Suite

Interval = tuple[float, float]
Key = tuple[str, str]  # (category, parameter)
SOURCES = ("expert", "noisy_expert", "explore")
FACTORS = ("camera", "light", "background", "layout")  # scene categories the corpus randomises
ANGLE_TOLERANCE = 1.0  # degrees between a corpus light azimuth and any evaluated variant's
COLOUR_TOLERANCE = 0.03  # largest per-channel difference under which two colours count as one
FALLBACK_SPAN = 0.05  # margin as a fraction of the range where only one value is known


@dataclass(frozen=True)
class Param:
    """A number the corpus samples: its range, its value in the unperturbed scene, and how the
    suite states it."""

    lo: float
    hi: float
    neutral: float
    signed: bool = False  # the suite draws the sign per variant: magnitudes are compared
    integer: bool = False


# Ranges of the corpus (before the windows around the suite's levels are taken out). Neutral
# values are ManiSkill's unperturbed scene: ambient 0.3, a white key light of intensity 1 from
# (1, 1, -1) (54.7 degrees from vertical) and a fill as bright, no retexturing, no distractors.
PARAMS: dict[str, dict[str, Param]] = {
    "camera": {
        "azimuth_deg": Param(0, 70, 0, signed=True),
        "elevation_deg": Param(-10, 30, 0),
        "distance_scale": Param(0.8, 2.0, 1.0),
        "yaw_deg": Param(0, 12, 0, signed=True),
        "pitch_deg": Param(0, 12, 0, signed=True),
        "fov_deg": Param(-10, 20, 0),
    },
    "light": {
        "ambient": Param(0.05, 1.1, 0.3),
        "intensity": Param(0.4, 3.0, 1.0),
        "direction_deg": Param(5, 80, 54.7),
        "color_shift": Param(0, 0.8, 0),
        "fill": Param(0.2, 1.2, 1.0),
    },
    "background": {"color_distance": Param(0.15, 1.0, 0.0)},
    # No displacement: each task's own initial-state randomisation places its objects.
    "layout": {
        "target_displacement_cm": Param(0, 0, 0),
        "distractors": Param(1, 5, 0, integer=True),
    },
}
CHOICES: dict[Key, tuple[str, ...]] = {
    ("background", "table_texture"): TEXTURES,
    ("background", "floor_texture"): TEXTURES,
}
FREE: dict[Key, tuple[Any, ...]] = {
    ("light", "shadows"): (True, False),
    ("layout", "distractor_shapes"): DISTRACTOR_SHAPES,
}
COLOURS: tuple[Key, ...] = (
    ("light", "color"),
    ("background", "table_color"),
    ("background", "table_color2"),
    ("background", "floor_color"),
    ("background", "floor_color2"),
    ("layout", "distractor_colors"),
)
ANGLES: tuple[Key, ...] = (("light", "azimuth_deg"),)
SEEDS: tuple[Key, ...] = (("background", "texture_seed"), ("layout", "placement_seed"))


@dataclass(frozen=True)
class CorpusRecipe:
    """What a corpus records; one per profile (`RECIPES`). Its hash names the corpus."""

    frames: int
    """camera frames to record at least (episodes x (T+1) x 2 cameras); whole episodes"""
    sources: tuple[tuple[str, float], ...] = (
        ("expert", 0.4), ("noisy_expert", 0.3), ("explore", 0.3),
    )  # fmt: skip
    """source kind -> share of the episodes: the scripted expert, the expert with correlated
    action noise, and exploratory end-effector motion"""
    clean_share: float = 0.2
    """probability that each scene factor (camera, light, background, distractors) is left as
    the task builds it"""
    max_steps: int = 80
    """step cap of an expert or noisy episode (below the task's own limit where that is longer)"""
    explore_steps: int = 48
    """steps of an exploratory episode"""
    noise_std: tuple[float, float] = (0.15, 0.5)
    """range of the per-episode standard deviation of the noisy expert's xyz action noise"""
    noise_correlation: float = 0.7
    """step-to-step correlation of that noise (an AR(1) process)"""
    margin: float = 0.25
    """half-width of the window around each level value, as a fraction of the smallest gap
    between the parameter's distinct values (clean and levels)"""
    seed: int = 0
    """seed of the plan: tasks, sources and every sampled value follow from it and the index"""
    seed_start: int = 3_000_000
    """environment seed of episode 0 (episode i resets on seed_start + i)"""

    def to_dict(self) -> dict[str, Any]:
        return json.loads(json.dumps(asdict(self)))

    def hash(self) -> str:
        blob = json.dumps({"recipe": self.to_dict(), "ranges": _ranges_dict()}, sort_keys=True)
        return hashlib.sha256(blob.encode()).hexdigest()[:16]


def _ranges_dict() -> dict[str, Any]:
    """The sampled ranges, part of the recipe's identity: editing a range renames the corpus."""
    return {
        "params": {c: {k: asdict(p) for k, p in ps.items()} for c, ps in PARAMS.items()},
        "choices": {"/".join(k): list(v) for k, v in CHOICES.items()},
        "tolerances": [ANGLE_TOLERANCE, COLOUR_TOLERANCE, FALLBACK_SPAN],
    }


RECIPES = {
    # 100 quick PushCube demonstrations hold 2,686 camera frames (1,243 actions): 20.8 x that.
    "quick": CorpusRecipe(frames=56_000),
    "mini": CorpusRecipe(frames=160_000),
    "paper": CorpusRecipe(frames=1_600_000, max_steps=150, explore_steps=96),
}


def recipe_for(profile: str) -> CorpusRecipe:
    if profile not in RECIPES:
        raise UserError(f"unknown corpus profile {profile!r}: expected one of {', '.join(RECIPES)}")
    return RECIPES[profile]


# ---------------------------------------------------------------------------------------------
# What the evaluated suite's levels hold, and the windows kept clear of them.


@dataclass
class Exclusion:
    """The values of the evaluated suite the corpus keeps clear of (see the module docstring)."""

    suite_hash: str
    tasks: frozenset[str]
    levels: dict[Key, list[float]] = field(default_factory=dict)
    """level values of each number (magnitudes for signed parameters), sorted"""
    margins: dict[Key, float] = field(default_factory=dict)
    choices: dict[Key, set[str]] = field(default_factory=dict)
    colours: dict[Key, np.ndarray] = field(default_factory=dict)
    angles: dict[Key, np.ndarray] = field(default_factory=dict)
    seeds: dict[Key, set[int]] = field(default_factory=dict)
    episode_seeds: set[int] = field(default_factory=set)

    def windows(self, key: Key) -> list[Interval]:
        m = self.margins.get(key, 0.0)
        return [(v - m, v + m) for v in self.levels.get(key, [])]


def exclusion_of(suite: Suite, recipe: CorpusRecipe) -> Exclusion:
    """Every value the suite's variants resolve to, per parameter, and the margins around them."""
    ex = Exclusion(suite.raw_hash, frozenset(suite.tasks))
    ex.episode_seeds = {v.seed for v in suite.all_variants()}
    for v in suite.variants():
        for name, value in v.params.items():
            _collect(ex, (v.category, name), value)
    for category, params in PARAMS.items():
        for name, p in params.items():
            key = (category, name)
            values = sorted({abs(x) if p.signed else x for x in ex.levels.get(key, [])})
            ex.levels[key] = values
            distinct = sorted({p.neutral, *values})
            gaps = np.diff(distinct)
            span = recipe.margin * float(gaps.min()) if len(gaps) else FALLBACK_SPAN * (p.hi - p.lo)
            ex.margins[key] = span
    return ex


def _collect(ex: Exclusion, key: Key, value: Any) -> None:
    """Files one resolved variant value under its kind."""
    if key in COLOURS:
        rows = value if key == ("layout", "distractor_colors") else [value]
        if rows:
            old = ex.colours.get(key, np.zeros((0, 3)))
            ex.colours[key] = np.concatenate([old, np.asarray(rows, float).reshape(-1, 3)])
    elif key in ANGLES:
        ex.angles[key] = np.append(ex.angles.get(key, np.zeros(0)), float(value))
    elif key in SEEDS:
        ex.seeds.setdefault(key, set()).add(int(value))
    elif key in CHOICES:
        ex.choices.setdefault(key, set()).add(str(value))
    elif isinstance(value, bool | str | list) or value is None:
        return  # free values (shadows, shapes) and descriptive ones (noise kinds, styles)
    elif key[0] in PARAMS and key[1] in PARAMS[key[0]]:
        ex.levels.setdefault(key, []).append(float(value))


def allowed_intervals(ex: Exclusion, key: Key) -> list[Interval]:
    """The corpus range of a number with the open windows around the suite's values taken out
    (closed pieces: a value exactly `m` from a level is allowed); integers as one-point pieces."""
    p = PARAMS[key[0]][key[1]]
    if p.integer:
        return [(k, k) for k in range(int(p.lo), int(p.hi) + 1) if _clear(ex, key, k)]
    pieces = [(float(p.lo), float(p.hi))]
    for w_lo, w_hi in ex.windows(key):
        cut = []
        for lo, hi in pieces:
            if hi <= w_lo or lo >= w_hi:  # apart from the window
                cut.append((lo, hi))
                continue
            if lo <= w_lo:
                cut.append((lo, w_lo))
            if hi >= w_hi:
                cut.append((w_hi, hi))
        pieces = cut
    fixed = p.lo == p.hi  # a parameter held at one value: a point, kept when clear
    return [(lo, hi) for lo, hi in pieces if hi > lo or (fixed and _clear(ex, key, lo))]


def allowed_choices(ex: Exclusion, key: Key) -> tuple[str, ...]:
    return tuple(c for c in CHOICES[key] if c not in ex.choices.get(key, set()))


def check_recipe(ex: Exclusion) -> None:
    """UserError when some parameter has nothing left to sample."""
    for category, params in PARAMS.items():
        for name in params:
            if not allowed_intervals(ex, (category, name)):
                raise UserError(
                    f"corpus: {category}.{name}: every value of the corpus range lies within "
                    f"{ex.margins[(category, name)]:g} of a level of the evaluated suite"
                )
    for key in CHOICES:
        if not allowed_choices(ex, key):
            raise UserError(f"corpus: {'.'.join(key)}: every choice occurs at a test level")


def _clear(ex: Exclusion, key: Key, value: float) -> bool:
    p = PARAMS[key[0]][key[1]]
    x = abs(value) if p.signed else value
    return all(abs(x - v) >= ex.margins[key] for v in ex.levels.get(key, []))


# ---------------------------------------------------------------------------------------------
# Sampling one episode's scene.


def sample_scene(rng: np.random.Generator, recipe: CorpusRecipe, ex: Exclusion) -> dict:
    """category -> resolved params of that perturbation (empty: left as the task builds it)."""
    scene: dict[str, dict[str, Any]] = {}
    for factor in FACTORS:
        if rng.random() < recipe.clean_share:
            scene[factor] = {}
            continue
        scene[factor] = _SAMPLERS[factor](rng, ex)
    return scene


def _number(rng: np.random.Generator, ex: Exclusion, category: str, name: str) -> float:
    key, p = (category, name), PARAMS[category][name]
    pieces = allowed_intervals(ex, key)
    lengths = np.array([hi - lo for lo, hi in pieces], float)
    weights = lengths / lengths.sum() if lengths.sum() > 0 else None
    while True:  # a draw that rounding carries onto a window's edge is drawn again
        lo, hi = pieces[int(rng.choice(len(pieces), p=weights))]
        value = float(lo if p.integer else rng.uniform(lo, hi))
        if p.signed:
            value *= float(rng.choice([-1.0, 1.0]))
        value = int(value) if p.integer else round(value, 4)
        if _clear(ex, key, value):
            return value


def _numbers(rng: np.random.Generator, ex: Exclusion, category: str) -> dict[str, Any]:
    return {name: _number(rng, ex, category, name) for name in PARAMS[category]}


def _colour(rng: np.random.Generator, ex: Exclusion, key: Key, lo: float, hi: float) -> list:
    taken = ex.colours.get(key, np.zeros((0, 3)))
    for _ in range(1000):
        colour = rng.uniform(lo, hi, size=3)
        if not len(taken) or np.abs(taken - colour).max(1).min() >= COLOUR_TOLERANCE:
            return [round(float(c), 4) for c in colour]
    raise UserError(f"corpus: no colour clear of the evaluated suite's {'.'.join(key)}")


def _seed(rng: np.random.Generator, ex: Exclusion, key: Key) -> int:
    while True:
        seed = int(rng.integers(0, 2**31 - 1))
        if seed not in ex.seeds.get(key, set()):
            return seed


def _camera(rng: np.random.Generator, ex: Exclusion) -> dict[str, Any]:
    return _numbers(rng, ex, "camera")


def _light(rng: np.random.Generator, ex: Exclusion) -> dict[str, Any]:
    p = _numbers(rng, ex, "light")
    p["shadows"] = bool(rng.random() < 0.5)
    taken = ex.angles.get(("light", "azimuth_deg"), np.zeros(0))
    while True:
        azimuth = float(rng.uniform(0, 360))
        gap = np.abs((taken - azimuth + 180) % 360 - 180)
        if not len(gap) or gap.min() >= ANGLE_TOLERANCE:
            break
    p["azimuth_deg"] = round(azimuth, 3)
    taken_c = ex.colours.get(("light", "color"), np.zeros((0, 3)))
    for _ in range(1000):  # the tint, as the suite's resolver forms it from the colour shift
        tint = rng.uniform(0, 1, size=3)
        colour = 1.0 - p["color_shift"] * (1.0 - tint / tint.max())
        if not len(taken_c) or np.abs(taken_c - colour).max(1).min() >= COLOUR_TOLERANCE:
            break
    else:
        raise UserError("corpus: no light colour clear of the evaluated suite's")
    p["color"] = [round(float(c), 4) for c in colour]
    return p


def _background(rng: np.random.Generator, ex: Exclusion) -> dict[str, Any]:
    p: dict[str, Any] = _numbers(rng, ex, "background")
    for part in ("table", "floor"):
        key = ("background", f"{part}_texture")
        p[key[1]] = str(rng.choice(allowed_choices(ex, key)))
        for suffix in ("color", "color2"):
            name = f"{part}_{suffix}"
            p[name] = _colour(rng, ex, ("background", name), 0.05, 0.95)
    p["texture_seed"] = _seed(rng, ex, ("background", "texture_seed"))
    return p


def _layout(rng: np.random.Generator, ex: Exclusion) -> dict[str, Any]:
    p: dict[str, Any] = _numbers(rng, ex, "layout")
    count = int(p["distractors"])
    p["displacement_angle_deg"] = 0.0
    p["distractor_shapes"] = [str(rng.choice(DISTRACTOR_SHAPES)) for _ in range(count)]
    key = ("layout", "distractor_colors")
    p["distractor_colors"] = [_colour(rng, ex, key, 0.1, 0.9) for _ in range(count)]
    p["placement_seed"] = _seed(rng, ex, ("layout", "placement_seed"))
    return p


_SAMPLERS = {"camera": _camera, "light": _light, "background": _background, "layout": _layout}


# ---------------------------------------------------------------------------------------------
# Checking a recorded episode.


def violations(record: dict[str, Any], ex: Exclusion) -> list[str]:
    """What in one episode's record coincides with the evaluated suite (empty: nothing)."""
    out = []
    if record["task"] in ex.tasks:
        out.append(f"episode {record['index']}: task {record['task']} is evaluated")
    if int(record["seed"]) in ex.episode_seeds:
        out.append(f"episode {record['index']}: seed {record['seed']} is an evaluation seed")
    for category, params in record["scene"].items():
        for name, value in params.items():
            problem = _value_problem(ex, (category, name), value)
            if problem:
                out.append(f"episode {record['index']}: {category}.{name} = {value!r}: {problem}")
    return out


def _value_problem(ex: Exclusion, key: Key, value: Any) -> str | None:
    if key in FREE or key == ("layout", "displacement_angle_deg"):
        return None
    if key in CHOICES:
        return "a test level's choice" if value in ex.choices.get(key, set()) else None
    if key in SEEDS:
        return "a test variant's seed" if int(value) in ex.seeds.get(key, set()) else None
    if key in ANGLES:
        taken = ex.angles.get(key, np.zeros(0))
        gap = np.abs((taken - float(value) + 180) % 360 - 180)
        near = len(gap) and gap.min() < ANGLE_TOLERANCE
        return "within 1 degree of a test variant's" if near else None
    if key in COLOURS:
        taken = ex.colours.get(key, np.zeros((0, 3)))
        rows = np.asarray(value if key == ("layout", "distractor_colors") else [value], float)
        if len(taken) and len(rows):
            if np.abs(taken[None] - rows.reshape(-1, 1, 3)).max(-1).min() < COLOUR_TOLERANCE:
                return "a test variant's colour"
        return None
    if key[0] in PARAMS and key[1] in PARAMS[key[0]]:
        return None if _clear(ex, key, float(value)) else "within the margin of a test level"
    return f"a parameter the corpus does not sample ({'.'.join(key)})"
