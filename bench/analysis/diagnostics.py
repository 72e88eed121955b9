"""The report's Section 3 representation diagnostics, for any set of teachers side by side.

Protocol: 2,048 samples at evenly spaced indices over every (episode, t) of the
training windows (fewer when the dataset has fewer; the output says so), the 32-step action chunk
and the future fields past an episode's end clamped as in training; a 60/20/20 split by episode;
ridge with lambda from a 17-point log grid (1e-4..1e4 teacher -> action, 1e-3..1e5 spatial and
future probes) chosen on validation; test R^2 = 1 - SSE/SST about the training mean;
the exact dual solution for wide inputs (`bench.analysis.ridge`). All fields are the cache's
z-scored ones.

Probes per teacher:
- action readability: field at s0 pooled over the 128 positions -> the flattened action chunk;
- future-change predictability: full field T_t -> Delta T_h2 = T_{t+2} - T_t (all positions);
- observed future increment: pooled [T_t], [T_t, dT_h1], [T_t, dT_h1, dT_h2] -> actions;
- spatial concentration: each position's T_t -> actions (ranked by validation R^2), then the
  top-m positions concatenated, m = 1, 2, 4, ..., 128;
- shuffled pairing: action readability with the pairs shuffled within each split (sanity:
  R^2 collapses to <= 0);
- scene readability: the full field T_t -> the manipulated object's position and the goal's
  (world xyz at t, from the episodes' `privileged/obj_pose` and `privileged/goal_pose`);
- field invariance (`bench.analysis.field_invariance`, with a suite): how far the field of one
  simulator state moves under each camera, light and background level, relative to the distance
  between scenes.

Teacher `none` is the parameter-free `pixels` field (4 x 4 RGB cells in the same layout).
"""

from __future__ import annotations

import functools
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from bench.analysis.ridge import ACTION_GRID, FEATURE_GRID, probe
from bench.core.errors import UserError
from bench.core.vocabulary import CHUNK
from bench.data.episodes import episode_key, load_meta, window_starts
from bench.data.splits import evenly_spaced, split_episodes
from bench.report.reference import REFERENCE_PATH, TEACHER_ALIASES
from bench.teachers.cache import TeacherCache, build_cache
from bench.teachers.episodes import list_episodes, read_actions

SAMPLES = 2048
TOP_M = tuple(2**k for k in range(8))  # 1 .. 128
INCREMENT_INPUTS = ("T_t", "T_t + dT_h1", "T_t + dT_h1 + dT_h2")
NONE_FIELD = "pixels"


@dataclass
class Samples:
    """The probe samples of a dataset, shared by every teacher.

    Attributes:
        keys: episode key of each sample.
        times: raw step t of each sample.
        split: "train" / "val" / "test" of each sample (by episode).
        actions: float32 [n, 32 * A], the action chunk at t, flattened.
        available: how many (episode, t) the dataset has (samples are drawn from these).
        positions: the object's and the goal's position at t (None without recorded poses).
    """

    keys: list[str]
    times: np.ndarray
    split: np.ndarray
    actions: np.ndarray
    available: int
    positions: dict[str, np.ndarray] | None = None
    """"object" / "goal" -> float32 [n, 3] world position at t, where every episode records it"""

    def mask(self, name: str) -> np.ndarray:
        return self.split == name


def action_chunk(actions: np.ndarray, t: int) -> np.ndarray:
    """Actions t..t+31 flattened; past the episode's end the last action is repeated, as in the
    training windows (`bench.data.windows.WindowDataset`)."""
    chunk = actions[t : t + CHUNK]
    if len(chunk) < CHUNK:
        chunk = np.concatenate([chunk, np.repeat(chunk[-1:], CHUNK - len(chunk), axis=0)])
    return chunk.reshape(-1)


def draw_samples(data_dir: Path, count: int = SAMPLES, seed: int = 0) -> Samples:
    """Evenly spaced samples over every (episode, t) of the training windows (t before the
    first success, `bench.data.episodes.window_starts`)."""
    files = list_episodes(data_dir)
    meta = load_meta(data_dir)
    splits = split_episodes([episode_key(p) for p in files], seed)
    pairs, actions = [], {}
    for path in files:
        key = episode_key(path)
        actions[key] = read_actions(path)
        pairs += [(key, t) for t in range(window_starts(meta, key))]
    if not pairs:
        raise UserError(f"{data_dir}: the episodes have no actions")
    chosen = evenly_spaced(pairs, count)
    return Samples(
        keys=[k for k, _ in chosen],
        times=np.array([t for _, t in chosen]),
        split=np.array([splits[k] for k, _ in chosen]),
        actions=np.stack([action_chunk(actions[k], t) for k, t in chosen]),
        available=len(pairs),
        positions=_positions(files, chosen),
    )


