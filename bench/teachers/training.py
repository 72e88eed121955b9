"""Training of the offline teachers: the mini teachers on a dataset's own demonstration frames,
the broad teachers on a pretraining corpus (`bench.data.corpus`); one command each.

Resumable: a training state is written every `checkpoint_every_s` seconds and picked up by the
next run with the same arguments; the model files are only replaced when training finishes.
"""

from __future__ import annotations

import sys
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import torch

from bench.core.devices import device_label, resolve_device
from bench.core.errors import UserError
from bench.core.files import atomic_path, atomic_write_json
from bench.core.schedules import cosine_decay, warmup_fraction
from bench.core.vocabulary import BROAD_TEACHERS, OFFLINE_TEACHERS
from bench.teachers.bank import load_bank
from bench.teachers.episodes import dataset_hash
from bench.teachers.objectives import OBJECTIVES
from bench.teachers.registry import mini_dir
from models.teachers.mini import OBJECTIVES as NAME_TO_OBJECTIVE
from models.teachers.mini import MiniConfig, MiniEncoder


@dataclass(frozen=True)
class TrainArgs:
    """How a mini teacher is trained; one set per profile (`PROFILES`)."""

    steps: int
    """optimiser steps (training also stops at `time_limit_s`)"""
    batch_size: int
    """clips (jepa) or frames (dino, geom) per step"""
    dim: int
    """field width D"""
    depth: int
    """encoder blocks"""
    time_limit_s: float | None
    """optional wall-clock cap on training (None: run all `steps`). A cap makes the teacher,
    and every checkpoint trained on it, depend on the speed of the machine, so no profile sets
    one; it is there for a user who must bound a run's time and accepts that."""
    max_frames: int = 20_000
    """frames per camera kept in memory; beyond that, every k-th episode is used"""
    lr: float = 1e-3
    """peak AdamW learning rate (5 % linear warmup, cosine decay)"""
    weight_decay: float = 0.05
    """AdamW weight decay"""
    ema_start: float = 0.99
    """EMA momentum of the target / teacher encoder at step 0, raised to 1 by a cosine"""
    seed: int = 0
    """seed of sampling, masking and initialisation"""
    checkpoint_every_s: float = 60.0
    """seconds between resumable training states"""


PROFILES = {
    "quick": TrainArgs(steps=300, batch_size=16, dim=64, depth=3, time_limit_s=None),
    "mini": TrainArgs(steps=1500, batch_size=32, dim=128, depth=4, time_limit_s=None),
    "paper": TrainArgs(
        steps=20000, batch_size=128, dim=256, depth=6, time_limit_s=None, max_frames=200_000
    ),
}


# The broad teachers keep each profile's network (so a cache of either has the same width) and
# train ten times as many steps: the corpus holds about 20 times the demonstrations' frames.
BROAD_PROFILES = {
    "quick": replace(PROFILES["quick"], steps=3000, max_frames=60_000),
    "mini": replace(PROFILES["mini"], steps=15000, max_frames=150_000),
    "paper": replace(PROFILES["paper"], steps=200_000, max_frames=1_000_000),
}


def profile_args(name: str, profile: str) -> TrainArgs:
    """The training arguments of teacher `name` at `profile`."""
    table = BROAD_PROFILES if name in BROAD_TEACHERS else PROFILES
    if profile not in table:
        raise UserError(f"unknown profile {profile!r}: expected one of {', '.join(table)}")
    return table[profile]


