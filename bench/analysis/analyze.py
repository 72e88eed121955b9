"""`analyze`: the state analyses of the ARPS report for trained checkpoints side by side.

- neighbours: nearest state neighbours and the cosine of their future end-effector trajectories
  (`bench.analysis.neighbours`), with random-state and random-neighbour baselines;
- invariance: clean vs re-rendered / corrupted states of one simulator state, normalised by the
  between-scene distance, beside the stored success change per category
  (`bench.analysis.invariance`);
- noise: closed-loop success with Gaussian noise of 0, 0.25, 0.5, 1 x the state RMS added to Z_t
  (`bench.analysis.noise`).

Writes `<out>/state_analyses.{md,csv}`, `<out>/state_noise_episodes.csv` (one row per episode of
the noise intervention) and the plots `<out>/state_{neighbours,invariance,noise}.png`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

from bench.analysis import invariance, neighbours, noise, output
from bench.analysis.invariance import scene_variants
from bench.analysis.neighbours import draw_samples
from bench.analysis.states import encode, state_rms
from bench.core.errors import UserError
from bench.core.files import atomic_write_text
from bench.core.vocabulary import REPLAN
from bench.policies.checkpoint import CheckpointPolicy
from bench.sim.env import EnvPool
from bench.suite import load_suite

ANALYSES = ("neighbours", "invariance", "noise")
DOSES = (0.0, 0.25, 0.5, 1.0)


@dataclass
class AnalyzeArgs:
    """What `analyze` runs, and where it writes."""

    policies: list[Path]
    """Checkpoint directories; each policy is named by its directory name."""
    data: Path
    """Dataset directory: the neighbour samples and the state RMS come from its episodes."""
    suite: Path
    """Suite YAML: invariance scenes and levels, and the noise intervention's variants."""
    out: Path = Path("results/analyses")
    """Output directory of the table and plots."""
    analyses: tuple[str, ...] = ANALYSES
    """Which of neighbours, invariance, noise to run."""
    samples: int = 256
    """Neighbour samples (evenly spaced windows of the val split, or of all episodes)."""
    variants_per_category: int = 4
    """Noise intervention: variants per category (and in-domain), evenly spaced."""
    scenes: int = 4
    """Invariance: in-domain scenes per task (at least 2)."""
    warmup_steps: int = 8
    """Invariance: expert steps before the simulator state is saved and re-rendered."""
    doses: tuple[float, ...] = DOSES
    """Noise intervention: noise scales in units of the state RMS."""
    replan: int = REPLAN
    """Noise intervention: actions executed per chunk (as in evaluation)."""
    results: Path | None = None
    """Results store to read each checkpoint's success change per category from (optional)."""
    echo: Callable[[str], None] = field(default=print, repr=False)
    """Progress lines go here."""
    progress: bool = True
    """Echo the per-scene (invariance) and per-variant (noise) progress lines; the results and
    the files written are echoed either way."""
    pool: Any = field(default=None, repr=False)
    """An `EnvPool` of the same suite to reuse (building scenes takes seconds); it stays open."""

    def validate(self) -> AnalyzeArgs:
        unknown = [a for a in self.analyses if a not in ANALYSES]
        if unknown or not self.analyses:
            raise UserError(f"--analyses: expected some of {', '.join(ANALYSES)}, got {unknown}")
        if not self.policies:
            raise UserError("--policies: expected at least one checkpoint directory")
        for name in ("samples", "variants_per_category", "scenes", "replan"):
            if getattr(self, name) < 1:
                raise UserError(f"--{name.replace('_', '-')}: expected >= 1")
        if self.warmup_steps < 0:
            raise UserError("--warmup-steps: expected >= 0")
        if not self.doses or any(not math.isfinite(d) or d < 0 for d in self.doses):
            raise UserError(f"--doses: expected finite values >= 0, got {list(self.doses)}")
        names = [Path(p).name for p in self.policies]
        if len(set(names)) != len(names):
            raise UserError(f"--policies: checkpoint directory names must differ, got {names}")
        return self


