"""`perturbation-suite benchmark <name>`: speed benchmarks that print their figures.

Each benchmark is one entry of BENCHMARKS (a name, its arguments and a function returning the
figures); `benchmark all` runs every entry with its default arguments. Add a benchmark by
appending an entry.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from dataclasses import dataclass

from bench.core.vocabulary import REPLAN


@dataclass(frozen=True)
class Benchmark:
    """One `benchmark` subcommand."""

    name: str
    """Subcommand name."""
    help: str
    """One-line description, including the speed bar it is measured against."""
    add_arguments: Callable[[argparse.ArgumentParser], None]
    """Adds the benchmark's flags (each with a default, so `benchmark all` can run it)."""
    run: Callable[[argparse.Namespace], list[str]]
    """Runs it and returns the lines to print (the figures)."""


# -- table ---------------------------------------------------------------------------------------

TABLE_BAR_S = 5.0  # the ablation table over 1,000,000 episodes builds in at most this long


def _table_arguments(parser: argparse.ArgumentParser) -> None:
    from bench.benchmarks.report import TableBenchmarkArgs

    defaults = TableBenchmarkArgs()
    parser.add_argument("--rows", type=int, default=defaults.rows, help="synthetic episode rows")
    parser.add_argument("--runs", type=int, default=defaults.runs, help="runs (table rows)")
    parser.add_argument("--seed", type=int, default=defaults.seed, help="seed of the outcomes")
    parser.add_argument(
        "--seeds", type=int, default=defaults.seeds, help="training seeds (runs) per table row"
    )
    parser.add_argument(
        "--write", action="store_true", help="also time writing the files and plots"
    )


def _table_run(args: argparse.Namespace) -> list[str]:
    from bench.benchmarks.report import TableBenchmarkArgs, benchmark_table

    figures = benchmark_table(
        TableBenchmarkArgs(args.rows, args.runs, args.seed, args.write, args.seeds)
    )
    rows, build = int(figures["rows"]), figures["build_s"]
    verdict = "within" if build <= TABLE_BAR_S else "OVER"
    per_row = f" ({int(figures['table_rows'])} rows x {args.seeds} seeds)" if args.seeds > 1 else ""
    lines = [
        f"table: {rows:,} synthetic episodes over {int(figures['runs'])} runs{per_row} "
        f"(generated and stored in {figures['generate_s']:.1f} s)",
        f"table: build_table {build:.2f} s wall, {figures['build_cpu_s']:.2f} s CPU ({verdict} "
        f"the {TABLE_BAR_S:.0f} s bar at 1,000,000 rows)",
    ]
    if "write_s" in figures:
        lines.append(f"table: write_table (md, 2 csv, tex, 3 png) {figures['write_s']:.2f} s")
    return lines


# -- simulator and rollouts (bench/benchmarks/sim.py) --------------------------------------------

RENDER_BAR = 3.0  # render on demand: >= 3x the episodes/hour of rendering every step
HARNESS_BAR = 0.10  # the evaluation harness: <= 10 % slower than a bare loop
WORKERS_BAR = 1.7  # 2 workers on 2 cores: >= 1.7x the episodes/hour of 1


def _suite_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--suite", default="suites/quick.yaml", help="suite YAML file")
    parser.add_argument("--task", default="PushCube-v1", help="task (where one is used)")


def _env_run(args: argparse.Namespace) -> list[str]:
    from bench.benchmarks.sim import env_timings

    return [
        f"env {r['task']}: make {r['make_s']:.2f} s, reset {r['reset_ms']:.1f} ms, "
        f"step {r['step_ms']:.2f} ms, render (2 cameras) {r['render_ms']:.1f} ms"
        for r in env_timings(args.suite)
    ]


