"""Serves a trained LeRobot policy (ACT, Diffusion Policy, any `lerobot-train` checkpoint) to
`perturbation-suite eval SUITE --policy ws://HOST:PORT`. Runs in LeRobot's own environment
(`make lerobot-env`), from the repository root:

    PYTHONPATH=. .venv-lerobot/bin/python -m bench.lerobot.serve \\
        outputs/act/checkpoints/last/pretrained_model --suite suites/quick_push.yaml --port 8000

The LeRobot policy is wrapped as one of our policies (`LeRobotPolicy`, the Policy protocol of
bench/policies/protocol.py) and served by our own server (bench/policies/server.py, which
imports only numpy, msgpack, websockets and yaml): the wire, the metadata the client checks
(camera sizes, control mode, the policy's identity with its weights hash), episode resets and
errors are the same as `serve-policy`'s. What the observation and the actions become on
LeRobot's side is bench/lerobot/features.py's alone.

Two ways to answer a query (`--mode`):
- `step` (default): as `lerobot-eval` runs a policy, `select_action` on every observation, one
  action per reply, so the harness asks at every step. The policy's own queues hold its
  observation history (Diffusion Policy's `n_obs_steps`) and its action chunk (`n_action_steps`).
- `chunk`: `predict_action_chunk`, its first `--horizon` actions (default the policy's
  `n_action_steps`) per reply, and the harness executes `eval --replan` of them; fewer
  renders, only for policies that see one observation (`n_obs_steps` 1, as ACT).
"""

from __future__ import annotations

import argparse
import hashlib
import threading
from pathlib import Path
from typing import Any

import numpy as np

from bench.lerobot import features as F
from bench.policies.protocol import Observation

Sizes = dict[str, tuple[int, int]]
MODES = ("step", "chunk")
_SAMPLING = threading.Lock()  # one policy at a time holds torch's global generator


class LeRobotPolicy:
    """A LeRobot checkpoint (`.../pretrained_model`: config.json, model.safetensors and the
    processors) as a policy of this harness."""

    needs_images = True
    needs_privileged = False

    def __init__(
        self,
        path: str | Path,
        image_sizes: Sizes,
        mode: str = "step",
        horizon: int | None = None,
        device: str = "cpu",
    ) -> None:
        import torch
        from lerobot.configs.policies import PreTrainedConfig
        from lerobot.policies.factory import get_policy_class, make_pre_post_processors

        self.path = Path(path)
        weights = self.path / "model.safetensors"
        if not weights.is_file():
            raise FileNotFoundError(
                f"{weights} is missing: give a lerobot-train checkpoint's "
                "pretrained_model directory"
            )
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        config = PreTrainedConfig.from_pretrained(self.path)
        config.device = device
        self.policy = get_policy_class(config.type).from_pretrained(self.path, config=config)
        overrides = {"device_processor": {"device": device}}
        self.preprocess, self.postprocess = make_pre_post_processors(
            config, pretrained_path=str(self.path), preprocessor_overrides=overrides
        )
        self.config, self.mode, self.device, self.torch = config, mode, device, torch
        self.cameras = _cameras(config, image_sizes)
        if mode == "chunk" and getattr(config, "n_obs_steps", 1) != 1:
            raise ValueError(
                f"--mode chunk needs a policy that sees one observation; this "
                f"{config.type} sees n_obs_steps={config.n_obs_steps}: use --mode step"
            )
        self.horizon = horizon or int(getattr(config, "n_action_steps", 1))
        self.name = f"lerobot-{config.type}"
        self._weights_hash = hashlib.sha256(weights.read_bytes()).hexdigest()[:16]
        self._rng_state = torch.get_rng_state()

    def weights_hash(self) -> str:
        return self._weights_hash

    def reset(self, task: str, instruction: str, seed: int) -> None:
        """A new episode: LeRobot's queues emptied, the sampling noise seeded by the episode."""
        self.policy.reset()
        self._rng_state = self.torch.Generator().manual_seed(int(seed)).get_state()

    def act(self, obs: Observation) -> np.ndarray:
        torch = self.torch
        batch: dict[str, Any] = {}
        for key, value in F.lerobot_observation(
            obs.images, obs.proprio, obs.instruction, self.cameras
        ).items():
            batch[key] = value if key == F.TASK else torch.from_numpy(value)
        batch = self.preprocess(batch)
        # Diffusion Policy samples from torch's global generator (its prior and every DDPM
        # step): each policy keeps its own generator state, seeded by the episode, and runs
        # with it under a lock, so concurrent connections neither share nor reorder draws.
        with _SAMPLING, torch.random.fork_rng(devices=[]), torch.inference_mode():
            torch.set_rng_state(self._rng_state)
            if self.mode == "step":
                actions = self.policy.select_action(batch)
            else:
                actions = self.policy.predict_action_chunk(batch)
            self._rng_state = torch.get_rng_state()
        actions = self.postprocess(actions)
        horizon = 1 if self.mode == "step" else self.horizon
        return F.action_chunk(actions.detach().cpu().float().numpy(), horizon)