POSE_TARGETS = {"object": "privileged/obj_pose", "goal": "privileged/goal_pose"}


def _positions(files: list[Path], chosen: list[tuple[str, int]]) -> dict[str, np.ndarray] | None:
    """The object's and goal's world xyz at each sample's t, for the targets every episode
    records (datasets collected before poses were recorded have none: None)."""
    import h5py

    poses: dict[str, dict[str, np.ndarray]] = {name: {} for name in POSE_TARGETS}
    for path in files:
        with h5py.File(path, "r") as f:
            for name, field in POSE_TARGETS.items():
                if field in f:
                    poses[name][episode_key(path)] = f[field][:, :3]
    keys = {k for k, _ in chosen}
    out = {
        name: np.stack([by_key[k][t] for k, t in chosen]).astype(np.float32)
        for name, by_key in poses.items()
        if keys <= set(by_key)
    }
    return out or None


def load_features(cache: TeacherCache, samples: Samples) -> dict[str, np.ndarray]:
    """present [n, 128, D] = T_t; delta2 [n, 128, D] = T_{t+2} - T_t; pooled versions [n, D]."""
    present = np.empty((len(samples.keys), 128, cache.dim), np.float32)
    delta2 = np.empty_like(present)
    delta1_pooled = np.empty((len(samples.keys), cache.dim), np.float32)
    for i, (key, t) in enumerate(zip(samples.keys, samples.times, strict=True)):
        now, near, far = cache.targets(key, int(t))
        present[i], delta2[i], delta1_pooled[i] = now, far - now, (near - now).mean(0)
    return {
        "present": present,
        "delta2": delta2,
        "present_pooled": present.mean(1),
        "delta1_pooled": delta1_pooled,
        "delta2_pooled": delta2.mean(1),
    }


def _splits(x: np.ndarray, y: np.ndarray, samples: Samples):
    return [(x[samples.mask(s)], y[samples.mask(s)]) for s in ("train", "val", "test")]


def shuffle_pairs(y: np.ndarray, split: np.ndarray, seed: int = 0) -> np.ndarray:
    """Targets permuted within each split: the sanity row, whose R^2 must collapse to <= 0."""
    rng = np.random.default_rng(seed)
    out = y.copy()
    for name in np.unique(split):
        rows = np.flatnonzero(split == name)
        out[rows] = y[rng.permutation(rows)]
    return out


def probe_teacher(
    feats: dict[str, np.ndarray], samples: Samples, seed: int = 0
) -> tuple[list[dict], dict[str, np.ndarray]]:
    """Every probe for one teacher: (table rows, curves for the plots)."""
    n = len(samples.keys)
    actions = samples.actions
    rows: list[dict] = []

    test_episodes = np.asarray(samples.keys)[samples.mask("test")]

    def add(probe_name: str, inputs: str, x: np.ndarray, y: np.ndarray, grid, m=None):
        result = probe(*_splits(x, y, samples), grid, test_groups=test_episodes)
        assert result.r2_test_ci is not None
        rows.append(
            {
                "probe": probe_name,
                "inputs": inputs,
                "m": m,
                "r2_test": result.r2_test,
                "r2_test_lo": result.r2_test_ci[0],
                "r2_test_hi": result.r2_test_ci[1],
                "r2_val": result.r2_val,
                "lambda": result.lam,
                "solver": "dual" if result.dual else "primal",
                "features": x.shape[1],
            }
        )
        return result

    pooled = feats["present_pooled"]
    add("action_readability", "pooled T_t", pooled, actions, ACTION_GRID)
    add(
        "future_change_h2",
        "T_t -> dT_h2",
        feats["present"].reshape(n, -1),
        feats["delta2"].reshape(n, -1),
        FEATURE_GRID,
    )
    increments = [pooled, feats["delta1_pooled"], feats["delta2_pooled"]]
    curve = []
    for k, label in enumerate(INCREMENT_INPUTS):
        curve.append(
            add(
                "future_increment",
                label,
                np.concatenate(increments[: k + 1], 1),
                actions,
                ACTION_GRID,
            ).r2_test
        )
    per_position = [
        probe(*_splits(feats["present"][:, p], actions, samples), FEATURE_GRID) for p in range(128)
    ]
    ranking = np.argsort([-r.r2_val for r in per_position], kind="stable")
    top_m = []
    for m in TOP_M:
        x = feats["present"][:, np.sort(ranking[:m])].reshape(n, -1)
        top_m.append(
            add("spatial_top_m", f"top {m} positions", x, actions, FEATURE_GRID, m).r2_test
        )
    add(
        "shuffled_pairing",
        "pooled T_t, pairs shuffled",
        pooled,
        shuffle_pairs(actions, samples.split, seed),
        ACTION_GRID,
    )
    for name, target in (samples.positions or {}).items():
        add("scene_readability", f"T_t -> {name} position", feats["present"].reshape(n, -1),
            target, FEATURE_GRID)  # fmt: skip
    curves = {
        "position_r2": np.array([r.r2_test for r in per_position]),
        "position_rank": ranking,
        "increment": np.array(curve),
        "top_m": np.array(top_m),
    }
    return rows, curves


