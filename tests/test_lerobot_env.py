"""The LeRobot route in LeRobot's own environment (`make lerobot-env`: .venv-lerobot): LeRobot's
`LeRobotDataset` reads our export frame for frame, `lerobot-train` trains ACT on it, and the
trained policy, served by `python -m bench.lerobot.serve`, is evaluated by `eval --policy ws://`.

Marked `lerobot` and `slow`: run with `pytest -m lerobot tests/test_lerobot_env.py`. Without the
environment every test here is skipped, saying how to build it."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from synthetic_episodes import write_dataset

from bench.data.episodes import episode_files, read_episode
from bench.lerobot import features as F
from bench.lerobot.export import export_lerobot

ROOT = Path(__file__).resolve().parents[1]
LEROBOT_PYTHON = Path(os.environ.get("LEROBOT_PYTHON", ROOT / ".venv-lerobot" / "bin" / "python"))
pytestmark = [
    pytest.mark.slow,
    pytest.mark.lerobot,
    pytest.mark.skipif(
        not LEROBOT_PYTHON.is_file(),
        reason=f"no LeRobot environment at {LEROBOT_PYTHON}: build it with `make lerobot-env`",
    ),
]
STEPS, SIZE = (
    20,
    64,
)  # 64 px: the cameras of suites/quick.yaml, which the served policy is built for
READ_BACK = """
import sys, numpy as np
from lerobot.datasets.lerobot_dataset import LeRobotDataset
root, out, fps = sys.argv[1], sys.argv[2], int(sys.argv[3])
plain = LeRobotDataset("local/export", root=root)
chunked = LeRobotDataset("local/export", root=root,
                         delta_timestamps={"action": [k / fps for k in range(32)]})
items = [plain[i] for i in range(len(plain))]
dump = {k: np.stack([it[k].numpy() for it in items])
        for k in ("observation.images.third_person", "observation.images.wrist",
                  "observation.state", "action", "episode_index", "frame_index")}
