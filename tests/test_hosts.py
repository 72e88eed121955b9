"""The host in every run: host classes, the store's record of them, the grid's refusal to reuse
a training of another class silently, the table's flag on a Δ across classes, and a checkpoint's
identity that names no path."""

from __future__ import annotations

import io
import json
import shutil
import sqlite3
from pathlib import Path

from spec_checks import eval_args
from synthetic import NORMALIZATION, SyntheticWindows
from synthetic_store import fill_seeds, in_domain
from test_orchestration_fakes import GRID, FakeBackend, read_log, write_grid
from test_train import tiny_cfg

from bench.cli import main
from bench.core.host import KERNEL_FLAGS, UNKNOWN, host_class, host_id
from bench.orchestrate.scheduler import RunArgs, run
from bench.policies.specs import checkpoint_identity, legacy_checkpoint_identity, policy_identity
from bench.report.table import build_table
from bench.store import SCHEMA_VERSION, Store
from bench.training.trainer import fit

REPO = Path(__file__).resolve().parents[1]
PUBLISHED_V1 = REPO / "results" / "embedded-default" / "store.sqlite"


def other_host(**changes) -> dict:
    """This machine's class with some fields changed, as another machine would report it."""
    cls = {**host_class(1), **changes}
    cls["id"] = host_id(cls)
    return cls


def test_a_host_class_names_the_cpu_the_kernels_and_the_threads(monkeypatch) -> None:
    cls = host_class(1)
    assert {"vendor", "family", "model", "isa", "capability", "env", "threads", "torch", "mkl",
            "onednn", "id"} <= set(cls)  # fmt: skip
    assert set(cls["isa"]) <= set(KERNEL_FLAGS) and cls["threads"] == 1
    assert host_class(1)["id"] == cls["id"]  # stable
    assert host_class(2)["id"] != cls["id"]  # the thread count splits reductions otherwise
    monkeypatch.setenv("MKL_CBWR", "AVX2")
    moded = host_class(1)
    assert moded["env"] == {"MKL_CBWR": "AVX2"} and moded["id"] != cls["id"]
    assert host_id({**cls, "model_name": "another SKU"}) == cls["id"]  # shown, not compared


def test_a_version_1_store_is_read_as_it_is_and_upgraded_by_a_new_run(tmp_path: Path) -> None:
    copy = tmp_path / "store.sqlite"
    shutil.copyfile(PUBLISHED_V1, copy)
    before = copy.read_bytes()
    store = Store(tmp_path)
    assert store.run_hosts() == ({}, {})
    old = store.runs_df()["run_id"].iloc[0]
    assert store.run_info(old)["hosts"] == {"train": [UNKNOWN], "eval": [UNKNOWN]}
    store.close()
    assert copy.read_bytes() == before  # reading leaves a published store's file as it is
    assert main(["runs", "--results", str(tmp_path), "--json"]) == 0
    assert copy.read_bytes() == before

    store = Store(tmp_path)
    here = host_class(1)
    new = store.ensure_run("fresh", {"axis": "default"}, "ckpt", None, "s", "c",
                           hosts={"train": [here], "eval": here})  # fmt: skip
    con = sqlite3.connect(copy)
    assert con.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION == 2
    con.close()
    roles, classes = store.run_hosts()
    assert roles[old] == {"train": [UNKNOWN], "eval": [UNKNOWN]}  # not guessed
    assert roles[new] == {"train": [here["id"]], "eval": [here["id"]]}
    assert classes[here["id"]] == here
    store.close()


def tiny_checkpoint(folder: Path) -> Path:
    """A real checkpoint of a few steps on 64-px synthetic windows (the quick suite's size)."""
    return fit(tiny_cfg(steps=2, log_every=1), SyntheticWindows(n=8, size=64), folder,
               NORMALIZATION, progress=False)  # fmt: skip


