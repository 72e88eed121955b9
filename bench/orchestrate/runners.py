"""The real job runners: each job kind calls one library function of the harness.

The library modules are imported inside the runners, so planning a grid (and `--dry-run`) needs
neither the simulator nor, apart from resolving training configurations, torch.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

from bench.core.errors import UserError
from bench.core.paths import REPO
from bench.core.versions import package_versions, source_hash
from bench.orchestrate.jobs import Job, Ledger, Probe
from bench.tracking.base import TrackingOptions

# The source each job kind runs: editing any of it changes the keys of that kind's jobs.
CODE: dict[str, tuple[str, ...]] = {
    "collect": ("bench/core", "bench/suite.py", "bench/tasks", "bench/sim", "bench/data",
                "bench/policies/protocol.py"),
    "corpus": ("bench/core", "bench/suite.py", "bench/tasks", "bench/sim", "bench/data",
               "bench/policies/protocol.py", "bench/policies/expert.py"),
    "teacher": ("bench/core", "bench/data", "bench/teachers", "models/teachers"),
    "cache": ("bench/core", "bench/data", "bench/teachers", "models/teachers"),
    "train": ("bench/core", "bench/data", "bench/training", "models"),
    "eval": ("bench/core", "bench/suite.py", "bench/tasks", "bench/sim", "bench/policies",
             "bench/evaluation", "bench/store.py"),
}  # fmt: skip
LIBRARIES: dict[str, tuple[str, ...]] = {
    "collect": ("mani-skill", "sapien"),
    "corpus": ("mani-skill", "sapien"),
    "teacher": ("torch",),
    "cache": ("torch",),
    "train": ("torch",),
    "eval": ("mani-skill", "sapien", "torch"),
}
DONE_MARKER = "DONE"  # written by bench.training.trainer into a finished checkpoint directory
TRAIN_STATE = "train_state.safetensors"  # the trainer's resumable state, every ckpt_every steps


@dataclasses.dataclass
class HarnessBackend:
    """Runs jobs with the harness's own library functions (bench.data.collect, bench.teachers,
    bench.training.trainer, bench.evaluation.evaluate); probes their outputs through their own
    markers."""

    root: Path = REPO
    """Checkout whose source code versions the jobs."""

    def suite_hash(self, suite: Path) -> str:
        from bench.suite import load_suite

        return load_suite(suite).raw_hash

    def code_version(self, kind: str) -> str:
        libs = ",".join(f"{k}={v}" for k, v in package_versions(LIBRARIES[kind]).items())
        return f"{source_hash(self.root, CODE[kind])}/{libs}"

    def host_class(self, threads: int) -> dict[str, Any]:
        from bench.core.host import host_class

        return host_class(threads)

    def resolve_train(self, profile: str, config: dict[str, Any]) -> tuple[dict[str, Any], str]:
        import bench.training.trainer as train_module
        from bench.training.trainer import resolve_config

        cfg = resolve_config(profile, dict(config))
        data = cfg.to_dict() if hasattr(cfg, "to_dict") else dataclasses.asdict(cfg)
        # Fields that do not change what is computed (threads, logging) stay out of the key.
        for name in getattr(train_module, "NON_SEMANTIC", ()):
            data.pop(name, None)
        return json.loads(json.dumps(data, default=str)), str(cfg.hash())

    # -- outputs ------------------------------------------------------------------------------

    def probe(self, job: Job) -> Probe:
        return {
            "collect": _probe_collect, "corpus": _probe_corpus, "teacher": _probe_recorded,
            "cache": _probe_recorded, "train": _probe_train, "eval": _probe_eval,
        }[job.kind](job)  # fmt: skip

    # -- work ---------------------------------------------------------------------------------

    def run(self, job: Job) -> dict[str, Any]:
        return {
            "collect": _run_collect, "corpus": _run_corpus, "teacher": _run_teacher,
            "cache": _run_cache, "train": _run_train, "eval": _run_eval,
        }[job.kind](job.params)  # fmt: skip


def _probe_collect(job: Job) -> Probe:
    out = Path(job.output)
    if (out / "meta.json").is_file():
        return Probe("done", str(out))
    episodes = sum(1 for _ in out.rglob("ep_*.h5")) if out.is_dir() else 0
    if episodes:
        return Probe("partial", f"{episodes} episodes in {out}")
    return Probe("missing")


def _probe_corpus(job: Job) -> Probe:
    out = Path(job.output)
    meta = out / "meta.json"
    if meta.is_file() and json.loads(meta.read_text()).get("complete"):
        return Probe("done", str(out))
    episodes = sum(1 for _ in out.glob("*/ep_*.h5")) if out.is_dir() else 0
    if episodes:
        return Probe("partial", f"{episodes} corpus episodes in {out}")
    return Probe("missing")


def _probe_recorded(job: Job) -> Probe:
    """Teachers and caches: done when the ledger recorded a result whose path still exists and
    still holds what the job made. A teacher and its cache live in the dataset's folder, which
    every host class shares: a job of another class (or profile) that trained the teacher again
    replaced them, and the recorded stamp (bench.repro.artifacts.stamp) then no longer fits."""
    from bench.repro.artifacts import stamp

    record = Ledger(job.ledger_dir).get(job.key)
    result = (record or {}).get("result", {})
    path = result.get("path")
    if not (path and Path(path).exists()):
        return Probe("missing")
    recorded = result.get("stamp")
    if recorded is not None and recorded != stamp(job.kind, job.params):
        return Probe("missing", f"{path} holds another {job.kind} since (overwritten)")
    return Probe("done", path)


def _probe_train(job: Job) -> Probe:
    out = Path(job.output)
    checkpoint = _checkpoint_of(job.ledger_dir, job.key, out)
    if (checkpoint / DONE_MARKER).is_file():
        return Probe("done", str(checkpoint))
    if (out / TRAIN_STATE).is_file():
        return Probe("partial", f"unfinished checkpoint in {out}")
    return Probe("missing")  # nothing, or a start killed before its first checkpoint: step 0


def _checkpoint_of(ledger_dir: str, key: str, default: Path) -> Path:
    record = Ledger(ledger_dir).get(key)
    path = (record or {}).get("result", {}).get("checkpoint")
    return Path(path) if path else default


def _probe_eval(job: Job) -> Probe:
    from bench.store import DB_NAME, Store

    results = Path(job.params["results_dir"])
    if not (results / DB_NAME).is_file():
        return Probe("missing")
    store = Store(results, create=False)
    try:
        record = Ledger(job.ledger_dir).get(job.key)
        run_id = (record or {}).get("result", {}).get("run_id")
        if run_id is None:  # finished or interrupted before the ledger was written
            found = store.query_df(
                "SELECT run_id FROM runs WHERE json_extract(config_json, '$.job') = ? "
                "ORDER BY updated_at DESC LIMIT 1", (job.key,),
            )  # fmt: skip
            run_id = found["run_id"].iloc[0] if len(found) else None
        if run_id is None:
            return Probe("missing")
        status = store.query_df("SELECT status FROM runs WHERE run_id = ?", (run_id,))
        if len(status) and status["status"].iloc[0] == "done":
            return Probe("done", f"run {run_id} in {results}")
        count = store.query_df("SELECT COUNT(*) AS n FROM episodes WHERE run_id = ?", (run_id,))
        n = int(count["n"].iloc[0])
        return Probe("partial", f"run {run_id}, {n} episodes recorded") if n else Probe("missing")
    finally:
        store.close()


def _run_collect(p: dict[str, Any]) -> dict[str, Any]:
    from bench.data.collect import collect
    from bench.repro.artifacts import dataset_digests

    collect(Path(p["suite"]), int(p["episodes_per_task"]), Path(p["out_dir"]),
            workers=int(p["workers"]), progress=True)  # fmt: skip
    if not (Path(p["out_dir"]) / "meta.json").is_file():
        raise UserError(f"collection finished without writing {p['out_dir']}/meta.json")
    return {"path": p["out_dir"], "artifacts": dataset_digests(p["out_dir"])}


def _check_host(p: dict[str, Any]) -> dict[str, Any]:
    """This process's host class, refused when it is not the class the job was planned for
    (a Ray node of another CPU, other numeric-mode variables): the output would be kept under
    a key that names another class."""
    from bench.core.host import host_class

    cls = host_class(int(p["threads"]))
    planned = p.get("host")
    if planned and cls["id"] != planned:
        raise UserError(
            f"this machine's host class {cls['id']} is not the class {planned} the job was "
            "planned for (a node of another CPU, or other ATEN_CPU_CAPABILITY / MKL_CBWR / "
            "ONEDNN_MAX_CPU_ISA variables): plan and run host-bound jobs on one host class"
        )
    return cls


def _run_corpus(p: dict[str, Any]) -> dict[str, Any]:
    from bench.data.corpus import collect_corpus

    # One rasteriser thread: the job holds one core of the run's (`Job.cpus`).
    collect_corpus(Path(p["out_dir"]), p["profile"], Path(p["suite"]), render_threads=1,
                   progress=True)  # fmt: skip
    return {"path": p["out_dir"]}


def _run_teacher(p: dict[str, Any]) -> dict[str, Any]:
    from bench.repro.artifacts import stamp
    from bench.teachers import train_teacher

    host = _check_host(p)
    path = train_teacher(p["teacher"], Path(p["data_dir"]), profile=p["profile"],
                         device=p.get("device"), threads=int(p["threads"]),
                         progress=True)  # fmt: skip
    weights = stamp("teacher", p)
    return {"path": str(path), "host": host, "stamp": weights, "artifacts": {"weights": weights}}


def _run_cache(p: dict[str, Any]) -> dict[str, Any]:
    from bench.repro.artifacts import cache_digests, stamp
    from bench.teachers import build_cache

    host = _check_host(p)
    path = build_cache(p["teacher"], Path(p["data_dir"]), profile=p["profile"],
                       device=p.get("device"), threads=int(p["threads"]),
                       progress=True, corpus=p.get("corpus"))  # fmt: skip
    return {"path": str(path), "host": host, "stamp": stamp("cache", p),
            "artifacts": cache_digests(p["data_dir"], p["teacher"])}  # fmt: skip


def _run_train(p: dict[str, Any]) -> dict[str, Any]:
    from bench.core.devices import resolve_device
    from bench.core.digests import checkpoint_digest
    from bench.policies.specs import checkpoint_identity
    from bench.training.hosts import host_summary
    from bench.training.trainer import resolve_config, train

    _check_host(p)
    # Threads and the device do not enter the config hash: the worker's share is set here.
    cfg = resolve_config(p["profile"], {**p["switches"], "threads": int(p["threads"])})
    cfg = dataclasses.replace(cfg, device=resolve_device(p.get("device")))
    if str(cfg.hash()) != p["config_hash"]:  # the profile or training code was edited meanwhile
        raise UserError(
            f"training configuration changed since planning ({p['config_hash']} -> {cfg.hash()}): "
            "the profile or the training code was edited during the run; rerun "
            "`perturbation-suite run` to replan"
        )
    checkpoint = Path(train(cfg, Path(p["data_dir"]), Path(p["out_dir"]), progress=True,
                            tracking=_tracking(p)))  # fmt: skip
    if not (checkpoint / DONE_MARKER).is_file():
        raise UserError(f"training returned without a {DONE_MARKER} marker in {checkpoint}")
    done = json.loads((checkpoint / DONE_MARKER).read_text() or "{}")
    artifacts = {"weights": checkpoint_digest(checkpoint),
                 "identity": checkpoint_identity(checkpoint)}  # fmt: skip
    return {"checkpoint": str(checkpoint), "device": done.get("device", cfg.device),
            "host": host_summary(checkpoint), "artifacts": artifacts}  # fmt: skip


def _run_eval(p: dict[str, Any]) -> dict[str, Any]:
    from bench.evaluation.evaluate import evaluate
    from bench.evaluation.recorder import StoreRecorder
    from bench.orchestrate.records import results_recorder

    if p.get("host"):  # a trained policy's evaluation: one thread a rollout worker
        _check_host({**p, "threads": 1})
    policy = p["policy"]
    if p.get("train_ledger"):  # a trained row: the checkpoint its train job recorded
        policy = str(_checkpoint_of(p["train_ledger"], p["train_key"], Path(policy)))
    recorder = results_recorder(p["results_dir"])
    run_id = evaluate(
        Path(p["suite"]), policy, Path(p["results_dir"]), p["name"], dict(p["config"]),
        categories=p["categories"], workers=int(p["workers"]), clean_arm=bool(p["clean_arm"]),
        replan=int(p["replan"]), progress=True, recorder=recorder,
    )  # fmt: skip
    # evaluate() returns only after marking the run done; on a Ray node the driver writes that,
    # and a write it could not make fails this job there.
    if not isinstance(recorder, StoreRecorder):  # a Ray task opens no store: the driver logs it
        return {"run_id": run_id, "log_on_driver": True}
    log_evaluation_job(p, run_id)
    return {"run_id": run_id}


def log_evaluation_job(p: dict[str, Any], run_id: str) -> None:
    """Logs an evaluation job's stored run to its trackers, if the job carries tracking options
    (read from the store: on the driver's host with the Ray executor)."""
    options = _tracking(p)
    if options is not None:
        from bench.tracking.evaluation import log_evaluation

        log_evaluation(options, p["results_dir"], run_id)


def _tracking(p: dict[str, Any]) -> TrackingOptions | None:
    """The job's tracking options (TensorBoard session, W&B settings), if it carries them."""
    return TrackingOptions.from_dict(p["tracking"]) if p.get("tracking") else None
