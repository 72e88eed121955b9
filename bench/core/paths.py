"""Where the checkout's own files are: the repository root and the folders of suite files."""

from __future__ import annotations

from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
"""The checkout holding `bench/`, `models/` and `suites/` (source hashes and git describe)."""
SUITES_DIR = REPO / "suites"
PROFILE_DIR = SUITES_DIR / "profiles"
REFERENCE_PATH = SUITES_DIR / "reference" / "arps_report.yaml"
