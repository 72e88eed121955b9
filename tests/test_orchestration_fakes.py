"""A backend of cheap job runners for orchestration tests.

The runners do real, resumable file and store writes (demo files, checkpoints with a DONE marker,
episodes in a real `bench.store.Store`) in a few milliseconds each, and append every start and
finish to an execution log, so tests can tell which jobs ran and whether any work was redone. The
outputs are probed by the harness's own probes (`HarnessBackend.probe`). The module is imported
by worker processes too, so it holds no tests.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tqdm import tqdm

from bench.core.errors import ConfigError
from bench.core.files import canonical_json
from bench.orchestrate.grid import GRID_TRAIN_FIELDS, SWITCHES
from bench.orchestrate.jobs import Job
from bench.orchestrate.runners import TRAIN_STATE, HarnessBackend

GRID = """
suite: {suite}
profile: quick
seeds: [0]
demos: {{episodes_per_task: {{quick: 3, mini: 5}}, workers: 1}}
eval: {{workers: 1}}
defaults: {{interface: arps, teacher: jepa-mini, num_state_tokens: 32}}
axes:
  teacher:
    - {{name: teacher_none, teacher: none}}
  state_capacity:
    - {{name: states_16, num_state_tokens: 16}}
    - {{name: states_64, num_state_tokens: 64}}
baselines:
  - {{name: oracle, axis: reference, policy: expert}}
