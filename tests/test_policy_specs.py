"""Policy specs: checked before an evaluation starts, and policies loaded by import path
(`module.path:factory[?key=value&...]`), evaluated on the real simulator (one task, in-domain)."""

from __future__ import annotations

import json
import pickle
from concurrent.futures import Future
from pathlib import Path
from typing import Any

import pytest
from spec_checks import assert_spec_refused, eval_args

import bench.evaluation.evaluate as evaluate_module
from bench.cli import main
from bench.commands.evaluation import EXIT_EPISODE_ERRORS
from bench.core.errors import UserError
from bench.evaluation.evaluate import evaluate, plan_episodes
from bench.policies.specs import (
    default_run_name,
    load_policy,
    parse_import_spec,
    policy_identity,
    source_hash,
)
from bench.store import DB_NAME, Store

ROOT = Path(__file__).resolve().parents[1]
QUICK = ROOT / "suites" / "quick.yaml"
TESTS = ROOT / "tests"
SPEC = "example_policy:make_policy?speed=0.5"


@pytest.fixture(autouse=True)
def from_repo_root(monkeypatch: pytest.MonkeyPatch) -> None:
    """The suite path of the commands is relative, as a user would type it."""
    monkeypatch.chdir(ROOT)


def test_missing_checkpoint_fails_before_any_output(tmp_path: Path, capsys) -> None:
    assert main(["eval", str(QUICK), "--policy", "/no/such/dir", "--results", str(tmp_path)]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err.startswith("error: policy '/no/such/dir': expected 'expert', 'random'")
    assert captured.err.count("\n") == 1  # the error line only: no progress bar before it
    assert "(no such directory)" in captured.err
    assert not (tmp_path / DB_NAME).exists()  # and no run was created in the store


MALFORMED = [
    ("no_such_module_xyz:make_policy", "no module named 'no_such_module_xyz'"),
    ("example_policy:no_such_factory", "example_policy has no attribute 'no_such_factory'"),
    ("policy_fakes:NOT_CALLABLE", "policy_fakes:NOT_CALLABLE is not callable (type int)"),
    ("policy_fakes:raising", "raised RuntimeError: weights file missing"),
    ("policy_fakes:without_act", "returned a _NoAct without act"),
    ("example_policy:make_policy?bogus=1", "raised TypeError"),
    ("example_policy:make_policy?speed", "expected key=value pairs"),
    ("example_policy:make_policy?image_sizes=1", "option 'image_sizes' is set by the harness"),
    ("example_policy:make_policy?speed=1&speed=2", "option 'speed' given twice"),
]


@pytest.mark.parametrize(("spec", "problem"), MALFORMED, ids=[m[0] for m in MALFORMED])
def test_malformed_import_specs_exit_2_naming_the_spec(
    spec: str, problem: str, tmp_path: Path, capsys
) -> None:
    assert_spec_refused(spec, problem, tmp_path, capsys)


def test_identity_holds_the_canonical_spec_and_the_weights_hash(quick_suite) -> None:
    a = "policy_fakes:hashed?digest=d1&x=1"
    with pytest.raises(UserError, match="raised TypeError"):  # `x` is not a factory argument
        load_policy(a, quick_suite)
    spec, swapped = "policy_fakes:hashed?digest=d1", "policy_fakes:hashed?digest=d2"
    fakes = source_hash(TESTS / "policy_fakes.py")
    assert policy_identity(spec, load_policy(spec, quick_suite)) == (
        f"import:policy_fakes:hashed?digest=d1@{fakes}#d1"
    )
    assert policy_identity(swapped, load_policy(swapped, quick_suite)).endswith("#d2")
    reordered = parse_import_spec("m.n:f?b=2&a=1")
    assert reordered is not None and reordered.canonical == "m.n:f?a=1&b=2"
    path = parse_import_spec("m:f?ckpt=/data/w%201.pt")
    assert path is not None and path.options == {"ckpt": "/data/w 1.pt"}
    assert parse_import_spec("random:images") is None and parse_import_spec("ckpt/dir") is None
    assert default_run_name(SPEC) == "example_policy.make_policy-speed=0.5"
    assert default_run_name("runs/ckpt_7") == "ckpt_7"


def test_factory_gets_the_suite_cameras_and_control_mode(quick_suite) -> None:
    policy = load_policy(SPEC, quick_suite)
    assert policy.image_sizes == {"third_person": (64, 64), "wrist": (64, 64)}
    assert policy.speed == 0.5


def test_import_spec_evaluates_into_the_store(tmp_path: Path, capsys, quick_suite) -> None:
    assert main(eval_args(SPEC, tmp_path)) == 0
    assert "0 errors" in capsys.readouterr().out
    store = Store(tmp_path)
    runs = store.runs_df()
    assert len(runs) == 1
    run = runs.iloc[0]
    digest = load_policy(SPEC, quick_suite).weights_hash()
    config = json.loads(run["config_json"])
    source = source_hash(TESTS / "example_policy.py")
    assert config["policy"] == f"import:{SPEC}@{source}#{digest}" and run["policy"] == SPEC
    assert run["name"] == "example_policy.make_policy-speed=0.5" and run["status"] == "done"
    episodes = store.episodes_df([run["run_id"]])
    assert len(episodes) == len(quick_suite.in_domain("PushCube-v1")) == 4
    assert episodes["error"].isna().all() and set(episodes["task"]) == {"PushCube-v1"}


class InlinePool:
    """Stands in for the spawn pool of `_execute_pool`: keeps what would travel to the workers
    (pickled and unpickled, as spawn does) and runs one worker in this process."""

    travelled: list[tuple[Any, ...]] = []

    def __init__(self, workers: int, mp_context: Any, initializer: Any, initargs: tuple) -> None:
        args = pickle.loads(pickle.dumps(initargs))
        InlinePool.travelled.append(args)
        initializer(*args)

    def __enter__(self) -> InlinePool:
        return self

    def __exit__(self, *exc: object) -> None:
        pass

    def submit(self, fn: Any, *args: Any) -> Future:
        future: Future = Future()
        future.set_result(fn(*args))
        return future


def test_workers_receive_the_spec_and_build_their_own_policy(monkeypatch, quick_suite) -> None:
    built: list[str] = []

    def counting_load(spec: str, suite: Any = None, device: str = "cpu") -> Any:
        built.append(spec)
        return load_policy(spec, suite, device)

    monkeypatch.setattr(evaluate_module, "ProcessPoolExecutor", InlinePool)
    monkeypatch.setattr(evaluate_module, "load_policy", counting_load)
    InlinePool.travelled.clear()
    job = plan_episodes(quick_suite, ["in_domain"], ["PushCube-v1"])[:1]
    outcomes: list[Any] = []
    evaluate_module._execute_pool(quick_suite, SPEC, job, 2, 8, outcomes.append)
    assert built == [SPEC]  # the worker built its policy from the spec string
    assert all(isinstance(a, str | int | None) for a in InlinePool.travelled[0])  # no object
    assert SPEC in InlinePool.travelled[0]
    assert len(outcomes) == 1 and outcomes[0].error is None


@pytest.mark.slow
def test_import_spec_in_spawned_workers(tmp_path: Path) -> None:
    """Real spawn workers import the module from the parent's sys.path (tests/ here)."""
    run_id = evaluate(QUICK, SPEC, tmp_path, "spawned", categories=["in_domain"],
                      tasks=["PushCube-v1"], workers=2, progress=False)  # fmt: skip
    episodes = Store(tmp_path).episodes_df([run_id])
    assert len(episodes) == 4 and episodes["error"].isna().all()


def test_the_documented_example_is_the_tested_one() -> None:
    example = (ROOT / "tests" / "example_policy.py").read_text()
    assert example.strip() in (ROOT / "docs" / "policies.md").read_text()


def test_retry_errors_reevaluates_only_the_failed_episodes(tmp_path: Path, capsys) -> None:
    flag = tmp_path / "server_down"
    flag.touch()
    spec = f"policy_fakes:failing_while?flag={flag}"
    args = [*eval_args(spec, tmp_path / "results"), "--name", "flaky"]
    assert main(args) == EXIT_EPISODE_ERRORS  # every episode an error: not a clean exit
    err = capsys.readouterr().err
    assert "4 of 4 episodes" in err and "policy server went away" in err, err
    assert "--retry-errors" in err
    store = Store(tmp_path / "results")
    first = store.episodes_df()
    assert len(first) == 4 and first["error"].notna().all()  # the records stay in the store
    flag.unlink()
    # A plain rerun: every episode is recorded, nothing is redone, the run still holds errors.
    assert main(args) == EXIT_EPISODE_ERRORS
    assert store.episodes_df()["error"].notna().all()
    assert main([*args, "--retry-errors"]) == 0
    again = store.episodes_df()
    assert len(again) == 4 and again["error"].isna().all()
    assert sorted(again["variant_id"]) == sorted(first["variant_id"])


def test_checkpoint_training_seed_is_read_from_its_config(tmp_path) -> None:
    """`eval --policy CKPT` stores the checkpoint's training seed with the run, so runs of one
    row evaluated by hand pool by seed in the table."""
    import json

    from bench.policies.specs import checkpoint_training_seed

    ckpt = tmp_path / "ckpt"
    ckpt.mkdir()
    (ckpt / "config.json").write_text(json.dumps({"config": {"seed": 4, "steps": 10}}))
    assert checkpoint_training_seed(str(ckpt)) == 4
    (ckpt / "config.json").write_text(json.dumps({"config": {"seed": True}}))
    assert checkpoint_training_seed(str(ckpt)) is None
    (ckpt / "config.json").write_text("not json")
    assert checkpoint_training_seed(str(ckpt)) is None
    assert checkpoint_training_seed("expert") is None
    assert checkpoint_training_seed(str(tmp_path / "missing")) is None
