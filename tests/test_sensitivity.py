"""Input sensitivity: a blind policy scores exactly 0 on every image swap, a policy that reads its
images does not, and training logs the figures at every snapshot."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from synthetic import write_synthetic_dataset

from bench.analysis.sensitivity import derangement, draw_windows, measure
from bench.cli import main
from bench.data.windows import WindowDataset
from bench.training.trainer import resolve_config, train

SMALL = {
    "width": 16, "head_dim": 8, "video_layers": 2, "extract_layer": 1, "num_state_tokens": 8,
    "state_width": 16, "head_width": 16, "action_width": 16, "action_layers": 1,
    "predictor_blocks": 1, "text_dim": 32, "stem_channels": 8, "bc_keypoints": 4,
    "bc_hidden": 32, "batch_size": 4, "ckpt_every": 4, "log_every": 2, "threads": 1,
}  # fmt: skip


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    # 10 episodes: the 10th is the validation split the probe reads.
    return write_synthetic_dataset(tmp_path_factory.mktemp("sens") / "data", episodes=10, steps=12)


def trained(data: Path, out: Path, **switches: object) -> Path:
    cfg = resolve_config("quick", {**SMALL, "steps": 4, "snapshot_every": 2, **switches})
    return train(cfg, data, out, progress=False)


def test_derangement_moves_every_window() -> None:
    for n in (2, 3, 17):
        perm = derangement(n, seed=n)
        assert sorted(perm) == list(range(n)) and all(perm[i] != i for i in range(n))


def test_blind_policy_has_zero_image_sensitivity_and_a_seeing_one_does_not(
    data: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    blind = trained(data, tmp_path / "blind", architecture="conv_bc", blind=True)
    seeing = trained(data, tmp_path / "bc", architecture="conv_bc")
    arps = trained(data, tmp_path / "arps")
    argv = ["sensitivity", str(blind), str(seeing), str(arps), "--data", str(data), "--json"]
    assert main([*argv, "--windows", "12"]) == 0
    out = json.loads(capsys.readouterr().out)
    b, s, a = (out[str(p)] for p in (blind, seeing, arps))
    for view in ("third_person", "wrist", "images"):
        assert b["swaps"][view]["mean"] == 0.0 and b["swaps"][view]["hi"] == 0.0
        assert s["swaps"][view]["lo"] > 0.0 and a["swaps"][view]["lo"] > 0.0
    assert b["swaps"]["proprio"]["mean"] > 0.0  # the blind control still reads proprio
    assert b["context_spread"] is None and a["context_spread"]["mean"] > 0.0
    for report in (b, s, a):
        fig = report["open_loop_mse"]
        assert fig["lo"] <= fig["mean"] <= fig["hi"] and fig["n"] == 12


def test_training_logs_sensitivity_at_every_snapshot(data: Path, tmp_path: Path) -> None:
    out = trained(data, tmp_path / "ck")
    rows = [json.loads(line) for line in (out / "sensitivity.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows] == [2, 4]
    assert set(rows[0]["swaps"]) == {"third_person", "wrist", "images", "proprio", "instruction"}


def test_measure_is_deterministic_and_refuses_a_single_window(data: Path) -> None:
    from models.config import PolicyConfig
    from models.registry import build_policy

    torch.manual_seed(0)
    model = build_policy(PolicyConfig(architecture="conv_bc", image_size=32, bc_hidden=32))
    windows = draw_windows(WindowDataset(data, split="all"), 16, seed=1)
    first, second = measure(model, windows), measure(model, windows)
    assert first.to_dict() == second.to_dict()
    assert np.isfinite(first.relative_to_proprio["images"].mean)
    one = {k: v[:1] for k, v in windows.items()}
    with pytest.raises(ValueError, match="two windows"):
        measure(model, one)
