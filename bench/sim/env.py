"""ManiSkill3 environments for suite variants, rendered on demand.

`SuiteEnv` holds one ManiSkill scene per task and applies any `Variant` at reset: scene-level
perturbations by reconfiguring the scene (only when they differ from what is built), episode-level
ones at initialisation, observation corruptions and instruction rewrites when observing. Physics
steps never render; `observe()` renders the cameras only when asked, so a policy that replans every
k steps pays for k-times fewer images.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

import numpy as np

from bench.core.errors import ConfigError, UserError
from bench.core.vocabulary import COMPOSITE, SCENE_CATEGORIES, VIEWS
from bench.policies.protocol import Observation
from bench.sim.perturb.noise import corrupt
from bench.sim.perturb.scene import perturbable
from bench.sim.robot import ROBOT_UID, robot_supported
from bench.suite import Suite, Variant

CAMERAS = dict(zip(VIEWS, ("base_camera", "hand_camera"), strict=True))  # view -> ManiSkill uid
_CLASSES: dict[str, type] = {}


def registered_class(env_id: str) -> type:
    """ManiSkill's own class of a registered task (UserError when not registered)."""
    import mani_skill.envs  # noqa: F401  - registers the tasks
    from mani_skill.utils.registration import REGISTERED_ENVS

    if env_id not in REGISTERED_ENVS:
        raise UserError(
            f"task {env_id} is not a registered ManiSkill env: register it with "
            "mani_skill.utils.registration.register_env in a module the suite's task adapter "
            "imports"
        )
    return REGISTERED_ENVS[env_id].cls


def task_class(env_id: str) -> type:
    """The perturbable subclass of a registered ManiSkill task (UserError when not registered)."""
    if env_id not in _CLASSES:
        _CLASSES[env_id] = perturbable(registered_class(env_id))
    return _CLASSES[env_id]


def check_robot(suite: Suite, task: str) -> None:
    """Refuses a task of `suite` whose ManiSkill env does not support the suites' robot.

    Every suite runs the Panda with its wrist camera (`ROBOT_UID`); a task whose
    `SUPPORTED_ROBOTS` names neither it nor the plain Panda (PushT-v1: `panda_stick` only) would
    build and run with it anyway, ManiSkill only logging a warning. Raises ConfigError naming the
    suite file, the task's field, the robot and the robots the env supports.
    """
    supported = getattr(registered_class(task), "SUPPORTED_ROBOTS", None)
    if robot_supported(supported):
        return
    names = ", ".join("+".join(u) if isinstance(u, tuple) else str(u) for u in supported or ())
    raise ConfigError(
        str(suite.path),
        f"tasks.{task}",
        f"a ManiSkill env that supports the robot every suite runs, {ROBOT_UID} (the Panda with "
        f"its wrist camera; its adapter cannot change it): {task} supports only {names}",
    )


def check_robots(suite: Suite, tasks: list[str] | None = None) -> None:
    """`check_robot` for each of `tasks` (default: every task of the suite), before any work."""
    for task in tasks or list(suite.tasks):
        check_robot(suite, task)


@dataclass
class StepResult:
    success: bool
    terminated: bool
    truncated: bool


