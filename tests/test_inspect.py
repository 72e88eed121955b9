"""`inspect`: stored episodes re-simulated into rerun recordings, read back with rerun's reader.

Episodes run on a copy of the quick suite cut to PushCube with a 16-step limit, because every
step of a recording renders both cameras (the dominant cost).
"""

from __future__ import annotations

import sqlite3
import stat
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from bench.cli import main
from bench.core.errors import UserError
from bench.core.files import default_file_mode
from bench.evaluation.evaluate import evaluate
from bench.inspection.recorder import (
    PREDICTED,
    WORKSPACE_HEIGHT,
    InspectArgs,
    decode_image,
    framed_box,
    read_blueprint,
    read_recording,
    record_episode,
    recording_path,
    replay_setup,
    resolve_run,
    select_episodes,
    spawn_viewer,
    state_images,
    state_pca,
    viewer_unavailable,
    workspace_box,
    workspace_eye,
)
from bench.policies.expert import ExpertPolicy
from bench.policies.specs import RandomPolicy
from bench.sim.env import SuiteEnv
from bench.store import EpisodeRecord, Store
from bench.suite import load_suite
from bench.tasks import DEFAULT_WORKSPACE

ROOT = Path(__file__).resolve().parents[1]
TASK, LIMIT = "PushCube-v1", 16
NOISE = f"{TASK}/noise/L3/000"
EXPERT_WIN = f"{TASK}/in_domain/L0/001"  # the expert solves seed 1 in 14 steps


@pytest.fixture(scope="module")
def small_suite(tmp_path_factory) -> Path:
    raw = yaml.safe_load((ROOT / "suites" / "quick.yaml").read_text())
    raw["tasks"] = {TASK: {**raw["tasks"][TASK], "max_episode_steps": LIMIT}}
    raw["in_domain"]["episodes"] = 2
    raw["categories"] = {"noise": raw["categories"]["noise"]}
    path = tmp_path_factory.mktemp("suite") / "small.yaml"
    path.write_text(yaml.safe_dump(raw))
    return path


@pytest.fixture(scope="module")
def results(small_suite, tmp_path_factory) -> Path:
    """A real store: random on the noise variant (both arms), expert on the in-domain split."""
    out = tmp_path_factory.mktemp("results")
    evaluate(
        small_suite, "random", out, "random", {"axis": "t"}, progress=False, categories=["noise"]
    )
    evaluate(
        small_suite,
        "expert",
        out,
        "oracle",
        {"axis": "t"},
        progress=False,
        categories=["in_domain"],
    )
    return out


@pytest.fixture(scope="module")
def env(small_suite):
    e = SuiteEnv(load_suite(small_suite), TASK)
    yield e
    e.close()


def _scalars(df) -> np.ndarray:
    return np.stack([np.asarray(v, np.float64) for v in df["Scalars:scalars"]])


def _text(tables, entity: str) -> str:
    return str(np.asarray(tables.static[entity]["TextDocument:text"][0]).ravel()[0])


