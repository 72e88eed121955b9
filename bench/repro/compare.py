"""Where a reproduction of a grid diverges: its artefacts and episodes beside another run's.

`perturbation-suite compare-artifacts A B` reads each side's artefact hashes (no paths:
bench.repro.artifacts) from whatever the folder holds: a published folder's provenance.json, a
grid work folder's job ledger (`jobs/*.json`; hashes a record lacks are computed from the files
when they are still there), and the episodes of a results store. It walks the stages in the
order the grid runs them (demonstrations, teacher, teacher cache, training, evaluation), slot by
slot (`collect`, `teacher/jepa-mini`, `cache/jepa-mini`, `train/default/s0`, ...), and names the
first artefact that differs: everything after it was made from different inputs, so only that
one says where the two runs parted.
"""

from __future__ import annotations

import json
import sqlite3
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bench.core.errors import UserError

STAGES = ("collect", "teacher", "cache", "train")
WHAT = {"collect": "demonstrations", "teacher": "teacher weights", "cache": "teacher cache",
        "train": "checkpoint weights"}  # fmt: skip


def ledger_artifacts(folder: Path, compute: bool = False) -> list[dict[str, Any]]:
    """The artefact hashes of every job a ledger folder (`WORK/jobs`) recorded, in stage
    order: slot, kind, key, host (class id or None), hashes and per-episode hashes. With
    `compute`, a record without hashes gets them from its output, if it is still there."""
    from bench.orchestrate.jobs import Ledger

    ledger, found = Ledger(folder), []
    for path in sorted(folder.glob("*.json")) if folder.is_dir() else []:
        record = ledger.get(path.stem)
        if not record or record.get("kind") not in STAGES:
            continue
        result = record.get("result", {})
        artifacts = result.get("artifacts") or (_from_files(record) if compute else None)
        if not artifacts:
            continue
        host = record.get("inputs", {}).get("host")
        if host is None and isinstance(result.get("host"), dict):
            host = result["host"].get("id")
        found.append({"slot": record["slot"], "kind": record["kind"], "key": record["key"],
                      "host": host, **_split(record["kind"], artifacts)})  # fmt: skip
    return sorted(found, key=lambda a: (STAGES.index(a["kind"]), a["slot"]))


def _split(kind: str, artifacts: dict[str, Any]) -> dict[str, Any]:
    """`hashes` (name -> hash) and `episodes` (key -> hash, stages that have them)."""
    if kind in ("collect", "cache"):
        return {"hashes": {WHAT[kind]: artifacts.get("digest")},
                "episodes": artifacts.get("episodes", {})}  # fmt: skip
    hashes = {WHAT[kind]: artifacts.get("weights")}
    if artifacts.get("identity"):
        hashes["policy identity"] = artifacts["identity"]
    return {"hashes": hashes, "episodes": {}}


def _from_files(record: dict[str, Any]) -> dict[str, Any] | None:
    """The hashes of a job recorded before jobs recorded them, from its output on disk."""
    from bench.core.digests import checkpoint_digest
    from bench.repro.artifacts import cache_digests, dataset_digests, teacher_digest

    kind, result = record["kind"], record.get("result", {})
    out = Path(record.get("output", ""))
    teacher = record.get("inputs", {}).get("teacher")
    if kind == "collect" and (out / "meta.json").is_file():
        return dataset_digests(out)
    if kind == "teacher" and teacher:
        weights = teacher_digest(out, teacher)
        return {"weights": weights} if weights else None
    if kind == "cache" and teacher:
        return cache_digests(out, teacher)
    if kind == "train" and result.get("checkpoint"):
        weights = checkpoint_digest(result["checkpoint"])
        return {"weights": weights} if weights else None
    return None


@dataclass
class Side:
    """What one folder (or a work folder and a results folder) says about a grid run."""

    name: str
    artifacts: dict[str, dict[str, Any]] = field(default_factory=dict)
    """slot -> artefact entry (ledger_artifacts' form)."""
    store: Path | None = None
    """The results store whose episodes are compared, if any."""

    @classmethod
    def load(cls, *folders: Path) -> Side:
        side = cls(" + ".join(str(f) for f in folders))
        for folder in folders:
            if not folder.is_dir():
                raise UserError(f"{folder}: no such folder")
            provenance = folder / "provenance.json"
            entries: list[dict[str, Any]] = []
            if provenance.is_file():
                entries = json.loads(provenance.read_text()).get("artifacts", [])
            entries += ledger_artifacts(folder / "jobs", compute=True)
            for entry in entries:
                side.artifacts.setdefault(entry["slot"], entry)
            if (folder / "store.sqlite").is_file() and side.store is None:
                side.store = folder / "store.sqlite"
        return side


@dataclass
class Comparison:
    """The verdict: lines to print, the first difference, and whether anything was compared."""

    lines: list[str] = field(default_factory=list)
    first: str | None = None
    compared: int = 0


