"""`--device cpu|cuda|auto` of the torch commands and of the grid: resolution, the clear refusal of
`cuda` without a GPU, tiny end-to-end runs on the CPU (`cpu` and `auto`), what the checkpoints
record, and the GPU request of the grid's jobs. No test needs a GPU."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from synthetic import write_synthetic_dataset
from synthetic_episodes import write_dataset
from test_orchestration_fakes import FakeBackend, write_grid
from test_train import TINY

from bench.cli import main
from bench.core.devices import resolve_device
from bench.core.errors import UserError
from bench.orchestrate.executors import ray_options, task_threads
from bench.orchestrate.grid import load_grid
from bench.orchestrate.jobs import Layout, PlanSettings, build_graph
from bench.orchestrate.scheduler import RunArgs, check_devices
from bench.training.trainer import resolve_config

QUICK_SUITE = Path(__file__).resolve().parents[1] / "suites" / "quick.yaml"
SETS = [f"--set={key}={value}" for key, value in {**TINY, "steps": 2}.items()]


@pytest.fixture
def no_cuda(monkeypatch: pytest.MonkeyPatch) -> None:
    """This machine as one without a GPU, whatever it has."""
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)


def test_devices_resolve_cpu_by_default_and_auto_to_what_is_there(monkeypatch, no_cuda) -> None:
    assert resolve_device(None) == resolve_device("cpu") == resolve_device("auto") == "cpu"
    with pytest.raises(UserError, match=r"^--device cuda: .*--device cpu, or --device auto"):
        resolve_device("cuda")
    with pytest.raises(UserError, match="expected one of cpu, cuda, auto"):
        resolve_device("tpu")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    assert resolve_device("auto") == "cuda"


CUDA_COMMANDS = {
    "train": ["train", "--data", "nowhere", "--out", "nowhere"],
    "train-throughput": ["train-throughput", "--data", "nowhere"],
    "teacher-train": ["teacher-train", "dino-mini", "--data", "nowhere"],
    "cache": ["cache", "--teacher", "pixels", "--data", "nowhere"],
    "eval": ["eval", str(QUICK_SUITE), "--policy", "random"],
    "latency": ["latency", "--profile", "quick"],
    "run": ["run", "suites/ablations/arps.yaml", "--dry-run"],
}


@pytest.mark.parametrize("command", sorted(CUDA_COMMANDS))
def test_cuda_without_a_gpu_exits_2_naming_the_option(command, no_cuda, capsys) -> None:
    assert main([*CUDA_COMMANDS[command], "--device", "cuda"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: --device cuda: ") and "CUDA" in err and "Traceback" not in err


def test_train_on_cpu_and_auto_records_the_device_outside_the_hash(tmp_path: Path, no_cuda):
    data = write_synthetic_dataset(tmp_path / "data")
    records = {}
    for device in ("cpu", "auto"):
        out = tmp_path / device
        args = ["train", "--data", str(data), "--out", str(out), *SETS, "--no-progress"]
        assert main([*args, "--device", device]) == 0
        config = json.loads((out / "config.json").read_text())
        done = json.loads((out / "DONE").read_text())
        assert config["device"] == done["device"] == config["config"]["device"] == "cpu"
        records[device] = config, (out / "model.safetensors").read_bytes()
    (cpu_config, cpu_weights), (auto_config, auto_weights) = records["cpu"], records["auto"]
    assert cpu_config["hash"] == auto_config["hash"] and cpu_weights == auto_weights
    cfg = resolve_config("quick", {**TINY, "steps": 2})
    assert cpu_config["hash"] == cfg.hash() == replace(cfg, device="cuda").hash()


def test_checkpoint_policy_runs_on_the_device_and_returns_numpy(tmp_path: Path, no_cuda):
    from bench.evaluation.evaluate import _WORKER, _init_worker, release_scenes
    from bench.policies.protocol import Observation
    from bench.policies.specs import load_policy

    data = write_synthetic_dataset(tmp_path / "data")
    ckpt = tmp_path / "ck"
    assert main(["train", "--data", str(data), "--out", str(ckpt), *SETS, "--no-progress"]) == 0
    policy = load_policy(str(ckpt), device="auto")
    assert policy.device == "cpu" and next(policy.model.parameters()).device.type == "cpu"
    frame = np.zeros((32, 32, 3), np.uint8)
    obs = Observation({"third_person": frame, "wrist": frame}, np.zeros(18, np.float32), "push")
    chunk = policy.act(obs)
    assert isinstance(chunk, np.ndarray) and chunk.dtype == np.float32 and chunk.shape == (32, 4)
    with pytest.raises(UserError, match="--device cuda"):
        load_policy(str(ckpt), device="cuda")
    try:  # what every evaluation worker runs first (scenes are built lazily: none here)
        _init_worker(str(QUICK_SUITE), str(ckpt), device="cpu")
        assert _WORKER["policy"].device == "cpu"
    finally:
        release_scenes()


def test_teacher_train_and_cache_take_the_device(tmp_path: Path, monkeypatch, no_cuda) -> None:
    import bench.teachers.training as teacher_train

    data = write_dataset(tmp_path / "data", episodes_per_task=2, steps=36)
    tiny = teacher_train.with_overrides(
        "quick", steps=2, batch_size=4, dim=32, depth=1, time_limit_s=None
    )
    monkeypatch.setitem(teacher_train.PROFILES, "quick", tiny)
    out = tmp_path / "dino"
    args = ["teacher-train", "dino-mini", "--data", str(data), "--out", str(out)]
    assert main([*args, "--device", "auto"]) == 0
    assert json.loads((out / "config.json").read_text())["training"]["device"] == "cpu"
    assert main(["cache", "--teacher", "pixels", "--data", str(data), "--device", "auto"]) == 0
    manifest = json.loads((data / "teacher_cache" / "pixels" / "manifest.json").read_text())
    assert manifest["complete"] and manifest["device"] == "cpu"


def test_latency_defaults_to_the_cpu_and_takes_auto(capsys, no_cuda) -> None:
    from test_latency import TINY as LATENCY_TINY

    sets = [f"--set={k}={v}" for k, v in LATENCY_TINY.items()]
    common = ["latency", *sets, "--iters", "1", "--warmup", "0", "--image-size", "32", "--json"]
    for extra in ([], ["--device", "auto"]):
        assert main([*common, *extra]) == 0
        assert json.loads(capsys.readouterr().out)["device"] == "cpu"


def _settings(tmp_path: Path, **kw) -> PlanSettings:
    grid = load_grid(write_grid(tmp_path))
    layout = Layout(tmp_path / "w", tmp_path / "r")
    return PlanSettings(grid, "quick", Path(grid.suite), layout, only=("teacher_none",), **kw)


def test_the_grid_passes_the_device_and_gpu_request_without_changing_keys(tmp_path: Path):
    plain = build_graph(_settings(tmp_path), FakeBackend())
    gpu = build_graph(_settings(tmp_path, device="cuda", gpus_per_train=0.5), FakeBackend())
    assert list(plain.jobs) == list(gpu.jobs)  # the device is no input: every key is the same
    kinds = {job.kind: job for job in gpu.jobs.values()}
    assert kinds["train"].params["device"] == "cuda" and kinds["train"].gpus == 0.5
    assert kinds["eval"].gpus == kinds["collect"].gpus == 0
    assert {j.kind: j.params.get("device") for j in plain.jobs.values()}["train"] == "cpu"
    options = ray_options(kinds["train"], total_cpus=2, total_gpus=1.0)
    assert options["num_gpus"] == 0.5 and options["num_cpus"] == kinds["train"].cpus
    assert ray_options(replace(kinds["train"], gpus=2.0), 2, 1.0)["num_gpus"] == 1.0  # capped
    assert ray_options(kinds["eval"], 2, 1.0)["num_gpus"] == 0
    assert task_threads(kinds["train"], 3) == 3 and task_threads(kinds["collect"], 3) == 1


@pytest.mark.parametrize(
    ("executor", "device", "gpus", "message"),
    [
        ("local", "cpu", 1.0, "--gpus-per-train 1: a Ray resource request"),
        ("ray", "cpu", 1.5, "--gpus-per-train 1.5: expected a fraction"),
        ("ray", "cpu", -1.0, "--gpus-per-train -1: expected"),
    ],
)
def test_device_and_gpu_options_that_could_only_fail_later_are_refused(
    executor: str, device: str, gpus: float, message: str
) -> None:
    args = RunArgs(grid=Path("g.yaml"), executor=executor, device=device, gpus_per_train=gpus)
    with pytest.raises(UserError, match=message):
        check_devices(args)
    check_devices(replace(args, device="auto", gpus_per_train=0.5, executor="ray"))
