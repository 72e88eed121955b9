"""Each perturbation category, applied for real in the rendered ManiSkill3 scene (CPU)."""

from __future__ import annotations

import numpy as np
import pytest

from bench.sim.perturb.noise import psnr, psnr_band
from bench.sim.perturb.scene import ARM_JOINTS, camera_eye_target, perturbed_camera

TASK = "PickCube-v1"


def first(suite, category: str, level: int | None = None, task: str = TASK):
    return next(v for v in suite.variants(task, category) if level in (None, v.level))


def observe(env, variant):
    env.reset(variant)
    return env.render(), env.privileged(), env.camera_params()


def luminance(img: np.ndarray) -> float:
    return float((img.astype(np.float64) @ [0.299, 0.587, 0.114]).mean())


@pytest.fixture(scope="module")
def env(env_pool):
    return env_pool.get(TASK)


def test_camera_moves_extrinsics_by_the_parameters(env, quick_suite) -> None:
    v = first(quick_suite, "camera")
    clean_img, _, clean_cam = observe(env, v.clean_twin())
    img, _, cam = observe(env, v)
    pose = clean_cam["third_person"]["cam2world_gl"]
    eye = pose[:3, 3]
    assert np.linalg.norm(cam["third_person"]["cam2world_gl"][:3, 3] - eye) > 0.1
    # The reported extrinsics are exactly where the parameters put the camera.
    expected_pose, expected_fov = perturbed_camera(_clean_pose(env), np.pi / 2, v.params)
    assert np.allclose(cam["third_person"]["cam2world_gl"][:3, 3], expected_pose.p, atol=1e-4)
    fy = cam["third_person"]["intrinsic_cv"][1, 1]
    h = img["third_person"].shape[0]
    assert np.isclose(2 * np.arctan(h / (2 * fy)), expected_fov, atol=1e-4)
    # The orbit keeps the look-at target and scales the distance.
    _, target = camera_eye_target(_clean_pose(env))
    d0, d1 = np.linalg.norm(eye - target), np.linalg.norm(expected_pose.p - target)
    assert np.isclose(d1 / d0, v.params["distance_scale"], rtol=1e-3)
    assert np.abs(img["third_person"].astype(int) - clean_img["third_person"]).mean() > 5
    assert np.array_equal(cam["wrist"]["intrinsic_cv"], clean_cam["wrist"]["intrinsic_cv"])


def _clean_pose(env):
    """The task's own third-person camera pose (what the camera perturbation starts from)."""
    from mani_skill.utils import sapien_utils

    base = env.base
    return sapien_utils.look_at(eye=base.sensor_cam_eye_pos, target=base.sensor_cam_target_pos)


@pytest.mark.parametrize("level,brighter", [(3, False), (4, True)])
def test_light_moves_luminance_in_the_parameters_direction(env, full_suite, level, brighter):
    v = first(full_suite, "light", level)
    clean, *_ = observe(env, v.clean_twin())
    pert, *_ = observe(env, v)
    for cam in ("third_person", "wrist"):
        change = luminance(pert[cam]) - luminance(clean[cam])
        assert (change > 3) if brighter else (change < -3), (cam, change)


def test_background_recolours_the_table_and_moves_nothing(env, quick_suite) -> None:
    v = first(quick_suite, "background")
    clean, clean_state, _ = observe(env, v.clean_twin())
    qpos_clean = env.base.agent.robot.get_qpos().clone()
    pert, state, _ = observe(env, v)
    for key in ("tcp_pos", "obj_pos", "obj_quat", "goal_pos"):
        assert np.array_equal(clean_state[key], state[key]), key
    assert np.array_equal(qpos_clean.numpy(), env.base.agent.robot.get_qpos().numpy())
    table_rows = slice(int(0.8 * clean["third_person"].shape[0]), None)  # the near table edge
    diff = np.abs(pert["third_person"][table_rows].astype(int) - clean["third_person"][table_rows])
    assert diff.mean() > 20