@functools.cache
def _published_diagnostics() -> dict:
    """The `diagnostics` section of the report's figures ({} when the file is absent)."""
    import yaml

    if not REFERENCE_PATH.is_file():
        return {}
    return (yaml.safe_load(REFERENCE_PATH.read_text()) or {}).get("diagnostics", {})


def published(teacher: str, probe_name: str, inputs: str, m: int | None) -> float | None:
    """The report's figure for the teacher this one is or stands in for, where it has one."""

    table = _published_diagnostics()
    alias = TEACHER_ALIASES.get(teacher)
    if probe_name == "action_readability":
        return table.get("action_readability_pooled", {}).get(alias)
    if probe_name == "future_change_h2":
        return table.get("future_change_predictability_h2", {}).get(alias)
    if probe_name == "future_increment" and alias in table.get("future_increment", {}):
        return table["future_increment"][alias][INCREMENT_INPUTS.index(inputs)]
    if probe_name == "spatial_top_m" and alias == "vjepa2":
        return table.get("spatial_concentration_vjepa2", {}).get(
            {128: "full_128", 8: "top_8"}.get(m)
        )
    return None


def diagnose(
    teachers: list[str],
    data_dir: str | Path,
    out_dir: str | Path | None = None,
    *,
    samples: int = SAMPLES,
    profile: str = "quick",
    progress: bool = True,
    corpus: str | Path | None = None,
    suite: str | Path | None = None,
    scenes: int = 0,
    warmup_steps: int = 12,
) -> pd.DataFrame:
    """Runs every probe for every teacher (building missing caches; broad teachers from
    `corpus`) and writes diagnostics.csv, diagnostics.md and the PNG plots to `out_dir`
    (default DIR/diagnostics). With `scenes` > 0, also the field invariance under the camera,
    light and background levels of `suite` (default: the suite the dataset was collected on):
    field_invariance.csv and a section of diagnostics.md."""
    if not teachers:
        raise UserError("--teachers: expected a comma-separated list, e.g. jepa-mini,dino-mini")
    data_dir = Path(data_dir)
    out = Path(out_dir) if out_dir else data_dir / "diagnostics"
    suite_obj = _invariance_suite(data_dir, suite) if scenes > 0 else None
    drawn = draw_samples(data_dir, samples)
    rows, curves = [], {}
    for teacher in teachers:
        field = NONE_FIELD if teacher == "none" else teacher
        build_cache(field, data_dir, profile, progress=progress, corpus=corpus)
        feats = load_features(TeacherCache.open(data_dir, field), drawn)
        teacher_rows, curves[teacher] = probe_teacher(feats, drawn)
        dim = feats["present"].shape[-1]
        for row in teacher_rows:
            figure = published(teacher, row["probe"], row["inputs"], row["m"])
            rows.append(
                {
                    "teacher": teacher,
                    "field": field,
                    **row,
                    "dim": dim,
                    "published_r2": np.nan if figure is None else figure,
                }
            )
        if progress:
            print(
                f"diagnose {teacher}: readability {teacher_rows[0]['r2_test']:.3f}, "
                f"future change {teacher_rows[1]['r2_test']:.3f}",
                file=sys.stderr,
            )
    table = pd.DataFrame(rows)
    counts = {s: int(drawn.mask(s).sum()) for s in ("train", "val", "test")}
    episodes = {
        s: len({k for k, sp in zip(drawn.keys, drawn.split, strict=True) if sp == s})
        for s in counts
    }
    for s in counts:
        table[f"n_{s}"] = counts[s]
    notes = [
        f"{len(drawn.keys)} samples at evenly spaced indices over {drawn.available} "
        f"(episode, t) (chunks of {CHUNK} actions, the last action repeated past an episode's "
        "end); split by episode "
        f"{episodes['train']}/{episodes['val']}/{episodes['test']} episodes, "
        f"{counts['train']}/{counts['val']}/{counts['test']} samples (train/val/test)",
        f"95% CI: percentile interval of the test R^2 over 2000 resamplings of the "
        f"{episodes['test']} test episodes (whole episodes, the fitted probe fixed)",
    ]
    if len(drawn.keys) < samples:
        notes.append(
            f"fewer samples than the protocol's {samples}: the dataset has only "
            f"{drawn.available} (episode, t)"
        )
    if "none" in teachers:
        notes.append(
            "teacher 'none' is the parameter-free pixels field (4 x 4 RGB cells of each "
            "camera at the 128-position layout, D = 48)"
        )
    notes.append(
        "published_r2: the ARPS report's figure on LIBERO for the teacher this one is or "
        "stands in for (offline teachers -> their namesakes); not measured here"
    )
    if drawn.positions is None:
        notes.append("scene readability: not run, the episodes record no object or goal pose "
                     "(collected before poses were recorded: collect them again)")  # fmt: skip
    invariance = None
    if suite_obj is not None:
        invariance = field_invariance(teachers, data_dir, suite_obj, scenes, warmup_steps, progress)
        notes.append(
            f"field invariance: {scenes} in-domain scenes per task of {suite_obj.path}, the "
            f"expert's first {warmup_steps} steps, the clip of the last step rendered clean, "
            "under each camera, light and background level and clean after a rebuild; cosine "
            "distance of the z-scored field to the clean one / mean between clean scenes"
        )
    write_report(table, curves, notes, out, invariance)
    if progress:
        for note in notes[:2]:
            print(f"diagnose: {note}", file=sys.stderr)
        print(f"diagnose: wrote {out}/diagnostics.csv, diagnostics.md and plots", file=sys.stderr)
    return table


