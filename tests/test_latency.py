"""The latency command: ARPS vs Fast-WAM-style medians per stage and their ratio."""

from __future__ import annotations

import json

import pytest

from bench.cli import main
from models.config import PolicyConfig
from models.latency import compare_latency
from models.policy import STAGES

TINY = dict(
    width=16,
    head_dim=8,
    video_layers=4,
    extract_layer=2,
    num_state_tokens=8,
    state_width=16,
    action_width=16,
    action_layers=1,
    predictor_blocks=1,
    text_dim=32,
)


def test_compare_latency_times_both_interfaces_per_stage() -> None:
    report = compare_latency(PolicyConfig(**TINY), image_size=32, device="cpu", warmup=1, iters=3)
    assert report["video_layers"] == {"arps": 2, "fast_wam": 4}
    for name in ("arps", "fast_wam"):
        medians = report["median_s"][name]
        assert set(medians) == {*STAGES, "total"}
        assert all(v >= 0 for v in medians.values()) and medians["total"] > 0
        assert sum(medians[s] for s in STAGES) <= medians["total"] * 1.5
    assert (
        report["median_s"]["fast_wam"]["state_predictor"]
        < report["median_s"]["arps"]["state_predictor"]
    )
    ratio = report["median_s"]["fast_wam"]["total"] / report["median_s"]["arps"]["total"]
    assert report["ratio_fast_wam_over_arps"] == pytest.approx(ratio)
    assert report["ratio_arps_over_fast_wam"] == pytest.approx(1 / ratio)
    for name in ("arps", "fast_wam"):  # the spread brackets the median
        for key, (low, high) in report["quartiles_s"][name].items():
            assert low <= report["median_s"][name][key] <= high


def test_latency_cli_prints_json(capsys) -> None:
    sets = [f"--set={k}={v}" for k, v in TINY.items()]
    assert (
        main(
            [
                "latency",
                "--profile",
                "quick",
                *sets,
                "--iters",
                "2",
                "--warmup",
                "1",
                "--image-size",
                "32",
                "--device",
                "cpu",
                "--json",
            ]
        )
        == 0
    )
    report = json.loads(capsys.readouterr().out)
    assert report["device"] == "cpu" and report["iters"] == 2
    assert main(["latency", "--profile", "quick", "--set", "extract_layer=9"]) == 2
