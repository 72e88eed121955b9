"""A results store made fit to commit: the episodes of a grid run, its table and figures, and a
page saying where they came from, in one folder that `table --results FOLDER` reads on a fresh
clone without training anything.

What is copied: the store (a consistent snapshot through SQLite's backup API, so a grid may still
be writing to the source; one file, its write-ahead log checkpointed into it on close) and the
grid's manifest (grid.json), and each trained run's `metrics.jsonl` (small: the training curves,
`curves/`) while its checkpoint is still on this machine. Checkpoints, demonstrations and logs
are not: they are large and a table never reads them. Paths of the machine that ran the grid
are rewritten relative to the checkout (`suites/...`) and to the grid's work folder
(`runs/...`), which is where the same `perturbation-suite run` command puts them by default.

Beside them, PROVENANCE.md and provenance.json: the command, the commits that trained and
evaluated each run, seeds and valid episodes per run, the host classes each run was trained and
evaluated on, which of the grid's jobs had finished, every job's wall time, the content hashes
of every job's artefacts (demonstrations per episode, teacher weights, teacher cache, checkpoint
weights: `perturbation-suite compare-artifacts` sets a reproduction's beside them), and the
machine that published.
"""

from __future__ import annotations

import datetime as dt
import json
import os
import platform
import sqlite3
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bench import store_hosts
from bench.core.errors import UserError
from bench.core.files import atomic_write_text
from bench.core.versions import package_versions
from bench.orchestrate.scheduler import portable
from bench.report.curves import CURVES_DIR, FIGURE, copy_curves

STORE_FILE = "store.sqlite"
MANIFEST_FILE = "grid.json"
LIBRARIES = ("torch", "mani-skill", "sapien", "numpy")
FINISHED = ("done", "cached")  # manifest states of an evaluation whose episodes are in the store


@dataclass(frozen=True)
class Published:
    """What `publish` wrote, and how complete the grid was."""

    out: Path
    runs: int
    episodes: int
    evaluations_done: int
    """Evaluations of the grid's manifest that had finished."""
    evaluations_planned: int
    files: tuple[Path, ...]


def snapshot_store(source: Path, target: Path) -> None:
    """Copies the store consistently (a grid may be writing to it), rewrites its paths, and
    leaves one self-contained file; the target appears whole or not at all."""
    partial = target.with_name(target.name + ".partial")
    partial.unlink(missing_ok=True)
    src = sqlite3.connect(f"file:{source}?mode=ro", uri=True)
    dst = sqlite3.connect(partial)
    try:
        src.backup(dst)
        # WAL, as the store sets on every open: a later reader (`table`) then leaves the file's
        # bytes as they are, so a committed copy stays unmodified in its checkout.
        dst.execute("PRAGMA journal_mode=WAL")
        rows = dst.execute("SELECT run_id, suite_path, policy FROM runs").fetchall()
        for run_id, suite_path, policy in rows:
            policy = portable(policy) if policy and os.path.isabs(policy) else policy  # a path
            dst.execute("UPDATE runs SET suite_path = ?, policy = ? WHERE run_id = ?",
                        (portable(suite_path), policy, run_id))  # fmt: skip
        dst.commit()
    finally:
        src.close()
        dst.close()
    os.replace(partial, target)


def run_summaries(store: Path) -> list[dict[str, Any]]:
    """One entry per run of the (published) store: name, seed, commit, status, and its valid
    episodes in-domain, perturbed and on the clean arm, with errors apart."""
    # Not `mode=ro`: a read-only connection to a WAL database leaves its -wal and -shm files
    # behind, and this folder is meant to hold one file. This connection only reads.
    con = sqlite3.connect(store)
    try:
        runs = con.execute(
            "SELECT run_id, name, config_json, code_version, status, created_at, updated_at "
            "FROM runs ORDER BY name, created_at"
        ).fetchall()
        counts = con.execute(
            "SELECT run_id, category = 'in_domain', arm, COUNT(success), SUM(success), "
            "COUNT(*) - COUNT(success) FROM episodes GROUP BY 1, 2, 3"
        ).fetchall()
        roles, classes = store_hosts.read(con)
    finally:
        con.close()
    tally: dict[str, dict[str, Any]] = {}
    for run_id, in_domain, arm, valid, successes, errors in counts:
        part = "in_domain" if in_domain else arm
        entry = tally.setdefault(run_id, {"errors": 0})
        entry[part] = {"valid": valid, "successes": int(successes or 0)}
        entry["errors"] += errors
    out = []
    for run_id, name, config_json, commit, status, created, updated in runs:
        config = json.loads(config_json)
        hosts = {r: store_hosts.role_hosts(roles, run_id, r) for r in store_hosts.ROLES}
        out.append({
            "run_id": run_id, "name": name, "seed": config.get("seed"), "commit": commit,
            "status": status, "created_at": created, "updated_at": updated,
            "episodes": tally.get(run_id, {"errors": 0}), "policy": config.get("policy"),
            "hosts": hosts,
        })  # fmt: skip
    return out


