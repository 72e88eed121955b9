"""Experiment tracking: TensorBoard event files of trainings and evaluations, read back with
TensorBoard's own reader; W&B runs in offline mode, read back from the offline run file."""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file
from synthetic import NORMALIZATION, SyntheticWindows
from synthetic_store import fill_seeds, rate_string
from test_train import Killed, tiny_cfg

from bench.cli import main
from bench.core.errors import UserError
from bench.store import Store
from bench.tracking import TrackingOptions, WandbSettings, require_wandb
from bench.tracking.evaluation import log_evaluation
from bench.training.trainer import fit

REPO = Path(__file__).resolve().parents[1]


def scalars(run_dir: Path) -> dict[str, list[tuple[int, float]]]:
    """Every scalar tag of a TensorBoard run directory: tag -> [(step, value), ...]."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(run_dir))
    acc.Reload()
    return {t: [(e.step, e.value) for e in acc.Scalars(t)] for t in acc.Tags()["scalars"]}


def session_hparams(session: Path) -> dict:
    """The hyperparameters of a TensorBoard session directory (its session_start_info)."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
    from tensorboard.plugins.hparams import plugin_data_pb2

    acc = EventAccumulator(str(session))
    acc.Reload()
    content = acc.PluginTagToContent("hparams")["_hparams_/session_start_info"]
    data = plugin_data_pb2.HParamsPluginData.FromString(content)
    values = data.session_start_info.hparams
    return {k: getattr(v, v.WhichOneof("kind")) for k, v in values.items()}


def options(tmp_path: Path, **kw) -> TrackingOptions:
    kw = {"hparams": {"row": "default", "seed": 0}, **kw}
    session = str(tmp_path / "tb" / "default" / "s0")
    return TrackingOptions(session, "train", "default s0 train", **kw)


def test_a_30_step_training_logs_the_action_loss_at_every_logged_step(tmp_path: Path) -> None:
    cfg = tiny_cfg(steps=30, log_every=3, ckpt_every=10)
    out = fit(cfg, SyntheticWindows(n=12, size=32), tmp_path / "ck", NORMALIZATION,
              progress=False, tracking=options(tmp_path))  # fmt: skip
    lines = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    assert [row["step"] for row in lines] == list(range(3, 31, 3))
    logged = scalars(tmp_path / "tb" / "default" / "s0" / "train")
    for tag, key in (("loss/action", "action"), ("loss/total", "loss"), ("train/lr", "lr")):
        assert [step for step, _ in logged[tag]] == [row["step"] for row in lines], tag
        for (_, value), row in zip(logged[tag], lines, strict=True):
            assert value == pytest.approx(row[key], rel=1e-5, abs=1e-6), tag
    assert "loss/video" in logged and "train/samples_per_s" in logged
    assert session_hparams(tmp_path / "tb" / "default" / "s0") == {"row": "default", "seed": 0}


def test_tracking_leaves_the_training_bit_identical(tmp_path: Path) -> None:
    windows = SyntheticWindows(n=12, size=32)
    cfg = tiny_cfg(steps=4)
    plain = fit(cfg, windows, tmp_path / "plain", NORMALIZATION, progress=False)
    tracked = fit(cfg, windows, tmp_path / "tracked", NORMALIZATION, progress=False,
                  tracking=options(tmp_path))  # fmt: skip
    for name in ("model.safetensors", "train_state.safetensors"):
        a, b = load_file(str(plain / name)), load_file(str(tracked / name))
        assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a), name

    def losses(run: Path) -> list[dict]:
        rows = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
        return [{k: v for k, v in r.items() if k != "samples_per_s"} for r in rows]

    assert losses(plain) == losses(tracked)
    assert json.loads((plain / "config.json").read_text())["hash"] == cfg.hash()
    assert json.loads((tracked / "config.json").read_text())["hash"] == cfg.hash()


def test_a_resumed_training_shows_each_step_once(tmp_path: Path) -> None:
    windows = SyntheticWindows(n=12, size=32)

    def kill_after_step_3(step: int) -> None:
        if step == 3:
            raise Killed  # after the step-2 checkpoint: steps 3 is logged, then recomputed

    with pytest.raises(Killed):
        fit(tiny_cfg(), windows, tmp_path / "ck", NORMALIZATION, progress=False,
            on_step=kill_after_step_3, tracking=options(tmp_path))  # fmt: skip
    fit(tiny_cfg(), windows, tmp_path / "ck", NORMALIZATION, progress=False,
        tracking=options(tmp_path))  # fmt: skip
    steps = [s for s, _ in scalars(tmp_path / "tb" / "default" / "s0" / "train")["loss/action"]]
    assert steps == [1, 2, 3, 4, 5, 6]


