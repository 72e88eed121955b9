"""Stored episodes replayed as rerun recordings, one `.rrd` file per episode.

An episode in the results store is fully determined by its variant, seed, policy and the run's
replan interval, so it is re-simulated rather than stored as video: the replay runs through the
same rollout engine (`bench.sim.rollout.run_episode`) with an observer that logs everything on a
`step` timeline, and its outcome is checked against the stored one. A mismatch means the store
and the code disagree; it is reported, never hidden.

Entities, on the `step` timeline (state k is what the policy saw before action k):
- `camera/third_person`, `camera/wrist`: the observation images at states 0..T (perturbed and
  corrupted exactly as the policy saw them).
- `action/executed`: the action applied at step k, k = 0..T-1, one series per dimension.
- `action/predicted/q<step>`: the chunk predicted at the query of state `step`, laid over the
  steps it would cover; every chunk's series share the legend entry `predicted`.
- `success`: the rollout's success flag at states 0..T (0.0 at state 0, before any step).
- `gripper/opening`, `gripper/grasped`, `world/ee_path`, `world/ee`, `world/object`,
  `world/goal`: gripper state and the end-effector path in 3D, at states 0..T.
- `world/workspace`: the task's workspace on the table as a wireframe box, static; the 3D view's
  eye looks at the box around it and the episode's positions.
- `state/Z` (tokens x channels, uint8), `state/Z_pca` (the first 3 principal components of every
  token as RGB) and `state/Z_pc` (the 3 components of the mean token): the predictive state of
  ARPS policies at each query, when the policy exposes `last_state`.
- `info/instruction`, `info/variant`, `info/episode`: text, static.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import rerun as rr
import rerun.blueprint as rrb

from bench.core.errors import UserError
from bench.core.files import atomic_path
from bench.core.vocabulary import VIEWS
from bench.policies.protocol import Observation, Policy
from bench.policies.specs import (
    identity_needs_policy,
    is_identity_of,
    load_policy,
    policy_identity,
)
from bench.sim.env import EnvPool
from bench.sim.rollout import EpisodeOutcome, run_episode
from bench.store import ARMS, Store
from bench.suite import Suite, Variant, load_suite
from bench.tasks import DEFAULT_WORKSPACE

TIMELINE = "step"
APPLICATION_ID = "arps-bench"
CAMERAS = VIEWS
PCS = 3  # principal components of the predictive state shown per token
PREDICTED = "predicted"  # the one legend entry of every predicted chunk's series
WORKSPACE_HEIGHT = 0.4  # metres above the table top (z = 0) that the workspace box spans
_EYE_DIRECTION = np.array([1.0, 0.9, 0.75])  # eye from the front right, above the table
_EYE_DISTANCE = 2.6  # eye distance in half-diagonals of the framed box (fits a narrow panel)
_NAMESPACE = uuid.UUID("5b0c3a53-6a40-4d7e-9a55-0e3f1b1f6c2a")  # recording ids from episode keys
_PALETTE = ((230, 85, 65), (70, 160, 90), (65, 120, 220), (200, 160, 40), (150, 90, 200))


@dataclass
class InspectArgs:
    """What `perturbation-suite inspect` replays and where it writes."""

    results: Path
    """Results directory holding `store.sqlite`."""
    out: Path
    """Output directory; recordings go to `out/<run name>/<variant>__<arm>.rrd`."""
    run: str | None = None
    """Run id, unique run-id prefix or run name; None picks the most recently updated run."""
    failures: bool = False
    """Only episodes whose stored outcome is a failure (success False; errors are excluded)."""
    variants: list[str] = field(default_factory=list)
    """Only these variant ids (both arms unless `arm` is set)."""
    arm: str | None = None
    """Only this arm (`perturbed` or `clean`)."""
    limit: int | None = None
    """At most this many episodes, in store order (variant id, arm)."""
    spawn: bool = False
    """Open the recordings in a rerun viewer afterwards, where one can be started."""


@dataclass
class Replay:
    """A stored episode and its re-simulation."""

    variant_id: str
    arm: str
    stored_success: bool | None
    stored_steps: int
    stored_error: str | None
    outcome: EpisodeOutcome
    path: Path

    @property
    def matches(self) -> bool:
        """The replay reproduced the stored outcome: success, step count and error-ness."""
        o = self.outcome
        return (
            o.success == self.stored_success
            and o.steps == self.stored_steps
            and (o.error is None) == (self.stored_error is None)
        )

    def line(self) -> str:
        """One line: stored vs replayed, and the file."""
        o = self.outcome
        stored = _outcome_text(self.stored_success, self.stored_steps, self.stored_error)
        replayed = _outcome_text(o.success, o.steps, o.error)
        tag = "ok      " if self.matches else "MISMATCH"
        return f"{tag} {self.variant_id} {self.arm}: stored {stored} | replayed {replayed}"


@dataclass
class InspectReport:
    """What `inspect` did: the run, every replay and the viewer status."""

    run_id: str
    run_name: str
    out_dir: Path
    replays: list[Replay]
    viewer: str = ""

    @property
    def mismatches(self) -> list[Replay]:
        return [r for r in self.replays if not r.matches]

    def open_hint(self) -> str:
        """How to open the recordings (one file, or all of the run's directory)."""
        where = "" if shutil.which("rerun") else f"  (`rerun` is `{sys.executable} -m rerun`)"
        if len(self.replays) == 1:
            return f"open it with: rerun {self.replays[0].path}{where}"
        return f"open them with: rerun {self.out_dir}/*.rrd{where}"


def _outcome_text(success: bool | None, steps: int, error: str | None) -> str:
    if error is not None:
        return f"error after {steps} steps ({error})"
    return f"{'success' if success else 'failure'} in {steps} steps"


# -- choosing what to replay ---------------------------------------------------------------------


def resolve_run(store: Store, run: str | None) -> str:
    """The run id for `run` (id, unique id prefix or name); the latest-updated run when None."""
    runs = store.runs_df()
    if runs.empty:
        raise UserError(f"{store.path}: the store holds no runs; evaluate a policy first")
    if run is None:
        return str(runs.sort_values(["updated_at", "run_id"]).iloc[-1]["run_id"])
    if run in set(runs["run_id"]):
        return run
    for candidates in (runs[runs["name"] == run], runs[runs["run_id"].str.startswith(run)]):
        if len(candidates) == 1:
            return str(candidates.iloc[0]["run_id"])
        if len(candidates) > 1:
            ids = ", ".join(candidates["run_id"])
            raise UserError(f"--run {run!r} matches {len(candidates)} runs ({ids}); pass a run id")
    known = ", ".join(f"{r.name} ({r.run_id})" for r in runs.itertuples())
    raise UserError(f"{store.path}: no run with id or name {run!r} (runs: {known})")


def select_episodes(episodes: pd.DataFrame, args: InspectArgs) -> pd.DataFrame:
    """The stored episodes that `args` asks for, in store order."""
    if args.failures and args.variants:
        raise UserError("--failures and --variant select episodes differently: pass one of them")
    if args.arm is not None and args.arm not in ARMS:
        raise UserError(f"--arm must be one of {', '.join(ARMS)}, got {args.arm!r}")
    if args.limit is not None and args.limit < 1:
        raise UserError(f"--limit must be a positive number of episodes, got {args.limit}")
    chosen = episodes
    if args.failures:
        chosen = chosen[chosen["success"].eq(False).fillna(False).astype(bool)]
    if args.variants:
        unknown = sorted(set(args.variants) - set(episodes["variant_id"]))
        if unknown:
            some = ", ".join(sorted(set(episodes["variant_id"]))[:5])
            raise UserError(
                f"--variant: {', '.join(unknown)} not recorded in this run (it has e.g. {some})"
            )
        chosen = chosen[chosen["variant_id"].isin(args.variants)]
    if args.arm is not None:
        chosen = chosen[chosen["arm"] == args.arm]
    return chosen.head(args.limit) if args.limit else chosen


def replay_setup(info: dict[str, Any]) -> tuple[Suite, Policy, int]:
    """The suite, policy and replan interval of a run, checked against what the run stored."""

    where = f"run {info['run_id']} ({info['name']})"
    if not info.get("suite_path"):
        raise UserError(f"{where}: the run stores no suite path, so it cannot be replayed")
    if not Path(info["suite_path"]).is_file():
        raise UserError(
            f"{where}: its suite file {info['suite_path']} is not found from {Path.cwd()} "
            "(a relative path is relative to where the evaluation ran)"
        )
    suite = load_suite(info["suite_path"])
    if suite.raw_hash != info["suite_hash"]:
        raise UserError(
            f"{where}: {info['suite_path']} has changed since the run (suite hash "
            f"{suite.raw_hash}, the run used {info['suite_hash']}); its episodes cannot be replayed"
        )
    config = info["config"]
    replan = config.get("replan")
    if not isinstance(replan, int) or replan < 1:
        raise UserError(f"{where}: config.replan must be a positive integer, got {replan!r}")
    spec = info["policy"]
    # An import spec's identity includes the weights_hash of the object it builds (a policy
    # server's, its metadata), so it is built first; a checkpoint is loaded only once its files
    # are known to be the evaluated ones.
    policy = load_policy(spec, suite) if identity_needs_policy(spec) else None
    if not is_identity_of(config.get("policy"), spec, policy):
        identity = policy_identity(spec, policy)
        raise UserError(
            f"{where}: policy {spec!r} is now {identity}, the run evaluated "
            f"{config['policy']}; its episodes cannot be replayed with it"
        )
    return suite, policy if policy is not None else load_policy(spec, suite), replan


# -- recording one episode -----------------------------------------------------------------------


def action_names(dim: int) -> list[str]:
    """Series names of the action dimensions (pd_ee_delta_pos: translation and gripper)."""
    return ["dx", "dy", "dz", "gripper"] if dim == 4 else [f"a{i}" for i in range(dim)]


def _colors(n: int, alpha: int = 255) -> list[tuple[int, int, int, int]]:
    return [(*_PALETTE[i % len(_PALETTE)], alpha) for i in range(n)]


class EpisodeRecorder:
    """Rollout observer that logs one episode into a rerun recording stream."""

    every_frame = True

    def __init__(self, rec: Any) -> None:
        self.rec = rec
        self.ee_path: list[np.ndarray] = []
        self.world_points: list[np.ndarray] = []  # every 3D position logged, for the framing
        self.states: list[tuple[int, np.ndarray]] = []  # (query step, Z [M, C])
        self.queries = 0
        self._state_step = -1  # last state index logged
        self._styled = False

    def on_query(self, step: int, obs: Observation, chunk: np.ndarray, policy: Any) -> None:
        first = self.queries == 0
        if first:
            self.rec.log("info/instruction", rr.TextDocument(obs.instruction), static=True)
        self.queries += 1
        self._log_state(step, obs)
        if first:  # the rollout's success flag before its first step
            self.rec.log("success", rr.Scalars([0.0]))
        self._style_actions(chunk.shape[1])
        entity = f"action/predicted/q{step:04d}"
        dim = chunk.shape[1]
        self.rec.log(
            entity, rr.SeriesLines(colors=_colors(dim, 110), names=[PREDICTED] * dim), static=True
        )
        self.rec.send_columns(
            entity,
            indexes=[rr.TimeColumn(TIMELINE, sequence=np.arange(step, step + len(chunk)))],
            columns=rr.Scalars.columns(scalars=np.asarray(chunk, np.float64)),
        )
        z = getattr(policy, "last_state", None)
        if z is not None:
            first = self.states[0][1].shape if self.states else None
            self.states.append((step, _check_state(z, step, first)))

    def on_step(
        self, step: int, obs: Observation | None, action: np.ndarray, success: bool
    ) -> None:
        self.rec.set_time(TIMELINE, sequence=step - 1)  # the action taken from state step - 1
        self.rec.log("action/executed", rr.Scalars(np.asarray(action, np.float64)))
        self.rec.set_time(TIMELINE, sequence=step)
        self.rec.log("success", rr.Scalars([float(success)]))
        if obs is not None:
            self._log_state(step, obs)

    def _style_actions(self, dim: int) -> None:
        if self._styled:
            return
        self._styled = True
        self.rec.log(
            "action/executed",
            rr.SeriesLines(colors=_colors(dim), names=action_names(dim), widths=2.5),
            static=True,
        )
        self.rec.log("success", rr.SeriesLines(names=["success"], widths=2.5), static=True)
        self.rec.log("gripper/opening", rr.SeriesLines(names=["opening (m)"]), static=True)
        self.rec.log("gripper/grasped", rr.SeriesLines(names=["grasped"]), static=True)

    def _log_state(self, step: int, obs: Observation) -> None:
        """Images, gripper and the 3D scene at state `step` (once per state)."""
        if step == self._state_step:
            return
        self._state_step = step
        self.rec.set_time(TIMELINE, sequence=step)
        for cam in CAMERAS:
            if cam in obs.images:
                image = rr.Image(obs.images[cam], color_model="RGB", magnification_filter="Nearest")
                self.rec.log(f"camera/{cam}", image)
        proprio = np.asarray(obs.proprio, np.float64)
        self.rec.log("gripper/opening", rr.Scalars([proprio[14]]))
        priv = obs.privileged
        if "is_grasped" in priv:
            self.rec.log("gripper/grasped", rr.Scalars([float(priv["is_grasped"])]))
        self.ee_path.append(proprio[7:10])
        self.rec.log("world/ee_path", rr.LineStrips3D([np.stack(self.ee_path)], radii=0.002))
        self.rec.log(
            "world/ee", rr.Points3D([proprio[7:10]], radii=0.008, colors=[(240, 240, 240)])
        )
        self.world_points.append(proprio[7:10])
        for name, color in (("obj_pos", (220, 40, 40)), ("goal_pos", (40, 200, 60))):
            if name in priv:
                entity = "world/object" if name == "obj_pos" else "world/goal"
                self.rec.log(entity, rr.Points3D([priv[name]], radii=0.015, colors=[color]))
                self.world_points.append(np.asarray(priv[name], np.float64)[:3])

    def finish(self) -> None:
        """Logs the predictive states, normalised over the whole episode."""
        if not self.states:
            return
        stacked = np.stack([z for _, z in self.states])  # [Q, M, C]
        images = state_images(stacked)
        pcs, pc_images = state_pca(stacked)
        self.rec.log(
            "state/Z_pc", rr.SeriesLines(names=[f"pc{i + 1}" for i in range(PCS)]), static=True
        )
        for (step, _), image, pc_image, pc in zip(self.states, images, pc_images, pcs, strict=True):
            self.rec.set_time(TIMELINE, sequence=step)
            self.rec.log(
                "state/Z", rr.Image(image, color_model="L", magnification_filter="Nearest")
            )
            self.rec.log(
                "state/Z_pca", rr.Image(pc_image, color_model="RGB", magnification_filter="Nearest")
            )
            self.rec.log("state/Z_pc", rr.Scalars(pc.mean(axis=0)))


def _check_state(z: Any, step: int, shape: tuple[int, ...] | None) -> np.ndarray:
    """A copy of the policy's state; a malformed one ends the episode as an error."""
    state = np.asarray(z, dtype=np.float64)
    expected = f"{shape} as at the first query" if shape else "a [tokens, channels] array"
    if state.ndim != 2 or state.size == 0 or (shape is not None and state.shape != shape):
        raise ValueError(
            f"policy.last_state at step {step}: expected {expected}, got {state.shape}"
        )
    if not np.all(np.isfinite(state)):
        raise ValueError(f"policy.last_state at step {step}: not finite")
    return state.copy()  # the policy may reuse its buffer


def state_images(states: np.ndarray) -> np.ndarray:
    """uint8 [Q, M, C] images of states [Q, M, C], scaled by the episode's 1st-99th percentile."""
    lo, hi = np.percentile(states, [1.0, 99.0])
    scaled = (states - lo) / max(hi - lo, 1e-12)
    return np.round(np.clip(scaled, 0.0, 1.0) * 255).astype(np.uint8)


def state_pca(states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The first 3 principal components of every token, fit on all tokens of the episode.

    Returns the projections [Q, M, 3] and uint8 RGB images [Q, M, 1, 3] (one pixel per token,
    each component scaled to its episode range). The sign of each component is fixed so that its
    largest loading is positive, which makes recordings of one episode identical.
    """
    q, m, c = states.shape
    flat = states.reshape(q * m, c)
    centred = flat - flat.mean(axis=0)
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    comps = vt[:PCS]
    signs = np.sign(comps[np.arange(len(comps)), np.abs(comps).argmax(axis=1)])
    proj = centred @ (comps * signs[:, None]).T
    proj = np.pad(proj, ((0, 0), (0, PCS - proj.shape[1])))  # fewer channels than components
    lo, hi = proj.min(axis=0), proj.max(axis=0)
    rgb = np.round((proj - lo) / np.maximum(hi - lo, 1e-12) * 255).astype(np.uint8)
    return proj.reshape(q, m, PCS), rgb.reshape(q, m, 1, PCS)


Box = tuple[np.ndarray, np.ndarray]  # lower and upper corners (x, y, z), metres


def workspace_box(env: Any) -> Box:
    """The task's workspace: its adapter's x and y ranges on the table, from the table top up."""

    (x0, x1), (y0, y1) = getattr(getattr(env, "adapter", None), "workspace", DEFAULT_WORKSPACE)
    return np.array([x0, y0, 0.0]), np.array([x1, y1, WORKSPACE_HEIGHT])


def log_workspace(rec: Any, box: Box) -> None:
    """The world's up axis (+z) and the workspace as a faint wireframe box, both static."""
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    lo, hi = box
    rec.log(
        "world/workspace",
        rr.Boxes3D(
            mins=[lo],
            sizes=[hi - lo],
            colors=[(150, 150, 150)],
            radii=0.001,
            fill_mode="MajorWireframe",
        ),
        static=True,
    )


def framed_box(workspace: Box, points: list[np.ndarray]) -> Box:
    """The smallest box holding the workspace and every position of the episode."""
    if not points:
        return workspace
    stacked = np.stack([*points, *workspace])
    return stacked.min(axis=0), stacked.max(axis=0)


def workspace_eye(box: Box) -> Any:
    """An orbital eye that looks at the centre of `box` from the front right and sees all of it."""
    lo, hi = box
    centre, radius = (lo + hi) / 2, max(float(np.linalg.norm(hi - lo)) / 2, 0.05)
    direction = _EYE_DIRECTION / np.linalg.norm(_EYE_DIRECTION)
    return rrb.EyeControls3D(
        kind=rrb.Eye3DKind.Orbital,
        position=centre + _EYE_DISTANCE * radius * direction,
        look_target=centre,
        eye_up=(0.0, 0.0, 1.0),
    )


def step_axis(steps: int) -> Any:
    """The time axis of every plot: steps 0..`steps`, the same range in each view.

    Each view holds its own copy of the range (`LinkToGlobal` would read the viewer's global
    range instead, which a recording cannot set).
    """
    return rrb.TimeAxis(
        view_range=rr.TimeRange(
            start=rr.TimeRangeBoundary.absolute(seq=0),
            end=rr.TimeRangeBoundary.absolute(seq=max(steps, 1)),
        ),
    )


def episode_blueprint(has_state: bool, steps: int, box: Box) -> Any:
    """Cameras side by side, actions above success (one time axis), text and 3D to the side.

    Every plot shows steps 0..`steps` (one range, so their axes line up); the 3D eye frames `box`.
    """
    axis = step_axis(steps)
    side_views: list[Any] = [
        rrb.Spatial3DView(
            origin="world", name="end-effector path", eye_controls=workspace_eye(box)
        ),
        rrb.TimeSeriesView(origin="gripper", name="gripper", axis_x=axis),
    ]
    if has_state:
        side_views += [
            rrb.Spatial2DView(origin="state/Z", name="Z (tokens x channels)"),
            rrb.Spatial2DView(origin="state/Z_pca", name="Z: 3 PCs per token"),
            rrb.TimeSeriesView(origin="state/Z_pc", name="Z: PCs of the mean token", axis_x=axis),
        ]
    main = rrb.Vertical(
        rrb.Horizontal(
            rrb.Spatial2DView(origin="camera/third_person", name="third person (policy input)"),
            rrb.Spatial2DView(origin="camera/wrist", name="wrist (policy input)"),
        ),
        rrb.TimeSeriesView(
            origin="action", name="actions: executed (bold), predicted chunks", axis_x=axis
        ),
        rrb.TimeSeriesView(
            origin="success",
            name="success",
            axis_x=axis,
            axis_y=rrb.ScalarAxis(range=(-0.05, 1.05)),
            plot_legend=rrb.PlotLegend(visible=False),
        ),
        row_shares=[5, 3, 1],
    )
    side = rrb.Vertical(
        rrb.Tabs(
            rrb.TextDocumentView(origin="info/episode", name="episode"),
            rrb.TextDocumentView(origin="info/variant", name="variant"),
            rrb.TextDocumentView(origin="info/instruction", name="instruction"),
        ),
        rrb.Tabs(*side_views),
    )
    return rrb.Blueprint(rrb.Horizontal(main, side, column_shares=[3, 1]), collapse_panels=True)


def record_episode(
    env: Any,
    policy: Policy,
    played: Variant,
    arm: str,
    replan: int,
    path: Path,
    header: dict[str, Any],
) -> EpisodeOutcome:
    """Plays `played` with `policy` and writes the episode's recording to `path`.

    `header` (run, policy, stored outcome, the perturbed variant of a clean arm...) is shown as
    the episode text. The file is written under a temporary name and renamed when complete, so
    a crash never leaves a truncated recording under the final name.
    """
    key = f"{header.get('run_id', '')}/{played.id}/{arm}"
    rec = rr.RecordingStream(APPLICATION_ID, recording_id=uuid.uuid5(_NAMESPACE, key))
    rec.set_log_time_enabled(False)  # the step timeline only: replays are reproducible
    with atomic_path(path) as tmp:
        rec.save(tmp)
        rec.send_recording_name(f"{header.get('run_name', 'replay')} {played.id} {arm}")
        rec.log("info/variant", _variant_text(played, arm, replan, header), static=True)
        workspace = workspace_box(env)
        log_workspace(rec, workspace)
        recorder = EpisodeRecorder(rec)
        outcome = run_episode(env, policy, played, replan=replan, arm=arm, observer=recorder)
        recorder.finish()
        rec.log("info/episode", _episode_text(outcome, header), static=True)
        box = framed_box(workspace, recorder.world_points)
        rec.send_blueprint(episode_blueprint(bool(recorder.states), outcome.steps, box))
        rec.flush()
        rec.disconnect()  # closes the file and writes its footer
    return outcome


def _variant_text(played: Variant, arm: str, replan: int, header: dict[str, Any]) -> Any:
    lines = [
        f"### {played.id} ({arm})",
        f"- task: {played.task}",
        f"- category: {played.category}, level {played.level}",
        f"- seed: {played.seed}",
        f"- replan: every {replan} actions",
    ]
    if arm == "clean":
        lines.append("- clean twin: same task and seed, no perturbation")
        lines.append("\nParameters of the perturbed variant (not applied here):")
        params = header.get("perturbed_params", {})
    else:
        lines.append("\nParameters:")
        params = played.params
    lines.append(f"```json\n{json.dumps(params, indent=2, sort_keys=True, default=str)}\n```")
    return rr.TextDocument("\n".join(lines), media_type="text/markdown")


def _episode_text(outcome: EpisodeOutcome, header: dict[str, Any]) -> Any:
    stored = header.get("stored", {})
    err = stored.get("error")
    lines = [
        f"### run {header.get('run_name', '?')} ({header.get('run_id', '?')})",
        f"- policy: {header.get('policy', '?')}",
        f"- stored: {_outcome_text(stored.get('success'), stored.get('steps', -1), err)}",
        f"- replayed: {_outcome_text(outcome.success, outcome.steps, outcome.error)}",
        f"- queries: {outcome.queries}",
    ]
    return rr.TextDocument("\n".join(lines), media_type="text/markdown")


# -- the command ---------------------------------------------------------------------------------


def recording_path(out_dir: Path, run_name: str, variant_id: str, arm: str) -> Path:
    """`out/<run name>/<variant id with / as __>__<arm>.rrd`."""
    return out_dir / _safe(run_name) / f"{_safe(variant_id)}__{arm}.rrd"


def _safe(name: str) -> str:
    return name.replace(os.sep, "__").replace("/", "__") or "_"


def inspect_episodes(args: InspectArgs, echo: Callable[[str], None] = print) -> InspectReport:
    """Replays the chosen episodes of a run into recordings and checks their outcomes.

    Prints (through `echo`) one line per episode as it finishes, then how to open the files.
    """
    store = Store(args.results, create=False)
    run_id = resolve_run(store, args.run)
    info = store.run_info(run_id)
    chosen = select_episodes(store.episodes_df([run_id]), args)
    out_dir = Path(args.out) / _safe(info["name"])
    report = InspectReport(run_id, info["name"], out_dir, [])
    echo(f"run {run_id} ({info['name']}, policy {info['policy']}): {len(chosen)} episode(s)")
    if chosen.empty:
        echo("no stored episode matches the selection: nothing to replay")
        return report
    import torch

    suite, policy, replan = replay_setup(info)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as the evaluation workers ran, so that policy numerics match
    pool = EnvPool(suite)
    try:
        for row in chosen.itertuples(index=False):
            replay = _replay_one(pool, suite, policy, replan, info, row, args.out)
            report.replays.append(replay)
            echo(f"{replay.line()}\n         -> {replay.path}")
    finally:
        pool.close()
        torch.set_num_threads(threads)
    for bad in report.mismatches:
        echo(
            f"MISMATCH {bad.variant_id} {bad.arm}: the replay does not reproduce the stored outcome"
        )
    echo(report.open_hint())
    if args.spawn:
        report.viewer = spawn_viewer([r.path for r in report.replays])
        echo(report.viewer)
    return report


def _replay_one(
    pool: Any, suite: Suite, policy: Policy, replan: int, info: dict[str, Any], row: Any, out: Path
) -> Replay:
    try:
        variant = suite.variant(row.variant_id)
    except KeyError as err:
        raise UserError(f"run {info['run_id']}: {err.args[0]}") from None
    played = variant.clean_twin() if row.arm == "clean" else variant
    stored_success = None if pd.isna(row.success) else bool(row.success)
    stored_error = None if pd.isna(row.error) else str(row.error)
    steps = int(row.steps) if not pd.isna(row.steps) else -1
    header = {
        "run_id": info["run_id"],
        "run_name": info["name"],
        "policy": info["policy"],
        "stored": {"success": stored_success, "steps": steps, "error": stored_error},
        "perturbed_params": variant.params,
    }
    path = recording_path(Path(out), info["name"], variant.id, row.arm)
    outcome = record_episode(pool.get(variant.task), policy, played, row.arm, replan, path, header)
    return Replay(variant.id, row.arm, stored_success, steps, stored_error, outcome, path)


# -- viewer ---------------------------------------------------------------------------------------


def viewer_unavailable() -> str | None:
    """Why no rerun viewer can be opened here, or None when one can."""
    if shutil.which("rerun") is None and not _bundled_viewer().is_file():
        return "the rerun viewer binary is not installed"
    if sys.platform.startswith("linux") and not (
        os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
    ):
        return "there is no display (DISPLAY / WAYLAND_DISPLAY unset)"
    return None


def _bundled_viewer() -> Path:
    import rerun_cli

    return Path(rerun_cli.__file__).with_name("rerun")


def spawn_viewer(paths: list[Path]) -> str:
    """Opens the recordings in a detached rerun viewer; returns what happened."""
    if not paths:
        return "no recordings to open"
    reason = viewer_unavailable()
    if reason is not None:
        return f"not opening a viewer: {reason}; copy the files to a machine with one"
    proc = subprocess.Popen(
        [sys.executable, "-m", "rerun_cli", *map(str, paths)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,  # the viewer outlives this command
    )
    return f"opened {len(paths)} recording(s) in a rerun viewer (pid {proc.pid})"


# -- reading recordings back ---------------------------------------------------------------------


@dataclass
class RecordingTables:
    """An `.rrd` file read back with rerun's chunk reader, one DataFrame per entity.

    Keys are entity paths without the leading `/`. `temporal` rows carry a `step` column and are
    sorted by it; `static` rows have no timeline. Component columns keep rerun's names
    (`Image:buffer`, `Scalars:scalars`, `TextDocument:text`, ...).
    """

    temporal: dict[str, pd.DataFrame]
    static: dict[str, pd.DataFrame]
    blueprints: int
    """How many blueprint stores the file holds (the default layout is one)."""


def read_recording(path: str | os.PathLike[str]) -> RecordingTables:
    """Reads every chunk of a recording file into per-entity tables."""
    from rerun.chunk import RrdReader

    reader = RrdReader(path)
    parts: dict[bool, dict[str, list[pd.DataFrame]]] = {True: {}, False: {}}
    for chunk in reader.stream().collect().stream().to_chunks():
        table = chunk.to_record_batch().to_pandas()
        table = table.drop(columns=[c for c in table.columns if c.startswith("rerun.controls")])
        entity = chunk.entity_path.lstrip("/")
        parts[chunk.is_static].setdefault(entity, []).append(table)
    static = {e: pd.concat(f, ignore_index=True) for e, f in parts[True].items()}
    temporal = {
        e: pd.concat(f, ignore_index=True)
        .sort_values(TIMELINE, kind="stable")
        .reset_index(drop=True)
        for e, f in parts[False].items()
    }
    return RecordingTables(temporal, static, len(reader.blueprints()))


def read_blueprint(path: str | os.PathLike[str]) -> dict[str, dict[str, Any]]:
    """The views of a recording's blueprint, by display name (the view id when it has none).

    Each view maps `class` (`3D`, `TimeSeries`, ...) and `origin` to strings, and every view
    property component (`TimeAxis:view_range`, `EyeControls3D:position`, `PlotLegend:visible`,
    ...) to its last logged value as plain Python (a time range boundary reads as its number).
    """
    from rerun.chunk import RrdReader

    reader = RrdReader(path)
    views: dict[str, dict[str, Any]] = {}
    for store in reader.blueprints():
        for chunk in reader.stream(store=store).collect().stream().to_chunks():
            parts = chunk.entity_path.strip("/").split("/")
            if parts[0] != "view" or len(parts) > 3 or parts[-1] == "ViewContents":
                continue
            row = chunk.to_record_batch().to_pylist()[-1]
            fields = views.setdefault(parts[1], {})
            for name, value in row.items():
                if ":" in name and value is not None and not name.startswith("rerun."):
                    fields[name] = value[0] if len(value) == 1 else value
    return {_view_key(view_id, f): _view_fields(f) for view_id, f in views.items()}


def _view_key(view_id: str, fields: dict[str, Any]) -> str:
    return str(fields.get("ViewBlueprint:display_name") or view_id)


def _view_fields(fields: dict[str, Any]) -> dict[str, Any]:
    out = {k: v for k, v in fields.items() if not k.startswith("ViewBlueprint:")}
    out["class"] = fields.get("ViewBlueprint:class_identifier")
    out["origin"] = fields.get("ViewBlueprint:space_origin")
    return out


def decode_image(buffer: Any, image_format: Any) -> np.ndarray:
    """One image row (`Image:buffer`, `Image:format`) as uint8 [H, W, 3], or [H, W] for L."""
    if not isinstance(image_format, dict):  # a batch of one, as rerun stores a logged image
        (image_format,) = list(image_format)
        (buffer,) = list(buffer)
    flat = np.asarray(buffer, np.uint8)
    h, w = int(image_format["height"]), int(image_format["width"])
    channels = flat.size // (h * w)
    return flat.reshape(h, w, channels) if channels > 1 else flat.reshape(h, w)


__all__ = [
    "EpisodeRecorder",
    "InspectArgs",
    "InspectReport",
    "RecordingTables",
    "Replay",
    "decode_image",
    "episode_blueprint",
    "framed_box",
    "inspect_episodes",
    "read_blueprint",
    "read_recording",
    "record_episode",
    "recording_path",
    "resolve_run",
    "select_episodes",
    "spawn_viewer",
    "state_images",
    "state_pca",
    "viewer_unavailable",
    "workspace_box",
    "workspace_eye",
]
