"""Task adapters: the registry, suites naming adapters by import path, every perturbation on the
new built-in tasks and their scripted experts, on the real simulator (small cameras)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from bench.cli import main
from bench.core.errors import ConfigError, UserError
from bench.store import Store
from bench.suite import load_suite
from bench.tasks import get_adapter, make_expert, registered_tasks

ROOT = Path(__file__).resolve().parents[1]
PLUS8 = ROOT / "suites" / "maniskill_plus_8.yaml"
NEW_TASKS = ("PlaceSphere-v1", "StackPyramid-v1", "PokeCube-v1", "LiftPegUpright-v1")
USER_TASK = "PullCubeTool-v1"


def small_suite(tmp_path: Path, tasks: dict, name: str = "small.yaml", steps: int = 0) -> Path:
    """maniskill_plus_8 cut to `tasks` (suite entries), 32 px cameras, level 3 of every category,
    one variant per level and one in-domain episode; `steps` > 0 caps the episode length."""
    raw = yaml.safe_load(PLUS8.read_text())
    raw["tasks"] = tasks
    if steps:
        for entry in raw["tasks"].values():
            entry["max_episode_steps"] = steps
    raw["cameras"] = {cam: {"width": 32, "height": 32} for cam in ("third_person", "wrist")}
    raw["in_domain"]["episodes"] = 1
    for cat in raw["categories"].values():
        cat["variants_per_level"] = 1
        cat["levels"] = [{"level": 3, **cat["levels"][2]}]
    path = tmp_path / name
    path.write_text(yaml.safe_dump(raw, sort_keys=False))
    return path


def user_task(adapter: str = "example_task_adapter:PULL_CUBE_TOOL") -> dict:
    return {USER_TASK: {"adapter": adapter}}


# ---------------------------------------------------------------------------------------------
# Registry and suite schema (no simulator).


def test_registry_holds_eight_tasks_each_with_an_expert() -> None:
    assert set(NEW_TASKS) < set(registered_tasks()) and len(registered_tasks()) >= 8
    for task in registered_tasks():
        assert callable(get_adapter(task).expert), task
        assert make_expert(task) is not make_expert(task)  # a fresh expert per episode
    with pytest.raises(KeyError, match="registered: PickCube-v1, PushCube-v1"):
        get_adapter("OpenDoor-v9")


def test_success_at_rest_is_set_where_maniskill_success_needs_stillness() -> None:
    """`success_at_rest` (a recorded hold after the success) matches ManiSkill's own evaluate():
    True exactly where it checks that the robot or the object is static."""
    import inspect

    import mani_skill.envs  # noqa: F401  - registers the tasks
    from mani_skill.utils.registration import REGISTERED_ENVS

    for task in registered_tasks():
        source = inspect.getsource(REGISTERED_ENVS[task].cls.evaluate)
        assert get_adapter(task).success_at_rest == ("is_static(" in source), task
    assert get_adapter("PickCube-v1").success_at_rest
    assert not get_adapter("PushCube-v1").success_at_rest


def test_shipped_suites_say_what_the_adapters_say() -> None:
    """The instructions of the shipped suites are the adapters' (checked against renders)."""
    for name in ("quick.yaml", "maniskill_plus.yaml", "maniskill_plus_8.yaml"):
        for task, spec in load_suite(ROOT / "suites" / name).tasks.items():
            adapter = get_adapter(task)
            assert spec.instruction == adapter.instruction, (name, task)
            assert spec.language_bank == dict(adapter.language_bank), (name, task)
    push = load_suite(ROOT / "suites" / "quick.yaml").tasks["PushCube-v1"]
    assert "blue cube" in push.instruction and "red cube" not in str(push.language_bank)


