"""`perturbation-suite run` with the cheap jobs of test_orchestration_fakes, as its own process
(a Ray driver that tests can kill or watch): `python tests/fake_grid_driver.py SPEC_JSON`, where
the spec holds `backend` (FakeBackend fields) and `args` (RunArgs fields). Exits with the run's
status."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from test_orchestration_fakes import FakeBackend

from bench.orchestrate.scheduler import RunArgs, run

PATHS = ("grid", "results", "work")


def main(spec_json: str) -> int:
    spec = json.loads(spec_json)
    backend = FakeBackend(**{k: tuple(v) if isinstance(v, list) else v
                             for k, v in spec["backend"].items()})  # fmt: skip
    fields = {k: Path(v) if k in PATHS else tuple(v) if isinstance(v, list) else v
              for k, v in spec["args"].items()}  # fmt: skip
    return run(RunArgs(**fields), backend=backend).exit_code


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
