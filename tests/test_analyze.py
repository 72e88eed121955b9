"""`analyze`: the state analyses on a tiny policy trained here on the quick dataset.

Rollouts run on a copy of the quick suite cut to PushCube with a 16-step limit, two in-domain
scenes and the camera, language, light, background and noise categories (one variant each); the
noise intervention uses doses 0 and 1 only, to keep the closed-loop episodes few.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml

from bench.analysis.analyze import AnalyzeArgs, analyze
from bench.analysis.neighbours import (
    draw_samples,
    neighbour_score,
    random_neighbour_score,
    random_state_score,
    trajectory,
)
from bench.analysis.noise import stratified_variants
from bench.analysis.states import StateNoisePolicy, encode, state_rms
from bench.cli import main
from bench.policies.checkpoint import CheckpointPolicy
from bench.policies.protocol import Observation
from bench.policies.specs import policy_identity
from bench.sim.env import EnvPool
from bench.sim.rollout import run_episode
from bench.store import EpisodeRecord, Store
from bench.suite import load_suite
from bench.training.trainer import resolve_config, train

ROOT = Path(__file__).resolve().parents[1]
TASK, LIMIT = "PushCube-v1", 16


@pytest.fixture(scope="module")
def small_suite(tmp_path_factory) -> Path:
    raw = yaml.safe_load((ROOT / "suites" / "quick.yaml").read_text())
    raw["tasks"] = {TASK: {**raw["tasks"][TASK], "max_episode_steps": LIMIT}}
    raw["in_domain"]["episodes"] = 2
    kept = ("camera", "language", "light", "background", "noise")
    raw["categories"] = {k: raw["categories"][k] for k in kept}
    path = tmp_path_factory.mktemp("suite") / "small.yaml"
    path.write_text(yaml.safe_dump(raw))
    return path


@pytest.fixture(scope="module")
def policy_dir(quick_dataset, tmp_path_factory) -> Path:
    cfg = resolve_config("quick", {"steps": 20, "batch_size": 8})
    return train(cfg, quick_dataset, tmp_path_factory.mktemp("ckpt") / "tiny", progress=False)


@pytest.fixture(scope="module")
def policy(policy_dir) -> CheckpointPolicy:
    return CheckpointPolicy(policy_dir)


@pytest.fixture(scope="module")
def samples(quick_dataset):
    return draw_samples(quick_dataset, 256)


@pytest.fixture(scope="module")
def pool(small_suite):
    p = EnvPool(load_suite(small_suite))
    yield p
    p.close()


@pytest.fixture(scope="module")
def store_dir(small_suite, policy_dir, tmp_path_factory) -> Path:
    """A store holding stored outcomes of this checkpoint (paired light and noise variants, an
    unpaired background one) and of another policy that the analysis must not read."""
    suite = load_suite(small_suite)
    out = tmp_path_factory.mktemp("results")
    store = Store(out)

    def record(run_id: str, variant_id: str, arm: str, success: bool) -> None:
        v = suite.variant(variant_id)
        fields = dict(task=v.task, category=v.category, level=v.level, seed=v.seed)
        store.record_episode(
            run_id,
            EpisodeRecord(variant_id, arm, **fields, success=success, steps=LIMIT, wall_s=1.0),
        )

    ours = store.ensure_run(
        "tiny",
        {"policy": policy_identity(str(policy_dir))},
        str(policy_dir),
        small_suite,
        suite.raw_hash,
    )
    for variant_id, arm, success in (
        (f"{TASK}/light/L3/000", "perturbed", False),
        (f"{TASK}/light/L3/000", "clean", True),
        (f"{TASK}/noise/L3/000", "perturbed", True),
        (f"{TASK}/noise/L3/000", "clean", True),
        (f"{TASK}/background/L3/000", "perturbed", True),
    ):
        record(ours, variant_id, arm, success)
    other = store.ensure_run("expert", {"policy": "expert"}, "expert", small_suite, suite.raw_hash)
    record(other, f"{TASK}/light/L3/000", "perturbed", True)
    record(other, f"{TASK}/light/L3/000", "clean", False)
    return out


@pytest.fixture(scope="module")
def full_run(policy_dir, quick_dataset, small_suite, pool, store_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("analyses")
    df = analyze(
        AnalyzeArgs(
            policies=[policy_dir],
            data=quick_dataset,
            suite=small_suite,
            out=out,
            scenes=2,
            variants_per_category=1,
            doses=(0.0, 1.0),
            results=store_dir,
            pool=pool,
            echo=lambda _line: None,
        )
    )
    return df, out


def _value(df: pd.DataFrame, **where: str) -> pd.Series:
    mask = np.ones(len(df), bool)
    for key, value in where.items():
        mask &= df[key] == value
    return df[mask]


def test_trajectory_is_cumulative_and_clamped() -> None:
    ee = np.arange(15, dtype=np.float32).reshape(5, 3)  # 4 steps, state k at (3k, 3k+1, 3k+2)
    traj = trajectory(ee, 2, horizon=4).reshape(4, 3)
    assert np.array_equal(traj[:, 0], [3, 6, 6, 6])  # t+1, t+2, then clamped at the last state


def test_neighbour_scores_and_random_baselines(policy, samples) -> None:
    n = len(samples.keys)
    assert samples.split == "all" and n == samples.available  # val is too small for 256
    assert len(set(samples.episode)) == 6 and samples.trajectories.shape == (n, 96)
    states = encode(
        policy, samples.third_person, samples.wrist, samples.proprio, samples.instructions
    )
    assert states.shape == (n, 32, 32) and np.isfinite(states).all()
    score = neighbour_score(states, samples.trajectories, samples.episode)
    assert -1.0 <= score <= 1.0
    # Random states and random neighbours carry no information about the future: about 0.
    assert abs(random_state_score(states.shape[1:], samples)) < 0.15
    assert abs(random_neighbour_score(samples.trajectories, samples.episode)) < 0.15
    # States that are the future itself find neighbours with the same future.
    assert neighbour_score(samples.trajectories, samples.trajectories, samples.episode) > 0.5
    assert state_rms(states) > 0


def test_video_features_are_what_the_interface_reads(policy, samples) -> None:
    """`encode_with_video` returns Z_t and the video expert's H_t of the same observations, and
    H_t is the video expert's own output at the feature layer, computed here without the hook."""
    import torch

    from bench.analysis.states import encode_with_video
    from models.tokenizer import to_unit_range

    n = 5
    views = (samples.third_person[:n], samples.wrist[:n], samples.proprio[:n])
    states, video = encode_with_video(policy, *views, samples.instructions[:n])
    assert np.allclose(states, encode(policy, *views, samples.instructions[:n]), atol=1e-6)
    model = policy.model
    image = to_unit_range(torch.from_numpy(np.stack(views[:2], axis=1)))
    with torch.no_grad():
        text = model.embed_text(list(samples.instructions[:n]))
        h = model.video.encode_current(
            model.tokenizer.tokenize(image), text, model.cfg.feature_layer, image
        )
    assert video is not None and video.shape == tuple(h.shape) == (n, 128, model.cfg.width)
    assert np.allclose(video, h.numpy(), atol=1e-5)


