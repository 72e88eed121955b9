"""Scene-level perturbations built into ManiSkill3 tasks.

`perturbable(task_cls)` derives a task class whose scene reads `self.perturbation` (a category and
its resolved parameters) at load and at episode initialisation:
- camera: the third-person camera orbits about its look-at target, dollies and turns in place,
  and changes field of view; set in the sensor config, so reported camera parameters stay exact.
- light: ambient level, key-light direction, colour, intensity and shadows.
- background: generated textures and colours on the table and the floor; no object moves.
- layout: the manipulated object displaced on the table (clear of the task's other solid actors);
  distractor primitives placed without overlapping task objects or the goal.
- robot: an offset of given norm added to the initial arm joints, within joint limits.
Scene-level changes (camera, light, background, distractors) take effect on a reconfigure; the
episode-level ones (displacement, robot offset) on every reset. A `composite` perturbation
(`bench.core.vocabulary.COMPOSITE`: params keyed by category) applies several at once.

Which actors are the object, the goal and the other task actors comes from the env's
`task_adapter` (bench.tasks), so every category works on any registered task.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import sapien
import torch
from mani_skill.utils import sapien_utils
from mani_skill.utils.building import actors
from mani_skill.utils.structs.pose import Pose

from bench.core.vocabulary import COMPOSITE
from bench.sim.perturb.textures import make_texture
from bench.sim.robot import ROBOT_UID, boxed_wristcam_agent
from bench.tasks import TaskAdapter

ARM_JOINTS = 7
DISTRACTOR_HALF_SIZE = 0.016
CLEARANCE = 0.075  # minimum xy distance between a distractor and task objects or each other
DISPLACE_CLEARANCE = 0.06  # minimum xy distance between the displaced object and solid actors


def perturbable(task_cls: type) -> type:
    """A subclass of a ManiSkill task class that applies `self.perturbation`.

    It takes one more keyword argument, `task_adapter` (a bench.tasks.TaskAdapter), which names
    the task's object, goal and other actors.
    """

    class Perturbable(task_cls):  # type: ignore[misc, valid-type]
        perturbation: dict[str, Any] = {}
        # Admitted for tasks that support the plain Panda; bench.sim.env.check_robot refuses the
        # others before any is built (ManiSkill itself would only warn). None: no restriction.
        SUPPORTED_ROBOTS = [*(getattr(task_cls, "SUPPORTED_ROBOTS", None) or []), ROBOT_UID]

        def __init__(self, *args: Any, task_adapter: TaskAdapter, **kwargs: Any) -> None:
            self.task_adapter = task_adapter  # read while the scene loads in super().__init__
            super().__init__(*args, **kwargs)

        @property
        def _default_sensor_configs(self):  # noqa: ANN202 - ManiSkill's own type
            configs = super()._default_sensor_configs
            configs = configs if isinstance(configs, list) else [configs]
            params = self._params("camera")
            if params:
                for cfg in configs:
                    if cfg.uid == "base_camera":
                        cfg.pose, cfg.fov = perturbed_camera(cfg.pose, cfg.fov, params)
            return configs

        def _load_scene(self, options: dict) -> None:
            super()._load_scene(options)
            self.task_adapter.check(self)
            # Pixel policies get no privileged goal, so the goal marker must be visible.
            goal = self.task_adapter.goal_actor(self)
            self._hidden_objects = [o for o in self._hidden_objects if o is not goal]
            if self._params("background"):
                apply_background(self, self._params("background"))
            self.distractors = build_distractors(self.scene, self._params("layout"))

        def _load_agent(self, options: dict, *args: Any, **kwargs: Any) -> None:
            # The wrist-camera Panda with a cheap-to-draw camera housing (bench.sim.robot); the uid
            # string is restored at once so ManiSkill's own uid checks see `panda_wristcam`.
            uid = self.robot_uids
            if uid == ROBOT_UID:
                self.robot_uids = boxed_wristcam_agent()
            try:
                super()._load_agent(options, *args, **kwargs)
            finally:
                self.robot_uids = uid

        def _load_lighting(self, options: dict) -> None:
            params = self._params("light")
            if not params:
                return super()._load_lighting(options)
            apply_lighting(self.scene, params)

        def _initialize_episode(self, env_idx: torch.Tensor, options: dict) -> None:
            super()._initialize_episode(env_idx, options)
            if self.task_adapter.joint_offsets:
                apply_joint_offsets(self, dict(self.task_adapter.joint_offsets))
            if self._params("layout"):
                apply_layout(self, self._params("layout"))
            if self._params("robot"):
                apply_robot_offset(self, self._params("robot"))

        def _params(self, category: str) -> dict[str, Any]:
            p = self.perturbation
            if p.get("category") == COMPOSITE:  # several categories at once (the corpus)
                return p.get("params", {}).get(category, {})
            return p.get("params", {}) if p.get("category") == category else {}

    Perturbable.__name__ = f"Perturbable{task_cls.__name__}"
    return Perturbable


def perturbed_camera(pose: Any, fov: float, p: dict[str, Any]) -> tuple[sapien.Pose, float]:
    """Orbits the camera about the point it looks at; then yaw/pitch in place and a new fov."""
    eye, target = camera_eye_target(pose)
    eye = orbit(eye, target, p["azimuth_deg"], p["elevation_deg"], p["distance_scale"])
    base = sapien_utils.look_at(eye=eye.tolist(), target=target.tolist())
    raw = base.raw_pose[0].cpu().numpy()
    quat = quat_mul(raw[3:], euler_quat(p["yaw_deg"], p["pitch_deg"]))
    new_fov = float(np.clip(fov + np.deg2rad(p["fov_deg"]), np.deg2rad(20), np.deg2rad(150)))
    return sapien.Pose(p=raw[:3], q=quat), new_fov


def camera_eye_target(pose: Any) -> tuple[np.ndarray, np.ndarray]:
    """Eye position and the look-at target, taken where the optical axis meets z = 0.1 m."""
    raw = pose.raw_pose[0].cpu().numpy() if hasattr(pose, "raw_pose") else np.r_[pose.p, pose.q]
    eye = raw[:3].astype(np.float64)
    forward = quat_rotate(raw[3:], np.array([1.0, 0.0, 0.0]))  # SAPIEN cameras look along +x
    depth = (eye[2] - 0.1) / max(1e-6, -forward[2])
    return eye, eye + depth * forward


def orbit(eye: np.ndarray, target: np.ndarray, az_deg: float, el_deg: float, scale: float):
    """Rotates `eye` about `target`: azimuth about the vertical axis, elevation towards it."""
    v = eye - target
    r = np.linalg.norm(v)
    az = np.arctan2(v[1], v[0]) + np.deg2rad(az_deg)
    el = np.clip(np.arcsin(v[2] / r) + np.deg2rad(el_deg), np.deg2rad(5), np.deg2rad(85))
    v = scale * r * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    return target + v


def euler_quat(yaw_deg: float, pitch_deg: float) -> np.ndarray:
    """wxyz quaternion of a yaw about the camera's up (z) axis then a pitch about its y axis."""
    y, p = np.deg2rad(yaw_deg) / 2, np.deg2rad(pitch_deg) / 2
    qz = np.array([np.cos(y), 0, 0, np.sin(y)])
    qy = np.array([np.cos(p), 0, np.sin(p), 0])
    return quat_mul(qz, qy)


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ]
    )