class SuiteEnv:
    """One task of a suite as a single-scene CPU environment.

    Args:
        suite: the parsed suite (cameras, task settings and the task's adapter).
        task: the ManiSkill env id.
        depth: also render third-person depth (uint16 millimetres) in observations.
    """

    def __init__(self, suite: Suite, task: str, depth: bool = False) -> None:
        spec = suite.tasks[task]
        check_robot(suite, task)
        self.suite, self.task, self.spec, self.depth = suite, task, spec, depth
        self.adapter = spec.adapter
        cam = suite.cameras["third_person"]
        wrist = suite.cameras["wrist"]
        # Observations are assembled here on demand (render / proprio / privileged), and success
        # comes from the task's own evaluate() in `info`: ManiSkill's per-step observation and
        # dense reward would be computed and thrown away (about 1.7 of 8 ms a step).
        self._env = task_class(task)(
            task_adapter=spec.adapter,
            obs_mode="none",
            reward_mode="none",
            control_mode=spec.control_mode,
            robot_uids=ROBOT_UID,
            render_mode=None,
            sim_backend="cpu",
            render_backend="sapien_cpu",
            sensor_configs={
                "base_camera": {"width": cam.width, "height": cam.height},
                "hand_camera": {"width": wrist.width, "height": wrist.height},
            },
        )
        self._built_scene_key: str | None = None
        self.variant: Variant | None = None
        self.steps = 0

    @property
    def base(self) -> Any:
        """The underlying ManiSkill env (for tests and the expert)."""
        return self._env

    @property
    def max_steps(self) -> int:
        return self.spec.max_episode_steps

    @property
    def action_dim(self) -> int:
        """Width of one action in the task's control mode (4 for pd_ee_delta_pos)."""
        return int(self._env.single_action_space.shape[-1])

    def reset(self, variant: Variant) -> None:
        """Builds the variant's scene (reconfiguring only if needed) and resets on its seed."""
        if variant.task != self.task:
            raise ValueError(f"variant {variant.id} is for {variant.task}, not {self.task}")
        self._env.perturbation = {"category": variant.category, "params": variant.params}
        reconfigure = self.rebuilds_scene(variant)
        self._env.reset(seed=variant.seed, options={"reconfigure": reconfigure})
        self._built_scene_key = _scene_key(variant)
        self.variant, self.steps = variant, 0

    def rebuilds_scene(self, variant: Variant) -> bool:
        """Whether resetting to `variant` rebuilds the scene (its scene-level perturbation
        differs from what is built, or nothing is built yet)."""
        return _scene_key(variant) != self._built_scene_key

    def step(self, action: np.ndarray) -> StepResult:
        """One physics/control step; renders nothing."""
        import torch

        act = torch.as_tensor(np.asarray(action, dtype=np.float32)[None])
        _, _, terminated, truncated, info = self._env.step(act)
        self.steps += 1
        success = bool(info["success"][0])
        return StepResult(success, bool(terminated[0]), self.steps >= self.max_steps)

    def success(self) -> bool:
        return bool(self._env.evaluate()["success"][0])

    def observe(self, render: bool = True, privileged: bool = True) -> Observation:
        """The policy's observation; `render=False` skips the cameras (privileged policies),
        `privileged=False` the simulator state (policies that never read it)."""
        assert self.variant is not None, "reset() first"
        images = self.render() if render else {}
        return Observation(
            images=images,
            proprio=self.proprio(),
            instruction=self.variant.instruction or self.spec.instruction,
            privileged=self.privileged() if privileged else {},
        )

    def render(self) -> dict[str, np.ndarray]:
        """Renders both cameras (and depth if asked); applies the variant's image corruption."""
        env = self._env
        for obj in env._hidden_objects:
            obj.hide_visual()
        env.scene.update_render(update_sensors=True, update_human_render_cameras=False)
        out = {}
        for name, uid in CAMERAS.items():
            sensor = env.scene.sensors[uid]
            sensor.capture()
            want_depth = self.depth and name == "third_person"
            data = sensor.get_obs(rgb=True, depth=want_depth, position=False, segmentation=False)
            out[name] = data["rgb"][0].cpu().numpy()
            if want_depth:
                out["third_person_depth"] = data["depth"][0, ..., 0].cpu().numpy().astype(np.uint16)
        v = self.variant
        if v is not None and v.category == "noise":
            seed = v.params["noise_seed"] + self.steps
            out["third_person"] = corrupt(
                out["third_person"], v.params["kind"], v.params["severity"], seed
            )
        return out

    def camera_params(self) -> dict[str, dict[str, np.ndarray]]:
        """Extrinsics and intrinsics of both cameras as reported by the simulator."""
        params = self._env.get_sensor_params()
        return {
            name: {k: v[0].cpu().numpy() for k, v in params[uid].items()}
            for name, uid in CAMERAS.items()
        }

    def proprio(self) -> np.ndarray:
        """Arm joints (7), TCP position (3) and quaternion (4), gripper opening (1), then the
        goal position (3) where the task observes it (`TaskAdapter.goal_observed`), else zeros."""
        agent = self._env.agent
        qpos = agent.robot.get_qpos()[0].cpu().numpy()
        tcp = agent.tcp_pose.raw_pose[0].cpu().numpy()
        goal = self.adapter.goal_observation(self._env)
        return np.concatenate([qpos[:7], tcp, [qpos[7] + qpos[8]], goal]).astype(np.float32)

    def privileged(self) -> dict[str, Any]:
        """Simulator state for the scripted expert and for analyses (never fed to learners):
        TCP, the adapter's object / goal / other actors (`TaskAdapter.privileged`), gripper."""
        env = self._env
        return {
            "tcp_pos": env.agent.tcp_pose.p[0].cpu().numpy().astype(np.float64),
            "tcp_quat": env.agent.tcp_pose.q[0].cpu().numpy().astype(np.float64),
            **self.adapter.privileged(env),
            "gripper": float(env.agent.robot.get_qpos()[0, 7:9].sum()),
            "step": self.steps,
        }

    def close(self) -> None:
        self._env.close()


def _scene_key(variant: Variant) -> str:
    """What the built scene depends on: scene-level categories and their parameters."""
    if variant.category not in (*SCENE_CATEGORIES, COMPOSITE):
        return "clean"
    return json.dumps([variant.category, variant.params], sort_keys=True)


class EnvPool:
    """One SuiteEnv per task, created lazily and reused across episodes."""

    def __init__(self, suite: Suite, depth: bool = False) -> None:
        self.suite, self.depth = suite, depth
        self._envs: dict[str, SuiteEnv] = {}

    def get(self, task: str) -> SuiteEnv:
        if task not in self._envs:
            self._envs[task] = SuiteEnv(self.suite, task, depth=self.depth)
        return self._envs[task]

    def close(self) -> None:
        for env in self._envs.values():
            env.close()
        self._envs.clear()