def host_classes(store: Path) -> dict[str, Any]:
    """Every host class the (published) store names, by id."""
    con = sqlite3.connect(store)
    try:
        return store_hosts.read(con)[1]
    finally:
        con.close()


def job_times(*ledgers: Path) -> list[dict[str, Any]]:
    """Every recorded job of the given ledger folders (a grid's work and results `jobs/`), in
    the order they started: label, kind, start, finish and wall time."""
    from bench.orchestrate.jobs import Ledger

    jobs = []
    for folder in ledgers:
        ledger = Ledger(folder)
        for path in sorted(folder.glob("*.json")) if folder.is_dir() else []:
            record = ledger.get(path.stem)
            if record is None:
                continue  # a torn record: the grid treats it as not recorded, and so do we
            jobs.append({
                "label": record.get("label"), "kind": record.get("kind"),
                "started": _iso(record.get("started_at")),
                "finished": _iso(record.get("finished_at")), "wall_s": record.get("wall_s"),
                "started_at": record.get("started_at"),
            })  # fmt: skip
    jobs.sort(key=lambda j: j.pop("started_at") or 0.0)
    return jobs


def job_span(jobs: list[dict[str, Any]]) -> dict[str, Any]:
    """From the first job's start to the last one's finish (pauses between sittings included),
    and the sum of the jobs' own wall times."""
    starts = [j["started"] for j in jobs if j["started"]]
    ends = [j["finished"] for j in jobs if j["finished"]]
    span = None
    if starts and ends:
        first, last = dt.datetime.fromisoformat(min(starts)), dt.datetime.fromisoformat(max(ends))
        span = (last - first).total_seconds()
    return {"first_start": min(starts, default=None), "last_finish": max(ends, default=None),
            "span_s": span, "job_sum_s": sum(j["wall_s"] or 0.0 for j in jobs)}  # fmt: skip


def _iso(stamp: float | None) -> str | None:
    if stamp is None:
        return None
    return dt.datetime.fromtimestamp(stamp, dt.UTC).isoformat(timespec="seconds")