def _invariance_suite(data_dir: Path, suite: str | Path | None):
    """The suite of the field invariance: `suite`, else the one meta.json names."""
    from bench.suite import load_suite

    if suite is None:
        recorded = load_meta(data_dir).get("suite")
        if not recorded or not Path(recorded).is_file():
            raise UserError(
                f"{data_dir}/meta.json: suite {recorded!r} is not a file here: give the suite "
                "of the field invariance with --suite SUITE (or --scenes 0 to skip it)"
            )
        suite = recorded
    return load_suite(suite)


def field_invariance(teachers, data_dir, suite, scenes, warmup, progress) -> pd.DataFrame:
    """The field invariance of every teacher on one set of rendered looks."""
    from bench.analysis import field_invariance as fi
    from bench.teachers.registry import load_teacher

    echo = (lambda m: print(m, file=sys.stderr)) if progress else None
    views = fi.render_views(suite, scenes, warmup, echo)
    rows = []
    for teacher in teachers:
        field = NONE_FIELD if teacher == "none" else teacher
        cache = TeacherCache.open(data_dir, field)
        adapter = load_teacher(field, data_dir, cache.manifest.get("weights"), "cpu")
        mean = np.asarray(cache.manifest["mean"], np.float32)
        std = np.asarray(cache.manifest["std"], np.float32)
        fields = fi.view_fields(adapter, views, mean, std)
        rows += fi.field_rows(teacher, views, fields)
    return pd.DataFrame(rows)


# ---------------------------------------------------------------------------------------------
# Output: CSV, Markdown, plots


def _markdown(table: pd.DataFrame, notes: list[str]) -> str:
    cols = [
        "teacher",
        "probe",
        "inputs",
        "r2_test",
        "95% CI",
        "r2_val",
        "lambda",
        "solver",
        "features",
        "published_r2",
    ]

    def cell(value: object) -> str:
        if value is None or (isinstance(value, float) and np.isnan(value)):
            return ""
        if isinstance(value, float):
            return f"{value:.4g}" if abs(value) >= 1e3 or 0 < abs(value) < 1e-3 else f"{value:.3f}"
        return str(value)

    lines = ["# Representation diagnostics", ""] + [f"- {n}" for n in notes] + [""]
    lines += ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]

    def value(row: pd.Series, col: str) -> str:
        if col == "95% CI":
            return f"[{row['r2_test_lo']:.3f}, {row['r2_test_hi']:.3f}]"
        return cell(row[col])

    lines += ["| " + " | ".join(value(row, c) for c in cols) + " |" for _, row in table.iterrows()]
    return "\n".join(lines) + "\n"


def _r2(table: pd.DataFrame, teacher: str, probe_name: str) -> float:
    rows = table[(table.teacher == teacher) & (table.probe == probe_name)]
    return float(rows.r2_test.iloc[0])


