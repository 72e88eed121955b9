"""How far a teacher's field moves when one simulator state is rendered under a suite's levels.

The teacher-side counterpart of `bench.analysis.invariance` (which looks at a trained policy's
state and chunk): the same scenes, the same restore of a saved simulator state under a rebuilt
scene, the same normalisation, applied to the field a teacher computes.

Scenes: `scenes` in-domain episodes per task, evenly spaced over the suite's in-domain seeds. In
each, the scripted expert acts for `warmup_steps` steps and the simulator state is saved after
every step. The teacher's clip of the last step u is the four states (u-12, u-8, u-4, u),
clamped at 0, as in the cache (`bench.data.timeline.teacher_clip_indices`). Looks: clean; each
camera, light and background level of the suite (`env.reset(variant)` rebuilds the scene, then
each of the clip's four states is restored and rendered); clean again after a rebuild
(`clean / rerender`, about 0: the restore is exact).

Field: both cameras' 8 x 8 grids side by side (128 x D), z-scored with the dataset's cache
statistics (what training reads). Distance: the cosine distance between the flattened clean and
perturbed fields, divided by the mean cosine distance between the clean fields of different
scenes of the task (1.0: the level moves the field as far as another episode does); per level
and per category (`mean`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from bench.analysis.invariance import View, distance_rows, level_variants, scene_variants
from bench.data.timeline import teacher_clip_indices
from bench.policies.expert import ExpertPolicy
from bench.sim.env import EnvPool, SuiteEnv
from bench.suite import Suite, Variant
from models.teachers import TeacherAdapter, two_view_layout

LOOKED_AT = ("camera", "light", "background")
ANALYSIS = "field_invariance"


def saved_states(env: SuiteEnv, scene: Variant, steps: int) -> list[dict]:
    """The simulator state at reset and after each of the expert's first `steps` steps."""
    env.reset(scene)
    expert = ExpertPolicy()
    expert.reset(scene.task, scene.instruction, scene.seed)
    states = [env.base.get_state_dict()]
    for _ in range(steps):
        action = expert.act(env.observe(render=False))[0]
        done = env.step(action).success
        states.append(env.base.get_state_dict())
        if done:
            break
    return states


def render_clip(env: SuiteEnv, variant: Variant, states: list[dict]) -> dict[str, np.ndarray]:
    """Both cameras' frames [4, H, W, 3] of the clip ending at the last state, under `variant`."""
    env.reset(variant)
    frames: dict[str, list[np.ndarray]] = {"third_person": [], "wrist": []}
    for index in teacher_clip_indices(len(states) - 1):
        env.base.set_state_dict(states[index])
        images = env.render()
        for view in frames:
            frames[view].append(images[view])
    return {view: np.stack(clip) for view, clip in frames.items()}


def scene_views(env: SuiteEnv, suite: Suite, scene: Variant, index: int, warmup: int) -> list[View]:
    """Every look of one scene's clip (see the module docstring)."""
    states = saved_states(env, scene, warmup)

    def view(category: str, condition: str, variant: Variant) -> View:
        images = render_clip(env, variant, states)
        return View(index, scene.task, category, condition, images, np.zeros(0), "")

    views = [view("clean", "", scene)]
    for category in LOOKED_AT:
        for level, variant in level_variants(suite, scene.task, category, index):
            views.append(view(category, f"L{level}", variant))
    views.append(view("clean", "rerender", scene))
    return views


def render_views(
    suite: Suite, scenes: int, warmup: int, echo: Callable[[str], Any] | None = None
) -> list[View]:
    """The looks of every scene; the simulator is needed only here, once for all teachers."""
    pool = EnvPool(suite)
    views: list[View] = []
    try:
        for index, scene in enumerate(scene_variants(suite, scenes)):
            views += scene_views(pool.get(scene.task), suite, scene, index, warmup)
            if echo:
                echo(f"field invariance: scene {scene.id} rendered ({len(views)} views)")
    finally:
        pool.close()
    return views


def clip_grids(adapter: TeacherAdapter, clips: np.ndarray, batch: int = 16) -> torch.Tensor:
    """uint8 [V, 4, H, W, 3] clips -> float32 [V, 8, 8, D]: image teachers average the grids of
    the four frames (as the cache does), video teachers encode the clip."""
    video = torch.from_numpy(np.ascontiguousarray(clips))
    out = []
    for start in range(0, len(video), batch):
        part = video[start : start + batch]
        if adapter.frame_wise:
            grids = adapter.encode(part.reshape(-1, 1, *part.shape[2:])).cpu()
            out.append(grids.reshape(len(part), part.shape[1], *grids.shape[1:]).mean(1))
        else:
            out.append(adapter.encode(part).cpu())
    return torch.cat(out)


def view_fields(
    adapter: TeacherAdapter, views: list[View], mean: np.ndarray, std: np.ndarray
) -> np.ndarray:
    """float32 [V, 128 * D]: each look's z-scored field, flattened."""
    grids = [clip_grids(adapter, np.stack([v.images[cam] for v in views]))
             for cam in ("third_person", "wrist")]  # fmt: skip
    field = two_view_layout(*grids).numpy()
    return ((field - mean) / std).reshape(len(views), -1).astype(np.float32)


def field_rows(name: str, views: list[View], fields: np.ndarray) -> list[dict]:
    """Normalised distances per level and category, and the between-scene distance."""
    rows = distance_rows(name, views, fields)
    for r in rows:
        r["analysis"] = ANALYSIS
    return rows


def plot(invariance: Any, path: Any) -> None:
    """Grouped bars: the normalised distance per level (x) and teacher (bars), log scale."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from bench.report.plots import save_figure

    moved = invariance[(invariance["metric"] == "normalised_distance")
                       & (invariance["condition"].str.startswith("L"))]  # fmt: skip
    levels = list(dict.fromkeys(zip(moved["category"], moved["condition"], strict=True)))
    teachers = list(dict.fromkeys(moved["policy"]))
    fig, ax = plt.subplots(figsize=(1.1 * len(levels) + 2, 3.4))
    width = 0.8 / max(1, len(teachers))
    for i, teacher in enumerate(teachers):
        mine = moved[moved["policy"] == teacher].set_index(["category", "condition"])["value"]
        xs = np.arange(len(levels)) + (i - (len(teachers) - 1) / 2) * width
        ax.bar(xs, [mine.get(level, np.nan) for level in levels], width, label=teacher)
    ax.axhline(1.0, color="grey", lw=0.8, ls="--")
    ax.set_yscale("log")
    ax.set_xticks(range(len(levels)), [f"{c} {lv}" for c, lv in levels], fontsize=8)
    ax.set_ylabel("field distance / between scenes")
    ax.legend(fontsize=7, ncol=min(5, len(teachers)))
    ax.set_title("Teacher field under the suite's levels (1 = another scene)", fontsize=9)
    save_figure(fig, path)
