"""Scripted experts, demonstration collection and training windows, on the real simulator."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from bench.data.collect import collect
from bench.data.episodes import episode_files, load_meta, read_episode
from bench.data.splits import split_files
from bench.data.timeline import sample_indices
from bench.data.windows import WindowDataset

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("task", ["PickCube-v1", "PushCube-v1", "PullCube-v1", "StackCube-v1"])
def test_expert_succeeds_in_domain(full_suite, task) -> None:
    from bench.policies.expert import ExpertPolicy
    from bench.sim.env import SuiteEnv
    from bench.sim.rollout import run_episode

    env = SuiteEnv(full_suite, task)
    try:
        outcomes = [
            run_episode(env, ExpertPolicy(), v, replan=1) for v in full_suite.in_domain(task)[:4]
        ]
    finally:
        env.close()
    assert all(o.error is None for o in outcomes)
    assert sum(bool(o.success) for o in outcomes) >= 3, [o.steps for o in outcomes]


def test_episode_round_trip(quick_dataset, quick_suite) -> None:
    files = episode_files(quick_dataset)
    assert len(files) == 3 * len(quick_suite.tasks)
    ep = read_episode(files[0])
    steps = ep["actions"].shape[0]
    h, w = quick_suite.cameras["third_person"].height, quick_suite.cameras["third_person"].width
    assert ep["third_person"].shape == (steps + 1, h, w, 3)
    assert ep["wrist"].shape == (steps + 1, h, w, 3) and ep["wrist"].dtype == np.uint8
    assert ep["third_person_depth"].shape == (steps + 1, h, w)
    assert ep["proprio"].shape == (steps + 1, 18) and ep["ee_pos"].shape == (steps + 1, 3)
    assert np.abs(ep["actions"]).max() <= 1.0
    assert ep["attrs"]["success"] and ep["attrs"]["instruction"]
    assert ep["third_person"].std() > 5  # real pixels, not blank frames
    meta = load_meta(quick_dataset)
    assert meta["suite_hash"] == quick_suite.raw_hash
    assert meta["resolution"]["third_person"] == [h, w] and meta["versions"]["mani-skill"]
    assert set(meta["episodes"]) == {f"{p.parent.name}/{p.stem}" for p in files}


def test_recorded_actions_replay_the_demo(quick_dataset, env_pool, quick_suite) -> None:
    """The recorded frames and actions are consistent with the simulator: replaying the actions
    from the recorded seed reproduces the recorded proprio."""
    from bench.core.vocabulary import IN_DOMAIN
    from bench.suite import Variant

    path = episode_files(quick_dataset)[0]
    ep = read_episode(path, images=False)
    task, seed = ep["attrs"]["task"], int(ep["attrs"]["seed"])
    env = env_pool.get(task)
    env.reset(Variant("x", task, IN_DOMAIN, 0, 0, seed, {}, ""))
    for a in ep["actions"]:
        env.step(a)
    assert np.allclose(env.proprio(), ep["proprio"][-1], atol=1e-5)


def test_windows_shapes_masks_and_normalisation(quick_dataset) -> None:
    train, val = WindowDataset(quick_dataset, "train"), WindowDataset(quick_dataset, "val")
    assert len(train) > 0
    item = train[0]
    assert item["frames"].shape[:2] == (9, 2) and item["frames"].dtype.is_floating_point is False
    assert item["actions"].shape == (32, 4) and item["action_pad"].shape == (32,)
    assert item["proprio"].shape == (18,) and isinstance(item["instruction"], str)
    # The last window of an episode starts one step before the first success; the recorded
    # hold supervises its tail, the rest is padding (the last action repeated).
    from bench.data.collect import HOLD_STEPS

    i_last = max(i for i, (e, _) in enumerate(train.index) if e == 0)
    last = train[i_last]
    key = f"{train.files[0].parent.name}/{train.files[0].stem}"
    steps, first = train.meta["episodes"][key], train.meta["success_steps"][key]
    assert last["t"] == first - 1 and steps == first + HOLD_STEPS
    idx, valid = sample_indices(last["t"], steps)
    assert last["frame_valid"].tolist() == valid.tolist() and valid[:5].all() and not valid[-1]
    assert last["action_pad"].tolist() == [False] * (1 + HOLD_STEPS) + [True] * (31 - HOLD_STEPS)
    assert np.array_equal(last["actions"][-1].numpy(), last["actions"][HOLD_STEPS].numpy())
    # Proprio is z-scored with training statistics.
    all_p = np.stack([train[i]["proprio"].numpy() for i in range(len(train))])
    assert np.abs(all_p.mean(0)).max() < 0.5
    assert val.files and not set(val.files) & set(train.files)  # split by episode


def test_demos_hold_still_after_the_first_success_where_success_needs_rest(
    quick_dataset, quick_suite
) -> None:
    """PickCube's success needs a still robot: after the expert's first success the robot holds
    still (no motion, gripper unchanged) for `hold_steps` recorded steps, so the chunks that
    reach past the success are supervised. PushCube's success is crossed in motion: its demos
    end at the first success."""
    from bench.data.collect import HOLD_STEPS

    assert load_meta(quick_dataset)["hold_steps"] == HOLD_STEPS
    seen = set()
    for path in episode_files(quick_dataset):
        ep = read_episode(path, images=False)
        task, first, actions = ep["attrs"]["task"], int(ep["attrs"]["success_step"]), ep["actions"]
        rest = quick_suite.tasks[task].adapter.success_at_rest
        assert rest == (task == "PickCube-v1")
        assert actions.shape[0] == first + (HOLD_STEPS if rest else 0)
        held = actions[first:]
        assert np.all(held[:, :3] == 0) and np.all(held[:, 3] == actions[first - 1, 3])
        assert np.abs(actions[:first, :3]).max() > 0.1  # the expert's own motion before it
        assert ep["attrs"]["success_held"]  # still at the goal: still solved
        seen.add(task)
    assert seen == {"PickCube-v1", "PushCube-v1"}


def test_collect_refuses_to_mix_hold_steps(quick_dataset, tmp_path: Path) -> None:
    from bench.core.errors import UserError

    one = episode_files(quick_dataset)[0]
    (tmp_path / one.parent.name).mkdir()
    (tmp_path / one.parent.name / one.name).write_bytes(one.read_bytes())
    with pytest.raises(UserError, match="hold_steps=16.*asks for 0"):
        collect(ROOT / "suites" / "quick.yaml", 3, tmp_path, progress=False, hold_steps=0)
    with pytest.raises(UserError, match="hold_steps: expected an integer >= 0"):
        collect(ROOT / "suites" / "quick.yaml", 3, tmp_path, progress=False, hold_steps=-1)


def test_hold_action_is_the_controllers_stay_put() -> None:
    from bench.data.collect import hold_action

    last = np.array([0.3, -0.2, 0.1, -1.0], np.float32)
    assert hold_action("pd_ee_delta_pos", last).tolist() == [0.0, 0.0, 0.0, -1.0]
    assert hold_action("pd_joint_pos", last).tolist() == last.tolist()


def test_split_is_by_episode(quick_dataset) -> None:
    every = split_files(quick_dataset, "all")
    assert sorted(
        split_files(quick_dataset, "train") + split_files(quick_dataset, "val")
    ) == sorted(every)


def test_killed_collect_resumes_to_exactly_the_request(tmp_path: Path) -> None:
    out = tmp_path / "data"
    cmd = [
        sys.executable,
        "-m",
        "bench.cli",
        "collect",
        str(ROOT / "suites" / "quick.yaml"),
        "--episodes",
        "3",
        "--out",
        str(out),
        "--task",
        "PushCube-v1",
    ]
    proc = subprocess.Popen(
        cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True
    )
    deadline = time.time() + 240
    while time.time() < deadline and not list(out.glob("*/ep_*.h5")):
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    before = list(out.glob("*/ep_*.h5"))
    assert 1 <= len(before) < 3, "the kill should land mid-way"
    report = collect(ROOT / "suites" / "quick.yaml", 3, out, tasks=["PushCube-v1"], progress=False)
    files = list(out.glob("PushCube-v1/ep_*.h5"))
    assert len(files) == 3 and report.kept["PushCube-v1"] == 3
    assert not list(out.glob("*/*.tmp-*"))
    for f in files:
        with h5py.File(f, "r") as h:
            assert h["actions"].shape[0] + 1 == h["obs/third_person"].shape[0]
    again = collect(ROOT / "suites" / "quick.yaml", 3, out, tasks=["PushCube-v1"], progress=False)
    assert again.new == {} and len(list(out.glob("PushCube-v1/ep_*.h5"))) == 3
