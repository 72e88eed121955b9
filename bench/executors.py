"""Executors run jobs and report back: a local pool of worker processes (the default) and Ray.

Both run the same worker body (`_work`): it sends the job's stdout/stderr to the job's log file,
limits torch/OpenMP threads, forwards the job's own tqdm bars as progress events, runs the job
and reports `done` (with the result the ledger records) or `failed`. Events are plain tuples
`(kind, key, payload)` with kind `progress`, `done` or `failed`.

The local executor starts one fresh Python process per job (no state leaks between jobs, and a
crash in one job cannot break the others). Each worker leads its own process group and watches
its parent: if the orchestrator dies, even by kill -9, the worker kills its group (itself and
any rollout processes it started), so a rerun never races a leftover.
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

from bench.errors import UserError
from bench.jobs import Backend, Job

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
# Local executor: one worker process per job (`python -m bench.executors FD PARENT_PID`).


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
    """Entry of a local worker: (job, backend, threads, log) pickled on stdin, events as JSON
    lines on `event_fd`; `parent` is the orchestrator's pid."""
    threading.Thread(target=_watch_parent, args=(parent,), daemon=True).start()
    job, backend, threads, log_path = pickle.load(sys.stdin.buffer)
    channel = os.fdopen(event_fd, "w", buffering=1)
    lock = threading.Lock()

    def send(event: Event) -> None:
        with lock:
            channel.write(_event_json(event))

    try:
        result = _work(job, backend, send, threads, Path(log_path))
    except BaseException as err:  # noqa: BLE001 - every failure is reported, not raised
        send(("failed", job.key, failure_text(err)))
        return 1
    send(("done", job.key, result))
    return 0


@dataclass
class _Worker:
    proc: subprocess.Popen
    fd: int
    buffer: bytes = b""
    reported: bool = False


class LocalExecutor:
    """Runs up to `parallel` jobs at a time, each in its own worker process."""

    def __init__(self, backend: Backend, parallel: int, threads: int) -> None:
        self.backend, self.capacity, self.threads = backend, max(1, parallel), threads
        self._workers: dict[str, _Worker] = {}
        self._selector = selectors.DefaultSelector()
        # Workers import what this process imports (a backend defined outside the package too).
        path = os.pathsep.join(p for p in sys.path if p and Path(p).is_dir())
        self._env = {**os.environ, "PYTHONPATH": path, **QUIET_BARS,
                     **dict.fromkeys(THREAD_ENV, str(threads))}  # fmt: skip

    def free_slots(self) -> int:
        return self.capacity - len(self._workers)

    def submit(self, job: Job, log_path: Path) -> None:
        log_path.parent.mkdir(parents=True, exist_ok=True)
        read_fd, write_fd = os.pipe()
        with open(log_path, "ab") as log:
            proc = subprocess.Popen(
                [sys.executable, "-m", "bench.executors", str(write_fd), str(os.getpid())],
                stdin=subprocess.PIPE, stdout=log, stderr=log, pass_fds=(write_fd,),
                env=self._env, start_new_session=True,  # its own group: see _watch_parent
            )  # fmt: skip
        os.close(write_fd)
        assert proc.stdin is not None
        proc.stdin.write(pickle.dumps((job, self.backend, self.threads, str(log_path))))
        proc.stdin.close()
        self._workers[job.key] = _Worker(proc, read_fd)
        self._selector.register(read_fd, selectors.EVENT_READ, job.key)

    def poll(self, timeout: float) -> list[Event]:
        if not self._workers:
            time.sleep(timeout)
            return []
        events: list[Event] = []
        for selected, _ in self._selector.select(timeout):
            key = selected.data
            worker = self._workers[key]
            chunk = os.read(worker.fd, 1 << 16)
            lines = (worker.buffer + chunk).split(b"\n")
            worker.buffer = lines.pop()
            for line in lines:
                events.append(_parse_event(line, key))
                worker.reported |= events[-1][0] != "progress"
            if not chunk:  # end of file: the worker has exited (or closed the channel)
                events += self._reap(key)
        return events

    def _reap(self, key: str) -> list[Event]:
        worker = self._workers.pop(key)
        self._selector.unregister(worker.fd)
        os.close(worker.fd)
        code = worker.proc.wait()
        if worker.reported:
            return []
        return [("failed", key, f"worker died ({_exit_text(code)})")]

    def cancel(self) -> None:
        """Stops every running job (its whole process group): SIGTERM, then SIGKILL."""
        for sig, wait_s in ((signal.SIGTERM, 5.0), (signal.SIGKILL, 5.0)):
            for worker in self._workers.values():
                if worker.proc.poll() is None:
                    _signal_job(worker.proc.pid, sig)
            deadline = time.time() + wait_s
            for worker in self._workers.values():
                with contextlib.suppress(subprocess.TimeoutExpired):
                    worker.proc.wait(max(0.0, deadline - time.time()))
        for key in list(self._workers):
            self._reap(key)

    def close(self) -> None:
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
# Ray executor: the same jobs as Ray tasks with CPU/GPU requests.


