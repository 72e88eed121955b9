"""Mixed precision (`precision: bf16`) and the step's distance to the GEMM rate."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
import torch.nn.functional as F
from synthetic import NORMALIZATION, SyntheticWindows, write_synthetic_dataset
from test_train import tiny_cfg

from bench.cli import main
from bench.core.errors import ConfigError
from bench.policies.checkpoint import CheckpointPolicy
from bench.training import precision, roofline
from bench.training.precision import PrecisionPlan, plan_precision
from bench.training.trainer import Trainer, fit, resolve_config

# The config hashes of the default profiles at 5a2a310, before the field existed: an fp32 run
# must keep them, so no published run or cached job goes stale.
HASHES_BEFORE = {
    ("quick", "arps"): "f3c207d0c4359c04",
    ("quick", "conv_bc"): "e4ae69cd9137001d",
    ("mini", "arps"): "48dde3427ef257dc",
    ("mini", "conv_bc"): "f9a849795b4309c4",
}
# Autocast on the CPU with attention held in fp32: what the plan chooses where bf16 matrix
# products are faster and bf16 attention is not (the avx512_bf16 host).
MIXED = PrecisionPlan("bf16", "cpu", matmul="bf16", attention="fp32")
FAMILIES = {
    "arps": {"teacher": "jepa-mini"},
    "fast_wam": {"interface": "fast_wam", "video_layers": 2, "extract_layer": 2},
    "conv_bc": {"architecture": "conv_bc"},
    "blind": {"architecture": "conv_bc", "blind": "true"},
}


@pytest.mark.parametrize(("profile", "architecture"), sorted(HASHES_BEFORE))
def test_fp32_keeps_the_hashes_of_before_and_bf16_changes_them(profile, architecture) -> None:
    sets = {"architecture": architecture}
    default = resolve_config(profile, sets)
    assert default.precision == "fp32"
    assert default.hash() == HASHES_BEFORE[(profile, architecture)]
    assert resolve_config(profile, {**sets, "precision": "fp32"}).hash() == default.hash()
    assert resolve_config(profile, {**sets, "precision": "bf16"}).hash() != default.hash()


def test_a_bad_precision_names_the_field_and_the_choices() -> None:
    with pytest.raises(ConfigError, match=r"precision.*fp32, bf16.*'fp16'"):
        resolve_config("quick", {"precision": "fp16"})


def test_the_cpu_plan_follows_the_measured_speed_of_each_op(monkeypatch) -> None:
    def speedups(table: dict[str, float]) -> None:
        monkeypatch.setattr(precision, "cpu_speedup", lambda op, width, threads=1: table[op])

    speedups({"matmul": 3.2, "attention": 0.6})
    assert plan_precision("bf16", "cpu", 64) == MIXED
    speedups({"matmul": 3.2, "attention": 1.5})
    assert plan_precision("bf16", "cpu", 64).attention == "bf16"
    speedups({"matmul": 0.03, "attention": 0.2})  # emulated bf16: fp32 throughout
    plan = plan_precision("bf16", "cpu", 64)
    assert (plan.matmul, plan.attention, plan.autocasts) == ("fp32", "fp32", False)
    assert plan_precision("fp32", "cpu", 64) == PrecisionPlan("fp32", "cpu")


def test_measuring_the_cpu_leaves_the_global_rng_alone() -> None:
    precision.cpu_speedup.cache_clear()
    torch.manual_seed(1)
    expected = torch.rand(3)
    torch.manual_seed(1)
    assert precision.cpu_speedup("matmul", 8) > 0
    assert torch.equal(torch.rand(3), expected)


def test_the_cuda_path_is_bf16_autocast_without_measuring(monkeypatch) -> None:
    monkeypatch.setattr(precision, "cpu_speedup", _refuse)
    entered: list[tuple[str, torch.dtype]] = []

    class Recorder:
        def __init__(self, device_type: str, dtype: torch.dtype) -> None:
            entered.append((device_type, dtype))

        def __enter__(self) -> None:
            return None

        def __exit__(self, *_: object) -> None:
            return None

    plan = plan_precision("bf16", "cuda", 64)
    assert (plan.device_type, plan.matmul, plan.attention) == ("cuda", "bf16", "bf16")
    monkeypatch.setattr(precision.torch, "autocast", Recorder)
    with plan.forward():
        pass
    assert entered == [("cuda", torch.bfloat16)]
    assert plan_precision("fp32", "cuda", 64).autocasts is False


def _refuse(*_: object, **__: object) -> float:
    raise AssertionError("measured the CPU for a CUDA run")


@pytest.mark.parametrize("family", sorted(FAMILIES))
def test_a_bf16_step_keeps_fp32_weights_state_and_losses(family: str, monkeypatch) -> None:
    cfg = tiny_cfg(precision="bf16", **FAMILIES[family])
    trainer = Trainer(cfg, SyntheticWindows(n=8, size=32, teacher_dim=8), plan=MIXED)
    attention: list[torch.dtype] = []
    sdpa = F.scaled_dot_product_attention

    def recording(q: torch.Tensor, *args: torch.Tensor, **kw: object) -> torch.Tensor:
        attention.append(q.dtype)
        return sdpa(q, *args, **kw)

    monkeypatch.setattr(F, "scaled_dot_product_attention", recording)
    before = {k: v.clone() for k, v in trainer.model.state_dict().items()}
    terms = trainer.step(0)
    assert all(isinstance(v, float) and v == v for v in terms.values())
    assert all(p.dtype == torch.float32 for p in trainer.model.parameters())
    state = [t for s in trainer.optimizer.state.values() for t in s.values() if t.dim()]
    assert state and all(t.dtype == torch.float32 for t in state)
    assert any(not torch.equal(v, trainer.model.state_dict()[k]) for k, v in before.items())
    assert set(attention) <= {torch.float32}  # held in fp32 (none at all in conv BC)
    assert bool(attention) == (family in ("arps", "fast_wam"))


def test_an_fp32_plan_leaves_the_step_bit_identical() -> None:
    windows = SyntheticWindows(n=8, size=32, teacher_dim=8)
    runs = []
    for plan in (None, PrecisionPlan("bf16", "cpu")):  # bf16 without a faster op: no autocast
        cfg = tiny_cfg(teacher="jepa-mini", precision="fp32" if plan is None else "bf16")
        trainer = Trainer(cfg, windows, plan=plan)
        runs.append(([trainer.step(s) for s in range(2)], trainer.model.state_dict()))
    (losses_a, weights_a), (losses_b, weights_b) = runs
    assert losses_a == losses_b
    assert all(torch.equal(weights_a[k], weights_b[k]) for k in weights_a)


def test_a_bf16_checkpoint_records_its_plan_resumes_with_it_and_evaluates(
    tmp_path: Path, monkeypatch
) -> None:
    monkeypatch.setattr("bench.training.trainer.plan_precision", lambda *a, **k: MIXED)
    windows = SyntheticWindows(n=12, size=32)
    cfg = tiny_cfg(precision="bf16", steps=2)
    out = fit(cfg, windows, tmp_path / "ck", NORMALIZATION, progress=False)
    record = json.loads((out / "config.json").read_text())
    assert record["precision_plan"] == MIXED.to_dict()
    assert record["config"]["precision"] == "bf16"

    monkeypatch.setattr("bench.training.trainer.plan_precision", _refuse)
    longer = tiny_cfg(precision="bf16", steps=2)
    (out / "DONE").unlink()  # an interrupted run: the resume keeps the recorded plan
    assert fit(longer, windows, out, NORMALIZATION, progress=False) == out

    policy = CheckpointPolicy(out)
    assert all(p.dtype == torch.float32 for p in policy.model.parameters())


def test_the_flop_counter_sees_the_cpu_attention_kernel() -> None:
    b, h, n, d = 2, 3, 40, 8
    q = torch.randn(b, h, n, d, requires_grad=True)

    def step() -> None:
        F.scaled_dot_product_attention(q, q, q).sum().backward()

    flops = roofline.count_step_flops(step)
    forward = 2 * (2 * b * h * n * n * d)  # scores and the weighted sum
    backward = 5 * (2 * b * h * n * n * d)  # the recomputed scores and four gradients
    assert flops == {"total": forward + backward, "attention": forward + backward}
    plain = torch.utils.flop_counter.FlopCounterMode(display=False)
    with plain:
        step()
    assert plain.get_total_flops() == 0  # why the mapping exists


def test_train_throughput_json_reports_flops_and_the_gemm_fraction(
    tmp_path: Path, capsys, monkeypatch
) -> None:
    monkeypatch.setattr(roofline, "GEMM_SIZES", (32, 64))
    monkeypatch.setattr(roofline, "MIN_SECONDS", 0.0)
    data = write_synthetic_dataset(tmp_path / "data")
    sets = [f"--set={k}={v}" for k, v in {"width": 16, "head_dim": 8, "text_dim": 32}.items()]
    args = ["train-throughput", "--data", str(data), "--steps", "1", "--warmup", "0", *sets]
    assert main([*args, "--set", "batch_size=2", "--json"]) == 0
    figures = json.loads(capsys.readouterr().out)
    assert figures["flops_per_step"] > figures["attention_flops_per_step"] > 0
    assert figures["precision"] == "fp32" and figures["precision_plan"]["matmul"] == "fp32"
    assert set(figures["fraction_of_gemm"]) == {"fp32", "bf16"}
    assert all(0 < share for share in figures["fraction_of_gemm"].values())
    assert main([*args, "--set", "batch_size=2"]) == 0
    assert "GFLOP/s fp32 GEMM" in capsys.readouterr().out