def stored_run(results: Path) -> str:
    store = Store(results)
    cells = {
        ("A", "in_domain", 0, "perturbed"): rate_string(8, 10),
        ("A", "light", 2, "perturbed"): rate_string(3, 10),
        ("A", "light", 4, "perturbed"): rate_string(1, 10),
        ("A", "light", 2, "clean"): rate_string(9, 10),
        ("A", "light", 4, "clean"): rate_string(9, 10),
    }
    ids = fill_seeds(store, {"default": ("default", {0: cells})})
    store.close()
    return ids["default", 0]


def test_an_evaluation_logs_success_per_category_and_level_and_its_switches(
    tmp_path: Path,
) -> None:
    results = tmp_path / "results"
    run_id = stored_run(results)
    hparams = {"row": "default", "seed": 0, "teacher": "jepa-mini"}
    session = str(tmp_path / "tb" / "default" / "s0")
    opts = TrackingOptions(session, "eval", "default s0 eval", hparams, step=30)
    metrics = log_evaluation(opts, results, run_id)
    logged = scalars(tmp_path / "tb" / "default" / "s0" / "eval")
    expected = {"success/in_domain": 0.8, "success/total": 0.2, "success/clean": 0.9,
                "success/light": 0.2, "success/light/L2": 0.3, "success/light/L4": 0.1,
                "clean/light": 0.9}  # fmt: skip
    for tag, value in expected.items():
        assert metrics[tag] == pytest.approx(value)
        assert logged[tag] == [(30, pytest.approx(value))], tag
    assert session_hparams(tmp_path / "tb" / "default" / "s0") == {
        "row": "default", "seed": 0, "teacher": "jepa-mini",
    }  # fmt: skip


needs_wandb = pytest.mark.skipif(
    importlib.util.find_spec("wandb") is None, reason="needs the optional wandb extra"
)


@pytest.fixture
def wandb_offline(monkeypatch: pytest.MonkeyPatch):
    """W&B in offline mode, quiet; yields the reader of an offline run (tests/wandb_offline.py)."""
    from wandb_offline import offline_run

    monkeypatch.setenv("WANDB_MODE", "offline")
    monkeypatch.setenv("WANDB_SILENT", "true")
    return offline_run


@needs_wandb
def test_track_logs_the_same_to_wandb_offline(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, wandb_offline
) -> None:
    offline_run = wandb_offline
    monkeypatch.setenv("WANDB_DIR", str(tmp_path / "wandb-dir"))
    cfg = tiny_cfg(steps=6, log_every=2)
    session = tmp_path / "tb" / "default" / "s0"
    opts = TrackingOptions(str(session), "train", "default s0 train", {"row": "default"},
                           WandbSettings(project="p", group="arps-quick"))  # fmt: skip
    out = fit(cfg, SyntheticWindows(n=12, size=32), tmp_path / "ck", NORMALIZATION,
              progress=False, tracking=opts)  # fmt: skip
    run = offline_run(session)
    assert (run["name"], run["group"], run["job_type"]) == (
        "default s0 train", "arps-quick", "train",
    )  # fmt: skip
    assert run["config"]["steps"] == 6 and run["config"]["row"] == "default"
    assert run["config"]["model"]["width"] == 16  # the resolved config, nested
    lines = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    assert sorted(run["history"]) == [row["step"] for row in lines] == [2, 4, 6]
    for row in lines:
        assert run["history"][row["step"]]["loss/action"] == pytest.approx(row["action"], 1e-5)


def test_track_without_wandb_is_refused_with_the_install_command(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name == "wandb" else real(name, *a))  # fmt: skip
    with pytest.raises(UserError, match=r"pip install 'arps-bench\[wandb\]'"):
        require_wandb()
    args = ["train", "--data", "nowhere", "--out", "x", "--track"]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "--track" in err and "pip install 'arps-bench[wandb]'" in err


def without_login(tmp_path: Path, **env: str) -> dict[str, str]:
    """An environment with no W&B credentials anywhere W&B looks: no WANDB_* variables, a HOME
    without ~/.netrc or W&B settings, plus `env`."""
    home = tmp_path / "home"
    home.mkdir(exist_ok=True)
    clean = {k: v for k, v in os.environ.items() if not k.startswith("WANDB_") and k != "NETRC"}
    return clean | {"HOME": str(home), "WANDB_CONFIG_DIR": str(home / "wandb")} | env


