"""Serves a randomly initialised LeRobot ACT policy in openpi's websocket protocol, for
`perturbation-suite eval SUITE --policy ws://127.0.0.1:8000` (docs/policies.md, Remote policies).

It runs in LeRobot's own virtual environment (LeRobot 0.4.4 pins torch < 2.11), which needs only
lerobot, msgpack and websockets:

    python3.11 -m venv lerobot-venv
    lerobot-venv/bin/pip install lerobot==0.4.4 msgpack websockets
    lerobot-venv/bin/python lerobot_act_server.py --port 8000 --size 64

For a trained policy, build it with `ACTPolicy.from_pretrained(path)` and the processors with
`make_pre_post_processors(policy.config, pretrained_path=path)` instead of `build`.
"""

from __future__ import annotations

import argparse
import hashlib
import traceback
from typing import Any

import msgpack
import numpy as np
import torch
from lerobot.configs.types import FeatureType, PolicyFeature
from lerobot.policies.act.configuration_act import ACTConfig
from lerobot.policies.act.modeling_act import ACTPolicy
from lerobot.policies.factory import make_pre_post_processors
from websockets.exceptions import ConnectionClosed
from websockets.sync.server import ServerConnection, serve

CAMERAS = {"third_person": "observation/image", "wrist": "observation/wrist_image"}


def encode(obj: Any) -> Any:  # numpy arrays as openpi-client's msgpack_numpy writes them
    if isinstance(obj, np.ndarray):
        return {b"__ndarray__": True, b"data": obj.tobytes(), b"dtype": obj.dtype.str,
                b"shape": obj.shape}  # fmt: skip
    raise TypeError(f"cannot send {type(obj).__name__}")


def decode(obj: dict) -> Any:
    if b"__ndarray__" in obj:
        return np.ndarray(buffer=obj[b"data"], dtype=np.dtype(obj[b"dtype"]), shape=obj[b"shape"])
    if b"__npgeneric__" in obj:
        return np.dtype(obj[b"dtype"]).type(obj[b"data"])
    return obj


def build(size: int, chunk: int, seed: int) -> tuple[ACTPolicy, Any, Any]:
    """ACT for two size x size cameras and 18 proprio values, 4 actions (pd_ee_delta_pos)."""
    torch.manual_seed(seed)
    features = {f"observation.images.{c}": PolicyFeature(FeatureType.VISUAL, (3, size, size))
                for c in CAMERAS}  # fmt: skip
    features["observation.state"] = PolicyFeature(FeatureType.STATE, (18,))
    config = ACTConfig(
        input_features=features,
        output_features={"action": PolicyFeature(FeatureType.ACTION, (4,))},
        chunk_size=chunk,
        n_action_steps=chunk,
        pretrained_backbone_weights=None,  # random weights: nothing is downloaded
        device="cpu",
    )
    policy = ACTPolicy(config).eval()
    preprocess, postprocess = make_pre_post_processors(config)  # no dataset stats: identity
    return policy, preprocess, postprocess


def infer(policy: ACTPolicy, preprocess: Any, postprocess: Any, obs: dict) -> np.ndarray:
    """One observation map (uint8 HWC images, float32 state, prompt) -> float32 [chunk, 4]."""
    batch = {
        f"observation.images.{c}": torch.from_numpy(np.array(obs[key])).permute(2, 0, 1) / 255.0
        for c, key in CAMERAS.items()
    }
    batch["observation.state"] = torch.from_numpy(np.array(obs["observation/state"]))
    with torch.no_grad():
        chunk = postprocess(policy.predict_action_chunk(preprocess(batch)))  # [1, chunk, 4]
    return chunk[0].clamp(-1, 1).numpy().astype(np.float32)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--host", default="127.0.0.1")
    parser.add_argument("--port", type=int, default=8000)
    parser.add_argument("--size", type=int, default=64, help="the suite's camera size")
    parser.add_argument("--chunk", type=int, default=8)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    policy, preprocess, postprocess = build(args.size, args.chunk, args.seed)
    weights = b"".join(p.detach().numpy().tobytes() for p in policy.parameters())
    metadata = {"name": "lerobot-act", "weights_hash": hashlib.sha256(weights).hexdigest()[:16]}

    def handle(ws: ServerConnection) -> None:
        ws.send(msgpack.packb(metadata, default=encode))  # metadata first, as openpi's server
        try:
            for message in ws:
                obs = msgpack.unpackb(message, object_hook=decode)
                actions = infer(policy, preprocess, postprocess, obs)
                ws.send(msgpack.packb({"actions": actions}, default=encode))
        except ConnectionClosed:
            pass
        except Exception:  # the traceback as text, then close: the client ends the episode
            ws.send(traceback.format_exc())
            ws.close(1011, "Internal server error")

    with serve(handle, args.host, args.port, compression=None, max_size=None) as server:
        print(f"serving lerobot-act {metadata['weights_hash']} on ws://{args.host}:{args.port}")
        server.serve_forever()


if __name__ == "__main__":
    main()