def test_state_noise_policy_dose_zero_is_the_plain_policy(policy, samples) -> None:
    obs = Observation(
        images={"third_person": samples.third_person[5], "wrist": samples.wrist[5]},
        proprio=samples.proprio[5],
        instruction=samples.instructions[5],
    )
    policy.reset(TASK, obs.instruction, 7)
    plain = policy.act(obs)
    rms = 0.5
    clean, noisy = [], []
    for dose, bucket in ((0.0, clean), (1.0, noisy), (1.0, noisy)):
        wrapped = StateNoisePolicy(policy, dose, rms)
        wrapped.reset(TASK, obs.instruction, 7)
        bucket.append((wrapped.act(obs), wrapped.last_state))
    assert np.array_equal(clean[0][0], plain)
    assert np.array_equal(noisy[0][0], noisy[1][0])  # seeded by the episode seed
    assert not np.array_equal(noisy[0][0], plain)
    # The hook sees the state `encode` computes; the noise has the requested scale.
    z = encode(
        policy,
        samples.third_person[5:6],
        samples.wrist[5:6],
        samples.proprio[5:6],
        samples.instructions[5:6],
    )[0]
    assert np.allclose(clean[0][1], z, atol=1e-5)
    assert np.std(noisy[0][1] - z) == pytest.approx(rms, rel=0.15)