def cli(argv: list[str], cwd: Path, env: dict[str, str]) -> subprocess.CompletedProcess:
    """The CLI in a fresh process: W&B reads its settings once per process."""
    return subprocess.run([sys.executable, "-m", "bench.cli", *argv], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=300)  # fmt: skip


@needs_wandb
@pytest.mark.parametrize("command", ["train", "eval"])
def test_track_without_a_login_is_one_line_before_anything_is_written(
    tmp_path: Path, command: str
) -> None:
    """No network is asked: the check reads W&B's credentials the way `wandb.init` would."""
    from synthetic import write_synthetic_dataset

    work = tmp_path / "work"
    work.mkdir()
    if command == "train":
        data = write_synthetic_dataset(tmp_path / "data")
        argv = ["train", "--data", str(data), "--out", "ck", "--set", "steps=2"]
    else:
        argv = ["eval", str(REPO / "suites" / "quick.yaml"), "--policy", "random",
                "--results", "results"]  # fmt: skip
    done = cli([*argv, "--track", "--no-progress"], work, without_login(tmp_path))
    assert done.returncode == 2, done.stderr
    assert done.stderr.count("\n") == 1 and done.stderr.startswith("error: --track: no W&B login")
    assert "wandb login" in done.stderr and "WANDB_MODE=offline" in done.stderr
    assert list(work.iterdir()) == []  # no checkpoint folder, no store, no wandb/ folder


@needs_wandb
@pytest.mark.parametrize(
    ("env", "netrc", "refused"),
    [
        ({}, False, "no W&B login"),
        ({"WANDB_MODE": "offline"}, False, None),
        ({"WANDB_MODE": "disabled"}, False, None),
        ({"WANDB_API_KEY": "k" * 40}, False, None),
        ({}, True, None),  # what `wandb login` leaves: a ~/.netrc entry for the W&B host
        ({"WANDB_API_KEY": "short"}, False, "not usable: WANDB_API_KEY invalid"),
    ],
    ids=["nothing", "offline", "disabled", "api-key", "netrc", "malformed-key"],
)
def test_the_login_check_reads_what_wandb_reads(
    tmp_path: Path, env: dict, netrc: bool, refused: str | None
) -> None:
    environ = without_login(tmp_path, **env)
    if netrc:
        environ["WANDB_BASE_URL"] = "https://api.wandb.ai"
        path = Path(environ["HOME"]) / ".netrc"
        path.write_text(f"machine api.wandb.ai\n  login user\n  password {'n' * 40}\n")
        path.chmod(0o600)
    probe = "from bench.tracking.wandb import login_problem; print(login_problem())"
    done = subprocess.run([sys.executable, "-c", probe], cwd=tmp_path, env=environ,
                          capture_output=True, text=True, timeout=120)  # fmt: skip
    assert done.returncode == 0, done.stderr
    answer = done.stdout.strip().splitlines()[-1]
    if refused is None:
        assert answer == "None"
    else:
        assert refused in answer and "wandb login" in answer


def test_grid_jobs_log_under_readable_names_and_tracking_changes_no_key(tmp_path: Path) -> None:
    from test_orchestration_fakes import FakeBackend, write_grid

    from bench.orchestrate.grid import load_grid
    from bench.orchestrate.jobs import Layout, PlanSettings, build_graph

    grid = load_grid(write_grid(tmp_path))
    layout = Layout(tmp_path / "runs", tmp_path / "results")
    backend = FakeBackend(log=str(tmp_path / "exec.log"))
    plain = build_graph(PlanSettings(grid, "quick", Path(grid.suite), layout), backend)
    tracked = build_graph(PlanSettings(grid, "quick", Path(grid.suite), layout,
                                       wandb=WandbSettings(entity="lab")), backend)  # fmt: skip
    assert list(plain.jobs) == list(tracked.jobs)  # the same keys
    jobs = {job.slot: job for job in tracked.jobs.values()}
    experiment = f"{tmp_path.name}-quick"  # the folder of a file named grid.yaml
    root = layout.work / "tensorboard" / experiment
    train = TrackingOptions.from_dict(jobs["train/states_16/s0"].params["tracking"])
    ev = TrackingOptions.from_dict(jobs["eval/states_16/s0"].params["tracking"])
    oracle = TrackingOptions.from_dict(jobs["eval/oracle"].params["tracking"])
    assert train.session == ev.session == str(root / "states_16" / "s0")
    assert (train.kind, train.name, ev.name) == ("train", "states_16 s0 train", "states_16 s0 eval")
    assert train.hparams == ev.hparams
    assert train.hparams["num_state_tokens"] == 16 and train.hparams["seed"] == 0
    assert train.hparams["row"] == "states_16" and train.hparams["axis"] == "state_capacity"
    assert train.wandb == WandbSettings(entity="lab", group=experiment)
    assert (oracle.session, oracle.name) == (str(root / "oracle"), "oracle eval")
    assert oracle.hparams == {"row": "oracle", "axis": "reference", "policy": "expert"}
    assert (
        TrackingOptions.from_dict(
            {j.slot: j for j in plain.jobs.values()}["train/states_16/s0"].params["tracking"]
        ).wandb
        is None
    )


