"""One closed-loop episode: a policy queried for action chunks, physics stepped in between.

Cameras are rendered only when the policy is queried (and only if it needs images), or at every
step when an observer asks for every frame (recordings, data collection). An exception from the
simulator or the policy ends the episode as an *error*, which is never counted as a success or
silently as a failure.
"""

from __future__ import annotations

import time
import traceback
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from bench.core.vocabulary import REPLAN
from bench.policies.protocol import Observation, Policy
from bench.sim.env import SuiteEnv
from bench.suite import Variant


@dataclass
class EpisodeOutcome:
    """What the store records of one episode."""

    variant_id: str
    arm: str  # "perturbed" or "clean" (the matched control arm of a perturbed variant)
    task: str
    category: str
    level: int
    seed: int
    success: bool | None  # None when the episode ended in an error
    steps: int
    wall_s: float
    error: str | None = None
    queries: int = 0


class Observer(Protocol):
    """Optional hooks for recordings and data collection."""

    every_frame: bool

    def on_query(self, step: int, obs: Observation, chunk: np.ndarray, policy: Any) -> None: ...

    def on_step(
        self, step: int, obs: Observation | None, action: np.ndarray, success: bool
    ) -> None: ...


class _PolicyError(Exception):
    pass


def run_episode(
    env: SuiteEnv,
    policy: Policy,
    variant: Variant,
    replan: int = REPLAN,
    arm: str = "perturbed",
    observer: Observer | None = None,
) -> EpisodeOutcome:
    """Runs `policy` on `variant` until success or the task's step limit.

    Args:
        env: the task's environment (reused across episodes).
        policy: anything implementing the Policy protocol.
        variant: the episode to run (its clean twin for the control arm).
        replan: how many actions of each chunk are executed before the next query.
        arm: label stored with the outcome.
        observer: receives every query and step; `every_frame` makes every step render.
    """
    start = time.perf_counter()
    steps = queries = 0
    success = False
    error = None
    try:
        env.reset(variant)
        policy.reset(variant.task, variant.instruction or env.spec.instruction, variant.seed)
        every = bool(observer and observer.every_frame)
        render_query = policy.needs_images or every
        # Observers (data collection, recordings) read the simulator state too.
        state = bool(getattr(policy, "needs_privileged", True) or observer)
        obs = env.observe(render=render_query, privileged=state)
        expected = (env.action_dim, env.spec.control_mode)
        while steps < env.max_steps and not success:
            chunk = _query(policy, obs, expected)
            queries += 1
            if observer:
                observer.on_query(steps, obs, chunk, policy)
            for action in chunk[: max(1, replan)]:
                result = env.step(action)
                steps += 1
                success = result.success
                last = steps >= env.max_steps or success
                obs = None
                if every:
                    obs = env.observe(render=True, privileged=state)
                if observer:
                    observer.on_step(steps, obs, action, success)
                if last:
                    break
            if not success and steps < env.max_steps:
                obs = obs if obs is not None else env.observe(render_query, state)
    except _PolicyError as err:
        error = f"policy: {err}"
    except Exception as err:  # the simulator, or our own harness around it
        error = f"simulator: {type(err).__name__}: {err} [{_where(err)}]"
    return EpisodeOutcome(
        variant_id=variant.id,
        arm=arm,
        task=variant.task,
        category=variant.category,
        level=variant.level,
        seed=variant.seed,
        success=None if error else success,
        steps=steps,
        wall_s=time.perf_counter() - start,
        error=error,
        queries=queries,
    )


def _query(policy: Policy, obs: Observation, expected: tuple[int, str] | None = None) -> np.ndarray:
    """Asks the policy for a chunk; anything it raises or returns malformed is a policy error,
    which names the policy, the shape it returned and the shape the task's control mode takes
    (`expected`: action width and control mode; any width without it), before the simulator is
    handed a wrong action."""
    try:
        chunk = np.asarray(policy.act(obs), dtype=np.float32)
    except Exception as err:
        raise _PolicyError(f"{type(err).__name__}: {err} [{_where(err)}]") from err
    name = getattr(policy, "name", type(policy).__name__)
    dim, mode = expected if expected else (None, None)
    if chunk.ndim != 2 or chunk.shape[0] < 1 or (dim is not None and chunk.shape[1] != dim):
        want = f"[chunk, {dim}] (control mode {mode})" if dim else "[chunk, action_dim]"
        shape = tuple(chunk.shape)
        raise _PolicyError(f"{name!r} returned actions of shape {shape}; expected {want}")
    if not np.all(np.isfinite(chunk)):
        raise _PolicyError(f"{name!r} returned non-finite actions (shape {tuple(chunk.shape)})")
    return chunk


def _where(err: BaseException) -> str:
    frames = traceback.extract_tb(err.__traceback__)
    return f"{frames[-1].filename.rsplit('/', 1)[-1]}:{frames[-1].lineno}" if frames else "?"
