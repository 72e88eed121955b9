"""Scale profiles (`suites/profiles/<name>.yaml`): the model sizes and training budget of `quick`,
`mini` and `paper`. A profile has a `model` section (fields of `models.config.PolicyConfig`) and
a `train` section (fields of `bench.training.trainer.TrainConfig`)."""

from __future__ import annotations

from dataclasses import fields
from pathlib import Path
from typing import Any

from bench.core.errors import ConfigError, UserError
from bench.core.paths import PROFILE_DIR
from bench.core.schema import Checker, read_yaml
from models.config import PolicyConfig

TRAIN_FIELDS = (
    "steps",
    "batch_size",
    "lr",
    "warmup_frac",
    "weight_decay",
    "grad_clip",
    "augment_shift",
    "augment_color",
    "ema",
    "ema_power",
    "precision",
    "seed",
    "threads",
    "ckpt_every",
    "log_every",
    "snapshot_every",
)


def profile_path(name_or_path: str | Path) -> Path:
    """`quick` -> suites/profiles/quick.yaml; a YAML path or an existing file is taken as is (a
    folder named `mini` in the working directory does not hide the profile)."""
    path = Path(name_or_path)
    if path.suffix in (".yaml", ".yml") or path.is_file():
        if not path.is_file():
            raise UserError(f"{path}: no such profile file")
        return path
    candidate = PROFILE_DIR / f"{name_or_path}.yaml"
    if not candidate.is_file():
        known = sorted(p.stem for p in PROFILE_DIR.glob("*.yaml"))
        raise UserError(f"profile {name_or_path!r}: not found (known profiles: {', '.join(known)})")
    return candidate


def load_profile(name_or_path: str | Path) -> dict[str, Any]:
    """Reads and checks a profile: {"name", "path", "description", "model": {...}, "train": {...}}.

    Raises ConfigError naming the file and the field on an unknown key or a non-mapping section.
    """
    path = profile_path(name_or_path)
    check = Checker(path)
    top = check.mapping(read_yaml(path), "", optional=("description", "model", "train"))
    model_fields = tuple(f.name for f in fields(PolicyConfig))
    model = dict(check.mapping(top.get("model", {}), "model", optional=model_fields))
    train = dict(check.mapping(top.get("train", {}), "train", optional=TRAIN_FIELDS))
    for key, value in {**model, **train}.items():
        if isinstance(value, dict | list):
            section = "model" if key in model else "train"
            raise ConfigError(str(path), f"{section}.{key}", f"expected a scalar, got {value!r}")
    return {
        "name": path.stem,
        "path": str(path),
        "description": str(top.get("description", "")),
        "model": model,
        "train": train,
    }
