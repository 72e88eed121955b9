"""Pure parts of the benchmark commands (the timed parts are commands, not tests)."""

from __future__ import annotations

import math
from datetime import UTC, datetime, timedelta
from pathlib import Path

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


def test_eval_profile_accounts_for_the_sampled_episodes() -> None:
    """On the real simulator: the sampled episodes' steps are all timed as physics steps, an
    image-free policy renders nothing, and the projection scales the sample to the suite."""
    from bench.benchmarks.sim import eval_profile

    quick = Path(__file__).resolve().parents[1] / "suites" / "quick.yaml"
    r = eval_profile(str(quick), "random", episodes=4, replan=8, workers=2)
    assert r["episodes"] == 4 and r["suite_episodes"] > 4
    assert r["counts"]["physics step"] == r["steps"] > 0
    assert "render (2 cameras)" not in r["counts"]  # the random policy needs no images
    assert r["counts"]["policy query"] >= r["steps"] / 8
    per_episode = r["episode_s"]
    assert r["projected_s"] == r["suite_episodes"] * per_episode / 2 + r["start_up_s"]
