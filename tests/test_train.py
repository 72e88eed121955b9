"""The training loop: config resolution, checkpoints, resume, determinism, the checkpoint policy."""

from __future__ import annotations

import json
import pickle
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file
from synthetic import NORMALIZATION, SyntheticWindows, write_synthetic_dataset

from bench.cli import main
from bench.core.errors import ConfigError, UserError
from bench.orchestrate.jobs import Job, Probe
from bench.orchestrate.runners import HarnessBackend
from bench.policies.checkpoint import CheckpointPolicy
from bench.policies.protocol import Observation
from bench.training.profiles import load_profile
from bench.training.trainer import fit, lr_at, resolve_config, train

TINY = {
    "width": 16,
    "head_dim": 8,
    "video_layers": 2,
    "extract_layer": 1,
    "num_state_tokens": 8,
    "state_width": 16,
    "head_width": 16,
    "action_width": 16,
    "action_layers": 1,
    "predictor_blocks": 1,
    "text_dim": 32,
    "steps": 6,
    "batch_size": 4,
    "ckpt_every": 2,
    "log_every": 1,
    "threads": 1,
}


def tiny_cfg(**overrides):
    return resolve_config("quick", {**TINY, **overrides})


@pytest.fixture(scope="module")
def windows() -> SyntheticWindows:
    return SyntheticWindows(n=12, size=32)


def test_profiles_resolve_and_refuse_bad_keys_naming_them(tmp_path: Path) -> None:
    for name in ("quick", "mini", "paper", "paper_shape"):
        cfg = resolve_config(name)
        assert cfg.profile == name and cfg.model.extract_layer == cfg.model.video_layers // 2
    assert resolve_config("paper").model.video_layers == 30
    assert resolve_config("quick", {"extract_layer": "last"}).model.extract_layer == 2
    cases = [
        ({"num_state_tokens": "31", "future_target": "both"}, "num_state_tokens"),
        ({"state_loss": "delta"}, "state_loss"),
        ({"extract_layer": "7"}, "extract_layer"),
        ({"no_such_key": "1"}, "no_such_key"),
        ({"steps": "many"}, "steps"),
        ({"detach_predictor_input": "maybe"}, "detach_predictor_input"),
    ]
    for overrides, field in cases:
        with pytest.raises(ConfigError) as err:
            resolve_config("quick", overrides)
        assert err.value.field == field and err.value.file == "--set"
    bad = tmp_path / "bad.yaml"
    bad.write_text("model:\n  widht: 3\n")
    with pytest.raises(ConfigError) as err:
        load_profile(bad)
    assert err.value.field == "model.widht"
    with pytest.raises(UserError, match="known profiles"):
        load_profile("huge")


def test_a_folder_named_like_a_profile_does_not_hide_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    (tmp_path / "mini").mkdir()  # e.g. a work folder
    monkeypatch.chdir(tmp_path)
    assert resolve_config("mini").profile == "mini"


def test_config_hash_is_stable_and_ignores_how_a_run_is_carried_out() -> None:
    a = resolve_config("quick", {"threads": 2, "log_every": 5})
    assert a.hash() == resolve_config("quick").hash()
    assert a.hash() == resolve_config("quick", {"extract_layer": "mid"}).hash()
    assert a.hash() != resolve_config("quick", {"num_state_tokens": 64}).hash()
    assert a.hash() != resolve_config("quick", {"seed": 1}).hash()


def test_schedule_warms_up_linearly_then_decays_by_cosine() -> None:
    cfg = resolve_config("quick", {"steps": 100, "lr": 1.0})
    lrs = [lr_at(s, cfg) for s in range(100)]
    assert lrs[:5] == pytest.approx([0.2, 0.4, 0.6, 0.8, 1.0])
    assert all(a >= b for a, b in zip(lrs[4:], lrs[5:], strict=False)) and lrs[-1] < 0.01


def forbid_unpickling(monkeypatch: pytest.MonkeyPatch) -> None:
    def refuse(*_args, **_kwargs):
        raise AssertionError("a checkpoint was unpickled")

    for module, name in ((torch, "load"), (pickle, "load"), (pickle, "loads")):
        monkeypatch.setattr(module, name, refuse)


