"""Future-behaviour neighbours: do states that look alike lead to the same motion?

Samples: `count` (default 256) (episode, t) windows at evenly spaced indices over the dataset's
val split, or over all its episodes when the val split holds fewer windows than `count`.
Trajectory of a sample: ee_pos[t + k] - ee_pos[t] for k = 1..32 (the index clamped at the
episode's last state), flattened to 96 numbers: the cumulative end-effector increments over the
32-step chunk.

Score: for each sample, the nearest other sample by cosine of the flattened, l2-normalised
states, among samples of *other* episodes (a neighbour from the same episode is near in time and
shares its future trivially); the score is the mean cosine between the trajectories of query and
neighbour after subtracting the mean trajectory over the samples. Centring takes out the motion
that every sample shares, so a neighbour drawn at random scores about 0, and 1 means the
neighbour's future deviates from the average exactly as the query's does.

Baselines (one value each, the same for every policy):
- `random_states`: the score with i.i.d. Gaussian states of the first policy's shape (mean of 8
  draws);
- `random_neighbour`: the exact expectation of the score when the neighbour is drawn uniformly
  from the eligible samples (the mean cosine over every eligible pair).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bench.analysis.output import row
from bench.core.errors import UserError
from bench.data.episodes import episode_key, load_meta, read_episode, window_starts
from bench.data.splits import evenly_spaced, split_files

HORIZON = 32  # steps of the action chunk whose end-effector path is compared
SAMPLES = 256
BASELINES = ("random_states", "random_neighbour")
RANDOM_DRAWS = 8  # random-state draws averaged (the baseline's sampling noise shrinks by ~3x)


@dataclass
class NeighbourSamples:
    """The evaluation samples of a dataset and what each policy needs to encode them.

    Attributes:
        split: "val", or "all" when the val split was too small.
        available: windows in that split (samples are drawn from these).
        keys, times: episode key and raw step t of each sample.
        episode: integer id of each sample's episode (neighbours come from other episodes).
        third_person, wrist: uint8 [n, H, W, 3] frames at t.
        proprio: raw proprio [n, P] at t.
        instructions: the episode's instruction per sample.
        trajectories: float32 [n, 96] end-effector increments over the next 32 steps.
    """

    split: str
    available: int
    keys: list[str]
    times: np.ndarray
    episode: np.ndarray
    third_person: np.ndarray
    wrist: np.ndarray
    proprio: np.ndarray
    instructions: list[str]
    trajectories: np.ndarray


def trajectory(ee_pos: np.ndarray, t: int, horizon: int = HORIZON) -> np.ndarray:
    """ee_pos[t+1..t+horizon] - ee_pos[t], clamped at the last state, flattened."""
    index = np.minimum(t + np.arange(1, horizon + 1), len(ee_pos) - 1)
    return (ee_pos[index] - ee_pos[t]).astype(np.float32).reshape(-1)


def draw_samples(data_dir: str | Path, count: int = SAMPLES) -> NeighbourSamples:
    """`count` windows at evenly spaced indices of the val split (all episodes if val is small)."""
    if count < 2:
        raise UserError(f"--samples: expected at least 2, got {count}")
    meta = load_meta(data_dir)
    split, files = "val", split_files(data_dir, "val")
    if sum(window_starts(meta, episode_key(p)) for p in files) < count:
        split, files = "all", split_files(data_dir, "all")
    pairs = [
        (i, t) for i, p in enumerate(files) for t in range(window_starts(meta, episode_key(p)))
    ]
    if len({i for i, _ in pairs}) < 2:
        raise UserError(f"{data_dir}: neighbour analysis needs windows of at least 2 episodes")
    chosen = evenly_spaced(pairs, count)
    tp, wr, proprio, instr, traj = [], [], [], [], []
    for i in sorted({i for i, _ in chosen}):
        ep = read_episode(files[i])
        for t in (t for j, t in chosen if j == i):
            tp.append(ep["third_person"][t])
            wr.append(ep["wrist"][t])
            proprio.append(ep["proprio"][t])
            instr.append(str(ep["attrs"]["instruction"]))
            traj.append(trajectory(ep["ee_pos"], t))
    return NeighbourSamples(
        split=split,
        available=len(pairs),
        keys=[episode_key(files[i]) for i, _ in chosen],
        times=np.array([t for _, t in chosen]),
        episode=np.array([i for i, _ in chosen]),
        third_person=np.stack(tp),
        wrist=np.stack(wr),
        proprio=np.stack(proprio).astype(np.float32),
        instructions=instr,
        trajectories=np.stack(traj),
    )


def _unit_rows(x: np.ndarray) -> np.ndarray:
    x = x.reshape(len(x), -1).astype(np.float64)
    return x / np.maximum(np.linalg.norm(x, axis=1, keepdims=True), 1e-12)


def centred_trajectories(trajectories: np.ndarray) -> np.ndarray:
    """Unit-norm trajectories after subtracting their mean over the samples."""
    return _unit_rows(trajectories - trajectories.mean(axis=0, keepdims=True))


def nearest_neighbours(states: np.ndarray, episode: np.ndarray) -> np.ndarray:
    """Index of each sample's most cosine-similar sample from another episode."""
    units = _unit_rows(states)
    similarity = units @ units.T
    similarity[episode[:, None] == episode[None, :]] = -np.inf
    return similarity.argmax(axis=1)


def neighbour_score(states: np.ndarray, trajectories: np.ndarray, episode: np.ndarray) -> float:
    """Mean centred-trajectory cosine between each sample and its nearest state neighbour."""
    traj = centred_trajectories(trajectories)
    nearest = nearest_neighbours(states, episode)
    return float(np.mean(np.sum(traj * traj[nearest], axis=1)))


def random_neighbour_score(trajectories: np.ndarray, episode: np.ndarray) -> float:
    """The expected score of a uniformly random neighbour from another episode."""
    traj = centred_trajectories(trajectories)
    cosines = traj @ traj.T
    eligible = episode[:, None] != episode[None, :]
    per_sample = np.where(eligible, cosines, 0.0).sum(1) / eligible.sum(1)
    return float(per_sample.mean())


def random_state_score(
    shape: tuple[int, ...], samples: NeighbourSamples, draws: int = RANDOM_DRAWS
) -> float:
    """The mean score of `draws` sets of i.i.d. standard-normal states of `shape` per sample."""
    scores = []
    for seed in range(draws):
        states = np.random.default_rng(seed).standard_normal((len(samples.keys), *shape))
        scores.append(neighbour_score(states, samples.trajectories, samples.episode))
    return float(np.mean(scores))


def neighbour_rows(samples: NeighbourSamples, states: dict[str, np.ndarray]) -> list[dict]:
    """The score of each policy's states and the two baselines, as table rows."""

    n = len(samples.keys)
    rows = [
        row("neighbours", name, "trajectory_cosine", score, n)
        for name, score in (
            (name, neighbour_score(z, samples.trajectories, samples.episode))
            for name, z in states.items()
        )
    ]
    shape = next(iter(states.values())).shape[1:]
    rows.append(
        row(
            "neighbours",
            "random_states",
            "trajectory_cosine",
            random_state_score(shape, samples),
            n,
        )
    )
    expected = random_neighbour_score(samples.trajectories, samples.episode)
    rows.append(row("neighbours", "random_neighbour", "trajectory_cosine", expected, n))
    return rows