def test_full_analysis_values_and_files(full_run) -> None:
    df, out = full_run
    assert set(df["analysis"]) == {"neighbours", "invariance", "noise"}
    neigh = _value(df, analysis="neighbours")
    assert set(neigh["policy"]) == {"tiny", "random_states", "random_neighbour"}
    assert neigh["value"].between(-1, 1).all()

    inv = _value(df, analysis="invariance", metric="normalised_distance")
    assert (inv["value"] >= 0).all() and np.isfinite(inv["value"]).all()
    assert set(inv["category"]) == {"clean", "camera", "language", "light", "background", "noise"}
    assert len(_value(inv, category="noise")) == 6  # 5 corruptions at severity 3, and the mean
    rerender = _value(inv, category="clean", condition="rerender")["value"].item()
    assert rerender < 0.05  # restoring the saved state reproduces the clean state
    assert _value(inv, category="light", condition="L3")["value"].item() > rerender
    # A rewritten instruction on the same images moves the state through the text alone.
    language = _value(inv, category="language", condition="L3")
    assert language["n"].item() == 2 and language["value"].item() > rerender
    assert _value(df, metric="between_scene_distance")["value"].item() > 0
    # The chunk of every view of a scene is denoised from the same noise: a restored state
    # gives the clean chunk back, and different scenes give different chunks.
    chunk = _value(df, analysis="invariance", metric="normalised_chunk_distance")
    assert set(chunk["category"]) == set(inv["category"]) and (chunk["value"] >= 0).all()
    assert _value(chunk, category="clean", condition="rerender")["value"].item() < 0.05
    assert _value(df, metric="between_scene_chunk_distance")["value"].item() > 0
    # H_t, the interface's input, is read on the same views: restored state, restored H_t.
    video = _value(df, analysis="invariance", metric="normalised_video_distance")
    assert set(video["category"]) == set(inv["category"]) and (video["value"] >= 0).all()
    assert _value(video, category="clean", condition="rerender")["value"].item() < 0.05
    assert _value(video, category="light", condition="L3")["value"].item() > 0.05
    assert _value(df, metric="between_scene_video_distance")["value"].item() > 0
    change = _value(df, metric="success_change_points").set_index("category")
    assert change.loc["light", "value"] == -100.0 and change.loc["light", "n"] == 1
    assert change.loc["noise", "value"] == 0.0
    assert (
        math.isnan(change.loc["background", "value"])
        and "both arms" in change.loc["background", "note"]
    )

    rates = _value(df, analysis="noise", metric="success_rate")
    assert rates["value"].between(0, 1).all()
    overall = _value(rates, category="all")
    assert list(overall["condition"]) == ["dose 0", "dose 1"] and (overall["n"] == 6).all()
    assert set(rates["category"]) == {
        "all", "in_domain", "camera", "language", "light", "background", "noise"
    }  # fmt: skip
    assert _value(df, metric="drop_points", category="all")["value"].between(-100, 100).all()
    assert _value(df, metric="state_rms")["value"].item() > 0

    for name in ("state_analyses.md", "state_analyses.csv", "state_noise_episodes.csv"):
        assert (out / name).is_file()
    for name in ("neighbours", "invariance", "noise"):
        assert (out / f"state_{name}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    back = pd.read_csv(out / "state_analyses.csv")
    assert np.allclose(back["value"], df["value"], equal_nan=True)
    text = (out / "state_analyses.md").read_text()
    assert "| light | L3 |" in text and "random_neighbour" in text


def test_dose_zero_reproduces_the_plain_policy_closed_loop(full_run, policy_dir, pool) -> None:
    _, out = full_run
    episodes = pd.read_csv(out / "state_noise_episodes.csv")
    dose0 = episodes[episodes["dose"] == 0.0]
    assert len(dose0) == 6 and dose0["error"].isna().all()
    plain = CheckpointPolicy(policy_dir)
    for rec in dose0.itertuples():
        variant = pool.suite.variant(rec.variant_id)
        outcome = run_episode(pool.get(variant.task), plain, variant, replan=8)
        assert (outcome.success, outcome.steps) == (bool(rec.success), rec.steps), rec.variant_id


def test_cli_json_and_clear_errors(policy_dir, quick_dataset, small_suite, tmp_path, capsys):
    common = ["analyze", "--data", str(quick_dataset), "--suite", str(small_suite)]
    out = tmp_path / "out"
    rc = main(
        [
            *common,
            "--policies",
            str(policy_dir),
            "--analyses",
            "neighbours",
            "--samples",
            "64",
            "--out",
            str(out),
            "--json",
        ]
    )
    records = json.loads(capsys.readouterr().out)
    assert rc == 0 and {r["analysis"] for r in records} == {"neighbours"}
    assert {r["n"] for r in records} == {64} and (out / "state_neighbours.png").is_file()
    rc = main([*common, "--policies", str(policy_dir), "--analyses", "neighbours,bogus"])
    assert rc == 2 and "--analyses" in capsys.readouterr().err
    rc = main([*common, "--policies", str(tmp_path / "nothing")])
    assert rc == 2 and "config.json: missing" in capsys.readouterr().err


def test_noise_variant_set_is_spread_over_tasks_and_levels(full_suite) -> None:
    variants = stratified_variants(full_suite, 4)
    assert len({v.id for v in variants}) == len(variants) == 4 * (1 + len(full_suite.categories))
    for category in full_suite.categories:
        own = [v for v in variants if v.category == category]
        assert len({v.task for v in own}) == 4 and len({v.level for v in own}) == 4
    everything = stratified_variants(full_suite, 10_000)
    assert {v.id for v in everything} == {v.id for v in full_suite.all_variants()}


def test_conv_bc_state_is_its_image_features_and_chunks_follow_the_noise_seed(
    quick_dataset, samples, tmp_path
) -> None:
    """The invariance analysis reads the plain conv BC through the image features its MLP sees;
    the state-noise intervention, which needs an interface, refuses it by name."""
    import torch

    from bench.analysis.states import StateTap, predict_chunks
    from bench.core.errors import UserError

    cfg = resolve_config("quick", {"steps": 5, "batch_size": 8, "architecture": "conv_bc",
                                   "teacher": "none"})  # fmt: skip
    policy = CheckpointPolicy(train(cfg, quick_dataset, tmp_path / "bc", progress=False))
    n = 6
    views = (samples.third_person[:n], samples.wrist[:n], samples.proprio[:n])
    states = encode(policy, *views, samples.instructions[:n])
    frames = torch.from_numpy(np.stack(views[:2], axis=1))
    normed = (samples.proprio[:n] - policy.proprio_mean) / policy.proprio_std
    expected = policy.model.context_features(
        frames, torch.from_numpy(normed.astype("f4")), list(samples.instructions[:n])
    )
    assert states.shape == (n, 1, expected.shape[1])
    assert np.allclose(states[:, 0], expected.numpy(), atol=1e-6)
    chunks = predict_chunks(policy, *views, samples.instructions[:n], list(range(n)))
    assert chunks.shape[0] == n and np.isfinite(chunks).all()
    with pytest.raises(UserError, match="no state interface"), StateTap(policy.model):
        pass


def test_blind_control_in_invariance_is_moved_by_words_only(
    quick_dataset, small_suite, pool, tmp_path
) -> None:
    """The blind control has no state; its chunk distances are the control of the analysis:
    re-rendered and corrupted images leave its chunk exactly as it was, a rewritten instruction
    moves it. The analyses that read a state refuse it before any work."""
    from bench.analysis.invariance import invariance_rows
    from bench.core.errors import UserError

    cfg = resolve_config("quick", {"steps": 5, "batch_size": 8, "architecture": "conv_bc",
                                   "teacher": "none", "blind": True})  # fmt: skip
    blind_dir = train(cfg, quick_dataset, tmp_path / "blind", progress=False)
    suite = load_suite(small_suite)
    rows = pd.DataFrame(
        invariance_rows({"blind": CheckpointPolicy(blind_dir)}, suite, pool, 2, 4, None, _silent)
    )
    state = _value(rows, metric="between_scene_distance")
    assert math.isnan(state["value"].item()) and "no state" in state["note"].item()
    assert not (rows["metric"] == "normalised_distance").any()
    chunk = _value(rows, metric="normalised_chunk_distance", condition="mean").set_index("category")
    assert chunk.loc["noise", "value"] == 0.0  # the same proprio, other pixels
    for category in ("camera", "light", "background"):  # a rebuilt scene, its state restored
        assert chunk.loc[category, "value"] < 1e-4, category
    assert chunk.loc["language", "value"] > 0.0
    args = AnalyzeArgs(
        policies=[blind_dir], data=quick_dataset, suite=small_suite, out=tmp_path / "out",
        analyses=("neighbours",), pool=pool, echo=_silent,
    )  # fmt: skip
    with pytest.raises(
        UserError, match="blind control reads no images.*`--analyses invariance` only"
    ):
        analyze(args)
    assert not (tmp_path / "out").exists()


def _silent(_line: str) -> None:
    pass
