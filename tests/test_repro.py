"""Where a reproduction diverges: path-free artefact hashes, `compare-artifacts` naming the first
one that differs, and `repro-check` printing match or mismatch with the host class."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from bench.cli import main
from bench.core.host import host_class
from bench.repro.artifacts import dataset_digests, episode_digest
from bench.repro.check import EXIT_MISMATCH, EXIT_UNRECORDED

REPO = Path(__file__).resolve().parents[1]


class _Rec:
    """What bench.data.collect.write_episode reads of a recorder."""

    def __init__(self, seed: int) -> None:
        rng = np.random.default_rng(seed)
        self.frames = {"base_camera": [rng.integers(0, 255, (8, 8, 3), np.uint8)
                                       for _ in range(3)]}  # fmt: skip
        self.proprio = [rng.random(18).astype(np.float32) for _ in range(3)]
        self.ee_pos = [rng.random(3).astype(np.float32) for _ in range(3)]
        self.actions = [rng.random(4).astype(np.float32) for _ in range(3)]
        self.poses = {"obj_pose": [rng.random(7).astype(np.float32) for _ in range(3)],
                      "goal_pose": []}  # fmt: skip


def demos(folder: Path, seeds: range, changed: int | None = None) -> Path:
    from bench.data.collect import write_episode

    for seed in seeds:
        rec = _Rec(seed + 1000 * (seed == changed))
        write_episode(folder / "PushCube-v1" / f"ep_{seed}.h5", rec, task="PushCube-v1", seed=seed)
    return folder


def test_an_episode_s_hash_names_its_content_not_its_file(tmp_path: Path) -> None:
    first = demos(tmp_path / "a", range(2))
    time.sleep(0.01)
    second = demos(tmp_path / "elsewhere" / "b", range(2))  # another folder, another time
    path = first / "PushCube-v1" / "ep_0.h5"
    assert episode_digest(path) == episode_digest(second / "PushCube-v1" / "ep_0.h5")
    assert dataset_digests(first) == dataset_digests(second)
    assert episode_digest(path) != episode_digest(first / "PushCube-v1" / "ep_1.h5")


def _work(folder: Path, changed: int | None) -> Path:
    """A grid work folder as the orchestrator leaves it: demonstrations and the collect job's
    ledger record (written before records carried hashes: compare-artifacts computes them)."""
    data = demos(folder / "data" / "quick_3ep-k", range(3), changed)
    (data / "meta.json").write_text("{}")
    (folder / "jobs").mkdir(parents=True)
    record = {"key": "k", "kind": "collect", "slot": "collect", "label": "collect",
              "inputs": {}, "output": str(data), "result": {"path": str(data)}}  # fmt: skip
    (folder / "jobs" / "k.json").write_text(json.dumps(record))
    return folder


def test_compare_artifacts_names_the_first_artefact_that_differs(tmp_path: Path, capsys) -> None:
    same = main(["compare-artifacts", str(_work(tmp_path / "a", None)),
                 str(_work(tmp_path / "b", None))])  # fmt: skip
    out = capsys.readouterr().out
    assert same == 0 and "same      collect: demonstrations" in out, out
    assert main(["compare-artifacts", str(tmp_path / "a"), str(_work(tmp_path / "c", 2))]) == 1
    out = capsys.readouterr().out
    assert ("first difference: collect: demonstrations; 1 of 3 episodes differ, the first "
            "PushCube-v1/ep_2") in out, out


def test_compare_artifacts_sets_a_published_store_s_episodes_beside_a_copy(
    tmp_path: Path, capsys
) -> None:
    folder = REPO / "results" / "embedded-default"
    copy = tmp_path / "copy"
    copy.mkdir()
    shutil.copyfile(folder / "store.sqlite", copy / "store.sqlite")
    assert main(["compare-artifacts", str(copy), str(folder), "--only", "default",
                 "--seeds", "0"]) == 0  # fmt: skip
    out = capsys.readouterr().out
    assert "same      eval default s0: 190 of 190 episodes the same success, 190 the same" in out


def _check(*args: str, env: dict | None = None) -> subprocess.CompletedProcess[str]:
    cmd = [sys.executable, "-m", "bench.cli", "repro-check", "--steps", "2", *args]
    return subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=600,
                          env={**os.environ, "PYTHONPATH": str(REPO), **(env or {})})  # fmt: skip


def test_repro_check_prints_match_or_mismatch_with_the_host_class(tmp_path: Path) -> None:
    """The issue's bar, on a 2-step reference job and a record file of its own."""
    record = tmp_path / "record.json"
    first = _check("--record-file", str(record), "--record")
    assert first.returncode == EXIT_UNRECORDED, first.stdout + first.stderr
    here = host_class(1)["id"]
    assert f"[{here}]" in first.stdout and "repro-check: no recorded hash" in first.stdout
    again = _check("--record-file", str(record))
    assert again.returncode == 0, again.stdout + again.stderr
    assert f"repro-check: match (mode native, host class {here})" in again.stdout
    data = json.loads(record.read_text())
    data["hashes"][0]["weights"] = "0" * 16
    record.write_text(json.dumps(data))
    broken = _check("--record-file", str(record))
    assert broken.returncode == EXIT_MISMATCH
    assert f"repro-check: MISMATCH (mode native, host class {here})" in broken.stdout


@pytest.mark.slow
def test_repro_check_in_the_avx2_mode_runs_with_the_mode_s_variables(tmp_path: Path) -> None:
    moded = _check("--mode", "avx2", "--record-file", str(tmp_path / "r.json"))
    assert moded.returncode == EXIT_UNRECORDED, moded.stdout + moded.stderr
    assert "numeric mode avx2" in moded.stdout and " AVX2 " in moded.stdout


def test_a_hash_of_other_training_code_is_compared_and_said_to_be() -> None:
    """The verdict's logic on recorded entries (no training: a result as train_reference gives)."""
    from bench.repro.check import judge

    here, there = host_class(1), {**host_class(1), "vendor": "GenuineIntel", "id": "0" * 12}
    result = {"steps": 40, "threads": 1, "weights": "w1", "initial": "i", "loss": 1.0,
              "seconds": 1.0, "cpu_seconds": 1.0, "host": here}  # fmt: skip
    entry = {"mode": "native", "steps": 40, "weights": "w1", "host": here, "code": "old",
             "recorded": "2026-12-25", "commit": "abc"}  # fmt: skip
    verdict = judge(result, [entry, {**entry, "host": there, "weights": "w2"}], "new")
    assert verdict.exit_code == 0 and verdict.same_class
    text = "\n".join(verdict.lines())
    assert "match: the hash recorded on this host class (2026-12-25, commit abc; other " in text
    assert "mismatch: w2 recorded on host class GenuineIntel" in text  # the mode did not travel
    assert judge({**result, "weights": "w3"}, [entry], "old").exit_code == EXIT_MISMATCH
    assert judge(result, [{**entry, "mode": "avx2"}], "old").exit_code == EXIT_UNRECORDED