def _ray_task(job: Job, backend: Backend, events: Any, threads: int, log_path: str) -> dict:
    return _work(job, backend, events.put_nowait, threads, Path(log_path))


class RayExecutor:
    """Submits jobs as Ray tasks to a cluster (`address`) or to a local instance it starts."""

    def __init__(
        self, backend: Backend, threads: int, address: str | None = None, num_cpus: int = 2
    ) -> None:
        try:
            import ray
            from ray.util.queue import Queue
        except ImportError as err:
            raise UserError(
                "--executor ray needs the optional ray extra: pip install 'arps-bench[ray]'"
            ) from err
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
        self.has_gpu = resources.get("GPU", 0) > 0
        self.capacity = self.total_cpus
        self._events = Queue(actor_options={"num_cpus": 0})
        self._remote = ray.remote(max_calls=1, max_retries=0)(_ray_task)
        self._refs: dict[Any, str] = {}

    def free_slots(self) -> int:
        return self.capacity - len(self._refs)

    def submit(self, job: Job, log_path: Path) -> None:
        # Requests are capped at the cluster's size so that no job is unschedulable.
        options = {"num_cpus": min(job.cpus, self.total_cpus), "name": job.label,
                   "num_gpus": job.gpus if self.has_gpu else 0}  # fmt: skip
        ref = self._remote.options(**options).remote(
            job, self.backend, self._events, self.threads if job.gpus else job.cpus, str(log_path)
        )
        self._refs[ref] = job.key

    def poll(self, timeout: float) -> list[Event]:
        events: list[Event] = []
        if self._refs:
            ready, _ = self.ray.wait(list(self._refs), num_returns=1, timeout=timeout)
            if ready:  # collect everything else that is ready too
                ready, _ = self.ray.wait(list(self._refs), num_returns=len(self._refs), timeout=0)
            for ref in ready:
                key = self._refs.pop(ref)
                try:
                    events.append(("done", key, self.ray.get(ref)))
                except Exception as err:  # noqa: BLE001 - task errors, crashed workers
                    cause = getattr(err, "cause", None)
                    events.append(("failed", key, failure_text(cause or err)))
        else:
            time.sleep(timeout)
        try:
            n = self._events.qsize()
            progress = self._events.get_nowait_batch(n) if n else []
        except Exception:  # noqa: BLE001 - progress is best effort
            progress = []
        return progress + events

    def cancel(self) -> None:
        for ref in list(self._refs):
            self.ray.cancel(ref, force=True)
        self._refs.clear()

    def close(self) -> None:
        self.cancel()
        if self._started:
            self.ray.shutdown()


if __name__ == "__main__":
    sys.exit(_worker_main(int(sys.argv[1]), int(sys.argv[2])))
