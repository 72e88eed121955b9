"""`eval`: evaluate a policy over a suite into the results store."""

from __future__ import annotations

import argparse
import sys
from typing import TYPE_CHECKING

from bench.commands import add_progress_option, progress
from bench.core.devices import add_device_option
from bench.core.errors import UserError
from bench.core.vocabulary import REPLAN
from bench.tracking import (
    TrackingOptions,
    WandbSettings,
    add_tracking_options,
    session_path,
    wandb_settings,
)

if TYPE_CHECKING:
    from bench.evaluation.evaluate import EvalResult

EXIT_EPISODE_ERRORS = 3
"""Exit status of `eval` when any episode of the run ended in an error (as opposed to 2: a bad
spec, flag or file, refused before anything ran)."""

EPILOG = f"""\
exit status:
  0    every episode of the run was evaluated (successes and failures alike)
  2    a bad spec, flag or file, or a server that cannot be reached (a message names it)
  {EXIT_EPISODE_ERRORS}    an episode of the run ended in an error, neither a success nor a failure
       (e.g. a policy server that went away or replied with actions of the wrong shape). The
       records stay in the store; rerun with --retry-errors to evaluate those episodes again
  130  interrupted (rerun the same command to continue)
"""


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "eval",
        help="evaluate a policy on a suite",
        description="Run in-domain and perturbation variants, writing every "
        "episode to the results store as it finishes. Resumable.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("suite", help="suite YAML file")
    p.add_argument(
        "--policy",
        required=True,
        help="expert, random, a checkpoint directory, module.path:factory[?key=value&...] (a "
        "module on PYTHONPATH or in the current directory) or path/to/file.py:factory[?...] "
        "(any object with the Policy protocol), or ws://HOST:PORT[?timeout=S] (a policy "
        "server, e.g. serve-policy's or openpi's; docs/policies.md)",
    )
    p.add_argument(
        "--category",
        action="append",
        help="only this category (repeatable; in_domain for the clean split)",
    )
    p.add_argument("--task", action="append", help="only this task (repeatable)")
    p.add_argument("--workers", type=int, default=1, help="persistent worker processes")
    p.add_argument("--results", default="results", help="results directory (default results/)")
    p.add_argument(
        "--name",
        help="run name (default: the checkpoint's directory name or module.factory); a name "
        "given here is part of the run's identity, so a new name starts a new run",
    )
    p.add_argument("--axis", default="adhoc", help="table axis stored with the run")
    p.add_argument("--replan", type=int, default=REPLAN, help="actions executed per chunk")
    add_device_option(
        p,
        help="torch device of a checkpoint policy, in every worker: cpu (default), cuda, or auto "
        "(cuda when a GPU is available, else cpu)",
    )
    p.add_argument(
        "--no-clean-arm", action="store_true", help="skip the clean twin of every perturbed variant"
    )
    p.add_argument(
        "--connect-timeout",
        type=float,
        default=None,
        metavar="S",
        help="seconds to wait for a policy server (ws://) that refuses the connection, retrying "
        "with backoff: it may still be starting (default 60)",
    )
    p.add_argument(
        "--retry-errors",
        action="store_true",
        help="evaluate again the recorded episodes that ended in an error (a policy server that "
        "went away, a crash); their records are replaced",
    )
    add_tracking_options(p)
    add_progress_option(p)
    p.set_defaults(func=cmd_eval)


def _log(args: argparse.Namespace, name: str, run_id: str, wandb: WandbSettings | None) -> None:
    """The run's success per category and level into LOGDIR/<RESULTS>/<name>/eval (and W&B
    with --track); a checkpoint's training steps are the step."""
    from bench.tracking.evaluation import log_evaluation

    hparams = {"run": name, "axis": args.axis, "policy": args.policy, "replan": args.replan}
    session = session_path(args, args.results, name)
    options = TrackingOptions(str(session), "eval", f"{name} eval", hparams, wandb,
                              step=_checkpoint_steps(args.policy))  # fmt: skip
    log_evaluation(options, args.results, run_id)


def _checkpoint_steps(policy: str) -> int:
    """The training steps of a checkpoint directory's config, 0 for any other policy."""
    import json
    from pathlib import Path

    config = Path(policy) / "config.json"
    try:
        return int(json.loads(config.read_text())["config"]["steps"])
    except (OSError, ValueError, KeyError, TypeError):
        return 0


def cmd_eval(args: argparse.Namespace) -> int:
    # --track without wandb or without a login is refused first, before the simulator loads.
    wandb = wandb_settings(args)
    from bench.evaluation.evaluate import evaluate_run
    from bench.policies.specs import default_run_name
    from bench.store import Store

    if args.connect_timeout is not None and not args.connect_timeout >= 0:
        raise UserError(f"--connect-timeout: expected seconds >= 0, got {args.connect_timeout}")
    name = args.name or default_run_name(args.policy)
    # An explicit name enters the run config, hence the run id: `--name` starts a new run. The
    # default name does not, so runs evaluated without one keep their ids.
    config = {"axis": args.axis, **({"name": args.name} if args.name else {})}
    result = evaluate_run(
        args.suite,
        args.policy,
        args.results,
        name,
        config,
        categories=args.category,
        tasks=args.task,
        workers=args.workers,
        clean_arm=not args.no_clean_arm,
        replan=args.replan,
        device=args.device,
        retry_errors=args.retry_errors,
        progress=progress(args),
        connect_timeout=args.connect_timeout,
    )
    run_id = result.run_id
    print(what_was_done(result, args.policy))
    _log(args, name, run_id, wandb)
    df = Store(args.results).episodes_df([run_id])
    ok = int(df["success"].eq(1).sum())  # an error's success is NA (every episode may be one)
    errors = df["error"].dropna()
    print(
        f"run {run_id} ({name}): {ok}/{len(df)} successes, {len(errors)} errors; "
        f"results in {args.results}/ (perturbation-suite table --results {args.results})"
    )
    if errors.empty:
        return 0
    print(
        f"error: {len(errors)} of {len(df)} episodes of run {run_id} ended in an error (first: "
        f"{errors.iloc[0].splitlines()[0]}); their records stay in the store: rerun with "
        f"--retry-errors to evaluate them again (exit status {EXIT_EPISODE_ERRORS})",
        file=sys.stderr,
    )
    return EXIT_EPISODE_ERRORS


def what_was_done(result: EvalResult, spec: str) -> str:
    """The line saying how many episodes were stored and how many evaluated, and where a run was
    resumed, which: a rerun of an unchanged policy evaluates nothing, and should say so."""
    new = result.planned - result.stored
    retried = result.evaluated - new
    again = f", {retried} of them again (--retry-errors)" if retried > 0 else ""
    line = f"{result.stored} episodes stored, {result.evaluated} evaluated{again}"
    if not result.stored:
        return f"{line} (new run {result.run_id})"
    line += f" (resumed run {result.run_id}; pass --name to start a new run)"
    if _identity_unknown(result.identity, spec):
        line += (
            f"\nnote: the policy server at {spec} sends no policy_id or hash in its metadata, so "
            f"the {result.stored} stored episodes were reused as they are, whatever it serves now"
        )
    return line


def _identity_unknown(identity: str, spec: str) -> bool:
    """Whether the policy is a server whose identity says nothing of its code."""
    from bench.policies.remote import identity_names_code, is_remote_spec

    return is_remote_spec(spec) and not identity_names_code(identity)
