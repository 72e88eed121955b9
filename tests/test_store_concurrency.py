"""Several processes write the store at once; one is killed with SIGKILL mid-way. The database
must stay sound, hold no duplicate row, and keep every episode a writer saw acknowledged."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from bench.store import Store

REPO = Path(__file__).resolve().parents[1]

# A worker records `count` episodes (in batches of `batch`) and prints "ack <variant_id> <arm>" for
# each once record_episodes has returned; `shared` workers write the same keys as each other.
# Each ack is ONE write(2) of the whole line: print() under PYTHONUNBUFFERED=1 (set on these
# machines, inherited by children) writes each argument and separator separately, and a SIGKILL
# between those writes left a truncated line that the parent took for an acknowledgement.
WORKER = r"""
import os
import sys
from bench.store import EpisodeRecord, Store
results, run_id, prefix = sys.argv[1:4]
count, batch = int(sys.argv[4]), int(sys.argv[5])
store = Store(results)
for start in range(0, count, batch):
    records = [
        EpisodeRecord(f"{prefix}/camera/L1/{i:05d}", arm, "T", "camera", 1, i, i % 3 == 0, 7, 0.1)
        for i in range(start, min(count, start + batch)) for arm in ("perturbed", "clean")
    ]
    store.record_episodes(run_id, records)
    for r in records:
        os.write(1, f"ack {r.variant_id} {r.arm}\n".encode())
"""


def _spawn(results: Path, run_id: str, prefix: str, count: int, batch: int) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.Popen(
        [sys.executable, "-c", WORKER, str(results), run_id, prefix, str(count), str(batch)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        cwd=REPO,
    )


def _ack(line: str) -> tuple[str, str] | None:
    """The (variant_id, arm) of a complete ack line: newline-terminated, exactly three fields.
    A line the kill cut short is no acknowledgement."""
    fields = line.split()
    if not line.endswith("\n") or len(fields) != 3 or fields[0] != "ack":
        return None
    return fields[1], fields[2]


def _acks(stdout: str) -> set[tuple[str, str]]:
    acks = (_ack(line) for line in stdout.splitlines(keepends=True))
    return {ack for ack in acks if ack is not None}


@pytest.mark.skipif(not hasattr(signal, "SIGKILL"), reason="needs SIGKILL")
def test_concurrent_writers_survive_kill_9(tmp_path):
    results = tmp_path / "results"
    store = Store(results)
    run_id = store.ensure_run("default", {"axis": "default"}, "expert", None, "suite")
    writers = [
        _spawn(results, run_id, "own0", 150, 1),
        _spawn(results, run_id, "shared", 150, 1),
        _spawn(results, run_id, "shared", 150, 5),  # same keys as the writer above: upserts
    ]
    victim = _spawn(results, run_id, "victim", 100_000, 25)

    # Let the victim acknowledge some batches, then kill it wherever it is.
    acked_by_victim: set[tuple[str, str]] = set()
    deadline = time.monotonic() + 60
    assert victim.stdout is not None
    while len(acked_by_victim) < 200 and time.monotonic() < deadline:
        ack = _ack(victim.stdout.readline())
        if ack is not None:
            acked_by_victim.add(ack)
    time.sleep(0.05)
    victim.send_signal(signal.SIGKILL)
    rest, _ = victim.communicate(timeout=30)
    acked_by_victim |= _acks(rest)
    assert victim.returncode == -signal.SIGKILL
    assert len(acked_by_victim) >= 200

    acked = set(acked_by_victim)
    for w in writers:
        out, err = w.communicate(timeout=120)
        assert w.returncode == 0, err
        acked |= _acks(out)

    check = Store(results)  # a fresh handle recovers the WAL the victim left
    assert check.integrity_check() == "ok"
    dupes = check.query_df(
        "SELECT run_id, variant_id, arm, COUNT(*) AS n FROM episodes "
        "GROUP BY run_id, variant_id, arm HAVING n > 1"
    )
    assert dupes.empty
    stored = check.recorded_keys(run_id)
    assert acked <= stored, f"{len(acked - stored)} acknowledged episodes lost"
    shared = {k for k in stored if k[0].startswith("shared/")}
    assert len(shared) == 300  # 150 variants x 2 arms, written twice, stored once
    assert len({k for k in stored if k[0].startswith("own0/")}) == 300
    victim_rows = {k for k in stored if k[0].startswith("victim/")}
    assert victim_rows >= acked_by_victim
    assert len(victim_rows) % 50 == 0  # whole batches only: a killed transaction left nothing
    # The store is still writable after the kill.
    from bench.store import EpisodeRecord

    check.record_episode(
        run_id, EpisodeRecord("after/camera/L1/0", "clean", "T", "camera", 1, 0, True, 1, 0.1)
    )
    assert ("after/camera/L1/0", "clean") in check.recorded_keys(run_id)


def test_only_complete_ack_lines_count() -> None:
    """What a SIGKILL between two writes leaves (a line cut anywhere) acknowledges nothing."""
    line = "ack victim/camera/L1/00413 perturbed\n"
    assert _ack(line) == ("victim/camera/L1/00413", "perturbed")
    assert all(_ack(line[:cut]) is None for cut in range(len(line)))
    assert _acks("ack a/x clean\nack b/y perturbed\nack c/z") == {
        ("a/x", "clean"),
        ("b/y", "perturbed"),
    }
