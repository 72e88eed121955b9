"""Executors run jobs and report back: a local pool of worker processes (the default) and Ray.

Both run the same worker body (`_work`): it sends the job's stdout/stderr to the job's log file,
limits torch/OpenMP threads, forwards the job's own tqdm bars as progress events, runs the job
and reports `done` (with the result the ledger records) or `failed`. Events are plain tuples
`(kind, key, payload)` with kind `progress`, `done` or `failed`.

The local executor runs each job in a worker process of its own, so a crash in one job cannot
break the others. Collection, teacher and training jobs get a fresh process each (no state leaks
between them). Evaluation jobs reuse a warm worker: a process that has already imported the
simulator, built the suite's scenes and compiled the renderer's shaders (about 20 s on a CPU)
takes the next evaluation; a worker whose job failed is not reused. Each worker leads its own
process group and watches its parent: if the orchestrator dies, even by kill -9, the worker kills
its group (itself and any rollout processes it started), so a rerun never races a leftover.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import pickle
import selectors
import signal
import subprocess
import sys
import threading
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bench.core.errors import UserError
from bench.orchestrate.jobs import Backend, Job

Event = tuple[str, str, Any]
PROGRESS_INTERVAL_S = 0.5  # how often a worker samples its progress bars
# Jobs' tqdm bars redraw into their log files rarely; their counts are still read every sample.
QUIET_BARS = {"TQDM_MININTERVAL": "15"}
# LP_NUM_THREADS: Mesa lavapipe's rasteriser threads (one per core by default, which
# oversubscribes the cores when several jobs render at once).
THREAD_ENV = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMEXPR_NUM_THREADS",
              "LP_NUM_THREADS")  # fmt: skip


@dataclass(frozen=True)
class Bar:
    """A snapshot of one tqdm bar inside a job."""

    desc: str
    n: float
    total: float | None
    unit: str
    started: float
    """Wall-clock time (epoch seconds) at which the bar started."""


def read_bars() -> list[Bar]:
    """Snapshots of this process's live tqdm bars, outermost first (none if tqdm is unused)."""
    std = sys.modules.get("tqdm.std")
    if std is None:
        return []
    try:
        with std.tqdm.get_lock():
            bars = [b for b in list(std.tqdm._instances) if not getattr(b, "disable", False)]
    except RuntimeError:  # the set changed while it was read; try at the next sample
        return []
    bars.sort(key=lambda b: abs(getattr(b, "pos", 0)))
    out = []
    for b in bars:
        try:
            started = time.time() - (b._time() - b.start_t)  # tqdm's clock may not be epoch
            out.append(Bar(str(b.desc or ""), float(b.n), b.total, str(b.unit), started))
        except (AttributeError, TypeError):
            continue  # a bar still being constructed
    return out


class _ProgressForwarder(threading.Thread):
    """Samples the job's tqdm bars and sends them as `progress` events when they change."""

    def __init__(self, key: str, send: Callable[[Event], None]) -> None:
        super().__init__(daemon=True, name="progress-forwarder")
        self.key, self.send, self.stopped = key, send, threading.Event()

    def run(self) -> None:
        last: list[tuple[str, float, float | None]] = []
        while not self.stopped.wait(PROGRESS_INTERVAL_S):
            bars = read_bars()
            summary = [(b.desc, b.n, b.total) for b in bars]
            if summary != last:
                last = summary
                try:
                    self.send(("progress", self.key, bars))
                except Exception:  # noqa: BLE001 - progress is best effort, never fails a job
                    pass


def _limit_threads(threads: int) -> None:
    for name in THREAD_ENV:
        os.environ[name] = str(threads)
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(threads)


