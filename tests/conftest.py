"""Shared fixtures. Simulator scenes are expensive to build (seconds each), so tests share them."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session", autouse=True)
def tensorboard_root(tmp_path_factory):
    """`train` and `eval` log TensorBoard events under runs/tensorboard/ of the current
    directory unless told otherwise; the tests run from the repository root, so their events go
    to a temporary folder instead (through $ARPS_BENCH_LOGDIR, which child processes inherit).
    Tests of the default itself unset it."""
    from bench.tracking import LOGDIR_ENV

    previous = os.environ.get(LOGDIR_ENV)
    os.environ[LOGDIR_ENV] = str(tmp_path_factory.mktemp("tensorboard"))
    yield Path(os.environ[LOGDIR_ENV])
    if previous is None:
        os.environ.pop(LOGDIR_ENV, None)
    else:
        os.environ[LOGDIR_ENV] = previous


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
