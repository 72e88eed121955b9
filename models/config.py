"""One dataclass holds every architectural switch of the ARPS family; `validate()` refuses
combinations that have no meaning, naming the field at fault."""

from __future__ import annotations

import re
from dataclasses import asdict, dataclass, fields
from typing import Any

from bench.core.vocabulary import (
    ACTION_CONDITIONINGS,
    ACTION_OUT_INITS,
    ARCHITECTURES,
    CHUNK,
    FUTURE_TARGETS,
    INTERFACES,
    PROPRIO_DIM,
    STATE_LOSSES,
    STEMS,
    VIEWS,
)

GRID_ROWS = 8  # latent token rows per view (the report's 8 x 16 layout for two views)
GRID_COLS_PER_VIEW = 8
NUM_VIEWS = len(VIEWS)  # (third_person, wrist), side by side
TOKENS_PER_TIME = GRID_ROWS * GRID_COLS_PER_VIEW * NUM_VIEWS  # 128 = teacher positions P
NUM_LATENT_TIMES = 3  # current (s0), h=1 (s1..s4), h=2 (s5..s8)

POSITIVE_INT_FIELDS = (
    "width", "head_dim", "video_layers", "latent_dim", "dct_keep", "num_state_tokens",
    "state_width", "predictor_blocks", "head_width", "action_width", "action_layers", "chunk",
    "action_dim", "proprio_dim", "flow_steps", "text_dim", "stem_channels", "image_size",
    "bc_keypoints", "bc_hidden",
)  # fmt: skip


class ModelConfigError(ValueError):
    """An invalid model configuration; `field` names the offending field."""

    def __init__(self, field: str, message: str) -> None:
        self.field = field
        super().__init__(f"{field}: {message}")


