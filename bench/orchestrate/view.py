"""The live view of a grid run: every job's state and, for running jobs, their progress bars.

On a terminal it redraws a block in place; anywhere else it prints one plain line per state
change (bench.orchestrate.scheduler drives it).
"""

from __future__ import annotations

import time
from typing import TextIO

from bench.orchestrate.executors import Bar
from bench.orchestrate.jobs import JobGraph

POLL_S = 0.5  # scheduler tick: event wait, view refresh


def duration(seconds: float) -> str:
    """`42s`, `3m07s`, `1h05m`."""
    seconds = int(seconds)
    if seconds >= 3600:
        return f"{seconds // 3600}h{seconds % 3600 // 60:02d}m"
    return f"{seconds // 60}m{seconds % 60:02d}s" if seconds >= 60 else f"{seconds}s"


STATE_ORDER = ("running", "failed", "skipped", "interrupted", "queued", "done", "cached")


class JobView:
    """One view of every job and, for running jobs, their own progress bar.

    On a terminal it redraws a block in place (at most every POLL_S); anywhere else (a pipe, a
    file, CI logs) it prints one plain line per state change and, now and then, the progress of
    the running jobs.
    """

    PLAIN_PROGRESS_S = 30.0

    def __init__(self, graph: JobGraph, stream: TextIO, live: bool | None = None) -> None:
        self.graph, self.stream = graph, stream
        isatty = getattr(stream, "isatty", None)
        self.live = bool(isatty and isatty()) if live is None else live
        self.states: dict[str, str] = {}
        self.bars: dict[str, list[Bar]] = {}
        self.t0 = time.time()
        self._drawn = 0
        self._closed = False
        self._last_draw = 0.0
        self._last_plain_progress = time.time()

    def start(self, states: dict[str, str]) -> None:
        self.states = states
        self.tick(force=True)

    def changed(self, key: str, state: str, detail: str = "") -> None:
        if state != "running":
            self.bars.pop(key, None)
        if not self.live:
            self._line(f"{state:<8} {self.graph.jobs[key].label}  {detail}".rstrip())

    def progress(self, key: str, bars: list[Bar]) -> None:
        self.bars[key] = bars

    def tick(self, force: bool = False) -> None:
        now = time.time()
        if self.live and (force or now - self._last_draw >= POLL_S):
            self._redraw()
            self._last_draw = now
        elif not self.live and now - self._last_plain_progress >= self.PLAIN_PROGRESS_S:
            self._last_plain_progress = now
            for key, bars in self.bars.items():
                if bars and self.states.get(key) == "running":
                    self._line(f"running  {self.graph.jobs[key].label}  {format_bar(bars[0], 0)}")

    def close(self) -> None:
        """Draws the final state once; later calls do nothing."""
        if self.live and self.states and not self._closed:
            self._redraw()
        self._closed = True

    def _line(self, text: str) -> None:
        stamp = time.strftime("%H:%M:%S")
        self.stream.write(f"[{stamp}] {text}\n")
        self.stream.flush()

    def _redraw(self) -> None:
        import shutil

        size = shutil.get_terminal_size((100, 30))
        lines = self.render(size.columns - 1, max(3, size.lines - 2))
        up = f"\x1b[{self._drawn}F" if self._drawn else ""
        self.stream.write(up + "\x1b[J" + "\n".join(lines) + "\n")
        self.stream.flush()
        self._drawn = len(lines)

    def render(self, width: int, height: int) -> list[str]:
        """The view as lines of at most `width` characters, at most `height` lines."""
        counts = {s: 0 for s in STATE_ORDER}
        for state in self.states.values():
            counts[state] = counts.get(state, 0) + 1
        header = f"jobs {len(self.states)}: " + ", ".join(
            f"{n} {s}" for s, n in counts.items() if n or s in ("running", "queued", "done")
        )
        header += f"   [{duration(time.time() - self.t0)}]"
        keys = [k for s in STATE_ORDER for k in self.graph.jobs if self.states.get(k) == s]
        label_w = min(32, max((len(self.graph.jobs[k].label) for k in keys), default=10))
        body = [self._job_line(k, label_w, width) for k in keys]
        if len(body) > height - 1:
            hidden = len(body) - (height - 2)
            body = body[: height - 2] + [f"  ... {hidden} more"]
        return [header[:width]] + [line[:width] for line in body]

    def _job_line(self, key: str, label_w: int, width: int) -> str:
        state, label = self.states[key], self.graph.jobs[key].label
        line = f"  {state:<8} {label[:label_w]:<{label_w}}"
        bars = self.bars.get(key)
        if state == "running" and bars:
            line += "  " + format_bar(bars[0], max(10, min(30, width - len(line) - 40)))
        return line


def format_bar(bar: Bar, cells: int) -> str:
    """`desc [#####.....] 12/40 episodes 1m02s` (no cells when `cells` is 0)."""
    done = f"{bar.n:g}" + (f"/{bar.total:g}" if bar.total else "")
    meter = ""
    if cells and bar.total:
        filled = int(cells * min(1.0, bar.n / bar.total))
        meter = "[" + "#" * filled + "." * (cells - filled) + "] "
    desc = f"{bar.desc}: " if bar.desc else ""
    return f"{desc}{meter}{done} {bar.unit} {duration(time.time() - bar.started)}"
