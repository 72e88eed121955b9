"""Invariance of the state to re-rendering: one simulator state, several looks.

Scenes: `scenes` in-domain episodes per task, evenly spaced over the suite's in-domain seeds. In
each, the scripted expert acts for `warmup_steps` steps (the same simulator states for every
checkpoint, and states like those of the demonstrations), then the simulator state is saved
(`get_state_dict`) and rendered
- clean;
- under each image corruption: every kind of `bench.sim.perturb.noise.corrupt` at the severity
  of each noise level of the suite (severity 3 when the suite has no noise category), applied to the
  clean third-person image as an evaluation does;
- under each camera, light and background level of the suite: `env.reset(variant)` rebuilds the
  scene with the perturbation, then `set_state_dict(saved)` puts the robot and objects back (a
  camera level moves the viewpoint, so it changes geometry as well as looks; the other two
  change looks only);
- under each language level of the suite: the clean rendering read with the level's rewritten
  instruction (a synonym, a reordering, a verbose or terse paraphrase of the same task), so only
  the words change;
- clean again after a rebuild (`clean / rerender`): checks that restoring the state reproduces
  the clean state (normalised distance about 0).

The robot and layout categories are not looked at here: they change the simulator state itself
(the arm's start, the objects' places), so the right action changes with them and a moved state
is no failure of invariance.

Distance: the cosine distance between the flattened clean and perturbed states, divided by the
mean cosine distance between the clean states of different scenes of the same task (1.0: the
perturbation moves the state as far as another episode of the task does); averaged over scenes.
The same for the action chunk the policy predicts from each view (`normalised_chunk_distance`):
the root-mean-square difference of the normalised chunks, divided by the mean between clean
chunks of different scenes of the task. Every view of a scene is denoised from the same noise
(seeded by the scene), so the chunk moves only because the observation does. A state that moves
while the chunk stays is a perturbation the action expert ignores; a chunk that moves as far as
another scene's is one that changes what the robot does.

For a model with an interface (ARPS, jepa_dense, fast_wam) the same distance is also taken of
the interface's input, the video expert's hidden states H_t of the current tokens at the feature
layer (`normalised_video_distance`): set beside Z_t's, it tells whether a perturbation moves the
video features already or whether the state predictor amplifies the move.

The blind control has no state; its chunk distances are the analysis's control: only the
language levels can move them, since it reads proprio and the instruction alone.

Success change: per category, perturbed-arm minus clean-arm success (points) over the variants
whose both arms are stored, in the evaluations of the same checkpoint on the same suite; empty
(with a note) when the results store holds none.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from bench.analysis.output import row
from bench.analysis.states import encode_with_video, predict_chunks
from bench.core.errors import UserError
from bench.core.vocabulary import APPEARANCE_CATEGORIES
from bench.policies.checkpoint import CheckpointPolicy
from bench.policies.expert import ExpertPolicy
from bench.policies.specs import legacy_checkpoint_identity, policy_identity
from bench.sim.env import EnvPool, SuiteEnv
from bench.sim.perturb.noise import corrupt
from bench.store import DB_NAME, Store
from bench.suite import NOISE_KINDS, Suite, Variant, stable_seed

RERENDERED = ("camera", *APPEARANCE_CATEGORIES)  # rebuilt scene, restored simulator state
CATEGORIES = ("noise", "language", *RERENDERED)
DEFAULT_SEVERITY = 3
BLIND_NOTE = "the blind control reads no images: no state, only its chunk (a control)"


@dataclass
class View:
    """One rendering of a saved simulator state."""

    scene: int  # index of the scene in the analysis
    task: str
    category: str  # "clean", "noise", "language", "camera", "light" or "background"
    condition: str  # e.g. "L3", "fog s3", "" (clean) or "rerender"
    images: dict[str, np.ndarray]
    proprio: np.ndarray
    instruction: str


def scene_variants(suite: Suite, scenes: int) -> list[Variant]:
    """`scenes` in-domain variants per task, evenly spaced over the suite's in-domain seeds."""
    if scenes < 2:
        raise UserError("--scenes: expected >= 2 (distances are normalised between scenes)")
    out = []
    for task in suite.tasks:
        pool = suite.in_domain(task)
        if len(pool) < 2:
            raise UserError(
                f"{suite.path}: in_domain.episodes: the invariance analysis needs at least 2 "
                f"in-domain scenes per task (distances are normalised between scenes), got "
                f"{len(pool)}"
            )
        pick = np.unique(np.linspace(0, len(pool) - 1, min(scenes, len(pool))).round())
        out += [pool[int(i)] for i in pick]
    return out