def _render_run(args: argparse.Namespace) -> list[str]:
    from bench.benchmarks.sim import render_on_demand

    r = render_on_demand(args.suite, args.task)
    a, b = r["on_demand"], r["every_step"]
    verdict = "meets" if r["ratio"] >= RENDER_BAR else "BELOW"
    return [
        f"render: on demand {a['episodes_per_hour']:.0f} ep/h "
        f"({a['successes']}/{a['episodes']} successes), every step "
        f"{b['episodes_per_hour']:.0f} ep/h ({b['successes']}/{b['episodes']})",
        f"render: ratio {r['ratio']:.2f}x ({verdict} the {RENDER_BAR:.0f}x bar; expert "
        "replayed in chunks of 8)",
    ]


def _harness_run(args: argparse.Namespace) -> list[str]:
    from bench.benchmarks.sim import harness_overhead

    r = harness_overhead(args.suite)
    verdict = "within" if r["overhead"] <= HARNESS_BAR else "OVER"
    runs = lambda xs: ", ".join(f"{x:.1f}" for x in xs)  # noqa: E731
    return [
        f"harness: {r['episodes']} episodes (in-domain and every category), each side in a "
        f"fresh process, bare loop "
        f"{r['bare_s']:.1f} s (runs {runs(r['bare_runs'])}), evaluate() {r['harness_s']:.1f} s "
        f"(runs {runs(r['harness_runs'])}): overhead {100 * r['overhead']:+.1f} % "
        f"({verdict} the {100 * HARNESS_BAR:.0f} % bar)",
        f"harness: inside the rollouts (sum of per-episode medians) bare "
        f"{r['bare_episodes_s']:.1f} s, evaluate() {r['harness_episodes_s']:.1f} s; median "
        f"paired difference {r['paired_episode_ms']:+.1f} ms per episode",
    ]


def _workers_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--suite", default="suites/quick.yaml", help="suite YAML file")
    parser.add_argument("--task", default=None, help="one task only (default: every task)")
    parser.add_argument(
        "--category",
        action="append",
        help="evaluate only this category (repeatable; in_domain included; default: all)",
    )


def _workers_run(args: argparse.Namespace) -> list[str]:
    from bench.benchmarks.sim import worker_scaling

    r = worker_scaling(args.suite, args.task, tuple(args.category) if args.category else None)
    verdict = "meets" if r["steady_speedup"] >= WORKERS_BAR else "BELOW"
    one, two = r[1], r[2]
    return [
        f"workers: {one['episodes']} episodes; end to end (start-up included) 1 worker "
        f"{one['episodes_per_hour']:.0f} ep/h, 2 workers {two['episodes_per_hour']:.0f} ep/h "
        f"= {r['speedup']:.2f}x",
        f"workers: steady (every worker warm) 1 worker {one['steady_per_hour']:.0f} ep/h, "
        f"2 workers {two['steady_per_hour']:.0f} ep/h = {r['steady_speedup']:.2f}x "
        f"({verdict} the {WORKERS_BAR}x bar)",
        f"workers: 1 worker held to one core (LP_NUM_THREADS=1) "
        f"{r['one_core']['steady_per_hour']:.0f} ep/h steady: 2 workers = "
        f"{r['steady_speedup_per_core']:.2f}x of one core",
    ]


def _collect_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--suite", default="suites/maniskill_plus.yaml", help="suite YAML file")
    parser.add_argument("--task", action="append", help="only this task (repeatable)")
    parser.add_argument("--episodes", type=int, default=10, help="demos per task and run")


def _collect_run(args: argparse.Namespace) -> list[str]:
    from bench.benchmarks.sim import collection_rates

    return [
        f"collect {r['task']}: 1 worker {r['demos_per_min_1']:.1f} demos/min, 2 workers "
        f"{r['demos_per_min_2']:.1f} demos/min ({r['episodes']} demos each, start-up "
        f"included; expert failures {r['failures_1']} / {r['failures_2']}); "
        f"{r['mb_per_100']:.0f} MB per 100 demos"
        for r in collection_rates(args.suite, args.task, args.episodes)
    ]


def _profile_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--suite", default="suites/quick.yaml", help="suite YAML file")
    parser.add_argument("--policy", default="random", help="policy spec (as eval --policy)")
    parser.add_argument("--episodes", type=int, default=24, help="episodes sampled from the plan")
    parser.add_argument("--replan", type=int, default=REPLAN, help="actions executed per chunk")
    parser.add_argument("--workers", type=int, default=2, help="workers of the projection")