def _cameras(config: Any, image_sizes: Sizes) -> tuple[str, ...]:
    """Our cameras the policy reads, each checked against the suite's size."""
    cameras = []
    for key, feature in config.image_features.items():
        camera = F.camera_of(key)
        if camera not in image_sizes:
            raise ValueError(
                f"the policy reads {key}, which is none of our cameras "
                f"{[F.image_key(c) for c in image_sizes]}"
            )
        trained = tuple(feature.shape[1:])
        if trained != tuple(image_sizes[camera]):
            raise ValueError(
                f"the policy was trained on {key} of {trained[0]}x{trained[1]}, the "
                f"suite renders {camera} at {image_sizes[camera][0]}x"
                f"{image_sizes[camera][1]}"
            )
        cameras.append(camera)
    return tuple(cameras)


def make_policy(
    image_sizes: Sizes,
    control_mode: str,
    path: str,
    mode: str = "step",
    horizon: str = "",
    device: str = "cpu",
) -> LeRobotPolicy:
    """The factory `PolicyServer` builds every connection's policy with (an import spec)."""
    if control_mode != F.CONTROL_MODE:
        raise ValueError(
            f"LeRobot policies trained on our export act in {F.CONTROL_MODE}, the "
            f"suite uses {control_mode}"
        )
    return LeRobotPolicy(path, image_sizes, mode, int(horizon) if horizon else None, device)


def policy_spec(path: str | Path, mode: str, horizon: int | None, device: str) -> str:
    """The import spec of a checkpoint, which names the served policy in the results store."""
    from urllib.parse import urlencode

    options = {"path": str(Path(path).resolve()), "mode": mode, "device": device}
    if horizon:
        options["horizon"] = str(horizon)
    return f"bench.lerobot.serve:make_policy?{urlencode(options)}"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "path", help="a lerobot-train checkpoint: .../checkpoints/<step>/pretrained_model"
    )
    parser.add_argument("--suite", required=True, help="the suite YAML the client evaluates")
    parser.add_argument("--port", type=int, default=8000, help="port (0 picks a free one)")
    parser.add_argument("--host", default="127.0.0.1", help="address to listen on")
    parser.add_argument(
        "--mode",
        choices=MODES,
        default="step",
        help="one action per query "
        "(select_action, as lerobot-eval) or a chunk (predict_action_chunk)",
    )
    parser.add_argument(
        "--horizon",
        type=int,
        help="actions per reply in --mode chunk (default: the policy's n_action_steps)",
    )
    parser.add_argument("--device", default="cpu", help="torch device (default cpu)")
    args = parser.parse_args(argv)
    import sys

    from bench.commands.serve import cmd_serve
    from bench.core.errors import UserError

    spec = policy_spec(args.path, args.mode, args.horizon, args.device)
    serve = argparse.Namespace(policy=spec, port=args.port, host=args.host, suite=args.suite)
    try:
        return cmd_serve(serve)
    except UserError as err:  # a bad checkpoint, suite or port: one line, as the CLI says it
        print(f"error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