def compare(
    a: Side, b: Side, rows: tuple[str, ...] = (), seeds: tuple[int, ...] = ()
) -> Comparison:
    """Sets the two sides' artefacts and episodes beside each other, stage by stage."""
    out = Comparison()
    slots = [s for s in a.artifacts if s in b.artifacts and _wanted(s, rows, seeds)]
    slots.sort(key=lambda s: (STAGES.index(a.artifacts[s]["kind"]), s))
    for slot in slots:
        _compare_slot(a.artifacts[slot], b.artifacts[slot], out)
    only = sorted(set(a.artifacts) ^ set(b.artifacts))
    if only:
        out.lines.append(f"recorded on one side only (not compared): {', '.join(only)}")
    if a.store is not None and b.store is not None:
        _compare_episodes(a.store, b.store, rows, seeds, out)
    if not out.compared:
        out.lines.append("nothing to compare: the two sides' artefacts and episodes do not "
                         "overlap (a folder published before artefact hashes were recorded has "
                         "none)")  # fmt: skip
    return out


def _wanted(slot: str, rows: tuple[str, ...], seeds: tuple[int, ...]) -> bool:
    parts = slot.split("/")
    if parts[0] != "train":
        return True
    return (not rows or parts[1] in rows) and (not seeds or parts[2] in {f"s{s}" for s in seeds})


def _compare_slot(x: dict[str, Any], y: dict[str, Any], out: Comparison) -> None:
    out.compared += 1
    hosts = "" if x.get("host") == y.get("host") else (
        f" (host classes {x.get('host') or 'unknown'} / {y.get('host') or 'unknown'})")
    differing = [n for n, h in x["hashes"].items() if n in y["hashes"] and y["hashes"][n] != h]
    if not differing:
        out.lines.append(f"same      {x['slot']}: {', '.join(x['hashes'])}{hosts}")
        return
    name = differing[0]
    detail = f"{x['hashes'][name]} / {y['hashes'][name]}"
    episodes = _episode_difference(x.get("episodes", {}), y.get("episodes", {}))
    line = f"DIFFERS   {x['slot']}: {name} {detail}{episodes}{hosts}"
    out.lines.append(line)
    if out.first is None:
        out.first = f"{x['slot']}: {name}{episodes}{hosts}"


def _episode_difference(x: dict[str, str], y: dict[str, str]) -> str:
    common = sorted(set(x) & set(y), key=_episode_order)
    differ = [k for k in common if x[k] != y[k]]
    if not differ:
        return ""
    return f"; {len(differ)} of {len(common)} episodes differ, the first {differ[0]}"


def _episode_order(key: str) -> tuple[str, int]:
    task, _, name = key.partition("/")
    digits = name.removeprefix("ep_")
    return task, int(digits) if digits.isdigit() else -1


def _compare_episodes(a: Path, b: Path, rows: tuple[str, ...], seeds: tuple[int, ...],
                      out: Comparison) -> None:  # fmt: skip
    """Per (row, seed) both stores hold: how many episodes have the same success and steps."""
    left, right = _runs(a), _runs(b)
    for key in sorted(set(left) & set(right), key=lambda k: (k[0], k[1] is None, k[1] or 0)):
        row, seed = key
        if (rows and row not in rows) or (seeds and seed not in seeds):
            continue
        x, y = _episodes(a, left[key]), _episodes(b, right[key])
        common = sorted(set(x) & set(y))
        if not common:
            continue
        out.compared += 1
        success = sum(x[k][0] == y[k][0] for k in common)
        both = sum(x[k] == y[k] for k in common)
        label = f"eval {row}" + ("" if seed is None else f" s{seed}")
        verdict = "same    " if both == len(common) else "DIFFERS "
        out.lines.append(f"{verdict}  {label}: {success} of {len(common)} episodes the same "
                         f"success, {both} the same success and steps")  # fmt: skip
        if both != len(common) and out.first is None:
            out.first = f"{label}: episodes ({len(common) - both} of {len(common)} differ)"


def _runs(store: Path) -> dict[tuple[str, int | None], str]:
    """(row, seed) -> the most recently updated run of each, from a store (read only)."""
    con = sqlite3.connect(f"file:{store}?mode=ro", uri=True)
    try:
        rows = con.execute("SELECT run_id, name, config_json FROM runs ORDER BY updated_at")
        found = {}
        for run_id, name, config in rows:
            parsed = json.loads(config)
            found[(parsed.get("row") or name, parsed.get("seed"))] = run_id
        return found
    finally:
        con.close()


def _episodes(store: Path, run_id: str) -> dict[tuple[str, str], tuple[Any, Any]]:
    con = sqlite3.connect(f"file:{store}?mode=ro", uri=True)
    try:
        rows = con.execute(
            "SELECT variant_id, arm, success, steps FROM episodes WHERE run_id = ?", (run_id,)
        )
        return {(v, arm): (success, steps) for v, arm, success, steps in rows}
    finally:
        con.close()