def mini_config(name: str, args: TrainArgs) -> MiniConfig:
    """The network shape of a mini teacher at these arguments."""
    objective = NAME_TO_OBJECTIVE[name]
    frames, tubelet = (4, 2) if objective == "jepa" else (1, 1)
    return MiniConfig(
        objective,
        frames=frames,
        tubelet=tubelet,
        dim=args.dim,
        depth=args.depth,
        heads=max(1, args.dim // 32),
    )


def _schedules(step: int, args: TrainArgs, elapsed_s: float = 0.0) -> tuple[float, float]:
    """(learning rate, EMA momentum) at a step. Progress is the larger of the step fraction and
    the fraction of the time cap spent, so a run the cap stops early still ends annealed (low
    learning rate, EMA momentum 1) instead of being cut in the middle of its cosine."""
    warmup = max(1, int(0.05 * args.steps))
    progress = step / max(1, args.steps)
    if args.time_limit_s:
        progress = max(progress, elapsed_s / args.time_limit_s)
    decay = cosine_decay(progress)
    return args.lr * warmup_fraction(step, warmup) * decay, 1 - (1 - args.ema_start) * decay


def train_teacher(
    name: str,
    data_dir: str | Path,
    profile: str = "quick",
    out: str | Path | None = None,
    *,
    args: TrainArgs | None = None,
    device: str | None = None,
    threads: int | None = None,
    progress: bool = True,
) -> Path:
    """Trains mini teacher `name` on the dataset's frames; returns the directory holding
    model.safetensors and config.json (default `DIR/teachers/<name>/`). `device` is cpu
    (default), cuda or auto (`bench.core.devices.resolve_device`); the weights are saved from the
    CPU and the device is recorded in config.json's `training.device`."""
    if name not in OFFLINE_TEACHERS:
        raise UserError(
            f"unknown offline teacher {name!r}: expected one of {', '.join(OFFLINE_TEACHERS)}"
        )
    corpus = corpus_identity(name, data_dir)
    args = args or profile_args(name, profile)
    if threads:
        torch.set_num_threads(threads)
    out = Path(out) if out else mini_dir(data_dir, name)
    dev = torch.device(resolve_device(device))
    cfg = mini_config(name, args)
    load_start = time.perf_counter()
    depth_size = cfg.grid * cfg.depth_cells if cfg.objective == "geom" else None
    bank = load_bank(data_dir, cfg.image_size, depth_size, args.max_frames)
    load_s = time.perf_counter() - load_start

    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)
    objective = OBJECTIVES[cfg.objective](cfg).to(dev)
    trainable = [p for p in objective.parameters() if p.requires_grad]
    opt = torch.optim.AdamW(
        trainable, lr=args.lr, betas=(0.9, 0.95), weight_decay=args.weight_decay
    )
    state_path = out / "train_state.ckpt"
    resumed_from, step, elapsed, losses = _loop(
        objective, opt, bank, rng, args, cfg, dev, state_path, f"train {name}", progress
    )

    info = {
        "profile": profile,
        "args": asdict(args),
        "steps_done": step,
        "train_seconds": round(elapsed, 1),
        "load_seconds": round(load_s, 1),
        "first_loss": _mean(losses[:20]),
        "final_loss": _mean(losses[-20:]),
        "dataset_hash": dataset_hash(data_dir),
        "episodes": len(bank.keys),
        "frames": bank.num_frames,
        "stopped_by_time_limit": step < args.steps,
        "resumed_from_step": resumed_from,
        "device": device_label(str(dev)),
        "corpus": corpus,
    }
    save_mini(out, name, cfg, objective.served, info)
    state_path.unlink(missing_ok=True)
    if progress:
        print(
            f"{name}: {step} steps in {elapsed:.1f}s (+{load_s:.1f}s loading {bank.num_frames} "
            f"frames), loss {info['first_loss']:.4f} -> {info['final_loss']:.4f} -> {out}",
            file=sys.stderr,
        )
    return out


def corpus_identity(name: str, data_dir: str | Path) -> dict | None:
    """What a broad teacher is pretrained on (the corpus's content hash, recipe and sizes), from
    its meta.json; None for a mini teacher. A UserError when a broad teacher is pointed at
    anything but a finished corpus."""
    if name not in BROAD_TEACHERS:
        return None
    from bench.data.corpus import load_corpus

    try:
        meta = load_corpus(data_dir)
    except UserError as err:
        raise UserError(f"{name} is pretrained on a corpus, not on demonstrations: {err}") from None
    return {
        "corpus_hash": meta["dataset_hash"], "recipe_hash": meta["recipe_hash"],
        "recipe": meta["recipe"], "profile": meta["profile"],
        "excluded_suite_hash": meta["excluded_suite_hash"], "tasks": meta["tasks"],
        "episodes": len(meta["episodes"]), "frames": meta["frames"]["total"],
    }  # fmt: skip


