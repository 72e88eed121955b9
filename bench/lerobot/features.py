"""The one mapping between this harness and LeRobot, used by the export (harness side) and by the
server (LeRobot side): feature names, the action space, the image layout and the action chunks.

numpy only: both environments import it, and its tests need neither LeRobot nor torch.

- cameras `third_person`, `wrist` (uint8 [H, W, 3]) -> `observation.images.third_person`,
  `observation.images.wrist`: stored as the same uint8 HWC images; a policy reads float32
  [B, 3, H, W] in [0, 1] (`chw_float`).
- proprio float32 [18] -> `observation.state` (`STATE_NAMES`), raw: LeRobot normalises it.
- the instruction -> the task (`meta/tasks.parquet`; a batch's `task`).
- actions [T, 4] in pd_ee_delta_pos -> `action` [4] (`ACTION_NAMES`: dx, dy, dz in [-1, 1],
  1 = 0.1 m; gripper 1 open, -1 closed).
- a policy's reply -> our chunk [n, 4] (`action_chunk`): `select_action`'s one action, or the
  first `horizon` of `predict_action_chunk`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

CODEBASE_VERSION = "v3.0"  # LeRobot 0.4's on-disk format (lerobot.datasets.lerobot_dataset)
DEFAULT_FPS = 20  # ManiSkill3's control frequency (SimConfig.control_freq) in every built-in task
ROBOT_TYPE = "panda"  # ManiSkill3's Franka Emika Panda, as LeRobot's `robot_type` names a robot
CAMERAS = ("third_person", "wrist")  # bench.core.vocabulary.VIEWS, in the same order
STATE, ACTION, TASK = "observation.state", "action", "task"
CONTROL_MODE = "pd_ee_delta_pos"
STATE_NAMES = (
    *(f"joint_{i}" for i in range(1, 8)),
    "tcp_x",
    "tcp_y",
    "tcp_z",
    "tcp_qw",
    "tcp_qx",
    "tcp_qy",
    "tcp_qz",
    "gripper_opening",
    "goal_x",
    "goal_y",
    "goal_z",
)
ACTION_NAMES = ("dx", "dy", "dz", "gripper")
ACTION_SPACE = (
    "pd_ee_delta_pos, normalised: dx, dy, dz in [-1, 1] (1 = 0.1 m of end-effector motion per "
    "step), gripper in [-1, 1] (1 open, -1 closed)"
)
STATE_SPACE = (
    "7 arm joint positions (rad), TCP position (m, world frame) and quaternion (wxyz), gripper "
    "opening (m), then the goal position (m) where the task observes it, else zeros"
)


def image_key(camera: str) -> str:
    """The LeRobot feature of one of our cameras: `observation.images.<camera>`."""
    return f"observation.images.{camera}"


def camera_of(key: str) -> str | None:
    """Our camera of a LeRobot image feature (`observation.images.wrist` -> `wrist`), or None."""
    prefix = "observation.images."
    return key.removeprefix(prefix) if key.startswith(prefix) else None


def chw_float(image: np.ndarray, name: str = "image") -> np.ndarray:
    """uint8 [H, W, 3] -> float32 [3, H, W] in [0, 1], the layout and range LeRobot's policies
    read (what `LeRobotDataset` gives for an image feature)."""
    array = np.asarray(image)
    if array.dtype != np.uint8 or array.ndim != 3 or array.shape[2] != 3:
        raise ValueError(f"{name}: expected uint8 [H, W, 3], got {array.dtype} {array.shape}")
    return np.ascontiguousarray(array.transpose(2, 0, 1), dtype=np.float32) / np.float32(255.0)


def lerobot_observation(
    images: Mapping[str, np.ndarray],
    proprio: np.ndarray,
    instruction: str,
    cameras: Sequence[str] = CAMERAS,
) -> dict[str, np.ndarray | list[str]]:
    """One of our observations as a LeRobot batch of one (numpy; the server makes tensors):
    `observation.images.<camera>` float32 [1, 3, H, W], `observation.state` float32 [1, 18] (raw:
    the policy's own preprocessor normalises it with the dataset's statistics), `task` [text]."""
    missing = [c for c in cameras if c not in images]
    if missing:
        raise KeyError(f"the observation lacks cameras {missing} (it has {sorted(images)})")
    batch: dict[str, np.ndarray | list[str]] = {
        image_key(c): chw_float(images[c], c)[None] for c in cameras
    }
    state = np.asarray(proprio, dtype=np.float32).reshape(1, -1)
    if state.shape[1] != len(STATE_NAMES):
        raise ValueError(f"proprio: expected {len(STATE_NAMES)} values, got {state.shape[1]}")
    batch[STATE] = state
    batch[TASK] = [str(instruction)]
    return batch


def action_chunk(actions: np.ndarray, horizon: int | None = None) -> np.ndarray:
    """A LeRobot policy's output -> our reply, float32 [n, 4] in the controller's bounds.

    `actions` is `select_action`'s [1, 4] (or [4]), or `predict_action_chunk`'s [1, chunk, 4]
    (or [chunk, 4]), already unnormalised by the policy's postprocessor. `horizon` keeps the
    first `horizon` actions of a chunk (the harness executes `--replan` of what it gets, then
    asks again). Values are clipped to [-1, 1]: the controller's normalised range, which an
    unnormalised regression output may overshoot.
    """
    array = np.asarray(actions, dtype=np.float32)
    if array.ndim == 3:
        if array.shape[0] != 1:
            raise ValueError(f"expected a batch of one chunk, got shape {array.shape}")
        array = array[0]
    array = array.reshape(-1, array.shape[-1]) if array.ndim else array.reshape(1, 1)
    if array.ndim != 2 or array.shape[1] != len(ACTION_NAMES) or len(array) == 0:
        raise ValueError(f"expected actions [n, {len(ACTION_NAMES)}], got shape {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError("the policy's actions are not all finite")
    if horizon is not None:
        if horizon < 1:
            raise ValueError(f"horizon must be >= 1, got {horizon}")
        array = array[:horizon]
    return np.clip(array, -1.0, 1.0).astype(np.float32)
