"""A toy policy that `perturbation-suite eval` loads by import path (examples/toy_policy/README.md).

It reads only the proprio vector: it moves the hand towards the goal position where the task
observes it (PickCube-v1 and PullCube-v1 give it; PushCube-v1 gives zeros, and the hand then holds
still), with the gripper open. It never grasps nor pushes anything, so it succeeds at nothing:
replace `act` with your model. Run from the repository root:

    perturbation-suite eval suites/quick.yaml \
        --policy 'examples.toy_policy.toy_policy:make_policy?gain=0.5' --category in_domain
"""

from __future__ import annotations

import numpy as np

Sizes = dict[str, tuple[int, int]]  # camera name -> (height, width)

TCP = slice(7, 10)  # proprio: 7 arm joints, TCP position (3), quaternion (4), gripper (1), goal (3)
GOAL = slice(15, 18)
UNIT_M = 0.1  # pd_ee_delta_pos: an action of 1 moves the hand 0.1 m


class ReachGoal:
    """Actions = gain * (goal - hand) in the controller's units, clipped to [-1, 1]."""

    name = "reach-goal"
    needs_images = False  # the harness renders no camera for it: evaluations run faster
    needs_privileged = False  # no simulator state either
    chunk = 8  # actions per query; the harness executes --replan of them

    def __init__(self, gain: float) -> None:
        self.gain = gain

    def reset(self, task: str, instruction: str, seed: int) -> None:
        """A new episode: nothing to forget (a model would clear its history here)."""

    def act(self, obs) -> np.ndarray:  # noqa: ANN001 - a bench.policies.protocol.Observation
        proprio = np.asarray(obs.proprio, dtype=np.float32)
        goal = proprio[GOAL]
        step = np.zeros(3, np.float32) if not goal.any() else (goal - proprio[TCP]) / UNIT_M
        action = np.append(np.clip(self.gain * step, -1.0, 1.0), 1.0)  # dx, dy, dz, gripper open
        return np.repeat(action[None], self.chunk, axis=0).astype(np.float32)  # [chunk, 4]


def make_policy(image_sizes: Sizes, control_mode: str, gain: str = "0.5") -> ReachGoal:
    """The factory the harness calls once per evaluating process: `image_sizes` and
    `control_mode` come from the suite, `gain` from the spec's `?gain=...` (as a string)."""
    if control_mode != "pd_ee_delta_pos":
        raise ValueError(f"this policy acts in pd_ee_delta_pos, the suite uses {control_mode}")
    return ReachGoal(float(gain))