def _plots(table: pd.DataFrame, curves: dict[str, dict[str, np.ndarray]], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(curves)
    fig, axes = plt.subplots(1, len(names), figsize=(4.2 * len(names), 2.8), squeeze=False)
    for ax, name in zip(axes[0], names, strict=True):
        r2 = curves[name]["position_r2"].reshape(8, 16)
        # an over-fitted position can sit far below 0; clip so the informative range keeps colour
        low = max(float(r2.min()), -0.25)
        image = ax.imshow(r2, cmap="viridis", vmin=low, vmax=max(float(r2.max()), low + 1e-3))
        ax.axvline(7.5, color="white", lw=1)
        ax.set_title(f"{name}: per-position test R$^2$", fontsize=9)
        ax.set_xticks([3.5, 11.5], ["third person", "wrist"])
        ax.set_yticks([])
        fig.colorbar(image, ax=ax, fraction=0.025, extend="min" if r2.min() < low else "neither")
    fig.tight_layout()
    fig.savefig(out / "position_r2.png", dpi=120)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(4.5, 3.5))
    for name in names:
        x, y = _r2(table, name, "action_readability"), _r2(table, name, "future_change_h2")
        ax.scatter(x, y)
        ax.annotate(name, (x, y), textcoords="offset points", xytext=(4, 4), fontsize=8)
    ax.set_xlabel("action readability (test R$^2$)")
    ax.set_ylabel("future-change predictability h2 (test R$^2$)")
    fig.tight_layout()
    fig.savefig(out / "readability_vs_predictability.png", dpi=120)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(5, 3.5))
    for name in names:
        ax.plot(range(len(INCREMENT_INPUTS)), curves[name]["increment"], marker="o", label=name)
    ax.set_xticks(range(len(INCREMENT_INPUTS)), INCREMENT_INPUTS, fontsize=8)
    ax.set_ylabel("action test R$^2$")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "increment.png", dpi=120)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(5, 3.5))
    for name in names:
        ax.plot(TOP_M, curves[name]["top_m"], marker="o", label=name)
    ax.set_xscale("log", base=2)
    ax.set_xticks(TOP_M, [str(m) for m in TOP_M])
    ax.set_xlabel("top-m positions (ranked on validation)")
    ax.set_ylabel("action test R$^2$")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "top_m.png", dpi=120)
    plt.close(fig)


def _invariance_markdown(invariance: pd.DataFrame) -> str:
    """Teacher x (category, level) pivot of the normalised field distance."""
    moved = invariance[invariance["metric"] == "normalised_distance"]
    pivot = moved.pivot_table(index=["category", "condition"], columns="policy", values="value",
                              sort=False)  # fmt: skip
    between = invariance[invariance["metric"] == "between_scene_distance"].set_index("policy")
    cols = list(pivot.columns)
    lines = ["", "## Field invariance", "",
             "Clean-vs-perturbed cosine distance of the field / mean distance between clean "
             "scenes (1.0: the level moves the field as far as another episode does).", "",
             "| category | level | " + " | ".join(cols) + " |", "|---|---|" + "---|" * len(cols)]
    for (category, condition), values in pivot.iterrows():
        cells = " | ".join(f"{values[c]:.3f}" for c in cols)
        lines.append(f"| {category} | {condition} | {cells} |")
    scale = " | ".join(f"{between.loc[c, 'value']:.4f}" for c in cols)
    lines.append(f"| between scenes | (cosine distance) | {scale} |")
    return "\n".join(lines) + "\n"


def write_report(
    table: pd.DataFrame, curves: dict, notes: list[str], out: Path,
    invariance: pd.DataFrame | None = None,
) -> None:  # fmt: skip
    """diagnostics.csv, diagnostics.md, the four plots and, with `invariance`,
    field_invariance.csv; each written whole or not at all."""
    out.mkdir(parents=True, exist_ok=True)
    tmp = out / "diagnostics.csv.tmp"
    table.to_csv(tmp, index=False)
    tmp.replace(out / "diagnostics.csv")
    text = _markdown(table, notes)
    if invariance is not None and len(invariance):
        tmp = out / "field_invariance.csv.tmp"
        invariance.to_csv(tmp, index=False)
        tmp.replace(out / "field_invariance.csv")
        text += _invariance_markdown(invariance)
        from bench.analysis.field_invariance import plot

        plot(invariance, out / "field_invariance.png")
    tmp = out / "diagnostics.md.tmp"
    tmp.write_text(text)
    tmp.replace(out / "diagnostics.md")
    _plots(table, curves, out)
