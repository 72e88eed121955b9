"""The representation diagnostics: split and samples of the protocol, probes, table and plots."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from synthetic_episodes import write_dataset

from bench.analysis.diagnostics import TOP_M, diagnose, draw_samples, published
from bench.core.errors import UserError
from bench.core.vocabulary import CHUNK
from bench.data.episodes import episode_files, episode_key
from bench.data.splits import split_episodes
from bench.teachers.episodes import read_actions


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    return write_dataset(tmp_path_factory.mktemp("diag"), episodes_per_task=5, steps=60)


def test_split_is_60_20_20_by_episode_and_spreads_tasks() -> None:
    keys = [f"Task{t}/ep_{s}" for t in "AB" for s in range(10)]
    split = split_episodes(keys)
    assert split == split_episodes(list(reversed(keys)))  # deterministic, order-free
    counts = {s: sum(v == s for v in split.values()) for s in ("train", "val", "test")}
    assert counts == {"train": 12, "val": 4, "test": 4}
    for task in "AB":
        assert {split[k] for k in keys if k.startswith(f"Task{task}")} == {"train", "val", "test"}
    with pytest.raises(UserError, match=">= 3 episodes"):
        split_episodes(keys[:2])


def test_samples_are_evenly_spaced_training_windows(dataset: Path) -> None:
    samples = draw_samples(dataset, count=100)
    assert samples.available == 10 * 60  # every (episode, t < T), as the training windows
    assert len(samples.keys) == 100 and samples.actions.shape == (100, CHUNK * 4)
    flat = [(k, t) for k in sorted({*samples.keys}) for t in range(60)]
    positions = np.array(
        [flat.index((k, t)) for k, t in zip(samples.keys, samples.times, strict=True)]
    )
    assert np.ptp(np.diff(positions)) <= 1  # even spacing over every (episode, t)
    for i in (37, int(np.argmax(samples.times))):
        key, t = samples.keys[i], int(samples.times[i])
        path = next(p for p in episode_files(dataset) if episode_key(p) == key)
        actions = read_actions(path)
        chunk = samples.actions[i].reshape(CHUNK, 4)
        real = actions[t : t + CHUNK]
        np.testing.assert_array_equal(chunk[: len(real)], real)
        np.testing.assert_array_equal(
            chunk[len(real) :], np.repeat(actions[-1:], CHUNK - len(real), 0)
        )
    assert samples.times.max() > 60 - CHUNK  # some chunks run past the end: padded
    by_episode = {}
    for k, s in zip(samples.keys, samples.split, strict=True):
        by_episode.setdefault(k, set()).add(s)
    assert all(len(s) == 1 for s in by_episode.values())  # split by episode, never by frame
    assert len(draw_samples(dataset, count=5000).keys) == samples.available


def test_diagnose_writes_the_table_and_plots_for_teachers_side_by_side(dataset, tmp_path):
    out = tmp_path / "diag"
    table = diagnose(["none", "pixels"], dataset, out, progress=False)
    for name in (
        "diagnostics.csv",
        "diagnostics.md",
        "position_r2.png",
        "readability_vs_predictability.png",
        "increment.png",
        "top_m.png",
    ):
        assert (out / name).stat().st_size > 0
    pd.testing.assert_frame_equal(pd.read_csv(out / "diagnostics.csv"), table, check_dtype=False)
    markdown = (out / "diagnostics.md").read_text()
    assert "fewer samples than the protocol's 2048" in markdown and "pixels field" in markdown
    assert "95% CI" in markdown and "test episodes" in markdown
    assert (table.r2_test_lo <= table.r2_test_hi).all() and np.isfinite(table.r2_test_lo).all()

    for teacher in ("none", "pixels"):
        rows = table[table.teacher == teacher].set_index(["probe", "inputs"]).r2_test
        assert len(rows) == 1 + 1 + 3 + len(TOP_M) + 1
        assert rows[("action_readability", "pooled T_t")] == rows[("future_increment", "T_t")]
        assert (rows <= 1.0).all() and np.isfinite(rows).all()
    # `none` is the pixels field: the same numbers, row for row
    np.testing.assert_allclose(
        table[table.teacher == "none"].r2_test, table[table.teacher == "pixels"].r2_test
    )
    none = table[table.teacher == "none"].set_index("probe")
    assert none.field.iloc[0] == "pixels" and none.dim.iloc[0] == 48
    # the synthetic wrist camera shows the command, so the pixels read it; shuffling kills that
    readability = none.loc["action_readability", "r2_test"]
    assert readability > 0.1
    lo, hi = none.loc["action_readability", ["r2_test_lo", "r2_test_hi"]]
    assert lo <= readability <= hi
    assert none.loc["shuffled_pairing", "r2_test"] < readability - 0.1
    wide = table[table.features > table.n_train]
    assert set(wide.solver) == {"dual"}
    assert set(table[table.features < table.n_train].solver) == {"primal"}


def test_published_figures_sit_beside_their_stand_ins() -> None:
    assert published("jepa-mini", "action_readability", "pooled T_t", None) == 0.432
    assert published("vjepa2", "future_increment", "T_t + dT_h1", None) == 0.538
    assert published("geom-mini", "future_change_h2", "T_t -> dT_h2", None) == 0.404
    assert published("vjepa2", "spatial_top_m", "top 8 positions", 8) == 0.551
    assert published("pixels", "action_readability", "pooled T_t", None) is None


def test_diagnose_needs_teachers(dataset: Path) -> None:
    with pytest.raises(UserError, match="--teachers"):
        diagnose([], dataset)


def test_scene_readability_reads_a_visible_object_and_not_an_unseen_goal(tmp_path: Path) -> None:
    import h5py

    data = write_dataset(tmp_path / "poses", episodes_per_task=5, steps=60, seed=3)
    rng = np.random.default_rng(0)
    for path in episode_files(data):
        with h5py.File(path, "r+") as f:
            pos = f["ee_pos"][()]  # the square the third-person camera sees
            quat = np.tile([1.0, 0.0, 0.0, 0.0], (len(pos), 1))
            f["privileged/obj_pose"] = np.concatenate([pos, quat], 1).astype(np.float32)
            goal = np.tile(rng.uniform(-1, 1, 3), (len(pos), 1))  # drawn nowhere
            f["privileged/goal_pose"] = np.concatenate([goal, quat], 1).astype(np.float32)
    table = diagnose(["none"], data, tmp_path / "out", progress=False)
    rows = table[table.probe == "scene_readability"].set_index("inputs")
    assert list(rows.index) == ["T_t -> object position", "T_t -> goal position"]
    # the square's x and y show in the pixels (its height barely does); the goal is drawn nowhere
    assert rows.loc["T_t -> object position", "r2_test"] > 0.2
    assert rows.loc["T_t -> goal position", "r2_test"] < 0.05
    without = diagnose(["none"], write_dataset(tmp_path / "plain", 5, 60), tmp_path / "o2",
                       progress=False)  # fmt: skip
    assert "scene_readability" not in set(without.probe)
    assert "record no object or goal pose" in (tmp_path / "o2" / "diagnostics.md").read_text()


def test_field_invariance_of_a_real_dataset(quick_dataset: Path, tmp_path: Path) -> None:
    out = tmp_path / "diag"
    suite = Path(__file__).resolve().parents[1] / "suites" / "quick.yaml"
    table = diagnose(["none"], quick_dataset, out, progress=False, suite=suite, scenes=2,
                     warmup_steps=4)  # fmt: skip
    assert set(table[table.probe == "scene_readability"].inputs) == {
        "T_t -> object position", "T_t -> goal position"}  # fmt: skip
    inv = pd.read_csv(out / "field_invariance.csv")
    moved = inv[inv.metric == "normalised_distance"].set_index(["category", "condition"]).value
    assert moved[("clean", "rerender")] < 1e-4  # the restore is exact
    for category in ("camera", "light", "background"):
        assert moved[(category, "mean")] > 0.01, category
    assert (inv[inv.metric == "between_scene_distance"].value > 0).all()
    assert "## Field invariance" in (out / "diagnostics.md").read_text()
    assert (out / "field_invariance.png").stat().st_size > 0