def severities(suite: Suite) -> list[int]:
    """The distinct corruption severities of the suite's noise levels."""
    cat = suite.categories.get("noise")
    if cat is None:
        return [DEFAULT_SEVERITY]
    return sorted({int(lv.params.get("severity", DEFAULT_SEVERITY)) for lv in cat.levels})


def warm_up(env: SuiteEnv, scene: Variant, steps: int) -> None:
    """Resets to the scene and lets the scripted expert act for `steps` steps (or to success)."""

    env.reset(scene)
    expert = ExpertPolicy()
    expert.reset(scene.task, scene.instruction, scene.seed)
    for _ in range(steps):
        action = expert.act(env.observe(render=False))[0]
        if env.step(action).success:
            break


def render_scene(
    env: SuiteEnv, suite: Suite, scene: Variant, index: int, warmup: int
) -> list[View]:
    """Every look of one saved simulator state (see the module docstring)."""
    warm_up(env, scene, warmup)
    saved = env.base.get_state_dict()

    def view(
        category: str, condition: str, images: dict[str, np.ndarray], instruction: str = ""
    ) -> View:
        text = instruction or scene.instruction
        return View(index, scene.task, category, condition, images, env.proprio(), text)

    clean = env.render()
    views = [view("clean", "", clean)]
    for severity in severities(suite):
        for kind in NOISE_KINDS:
            seed = stable_seed(suite.seed, f"{scene.id}/{kind}/{severity}")
            image = corrupt(clean["third_person"], kind, severity, seed)
            views.append(view("noise", f"{kind} s{severity}", {**clean, "third_person": image}))
    for level, variant in level_variants(suite, scene.task, "language", index):
        views.append(view("language", f"L{level}", clean, variant.instruction))
    for category in RERENDERED:
        for level, variant in level_variants(suite, scene.task, category, index):
            env.reset(variant)
            env.base.set_state_dict(saved)
            views.append(view(category, f"L{level}", env.render()))
    env.reset(scene)
    env.base.set_state_dict(saved)
    views.append(view("clean", "rerender", env.render()))
    return views


def level_variants(suite: Suite, task: str, category: str, index: int) -> list[tuple[int, Variant]]:
    """One variant per level of a category (the scene index picks among the level's variants)."""
    if category not in suite.categories:
        return []
    variants = suite.variants(task, category)
    out = []
    for level in suite.categories[category].levels:
        members = [v for v in variants if v.level == level.level]
        out.append((level.level, members[index % len(members)]))
    return out


def cosine_distance(a: np.ndarray, b: np.ndarray) -> float:
    a, b = a.reshape(-1).astype(np.float64), b.reshape(-1).astype(np.float64)
    cos = a @ b / max(np.linalg.norm(a) * np.linalg.norm(b), 1e-12)
    return max(0.0, float(1.0 - cos))  # equal states can round to a hair below 0


