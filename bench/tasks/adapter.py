"""What the harness needs to know about one ManiSkill task, and the registry of tasks.

A `TaskAdapter` names the task's manipulated object and goal by their attribute names on the
ManiSkill env (`env.cube`, `env.goal_site`, ...), any other task actors (a tool, a bin, a peg),
the default instruction and its bank of rewrites, the default step limit and, optionally, a
scripted expert. Every perturbation category, the privileged state of the experts, recordings and
analyses go through the adapter, so any registered task gets all of them. Nothing here imports
torch or the simulator.
"""

from __future__ import annotations

import importlib
import os
import sys
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from bench.core.errors import UserError
from bench.core.vocabulary import GOAL_OBSERVATION_DIM

Range = tuple[float, float]
# x and y ranges on the table (metres, world frame) where distractors may be placed.
DEFAULT_WORKSPACE: tuple[Range, Range] = ((-0.22, 0.18), (-0.25, 0.25))


@dataclass(frozen=True)
class TaskAdapter:
    """One ManiSkill task as the harness sees it.

    Attributes:
        env_id: the registered ManiSkill env id, e.g. `PickCube-v1`.
        obj: attribute of the env holding the manipulated object (the actor that layout
            perturbations displace, whose pose experts, recordings and analyses read).
        goal: attribute holding the goal actor (a marker, a region, a second object), or None
            when the goal is not an actor. A goal hidden from the cameras by the task is shown.
        instruction: the default instruction, in words that match what the cameras see.
        language_bank: style -> rewrites of the instruction (synonym, reordered, verbose,
            indirect, terse), used by the language category when a suite gives none.
        expert: a zero-argument factory of the scripted expert (an object with
            `step(privileged: dict) -> action`), or None when the task has none: it can then be
            evaluated but not collected.
        others: attributes of further task actors (tools, pegs, bins). Their poses enter the
            privileged state as `<name>_pos`, `<name>_quat`, `<name>_grasped`; distractors keep
            clear of their footprints and the displaced object of their centres.
        goal_observed: whether the policy's observation carries the goal's position (the last
            three proprio entries; zeros when False). True exactly where ManiSkill's own visual
            observations give it (`_get_obs_extra` returns `goal_pos` / `bin_pos` in every obs
            mode): PickCube's goal is a site drawn only for humans, which no camera sees.
        success_at_rest: whether the task's success requires the robot or the object to be still
            (ManiSkill's `evaluate()` includes `is_robot_static` or `is_<obj>_static`). Its
            demonstrations then record the robot holding still after the first success
            (`bench.data.collect`, docs/data.md); where success is a threshold crossed in motion
            (a pushed cube entering its goal) they end at the crossing, because a recorded stop
            there teaches a policy to stop short.
        solid_goal: whether the goal actor collides (a second cube, a bin): the displaced object
            then keeps clear of it too.
        joint_offsets: (arm joint index, radians) pairs added to the task's initial arm joints,
            e.g. `((6, pi / 2),)` turns the hand a quarter turn, so that the fingers of an
            end-effector-position controller (which keeps the hand's orientation) close along
            world y instead of x. Robot perturbations add to the result.
        max_episode_steps: the default step limit of an episode.
        table_scene: attribute holding ManiSkill's TableSceneBuilder (table and floor).
        workspace: x and y ranges on the table where distractors are placed.
    """

    env_id: str
    obj: str
    goal: str | None
    instruction: str
    language_bank: Mapping[str, tuple[str, ...]] = field(default_factory=dict, hash=False)
    expert: Callable[[], Any] | None = None
    others: tuple[str, ...] = ()
    goal_observed: bool = False
    success_at_rest: bool = False
    solid_goal: bool = False
    joint_offsets: tuple[tuple[int, float], ...] = ()
    max_episode_steps: int = 100
    table_scene: str = "table_scene"
    workspace: tuple[Range, Range] = DEFAULT_WORKSPACE

    def actor(self, env: Any, name: str) -> Any:
        """The env's attribute `name`; a clear error naming the adapter when it is missing."""
        if not hasattr(env, name):
            raise UserError(
                f"task adapter for {self.env_id}: the env ({type(env).__name__}) has no attribute "
                f"{name!r}; its actors are: {', '.join(actor_attributes(env)) or 'none'}"
            )
        return getattr(env, name)

    def check(self, env: Any) -> None:
        """Raises UserError when an attribute the adapter names is missing from a built env."""
        for name in (self.obj, self.goal, *self.others, self.table_scene):
            if name is not None:
                self.actor(env, name)

    def goal_actor(self, env: Any) -> Any | None:
        return None if self.goal is None else self.actor(env, self.goal)

    def goal_observation(self, env: Any) -> np.ndarray:
        """The goal position the policy observes (float32 [3]); zeros when not `goal_observed`."""
        if not self.goal_observed:
            return np.zeros(GOAL_OBSERVATION_DIM, np.float32)
        return _vec(self.actor(env, self.goal).pose.p).astype(np.float32)

    def privileged(self, env: Any) -> dict[str, Any]:
        """Object, goal and other actors' poses (float64) and grasp flags, for the experts."""
        obj = self.actor(env, self.obj)
        out = {
            "obj_pos": _vec(obj.pose.p),
            "obj_quat": _vec(obj.pose.q),
            "is_grasped": bool(env.agent.is_grasping(obj)[0]),
        }
        goal = self.goal_actor(env)
        if goal is not None:
            out["goal_pos"] = _vec(goal.pose.p)
            out["goal_quat"] = _vec(goal.pose.q)
        for name in self.others:
            actor = self.actor(env, name)
            out[f"{name}_pos"], out[f"{name}_quat"] = _vec(actor.pose.p), _vec(actor.pose.q)
            out[f"{name}_grasped"] = bool(env.agent.is_grasping(actor)[0])
        return out


