"""The training loop of ARPS-family policies.

`resolve_config(profile, overrides)` merges a scale profile with `--set` switches into a checked
`TrainConfig`; `train(cfg, data_dir, out_dir)` trains it on the demonstration windows and writes a
checkpoint directory:

- `config.json`: the resolved config, its hash, the data-derived model fields and the action /
  proprio normalisation statistics of the dataset (written first, so a resume can verify it);
- `train_state.safetensors`: every parameter and the AdamW moments, rewritten atomically every
  `ckpt_every` steps (the step is in its metadata): a killed run resumes from it;
- `metrics.jsonl`: every loss term, the learning rate and samples/s, every `log_every` steps;
- `model.safetensors`: the inference weights (no decoding heads, no video layers past l), then
  `DONE` (a JSON summary) when the run has finished.

Runs are deterministic for a seed: the initialisation draws from `seed`, and each step's batch
and noise draw from a generator seeded by (seed, step), so a resumed run continues exactly where
the uninterrupted one would be. Nothing is ever unpickled: checkpoints are safetensors + JSON.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import shutil
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, get_type_hints

import torch
from safetensors.torch import load_file, save_file

from bench.analysis.sensitivity import draw_windows, measure
from bench.core.devices import device_label, resolve_device
from bench.core.errors import ConfigError, UserError, choices_hint
from bench.core.files import atomic_path, atomic_write_json, atomic_write_text
from bench.core.schedules import warmup_then_cosine
from bench.data.episodes import load_meta
from bench.data.windows import WindowDataset
from bench.teachers.cache import TeacherCache
from bench.tracking import training as tracked
from bench.training.augment import color_jitter, random_shift
from bench.training.hosts import host_summary, note_sitting
from bench.training.precision import OP_CLASSES, PRECISIONS, PrecisionPlan, plan_precision
from bench.training.profiles import TRAIN_FIELDS, load_profile
from models.config import ModelConfigError, PolicyConfig
from models.registry import build_policy

if TYPE_CHECKING:
    from bench.tracking import TrackingOptions

ADAM_BETAS = (0.9, 0.95)
CHECKPOINT_FORMAT = "arps-bench-checkpoint/1"
# Fields that change how a run is carried out but not what it computes; left out of the hash.
NON_SEMANTIC = ("threads", "ckpt_every", "log_every", "snapshot_every", "profile", "device")


@dataclass
class TrainConfig:
    """A fully resolved training run: the model switches and the optimisation budget."""

    model: PolicyConfig
    """Architecture and loss switches (see `models.config.PolicyConfig`)."""
    steps: int = 300
    """Optimiser steps."""
    batch_size: int = 16
    """Training windows per step."""
    lr: float = 1e-3
    """Peak learning rate (the report's 1e-4 is for its 5B-parameter scale)."""
    warmup_frac: float = 0.05
    """Fraction of the steps with a linear warm-up before the cosine decay."""
    weight_decay: float = 0.01
    """AdamW decoupled weight decay on matrices (not on biases or norms)."""
    grad_clip: float = 1.0
    """Global gradient-norm clip; 0 disables it."""
    augment_shift: float = 0.0625
    """Random-shift augmentation of the training frames, as a fraction of the image side (4 px at
    64 px); each view of a window is shifted once for all its frames. 0 disables it."""
    augment_color: float = 0.0
    """Colour-jitter augmentation of the training frames (brightness, contrast, saturation and
    per-channel gain, each drawn from [1 - s, 1 + s] per view of a window; the gains from
    [1 - s/2, 1 + s/2]); the same for every family. 0 disables it."""
    ema: bool = False
    """Evaluate an exponential moving average of the weights in place of the raw weights
    (diffusion_policy's EMAModel): the inference weights, snapshots and the sensitivity probe use
    the average, the optimiser keeps training the raw weights."""
    precision: str = "fp32"
    """Compute precision of the forward pass: fp32, or bf16 (mixed: fp32 master weights,
    optimiser state and losses; on the CPU each op in the precision measured faster, see
    bench/training/precision.py)."""
    ema_power: float = 0.75
    """Warm-up of the average's decay, 1 - (1 + step) ** -ema_power (diffusion_policy's default
    0.75: decay 0.99 by step 460, 0.9956 at step 1,400), capped at 0.9999."""
    seed: int = 0
    """Seed of the initialisation, the batch order and every noise draw."""
    threads: int = 1
    """torch CPU threads."""
    ckpt_every: int = 100
    """Steps between resumable checkpoints."""
    log_every: int = 10
    """Steps between metrics lines and progress-bar updates."""
    snapshot_every: int = 0
    """Steps between inference snapshots kept in `snapshots/step_NNNNNN/` (each one a checkpoint
    that `eval --policy` accepts: the points of a learning curve); 0 keeps none."""
    profile: str = "quick"
    """Name of the profile this was resolved from (a record only)."""
    device: str = "cpu"
    """torch device of the run: cpu, cuda or auto (the `--device` option, not a `--set` key;
    where a run trains is not part of its hash)."""

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrainConfig:
        data = dict(data)
        return cls(model=PolicyConfig.from_dict(data.pop("model")), **data)

    def hash(self) -> str:
        """Stable 16-hex-digit hash of everything that changes what the run computes."""
        data = {k: v for k, v in self.to_dict().items() if k not in NON_SEMANTIC}
        if data["precision"] == "fp32":  # the default hashes as before the field existed
            del data["precision"]
        blob = json.dumps(data, sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(blob.encode()).hexdigest()[:16]

    def validate(self) -> TrainConfig:
        """Raises ModelConfigError naming the first invalid field; returns self."""
        self.model.validate()
        positive = ("steps", "batch_size", "threads", "ckpt_every", "log_every")
        for name in positive:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ModelConfigError(name, f"expected a positive int, got {value!r}")
        if (
            isinstance(self.snapshot_every, bool)
            or not isinstance(self.snapshot_every, int)
            or (self.snapshot_every < 0)
        ):
            raise ModelConfigError(
                "snapshot_every", f"expected an int >= 0, got {self.snapshot_every!r}"
            )
        if not self.lr > 0:
            raise ModelConfigError("lr", f"expected > 0, got {self.lr}")
        if not 0 <= self.warmup_frac < 1:
            raise ModelConfigError("warmup_frac", f"expected in [0, 1), got {self.warmup_frac}")
        if not 0 <= self.augment_color < 1:
            raise ModelConfigError(
                "augment_color", f"expected a strength in [0, 1), got {self.augment_color}"
            )
        if not 0 <= self.augment_shift < 0.5:
            raise ModelConfigError(
                "augment_shift", f"expected a fraction in [0, 0.5), got {self.augment_shift}"
            )
        if self.weight_decay < 0 or self.grad_clip < 0:
            field = "weight_decay" if self.weight_decay < 0 else "grad_clip"
            raise ModelConfigError(field, "expected >= 0")
        if self.seed < 0:
            raise ModelConfigError("seed", f"expected >= 0, got {self.seed}")
        if self.precision not in PRECISIONS:
            raise ModelConfigError(
                "precision", f"expected one of {', '.join(PRECISIONS)}, got {self.precision!r}"
            )
        if not 0 < self.ema_power <= 1:
            raise ModelConfigError("ema_power", f"expected in (0, 1], got {self.ema_power}")
        return self


# ----------------------------------------------------------------------------- resolving configs

MODEL_TYPES = get_type_hints(PolicyConfig)
TRAIN_TYPES = {k: v for k, v in get_type_hints(TrainConfig).items() if k in TRAIN_FIELDS}


def field_docs(cls: type) -> dict[str, str]:
    """The first sentence of each dataclass field's docstring (the string under the field)."""
    import ast
    import inspect

    body = ast.parse(inspect.getsource(cls)).body[0].body  # type: ignore[attr-defined]
    docs = {}
    for node, after in zip(body, body[1:], strict=False):
        if isinstance(node, ast.AnnAssign) and isinstance(after, ast.Expr):
            text = " ".join(str(getattr(after.value, "value", "")).split())
            docs[node.target.id] = text.split(". ")[0].rstrip(".")  # type: ignore[union-attr]
    return docs


def settable_keys() -> dict[str, str]:
    """Every `--set` key -> "type: description", for `--help`."""
    out = {}
    for cls, types in ((PolicyConfig, MODEL_TYPES), (TrainConfig, TRAIN_TYPES)):
        docs = field_docs(cls)
        for name, kind in types.items():
            out[name] = f"{kind.__name__}: {docs.get(name, '')}"
    out["extract_layer"] += " (or first / mid / last)"
    return out


def resolve_config(
    profile: str | Path, overrides: dict[str, str | int | float | bool] | None = None
) -> TrainConfig:
    """The profile with `overrides` applied (keys: model or train fields, optionally prefixed
    `model.` / `train.`), checked. Raises ConfigError naming the key on an unknown key, a bad
    value or an invalid combination."""
    prof = load_profile(profile)
    sections = {"model": dict(prof["model"]), "train": dict(prof["train"])}
    sources: dict[str, str] = {k: prof["path"] for s in sections.values() for k in s}
    for key, raw in (overrides or {}).items():
        section, name = _locate(key)
        sections[section][name] = raw
        sources[name] = "--set"
    for section, types in (("model", MODEL_TYPES), ("train", TRAIN_TYPES)):
        values = sections[section]
        for name in list(values):
            if section == "model" and name == "extract_layer":
                continue
            values[name] = _coerce(values[name], types[name], sources[name], name)
    model = sections["model"]
    depth = model.get("video_layers", PolicyConfig.video_layers)
    if "extract_layer" in model:
        model["extract_layer"] = _layer(model["extract_layer"], depth, sources["extract_layer"])
    try:
        cfg = TrainConfig(model=PolicyConfig(**model), profile=prof["name"], **sections["train"])
        return cfg.validate()
    except ModelConfigError as err:
        message = str(err).split(": ", 1)[1]
        raise ConfigError(sources.get(err.field, prof["path"]), err.field, message) from None


def _locate(key: str) -> tuple[str, str]:
    section, _, name = key.rpartition(".")
    if section in ("", "model") and name in MODEL_TYPES:
        return "model", name
    if section in ("", "train") and name in TRAIN_TYPES:
        return "train", name
    hint = choices_hint(name, [*MODEL_TYPES, *TRAIN_TYPES], label="keys")
    raise ConfigError("--set", key, f"unknown key{hint}; `train --help` lists every key")


def _coerce(value: Any, kind: type, source: str, name: str) -> Any:
    """Parses a `--set` string or checks a YAML scalar against the field's type."""
    bad = ConfigError(source, name, f"expected {kind.__name__}, got {value!r}")
    if kind is bool:
        if isinstance(value, bool):
            return value
        lowered = str(value).strip().lower()
        if lowered in ("true", "yes", "1"):
            return True
        if lowered in ("false", "no", "0"):
            return False
        raise bad
    if isinstance(value, bool):
        raise bad
    try:
        if kind is int:
            number = float(value) if isinstance(value, str) and "e" in value.lower() else value
            if isinstance(number, float) and not number.is_integer():
                raise bad
            return int(number) if isinstance(number, float) else int(str(number))
        if kind is float:
            return float(value)
    except ValueError:
        raise bad from None
    if kind is str:
        if not isinstance(value, str) or not value.strip():
            raise bad
        return value.strip()
    raise bad


def _layer(value: Any, depth: int, source: str) -> int:
    names = {"first": 1, "mid": max(1, depth // 2), "last": depth}
    if isinstance(value, str) and value.strip().lower() in names:
        return names[value.strip().lower()]
    return _coerce(value, int, source, "extract_layer")


# ----------------------------------------------------------------------------- the loop


def train(
    cfg: TrainConfig,
    data_dir: Path,
    out_dir: Path,
    progress: bool = True,
    on_step: Callable[[int], None] | None = None,
    tracking: TrackingOptions | None = None,
) -> Path:
    """Trains `cfg` on the train split of `data_dir` into `out_dir` and returns it.

    A finished checkpoint of the same config is returned at once; a partial one is resumed; a
    checkpoint of another config is refused (UserError), never overwritten. `on_step(step)` is
    called after every completed step. With `tracking`, every metrics line and sensitivity
    probe also goes to TensorBoard (and W&B) (`bench.tracking`).
    """
    out_dir = Path(out_dir)
    if _finished(out_dir, cfg):
        return out_dir

    meta = load_meta(data_dir)
    cache = None
    if cfg.model.uses_teacher:
        cache = TeacherCache.open(data_dir, cfg.model.teacher)
    dataset = WindowDataset(data_dir, split="train", teacher=cache)
    try:
        probe = WindowDataset(data_dir, split="val")
    except UserError:  # a dataset too small for a validation split
        probe = None
    return fit(
        cfg,
        dataset,
        out_dir,
        normalization=normalization_from_meta(meta),
        teacher_dim=cache.dim if cache is not None else 0,
        data_info={"data_dir": str(Path(data_dir).resolve()), "windows": len(dataset)},
        progress=progress,
        on_step=on_step,
        probe=probe,
        tracking=tracking,
    )


NORMALIZATION_KEYS = ("action_low", "action_high", "proprio_mean", "proprio_std")


def normalization_from_meta(meta: dict[str, Any]) -> dict[str, list[float]]:
    """The dataset's action range and proprio statistics, as stored in config.json: the policy
    maps actions in [-1, 1] to [action_low, action_high] and z-scores proprio with them."""
    missing = [key for key in NORMALIZATION_KEYS if key not in meta]
    if missing:
        raise UserError(f"meta.json: missing {', '.join(missing)} (the normalisation statistics)")
    return {key: [float(v) for v in meta[key]] for key in NORMALIZATION_KEYS}


def fit(
    cfg: TrainConfig,
    dataset: Any,
    out_dir: Path,
    normalization: dict[str, Any],
    teacher_dim: int = 0,
    data_info: dict[str, Any] | None = None,
    progress: bool = True,
    on_step: Callable[[int], None] | None = None,
    probe: Any = None,
    tracking: TrackingOptions | None = None,
) -> Path:
    """The loop of `train` on any dataset with the WindowDataset contract (`len`, `ds[i]`).

    With `probe` (held-out windows), the input sensitivity of the model
    (`bench.analysis.sensitivity`) is measured at every snapshot and at the end, and appended
    to `sensitivity.jsonl`."""
    out_dir = Path(out_dir)
    if _finished(out_dir, cfg):
        return out_dir
    trainer = Trainer(cfg, dataset, teacher_dim, plan=_recorded_plan(out_dir))
    out_dir.mkdir(parents=True, exist_ok=True)
    _write_config(out_dir, cfg, trainer, normalization, data_info or {})
    start = trainer.resume(out_dir / "train_state.safetensors")
    note_sitting(out_dir, start, cfg.threads)  # host.json: which host class trains which steps
    log = MetricsLog(out_dir / "metrics.jsonl", keep_through=start)
    tracker = tracked.open_training_tracker(tracking, cfg.to_dict(), start)
    bar = _progress_bar(cfg.steps, start, progress)
    window: list[dict[str, float]] = []
    t_window, t_run = time.perf_counter(), time.perf_counter()
    for step in range(start, cfg.steps):
        window.append(trainer.step(step))
        done = step + 1
        if done % cfg.log_every == 0 or done == cfg.steps:
            now = time.perf_counter()
            row = _mean_terms(window) | {
                "step": done,
                "lr": trainer.lr_at(step),
                "samples_per_s": len(window) * cfg.batch_size / (now - t_window),
            }
            log.write(row)
            if tracker is not None:
                tracker.log_scalars(tracked.train_tags(log.last), done)
            if bar is not None:
                bar.set_postfix({k: f"{v:.3g}" for k, v in row.items() if k not in ("step", "lr")})
            window, t_window = [], now
        if done % cfg.ckpt_every == 0 or done == cfg.steps:
            trainer.save_state(out_dir / "train_state.safetensors", done)
        if cfg.snapshot_every and done % cfg.snapshot_every == 0:
            with trainer.evaluated_weights():
                _save_snapshot(trainer, out_dir, done)
                _track(tracker, _log_sensitivity(trainer, probe, out_dir, done), done)
        if bar is not None:
            bar.update(1)
        if on_step is not None:
            on_step(done)
    if bar is not None:
        bar.close()
    wall = time.perf_counter() - t_run
    trained = cfg.steps - start
    with trainer.evaluated_weights():
        if trained and not (cfg.snapshot_every and cfg.steps % cfg.snapshot_every == 0):
            _track(tracker, _log_sensitivity(trainer, probe, out_dir, cfg.steps), cfg.steps)
        _save_atomic(trainer.model.inference_state_dict(), out_dir / "model.safetensors", {})
    summary = {
        "steps": cfg.steps,
        "steps_this_run": trained,
        "wall_s": round(wall, 3),
        "samples_per_s": round(trained * cfg.batch_size / wall, 2) if trained else None,
        "device": device_label(trainer.device),
        "host": host_summary(out_dir),
        "final": log.last,
    }
    atomic_write_json(out_dir / "DONE", summary, indent=2)
    tracked.finish_training(tracker, tracking, cfg.steps)
    return out_dir


class Trainer:
    """A model, its optimiser and the step function (shared by `fit` and the throughput probe)."""

    def __init__(
        self,
        cfg: TrainConfig,
        dataset: Any,
        teacher_dim: int = 0,
        plan: PrecisionPlan | None = None,
    ) -> None:
        """`plan`: the precision plan to keep (a resumed run's); measured afresh when None."""
        cfg.validate()
        if len(dataset) == 0:
            raise UserError("dataset: the train split holds no training windows")
        torch.set_num_threads(cfg.threads)
        self.cfg, self.dataset = cfg, dataset
        sample = dataset[0]
        self.model_cfg = fitted_model_config(cfg.model, sample, teacher_dim)
        self.image_size = list(sample["frames"].shape[-3:-1])
        self.device = resolve_device(cfg.device)
        torch.manual_seed(cfg.seed)  # the initialisation is drawn on the CPU on every device
        self.model = build_policy(self.model_cfg).to(self.device)
        self.optimizer = make_optimizer(self.model, cfg)
        where = (cfg.precision, torch.device(self.device).type)
        kept = plan is not None and (plan.precision, plan.device_type) == where
        self.precision = plan if plan is not None and kept else self._plan()
        self.average = WeightAverage(self.model, cfg.ema_power) if cfg.ema else None
        self._perms: dict[int, torch.Tensor] = {}

    def _plan(self) -> PrecisionPlan:
        return plan_precision(
            self.cfg.precision, self.device, self.model_cfg.width, self.cfg.threads
        )

    def lr_at(self, step: int) -> float:
        return lr_at(step, self.cfg)

    def batch_indices(self, step: int) -> list[int]:
        """Epoch-wise shuffles, each seeded by (seed, epoch): a pure function of the step."""
        n, b = len(self.dataset), self.cfg.batch_size
        out = []
        for pos in range(step * b, (step + 1) * b):
            epoch = pos // n
            if epoch not in self._perms:
                self._perms = {
                    epoch: torch.randperm(n, generator=_generator(self.cfg.seed, "order", epoch))
                }
            out.append(int(self._perms[epoch][pos % n]))
        return out

    def step(self, step: int) -> dict[str, float]:
        for group in self.optimizer.param_groups:
            group["lr"] = self.lr_at(step)
        batch = collate([self.dataset[i] for i in self.batch_indices(step)])
        pad = round(self.cfg.augment_shift * self.image_size[0])
        batch["frames"] = random_shift(batch["frames"], pad, _generator(self.cfg.seed, "aug", step))
        batch["frames"] = color_jitter(
            batch["frames"], self.cfg.augment_color, _generator(self.cfg.seed, "color", step)
        )
        batch = to_device(batch, self.device)
        self.model.train()
        with self.precision.forward():
            terms = self.model.compute_loss(batch, _generator(self.cfg.seed, "noise", step))
        terms = {k: v.float() for k, v in terms.items()}  # no-op in fp32; bf16 losses to fp32
        self.optimizer.zero_grad(set_to_none=True)
        terms["loss"].backward()
        if self.cfg.grad_clip > 0:
            torch.nn.utils.clip_grad_norm_(self.model.parameters(), self.cfg.grad_clip)
        self.optimizer.step()
        if self.average is not None:
            self.average.update(self.model, step)
        return {k: float(v.detach()) for k, v in terms.items()}

    def evaluated_weights(self) -> contextlib.AbstractContextManager[None]:
        """The weights inference uses swapped into the model for the duration of the block: the
        moving average with `ema`, else the raw weights as they are."""
        if self.average is None:
            return contextlib.nullcontext()
        return self.average.swapped_in(self.model)

    def save_state(self, path: Path, step: int) -> None:
        tensors = {f"model.{k}": v for k, v in self.model.state_dict().items()}
        if self.average is not None:
            tensors |= {f"ema.{k}": v for k, v in self.average.state.items()}
        for index, state in self.optimizer.state_dict()["state"].items():
            for name, value in state.items():
                tensors[f"opt.{index}.{name}"] = torch.as_tensor(value)
        _save_atomic(tensors, path, {"step": str(step), "hash": self.cfg.hash()})

    def resume(self, path: Path) -> int:
        """Loads a train state if there is one; returns the step to continue from."""
        if not path.is_file():
            return 0
        from safetensors import safe_open

        with safe_open(str(path), framework="pt") as handle:
            meta = handle.metadata() or {}
        if meta.get("hash") != self.cfg.hash():
            raise UserError(f"{path}: a train state of another config (hash {meta.get('hash')})")
        tensors = load_file(str(path))
        model_state = {k[6:]: v for k, v in tensors.items() if k.startswith("model.")}
        self.model.load_state_dict(model_state, strict=True)
        if self.average is not None:
            self.average.load({k[4:]: v for k, v in tensors.items() if k.startswith("ema.")}, path)
        opt_state = self.optimizer.state_dict()
        opt_state["state"] = {}
        for key, value in tensors.items():
            if key.startswith("opt."):
                _, index, name = key.split(".", 2)
                opt_state["state"].setdefault(int(index), {})[name] = value
        self.optimizer.load_state_dict(opt_state)
        return int(meta["step"])


class WeightAverage:
    """An exponential moving average of a model's floating-point parameters and buffers, with
    diffusion_policy's warm-up: decay_t = min(1 - (1 + t) ** -power, 0.9999), so the first steps,
    far from any optimum, are forgotten quickly and the late ones averaged over a few hundred
    steps. Evaluating the average smooths out the last updates' noise, one source of the
    spread between training seeds."""

    MAX_DECAY = 0.9999

    def __init__(self, model: torch.nn.Module, power: float) -> None:
        self.power = power
        self.state = {
            k: v.detach().clone() for k, v in model.state_dict().items() if v.is_floating_point()
        }

    def decay(self, step: int) -> float:
        return min(1.0 - (1.0 + step) ** -self.power, self.MAX_DECAY)

    @torch.no_grad()
    def update(self, model: torch.nn.Module, step: int) -> None:
        decay = self.decay(step)
        current = model.state_dict()
        for name, average in self.state.items():
            average.lerp_(current[name].detach(), 1.0 - decay)

    def load(self, tensors: dict[str, torch.Tensor], source: Path) -> None:
        if set(tensors) != set(self.state):
            raise UserError(f"{source}: the train state's moving average does not fit the model")
        for name, value in tensors.items():
            self.state[name].copy_(value)

    @contextlib.contextmanager
    def swapped_in(self, model: torch.nn.Module) -> Iterator[None]:
        raw = {k: v.detach().clone() for k, v in model.state_dict().items() if k in self.state}
        model.load_state_dict(self.state, strict=False)
        try:
            yield
        finally:
            model.load_state_dict(raw, strict=False)


def fitted_model_config(model: PolicyConfig, sample: dict, teacher_dim: int) -> PolicyConfig:
    """The model config with the data-derived teacher width, checked against one window."""
    frames, actions = sample["frames"], sample["actions"]
    if tuple(frames.shape[:2]) != (9, 2) or frames.shape[-1] != 3:
        raise UserError(f"dataset: frames are {tuple(frames.shape)}, expected [9, 2, H, W, 3]")
    h, w = frames.shape[2:4]
    if h != w or h % 8:
        raise UserError(
            f"dataset: images are {h}x{w}; the tokenizer needs square sides divisible by 8"
        )
    if tuple(actions.shape) != (model.chunk, model.action_dim):
        raise UserError(
            f"dataset: actions are {tuple(actions.shape)}, the model expects "
            f"[chunk={model.chunk}, action_dim={model.action_dim}]"
        )
    if sample["proprio"].shape[-1] != model.proprio_dim:
        raise UserError(
            f"dataset: proprio has {sample['proprio'].shape[-1]} channels, the model expects "
            f"proprio_dim={model.proprio_dim} (datasets of format 1 have 15: collect them again)"
        )
    if model.uses_teacher:
        teacher = sample.get("teacher")
        if teacher is None:
            raise UserError(f"dataset: teacher {model.teacher} is set but windows carry no teacher")
        teacher_dim = teacher_dim or int(teacher.shape[-1])
        if tuple(teacher.shape) != (3, 128, teacher_dim):
            raise UserError(
                f"dataset: teacher targets are {tuple(teacher.shape)}, "
                f"expected [3, 128, {teacher_dim}]"
            )
        return replace(model, teacher_dim=teacher_dim, image_size=int(h))
    return replace(model, image_size=int(h))


def make_optimizer(model: torch.nn.Module, cfg: TrainConfig) -> torch.optim.AdamW:
    """AdamW, betas (0.9, 0.95); weight decay on matrices only (nanoGPT's split).

    `foreach`: one multi-tensor kernel per update op instead of a Python loop over the ~280
    parameters, bit-identical to the loop on the CPU and half its time (`fused` is faster still
    but rounds differently)."""
    params = [p for p in model.parameters() if p.requires_grad]
    groups = [
        {"params": [p for p in params if p.dim() >= 2], "weight_decay": cfg.weight_decay},
        {"params": [p for p in params if p.dim() < 2], "weight_decay": 0.0},
    ]
    return torch.optim.AdamW(groups, lr=cfg.lr, betas=ADAM_BETAS, foreach=True)


def lr_at(step: int, cfg: TrainConfig) -> float:
    """Linear warm-up over `warmup_frac` of the steps, then cosine decay to zero."""
    return warmup_then_cosine(step, cfg.steps, cfg.lr, round(cfg.warmup_frac * cfg.steps))


def to_device(batch: dict[str, Any], device: str) -> dict[str, Any]:
    """The batch with its tensors on `device` (lists of strings stay as they are)."""
    if device == "cpu":
        return batch
    return {
        k: v.to(device, non_blocking=True) if torch.is_tensor(v) else v for k, v in batch.items()
    }


def collate(items: Sequence[dict]) -> dict[str, Any]:
    """Stacks WindowDataset items into a batch (strings become lists)."""
    batch: dict[str, Any] = {}
    for key in ("frames", "frame_valid", "actions", "action_pad", "proprio", "teacher"):
        if key in items[0] and items[0][key] is not None:
            batch[key] = torch.stack([torch.as_tensor(item[key]) for item in items])
    for key in ("instruction", "task", "episode", "t"):
        if key in items[0]:
            batch[key] = [item[key] for item in items]
    return batch


def measure_throughput(
    cfg: TrainConfig, data_dir: Path, steps: int = 20, warmup: int = 3
) -> dict[str, Any]:
    """Training samples/s of `cfg` on `data_dir` (data loading included), after a warm-up, and
    the step's distance to the device's GEMM rate (`probe_throughput`)."""

    cache = None
    if cfg.model.uses_teacher:
        cache = TeacherCache.open(data_dir, cfg.model.teacher)
    dataset = WindowDataset(data_dir, split="train", teacher=cache)
    return probe_throughput(Trainer(cfg, dataset, cache.dim if cache else 0), steps, warmup)


def probe_throughput(trainer: Trainer, steps: int, warmup: int) -> dict[str, Any]:
    """Samples/s of `trainer` after `warmup` steps, then one more step under the FLOP counter
    and the device's GEMM sweep: how far the step is from the machine's dense rate."""
    from bench.training import roofline

    figures = _time_steps(trainer, steps, warmup)
    flops = roofline.count_step_flops(lambda: trainer.step(warmup + steps))
    rates = roofline.gemm_rates(trainer.device, trainer.cfg.threads)
    return figures | roofline.limit_report(flops, figures["steps_per_s"], rates)


def _time_steps(trainer: Trainer, steps: int, warmup: int) -> dict[str, Any]:
    for step in range(warmup):
        trainer.step(step)
    start = time.perf_counter()
    for step in range(warmup, warmup + steps):
        trainer.step(step)
    wall = time.perf_counter() - start
    b = trainer.cfg.batch_size
    return {
        "profile": trainer.cfg.profile,
        "batch_size": b,
        "threads": trainer.cfg.threads,
        "device": device_label(trainer.device),
        "precision": trainer.cfg.precision,
        "precision_plan": {op: getattr(trainer.precision, op) for op in OP_CLASSES},
        "steps": steps,
        "steps_per_s": steps / wall,
        "samples_per_s": steps * b / wall,
        "parameters": sum(p.numel() for p in trainer.model.parameters()),
    }


# ----------------------------------------------------------------------------- files


def _finished(out_dir: Path, cfg: TrainConfig) -> bool:
    """True when out_dir holds the finished run of `cfg`; refuses another config's checkpoint."""
    config_path = out_dir / "config.json"
    if not config_path.is_file():
        if (out_dir / "DONE").exists():
            raise UserError(f"{out_dir}: has DONE but no config.json; not a checkpoint to reuse")
        return False
    try:
        recorded = json.loads(config_path.read_text())["hash"]
    except (ValueError, KeyError):
        raise UserError(
            f"{config_path}: unreadable checkpoint config (expected JSON with `hash`)"
        ) from None
    if recorded != cfg.hash():
        raise UserError(
            f"{out_dir}: holds a checkpoint of another config (hash {recorded}, this run is "
            f"{cfg.hash()}); choose another --out"
        )
    return (out_dir / "DONE").is_file() and (out_dir / "model.safetensors").is_file()


def _write_config(
    out_dir: Path, cfg: TrainConfig, trainer: Trainer, normalization: dict, data_info: dict
) -> None:
    record = {
        "format": CHECKPOINT_FORMAT,
        "hash": cfg.hash(),
        "config": cfg.to_dict(),
        "model": trainer.model_cfg.to_dict(),
        "normalization": normalization,
        "image_size": trainer.image_size,
        "device": device_label(trainer.device),
        "precision_plan": trainer.precision.to_dict(),
        "data": data_info,
        "torch": torch.__version__,
    }
    atomic_write_json(out_dir / "config.json", record, indent=2)


def _recorded_plan(out_dir: Path) -> PrecisionPlan | None:
    """The precision plan of a checkpoint already started in `out_dir` (None: none recorded)."""
    path = out_dir / "config.json"
    if not path.is_file():
        return None
    recorded = json.loads(path.read_text()).get("precision_plan")
    return PrecisionPlan.from_dict(recorded) if recorded else None


class MetricsLog:
    """Appends JSON lines; on resume, drops lines past the resumed step (they are recomputed
    identically) so the log never holds a step twice."""

    def __init__(self, path: Path, keep_through: int) -> None:
        self.path = path
        self.last: dict[str, float] = {}
        _write_jsonl_atomic(path, _jsonl_rows_through(path, keep_through))

    def write(self, row: dict[str, float]) -> None:
        self.last = {k: round(v, 6) if isinstance(v, float) else v for k, v in row.items()}
        with self.path.open("a") as handle:
            handle.write(json.dumps(self.last) + "\n")


def _mean_terms(rows: list[dict[str, float]]) -> dict[str, float]:
    return {k: sum(r[k] for r in rows) / len(rows) for k in rows[0]}


def _generator(seed: int, stream: str, index: int) -> torch.Generator:
    """An independent random stream per (seed, purpose, step or epoch)."""
    digest = hashlib.blake2b(f"{seed}/{stream}/{index}".encode(), digest_size=8).digest()
    return torch.Generator().manual_seed(int.from_bytes(digest, "little") >> 1)


PROBE_WINDOWS = 128


def _log_sensitivity(trainer: Trainer, probe: Any, out_dir: Path, step: int) -> Any:
    """Appends the model's input sensitivity on `probe` windows to sensitivity.jsonl and
    returns the report (None without a probe)."""
    if probe is None or len(probe) < 2:
        return None

    report = measure(trainer.model, draw_windows(probe, PROBE_WINDOWS, trainer.cfg.seed))
    path = out_dir / "sensitivity.jsonl"
    rows = _jsonl_rows_through(path, step - 1)  # a resume recomputes the rest
    _write_jsonl_atomic(path, [*rows, {"step": step, **report.to_dict()}])
    return report


def _track(tracker: Any, report: Any, step: int) -> None:
    """Sends a sensitivity report's figures to the tracker, when there are both."""
    if tracker is not None and report is not None:
        tracker.log_scalars(tracked.sensitivity_tags(report.flat()), step)


def _jsonl_rows_through(path: Path, last_step: int) -> list[dict[str, Any]]:
    """The rows of a JSON-lines log up to `last_step`; a line cut by a kill is dropped."""
    rows = []
    if path.is_file():
        for line in path.read_text().splitlines():
            try:
                row = json.loads(line)
            except ValueError:
                continue
            if row.get("step", 0) <= last_step:
                rows.append(row)
    return rows


def _write_jsonl_atomic(path: Path, rows: list[dict[str, Any]]) -> None:
    atomic_write_text(path, "".join(json.dumps(r) + "\n" for r in rows))


def _save_snapshot(trainer: Trainer, out_dir: Path, step: int) -> Path:
    """An inference checkpoint of the weights at `step` beside the run's own config."""
    snap = out_dir / "snapshots" / f"step_{step:06d}"
    snap.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(out_dir / "config.json", snap / "config.json")
    _save_atomic(trainer.model.inference_state_dict(), snap / "model.safetensors", {})
    return snap


def _save_atomic(tensors: dict[str, torch.Tensor], path: Path, metadata: dict[str, str]) -> None:
    # Always from the CPU: a checkpoint written on a GPU loads anywhere.
    cpu = {k: v.detach().cpu().contiguous() for k, v in tensors.items()}
    with atomic_path(path) as tmp:
        save_file(cpu, str(tmp), metadata)


def _progress_bar(total: int, start: int, enabled: bool) -> Any:
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, initial=start, unit="step", dynamic_ncols=True)
