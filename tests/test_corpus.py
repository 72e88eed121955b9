"""The pretraining corpus: no episode of the evaluated task, no value of a test level, resumes."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
import yaml

from bench.data.corpus import collect_corpus, corpus_tasks, load_corpus
from bench.data.corpus_recipe import (
    CHOICES,
    FACTORS,
    FREE,
    PARAMS,
    CorpusRecipe,
    allowed_choices,
    allowed_intervals,
    exclusion_of,
    recipe_for,
    violations,
)
from bench.suite import load_suite

ROOT = Path(__file__).resolve().parents[1]
SUITE = ROOT / "suites" / "quick_push.yaml"
SIGNED = {"azimuth_deg", "yaw_deg", "pitch_deg"}  # the suite draws their sign per variant
# A corpus small enough for a test: 4 steps an episode, a handful of episodes.
TINY = CorpusRecipe(frames=24, max_steps=3, explore_steps=3)


def level_values(suite_path: Path) -> dict[tuple[str, str], set]:
    """Every value the suite's levels state, read from the YAML file itself (not through the
    corpus code), with the resolver's defaults for what a level leaves out."""
    raw = yaml.safe_load(suite_path.read_text())
    defaults = {("light", "fill"): 0.5, ("light", "shadows"): True}
    out: dict[tuple[str, str], set] = {}
    for category, spec in raw["categories"].items():
        for level in spec["levels"]:
            for name, value in level.items():
                if name != "level" and not isinstance(value, list):  # noise kinds
                    out.setdefault((category, name), set()).add(value)
        for key, value in defaults.items():
            if key[0] == category and not any(key[1] in lv for lv in spec["levels"]):
                out.setdefault(key, set()).add(value)
    return out


@pytest.fixture(scope="module")
def exclusion():
    return exclusion_of(load_suite(SUITE), recipe_for("quick"))


def test_the_corpus_tasks_are_the_seven_others() -> None:
    tasks = corpus_tasks(load_suite(SUITE))
    assert len(tasks) == 7 and "PushCube-v1" not in tasks


def test_recipe_ranges_keep_clear_of_every_level_of_the_suite(exclusion) -> None:
    levels = level_values(SUITE)
    numbers = [(c, n) for c, params in PARAMS.items() for n in params]
    for key in numbers:
        margin = exclusion.margins[key]
        assert margin > 0, key
        values = {abs(v) if key[1] in SIGNED else v for v in levels.get(key, ())}
        pieces = allowed_intervals(exclusion, key)
        assert pieces, key
        for lo, hi in pieces:
            for v in values:
                assert hi <= v - margin + 1e-9 or lo >= v + margin - 1e-9, (key, (lo, hi), v)
    # every number a level states is a sampled (or fixed) number of the corpus, or free
    stated = {k for k in levels if k[0] in FACTORS and not isinstance(next(iter(levels[k])),
                                                                      str | bool)}
    assert stated <= set(numbers) | set(FREE), stated - set(numbers)
    for key in CHOICES:
        assert not set(allowed_choices(exclusion, key)) & levels[key], key
    assert ("light", "shadows") in FREE and levels[("light", "shadows")] == {True, False}


def test_violations_name_what_coincides_with_the_suite(exclusion) -> None:
    record = {
        "index": 3, "task": "PushCube-v1", "seed": 5, "source": "expert",
        "scene": {"camera": {"azimuth_deg": -20.0}, "background": {"table_texture": "stripes"},
                  "layout": {"distractors": 2}},
    }  # fmt: skip
    found = " | ".join(violations(record, exclusion))
    assert "task PushCube-v1 is evaluated" in found
    assert "evaluation seed" in found  # seed 5 is an in-domain seed of the suite
    assert "camera.azimuth_deg" in found and "table_texture" in found and "distractors" in found
    clean = {**record, "task": "PickCube-v1", "seed": 3_000_003,
             "scene": {"camera": {"azimuth_deg": -31.0}, "background": {"table_texture": "wood"},
                       "layout": {"distractors": 3}}}  # fmt: skip
    assert violations(clean, exclusion) == []


