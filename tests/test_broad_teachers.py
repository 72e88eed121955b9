"""Broad teachers: pretrained on a corpus, cached on demonstrations, their identity recorded and
chained into every job key that uses them."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from synthetic_episodes import write_dataset
from test_orchestrate import by_slot, graph_of
from test_orchestration_fakes import GRID

import bench.data.corpus_recipe as corpus_recipe
from bench.core.errors import UserError
from bench.teachers import TeacherCache, build_cache, train_teacher
from bench.teachers.registry import mini_dir
from bench.teachers.training import with_overrides

TINY = {"steps": 3, "batch_size": 4, "dim": 32, "depth": 1, "time_limit_s": None}
BROAD_GRID = GRID.replace("teacher: jepa-mini", "teacher: jepa-broad")


def write_corpus(root: Path) -> Path:
    """Synthetic episodes with a corpus's meta.json (what a broad teacher reads of a corpus)."""
    write_dataset(root, episodes_per_task=2, steps=20, seed=7)
    meta = json.loads((root / "meta.json").read_text())
    meta.update(kind="corpus", complete=True, profile="quick", recipe_hash="r" * 16,
                recipe={"frames": 10}, excluded_suite_hash="s" * 16, tasks=["A", "B"],
                frames={"total": 168}, dataset_hash="c" * 16)  # fmt: skip
    (root / "meta.json").write_text(json.dumps(meta))
    return root


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> tuple[Path, Path]:
    demos = write_dataset(tmp_path_factory.mktemp("demos"), episodes_per_task=2, steps=30)
    corpus = write_corpus(tmp_path_factory.mktemp("corpus"))
    return demos, corpus


@pytest.mark.parametrize("name", ["jepa-broad", "dino-broad"])
def test_broad_teacher_pretrains_on_a_corpus_and_records_it(data, name: str) -> None:
    demos, corpus = data
    out = train_teacher(name, corpus, out=mini_dir(corpus, name),
                        args=with_overrides("quick", **TINY), progress=False)  # fmt: skip
    info = json.loads((out / "config.json").read_text())["training"]
    assert info["corpus"]["corpus_hash"] == "c" * 16 and info["corpus"]["recipe_hash"] == "r" * 16
    with pytest.raises(UserError, match="pretrained on a corpus, not on demonstrations"):
        train_teacher(name, demos, args=with_overrides("quick", **TINY), progress=False)


def test_broad_cache_names_its_corpus_and_goes_stale_with_the_weights(data) -> None:
    demos, corpus = data
    name = "jepa-broad"
    with pytest.raises(UserError, match="--corpus CORPUS"):
        build_cache(name, demos, progress=False)
    weights = train_teacher(name, corpus, out=mini_dir(corpus, name),
                            args=with_overrides("quick", **TINY), progress=False)  # fmt: skip
    root = build_cache(name, demos, progress=False, corpus=corpus)
    manifest = json.loads((root / "manifest.json").read_text())
    assert manifest["teacher_source"]["corpus_hash"] == "c" * 16
    assert Path(manifest["weights"]) == weights.resolve()
    cache = TeacherCache.open(demos, name)  # no corpus needed to read it
    assert cache.dim == 32 and np.isfinite(cache.field(cache.keys[0])).all()
    train_teacher(name, corpus, out=weights, args=with_overrides("quick", **{**TINY, "seed": 1}),
                  progress=False)  # fmt: skip
    with pytest.raises(UserError, match="stale"):
        TeacherCache.open(demos, name)


def test_the_corpus_recipe_is_chained_into_every_key_that_uses_a_broad_teacher(
    tmp_path: Path, monkeypatch
) -> None:
    graph = graph_of(tmp_path, BROAD_GRID)
    jobs = {job.slot: job for job in graph.jobs.values()}
    corpus, teacher, cache = jobs["corpus"], jobs["teacher/jepa-broad"], jobs["cache/jepa-broad"]
    assert corpus.inputs["recipe_hash"] == corpus_recipe.recipe_for("quick").hash()
    assert teacher.inputs["corpus"] == corpus.key and teacher.deps == (corpus.key,)
    assert teacher.params["data_dir"] == corpus.output
    assert cache.inputs["teacher_job"] == teacher.key and cache.params["corpus"] == corpus.output
    assert set(cache.deps) == {jobs["collect"].key, teacher.key}
    assert jobs["train/default/s0"].inputs["cache"] == cache.key
    before = by_slot(graph)
    bigger = replace(corpus_recipe.RECIPES["quick"], frames=70_000)
    monkeypatch.setitem(corpus_recipe.RECIPES, "quick", bigger)
    after = by_slot(graph_of(tmp_path, BROAD_GRID))
    for slot in ("corpus", "teacher/jepa-broad", "cache/jepa-broad", "train/default/s0",
                 "eval/default/s0"):  # fmt: skip
        assert after[slot] != before[slot], slot
    for slot in ("collect", "train/teacher_none/s0", "eval/teacher_none/s0"):
        assert after[slot] == before[slot], slot
    assert "corpus" not in by_slot(graph_of(tmp_path))  # no broad teacher, no corpus


def test_shipped_broad_teacher_grid_plans_the_report_teacher_rows(tmp_path: Path) -> None:
    """The broad default, teacher none, the broad DINOv2 stand-in and the own-demo default on
    suites/quick_push.yaml, six seeds each at quick, planned with the harness's own backend; the
    table's verdicts read the default as the report's V-JEPA 2 default."""
    from bench.orchestrate.grid import load_grid
    from bench.orchestrate.jobs import Layout, PlanSettings, build_graph
    from bench.orchestrate.runners import HarnessBackend
    from bench.report.reference import published_row_name

    repo = Path(__file__).resolve().parents[1]
    grid = load_grid(repo / "suites" / "ablations" / "broad_teachers.yaml")
    rows = {r.name: r for r in grid.selected_rows("quick")}
    assert set(rows) == {"default", "teacher_none", "teacher_dino-broad", "teacher_jepa-mini"}
    assert rows["default"].teacher == "jepa-broad" and len(grid.seeds_for("quick")) == 6
    assert {r.name: r.config for r in rows.values() if r.name != "default"} == {
        name: {**rows["default"].config, "teacher": teacher}
        for name, teacher in (("teacher_none", "none"), ("teacher_dino-broad", "dino-broad"),
                              ("teacher_jepa-mini", "jepa-mini"))}  # fmt: skip
    assert Path(grid.suite).name == "quick_push.yaml"
    reported = {name: row.report_row or published_row_name(name) for name, row in rows.items()}
    assert reported == {"default": "default", "teacher_none": "teacher_none",
                        "teacher_dino-broad": "teacher_dinov2",
                        "teacher_jepa-mini": "default"}  # fmt: skip
    layout = Layout(tmp_path / "w", tmp_path / "r")
    graph = build_graph(PlanSettings(grid, "quick", repo / grid.suite, layout), HarnessBackend())
    kinds = [job.kind for job in graph.jobs.values()]
    assert kinds.count("corpus") == 1 and kinds.count("teacher") == 3
    assert kinds.count("train") == 24 and kinds.count("eval") == 24
    evals = [job for job in graph.jobs.values() if job.kind == "eval"]
    assert {job.params["config"]["teacher"] for job in evals} == {
        "jepa-broad", "none", "dino-broad", "jepa-mini"}  # fmt: skip
