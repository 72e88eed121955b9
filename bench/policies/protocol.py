"""The one policy interface the rollout engine serves: observation + instruction in, chunk out."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

if TYPE_CHECKING:
    from bench.suite import Suite


@dataclass
class Observation:
    """What a policy sees at a query.

    Attributes:
        images: camera name -> uint8 image [H, W, 3]; names are "third_person" and "wrist". The
            third-person image carries any perturbation of the variant (camera, light, noise...).
        proprio: float32 [18] = arm joint positions (7), end-effector position (3) and
            quaternion (wxyz, 4), gripper opening (1), goal position (3) for tasks whose
            ManiSkill observation gives it (PickCube, PullCube, PlaceSphere), else zeros.
        instruction: the (possibly rewritten) task instruction.
        privileged: simulator state for the scripted expert only (object, goal and TCP poses).
    """

    images: dict[str, np.ndarray]
    proprio: np.ndarray
    instruction: str
    privileged: dict[str, Any] = field(default_factory=dict)


class Policy(Protocol):
    """Anything that maps an observation to a chunk of actions in the env's control mode."""

    name: str
    needs_images: bool  # False for privileged policies: the engine then skips rendering
    # Policies that read `Observation.privileged` (the scripted expert) set this True; others may
    # set it False to spare the simulator-state queries (a contact query each) at every call.
    # The engine treats a policy without the attribute as needing it.
    needs_privileged: bool

    def reset(self, task: str, instruction: str, seed: int) -> None:
        """Called at the start of every episode."""

    def act(self, obs: Observation) -> np.ndarray:
        """Returns float32 [chunk, A] actions in the env's action units."""


def factory_arguments(suite: Suite) -> dict[str, Any]:
    """What the harness tells every factory about the suite: `image_sizes` ({camera: (H, W)} of
    the two cameras) and `control_mode`. A factory is called once per process for the whole
    suite, so where tasks use different control modes it gets the first task's (today the suite
    schema allows only pd_ee_delta_pos)."""
    sizes = {name: (cam.height, cam.width) for name, cam in suite.cameras.items()}
    first_task = next(iter(suite.tasks.values()))
    return {"image_sizes": sizes, "control_mode": first_task.control_mode}