def test_a_small_corpus_holds_no_evaluated_task_and_no_level_value(tmp_path: Path) -> None:
    out = tmp_path / "corpus"
    report = collect_corpus(out, suite_path=SUITE, recipe=TINY, progress=False)
    meta = load_corpus(out)
    assert report.frames >= TINY.frames and meta["frames"]["total"] == report.frames
    assert meta["exclusion"]["violations"] == 0 and meta["excluded_tasks"] == ["PushCube-v1"]
    levels = level_values(SUITE)
    suite = load_suite(SUITE)
    seeds = {v.seed for v in suite.all_variants()}
    for key, record in meta["records"].items():
        assert record["task"] != "PushCube-v1" and key.startswith(record["task"])
        assert record["seed"] not in seeds
        for category, params in record["scene"].items():
            for name, value in params.items():
                stated = levels.get((category, name), set())
                if isinstance(value, bool | list) or (category, name) in FREE:
                    continue
                x = abs(value) if name in SIGNED and not isinstance(value, str) else value
                assert x not in stated, (key, category, name, value)
        with h5py.File(out / f"{key}.h5", "r") as f:
            assert json.loads(f.attrs["record"]) == record
            frames = f["obs/third_person"].shape[0]
            assert f["obs/wrist"].shape[0] == frames == f["actions"].shape[0] + 1
            assert f["privileged/obj_pose"].shape == (frames, 7)
    sampled = [r["scene"] for r in meta["records"].values()]
    assert any(scene["camera"] or scene["light"] for scene in sampled)


def test_a_killed_corpus_resumes_with_the_same_episodes(tmp_path: Path) -> None:
    out = tmp_path / "corpus"
    recipe = CorpusRecipe(frames=80, max_steps=4, explore_steps=4)
    script = (
        "from bench.data.corpus import collect_corpus\n"
        "from bench.data.corpus_recipe import CorpusRecipe\n"
        f"collect_corpus({str(out)!r}, suite_path={str(SUITE)!r}, "
        "recipe=CorpusRecipe(frames=80, max_steps=4, explore_steps=4), progress=False)\n"
    )
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, "-c", script], cwd=ROOT, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)  # fmt: skip
    deadline = time.time() + 300
    while time.time() < deadline and len(list(out.glob("*/ep_*.h5"))) < 2:
        time.sleep(0.1)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    before = {p: p.stat().st_mtime_ns for p in out.glob("*/ep_*.h5")}
    assert before and not (out / "meta.json").exists(), "the kill should land mid-way"
    report = collect_corpus(out, suite_path=SUITE, recipe=recipe, progress=False)
    assert all(p.stat().st_mtime_ns == t for p, t in before.items()), "kept episodes are kept"
    assert not list(out.glob("*/*.tmp-*"))
    meta = load_corpus(out)
    indices = sorted(r["index"] for r in meta["records"].values())
    assert indices == list(range(len(indices))) and report.new == len(indices) - len(before)
    assert meta["frames"]["total"] >= 80
    again = collect_corpus(out, suite_path=SUITE, recipe=recipe, progress=False)
    assert again.new == 0 and load_corpus(out)["dataset_hash"] == meta["dataset_hash"]
    with pytest.raises(Exception, match="started with recipe_hash"):
        collect_corpus(out, suite_path=SUITE, recipe=CorpusRecipe(frames=81), progress=False)


def test_scene_values_are_recorded_as_sampled(exclusion) -> None:
    from bench.data.corpus import plan
    from bench.data.corpus_recipe import sample_scene

    tasks = corpus_tasks(load_suite(SUITE))
    first = [plan(TINY, tasks, i) for i in range(5)]
    again = [plan(TINY, tasks, i) for i in range(5)]
    for (t1, s1, r1), (t2, s2, r2) in zip(first, again, strict=True):
        assert (t1, s1) == (t2, s2)
        assert sample_scene(r1, TINY, exclusion) == sample_scene(r2, TINY, exclusion)
    assert np.unique([t for t, _, _ in first]).size == 5  # tasks go round robin