def test_fit_writes_a_checkpoint_that_the_policy_loads_without_heads(
    tmp_path: Path, windows: SyntheticWindows, monkeypatch: pytest.MonkeyPatch
) -> None:
    cfg = tiny_cfg()
    out = fit(cfg, windows, tmp_path / "ck", NORMALIZATION, progress=False)
    files = {p.name for p in out.iterdir()}
    assert {
        "config.json",
        "model.safetensors",
        "train_state.safetensors",
        "DONE",
        "metrics.jsonl",
    } <= files
    record = json.loads((out / "config.json").read_text())
    assert record["hash"] == cfg.hash() and record["normalization"] == NORMALIZATION
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows] == list(range(1, 7))
    assert {"loss", "video", "action", "lr", "samples_per_s"} <= set(rows[0])
    assert not any(k.startswith("heads.") for k in load_file(str(out / "model.safetensors")))

    forbid_unpickling(monkeypatch)
    policy = CheckpointPolicy(out)
    assert policy.needs_images and torch.get_num_threads() == 1
    item = windows[0]
    obs = Observation(
        images={
            "third_person": item["frames"][0, 0].numpy(),
            "wrist": item["frames"][0, 1].numpy(),
        },
        proprio=np.arange(18, dtype=np.float32),
        instruction=item["instruction"],
    )
    policy.reset("PushCube-v1", item["instruction"], seed=3)
    chunk = policy.act(obs)
    assert chunk.dtype == np.float32 and chunk.shape == (32, 4)
    assert np.all(chunk[:, 3] <= 0.5) and np.all(chunk[:, 3] >= -0.5)  # denormalised gripper
    policy.reset("PushCube-v1", item["instruction"], seed=3)
    np.testing.assert_array_equal(chunk, policy.act(obs))
    # The predictive state of the last query is exposed for recordings: M tokens of state width.
    assert policy.last_state is not None
    assert policy.last_state.shape == (cfg.model.num_state_tokens, cfg.model.state_width)
    with pytest.raises(UserError, match="image"):
        policy.act(
            Observation(
                {"third_person": np.zeros((64, 64, 3), np.uint8), "wrist": obs.images["wrist"]},
                obs.proprio,
                obs.instruction,
            )
        )


def test_a_finished_run_is_returned_at_once_and_another_config_is_refused(
    tmp_path: Path, windows: SyntheticWindows
) -> None:
    cfg = tiny_cfg(steps=2)
    out = fit(cfg, windows, tmp_path / "ck", NORMALIZATION, progress=False)
    stamp = (out / "model.safetensors").stat().st_mtime_ns
    assert fit(cfg, windows, out, NORMALIZATION, progress=False) == out
    assert (out / "model.safetensors").stat().st_mtime_ns == stamp
    with pytest.raises(UserError, match="another config"):
        fit(tiny_cfg(steps=3), windows, out, NORMALIZATION, progress=False)


def test_snapshots_are_loadable_checkpoints_of_their_step(
    tmp_path: Path, windows: SyntheticWindows
) -> None:
    cfg = tiny_cfg(snapshot_every=3)
    assert cfg.hash() == tiny_cfg().hash()  # how often to snapshot does not change the run
    out = fit(cfg, windows, tmp_path / "ck", NORMALIZATION, progress=False)
    snaps = sorted((out / "snapshots").iterdir())
    assert [p.name for p in snaps] == ["step_000003", "step_000006"]
    final, last = (
        load_file(str(out / "model.safetensors")),
        load_file(str(snaps[-1] / "model.safetensors")),
    )
    assert final.keys() == last.keys() and all(torch.equal(final[k], last[k]) for k in final)
    early = load_file(str(snaps[0] / "model.safetensors"))
    assert any(not torch.equal(early[k], final[k]) for k in final)
    assert CheckpointPolicy(snaps[0]).needs_images
    with pytest.raises(ConfigError, match="snapshot_every"):
        tiny_cfg(snapshot_every=-1)


class Killed(Exception):
    pass


def probe_train(out: Path) -> Probe:
    """What the grid's scheduler sees at a training output directory."""
    ledger = str(out.parent / "ledger")
    job = Job(key="k", kind="train", slot="train/x/s0", label="train x s0", inputs={},
              params={}, deps=(), output=str(out), ledger_dir=ledger)  # fmt: skip
    return HarnessBackend().probe(job)