def test_a_task_without_instruction_takes_the_adapters_defaults(tmp_path: Path) -> None:
    path = small_suite(tmp_path, {"PokeCube-v1": None, "LiftPegUpright-v1": {}})
    suite = load_suite(path)
    poke = suite.tasks["PokeCube-v1"]
    assert poke.instruction == get_adapter("PokeCube-v1").instruction
    assert poke.max_episode_steps == get_adapter("PokeCube-v1").max_episode_steps
    language = suite.variants("PokeCube-v1", "language")[0]
    assert language.instruction in poke.language_bank[language.params["style"]]
    # The defaults enter the hash: a suite spelling them out hashes the same.
    spelled = yaml.safe_load(path.read_text())
    for task, entry in spelled["tasks"].items():
        spec = suite.tasks[task]
        entry = spelled["tasks"][task] = {}
        entry.update(instruction=spec.instruction, max_episode_steps=spec.max_episode_steps)
        entry["language_bank"] = {k: list(v) for k, v in spec.language_bank.items()}
    other = tmp_path / "spelled.yaml"
    other.write_text(yaml.safe_dump(spelled, sort_keys=False))
    assert load_suite(other).raw_hash == suite.raw_hash


def test_a_suite_names_an_adapter_by_import_path(tmp_path: Path) -> None:
    for spec in ("example_task_adapter:PULL_CUBE_TOOL", "example_task_adapter:make_adapter"):
        suite = load_suite(small_suite(tmp_path, user_task(spec)))
        assert suite.tasks[USER_TASK].adapter.table_scene == "scene_builder"
        assert get_adapter(USER_TASK).env_id == USER_TASK  # registered for the expert lookup
    with pytest.raises(UserError, match=f"task {USER_TASK} needs a scripted expert"):
        make_expert(USER_TASK)


BAD_ADAPTERS = [
    ("no_such_module_here:X", "an importable module (ModuleNotFoundError"),
    ("example_task_adapter:MISSING", "an attribute 'MISSING' in example_task_adapter"),
    ("example_task_adapter:NOT_AN_ADAPTER", "a bench.tasks.TaskAdapter (got dict)"),
    ("example_task_adapter", "an import path of the form module.path:attr"),
]


@pytest.mark.parametrize("spec,expected", BAD_ADAPTERS)
def test_bad_adapter_names_file_field_and_expectation(tmp_path, spec, expected) -> None:
    path = small_suite(tmp_path, user_task(spec))
    with pytest.raises(ConfigError) as info:
        load_suite(path)
    err = info.value
    assert (err.file, err.field) == (str(path), f"tasks.{USER_TASK}.adapter"), str(err)
    assert expected in err.expected, str(err)


def test_an_adapter_for_another_task_is_refused(tmp_path: Path) -> None:
    path = small_suite(tmp_path, {"RollBall-v1": {"adapter": "example_task_adapter:make_adapter"}})
    with pytest.raises(ConfigError, match="expected an adapter for RollBall-v1") as info:
        load_suite(path)
    assert info.value.field == "tasks.RollBall-v1.adapter"


# ---------------------------------------------------------------------------------------------
# A user task through the CLI: list, render, evaluate; collect refuses it.