def analyze(args: AnalyzeArgs) -> pd.DataFrame:
    """Runs the chosen analyses for every checkpoint; returns the tidy table and writes it."""

    args.validate()
    simulated = {"invariance", "noise"} & set(args.analyses)
    suite = load_suite(args.suite) if simulated else None  # a bad suite fails before any work
    if suite is not None and "invariance" in args.analyses:
        scene_variants(suite, args.scenes)
    policies = {Path(p).name: CheckpointPolicy(p) for p in args.policies}
    stateful = {"neighbours", "noise"} & set(args.analyses)
    blind = [str(p.path) for p in policies.values() if p.cfg.blind]
    if stateful and blind:  # refused before any rendering: these analyses read the state
        raise UserError(
            f"--policies: {', '.join(blind)}: the blind control reads no images and has no "
            f"state for {', '.join(sorted(stateful))}; give it to `--analyses invariance` only"
        )
    header = [f"- policies: {', '.join(f'`{n}` ({p.path})' for n, p in policies.items())}"]
    rows: list[dict] = []
    rms: dict[str, float] = {}
    rms_samples = 0
    if {"neighbours", "noise"} & set(args.analyses):
        samples, states = _sample_states(args, policies, header)
        rms, rms_samples = {name: state_rms(z) for name, z in states.items()}, len(samples.keys)
        if "neighbours" in args.analyses:
            rows += neighbours.neighbour_rows(samples, states)
            scores = ", ".join(f"{r['policy']} {r['value']:.3f}" for r in rows)
            args.echo(f"neighbours: trajectory cosine {scores}")
    episodes = None
    if suite is not None:
        env_rows, episodes = _simulated(args, suite, policies, rms, rms_samples, header)
        rows += env_rows
    df = pd.DataFrame(rows, columns=list(output.COLUMNS))
    _write(args, df, episodes, header)
    return df


def _sample_states(args: AnalyzeArgs, policies: dict, header: list[str]) -> tuple[Any, dict]:
    """The neighbour samples of the dataset and every policy's states on them."""

    samples = draw_samples(args.data, args.samples)
    header.append(
        f"- neighbour samples: {len(samples.keys)} of the {samples.available} windows of the "
        f"{samples.split} split of `{args.data}`"
    )
    states = {
        name: encode(
            policy,
            samples.third_person,
            samples.wrist,
            samples.proprio,
            samples.instructions,
            str(args.data),
        )
        for name, policy in policies.items()
    }
    return samples, states


def _simulated(
    args: AnalyzeArgs,
    suite: Any,
    policies: dict,
    rms: dict[str, float],
    rms_samples: int,
    header: list[str],
) -> tuple[list[dict], pd.DataFrame | None]:
    """The analyses that need the simulator, on one pool of scenes."""

    header.append(f"- suite: `{suite.path}` (hash {suite.raw_hash})")
    pool = args.pool or EnvPool(suite)
    if pool.suite.raw_hash != suite.raw_hash:
        raise ValueError(f"the EnvPool given is of suite {pool.suite.path}, not {suite.path}")
    rows, episodes = [], None
    tick = args.echo if args.progress else _silent
    try:
        if "invariance" in args.analyses:
            rows += invariance.invariance_rows(
                policies, suite, pool, args.scenes, args.warmup_steps, args.results, tick
            )
        if "noise" in args.analyses:
            variants = noise.stratified_variants(suite, args.variants_per_category)
            doses = tuple(sorted(set(args.doses)))
            header.append(
                f"- noise intervention: {len(variants)} variants x doses "
                f"{', '.join(f'{d:g}' for d in doses)}, replan {args.replan}"
            )
            episodes = noise.run_noise(policies, rms, variants, doses, pool, args.replan, tick)
            rows += noise.noise_rows(episodes, rms, doses, rms_samples)
    finally:
        if args.pool is None:
            pool.close()
    return rows, episodes


def _write(
    args: AnalyzeArgs, df: pd.DataFrame, episodes: pd.DataFrame | None, header: list[str]
) -> None:

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    written = [
        atomic_write_text(out / "state_analyses.md", output.markdown(df, header)),
        output.write_csv(out / "state_analyses.csv", df),
    ]
    if episodes is not None:
        written.append(output.write_csv(out / "state_noise_episodes.csv", episodes))
    plots = {
        "neighbours": output.plot_neighbours,
        "invariance": output.plot_invariance,
        "noise": output.plot_noise,
    }
    for name in args.analyses:
        written.append(plots[name](df, out / f"state_{name}.png"))
    args.echo("wrote " + ", ".join(str(p) for p in written))


def _silent(line: str) -> None:
    """An echo that prints nothing (`--no-progress`)."""
