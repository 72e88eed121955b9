"""Scripted privileged-state experts on the `pd_ee_delta_pos` controller (no motion planner).

Each expert is a small phase machine over the TCP, object and goal positions. Actions are
[dx, dy, dz, gripper] in [-1, 1]; 1 unit of translation asks for 0.1 m of TCP motion, gripper 1 is
open and -1 closed. An expert is also a `Policy` (the oracle row of tables): it ignores pixels.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from bench.policy import Observation

OPEN, CLOSED = 1.0, -1.0
UNIT = 0.1  # metres of TCP motion per unit of action
CUBE_HALF = 0.02


def move(tcp: np.ndarray, target: np.ndarray, gripper: float, gain: float = 1.0) -> np.ndarray:
    """A clipped proportional step of the TCP towards `target`."""
    delta = np.clip(gain * (target - tcp) / UNIT, -1.0, 1.0)
    return np.r_[delta, gripper].astype(np.float32)


@dataclass
class _Expert:
    """Shared state: the current phase and how long it has lasted."""

    phase: str = "start"
    ticks: int = 0
    memory: dict[str, Any] = field(default_factory=dict)

    def goto(self, phase: str) -> None:
        self.phase, self.ticks = phase, 0


class PickExpert(_Expert):
    """Above the cube, down, close, carry to the goal and hold there (PickCube)."""

    def step(self, s: dict[str, Any]) -> np.ndarray:
        tcp, obj, goal = s["tcp_pos"], s["obj_pos"], s["goal_pos"]
        self.ticks += 1
        if self.phase == "start":
            self.goto("above")
        if self.phase == "above":
            target = obj + [0, 0, 0.06]
            if np.linalg.norm((tcp - target)[:2]) < 0.01:
                self.goto("descend")
            return move(tcp, target, OPEN, 1.5)
        if self.phase == "descend":
            target = obj + [0, 0, 0.002]
            if abs(tcp[2] - target[2]) < 0.008 or self.ticks > 25:
                self.goto("grasp")
            return move(tcp, target, OPEN, 1.5)
        if self.phase == "grasp":
            if self.ticks >= 6:
                self.goto("carry")
            return move(tcp, tcp, CLOSED)
        if not s["is_grasped"] and self.ticks > 5 and obj[2] < 0.03:
            self.goto("above")  # dropped it: try again
            return move(tcp, tcp, OPEN)
        return move(tcp, goal, CLOSED, 2.0)


class PushExpert(_Expert):
    """Behind the cube on the line to the goal, low, then push along the line (Push/PullCube)."""

    standoff = 0.045

    def step(self, s: dict[str, Any]) -> np.ndarray:
        tcp, obj, goal = s["tcp_pos"], s["obj_pos"], s["goal_pos"]
        self.ticks += 1
        to_goal = (goal - obj)[:2]
        direction = to_goal / max(np.linalg.norm(to_goal), 1e-6)
        behind = obj[:2] - direction * self.standoff
        if self.phase == "start":
            self.goto("lift")
        if self.phase == "lift":
            if tcp[2] > 0.06 or self.ticks > 10:
                self.goto("over")
            return move(tcp, np.r_[tcp[:2], 0.08], CLOSED, 1.5)
        if self.phase == "over":
            target = np.r_[behind, 0.08]
            if np.linalg.norm(tcp - target) < 0.01:
                self.goto("lower")
            return move(tcp, target, CLOSED, 1.5)
        if self.phase == "lower":
            target = np.r_[behind, 0.018]
            if abs(tcp[2] - target[2]) < 0.006 or self.ticks > 20:
                self.goto("push")
            return move(tcp, target, CLOSED, 1.5)
        # Push: aim the TCP at where it will stand when the cube sits on the goal centre, and
        # correct sideways so the cube stays on the line from TCP to goal.
        offset = tcp[:2] - behind
        lateral = offset - direction * np.dot(offset, direction)
        if np.linalg.norm(lateral) > 0.02:
            self.goto("lift")  # slipped off the cube: go around again
            return move(tcp, np.r_[tcp[:2], 0.08], CLOSED)
        end = goal[:2] - direction * self.standoff
        target = np.r_[end - lateral, 0.018]
        return move(tcp, target, CLOSED, 0.9)


class StackExpert(_Expert):
    """Pick the red cube, carry it above the green one, lower, release, back off (StackCube)."""

    def __init__(self) -> None:
        super().__init__()
        self.pick = PickExpert()

    def step(self, s: dict[str, Any]) -> np.ndarray:
        tcp, obj, base = s["tcp_pos"], s["obj_pos"], s["goal_pos"]
        self.ticks += 1
        if self.phase == "start":
            self.goto("pick")
        if self.phase == "pick":
            if not (s["is_grasped"] and obj[2] > 0.07):
                return self.pick.step({**s, "goal_pos": np.r_[obj[:2], 0.12]})
            self.goto("over")
        if self.phase in ("over", "lower") and not s["is_grasped"]:
            self.pick = PickExpert()
            self.goto("pick")
            return move(tcp, tcp, OPEN)
        stack_z = base[2] + 2 * CUBE_HALF
        if self.phase == "over":
            goal = np.r_[base[:2], stack_z + 0.03]
            if np.linalg.norm((obj - goal)[:2]) < 0.005:
                self.goto("lower")
            return move(tcp, tcp + (goal - obj), CLOSED, 1.5)
        if self.phase == "lower":
            goal = np.r_[base[:2], stack_z + 0.002]
            if obj[2] - goal[2] < 0.004 or self.ticks > 25:
                self.goto("release")
            return move(tcp, tcp + (goal - obj), CLOSED, 1.0)
        if self.phase == "release":
            if self.ticks >= 5:
                self.goto("retreat")
            return move(tcp, tcp, OPEN)
        return move(tcp, tcp + [0, 0, 0.05], OPEN, 1.0)


EXPERTS = {
    "PickCube-v1": PickExpert,
    "PushCube-v1": PushExpert,
    "PullCube-v1": PushExpert,
    "StackCube-v1": StackExpert,
}


class ExpertPolicy:
    """The scripted expert as a Policy: one action per query, from privileged state only."""

    name = "expert"
    needs_images = False
    needs_privileged = True

    def __init__(self) -> None:
        self._expert: _Expert | None = None

    def reset(self, task: str, instruction: str, seed: int) -> None:
        if task not in EXPERTS:
            raise ValueError(f"no scripted expert for task {task!r}")
        self._expert = EXPERTS[task]()

    def act(self, obs: Observation) -> np.ndarray:
        assert self._expert is not None, "reset() first"
        return self._expert.step(obs.privileged)[None]


def expert_success(suite_path: str, seeds: int, tasks: list[str] | None = None) -> list[dict]:
    """Runs each task's expert on `seeds` in-domain episodes; success rate and lengths."""
    import time

    from bench.envs import SuiteEnv
    from bench.rollout import run_episode
    from bench.suite import IN_DOMAIN, Variant, load_suite

    suite = load_suite(suite_path)
    rows = []
    for task in tasks or list(suite.tasks):
        env, policy = SuiteEnv(suite, task), ExpertPolicy()
        start, outcomes = time.perf_counter(), []
        for k in range(seeds):
            seed = suite.in_domain_seed_start + k
            v = Variant(f"{task}/{IN_DOMAIN}/L0/{k:03d}", task, IN_DOMAIN, 0, k, seed, {}, "")
            outcomes.append(run_episode(env, policy, v, replan=1))
        env.close()
        wins = sum(bool(o.success) for o in outcomes)
        rows.append(
            {
                "task": task,
                "episodes": seeds,
                "successes": wins,
                "success_rate": wins / seeds,
                "mean_steps": sum(o.steps for o in outcomes) / seeds,
                # The longest success: how short a suite's `max_episode_steps` may be.
                "max_steps_success": max((o.steps for o in outcomes if o.success), default=0),
                "errors": sum(o.error is not None for o in outcomes),
                "seconds_per_episode": (time.perf_counter() - start) / seeds,
            }
        )
    return rows