def quat_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    qv = np.r_[0.0, v]
    conj = np.array([q[0], -q[1], -q[2], -q[3]])
    return quat_mul(quat_mul(q, qv), conj)[1:]


def apply_lighting(scene: Any, p: dict[str, Any]) -> None:
    """Ambient level, a key light of given tilt/azimuth/colour/intensity, and a fill light."""
    tilt, az = np.deg2rad(p["direction_deg"]), np.deg2rad(p["azimuth_deg"])
    direction = [np.sin(tilt) * np.cos(az), np.sin(tilt) * np.sin(az), -np.cos(tilt)]
    color = (np.asarray(p["color"]) * p["intensity"]).tolist()
    scene.set_ambient_light([p["ambient"]] * 3)
    scene.add_directional_light(
        direction, color, shadow=bool(p["shadows"]), shadow_scale=5, shadow_map_size=1024
    )
    # ManiSkill's clean scene has a fill of [1, 1, 1]; the suite's default (0.5) halves it, so
    # every light level also dims the overhead light unless the level sets `fill: 1`.
    scene.add_directional_light([0, 0, -1], (p.get("fill", 0.5) * np.asarray(color)).tolist())


def _materials(actor: Any) -> list[Any]:
    out = []
    for obj in actor._objs:
        comp = obj.find_component_by_type(sapien.render.RenderBodyComponent)
        for shape in comp.render_shapes:
            parts = getattr(shape, "parts", None)
            out.extend([part.material for part in parts] if parts else [shape.material])
    return out