def test_a_fresh_training_s_host_class_is_in_the_store_and_in_runs_json(
    tmp_path: Path, capsys, monkeypatch
) -> None:
    """The issue's bar: train, evaluate, and `runs --json` names where each happened."""
    checkpoint = tiny_checkpoint(tmp_path / "ckpt")
    cfg = tiny_cfg(steps=2, log_every=1)
    done = json.loads((checkpoint / "DONE").read_text())
    assert done["host"]["id"] == host_class(cfg.threads)["id"]
    monkeypatch.chdir(REPO)
    results = tmp_path / "results"
    assert main([*eval_args(str(checkpoint), results), "--no-progress"]) == 0
    capsys.readouterr()
    assert main(["runs", "--results", str(results), "--json"]) == 0
    (listed,) = json.loads(capsys.readouterr().out)
    assert [h["id"] for h in listed["hosts"]["train"]] == [host_class(cfg.threads)["id"]]
    assert [h["id"] for h in listed["hosts"]["eval"]] == [host_class(1)["id"]]
    assert listed["hosts"]["train"][0]["isa"] == host_class(1)["isa"]
    assert listed["train_host"].endswith(f"[{host_class(cfg.threads)['id']}]")
    assert main(["runs", "--results", str(results)]) == 0
    text = capsys.readouterr().out
    assert f"host {host_class(1)['id']}: " in text and "trained on" in text.splitlines()[0]


def test_a_checkpoint_keeps_its_identity_when_its_folder_moves(tmp_path: Path) -> None:
    """The issue's bar: the identity hashes weights and model config, never a path."""
    checkpoint = tiny_checkpoint(tmp_path / "a" / "ckpt")
    identity = policy_identity(str(checkpoint))
    legacy = legacy_checkpoint_identity(checkpoint)
    moved = tmp_path / "elsewhere" / "renamed"
    moved.parent.mkdir()
    shutil.move(str(checkpoint), moved)
    assert policy_identity(str(moved)) == identity
    config = json.loads((moved / "config.json").read_text())
    config["data"]["data_dir"] = "/another/machine/runs/data/quick_100ep-0123"  # trained there
    (moved / "config.json").write_text(json.dumps(config, indent=2))
    assert checkpoint_identity(moved) == identity
    assert legacy_checkpoint_identity(moved) != legacy  # the old rule followed the path
    other = tiny_checkpoint(tmp_path / "b")  # same weights, trained in another folder
    assert checkpoint_identity(other) == identity
    retrained = fit(tiny_cfg(steps=2, log_every=1, seed=1), SyntheticWindows(n=8, size=64),
                    tmp_path / "c", NORMALIZATION, progress=False)  # fmt: skip
    assert checkpoint_identity(retrained) != identity  # other weights: another policy


def _grid_run(tmp_path: Path, host: dict | None, **kw) -> tuple[str, list[str]]:
    """Runs the fake grid's default row; returns what it printed and the slots it trained."""
    grid = write_grid(tmp_path, GRID)
    log = tmp_path / "exec.log"
    log.unlink(missing_ok=True)
    out = io.StringIO()
    args = RunArgs(grid=grid, results=tmp_path / "results", work=tmp_path / "runs",
                   only=("default",), jobs=1, **kw)  # fmt: skip
    run(args, backend=FakeBackend(log=str(log), host=host), out=out)
    trained = [name for event, name in read_log(log) if event == "start"]
    return out.getvalue(), trained


def test_a_cached_training_of_another_host_class_is_not_reused_silently(tmp_path: Path) -> None:
    """The issue's bar: the plan says so before running and trains again here; it reuses the
    other class's training only when asked."""
    first, trained = _grid_run(tmp_path, other_host(vendor="GenuineIntel", family=6, model=143))
    assert {"teacher/jepa-mini", "cache/jepa-mini", "train/default/s0"} <= set(trained)
    here, trained = _grid_run(tmp_path, None)
    said = "train default s0: the same job made on another host class (GenuineIntel 6/143"
    assert said in here and "running it again on this host class (--reuse-other-hosts" in here
    assert here.index("another host class") < here.index("running")  # said before it runs
    assert {"teacher/jepa-mini", "cache/jepa-mini", "train/default/s0",
            "eval/default/s0"} <= set(trained)  # fmt: skip
    again, trained = _grid_run(tmp_path, None, dry_run=True)
    assert "another host class" not in again  # this class's own training is now cached
    reused, trained = _grid_run(tmp_path, other_host(threads=7), reuse_other_hosts=True)
    assert "reusing train default s0 made on another host class" in reused
    assert not [slot for slot in trained if slot.split("/")[0] in ("teacher", "cache", "train")]


