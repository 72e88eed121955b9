"""`experts`, `collect` and `corpus`: scripted experts, demonstration datasets and the
pretraining corpus."""

from __future__ import annotations

import argparse
import json

from bench.commands import NO_BAR_HELP, add_progress_option, progress


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "experts",
        help="success rate of the scripted experts",
        description="Run each task's scripted expert on N in-domain seeds and print "
        "its success rate and mean episode length.",
    )
    p.add_argument("suite", help="suite YAML file")
    p.add_argument("--task", help="only this task")
    p.add_argument("--seeds", type=int, default=20, help="episodes per task")
    p.add_argument("--json", action="store_true", help="print JSON")
    add_progress_option(p, NO_BAR_HELP)
    p.set_defaults(func=cmd_experts)

    p = sub.add_parser(
        "collect",
        help="record expert demonstrations",
        description="Record successful in-domain expert episodes (both cameras at "
        "every step, proprio, actions). Resumable: reruns skip recorded episodes.",
    )
    p.add_argument("suite", help="suite YAML file")
    p.add_argument("--episodes", type=int, required=True, help="demos per task")
    p.add_argument("--out", required=True, help="dataset directory")
    p.add_argument("--workers", type=int, default=1, help="parallel worker processes")
    p.add_argument("--task", action="append", help="only this task (repeatable)")
    p.add_argument(
        "--hold-steps",
        type=int,
        default=None,
        help="steps of holding still recorded after the expert's first success, in tasks whose "
        "success needs rest (PickCube, StackCube, ...), so chunks reaching past it are "
        "supervised (default 16; docs/data.md)",
    )
    add_progress_option(p)
    p.set_defaults(func=cmd_collect)

    p = sub.add_parser(
        "corpus",
        help="record a pretraining corpus of the other tasks (broad teachers)",
        description="Record video of the built-in tasks the evaluated suite does not hold "
        "(scripted experts, experts with action noise, exploratory motion) under camera, light, "
        "table/floor and distractor randomisation kept clear of every level of that suite, "
        "until the corpus holds the profile's camera frames; writes OUT/meta.json (recipe, "
        "sizes, content hash, every episode's record). Resumable: reruns record only what is "
        "missing. Broad teachers (jepa-broad, dino-broad) are pretrained on it "
        "(docs/teachers.md).",
    )
    p.add_argument("out", help="corpus directory")
    p.add_argument("--profile", default="quick", help="quick, mini or paper (the frame count)")
    p.add_argument(
        "--suite",
        default=None,
        help="the evaluated suite whose tasks and levels the corpus keeps clear of "
        "(default suites/quick_push.yaml)",
    )
    p.add_argument("--frames", type=int, help="camera frames in place of the profile's")
    p.add_argument(
        "--demos",
        help="demonstrations to size the corpus against: their frame count and the ratio go "
        "into meta.json",
    )
    p.add_argument(
        "--render-threads",
        type=int,
        default=1,
        help="rasteriser threads of the CPU renderer (LP_NUM_THREADS; default 1: one core)",
    )
    add_progress_option(p)
    p.set_defaults(func=cmd_corpus)


def cmd_experts(args: argparse.Namespace) -> int:
    from bench.data.collect import expert_success

    rows = expert_success(args.suite, args.seeds, [args.task] if args.task else None)
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    for r in rows:
        print(
            f"{r['task']:<18} success {r['successes']}/{r['episodes']} "
            f"({100 * r['success_rate']:.1f}%)  mean length {r['mean_steps']:.1f} steps "
            f"(longest success {r['max_steps_success']})  "
            f"{r['seconds_per_episode']:.2f} s/episode"
        )
    return 0


def cmd_collect(args: argparse.Namespace) -> int:
    from bench.data.collect import HOLD_STEPS, collect

    hold = HOLD_STEPS if args.hold_steps is None else args.hold_steps
    report = collect(
        args.suite,
        args.episodes,
        args.out,
        workers=args.workers,
        tasks=args.task,
        hold_steps=hold,
        progress=progress(args),
    )
    print(report.summary())
    return 0


def cmd_corpus(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from bench.data.corpus import DEFAULT_SUITE, collect_corpus
    from bench.data.corpus_recipe import recipe_for

    recipe = recipe_for(args.profile)
    if args.frames is not None:
        recipe = replace(recipe, frames=args.frames)
    report = collect_corpus(
        args.out,
        args.profile,
        args.suite or DEFAULT_SUITE,
        recipe=recipe,
        demos=args.demos,
        render_threads=args.render_threads,
        progress=progress(args),
    )
    print(report.summary())
    return 0