def machine() -> dict[str, Any]:
    """The machine this runs on: CPU model, cores, memory, OS, Python and library versions."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    memory = None
    try:
        memory = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30
    except (ValueError, OSError, AttributeError):
        pass
    return {
        "cpu": cpu, "cores": os.cpu_count(),
        "memory_gib": round(memory, 1) if memory else None, "os": platform.platform(),
        "python": platform.python_version(), "libraries": package_versions(LIBRARIES),
    }  # fmt: skip


def read_manifest(results: Path) -> dict[str, Any]:
    path = results / MANIFEST_FILE
    if not path.is_file():
        raise UserError(f"{path}: no grid manifest (publish takes the results folder of a "
                        "`perturbation-suite run`)")  # fmt: skip
    try:
        manifest = json.loads(path.read_text())
    except ValueError as err:
        raise UserError(f"{path}: not valid JSON ({err})") from None
    if not isinstance(manifest.get("rows"), list):
        raise UserError(f"{path}: field 'rows': expected a list of the grid's jobs")
    return manifest


def portable_manifest(manifest: dict[str, Any]) -> dict[str, Any]:
    return {**manifest, "grid": portable(manifest.get("grid")),
            "suite": portable(manifest.get("suite"))}  # fmt: skip


def default_command(manifest: dict[str, Any]) -> str:
    grid, suite = manifest.get("grid"), manifest.get("suite")
    return (f"perturbation-suite run {grid} --profile {manifest.get('profile')} "
            f"--suite {suite}")  # fmt: skip


def publish(
    results: str | os.PathLike[str],
    out: str | os.PathLike[str],
    work: str | os.PathLike[str] | None = None,
    command: str | None = None,
    note: str = "",
) -> Published:
    """Writes OUT/{store.sqlite, grid.json, provenance.json, PROVENANCE.md} from a grid's
    results folder (and its work folder, for the training jobs' times)."""
    results, out = Path(results), Path(out)
    if not (results / STORE_FILE).is_file():
        raise UserError(f"{results / STORE_FILE}: no results store to publish")
    if out.resolve() == results.resolve():
        raise UserError(f"--out {out}: expected a folder other than --results")
    manifest = portable_manifest(read_manifest(results))
    out.mkdir(parents=True, exist_ok=True)
    snapshot_store(results / STORE_FILE, out / STORE_FILE)
    atomic_write_text(out / MANIFEST_FILE, json.dumps(manifest, indent=1, sort_keys=True))
    curves = copy_curves(results, out)
    ledgers = [results / "jobs"] + ([Path(work) / "jobs"] if work else [])
    rows = manifest["rows"]
    jobs = job_times(*ledgers)
    provenance = {
        "published_at": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "command": command or default_command(manifest), "grid": manifest.get("grid"),
        "profile": manifest.get("profile"), "suite": manifest.get("suite"), "note": note,
        "evaluations_done": sum(r.get("state") in FINISHED for r in rows),
        "evaluations_planned": len(rows), "grid_rows": rows,
        "runs": run_summaries(out / STORE_FILE), "hosts": host_classes(out / STORE_FILE),
        "artifacts": job_artifacts(*ledgers), "jobs": jobs, "job_span": job_span(jobs),
        "machine": machine(), "curves": [f"{CURVES_DIR}/{c.name}" for c in curves],
    }  # fmt: skip
    atomic_write_text(out / "provenance.json", json.dumps(provenance, indent=1))
    atomic_write_text(out / "PROVENANCE.md", provenance_markdown(provenance))
    episodes = sum(
        part["valid"] for run in provenance["runs"] for key, part in run["episodes"].items()
        if key != "errors"
    )  # fmt: skip
    names = (STORE_FILE, MANIFEST_FILE, "provenance.json", "PROVENANCE.md")
    files = tuple(out / f for f in names) + tuple(curves)
    return Published(out, len(provenance["runs"]), episodes, provenance["evaluations_done"],
                      provenance["evaluations_planned"], files)  # fmt: skip


def provenance_markdown(p: dict[str, Any]) -> str:
    """PROVENANCE.md: the provenance as a page a reader opens beside the table."""
    m = p["machine"]
    libs = ", ".join(f"{k} {v}" for k, v in m["libraries"].items())
    commits = sorted({run["commit"] for run in p["runs"] if run["commit"]})
    lines = [
        "# Provenance",
        "",
        f"- **Command:** `{p['command']}`",
        f"- **Grid / profile / suite:** `{p['grid']}` / `{p['profile']}` / `{p['suite']}`",
        f"- **Commits of the runs:** {', '.join(f'`{c}`' for c in commits) or 'unknown'}",
        f"- **Evaluations finished:** {p['evaluations_done']} of {p['evaluations_planned']} "
        "planned by the grid",
        f"- **Machine:** {m['cpu']}, {m['cores']} cores, {m['memory_gib']} GiB, {m['os']}; "
        f"Python {m['python']}; {libs}",
        f"- **Published:** {p['published_at']}",
        f"- **Wall time:** {_duration(p['job_span']['span_s'])} from the first job's start "
        f"({p['job_span']['first_start']}) to the last one's finish, pauses between sittings "
        f"included; the jobs' own times sum to {_duration(p['job_span']['job_sum_s'])}",
        "- **Reproduce the table:** `perturbation-suite table --results <this folder>`",
        _curves_line(p.get("curves", [])),
    ]
    if p["note"]:
        lines += ["", p["note"]]
    lines += ["", "## Runs: valid episodes (successes) per arm", "",
              "| row | seed | commit | status | in-domain | perturbed | clean twins | errors | "
              "trained on | evaluated on |",
              "|---|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for run in p["runs"]:
        e = run["episodes"]
        cells = [_count(e.get(part)) for part in ("in_domain", "perturbed", "clean")]
        seed = "-" if run["seed"] is None else run["seed"]
        hosts = run.get("hosts", {})
        lines.append(f"| {run['name']} | {seed} | {run['commit']} | {run['status']} | "
                     f"{' | '.join(cells)} | {e['errors']} | {_hosts(hosts.get('train'))} | "
                     f"{_hosts(hosts.get('eval'))} |")  # fmt: skip
    lines += host_lines(p.get("hosts", {})) + artifact_lines(p.get("artifacts", []))
    missing = [r for r in p["grid_rows"] if r.get("state") not in FINISHED]
    if missing:
        lines += ["", "## Planned, not finished", ""]
        lines += [f"- {r['name']}" + ("" if r["seed"] is None else f" seed {r['seed']}")
                  + f": {r.get('state') or 'not started'}" for r in missing]  # fmt: skip
    lines += ["", "## Job wall times", "", "| job | started (UTC) | wall |", "|---|---|---|"]
    lines += [f"| {j['label']} | {j['started']} | {_duration(j['wall_s'])} |" for j in p["jobs"]]
    return "\n".join(lines) + "\n"


def _hosts(ids: list[str] | None) -> str:
    from bench.core.host import UNKNOWN, UNTRAINED

    ids = ids or [UNKNOWN]
    return "-" if ids == [UNTRAINED] else ", ".join(f"`{h}`" if h != UNKNOWN else h for h in ids)


def host_lines(classes: dict[str, Any]) -> list[str]:
    """The `## Host classes` section: each class the runs name, in words and in full."""
    from bench.core.host import host_label

    lines = ["", "## Host classes", ""]
    if not classes:
        return lines + ["No run records its host class (the store was written before host "
                        "classes were recorded): every run's host is unknown."]  # fmt: skip
    lines += ["| id | class | CPU | kernel flags | mode | threads | torch / MKL / oneDNN |",
              "|---|---|---|---|---|---|---|"]  # fmt: skip
    for host_id, c in sorted(classes.items()):
        env = ", ".join(f"{k}={v}" for k, v in sorted((c.get("env") or {}).items())) or "native"
        lines.append(
            f"| `{host_id}` | {host_label(c)} | {c.get('vendor')} {c.get('model_name')} (family "
            f"{c.get('family')}, model {c.get('model')}) | {' '.join(c.get('isa', []))} "
            f"({c.get('capability')}) | {env} | {c.get('threads')} | {c.get('torch')} / "
            f"{c.get('mkl')} / {c.get('onednn')} |"
        )
    return lines


def job_artifacts(*ledgers: Path) -> list[dict[str, Any]]:
    """The recorded artefact hashes of every job of the ledgers (bench.repro.artifacts), in
    stage order: slot, kind, key, host class id and the hashes."""
    from bench.repro.compare import ledger_artifacts

    found = []
    for folder in ledgers:
        found += ledger_artifacts(folder)
    return found


def artifact_lines(artifacts: list[dict[str, Any]]) -> list[str]:
    """The `## Artefacts` section: each job's content hashes (per-episode hashes in
    provenance.json)."""
    lines = ["", "## Artefacts: content hashes (no paths)", ""]
    if not artifacts:
        return lines + ["No job recorded artefact hashes (published before they were, or "
                        "without --work)."]  # fmt: skip
    lines += ["| job | key | host | artefact | hash |", "|---|---|---|---|---|"]
    for a in artifacts:
        for name, value in a["hashes"].items():
            lines.append(f"| {a['slot']} | `{a['key']}` | {a.get('host') or 'unknown'} | {name} "
                         f"| `{value}` |")  # fmt: skip
    return lines


def _curves_line(curves: list[str]) -> str:
    if not curves:
        return ("- **Training curves:** none (no trained run's checkpoint, with its metrics.jsonl, "
                "was on the machine that published)")  # fmt: skip
    return (f"- **Training curves:** [{FIGURE}]({FIGURE}), each row's action and video loss per "
            f"seed, drawn by `table` from the {len(curves)} runs' metrics.jsonl in "
            f"[{CURVES_DIR}/]({CURVES_DIR}/)")  # fmt: skip


def _count(part: dict[str, int] | None) -> str:
    return "0" if not part else f"{part['valid']} ({part['successes']})"


def _duration(seconds: float | None) -> str:
    if seconds is None:
        return "?"
    minutes, secs = divmod(int(round(seconds)), 60)
    hours, minutes = divmod(minutes, 60)
    return f"{hours} h {minutes:02d} min" if hours else f"{minutes} min {secs:02d} s"