@pytest.fixture
def from_repo_root(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(ROOT)


def test_user_task_lists_renders_and_evaluates(tmp_path, capsys, from_repo_root) -> None:
    path = str(small_suite(tmp_path, user_task(), steps=6))
    assert main(["list", path, "--category", "layout"]) == 0
    assert f"{USER_TASK}/layout/L3/000" in capsys.readouterr().out
    png = tmp_path / "layout.png"
    assert main(["render", path, f"{USER_TASK}/layout/L3/000", "-o", str(png), "--scale", "2"]) == 0
    from PIL import Image

    assert Image.open(png).size == (4 * 32 * 2, 32 * 2)
    results = tmp_path / "results"
    args = ["eval", path, "--policy", "random", "--category", "layout", "--results", str(results)]
    assert main(args) == 0
    episodes = Store(results).episodes_df()
    assert len(episodes) == 2 and set(episodes["task"]) == {USER_TASK}  # perturbed + clean twin
    assert episodes["error"].isna().all(), episodes["error"].tolist()


def test_user_task_layout_moves_its_cube_and_clears_its_tool(tmp_path, from_repo_root) -> None:
    from bench.sim.env import SuiteEnv

    suite = load_suite(small_suite(tmp_path, user_task()))
    env = SuiteEnv(suite, USER_TASK)
    try:
        env.reset(suite.in_domain(USER_TASK)[0])
        state = env.privileged()
        assert {"l_shape_tool_pos", "l_shape_tool_quat"} <= set(state) and "goal_pos" not in state
        check_layout(env, suite.variants(USER_TASK, "layout")[0])
        for category in ("layout", "background"):  # the table of `scene_builder` recoloured
            variant = suite.variants(USER_TASK, category)[0]
            env.reset(variant)
            perturbed = env.render()["third_person"]
            env.reset(variant.clean_twin())
            least = 0.3 if category == "layout" else 1.0
            assert changed(perturbed, env.render()["third_person"]) > least, category
    finally:
        env.close()


def test_collect_refuses_a_task_without_expert(tmp_path, capsys, from_repo_root) -> None:
    path = str(small_suite(tmp_path, user_task()))
    out = tmp_path / "data"
    assert main(["collect", path, "--episodes", "1", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"task {USER_TASK} needs a scripted expert" in err and err.count("\n") == 1
    assert not out.exists()
    assert main(["experts", path, "--seeds", "1"]) == 2
    assert f"task {USER_TASK} needs a scripted expert" in capsys.readouterr().err


def test_an_adapter_naming_a_missing_actor_fails_naming_it(tmp_path, capsys, from_repo_root):
    path = str(small_suite(tmp_path, user_task("example_task_adapter:MISNAMED")))
    png = str(tmp_path / "x.png")
    assert main(["render", path, f"{USER_TASK}/camera/L3/000", "-o", png]) == 2
    err = capsys.readouterr().err
    assert f"task adapter for {USER_TASK}" in err and "no attribute 'no_such_actor'" in err
    assert "its actors are: cube, l_shape_tool" in err


# ---------------------------------------------------------------------------------------------
# Every category on every new built-in task, and its expert.


@pytest.fixture(scope="module")
def plus8_small(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("plus8")
    return load_suite(small_suite(tmp, {t: {} for t in NEW_TASKS}))


def changed(a: np.ndarray, b: np.ndarray) -> float:
    """Percent of pixels that changed visibly (by more than 40 in some channel)."""
    return 100.0 * float((np.abs(a.astype(int) - b).max(-1) > 40).mean())


@pytest.mark.parametrize("task", NEW_TASKS)
def test_every_category_applies_to_the_new_task(plus8_small, task) -> None:
    from bench.sim.env import SuiteEnv

    env = SuiteEnv(plus8_small, task)
    try:
        for category in ("camera", "light", "background", "noise", "layout"):
            variant = plus8_small.variants(task, category)[0]
            env.reset(variant.clean_twin())
            clean = env.render()["third_person"]
            env.reset(variant)
            least = 0.3 if category == "layout" else 1.0  # small objects at 32 px: > 3 pixels
            assert changed(env.render()["third_person"], clean) > least, category
        check_layout(env, plus8_small.variants(task, "layout")[0])
        robot = plus8_small.variants(task, "robot")[0]
        env.reset(robot)
        offset = robot.params["joint_offset_norm"]
        qpos = env.base.agent.robot.get_qpos()[0, :7].numpy()
        env.reset(robot.clean_twin())
        clean_q = env.base.agent.robot.get_qpos()[0, :7].numpy()
        assert np.isclose(np.linalg.norm(qpos - clean_q), offset, atol=1e-4)
    finally:
        env.close()


def check_layout(env, variant) -> None:
    """The object moved by the level's distance from where its clean twin has it; distractors
    clear of every task actor."""
    from bench.sim.perturb.scene import CLEARANCE, _gap, footprint

    env.reset(variant.clean_twin())
    clean_state = env.privileged()
    env.reset(variant)
    state = env.privileged()
    shift = np.linalg.norm((state["obj_pos"] - clean_state["obj_pos"])[:2])
    assert np.isclose(shift, variant.params["target_displacement_cm"] / 100, atol=2e-3)
    adapter = env.adapter
    actors = [adapter.actor(env.base, n) for n in adapter.others]
    points = [state["obj_pos"][:2]] + ([state["goal_pos"][:2]] if "goal_pos" in state else [])
    assert len(env.base.distractors) == variant.params["distractors"] > 0
    for d in env.base.distractors:
        xy = d.pose.p[0, :2].numpy()
        assert all(np.linalg.norm(xy - p) >= CLEARANCE - 1e-6 for p in points)
        assert all(_gap(xy, footprint(a)) >= CLEARANCE - 1e-6 for a in actors)


@pytest.mark.parametrize("task", NEW_TASKS)
def test_new_task_expert_succeeds_in_domain(plus8_small, task) -> None:
    from bench.core.vocabulary import IN_DOMAIN
    from bench.policies.expert import ExpertPolicy
    from bench.sim.env import SuiteEnv
    from bench.sim.rollout import run_episode
    from bench.suite import Variant

    env = SuiteEnv(plus8_small, task)
    try:
        variants = [Variant(f"{task}/x/{k}", task, IN_DOMAIN, 0, k, k, {}, "") for k in range(3)]
        outcomes = [run_episode(env, ExpertPolicy(), v, replan=1) for v in variants]
    finally:
        env.close()
    assert all(o.error is None for o in outcomes), [o.error for o in outcomes]
    assert all(o.success for o in outcomes), [o.steps for o in outcomes]


def test_lift_peg_hand_is_turned_so_fingers_close_across_the_peg(plus8_small) -> None:
    from bench.sim.env import SuiteEnv
    from bench.tasks.experts import axis_of

    env = SuiteEnv(plus8_small, "LiftPegUpright-v1")
    try:
        env.reset(plus8_small.in_domain("LiftPegUpright-v1")[0])
        state = env.privileged()
    finally:
        env.close()
    closing = axis_of(state["tcp_quat"], 1)  # the fingers close along the hand's y axis
    peg = axis_of(state["obj_quat"], 0)
    assert abs(closing @ peg) < 0.1 and abs(closing[1]) > 0.95


def test_a_task_whose_env_supports_another_robot_is_refused(tmp_path, capsys, from_repo_root):
    """PushT-v1 declares only panda_stick; ManiSkill would merely warn and run it on the Panda
    with its wrist camera. `render` and `eval` refuse it, naming the file, the field, the robot
    and the robots the env supports; `eval` before anything is written."""
    path = str(small_suite(tmp_path, {"PushT-v1": {"adapter": "example_task_adapter:PUSH_T"}}))
    assert main(["list", path, "--category", "camera"]) == 0  # parsing needs no simulator
    assert "PushT-v1/camera/L3/000" in capsys.readouterr().out
    png = tmp_path / "x.png"
    assert main(["render", path, "PushT-v1/camera/L3/000", "-o", str(png)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {path}: tasks.PushT-v1: ") and err.count("\n") == 1, err
    assert "panda_wristcam" in err and "PushT-v1 supports only panda_stick" in err, err
    assert not png.exists()
    results = tmp_path / "results"
    assert main(["eval", path, "--policy", "random", "--results", str(results)]) == 2
    assert "PushT-v1 supports only panda_stick" in capsys.readouterr().err
    assert not results.exists()


def test_tasks_supporting_the_plain_panda_admit_the_suites_robot() -> None:
    """The suites' robot is the Panda with its wrist camera: tasks that list `panda` (PickCube-v1,
    PushCube-v1, ...) or `panda_wristcam` (StackCube-v1) or nothing admit it; others do not."""
    from bench.sim.env import registered_class
    from bench.sim.robot import robot_supported

    for task in ("PickCube-v1", "PushCube-v1", "StackCube-v1", "PullCubeTool-v1"):
        assert robot_supported(registered_class(task).SUPPORTED_ROBOTS), task
    assert robot_supported(None)
    assert not robot_supported(registered_class("PushT-v1").SUPPORTED_ROBOTS)
    assert not robot_supported([("panda_wristcam", "panda_wristcam")])  # a two-robot task
