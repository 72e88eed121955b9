"""The tracking UI, checked for real (slow): a tiny training and a real evaluation of its
checkpoint write TensorBoard logs under the one default root, a TensorBoard server on 127.0.0.1
started on `runs/` serves them, and its own HTTP API returns the logged scalars and the HParams
sessions."""

from __future__ import annotations

import json
import shutil
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest
from synthetic import write_synthetic_dataset
from test_train import TINY

from bench.cli import main

ROOT = Path(__file__).resolve().parents[1]
QUICK = ROOT / "suites" / "quick.yaml"

pytestmark = pytest.mark.slow


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def get(url: str, body: dict | None = None) -> object:
    data = None if body is None else json.dumps(body).encode()
    request = urllib.request.Request(url, data=data, headers={"Content-Type": "application/json"})
    with urllib.request.urlopen(request, timeout=10) as reply:
        return json.loads(reply.read())


def serve(logdir: Path) -> tuple[subprocess.Popen, str]:
    """TensorBoard on 127.0.0.1; returns the process and its address once it answers."""
    port = free_port()
    exe = Path(sys.executable).with_name("tensorboard")
    command = [str(exe) if exe.exists() else shutil.which("tensorboard") or "tensorboard",
               "--logdir", str(logdir), "--host", "127.0.0.1", "--port", str(port),
               "--load_fast", "false", "--reload_interval", "1"]  # fmt: skip
    proc = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    url = f"http://127.0.0.1:{port}"
    deadline = time.time() + 90
    while time.time() < deadline:
        try:
            get(f"{url}/data/runs")
            return proc, url
        except OSError:
            if proc.poll() is not None:
                raise AssertionError(proc.stderr.read().decode()[-2000:]) from None  # type: ignore[union-attr]
            time.sleep(0.5)
    proc.kill()
    raise AssertionError("TensorBoard did not answer within 90 s")


def test_tensorboard_serves_a_training_and_its_evaluation(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """`train --out runs/tiny_s0`, then `eval --results results` of it, from a project folder,
    with the default TensorBoard root: `tensorboard --logdir runs/`, as the README says, serves
    both."""
    from bench.tracking import LOGDIR_ENV

    monkeypatch.delenv(LOGDIR_ENV, raising=False)
    monkeypatch.chdir(tmp_path)
    data = write_synthetic_dataset(tmp_path / "data", episodes=3, steps=40, size=64)
    checkpoint = tmp_path / "runs" / "tiny_s0"
    sets = [f"{k}={v}" for k, v in {**TINY, "steps": 30, "log_every": 3}.items()]
    train = ["train", "--data", str(data), "--out", "runs/tiny_s0", "--no-progress"]
    assert main([*train, *sum((["--set", s] for s in sets), [])]) == 0
    results = tmp_path / "results"
    evaluate = ["eval", str(QUICK), "--policy", "runs/tiny_s0", "--task", "PushCube-v1",
                "--category", "in_domain", "--category", "light", "--results", "results",
                "--no-progress"]  # fmt: skip
    assert main(evaluate) in (0, 3)
    train_run, eval_run = "tensorboard/runs/tiny_s0/train", "tensorboard/results/tiny_s0/eval"
    proc, url = serve(tmp_path / "runs")
    try:
        tags = _wait_for_tags(url, train_run, "loss/action")
        assert {"loss/action", "loss/video", "train/lr", "train/samples_per_s"} <= set(tags)
        points = get(f"{url}/data/plugin/scalars/scalars?run={train_run}&tag=loss/action")
        lines = [json.loads(x) for x in (checkpoint / "metrics.jsonl").read_text().splitlines()]
        assert [p[1] for p in points] == [row["step"] for row in lines] == list(range(3, 31, 3))
        for (_, _, value), row in zip(points, lines, strict=True):
            assert value == pytest.approx(row["action"], rel=1e-5, abs=1e-6)
        eval_tags = _wait_for_tags(url, eval_run, "success/in_domain")
        assert {"success/in_domain", "success/total", "success/light"} <= set(eval_tags)
        info = json.loads(next((results / "eval").glob("*/eval_info.json")).read_text())
        (point,) = get(f"{url}/data/plugin/scalars/scalars?run={eval_run}&tag=success/in_domain")
        assert point[1] == 30
        assert point[2] == pytest.approx(info["overall"]["in_domain"]["success_rate"])
        groups = get(f"{url}/data/plugin/hparams/session_groups",
                     {"experimentName": "", "allowedStatuses": ["STATUS_UNKNOWN",
                      "STATUS_SUCCESS", "STATUS_FAILURE", "STATUS_RUNNING"],
                      "colParams": [], "startIndex": 0, "sliceSize": 100})  # fmt: skip
        sessions = {s["name"]: s for g in groups["sessionGroups"] for s in g["sessions"]}
        assert {"tensorboard/runs/tiny_s0", "tensorboard/results/tiny_s0"} <= set(sessions)
    finally:
        proc.terminate()
        proc.wait(timeout=30)


def _wait_for_tags(url: str, run: str, tag: str) -> dict:
    """The scalar tags of `run` once `tag` is among them (the server loads logs every second)."""
    deadline = time.time() + 60
    while time.time() < deadline:
        tags = get(f"{url}/data/plugin/scalars/tags").get(run, {})  # type: ignore[union-attr]
        if tag in tags:
            return tags
        time.sleep(1)
    raise AssertionError(f"{run}: no {tag} served within 60 s")