def rms_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Root-mean-square difference of two arrays (two action chunks)."""
    return float(np.sqrt(np.mean(np.square(a.astype(np.float64) - b.astype(np.float64)))))


# (distance, normaliser metric, normalised metric) of what a view is mapped to.
STATE_METRICS = (cosine_distance, "between_scene_distance", "normalised_distance")
CHUNK_METRICS = (rms_distance, "between_scene_chunk_distance", "normalised_chunk_distance")
VIDEO_METRICS = (cosine_distance, "between_scene_video_distance", "normalised_video_distance")


def distance_rows(
    name: str, views: list[View], states: np.ndarray, metrics: tuple = STATE_METRICS
) -> list[dict]:
    """Normalised distances per condition and per category, and the normaliser itself, of the
    states (or chunks, with CHUNK_METRICS) the views were mapped to."""
    distance, scale_metric, metric = metrics
    clean = {v.scene: z for v, z in zip(views, states, strict=True) if _is_clean(v)}
    tasks = {v.scene: v.task for v in views}
    between = [
        distance(clean[a], clean[b]) for a in clean for b in clean if a < b and tasks[a] == tasks[b]
    ]
    scale = max(float(np.mean(between)), 1e-12)
    by_condition: dict[tuple[str, str], list[float]] = {}
    for v, z in zip(views, states, strict=True):
        if not _is_clean(v):
            moved = distance(clean[v.scene], z) / scale
            by_condition.setdefault((v.category, v.condition), []).append(moved)
    for category in CATEGORIES:
        pooled = [x for (c, _), xs in by_condition.items() if c == category for x in xs]
        if pooled:
            by_condition[(category, "mean")] = pooled
    rows = [row("invariance", name, scale_metric, scale, len(between), "clean")]
    for (category, condition), values in by_condition.items():
        rows.append(
            row(
                "invariance",
                name,
                metric,
                float(np.mean(values)),
                len(values),
                category,
                condition,
            )
        )
    return rows


def _is_clean(view: View) -> bool:
    """The first clean rendering of a scene (the reference every other view is compared to)."""
    return view.category == "clean" and not view.condition


def invariance_rows(
    policies: dict[str, CheckpointPolicy],
    suite: Suite,
    pool: EnvPool,
    scenes: int,
    warmup_steps: int,
    results: Path | None,
    echo: Any = print,
) -> list[dict]:
    """Renders every scene once, encodes it with every policy, and pairs with stored success."""
    views: list[View] = []
    for index, scene in enumerate(scene_variants(suite, scenes)):
        views += render_scene(pool.get(scene.task), suite, scene, index, warmup_steps)
        echo(f"invariance: scene {scene.id} rendered ({len(views)} views so far)")
    third = np.stack([v.images["third_person"] for v in views])
    wrist = np.stack([v.images["wrist"] for v in views])
    proprio = np.stack([v.proprio for v in views]).astype(np.float32)
    instructions = [v.instruction for v in views]
    rows = []
    for name, policy in policies.items():
        if policy.cfg.blind:  # no state; its chunk is the control: images cannot move it
            rows.append(
                row("invariance", name, STATE_METRICS[1], np.nan, 0, "clean", note=BLIND_NOTE)
            )
        else:
            source = f"suite {suite.path}"
            states, video = encode_with_video(policy, third, wrist, proprio, instructions, source)
            rows += distance_rows(name, views, states)
            if video is not None:  # H_t before the state predictor: is a move the bottleneck's?
                rows += distance_rows(name, views, video, VIDEO_METRICS)
        scenes = [v.scene for v in views]
        chunks = predict_chunks(policy, third, wrist, proprio, instructions, scenes)
        rows += distance_rows(name, views, chunks, CHUNK_METRICS)
        rows += success_change_rows(name, policy.path, suite, results)
    return rows


# --------------------------------------------------------------------------- stored success


def success_change_rows(name: str, path: Path, suite: Suite, results: Path | None) -> list[dict]:
    """Perturbed - clean success (points) per category from the store, or empty with a note."""
    episodes, why = stored_episodes(path, suite, results)
    rows = []
    for category in CATEGORIES:
        if category not in suite.categories:
            continue
        change, pairs, note = np.nan, 0, why
        if episodes is not None:
            own = episodes[episodes["category"] == category]
            arms = own.pivot_table(
                index="variant_id", columns="arm", values="success", aggfunc="first"
            )
            if {"perturbed", "clean"} <= set(arms.columns):
                arms = arms.dropna(subset=["perturbed", "clean"])
                pairs = len(arms)
            if pairs:
                change = 100.0 * float(arms["perturbed"].mean() - arms["clean"].mean())
                note = ""
            else:
                note = f"no {category} variants with both arms stored for this checkpoint"
        rows.append(
            row("invariance", name, "success_change_points", change, pairs, category, "store", note)
        )
    return rows


def stored_episodes(
    path: Path, suite: Suite, results: Path | None
) -> tuple[pd.DataFrame | None, str]:
    """Error-free episodes of this checkpoint on this suite (latest row per variant and arm),
    matched by the run's policy path or by the checkpoint's identity hash."""

    if results is None or not (Path(results) / DB_NAME).is_file():
        return None, f"no results store ({results}): success change not available"
    store = Store(results, create=False)
    runs = store.runs_df()
    identities = {policy_identity(str(path)), legacy_checkpoint_identity(Path(path))}

    def same(run: pd.Series) -> bool:
        recorded = json.loads(run["config_json"]).get("policy")
        try:
            same_path = Path(run["policy"]).resolve() == Path(path).resolve()
        except (OSError, ValueError):
            same_path = False
        return same_path or recorded in identities

    matched = (
        runs[(runs["suite_hash"] == suite.raw_hash) & runs.apply(same, axis=1)]
        if len(runs)
        else runs
    )
    if matched.empty:
        return None, f"no evaluation of {path} on suite {suite.raw_hash} in {results}"
    episodes = store.episodes_df(list(matched["run_id"]))
    episodes = episodes[episodes["error"].isna()].sort_values("created_at")
    episodes = episodes.drop_duplicates(["variant_id", "arm"], keep="last")
    episodes = episodes.assign(success=episodes["success"].astype(float))
    return episodes, ""
