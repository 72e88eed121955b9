"""Pure parts of the benchmark commands (the timed parts are commands, not tests)."""

from __future__ import annotations

import math
from datetime import UTC, datetime, timedelta

from bench.benchmarks.sim import _steady_rate


def _stamps(offsets: list[float]) -> list[str]:
    t0 = datetime(2026, 1, 1, tzinfo=UTC)
    return [(t0 + timedelta(seconds=s)).isoformat(timespec="milliseconds") for s in offsets]


def test_steady_rate_counts_from_the_moment_every_worker_is_warm() -> None:
    # One worker: a slow first episode (start-up), then one episode every 2 s.
    assert _steady_rate(_stamps([20, 22, 24, 26]), workers=1) == 3600 * 3 / 6
    # Two workers: both first episodes late; afterwards one episode a second in all.
    rate = _steady_rate(_stamps([30, 31, 32, 33, 34]), workers=2)
    assert rate == 3600 * 3 / 3
    assert math.isnan(_steady_rate(_stamps([5, 6]), workers=2))