dump["task"] = np.array([it["task"] for it in items])
dump["chunk_action"] = chunked[5]["action"].numpy()
dump["chunk_pad"] = chunked[5]["action_is_pad"].numpy()
dump["counts"] = np.array([len(plain), plain.num_episodes, plain.fps])
np.savez(out, **dump)
"""


def _lerobot(*args: str, timeout: float = 900, **kw) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(ROOT), "HF_HUB_OFFLINE": "1", "WANDB_MODE": "disabled"}
    return subprocess.run(
        [str(LEROBOT_PYTHON), *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=env,
        cwd=ROOT,
        **kw,
    )


@pytest.fixture(scope="module")
def export(tmp_path_factory) -> tuple[Path, Path]:
    demos = write_dataset(tmp_path_factory.mktemp("demos"), 2, STEPS, SIZE, seed=5)
    out = tmp_path_factory.mktemp("lerobot") / "export"
    export_lerobot(demos, out)
    return demos, out


def test_lerobot_dataset_reads_our_frames_and_actions(export, tmp_path: Path) -> None:
    demos, out = export
    dump = tmp_path / "dump.npz"
    run = _lerobot("-c", READ_BACK, str(out), str(dump), str(F.DEFAULT_FPS))
    assert run.returncode == 0, run.stderr[-3000:]
    got = np.load(dump)
    eps = [read_episode(p) for p in episode_files(demos)]
    frames = sum(len(e["actions"]) for e in eps)
    assert got["counts"].tolist() == [frames, len(eps), F.DEFAULT_FPS]
    for camera in F.CAMERAS:  # LeRobot's float CHW in [0, 1], back to our uint8 HWC
        ours = np.concatenate([e[camera][: len(e["actions"])] for e in eps])
        theirs = np.round(got[F.image_key(camera)] * 255).astype(np.uint8).transpose(0, 2, 3, 1)
        np.testing.assert_array_equal(theirs, ours)
    np.testing.assert_array_equal(got["action"], np.concatenate([e["actions"] for e in eps]))
    states = np.concatenate([e["proprio"][: len(e["actions"])] for e in eps])
    np.testing.assert_array_equal(got["observation.state"], states)
    assert got["task"].tolist() == [e["attrs"]["instruction"] for e in eps for _ in e["actions"]]
    # an ACT-style chunk of 32 from frame 5 of episode 0: its actions, padded past the end
    first = eps[0]["actions"]
    valid = len(first) - 5
    np.testing.assert_array_equal(got["chunk_action"][:valid], first[5:])
    assert got["chunk_pad"].tolist() == [False] * valid + [True] * (32 - valid)


def test_act_trains_serves_and_is_evaluated_over_the_websocket(export, tmp_path: Path) -> None:
    _, data = export
    train = tmp_path / "act"
    run = _lerobot(
        "-m",
        "lerobot.scripts.lerobot_train",
        "--policy.type=act",
        "--policy.device=cpu",
        "--policy.pretrained_backbone_weights=null",
        "--policy.push_to_hub=false",
        "--policy.dim_model=32",
        "--policy.dim_feedforward=64",
        "--policy.n_heads=2",
        "--policy.n_encoder_layers=1",
        "--policy.n_vae_encoder_layers=1",
        "--policy.latent_dim=8",
        "--policy.chunk_size=8",
        "--policy.n_action_steps=8",
        "--dataset.repo_id=local/export",
        f"--dataset.root={data}",
        "--dataset.use_imagenet_stats=false",
        "--batch_size=4",
        "--steps=2",
        "--num_workers=0",
        "--save_freq=2",
        "--log_freq=1",
        "--wandb.enable=false",
        f"--output_dir={train}",
    )
    assert run.returncode == 0, (run.stdout + run.stderr)[-3000:]
    checkpoint = train / "checkpoints" / "last" / "pretrained_model"
    assert (checkpoint / "model.safetensors").is_file()
    server = subprocess.Popen(
        [
            str(LEROBOT_PYTHON),
            "-m",
            "bench.lerobot.serve",
            str(checkpoint),
            "--mode",
            "chunk",
            "--suite",
            "suites/quick.yaml",
            "--port",
            "0",
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env={**os.environ, "PYTHONPATH": str(ROOT), "HF_HUB_OFFLINE": "1"},
    )
    try:
        port = _ready_port(server)
        results, suite = tmp_path / "results", tmp_path / "one.yaml"
        raw = yaml.safe_load((ROOT / "suites/quick.yaml").read_text())
        raw["in_domain"]["episodes"] = 1  # one in-domain episode through the server
        suite.write_text(yaml.safe_dump(raw))
        ev = subprocess.run(
            [
                sys.executable,
                "-m",
                "bench.cli",
                "eval",
                str(suite),
                "--policy",
                f"ws://127.0.0.1:{port}",
                "--task",
                "PushCube-v1",
                "--category",
                "in_domain",
                "--results",
                str(results),
                "--no-progress",
            ],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=600,
            env={**os.environ, "PYTHONPATH": str(ROOT)},
        )
        assert ev.returncode == 0, (ev.stdout + ev.stderr)[-3000:]
        assert "0 episodes stored, 1 evaluated" in ev.stdout, ev.stdout
    finally:
        server.terminate()
        out, _ = server.communicate(timeout=30)
    assert server.returncode == 0, out[-3000:]
    assert "stopped (SIGTERM)" in out


def _ready_port(server: subprocess.Popen, timeout: float = 300) -> int:
    """The port of the server's `ready on ws://HOST:PORT` line."""
    deadline, seen = time.time() + timeout, []
    while time.time() < deadline:
        line = server.stdout.readline()
        if not line:
            break
        seen.append(line)
        found = re.search(r"ready on ws://[\d.]+:(\d+)", line)
        if found:
            return int(found.group(1))
    raise AssertionError("the server never said it was ready:\n" + "".join(seen)[-3000:])


def test_environment_is_the_documented_one() -> None:
    run = _lerobot(
        "-c",
        "import json, lerobot, torch, websockets, msgpack; print(json.dumps("
        "[lerobot.__version__, torch.__version__]))",
    )
    assert run.returncode == 0, run.stderr[-2000:]
    lerobot_version, torch_version = json.loads(run.stdout.strip().splitlines()[-1])
    pinned = re.search(r"^lerobot==(\S+)", (ROOT / "requirements/lerobot.txt").read_text(), re.M)
    assert pinned and lerobot_version == pinned.group(1)
    assert tuple(int(x) for x in torch_version.split(".")[:2]) < (2, 11)