def _redirect_output(log_path: Path) -> None:
    """Points this process's stdout and stderr (file descriptors too) at the job's log."""
    log_path.parent.mkdir(parents=True, exist_ok=True)
    sys.stdout.flush()
    sys.stderr.flush()
    fd = os.open(log_path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
    os.dup2(fd, 1)
    os.dup2(fd, 2)
    os.close(fd)
    sys.stdout = open(1, "w", buffering=1, closefd=False)  # noqa: SIM115
    sys.stderr = open(2, "w", buffering=1, closefd=False)  # noqa: SIM115


def _work(
    job: Job, backend: Backend, send: Callable[[Event], None], threads: int, log_path: Path
) -> dict[str, Any]:
    """The worker body shared by all executors; raises what the job raised."""
    _limit_threads(threads)
    _redirect_output(log_path)
    print(f"== {time.strftime('%Y-%m-%d %H:%M:%S')} {job.label} ({job.key}) pid {os.getpid()}")
    forwarder = _ProgressForwarder(job.key, send)
    forwarder.start()
    try:
        result = backend.run(job)
        print(f"== done: {result}")
        return result
    except BaseException:
        traceback.print_exc()
        raise
    finally:
        forwarder.stopped.set()
        forwarder.join(timeout=2)


def failure_text(err: BaseException) -> str:
    """One line for the summary: the exception type and its message."""
    text = f"{type(err).__name__}: {err}".strip().splitlines()
    return text[0] if text else type(err).__name__


# ---------------------------------------------------------------------------------------------
# Local executor: worker processes (`python -m bench.orchestrate.executors FD PARENT_PID`) that
# take jobs, pickled on stdin one after another, and report events as JSON lines on FD.
WORKER_MODULE = "bench.orchestrate.executors"

WARM_KINDS = frozenset({"eval"})  # job kinds whose workers stay up for the next job of the kind


def _watch_parent(parent: int) -> None:
    """Kills this worker's process group once the orchestrator that started it is gone."""
    while True:
        time.sleep(0.5)
        if os.getppid() != parent:
            os.killpg(os.getpgrp(), signal.SIGKILL)


def _event_json(event: Event) -> str:
    kind, key, payload = event
    if kind == "progress":
        payload = [dataclasses.asdict(b) for b in payload]
    return json.dumps([kind, key, payload], default=str) + "\n"


def _worker_main(event_fd: int, parent: int) -> int:
    """Entry of a local worker: runs the (job, backend, threads, log) tuples pickled on stdin
    until stdin closes or a job fails; `parent` is the orchestrator's pid."""
    threading.Thread(target=_watch_parent, args=(parent,), daemon=True).start()
    channel = os.fdopen(event_fd, "w", buffering=1)
    lock = threading.Lock()

    def send(event: Event) -> None:
        with lock:
            channel.write(_event_json(event))

    while True:
        try:
            job, backend, threads, log_path = pickle.load(sys.stdin.buffer)
        except EOFError:
            return 0
        try:
            result = _work(job, backend, send, threads, Path(log_path))
        except BaseException as err:  # noqa: BLE001 - every failure is reported, not raised
            send(("failed", job.key, failure_text(err)))
            return 1  # a failed job may leave the process in a bad state: never reuse it
        send(("done", job.key, result))


@dataclass
class _Worker:
    proc: subprocess.Popen
    fd: int
    kind: str
    """The kind of job it runs (warm workers only take jobs of their kind)."""
    job: str | None = None
    """Key of the job it runs now; None while a warm worker waits for its next job."""
    buffer: bytes = b""
    reusable: bool = True
    """False once a job of it failed: the worker exits then and takes no further job."""


class LocalExecutor:
    """Runs up to `parallel` jobs at a time, each in a worker process (see the module doc)."""

    def __init__(self, backend: Backend, parallel: int, threads: int) -> None:
        self.backend, self.capacity, self.threads = backend, max(1, parallel), threads
        self._workers: dict[int, _Worker] = {}  # by event fd
        self._selector = selectors.DefaultSelector()
        # Workers import what this process imports (a backend defined outside the package too).
        path = os.pathsep.join(p for p in sys.path if p and Path(p).is_dir())
        self._env = {**os.environ, "PYTHONPATH": path, **QUIET_BARS,
                     **dict.fromkeys(THREAD_ENV, str(threads))}  # fmt: skip

    def _busy(self) -> list[_Worker]:
        return [w for w in self._workers.values() if w.job is not None]

    def free_slots(self) -> int:
        return self.capacity - len(self._busy())

    def submit(self, job: Job, log_path: Path) -> None:
        log_path.parent.mkdir(parents=True, exist_ok=True)
        message = pickle.dumps((job, self.backend, self.threads, str(log_path)))
        worker = self._idle_worker(job.kind)
        if worker is not None:
            try:
                self._send(worker, message)
            except (BrokenPipeError, OSError):  # it died while idle: a fresh one takes the job
                self._reap(worker)
                worker = None
        if worker is None:
            worker = self._start_worker(job.kind, log_path)
            self._send(worker, message)
        worker.job = job.key
        if job.kind not in WARM_KINDS:
            worker.proc.stdin.close()  # one job, then the worker exits
        self._retire_idle()

    @staticmethod
    def _send(worker: _Worker, message: bytes) -> None:
        assert worker.proc.stdin is not None
        worker.proc.stdin.write(message)
        worker.proc.stdin.flush()

    def _idle_worker(self, kind: str) -> _Worker | None:
        for w in self._workers.values():
            if w.job is None and w.reusable and w.kind == kind and w.proc.poll() is None:
                return w
        return None

    def _retire_idle(self) -> None:
        """Keeps at most `capacity` idle warm workers (they hold memory, not CPU), the newest."""
        idle = [w for w in self._workers.values() if w.job is None and w.reusable]
        for w in idle[: max(0, len(idle) - self.capacity)]:
            self._stop(w)

    def _start_worker(self, kind: str, log_path: Path) -> _Worker:
        read_fd, write_fd = os.pipe()
        with open(log_path, "ab") as log:
            proc = subprocess.Popen(
                [sys.executable, "-m", WORKER_MODULE, str(write_fd), str(os.getpid())],
                stdin=subprocess.PIPE, stdout=log, stderr=log, pass_fds=(write_fd,),
                env=self._env, start_new_session=True,  # its own group: see _watch_parent
            )  # fmt: skip
        os.close(write_fd)
        worker = _Worker(proc, read_fd, kind)
        self._workers[read_fd] = worker
        self._selector.register(read_fd, selectors.EVENT_READ, read_fd)
        return worker

    def poll(self, timeout: float) -> list[Event]:
        if not self._busy():
            time.sleep(timeout)
            return []
        events: list[Event] = []
        for selected, _ in self._selector.select(timeout):
            worker = self._workers[selected.data]
            chunk = os.read(worker.fd, 1 << 16)
            lines = (worker.buffer + chunk).split(b"\n")
            worker.buffer = lines.pop()
            for line in lines:
                if worker.job is None:
                    continue  # nothing is expected from an idle worker
                event = _parse_event(line, worker.job)
                events.append(event)
                if event[0] != "progress":
                    worker.job = None  # reported: the worker is idle (or about to exit)
                    worker.reusable &= event[0] == "done" and worker.kind in WARM_KINDS
            if not chunk:  # end of file: the worker has exited (or closed the channel)
                events += self._reap(worker)
        return events

    def _reap(self, worker: _Worker) -> list[Event]:
        self._workers.pop(worker.fd)
        self._selector.unregister(worker.fd)
        os.close(worker.fd)
        if worker.proc.stdin is not None and not worker.proc.stdin.closed:
            with contextlib.suppress(BrokenPipeError):
                worker.proc.stdin.close()
        code = worker.proc.wait()
        if worker.job is None:
            return []
        return [("failed", worker.job, f"worker died ({_exit_text(code)})")]

    def _stop(self, worker: _Worker) -> None:
        """Ends an idle warm worker: closing its stdin makes it exit."""
        with contextlib.suppress(BrokenPipeError):
            if worker.proc.stdin is not None and not worker.proc.stdin.closed:
                worker.proc.stdin.close()
        with contextlib.suppress(subprocess.TimeoutExpired):
            worker.proc.wait(10)
        if worker.proc.poll() is None:
            _signal_job(worker.proc.pid, signal.SIGKILL)
        self._reap(worker)

    def cancel(self) -> None:
        """Stops every worker (its whole process group): SIGTERM, then SIGKILL."""
        for sig, wait_s in ((signal.SIGTERM, 5.0), (signal.SIGKILL, 5.0)):
            for worker in self._workers.values():
                if worker.proc.poll() is None:
                    _signal_job(worker.proc.pid, sig)
            deadline = time.time() + wait_s
            for worker in self._workers.values():
                with contextlib.suppress(subprocess.TimeoutExpired):
                    worker.proc.wait(max(0.0, deadline - time.time()))
        for worker in list(self._workers.values()):
            self._reap(worker)

    def close(self) -> None:
        """Lets idle warm workers exit, then stops whatever still runs."""
        for worker in [w for w in self._workers.values() if w.job is None]:
            self._stop(worker)
        self.cancel()
        self._selector.close()


def _parse_event(line: bytes, key: str) -> Event:
    """An event line of worker `key`; a garbled line is a failure unless it was progress."""
    try:
        kind, sender, payload = json.loads(line)
        if kind == "progress":
            payload = [Bar(**b) for b in payload]
        elif kind not in ("done", "failed"):
            raise ValueError(f"unknown event kind {kind!r}")
        return kind, sender, payload
    except (ValueError, TypeError) as err:
        if b'"progress"' in line[:16]:
            return "progress", key, []
        return "failed", key, f"unreadable message from the worker ({err})"


def _signal_job(pid: int, sig: signal.Signals) -> None:
    """Signals the worker's process group, or the worker alone before it has made its group."""
    try:
        os.killpg(pid, sig)
    except (ProcessLookupError, PermissionError):
        try:
            os.kill(pid, sig)
        except ProcessLookupError:
            pass


def _exit_text(code: int | None) -> str:
    if code is not None and code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            pass
    return f"exit code {code}"


# ---------------------------------------------------------------------------------------------
# Ray executor: the same jobs as Ray tasks with CPU/GPU requests. Evaluations send their records
# to this process, the only one that opens the results store (bench.orchestrate.records).

SHARED_MARKER = ".ray-shared"  # <work>/.ray-shared: the token of the run that uses the work dir
# Ray retries a task whose worker or node died (a system failure: a preempted or lost machine);
# an exception of the job itself is not retried (retry_exceptions=False), it fails the job.
SYSTEM_RETRIES = 3


@dataclass(frozen=True)
class TaskContext:
    """What a Ray task gets besides its job: how to check that its node sees the work directory,
    and, for an evaluation, the episodes already stored."""

    work: str
    """The work directory, which every node must see at the same path."""
    token: str
    """The content of `<work>/.ray-shared` that the driver wrote for this run."""
    stored: dict[str, list[tuple[str, str, bool]]] | None = None
    """Eval jobs: bench.orchestrate.records.stored_episodes of the job, read at submission."""


def check_shared_work(context: TaskContext) -> None:
    """Fails, naming the node, when this node does not see the driver's work directory."""
    import socket

    marker = Path(context.work) / SHARED_MARKER
    try:
        found = marker.read_text().strip()
    except OSError:
        found = None
    if found != context.token:
        why = "is missing" if found is None else "was written by another run"
        raise UserError(
            f"node {socket.gethostname()} does not see the work directory {context.work} that "
            f"the driver uses: {marker} {why}. With --executor ray the work directory must be "
            "on a filesystem that every node mounts at the same path (docs/orchestration.md, "
            "'A Ray cluster')"
        )


def _ray_task(
    job: Job, backend: Backend, events: Any, threads: int, log_path: str, context: TaskContext
) -> dict:
    from bench.orchestrate.records import TaskRecorder, recording_to_driver

    check_shared_work(context)  # before anything is written under the work directory

    def send(event: Event) -> None:
        events.put(event)  # returns once the queue actor holds it

    if context.stored is None:
        return _work(job, backend, send, threads, Path(log_path))
    with recording_to_driver(TaskRecorder(job.key, context.stored, send)):
        return _work(job, backend, send, threads, Path(log_path))


TORCH_KINDS = frozenset({"teacher", "cache", "train"})


def ray_options(job: Job, total_cpus: int, total_gpus: float) -> dict[str, Any]:
    """The Ray task options of a job: its CPU and GPU requests, capped at the cluster's size so
    that no job is unschedulable."""
    return {"num_cpus": min(job.cpus, total_cpus), "num_gpus": min(job.gpus, total_gpus),
            "name": job.label}  # fmt: skip


def task_threads(job: Job, threads: int) -> int:
    """torch/OpenMP threads of a Ray task: the executor's share of the cores for the jobs that
    run torch models (teachers, caches, training, a trained row's evaluation), else the cores
    the job requested (collection, the untrained reference rows)."""
    runs_torch = job.kind in TORCH_KINDS or (job.kind == "eval" and bool(job.deps))
    return threads if runs_torch else job.cpus


class RayExecutor:
    """Submits jobs as Ray tasks to a cluster (`address`) or to a local instance it starts.

    `gpus` is the largest GPU request of the jobs (`--gpus-per-train`); a cluster without GPUs
    refuses it at once (a UserError) rather than leaving those jobs unschedulable. `work` is the
    work directory every task checks it can see. The event queue lives on this process's node, so
    that losing another node never loses it; the evaluations' records that arrive on it are
    written to the store here, before their jobs count as done.
    """

    def __init__(
        self,
        backend: Backend,
        threads: int,
        work: Path,
        address: str | None = None,
        num_cpus: int = 2,
        gpus: float = 0.0,
    ) -> None:
        try:
            import ray
            from ray.util.queue import Queue
            from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy
        except ImportError as err:
            raise UserError(
                "--executor ray needs the optional ray extra: pip install 'arps-bench[ray]'"
            ) from err
        from bench.orchestrate.records import DriverRecords

        self.ray, self.backend, self.threads = ray, backend, threads
        self._started = not ray.is_initialized()
        if self._started:
            # A local instance gets this process's import path, so workers import what it does.
            path = os.pathsep.join(p for p in sys.path if p and Path(p).is_dir())
            env = {"env_vars": {"PYTHONPATH": path, **QUIET_BARS}} if address is None else None
            kwargs = {"address": address} if address else {"num_cpus": num_cpus}
            ray.init(**kwargs, runtime_env=env, include_dashboard=False, log_to_driver=False)
        resources = ray.cluster_resources()
        self.total_cpus = max(1, int(resources.get("CPU", 1)))
        self.total_gpus = float(resources.get("GPU", 0))
        if gpus > 0 and self.total_gpus == 0:
            if self._started:
                ray.shutdown()
            raise UserError(
                f"--gpus-per-train {gpus:g}: the Ray cluster has no GPU (its resources: "
                f"{resources.get('CPU', 0):g} CPU); leave the option at 0 there"
            )
        self.capacity = self.total_cpus
        self._token = _write_shared_marker(Path(work))
        self._work = str(Path(work).resolve())
        here = NodeAffinitySchedulingStrategy(ray.get_runtime_context().get_node_id(), soft=False)
        self._events = Queue(actor_options={"num_cpus": 0, "scheduling_strategy": here})
        self._remote = ray.remote(max_calls=1, max_retries=SYSTEM_RETRIES,
                                  retry_exceptions=False)(_ray_task)  # fmt: skip
        self._refs: dict[Any, str] = {}
        self._results_dir: dict[str, str] = {}  # eval job key -> its results directory
        self._records = DriverRecords()
        self._unrecorded: dict[str, str] = {}  # job key -> why one of its records failed

    def free_slots(self) -> int:
        return self.capacity - len(self._refs)

    def submit(self, job: Job, log_path: Path) -> None:
        from bench.orchestrate.records import stored_episodes

        stored = None
        if job.kind == "eval":
            self._results_dir[job.key] = job.params["results_dir"]
            stored = stored_episodes(job.params["results_dir"], job.key)
        context = TaskContext(self._work, self._token, stored)
        options = ray_options(job, self.total_cpus, self.total_gpus)
        ref = self._remote.options(**options).remote(
            job, self.backend, self._events, task_threads(job, self.threads), str(log_path),
            context,
        )  # fmt: skip
        self._refs[ref] = job.key

    def poll(self, timeout: float) -> list[Event]:
        ready: list[Any] = []
        if self._refs:
            ready, _ = self.ray.wait(list(self._refs), num_returns=1, timeout=timeout)
            if ready:  # collect everything else that is ready too
                ready, _ = self.ray.wait(list(self._refs), num_returns=len(self._refs), timeout=0)
        else:
            time.sleep(timeout)
        # Drained after the wait: a finished task's records were queued before it returned, so
        # they are written before its job is reported done.
        events = [e for e in self._drain() if not self._apply(e)]
        for ref in ready:
            key = self._refs.pop(ref)
            self._results_dir.pop(key, None)  # its records were drained above
            try:
                result = self.ray.get(ref)
            except Exception as err:  # noqa: BLE001 - task errors, crashed workers, lost nodes
                cause = getattr(err, "cause", None)
                self._unrecorded.pop(key, None)
                events.append(("failed", key, failure_text(cause or err)))
                continue
            if key in self._unrecorded:
                events.append(("failed", key, self._unrecorded.pop(key)))
            else:
                events.append(("done", key, result))
        return events

    def _drain(self) -> list[Event]:
        n = self._events.qsize()
        return self._events.get_nowait_batch(n) if n else []

    def _apply(self, event: Event) -> bool:
        """Writes a `record` event to the store (True); other events are not records (False)."""
        from bench.orchestrate.records import RECORD

        kind, key, payload = event
        if kind != RECORD:
            return False
        if key in self._unrecorded:
            return True  # the job has already failed: its later records are not trusted
        try:
            self._records.apply(self._results_dir[key], payload)
        except Exception as err:  # noqa: BLE001 - a store error fails that job, not the run
            self._unrecorded[key] = f"its results could not be recorded: {failure_text(err)}"
        return True

    def cancel(self) -> None:
        for ref in list(self._refs):
            self.ray.cancel(ref, force=True)
        self._refs.clear()

    def close(self) -> None:
        self.cancel()
        self._records.close()
        if self._started:
            self.ray.shutdown()


def _write_shared_marker(work: Path) -> str:
    """Writes `<work>/.ray-shared` with a fresh token that each task of this run looks for."""
    import uuid

    from bench.core.files import atomic_write_text

    token = uuid.uuid4().hex
    work.mkdir(parents=True, exist_ok=True)
    atomic_write_text(work / SHARED_MARKER, token + "\n", fsync=True)
    return token


if __name__ == "__main__":
    sys.exit(_worker_main(int(sys.argv[1]), int(sys.argv[2])))
