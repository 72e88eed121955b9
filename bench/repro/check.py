"""`perturbation-suite repro-check`: does this host train the reference job to the weights the
repository records?

The repository keeps, per numeric mode (bench.core.host.MODES: `native`, the kernels the CPU
selects; `avx2`, every library held to AVX2), the weight hash the reference job
(bench.repro.reference) gave on each host class it was run on, and the code it ran
(`code`: the source hash of the training code and the reference job). A check trains the job,
hashes its weights and compares:

- with the hash of its own host class: they must match (a training is deterministic on one
  class); a mismatch there is a bug, or an entry recorded for other training code (said so:
  re-record after a change of what training computes);
- with the hashes of other classes in the same mode: a match says the mode carries the weights
  across those two classes, a mismatch that it does not.

A numeric mode is a set of environment variables that the libraries read when they load, so a
check in another mode than the current environment's runs in a child process with them set.
"""

from __future__ import annotations

import datetime as dt
import json
import os
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bench.core.errors import UserError
from bench.core.files import atomic_write_text
from bench.core.host import MODES, NUMERIC_ENV, host_label, mode_of
from bench.core.paths import REPO, SUITES_DIR

RECORD = SUITES_DIR / "reference" / "repro_check.json"
# The code whose edits change the reference weights: the training code (the same patterns as
# the orchestrator's train jobs) and the reference job itself.
CODE = ("bench/core", "bench/data", "bench/training", "models", "bench/repro/reference.py")
EXIT_MISMATCH = 1
EXIT_UNRECORDED = 4


def code_hash() -> str:
    from bench.core.versions import source_hash

    return source_hash(REPO, CODE)


@dataclass
class Verdict:
    """What a check found: its own figures and the comparisons with the recorded hashes."""

    result: dict[str, Any]
    mode: str
    code: str
    same_class: bool | None = None
    """Whether the weights match the hash recorded on this host class (None: none recorded)."""
    same_class_entry: dict[str, Any] | None = None
    others: list[tuple[dict[str, Any], bool]] = field(default_factory=list)
    """(recorded entry of another class in this mode, whether it matches)."""

    def _when(self, entry: dict[str, Any]) -> str:
        """`(2026-12-25, commit abc)`, and a warning when the entry is of other training code:
        a mismatch may then be the code's (re-record after a change of what training computes)."""
        when = f"({entry.get('recorded', '?')}, commit {entry.get('commit', '?')}"
        if entry.get("code") != self.code:
            when += f"; other training code {entry.get('code')}, this is {self.code}"
        return when + ")"

    @property
    def exit_code(self) -> int:
        if self.same_class is False or (self.same_class is None and self.others
                                        and not any(m for _, m in self.others)):  # fmt: skip
            return EXIT_MISMATCH
        return 0 if self.same_class or self.others else EXIT_UNRECORDED

    def lines(self) -> list[str]:
        r, host = self.result, self.result["host"]
        out = [
            f"repro-check: reference job ({r['steps']} steps of the `quick` ARPS default on "
            f"synthetic windows, seed 0, {r['threads']} thread(s)), numeric mode {self.mode}",
            f"host class: {host_label(host)} [{host['id']}]",
            f"weights {r['weights']} (initial weights {r['initial']}), loss {r['loss']}, "
            f"{r['seconds']:.1f} s of training ({r['cpu_seconds']:.1f} s CPU, "
            f"{1000 * r['cpu_seconds'] / r['steps']:.0f} ms CPU a step)",
        ]
        if self.same_class is not None and self.same_class_entry is not None:
            word = "match" if self.same_class else "MISMATCH"
            out.append(f"{word}: the hash recorded on this host class "
                       f"{self._when(self.same_class_entry)}")  # fmt: skip
        for entry, matches in self.others:
            word = "match" if matches else "mismatch"
            out.append(f"{word}: {entry['weights']} recorded on host class "
                       f"{host_label(entry['host'])} [{entry['host']['id']}] "
                       f"{self._when(entry)}")  # fmt: skip
        verdict = {0: "match", EXIT_MISMATCH: "MISMATCH", EXIT_UNRECORDED: "no recorded hash"}
        out.append(f"repro-check: {verdict[self.exit_code]} (mode {self.mode}, host class "
                   f"{host['id']})")  # fmt: skip
        if self.exit_code == EXIT_UNRECORDED:
            out.append(f"record this host's hash with `perturbation-suite repro-check --mode "
                       f"{self.mode} --record`")  # fmt: skip
        return out