def apply_background(env: Any, p: dict[str, Any]) -> None:
    """Retextures the table and the floor; geometry and poses are untouched.

    The generated texture's colours are blended over each material's original base colour with
    weight `color_distance` (1 = the seeded colours alone).
    """
    w = float(p["color_distance"])
    table_scene = env.task_adapter.actor(env, env.task_adapter.table_scene)
    for part, actor in (("table", table_scene.table), ("floor", table_scene.ground)):
        tex = make_texture(
            p[f"{part}_texture"],
            p[f"{part}_color"],
            p[f"{part}_color2"],
            p["texture_seed"] + (part == "floor"),
        )
        for mat in _materials(actor):
            old = np.asarray(mat.base_color[:3], dtype=np.float32)
            blended = tex.copy()
            blended[..., :3] = w * tex[..., :3] + (1 - w) * old[None, None]
            mat.base_color = [1.0, 1.0, 1.0, 1.0]
            mat.base_color_texture = sapien.render.RenderTexture2D(blended, "R32G32B32A32Sfloat")


def build_distractors(scene: Any, p: dict[str, Any]) -> list[Any]:
    """Builds the variant's distractor primitives (placed at episode initialisation)."""
    out = []
    for i, (shape, color) in enumerate(
        zip(p.get("distractor_shapes", []), p.get("distractor_colors", []), strict=True)
    ):
        rgba = [*color, 1.0]
        pose = sapien.Pose(p=[0.0, 0.0, -1.0 - i])
        h = DISTRACTOR_HALF_SIZE
        if shape == "box":
            a = actors.build_box(scene, [h, h * 1.4, h], rgba, f"distractor_{i}", initial_pose=pose)
        elif shape == "sphere":
            a = actors.build_sphere(scene, h, rgba, f"distractor_{i}", initial_pose=pose)
        else:
            a = actors.build_cylinder(scene, h, h, rgba, f"distractor_{i}", initial_pose=pose)
        out.append(a)
    return out


def apply_layout(env: Any, p: dict[str, Any]) -> None:
    """Displaces the manipulated object and places distractors clear of task objects."""
    adapter: TaskAdapter = env.task_adapter
    obj = adapter.actor(env, adapter.obj)
    pose = obj.pose.raw_pose.clone()
    origin = pose[0, :2].numpy().astype(np.float64)
    solid = [adapter.actor(env, name) for name in adapter.others]
    if adapter.solid_goal and adapter.goal is not None:
        solid.append(adapter.goal_actor(env))
    obstacles = [a.pose.p[0, :2].cpu().numpy() for a in solid]
    shift = displacement(origin, p, obstacles)
    pose[:, 0:2] += torch.as_tensor(shift, dtype=pose.dtype)
    obj.set_pose(Pose.create(pose))
    occupied = [footprint(obj, point=True)]
    goal = adapter.goal_actor(env)
    if goal is not None:
        occupied.append(footprint(goal, point=True))
    occupied += [footprint(adapter.actor(env, name)) for name in adapter.others]
    rng = np.random.default_rng(p["placement_seed"])
    for d in env.distractors:
        xy = _free_spot(rng, occupied, adapter.workspace)
        occupied.append((xy, xy))
        d.set_pose(sapien.Pose(p=[float(xy[0]), float(xy[1]), DISTRACTOR_HALF_SIZE + 1e-3]))