def test_a_training_killed_before_its_first_checkpoint_starts_afresh(tmp_path: Path) -> None:
    """Its directory holds the config and a few metrics but no state to resume from: the grid
    plans it as a fresh run, not as a resumption (which would put it ahead of other work)."""

    def kill_after_step_1(step: int) -> None:
        if step == 1:
            raise Killed  # before the step-2 checkpoint

    with pytest.raises(Killed):
        fit(tiny_cfg(), SyntheticWindows(n=12, size=32), tmp_path / "cut", NORMALIZATION,
            progress=False, on_step=kill_after_step_1)  # fmt: skip
    assert (tmp_path / "cut" / "config.json").is_file()
    assert probe_train(tmp_path / "cut").state == "missing"
    assert probe_train(tmp_path / "never_started").state == "missing"


def test_resume_after_a_kill_reproduces_the_uninterrupted_parameters(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    cfg = tiny_cfg(teacher="jepa-mini")
    teacher_windows = SyntheticWindows(n=12, size=32, teacher_dim=8)
    whole = fit(cfg, teacher_windows, tmp_path / "whole", NORMALIZATION, progress=False)

    def kill_after_step_3(step: int) -> None:
        if step == 3:
            raise Killed  # after the step-2 checkpoint, before the step-4 one

    with pytest.raises(Killed):
        fit(
            cfg,
            teacher_windows,
            tmp_path / "cut",
            NORMALIZATION,
            progress=False,
            on_step=kill_after_step_3,
        )
    assert not (tmp_path / "cut" / "DONE").exists()
    assert probe_train(tmp_path / "cut").state == "partial"
    assert probe_train(whole).state == "done"
    forbid_unpickling(monkeypatch)
    resumed = fit(cfg, teacher_windows, tmp_path / "cut", NORMALIZATION, progress=False)
    for name in ("train_state.safetensors", "model.safetensors"):
        a, b = load_file(str(whole / name)), load_file(str(resumed / name))
        assert a.keys() == b.keys() and any(k.startswith("model.heads.") for k in a) == (
            name[0] == "t"
        )
        for key in a:
            assert torch.equal(a[key], b[key]), key
    steps = [json.loads(x)["step"] for x in (resumed / "metrics.jsonl").read_text().splitlines()]
    assert steps == list(range(1, 7))  # no step logged twice


def test_the_same_seed_gives_the_same_run_and_another_seed_does_not(
    tmp_path: Path, windows: SyntheticWindows
) -> None:
    runs = [
        fit(tiny_cfg(steps=2, seed=s), windows, tmp_path / f"r{i}", NORMALIZATION, progress=False)
        for i, s in enumerate((0, 0, 1))
    ]
    weights = [load_file(str(r / "model.safetensors")) for r in runs]
    key = next(iter(weights[0]))
    assert all(torch.equal(weights[0][k], weights[1][k]) for k in weights[0])
    assert not torch.equal(weights[0][key], weights[2][key])


def test_cli_refuses_a_bad_switch_with_exit_2_and_lists_keys_in_help(capsys) -> None:
    assert main(["train", "--data", "nowhere", "--out", "x", "--set", "num_state_tokens=31"]) == 2
    assert "num_state_tokens" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["train", "--help"])
    out = capsys.readouterr().out
    assert all(
        key in out for key in ("num_state_tokens", "video_loss_weight", "interface", "steps")
    )


def test_train_reads_a_dataset_directory_end_to_end(tmp_path: Path) -> None:
    from bench.data.windows import WindowDataset
    from bench.training.trainer import measure_throughput

    data = write_synthetic_dataset(tmp_path / "data")
    cfg = tiny_cfg(steps=3)
    out = train(cfg, data, tmp_path / "ck", progress=False)
    record = json.loads((out / "config.json").read_text())
    assert record["normalization"] == NORMALIZATION and record["image_size"] == [32, 32]
    assert record["data"]["windows"] == len(WindowDataset(data, "train")) > 0
    assert (out / "DONE").is_file()
    assert train(cfg, data, out, progress=False) == out
    figures = measure_throughput(cfg, data, steps=2, warmup=1)
    assert figures["samples_per_s"] > 0 and figures["batch_size"] == 4