@dataclass
class PolicyConfig:
    """Architecture and loss switches of an ARPS-family policy (one switch per ablation axis)."""

    architecture: str = "arps"
    """Policy family by registry name (`models.registry.POLICIES`): `arps` (the world-action
    model: video expert, interface, flow-matching action expert) or `conv_bc` (the plain
    convolutional behaviour-cloning baseline; see `models.conv_bc`)."""
    blind: bool = False
    """`conv_bc` only: build no image encoder, so the policy sees proprio and the instruction
    only (the blind control)."""
    bc_keypoints: int = 32
    """`conv_bc` only: spatial-softmax keypoints per view."""
    bc_hidden: int = 256
    """`conv_bc` only: width of the MLP that maps features to the action chunk."""
    interface: str = "arps"
    """How the action expert reads the video expert: `arps` (predictive state Z_t), `jepa_dense`
    (dense H_t^l as action context and as the heads' input) or `fast_wam` (dense first-frame
    features of the full-depth video expert, no predictor, no heads)."""
    width: int = 64
    """Hidden width of the video expert."""
    head_dim: int = 16
    """Channels per attention head in every block; each width must divide by it."""
    mlp_ratio: float = 4.0
    """MLP hidden width as a multiple of the block width."""
    video_layers: int = 4
    """Depth L of the video expert."""
    extract_layer: int = 2
    """Layer l (1-based) whose first-frame hidden tokens H_t^l feed the predictor; the video
    expert stops there at inference. The report's default is half depth (15 of 30). The
    Fast-WAM-style interface reads layer L whatever this is."""
    stem: str = "conv"
    """How the video expert embeds the current frame: `conv` (a learned convolutional stem per
    view on the pixels, added to the linear embedding of the frame's latent tokens) or `dct`
    (the linear embedding of the fixed DCT latent tokens only)."""
    stem_channels: int = 16
    """Channels of the convolutional stem's first layer (doubling per stride-2 layer, capped at
    the width)."""
    image_size: int = 64
    """Side of the square camera images; read from the dataset at training time."""
    latent_dim: int = 48
    """Channels of a latent token: 3 colour channels x dct_keep^2 low-frequency DCT coefficients."""
    dct_keep: int = 4
    """Low-frequency DCT coefficients kept per patch side and colour channel by the tokenizer."""
    num_state_tokens: int = 32
    """M, the number of predictive-state tokens, split evenly over the supervised horizons."""
    state_width: int = 64
    """Width of the predictor's tokens Z_t (the report sets it to the teacher width)."""
    predictor_blocks: int = 3
    """Blocks of (self-attention over M, cross-attention to H_t^l, MLP) in the state predictor."""
    future_target: str = "both"
    """Horizons the state is defined for: `both` (h=1 and h=2, M/2 each), `near` (all M on h=1)
    or `present` (all M on h=0, heads aligned to T_t)."""
    teacher: str = "none"
    """Teacher field supervising the decoding heads, or `none` (no heads, no state loss)."""
    teacher_dim: int = 0
    """Teacher width D; 0 until it is read from the teacher cache at training time."""
    head_width: int = 64
    """Width of the decoding heads' position queries before projection to the teacher width."""
    state_loss: str = "both"
    """Terms of L_state: `both` (absolute and temporal difference), `abs`, `delta`, or `none`.
    With `future_target=present` the difference target is identically zero, so `both` keeps the
    absolute term only. Ignored when teacher is none."""
    lambda_act: float = 1.0
    """Weight of the action flow-matching loss."""
    lambda_state: float = 1.0
    """Weight of the absolute-state representation loss."""
    lambda_delta: float = 1.0
    """Weight of the temporal-difference representation loss."""
    video_loss_weight: float = 1.0
    """Weight of the video flow-matching loss; 0 drops the future latents entirely."""
    detach_predictor_input: bool = False
    """Stop gradients from the predictor (and so from the action and state losses) into the video
    expert: H_t^l is detached before the predictor reads it."""
    action_conditioning: str = "global"
    """How instruction and proprio reach the action expert: `global` (fused into every action
    token with the flow time; the cross-attention reads the visual features only) or `tokens`
    (two context tokens beside the features)."""
    action_out_init: str = "default"
    """The action expert's output layer at initialisation: `default` (PyTorch's uniform init) or
    `zero` (weights and bias zero, as diffusion transformers start their last layer: the
    predicted chunk starts at the normalised mean and the blocks below get no gradient until the
    layer has grown, so early updates do not follow a random readout). The ARPS family only:
    conv BC has no action expert."""
    action_width: int = 64
    """Hidden width of the action expert."""
    action_layers: int = 4
    """Blocks of the action expert."""
    chunk: int = CHUNK
    """Actions per predicted chunk."""
    action_dim: int = 4
    """A, the action width (pd_ee_delta_pos: dx, dy, dz, gripper)."""
    proprio_dim: int = PROPRIO_DIM
    """P, the proprio width: robot state (15) and the task's observed goal position (3)."""
    flow_prediction: str = "x0"
    """What both flow-matching networks output: `x0` (the clean action chunk / future latents,
    turned into a velocity by the sampler) or `velocity` (noise - x0, as in pi0 and Wan); see
    `models.flow`."""
    flow_steps: int = 10
    """Euler steps of the action denoiser at inference."""
    time_shift: float = 5.0
    """Flow-matching time shift s: t' = s t / (1 + (s - 1) t), for training times and the
    inference schedule."""
    text_encoder: str = "hashed"
    """Instruction encoder by registry name (see `models.text.TEXT_ENCODERS`)."""
    text_dim: int = 256
    """Width of the instruction embedding produced by the text encoder."""

    @property
    def horizons(self) -> tuple[int, ...]:
        """The supervised horizons, from `future_target`."""
        return FUTURE_TARGETS[self.future_target]

    @property
    def uses_teacher(self) -> bool:
        return self.teacher != "none"

    @property
    def state_terms(self) -> tuple[str, ...]:
        """Which L_state terms are computed: a subset of ("abs", "delta")."""
        if not self.uses_teacher or self.state_loss == "none":
            return ()
        terms = {"both": ("abs", "delta"), "abs": ("abs",), "delta": ("delta",)}[self.state_loss]
        if self.future_target == "present":
            terms = tuple(t for t in terms if t != "delta")
        return terms

    @property
    def feature_layer(self) -> int:
        """How many video layers the inference path runs (l, or L for Fast-WAM-style)."""
        return self.video_layers if self.interface == "fast_wam" else self.extract_layer

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> PolicyConfig:
        """Builds a config from a dict, refusing unknown keys."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ModelConfigError(unknown[0], f"unknown model field; known: {sorted(known)}")
        return cls(**data)

    def validate(self) -> PolicyConfig:
        """Raises ModelConfigError naming the first invalid field; returns self."""
        _check(self.interface in INTERFACES, "interface", f"expected one of {INTERFACES}")
        _check(
            self.architecture in ARCHITECTURES,
            "architecture",
            f"expected one of {ARCHITECTURES}, got {self.architecture!r}",
        )
        _check(
            self.action_conditioning in ACTION_CONDITIONINGS,
            "action_conditioning",
            f"expected one of {ACTION_CONDITIONINGS}, got {self.action_conditioning!r}",
        )
        _check(
            self.action_out_init in ACTION_OUT_INITS,
            "action_out_init",
            f"expected one of {ACTION_OUT_INITS}, got {self.action_out_init!r}",
        )
        _check(
            self.architecture == "arps" or self.action_out_init == "default",
            "action_out_init",
            "`default` for conv_bc, which has no action expert",
        )
        _check(
            self.flow_prediction in ("x0", "velocity"),
            "flow_prediction",
            f"expected x0 or velocity, got {self.flow_prediction!r}",
        )
        _check(self.stem in STEMS, "stem", f"expected one of {STEMS}, got {self.stem!r}")
        side = self.image_size // GRID_ROWS
        _check(
            self.stem != "conv" or (self.image_size % GRID_ROWS == 0 and side & (side - 1) == 0),
            "image_size",
            f"the conv stem needs 8 x a power of two (64, 128, ...), got {self.image_size}",
        )
        for name in POSITIVE_INT_FIELDS:
            value = getattr(self, name)
            _check(
                isinstance(value, int) and value > 0,
                name,
                f"expected a positive int, got {value!r}",
            )
        for name in ("width", "state_width", "head_width", "action_width"):
            _check(
                getattr(self, name) % self.head_dim == 0,
                name,
                f"{getattr(self, name)} is not divisible by head_dim={self.head_dim}",
            )
        _check(self.mlp_ratio > 0, "mlp_ratio", f"expected > 0, got {self.mlp_ratio}")
        _check(
            1 <= self.extract_layer <= self.video_layers,
            "extract_layer",
            f"layer {self.extract_layer} is beyond the video expert's depth "
            f"(1..{self.video_layers})",
        )
        _check(
            self.latent_dim == 3 * self.dct_keep**2,
            "latent_dim",
            f"expected 3 * dct_keep^2 = {3 * self.dct_keep**2}, got {self.latent_dim}",
        )
        _check(
            self.future_target in FUTURE_TARGETS,
            "future_target",
            f"expected one of {tuple(FUTURE_TARGETS)}, got {self.future_target!r}",
        )
        _check(
            self.num_state_tokens % len(self.horizons) == 0,
            "num_state_tokens",
            f"M={self.num_state_tokens} is not divisible by the {len(self.horizons)} horizons of "
            f"future_target={self.future_target}",
        )
        _check(
            self.state_loss in STATE_LOSSES,
            "state_loss",
            f"expected one of {STATE_LOSSES}, got {self.state_loss!r}",
        )
        _check(
            bool(re.fullmatch(r"[a-z0-9_-]+", self.teacher)),
            "teacher",
            f"expected `none` or a teacher name of [a-z0-9_-], got {self.teacher!r}",
        )
        _check(self.teacher_dim >= 0, "teacher_dim", "expected >= 0 (0: read from the cache)")
        self._validate_combinations()
        from models.text import TEXT_ENCODERS  # late: text imports nothing from here at import

        _check(
            self.text_encoder in TEXT_ENCODERS,
            "text_encoder",
            f"expected one of {sorted(TEXT_ENCODERS)}, got {self.text_encoder!r}",
        )
        return self

    def _validate_combinations(self) -> None:
        if self.blind and self.architecture != "conv_bc":
            raise ModelConfigError(
                "blind",
                f"the blind control is a conv_bc switch (architecture is {self.architecture})",
            )
        if self.architecture == "conv_bc" and self.uses_teacher:
            raise ModelConfigError(
                "teacher", f"conv_bc has no decoding heads; teacher={self.teacher} needs arps"
            )
        if not self.uses_teacher and self.state_loss not in ("both", "none"):
            raise ModelConfigError(
                "state_loss",
                f"state_loss={self.state_loss} needs a teacher, but teacher is none",
            )
        if self.interface == "fast_wam" and self.uses_teacher:
            raise ModelConfigError(
                "teacher",
                f"interface fast_wam has no decoding heads; teacher={self.teacher} "
                "needs interface arps or jepa_dense",
            )
        if self.detach_predictor_input and self.interface != "arps":
            raise ModelConfigError(
                "detach_predictor_input",
                f"only interface arps has a state predictor (interface is {self.interface})",
            )
        if self.uses_teacher and self.state_loss == "none":
            raise ModelConfigError(
                "state_loss",
                f"teacher={self.teacher} supervises nothing with state_loss none; "
                "set teacher none instead",
            )
        if self.future_target == "present" and self.state_loss == "delta" and self.uses_teacher:
            raise ModelConfigError(
                "state_loss",
                "the temporal difference at h=0 is identically zero; "
                "future_target=present needs state_loss abs or both",
            )
        if self.video_loss_weight < 0:
            raise ModelConfigError("video_loss_weight", "expected >= 0")
        if self.time_shift <= 0:
            raise ModelConfigError("time_shift", "expected > 0")


def _check(ok: bool, field: str, message: str) -> None:
    if not ok:
        raise ModelConfigError(field, message)