def test_the_table_flags_a_delta_across_host_classes_and_guesses_no_unknown(
    tmp_path: Path,
) -> None:
    store = Store(tmp_path)
    rows = {"default": ("default", in_domain({0: (8, 10), 1: (7, 10)})),
            "states_16": ("state_capacity", in_domain({0: (6, 10), 1: (5, 10)})),
            "states_64": ("state_capacity", in_domain({0: (6, 10), 1: (5, 10)})),
            "teacher_none": ("teacher", in_domain({0: (6, 10), 1: (5, 10)}))}  # fmt: skip
    ids = fill_seeds(store, rows)
    here, there = host_class(1), other_host(vendor="GenuineIntel", family=6, model=143)
    where = {"default": here, "states_16": there, "states_64": here}  # teacher_none: unknown
    con = sqlite3.connect(tmp_path / "store.sqlite")
    configs = dict(con.execute("SELECT run_id, config_json FROM runs"))
    con.close()
    for (name, _seed), run_id in ids.items():
        if name in where:
            store.ensure_run(name, json.loads(configs[run_id]), "expert", None, "suite-s",
                             hosts={"train": where[name]})  # fmt: skip
    table = build_table(store)
    assert table.other_host == ["states_16"]
    (note,) = [n for n in table.notes if "different host classes" in n]
    assert f"states_16: trained on {there['id']}" in note
    assert f"default: trained on {here['id']}" in note
    from bench.report.output import write_table

    written = write_table(table, tmp_path / "out")
    assert "states_16 (other host)" in Path(written.markdown).read_text()
    store.close()


def test_provenance_lists_each_run_s_host_classes_and_the_artefact_hashes(tmp_path: Path) -> None:
    from test_publish import grid_results

    from bench.report.publish import publish

    results = grid_results(tmp_path)
    store = Store(results)
    here = host_class(1)
    run_id = next(r for r in store.runs_df()["run_id"] if store.run_info(r)["name"] == "default")
    info = store.run_info(run_id)
    store.ensure_run(info["name"], info["config"], info["policy"], info["suite_path"],
                     info["suite_hash"], hosts={"train": [here], "eval": here})  # fmt: skip
    store.close()
    work = tmp_path / "machine" / "runs"
    (work / "jobs").mkdir(parents=True)
    record = {"key": "k1", "kind": "train", "slot": "train/default/s0", "label": "train default s0",
              "inputs": {"host": here["id"]}, "output": str(work / "train" / "default_s0-k1"),
              "started_at": 1797500000.0, "finished_at": 1797500100.0, "wall_s": 100.0,
              "result": {"artifacts": {"weights": "a2532eb35cd976b4",
                                       "identity": "checkpoint:0123456789abcdef"}}}  # fmt: skip
    (work / "jobs" / "k1.json").write_text(json.dumps(record))
    out = tmp_path / "published"
    publish(results, out, work=work)
    prov = json.loads((out / "provenance.json").read_text())
    assert prov["hosts"][here["id"]]["isa"] == here["isa"]
    by_run = {r["run_id"]: r["hosts"] for r in prov["runs"]}
    assert by_run[run_id] == {"train": [here["id"]], "eval": [here["id"]]}
    assert {tuple(h["train"]) for r, h in by_run.items() if r != run_id} == {(UNKNOWN,)}
    assert prov["artifacts"][0]["hashes"]["checkpoint weights"] == "a2532eb35cd976b4"
    page = (out / "PROVENANCE.md").read_text()
    assert f"| `{here['id']}` | `{here['id']}` |" in page  # trained on, evaluated on
    assert "## Host classes" in page and f"| `{here['id']}` | {here['vendor']}" in page
    assert (f"| train/default/s0 | `k1` | {here['id']} | checkpoint weights | "
            "`a2532eb35cd976b4` |") in page  # fmt: skip
    assert str(tmp_path) not in page