def _vec(tensor: Any) -> np.ndarray:
    return tensor[0].cpu().numpy().astype(np.float64)


def actor_attributes(env: Any) -> list[str]:
    """Names of the env's attributes that hold ManiSkill actors (for error messages)."""
    from mani_skill.utils.structs import Actor

    return sorted(k for k, v in vars(env).items() if isinstance(v, Actor))


# ---------------------------------------------------------------------------------------------
# The registry.

_REGISTRY: dict[str, TaskAdapter] = {}


def register(adapter: TaskAdapter, replace: bool = False) -> TaskAdapter:
    """Adds `adapter` under its env id; refuses a second adapter for an id unless `replace`."""
    if not isinstance(adapter, TaskAdapter):
        raise TypeError(f"expected a TaskAdapter, got {type(adapter).__name__}")
    old = _REGISTRY.get(adapter.env_id)
    if old is not None and old != adapter and not replace:
        raise ValueError(f"a task adapter for {adapter.env_id} is already registered")
    _REGISTRY[adapter.env_id] = adapter
    return adapter


def registered_tasks() -> tuple[str, ...]:
    """The env ids with an adapter, in registration order."""
    return tuple(_REGISTRY)


def get_adapter(env_id: str) -> TaskAdapter:
    """The adapter of `env_id`; KeyError listing the registered tasks when there is none."""
    if env_id not in _REGISTRY:
        raise KeyError(
            f"no task adapter for {env_id!r} (registered: {', '.join(_REGISTRY)}; a suite may "
            "name one with `adapter: module:attr`)"
        )
    return _REGISTRY[env_id]


def make_expert(env_id: str) -> Any:
    """A fresh scripted expert for `env_id`; UserError naming the task when it has none."""
    adapter = get_adapter(env_id)
    if adapter.expert is None:
        raise UserError(
            f"task {env_id} needs a scripted expert for this (its adapter has expert=None); "
            "give the adapter an `expert` factory, or evaluate the task with another policy"
        )
    return adapter.expert()


def import_adapter(path: str) -> TaskAdapter:
    """Imports `module.path:attr`, a TaskAdapter or a zero-argument factory returning one.

    The current directory is appended to sys.path first (as for policies by import path), so a
    module beside the suite's caller needs no PYTHONPATH. Raises ValueError saying what failed.
    """
    module, sep, attr = path.partition(":")
    if not sep or not module or not attr:
        raise ValueError("an import path of the form module.path:attr")
    if os.getcwd() not in sys.path:
        sys.path.append(os.getcwd())
    try:
        target: Any = importlib.import_module(module)
    except Exception as err:
        raise ValueError(f"an importable module ({type(err).__name__}: {err})") from None
    for part in attr.split("."):
        if not hasattr(target, part):
            raise ValueError(f"an attribute {part!r} in {module}")
        target = getattr(target, part)
    if not isinstance(target, TaskAdapter) and callable(target):
        try:
            target = target()
        except Exception as err:
            raise ValueError(f"a factory that builds ({type(err).__name__}: {err})") from None
    if not isinstance(target, TaskAdapter):
        raise ValueError(f"a bench.tasks.TaskAdapter (got {type(target).__name__})")
    return target