"""
REPO = Path(__file__).resolve().parents[1]
QUICK_SUITE = REPO / "suites" / "quick.yaml"


def write_grid(directory: Path, text: str = GRID) -> Path:
    path = directory / "grid.yaml"
    path.write_text(text.format(suite=QUICK_SUITE))
    return path


def read_log(path: Path) -> list[tuple[str, str]]:
    """(event, name) pairs of the execution log, in order. Only complete lines count (ended by a
    newline, an event and a name): the log is read while workers append to it, and may be killed
    mid-way, so a last line without its newline is not an entry yet."""
    if not path.is_file():
        return []
    lines = path.read_text().splitlines(keepends=True)
    pairs = [line.rstrip("\n").split(" ", 1) for line in lines if line.endswith("\n")]
    return [(pair[0], pair[1]) for pair in pairs if len(pair) == 2]


def _ray_node() -> str | None:
    """The Ray node id of this process when it is a Ray worker, else None."""
    ray = sys.modules.get("ray")
    if ray is None or not ray.is_initialized():
        return None
    return ray.get_runtime_context().get_node_id()


@dataclass
class FakeBackend(HarnessBackend):
    """Harness probes with cheap runners; every field is picklable (workers receive it)."""

    log: str = ""
    """Execution log: lines `start <slot>`, `finish <slot>`, `pid <slot> <pid>`, `node <slot>
    <Ray node id>` (in a Ray task), `episode <run_id>/<variant>/<arm>`."""
    step_s: float = 0.0
    """Sleep per unit of work (a demo, a training step, an episode)."""
    train_steps: int = 4
    episodes: int = 3
    """Variants per evaluation (each with a perturbed and a clean arm)."""
    fail: tuple[str, ...] = ()
    """Slots whose job raises."""
    crash: tuple[str, ...] = ()
    """Slots whose worker process dies abruptly (os._exit)."""
    code: dict[str, str] = field(default_factory=dict)
    """Code version per job kind (tests change it to simulate a code edit)."""
    host: dict[str, Any] | None = None
    """The host class the plan sees (tests set one to simulate another machine); None: this
    machine's own (`HarnessBackend.host_class`)."""

    def host_class(self, threads: int) -> dict[str, Any]:
        return dict(self.host) if self.host is not None else super().host_class(threads)

    def _note(self, text: str) -> None:
        fd = os.open(self.log, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        try:
            os.write(fd, (text + "\n").encode())
        finally:
            os.close(fd)

    def code_version(self, kind: str) -> str:
        return self.code.get(kind, "v1")

    def resolve_train(self, profile: str, config: dict[str, Any]) -> tuple[dict[str, Any], str]:
        for key in config:
            if key not in SWITCHES and key not in GRID_TRAIN_FIELDS and key != "seed":
                raise ConfigError("train config", key, "a known training switch")
        resolved = {"profile": profile, **config}
        return resolved, hashlib.sha256(canonical_json(resolved, default=str).encode()).hexdigest()[
            :16
        ]

    def run(self, job: Job) -> dict[str, Any]:
        self._note(f"start {job.slot}")
        self._note(f"pid {job.slot} {os.getpid()}")
        node = _ray_node()
        if node is not None:  # a Ray task: which node of the cluster runs it
            self._note(f"node {job.slot} {node}")
        if job.slot in self.fail:
            raise RuntimeError(f"injected failure in {job.slot}")
        if job.slot in self.crash:
            os._exit(3)
        result = getattr(self, f"_{job.kind}")(job.params)
        self._note(f"finish {job.slot}")
        return result

    def _collect(self, p: dict[str, Any]) -> dict[str, Any]:
        out = Path(p["out_dir"])
        for i in tqdm(range(p["episodes_per_task"]), desc="demos", unit="episodes"):
            path = out / "PickCube-v1" / f"ep_{i}.h5"
            if not path.exists():
                path.parent.mkdir(parents=True, exist_ok=True)
                time.sleep(self.step_s)
                tmp = path.with_suffix(".tmp")
                tmp.write_bytes(os.urandom(64))
                os.replace(tmp, path)
        (out / "meta.json").write_text(json.dumps({"episodes": p["episodes_per_task"]}))
        return {"path": str(out)}

    def _artefact(self, p: dict[str, Any], what: str) -> dict[str, Any]:
        path = Path(p["data_dir"]) / f"{what}-{p['teacher']}.bin"
        time.sleep(self.step_s)
        path.write_bytes(b"teacher")
        return {"path": str(path)}

    def _teacher(self, p: dict[str, Any]) -> dict[str, Any]:
        return self._artefact(p, "teacher")

    def _cache(self, p: dict[str, Any]) -> dict[str, Any]:
        return self._artefact(p, "cache")

    def _train(self, p: dict[str, Any]) -> dict[str, Any]:
        out = Path(p["out_dir"])
        out.mkdir(parents=True, exist_ok=True)
        step_file = out / TRAIN_STATE  # where the real trainer keeps its resumable state
        start = int(step_file.read_text()) if step_file.exists() else 0  # resume
        for step in tqdm(range(start, self.train_steps), desc="train", unit="steps"):
            time.sleep(self.step_s)
            step_file.write_text(str(step + 1))
        (out / "DONE").write_text("")
        return {"checkpoint": str(out)}

    def _eval(self, p: dict[str, Any]) -> dict[str, Any]:
        # late: pandas is slow to import
        from bench.orchestrate.records import results_recorder
        from bench.store import EpisodeRecord

        # The harness's own path: the store here, the driver's writer in a Ray task.
        recorder = results_recorder(p["results_dir"])
        run_id, done = recorder.start_run(p["name"], p["config"], str(p["policy"]), p["suite"],
                                          "fake")  # fmt: skip
        variants = [f"PickCube-v1/camera/L3/{i:03d}" for i in range(self.episodes)]
        todo = [(v, arm) for v in variants for arm in ("perturbed", "clean")]
        for variant, arm in tqdm(todo, desc="eval", unit="episodes"):
            if (variant, arm) in done:
                continue
            time.sleep(self.step_s)
            record = EpisodeRecord(variant, arm, "PickCube-v1", "camera", 3, 7, True, 10, 0.1)
            recorder.record(run_id, [record])
            self._note(f"episode {run_id}/{variant}/{arm}")
        recorder.finish(run_id, "done")
        return {"run_id": run_id}