def test_noise_psnr_in_band_and_falling_with_severity(env, full_suite) -> None:
    levels = [v for v in full_suite.variants(TASK, "noise") if v.params["kind"] == "gaussian_noise"]
    by_level = {v.level: v for v in reversed(levels)}
    values = []
    for level in range(1, 6):
        v = by_level[level]
        clean, *_ = observe(env, v.clean_twin())
        pert, *_ = observe(env, v)
        assert np.array_equal(clean["wrist"], pert["wrist"])  # third-person camera only
        value = psnr(clean["third_person"], pert["third_person"])
        lo, hi = psnr_band("gaussian_noise", level)
        assert lo <= value <= hi, (level, value)
        values.append(value)
    assert values == sorted(values, reverse=True)


@pytest.mark.parametrize("kind", ["gaussian_blur", "motion_blur", "fog", "jpeg"])
def test_every_corruption_falls_with_severity(env, quick_suite, kind) -> None:
    from bench.sim.perturb.noise import corrupt

    env.reset(quick_suite.in_domain(TASK)[0])
    img = env.render()["third_person"]
    values = [psnr(img, corrupt(img, kind, s, seed=3)) for s in range(1, 6)]
    assert values == sorted(values, reverse=True)
    assert all(psnr_band(kind, s)[0] <= x <= psnr_band(kind, s)[1] for s, x in enumerate(values, 1))


def test_layout_displaces_the_target_and_adds_distractors(env, full_suite) -> None:
    for level in (1, 5):
        v = first(full_suite, "layout", level)
        _, clean, _ = observe(env, v.clean_twin())
        _, state, _ = observe(env, v)
        shift = np.linalg.norm((state["obj_pos"] - clean["obj_pos"])[:2])
        assert np.isclose(shift, v.params["target_displacement_cm"] / 100, atol=1e-4)
        distractors = env.base.distractors
        assert len(distractors) == v.params["distractors"] == level
        spots = [d.pose.p[0, :2].numpy() for d in distractors]
        for xy in spots:
            assert np.linalg.norm(xy - state["obj_pos"][:2]) >= 0.07
            assert np.linalg.norm(xy - state["goal_pos"][:2]) >= 0.07
    env.reset(full_suite.in_domain(TASK)[0])
    assert env.base.distractors == []


def test_robot_initial_joint_offset_has_the_levels_norm(env, full_suite) -> None:
    for level in (1, 5):
        v = first(full_suite, "robot", level)
        env.reset(v.clean_twin())
        clean = env.base.agent.robot.get_qpos()[0, :ARM_JOINTS].numpy().copy()
        env.reset(v)
        pert = env.base.agent.robot.get_qpos()[0, :ARM_JOINTS].numpy()
        assert np.isclose(np.linalg.norm(pert - clean), v.params["joint_offset_norm"], atol=1e-4)


def test_language_rewrites_come_from_the_bank(env, quick_suite) -> None:
    v = first(quick_suite, "language")
    env.reset(v)
    obs = env.observe(render=False)
    bank = quick_suite.tasks[TASK].language_bank[v.params["style"]]
    assert obs.instruction in bank and obs.instruction != quick_suite.tasks[TASK].instruction


def test_same_variant_and_seed_give_bit_identical_pixels(env, quick_suite) -> None:
    for category in ("layout", "light", "noise", "camera"):
        v = first(quick_suite, category)
        a, *_ = observe(env, v)
        observe(env, first(quick_suite, "background"))  # something else in between
        b, *_ = observe(env, v)
        for cam in ("third_person", "wrist"):
            assert np.array_equal(a[cam], b[cam]), (category, cam)


def test_push_task_layout_keeps_distractors_off_the_goal(env_pool, quick_suite) -> None:
    env = env_pool.get("PushCube-v1")
    v = first(quick_suite, "layout", task="PushCube-v1")
    _, state, _ = observe(env, v)
    assert len(env.base.distractors) == v.params["distractors"]
    for d in env.base.distractors:
        assert np.linalg.norm(d.pose.p[0, :2].numpy() - state["goal_pos"][:2]) >= 0.07
