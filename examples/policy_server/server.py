"""A policy server in openpi's websocket protocol that needs only numpy, msgpack and websockets,
for `perturbation-suite eval SUITE --policy ws://HOST:PORT` (examples/policy_server/README.md).

It imports nothing from arps-bench, so it runs in any environment with those three packages:

    python3 -m venv server-venv && server-venv/bin/pip install -r requirements.txt
    server-venv/bin/python server.py --port 8000

The policy is a toy (the hand moves towards the observed goal, the gripper stays open); replace
`ReachGoal.act` with a model of your own. The wire format is docs/policies.md's "Wire format".
"""

from __future__ import annotations

import argparse
import hashlib
import traceback
from typing import Any

import msgpack
import numpy as np
from websockets.exceptions import ConnectionClosed
from websockets.sync.server import ServerConnection, serve

TCP = slice(7, 10)  # observation/state: 7 arm joints, TCP position (3), quaternion (4),
GOAL = slice(15, 18)  # gripper opening (1), the observed goal position or zeros (3)
UNIT_M = 0.1  # pd_ee_delta_pos: an action of 1 moves the hand 0.1 m


def encode(obj: Any) -> Any:
    """numpy arrays as openpi-client's msgpack_numpy writes them."""
    if isinstance(obj, np.ndarray):
        return {b"__ndarray__": True, b"data": obj.tobytes(), b"dtype": obj.dtype.str,
                b"shape": obj.shape}  # fmt: skip
    if isinstance(obj, np.generic):
        return {b"__npgeneric__": True, b"data": obj.item(), b"dtype": obj.dtype.str}
    raise TypeError(f"cannot send {type(obj).__name__}")


def decode(obj: dict) -> Any:
    """The inverse of `encode` (msgpack's object_hook)."""
    if b"__ndarray__" in obj:
        return np.ndarray(buffer=obj[b"data"], dtype=np.dtype(obj[b"dtype"]), shape=obj[b"shape"])
    if b"__npgeneric__" in obj:
        return np.dtype(obj[b"dtype"]).type(obj[b"data"])
    return obj


class ReachGoal:
    """Actions = gain * (goal - hand) in the controller's units, clipped to [-1, 1]."""

    def __init__(self, gain: float, chunk: int) -> None:
        self.gain, self.chunk, self.episodes = gain, chunk, 0

    def reset(self, task: str, prompt: str, seed: int) -> None:
        """A new episode (the client's `reset`): a model would clear its history here."""
        self.episodes += 1

    def act(self, obs: dict) -> np.ndarray:
        """One observation map -> float32 [chunk, 4] (dx, dy, dz, gripper)."""
        state = np.asarray(obs["observation/state"], dtype=np.float32)
        goal = state[GOAL]
        step = np.zeros(3, np.float32) if not goal.any() else (goal - state[TCP]) / UNIT_M
        action = np.append(np.clip(self.gain * step, -1.0, 1.0), 1.0)
        return np.repeat(action[None], self.chunk, axis=0).astype(np.float32)


def handler(args: argparse.Namespace, metadata: dict) -> Any:
    """The connection handler: metadata first, then one reply per observation; on an error the
    traceback as a text frame, then close (the client ends that episode as a policy error)."""

    def handle(ws: ServerConnection) -> None:
        policy = ReachGoal(args.gain, args.chunk)  # one per connection: no shared episode state
        ws.send(msgpack.packb(metadata, default=encode))
        try:
            for message in ws:
                obs = msgpack.unpackb(message, object_hook=decode)
                if obs.get("reset", policy.episodes == 0):
                    policy.reset(obs.get("task", ""), obs.get("prompt", ""), obs.get("seed", 0))
                ws.send(msgpack.packb({"actions": policy.act(obs)}, default=encode))
        except ConnectionClosed:
            pass
        except Exception:  # noqa: BLE001 - every failure goes back to the client
            ws.send(traceback.format_exc())
            ws.close(1011, "Internal server error")

    return handle


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--host", default="127.0.0.1", help="address (0.0.0.0: every interface)")
    parser.add_argument("--port", type=int, default=8000, help="port (0 picks a free one)")
    parser.add_argument("--gain", type=float, default=0.5, help="the toy policy's gain")
    parser.add_argument("--chunk", type=int, default=8, help="actions per reply")
    args = parser.parse_args()
    weights = np.array([args.gain, args.chunk], np.float64).tobytes()
    metadata = {
        "name": "reach-goal-server",
        "weights_hash": hashlib.sha256(weights).hexdigest()[:16],  # part of the run's identity
        "needs_images": False,  # the harness then renders no camera; omit it if you read images
    }
    with serve(handler(args, metadata), args.host, args.port, compression=None,
               max_size=None) as server:  # fmt: skip
        port = server.socket.getsockname()[1]
        print(f"serving reach-goal-server on ws://{args.host}:{port}", flush=True)
        server.serve_forever()


if __name__ == "__main__":
    main()