def _loop(objective, opt, bank, rng, args, cfg, dev, state_path, label, progress):
    """Optimises until `args.steps` or the time cap, saving a training state every
    `args.checkpoint_every_s`; returns (step resumed from, steps done, seconds, losses)."""
    from tqdm import tqdm

    trainable = [p for p in objective.parameters() if p.requires_grad]
    step, elapsed, losses = _resume(state_path, objective, opt, rng, args, cfg)
    resumed_from = step
    bar = tqdm(total=args.steps, initial=step, desc=label, disable=not progress)
    tick = last_save = time.perf_counter()
    while step < args.steps and (args.time_limit_s is None or elapsed < args.time_limit_s):
        lr, momentum = _schedules(step, args, elapsed)
        for group in opt.param_groups:
            group["lr"] = lr
        loss = objective.loss(objective.sample(bank, rng, args.batch_size), dev)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(trainable, 1.0)
        opt.step()
        objective.after_step(momentum)
        losses.append(loss.item())
        step += 1
        now = time.perf_counter()
        elapsed, tick = elapsed + now - tick, now
        bar.update(1)
        bar.set_postfix(loss=f"{np.mean(losses[-20:]):.4f}")
        if now - last_save > args.checkpoint_every_s:
            _checkpoint(state_path, objective, opt, rng, args, cfg, step, elapsed, losses)
            last_save = now
    bar.close()
    return resumed_from, step, elapsed, losses


def save_mini(directory: Path, name: str, cfg: MiniConfig, encoder: MiniEncoder, info: dict):
    """Writes model.safetensors + config.json (what `models.teachers.mini.load_mini` reads), each
    to a temporary name and then renamed, with the mode the umask gives."""
    from safetensors.torch import save_file

    state = {k: v.detach().cpu().contiguous() for k, v in encoder.state_dict().items()}
    with atomic_path(directory / "model.safetensors") as tmp:
        save_file(state, str(tmp), metadata={"name": name})
    config = {"name": name, "config": asdict(cfg), "training": info}
    atomic_write_json(directory / "config.json", config, indent=2)


def _mean(values: list[float]) -> float:
    return float(np.mean(values)) if values else float("nan")


def _checkpoint(path, objective, opt, rng, args, cfg, step, elapsed, losses) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    torch.save(
        {
            "args": asdict(args),
            "config": asdict(cfg),
            "step": step,
            "elapsed": elapsed,
            "losses": losses,
            "model": objective.state_dict(),
            "opt": opt.state_dict(),
            "numpy_rng": rng.bit_generator.state,
            "torch_rng": torch.get_rng_state(),
        },
        tmp,
    )
    tmp.replace(path)


def _resume(path, objective, opt, rng, args, cfg) -> tuple[int, float, list[float]]:
    """Restores a training state written with the same arguments; else starts at step 0."""
    if not path.is_file():
        return 0, 0.0, []
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception:  # a state torn by a crash is not worth more than a fresh start
        return 0, 0.0, []
    if state.get("args") != asdict(args) or state.get("config") != asdict(cfg):
        return 0, 0.0, []
    objective.load_state_dict(state["model"])
    opt.load_state_dict(state["opt"])
    rng.bit_generator.state = state["numpy_rng"]
    torch.set_rng_state(state["torch_rng"])
    return int(state["step"]), float(state["elapsed"]), list(state["losses"])


def with_overrides(profile: str, **changes) -> TrainArgs:
    """The profile's arguments with some fields replaced (for tests and experiments)."""
    return replace(PROFILES[profile], **changes)
