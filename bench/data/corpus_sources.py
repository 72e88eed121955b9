"""What moves the robot in a corpus episode: the scripted expert, the expert with correlated
action noise, or exploratory end-effector motion. Each is an object with
`step(privileged: dict) -> action` ([dx, dy, dz, gripper] in [-1, 1], as the experts)."""

from __future__ import annotations

from typing import Any

import numpy as np

from bench.tasks import make_expert
from bench.tasks.experts import CLOSED, OPEN, UNIT

# Where exploratory motion flies the TCP (world x, y, z in metres): the table in front of the
# robot, from just above its surface to above the objects.
EXPLORE_BOX = ((-0.25, 0.2), (-0.3, 0.3), (0.015, 0.3))


class NoisyExpert:
    """The task's expert with AR(1) noise of standard deviation `std` on its xyz action: the
    expert corrects what the noise does, so the episode wanders around the expert's path."""

    def __init__(self, task: str, rng: np.random.Generator, std: float, correlation: float):
        self.expert, self.rng, self.std, self.rho = make_expert(task), rng, std, correlation
        self.noise = np.zeros(3)

    def step(self, state: dict[str, Any]) -> np.ndarray:
        action = np.asarray(self.expert.step(state), np.float32).copy()
        fresh = self.rng.normal(0.0, self.std, 3)
        self.noise = self.rho * self.noise + np.sqrt(1 - self.rho**2) * fresh
        action[:3] = np.clip(action[:3] + self.noise, -1.0, 1.0)
        return action


class ExploreMotion:
    """Random smooth end-effector motion: the TCP flies through random waypoints of
    EXPLORE_BOX at a speed drawn per episode, with low-pass noise on top, and opens or closes
    the gripper at random moments. It touches, pushes and knocks over the task's objects now
    and then, as an untrained robot would."""

    def __init__(self, rng: np.random.Generator):
        self.rng = rng
        self.speed = float(rng.uniform(0.3, 1.0))
        self.target: np.ndarray | None = None
        self.gripper = OPEN if rng.random() < 0.5 else CLOSED
        self.wobble, self.ticks = np.zeros(3), 0

    def _new_target(self) -> np.ndarray:
        return np.array([self.rng.uniform(lo, hi) for lo, hi in EXPLORE_BOX])

    def step(self, state: dict[str, Any]) -> np.ndarray:
        tcp = np.asarray(state["tcp_pos"], float)
        self.ticks += 1
        if self.target is None or np.linalg.norm(tcp - self.target) < 0.02 or self.ticks > 25:
            self.target, self.ticks = self._new_target(), 0
        heading = (self.target - tcp) / UNIT
        heading = heading / max(1.0, float(np.abs(heading).max()))
        self.wobble = 0.8 * self.wobble + 0.2 * self.rng.normal(0.0, 0.6, 3)
        if self.rng.random() < 0.06:
            self.gripper = -self.gripper
        move = np.clip(self.speed * heading + self.wobble, -1.0, 1.0)
        return np.r_[move, self.gripper].astype(np.float32)


def make_source(kind: str, task: str, rng: np.random.Generator, recipe: Any) -> tuple[Any, dict]:
    """The source of one episode and what it drew (recorded with the episode)."""
    if kind == "expert":
        return make_expert(task), {}
    if kind == "noisy_expert":
        std = round(float(rng.uniform(*recipe.noise_std)), 4)
        return NoisyExpert(task, rng, std, recipe.noise_correlation), {"noise_std": std}
    if kind == "explore":
        source = ExploreMotion(rng)
        return source, {"speed": round(source.speed, 4)}
    raise ValueError(f"unknown corpus source {kind!r}")