def load_record(path: Path = RECORD) -> list[dict[str, Any]]:
    if not path.is_file():
        return []
    try:
        entries = json.loads(path.read_text())["hashes"]
    except (ValueError, KeyError, TypeError) as err:
        raise UserError(f"{path}: expected JSON with a `hashes` list ({err})") from None
    return [e for e in entries if isinstance(e, dict)]


def judge(result: dict[str, Any], entries: list[dict[str, Any]], code: str) -> Verdict:
    """Compares a check's weights with the recorded entries of its mode and steps: per host
    class the entry of this training code, else its latest of other code (said so)."""
    mode = mode_of(result["host"].get("env") or {})
    verdict = Verdict(result, mode, code)
    best: dict[str, dict[str, Any]] = {}
    for entry in entries:
        if entry.get("mode") != mode or entry.get("steps") != result["steps"]:
            continue
        host = str(entry.get("host", {}).get("id"))
        if host not in best or best[host].get("code") != code:
            best[host] = entry  # this code's entry wins; else the last recorded
    for host, entry in best.items():
        matches = entry.get("weights") == result["weights"]
        if host == result["host"]["id"]:
            verdict.same_class, verdict.same_class_entry = matches, entry
        else:
            verdict.others.append((entry, matches))
    return verdict


def record(result: dict[str, Any], code: str, path: Path = RECORD) -> Path:
    """Writes this check's hash as its host class's entry for its mode, steps and code."""
    from bench.core.versions import checkout_version

    host = result["host"]
    mode = mode_of(host.get("env") or {})
    entry = {
        "mode": mode, "steps": result["steps"], "code": code, "weights": result["weights"],
        "initial": result["initial"], "loss": result["loss"], "host": host,
        "recorded": dt.date.today().isoformat(), "commit": checkout_version(),
    }  # fmt: skip
    kept = [e for e in load_record(path) if not (
        e.get("mode") == mode and e.get("steps") == result["steps"] and e.get("code") == code
        and e.get("host", {}).get("id") == host["id"])]  # fmt: skip
    data = {"about": "Weight hashes of `perturbation-suite repro-check`'s reference job, per "
                     "numeric mode and host class (bench/repro/check.py).",
            "hashes": [*kept, entry]}  # fmt: skip
    atomic_write_text(path, json.dumps(data, indent=1) + "\n")
    return path


def mode_environment(mode: str) -> dict[str, str]:
    """This process's environment with exactly the mode's numeric variables set."""
    if mode not in MODES:
        raise UserError(f"--mode {mode}: expected one of {', '.join(MODES)}")
    env = {k: v for k, v in os.environ.items() if k not in NUMERIC_ENV}
    return {**env, **MODES[mode]}


def in_mode(mode: str) -> bool:
    """Whether this process already runs in `mode` (its numeric variables are the mode's)."""
    current = {k: os.environ[k] for k in NUMERIC_ENV if os.environ.get(k)}
    return mode_of(current) == mode


def run_in_child(mode: str, argv: list[str]) -> int:
    """Runs `repro-check ARGV` again in a child process with the mode's variables set (the
    libraries read them when torch loads, so this process cannot change its own)."""
    cmd = [sys.executable, "-m", "bench.cli", "repro-check", *argv]
    env = mode_environment(mode)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(REPO), env.get("PYTHONPATH")]))
    return subprocess.run(cmd, env=env, check=False).returncode
