"""Which host classes trained a checkpoint: `host.json` beside its weights.

A checkpoint is trained in one or more sittings (a killed run resumes from its last train
state, perhaps on another machine). Each sitting appends `{"from_step": N, "host": CLASS}`
(bench.core.host) to `host.json`; a resume drops the sittings it recomputes. A checkpoint whose
sittings ran on one class was trained on that class; one with several is mixed, and an
evaluation records every one of them (bench/store_hosts.py). A checkpoint written before hosts
were recorded has no `host.json`: its host is unknown.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from bench.core.files import atomic_write_json
from bench.core.host import UNKNOWN, host_class

HOST_FILE = "host.json"


def sittings(checkpoint: str | Path) -> list[dict[str, Any]]:
    """The recorded sittings of a checkpoint, oldest first (empty when none is recorded)."""
    path = Path(checkpoint) / HOST_FILE
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return []
    return [s for s in data if isinstance(s, dict) and isinstance(s.get("host"), dict)]


def note_sitting(checkpoint: str | Path, start_step: int, threads: int) -> dict[str, Any]:
    """Records that this process trains `checkpoint` from `start_step` on; returns its class."""
    cls = host_class(threads)
    kept = [s for s in sittings(checkpoint) if int(s.get("from_step", 0)) < start_step]
    atomic_write_json(Path(checkpoint) / HOST_FILE, [*kept, {"from_step": start_step, "host": cls}],
                      indent=1)  # fmt: skip
    return cls


def training_hosts(checkpoint: str | Path) -> list[dict[str, Any]] | list[str]:
    """The distinct classes that trained a checkpoint (in order), or `[unknown]`."""
    seen: dict[str, dict[str, Any]] = {}
    for sitting in sittings(checkpoint):
        seen.setdefault(str(sitting["host"].get("id")), sitting["host"])
    return list(seen.values()) or [UNKNOWN]


def host_summary(checkpoint: str | Path) -> dict[str, Any] | str:
    """The class that trained a checkpoint, `mixed` for several, `unknown` for none."""
    hosts = training_hosts(checkpoint)
    return hosts[0] if len(hosts) == 1 else "mixed"