def test_random_failure_recording(results, small_suite, env, tmp_path, capsys) -> None:
    rc = main(
        [
            "inspect",
            "--results",
            str(results),
            "--run",
            "random",
            "--failures",
            "-o",
            str(tmp_path),
        ]
    )
    printed = capsys.readouterr().out
    path = recording_path(tmp_path, "random", NOISE, "perturbed")
    assert rc == 0, printed
    assert path == tmp_path / "random" / "PushCube-v1__noise__L3__000__perturbed.rrd"
    for arm in ("clean", "perturbed"):  # both arms of the variant failed
        assert (
            f"ok       {NOISE} {arm}: stored failure in {LIMIT} steps | replayed failure in "
            f"{LIMIT} steps" in printed
        )
    assert (
        printed.strip()
        .splitlines()[-1]
        .startswith(f"open them with: rerun {tmp_path / 'random'}/*.rrd")
    )
    assert not list(path.parent.glob(".*.tmp"))
    assert stat.S_IMODE(path.stat().st_mode) == default_file_mode()  # as open() makes it

    verify = subprocess.run(
        [sys.executable, "-m", "rerun_cli", "rrd", "verify", str(path)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert verify.returncode == 0, verify.stderr  # the viewer's own loader accepts the file

    rec = read_recording(path)
    counts = {e: len(df) for e, df in rec.temporal.items()}
    chunk = RandomPolicy().chunk
    queries = [f"action/predicted/q{s:04d}" for s in range(0, LIMIT, chunk)]
    assert counts == {
        "camera/third_person": LIMIT + 1,
        "camera/wrist": LIMIT + 1,
        "action/executed": LIMIT,
        "success": LIMIT + 1,
        "gripper/opening": LIMIT + 1,
        "gripper/grasped": LIMIT + 1,
        "world/ee_path": LIMIT + 1,
        "world/ee": LIMIT + 1,
        "world/object": LIMIT + 1,
        "world/goal": LIMIT + 1,
        **{q: chunk for q in queries},
    }
    assert rec.temporal["camera/wrist"]["step"].tolist() == list(range(LIMIT + 1))
    assert rec.temporal["action/executed"]["step"].tolist() == list(range(LIMIT))
    assert rec.temporal["success"]["step"].tolist() == list(range(LIMIT + 1))  # as the actions
    assert not _scalars(rec.temporal["success"]).any()  # the failure: success false throughout
    assert rec.blueprints == 1
    assert {"info/instruction", "info/variant", "info/episode"} <= set(rec.static)
    suite = load_suite(small_suite)
    variant = suite.variant(NOISE)
    assert _text(rec, "info/instruction") == suite.instruction(TASK)
    assert f'"kind": "{variant.params["kind"]}"' in _text(rec, "info/variant")
    assert "stored: failure in 16 steps" in _text(rec, "info/episode")

    # The actions are the random policy's chunks for the episode seed, executed 8 at a time.
    policy = RandomPolicy()
    policy.reset(TASK, "", variant.seed)
    chunks = [policy.act(None) for _ in queries]
    executed = _scalars(rec.temporal["action/executed"])
    np.testing.assert_allclose(executed, np.concatenate(chunks), atol=1e-6)
    np.testing.assert_allclose(_scalars(rec.temporal[queries[1]]), chunks[1], atol=1e-6)
    path_rows = rec.temporal["world/ee_path"]["LineStrips3D:strips"]
    assert len(np.asarray(path_rows.iloc[-1][0])) == LIMIT + 1  # the whole path at the end
    _check_legend_and_layout(rec, path, queries, _positions(rec))

    # The images are the observations rendered at those states, noise corruption included.
    env.reset(variant)
    for step in range(LIMIT + 1):
        if step in (0, 9, LIMIT):
            rendered = env.render()
            for cam in ("third_person", "wrist"):
                row = rec.temporal[f"camera/{cam}"].iloc[step]
                image = decode_image(row["Image:buffer"], row["Image:format"])
                np.testing.assert_array_equal(image, rendered[cam], err_msg=f"{cam} @ {step}")
        if step < LIMIT:
            env.step(executed[step])
    # The control arm played the clean twin: its first frame is the unperturbed render.
    env.reset(variant.clean_twin())
    clean = env.render()["third_person"]
    clean_rec = read_recording(recording_path(tmp_path, "random", NOISE, "clean"))
    assert "clean twin" in _text(clean_rec, "info/variant")
    for tables, equal in ((clean_rec, True), (rec, False)):
        row = tables.temporal["camera/third_person"].iloc[0]
        image = decode_image(row["Image:buffer"], row["Image:format"])
        assert np.array_equal(image, clean) == equal


def test_mismatch_is_reported_and_exits_1(results, tmp_path, capsys) -> None:
    copy = tmp_path / "results"
    copy.mkdir()
    with (
        sqlite3.connect(results / "store.sqlite") as src,
        sqlite3.connect(copy / "store.sqlite") as dst,
    ):
        src.backup(dst)
    store = Store(copy)
    run_id = resolve_run(store, "oracle")
    # The stored outcome says failure where the expert in fact succeeds in 14 steps.
    store.record_episode(
        run_id, EpisodeRecord(EXPERT_WIN, "perturbed", TASK, "in_domain", 0, 1, False, LIMIT, 0.0)
    )
    out = tmp_path / "rec"
    rc = main(
        [
            "inspect",
            "--results",
            str(copy),
            "--run",
            run_id,
            "--variant",
            EXPERT_WIN,
            "-o",
            str(out),
        ]
    )
    printed = capsys.readouterr().out
    assert rc == 1
    assert (
        f"MISMATCH {EXPERT_WIN} perturbed: stored failure in {LIMIT} steps | replayed "
        "success in 14 steps" in printed
    )
    path = recording_path(out, "oracle", EXPERT_WIN, "perturbed")
    rec = read_recording(path)  # written in full despite the mismatch
    success = _scalars(rec.temporal["success"]).ravel()
    assert len(success) == 15 and success[-1] == 1.0 and not success[:-1].any()  # states 0..14
    assert read_blueprint(path)["success"]["TimeAxis:view_range"] == {"start": 0, "end": 14}
    assert "replayed: success in 14 steps" in _text(rec, "info/episode")


def _positions(rec) -> np.ndarray:
    """Every 3D position of the recording: the TCP, the object and the goal at every state."""
    cols = [rec.temporal[f"world/{e}"]["Points3D:positions"] for e in ("ee", "object", "goal")]
    return np.stack([np.asarray(list(v)[0], np.float64) for col in cols for v in col])


def _check_legend_and_layout(rec, path: Path, queries: list[str], positions: np.ndarray) -> None:
    """One legend entry per executed dimension plus one for all predicted chunks; one time axis
    from step 0 on every plot; a 3D eye that sees the workspace and the whole episode."""
    names = rec.static["action/executed"]["SeriesLines:names"][0].tolist()
    assert names == ["dx", "dy", "dz", "gripper"]
    for q in queries:
        assert set(rec.static[q]["SeriesLines:names"][0]) == {PREDICTED}
    legend = set(names) | {n for q in queries for n in rec.static[q]["SeriesLines:names"][0]}
    assert len(legend) == 5

    views = read_blueprint(path)
    plots = {n: v for n, v in views.items() if v["class"] == "TimeSeries"}
    assert {v["origin"] for v in plots.values()} == {"action", "success", "gripper"}
    for view in plots.values():
        assert view["TimeAxis:view_range"] == {"start": 0, "end": LIMIT}
    assert views["success"]["PlotLegend:visible"] is False

    (eye,) = (v for v in views.values() if v["class"] == "3D")
    lo, hi = _workspace()
    workspace = rec.static["world/workspace"]
    np.testing.assert_allclose(workspace["Boxes3D:centers"][0][0], (lo + hi) / 2, atol=1e-6)
    np.testing.assert_allclose(workspace["Boxes3D:half_sizes"][0][0], (hi - lo) / 2, atol=1e-6)
    assert _in_view(eye, _corners(framed_box((lo, hi), list(positions))), half_angle_deg=24.0)
    assert eye["EyeControls3D:eye_up"] == [0.0, 0.0, 1.0]


def _workspace() -> tuple[np.ndarray, np.ndarray]:
    (x0, x1), (y0, y1) = DEFAULT_WORKSPACE
    return np.array([x0, y0, 0.0]), np.array([x1, y1, WORKSPACE_HEIGHT])


def _corners(box: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    lo, hi = box
    return np.array([[(lo, hi)[i >> k & 1][k] for k in range(3)] for i in range(8)])


def _in_view(eye: dict, points: np.ndarray, half_angle_deg: float) -> bool:
    """Whether every point lies within a cone of the given half angle about the eye's axis."""
    position = np.asarray(eye["EyeControls3D:position"])
    axis = np.asarray(eye["EyeControls3D:look_target"]) - position
    rays = points - position
    cos = rays @ axis / (np.linalg.norm(rays, axis=1) * np.linalg.norm(axis))
    return bool(np.all(cos >= np.cos(np.radians(half_angle_deg))))


def test_workspace_framing() -> None:
    class Env:  # what record_episode reads of the env: the task adapter's workspace
        adapter = type("Adapter", (), {"workspace": ((-0.3, 0.1), (-0.2, 0.2))})()

    lo, hi = workspace_box(Env())
    np.testing.assert_allclose(lo, [-0.3, -0.2, 0.0])
    np.testing.assert_allclose(hi, [0.1, 0.2, WORKSPACE_HEIGHT])
    np.testing.assert_allclose(workspace_box(object())[0], [*np.array(DEFAULT_WORKSPACE)[:, 0], 0])
    outside = [np.array([0.5, 0.0, 0.6])]  # a position outside the workspace widens the frame
    framed = framed_box((lo, hi), outside)
    np.testing.assert_allclose(framed[1], [0.5, 0.2, 0.6])
    assert framed_box((lo, hi), [])[0] is lo
    eye = workspace_eye(framed)
    fields = {
        "EyeControls3D:position": eye.position.as_arrow_array().to_pylist()[0],
        "EyeControls3D:look_target": eye.look_target.as_arrow_array().to_pylist()[0],
    }
    np.testing.assert_allclose(fields["EyeControls3D:look_target"], (framed[0] + framed[1]) / 2)
    assert _in_view(fields, _corners(framed), half_angle_deg=24.0)
    assert fields["EyeControls3D:position"][2] > framed[1][2]  # from above the table


class StatePolicy:
    """The expert, exposing a predictive state [M, C] after every query like an ARPS policy."""

    name, needs_images = "state-standin", True

    def __init__(self, tokens: int = 8, channels: int = 16, malformed: bool = False) -> None:
        self.expert, self.shape, self.malformed = ExpertPolicy(), (tokens, channels), malformed
        self.last_state: np.ndarray | None = None
        self.states: list[np.ndarray] = []

    def reset(self, task: str, instruction: str, seed: int) -> None:
        self.expert.reset(task, instruction, seed)
        self.rng, self.last_state, self.states = np.random.default_rng(seed), None, []

    def act(self, obs):
        state = self.rng.normal(size=self.shape) + len(self.states)
        self.last_state = state[:, :, None] if self.malformed else state
        self.states.append(state)
        return self.expert.act(obs)


def test_predictive_state_is_logged(small_suite, env, tmp_path) -> None:
    variant = load_suite(small_suite).variant(EXPERT_WIN)
    policy = StatePolicy()
    path = tmp_path / "z.rrd"
    outcome = record_episode(env, policy, variant, "perturbed", 4, path, {"run_name": "z"})
    assert outcome.success and outcome.steps == 14 and outcome.queries == 14  # expert: 1 action
    rec = read_recording(path)
    states = np.stack(policy.states)
    z, z_pca, z_pc = (rec.temporal[f"state/{n}"] for n in ("Z", "Z_pca", "Z_pc"))
    assert len(z) == len(z_pca) == len(z_pc) == len(states) == 14
    assert z["step"].tolist() == list(range(14))
    expected = state_images(states)
    for i in (0, 7, 13):
        image = decode_image(z["Image:buffer"][i], z["Image:format"][i])
        np.testing.assert_array_equal(image, expected[i])
        assert decode_image(z_pca["Image:buffer"][i], z_pca["Image:format"][i]).shape == (8, 1, 3)
    proj, _ = state_pca(states)
    np.testing.assert_allclose(_scalars(z_pc), proj.mean(axis=1), atol=1e-9)
    assert rec.blueprints == 1
    views = read_blueprint(path)
    assert views["Z: PCs of the mean token"]["TimeAxis:view_range"] == {"start": 0, "end": 14}
    assert {"Z (tokens x channels)", "Z: 3 PCs per token"} <= set(views)


def test_malformed_state_ends_the_episode_as_an_error(small_suite, env, tmp_path) -> None:
    variant = load_suite(small_suite).variant(EXPERT_WIN)
    out = record_episode(
        env, StatePolicy(malformed=True), variant, "perturbed", 4, tmp_path / "bad.rrd", {}
    )
    assert out.success is None and "last_state" in out.error and out.steps == 0
    assert (tmp_path / "bad.rrd").is_file()


def test_state_pca_orders_components_and_fixes_signs() -> None:
    rng = np.random.default_rng(0)
    states = rng.normal(size=(5, 8, 6)) * np.array([5.0, 3.0, 1.0, 0.1, 0.1, 0.1])
    proj, rgb = state_pca(states)
    var = proj.reshape(-1, 3).var(axis=0)
    assert var[0] > var[1] > var[2] and proj.shape == (5, 8, 3) and rgb.dtype == np.uint8
    np.testing.assert_allclose(state_pca(-states)[0], -proj, atol=1e-9)  # signs by loadings
    narrow, _ = state_pca(rng.normal(size=(2, 4, 2)))  # fewer channels than components
    assert narrow.shape == (2, 4, 3) and not narrow[..., 2].any()


def test_selection_and_setup_errors(results, small_suite, tmp_path, capsys) -> None:
    store = Store(results, create=False)
    oracle = resolve_run(store, "oracle")
    assert resolve_run(store, oracle[:6]) == oracle
    eps = store.episodes_df([oracle])
    failures = select_episodes(eps, InspectArgs(results, tmp_path, failures=True))
    assert failures["variant_id"].tolist() == [f"{TASK}/in_domain/L0/000"]
    assert len(select_episodes(eps, InspectArgs(results, tmp_path, limit=1))) == 1
    assert len(select_episodes(eps, InspectArgs(results, tmp_path, arm="clean"))) == 0
    for bad, match in [
        (InspectArgs(results, tmp_path, variants=["PushCube-v1/nope/L1/000"]), "not recorded"),
        (InspectArgs(results, tmp_path, failures=True, variants=[EXPERT_WIN]), "pass one"),
        (InspectArgs(results, tmp_path, limit=0), "--limit"),
    ]:
        with pytest.raises(UserError, match=match):
            select_episodes(eps, bad)
    with pytest.raises(UserError, match="no run with id or name 'missing'"):
        resolve_run(store, "missing")
    assert main(["inspect", "--results", str(results), "--run", "missing", "-o", "x"]) == 2
    assert "no run with id or name" in capsys.readouterr().err

    info = store.run_info(oracle)
    with pytest.raises(UserError, match="has changed since the run"):
        replay_setup({**info, "suite_hash": "0" * 16})
    with pytest.raises(UserError, match="is not found from"):
        replay_setup({**info, "suite_path": str(tmp_path / "gone.yaml")})
    with pytest.raises(UserError, match="config.replan"):
        replay_setup({**info, "config": {**info["config"], "replan": None}})
    with pytest.raises(UserError, match="the run evaluated checkpoint:abc"):
        replay_setup({**info, "config": {**info["config"], "policy": "checkpoint:abc"}})
    suite, policy, replan = replay_setup(info)
    assert replan == 8 and policy.name == "expert" and suite.raw_hash == info["suite_hash"]


def test_a_name_two_runs_share_gives_the_newest_and_lists_the_other(small_suite, tmp_path):
    """A rerun after a fix keeps the name: `inspect --run NAME` replays the newest run, the one
    `table` shows, and says which the other is and how to pick it."""
    two = Store(tmp_path / "two")
    old = two.ensure_run("same", {"axis": "a"}, "random", small_suite, "h", "c0ffee0")
    time.sleep(0.01)  # updated_at counts milliseconds
    new = two.ensure_run("same", {"axis": "b"}, "random", small_suite, "h", "c0ffee0")
    notes: list[str] = []
    assert resolve_run(two, "same", notes.append) == new
    (note,) = notes
    assert note.startswith("note: 2 runs are named 'same'; replaying the newest")
    replayed, others = note.split("the others")
    assert new in replayed and old not in replayed and old in others
    assert "--run RUN_ID" in note and "commit c0ffee0" in note
    assert resolve_run(two, old) == old  # the other by its id


def test_spawn_without_display_explains(monkeypatch, tmp_path) -> None:
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr("sys.platform", "linux")
    assert "no display" in viewer_unavailable()
    assert spawn_viewer([tmp_path / "a.rrd"]).startswith(
        "not opening a viewer: there is no display"
    )