@needs_wandb
def test_an_evaluation_logs_its_success_rates_to_wandb_offline(
    tmp_path: Path, wandb_offline
) -> None:
    offline_run = wandb_offline
    results = tmp_path / "results"
    run_id = stored_run(results)
    session = tmp_path / "tb" / "default" / "s0"
    opts = TrackingOptions(str(session), "eval", "default s0 eval", {"row": "default", "seed": 0},
                           WandbSettings(project="p", group="arps-quick"), step=30)  # fmt: skip
    log_evaluation(opts, results, run_id)
    run = offline_run(session)
    assert (run["name"], run["group"], run["job_type"]) == ("default s0 eval", "arps-quick", "eval")
    assert run["config"]["run_id"] == run_id and run["config"]["axis"] == "default"
    assert run["summary"]["success/in_domain"] == pytest.approx(0.8)
    assert run["summary"]["success/light/L4"] == pytest.approx(0.1)
    assert run["history"][30]["success/total"] == pytest.approx(0.2)


def test_train_logs_under_the_one_root_runs_shares(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """`train --out runs/ck` as typed, from a project folder: the session is
    runs/tensorboard/runs/ck (the root `run` logs under too), not inside the checkpoint."""
    from synthetic import write_synthetic_dataset
    from test_train import TINY

    from bench.tracking import LOGDIR_ENV

    monkeypatch.delenv(LOGDIR_ENV, raising=False)
    monkeypatch.chdir(tmp_path)
    write_synthetic_dataset(tmp_path / "data")
    sets = sum((["--set", f"{k}={v}"] for k, v in {**TINY, "steps": 3}.items()), [])
    assert main(["train", "--data", "data", "--out", "runs/ck", "--no-progress", *sets]) == 0
    session = tmp_path / "runs" / "tensorboard" / "runs" / "ck"
    hparams = session_hparams(session)
    assert hparams["profile"] == "quick" and hparams["seed"] == 0
    assert hparams["num_state_tokens"] == 8 and hparams["steps"] == 3  # typed, as resolved
    logged = scalars(session / "train")
    assert [step for step, _ in logged["loss/action"]] == [1, 2, 3]
    assert not (tmp_path / "runs" / "ck" / "tensorboard").exists()


def test_sessions_are_named_by_the_folders_path(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """--logdir, else $ARPS_BENCH_LOGDIR, else runs/tensorboard; under it the folder's path from
    the current directory (from the root for a folder elsewhere), then the run's name."""
    from argparse import Namespace

    from bench.tracking import DEFAULT_LOGDIR, LOGDIR_ENV, session_path

    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv(LOGDIR_ENV, raising=False)
    plain = Namespace(logdir=None)
    assert DEFAULT_LOGDIR == Path("runs/tensorboard")
    assert session_path(plain, "results/tour", "expert") == DEFAULT_LOGDIR / "results/tour/expert"
    assert session_path(plain, tmp_path / "runs" / "ck") == DEFAULT_LOGDIR / "runs/ck"
    elsewhere = tmp_path.parent / "ckpt" / "s0"
    assert session_path(plain, elsewhere) == DEFAULT_LOGDIR / elsewhere.relative_to("/")
    assert session_path(plain, ".") == DEFAULT_LOGDIR / tmp_path.name
    monkeypatch.setenv(LOGDIR_ENV, "/shared/tb")
    assert session_path(plain, "results") == Path("/shared/tb/results")
    assert session_path(Namespace(logdir=Path("tb")), "results", "r") == Path("tb/results/r")