def _profile_run(args: argparse.Namespace) -> list[str]:
    from bench.benchmarks.sim import eval_profile

    r = eval_profile(args.suite, args.policy, args.episodes, args.replan, args.workers)
    total = sum(r["seconds"].values())
    lines = [
        f"eval-profile: {r['episodes']} of the suite's {r['suite_episodes']} episodes "
        f"({r['steps']} steps), {r['episode_s']:.2f} s per episode in one process"
    ]
    for phase, seconds in sorted(r["seconds"].items(), key=lambda kv: -kv[1]):
        count = r["counts"][phase]
        lines.append(
            f"eval-profile:   {phase:<22} {seconds:7.1f} s  {100 * seconds / total:5.1f} %  "
            f"({count} x {1000 * seconds / count:.1f} ms)"
        )
    lines.append(
        f"eval-profile: whole suite on {r['workers']} workers ~ {r['projected_s'] / 60:.0f} min "
        f"({r['suite_episodes']} episodes x {r['episode_s']:.2f} s / {r['workers']} + "
        f"{r['start_up_s']:.0f} s start-up; a projection, not a measurement)"
    )
    return lines


BENCHMARKS: list[Benchmark] = [
    Benchmark(
        "table",
        "build time of the ablation table over synthetic episodes (bar: <= 5 s at 1M rows)",
        _table_arguments,
        _table_run,
    ),
    Benchmark("env", "make / reset / step / render times per task", _suite_arguments, _env_run),
    Benchmark(
        "render",
        f"render on demand vs every step (bar: >= {RENDER_BAR:.0f}x episodes/h)",
        _suite_arguments,
        _render_run,
    ),
    Benchmark(
        "harness",
        f"evaluation vs a bare loop (bar: <= {100 * HARNESS_BAR:.0f} % slower)",
        _suite_arguments,
        _harness_run,
    ),
    Benchmark(
        "workers",
        f"2 workers vs 1 (bar: >= {WORKERS_BAR}x episodes/h)",
        _workers_arguments,
        _workers_run,
    ),
    Benchmark(
        "collect",
        "demos/min per task with 1 and 2 workers, MB per 100 demos",
        _collect_arguments,
        _collect_run,
    ),
    Benchmark(
        "eval-profile",
        "where an evaluation's time goes (scene builds, resets, renders, policy queries, physics)",
        _profile_arguments,
        _profile_run,
    ),
]


# -- command -------------------------------------------------------------------------------------


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "benchmark",
        help="speed benchmarks (print their figures)",
        description="Speed benchmarks; each prints its figures and the bar it is held to. "
        "`benchmark all` runs every one with its default arguments.",
    )
    sub = parser.add_subparsers(dest="benchmark", metavar="BENCHMARK", required=True)
    for bench in BENCHMARKS:
        # argparse %-formats `help` (never a plain description), so a literal % is doubled there.
        p = sub.add_parser(bench.name, help=escape_percent(bench.help), description=bench.help)
        bench.add_arguments(p)
        p.set_defaults(func=lambda args, bench=bench: _print(bench.run(args)))
    everything = sub.add_parser("all", help="every benchmark with its default arguments")
    everything.set_defaults(func=run_all)


def escape_percent(text: str) -> str:
    """`text` as an argparse help string: argparse expands `%(default)s`-style fields in help, so
    the `%` of "10 % slower" would otherwise swallow the following characters into a format."""
    return text.replace("%", "%%")


def _print(lines: list[str]) -> int:
    print("\n".join(lines), flush=True)
    return 0


def run_all(args: argparse.Namespace) -> int:
    """Runs every registered benchmark with the defaults of its flags."""
    for bench in BENCHMARKS:
        parser = argparse.ArgumentParser(prog=f"benchmark {bench.name}")
        bench.add_arguments(parser)
        _print(bench.run(parser.parse_args([])))
    return 0