def test_ema_weights_are_the_moving_average_of_the_raw_weights(
    tmp_path: Path, windows: SyntheticWindows
) -> None:
    from bench.training.trainer import Trainer, WeightAverage

    cfg = tiny_cfg(steps=4, ema=True)
    trainer = Trainer(cfg, windows)
    average = WeightAverage(trainer.model, cfg.ema_power)
    raw_steps = []
    for step in range(cfg.steps):
        trainer.step(step)
        raw_steps.append({k: v.clone() for k, v in trainer.model.state_dict().items()})
    name = next(k for k in average.state if k.endswith("weight"))
    expected = average.state[name].clone()  # the initial weights
    for step, raw in enumerate(raw_steps):
        decay = min(1.0 - (1.0 + step) ** -cfg.ema_power, WeightAverage.MAX_DECAY)
        expected = decay * expected + (1.0 - decay) * raw[name]
    assert torch.allclose(trainer.average.state[name], expected, atol=1e-6)
    assert not torch.allclose(trainer.average.state[name], raw_steps[-1][name])
    with trainer.evaluated_weights():
        assert torch.equal(trainer.model.state_dict()[name], trainer.average.state[name])
    assert torch.equal(trainer.model.state_dict()[name], raw_steps[-1][name])  # restored


def test_ema_checkpoint_holds_the_average_and_resumes_exactly(
    tmp_path: Path, windows: SyntheticWindows
) -> None:
    cfg = tiny_cfg(ema=True)
    assert cfg.hash() != tiny_cfg().hash()
    whole = fit(cfg, windows, tmp_path / "whole", NORMALIZATION, progress=False)

    def kill_after_step_3(step: int) -> None:
        if step == 3:
            raise Killed

    with pytest.raises(Killed):
        fit(
            cfg, windows, tmp_path / "cut", NORMALIZATION, progress=False, on_step=kill_after_step_3
        )
    resumed = fit(cfg, windows, tmp_path / "cut", NORMALIZATION, progress=False)
    state, served = (
        load_file(str(whole / n)) for n in ("train_state.safetensors", "model.safetensors")
    )
    again = load_file(str(resumed / "model.safetensors"))
    assert all(torch.equal(served[k], again[k]) for k in served)
    for key, value in served.items():
        assert torch.equal(value, state[f"ema.{key}"]), key
    assert any(not torch.equal(v, state[f"model.{k}"]) for k, v in served.items())
    policy = CheckpointPolicy(whole)  # the average loads as an ordinary checkpoint
    assert policy is not None


def test_ema_power_out_of_range_is_refused_naming_the_field() -> None:
    with pytest.raises(ConfigError, match="ema_power"):
        tiny_cfg(ema=True, ema_power=0.0)


def _reference_shift(frames: torch.Tensor, pad: int, generator: torch.Generator) -> torch.Tensor:
    """The clamped index gather random_shift replaced (the definition it must reproduce)."""
    b, _, views, h, w, _ = frames.shape
    shifts = torch.randint(-pad, pad + 1, (b, views, 2), generator=generator)
    out = torch.empty_like(frames)
    rows, cols = torch.arange(h), torch.arange(w)
    for i in range(b):
        for v in range(views):
            dy, dx = (int(s) for s in shifts[i, v])
            r, c = (rows + dy).clamp(0, h - 1), (cols + dx).clamp(0, w - 1)
            out[i, :, v] = frames[i, :, v][:, r][:, :, c]
    return out


@pytest.mark.parametrize(("side", "pad"), [(16, 3), (32, 2), (8, 3)])
def test_random_shift_copies_are_bit_identical_to_the_clamped_gather(side, pad) -> None:
    from bench.training.augment import random_shift

    frames = torch.randint(0, 256, (6, 9, 2, side, side, 3), dtype=torch.uint8)
    for seed in range(8):
        expected = _reference_shift(frames, pad, torch.Generator().manual_seed(seed))
        got = random_shift(frames, pad, torch.Generator().manual_seed(seed))
        assert torch.equal(got, expected)
