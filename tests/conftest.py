"""Shared fixtures. Simulator scenes are expensive to build (seconds each), so tests share them."""

from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def quick_suite():
    from bench.suite import load_suite

    return load_suite(ROOT / "suites" / "quick.yaml")


@pytest.fixture(scope="session")
def full_suite():
    from bench.suite import load_suite

    return load_suite(ROOT / "suites" / "maniskill_plus.yaml")


@pytest.fixture(scope="session")
def env_pool(quick_suite):
    from bench.sim.env import EnvPool

    pool = EnvPool(quick_suite)
    yield pool
    pool.close()


@pytest.fixture(scope="session")
def quick_dataset(tmp_path_factory):
    """A tiny real dataset: 3 expert demos per quick-suite task, rendered at 64 px."""
    from bench.data.collect import collect

    out = tmp_path_factory.mktemp("quick_data")
    collect(ROOT / "suites" / "quick.yaml", 3, out, workers=1, progress=False)
    return out