def displacement(origin: np.ndarray, p: dict[str, Any], obstacles: list[np.ndarray]) -> np.ndarray:
    """The xy shift of the level's distance in the variant's direction; if that lands within
    DISPLACE_CLEARANCE of a solid task actor, the first of the opposite and the two perpendicular
    directions that does not (the seeded one when none does)."""
    dist = p["target_displacement_cm"] / 100.0
    base = np.deg2rad(p["displacement_angle_deg"])
    for turn in (0.0, np.pi, np.pi / 2, -np.pi / 2):
        shift = dist * np.array([np.cos(base + turn), np.sin(base + turn)])
        if all(np.linalg.norm(origin + shift - o) >= DISPLACE_CLEARANCE for o in obstacles):
            return shift
    return dist * np.array([np.cos(base), np.sin(base)])


Box = tuple[np.ndarray, np.ndarray]  # xy lower and upper corners


def footprint(actor: Any, point: bool = False) -> Box:
    """The actor's xy extent on the table: its collision mesh's bounds, or its centre as a point
    (`point`, or an actor without collision shapes such as a goal marker)."""
    centre = actor.pose.p[0, :2].cpu().numpy().astype(np.float64)
    mesh = None if point else actor.get_first_collision_mesh(to_world_frame=True)
    if mesh is None:
        return centre, centre
    return mesh.bounds[0, :2].astype(np.float64), mesh.bounds[1, :2].astype(np.float64)


def _gap(xy: np.ndarray, box: Box) -> float:
    """xy distance from a point to a box (0 inside it)."""
    return float(np.linalg.norm(xy - np.clip(xy, box[0], box[1])))


def _free_spot(
    rng: np.random.Generator, occupied: list[Box], workspace: tuple[tuple[float, float], ...]
) -> np.ndarray:
    for _ in range(1000):
        xy = np.array([rng.uniform(*workspace[0]), rng.uniform(*workspace[1])])
        if all(_gap(xy, box) >= CLEARANCE for box in occupied):
            return xy
    raise RuntimeError("no free spot for a distractor on the table")


def apply_robot_offset(env: Any, p: dict[str, Any]) -> None:
    """Adds norm * direction to the initial arm joints (clipped to the joint limits)."""
    offset = p["joint_offset_norm"] * np.asarray(p["direction"], dtype=np.float64)
    _offset_arm(env, offset)


def apply_joint_offsets(env: Any, offsets: dict[int, float]) -> None:
    """The task adapter's change of the initial arm joints (joint index -> radians added)."""
    offset = np.zeros(ARM_JOINTS)
    for joint, value in offsets.items():
        offset[joint] = value
    _offset_arm(env, offset)


def _offset_arm(env: Any, offset: np.ndarray) -> None:
    """Adds `offset` to the current arm joints (clipped to the joint limits) and resets there."""
    robot = env.agent.robot
    qpos = robot.get_qpos().clone()
    limits = robot.get_qlimits()[0].cpu()
    arm = qpos[0, :ARM_JOINTS] + torch.as_tensor(offset, dtype=qpos.dtype)
    qpos[0, :ARM_JOINTS] = torch.clamp(arm, limits[:ARM_JOINTS, 0], limits[:ARM_JOINTS, 1])
    env.agent.reset(qpos)
