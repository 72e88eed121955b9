"""Serves a policy spec over a websocket in openpi's wire format (bench/policies/remote.py), for
`perturbation-suite serve-policy`: our `ws://` policies and openpi's `WebsocketClientPolicy` both
evaluate it.

Each connection is served in its own thread by its own policy object (built from the spec when
more connections are open at once than objects exist, kept for later connections), so that the
episodes of parallel evaluation workers never share a policy's state. A connection's first
observation, and any carrying `reset`, start an episode: `policy.reset(task, prompt, seed)`. An
exception is sent to the client as text (its traceback) and closes the connection, as openpi's
server does. `GET /healthz` answers 200.
"""

from __future__ import annotations

import http
import logging
import threading
import traceback
from typing import TYPE_CHECKING, Any

import numpy as np

from bench.core.errors import UserError
from bench.policies.protocol import Observation, Policy, factory_arguments
from bench.policies.remote import (
    IMAGE_KEYS,
    PROMPT_KEY,
    RESET_KEY,
    SEED_KEY,
    STATE_KEY,
    TASK_KEY,
    image_key,
    pack,
    unpack,
)
from bench.policies.specs import load_policy, parse_import_spec, policy_identity, prepare_policy
from bench.suite import Suite

if TYPE_CHECKING:
    from websockets.sync.server import Request, Response, ServerConnection


log = logging.getLogger(__name__)
_CAMERAS = {key: camera for camera, key in IMAGE_KEYS.items()}


def build_served(spec: str, suite: Suite | None) -> Policy:
    """The policy of `spec`, refused where it cannot be served: the scripted expert (and any
    policy that says it needs the simulator's state, which no observation carries), and an
    import spec without the suite its factory is built for."""

    if spec == "expert":
        raise UserError(
            "policy 'expert' reads the simulator's privileged state, which a remote observation "
            "does not carry; serve random, a checkpoint directory or module.path:factory"
        )
    if suite is None and parse_import_spec(spec) is not None:
        raise UserError(f"policy {spec!r}: an import spec is built for a suite: give --suite")
    policy = (prepare_policy(spec, suite) if suite is not None else None) or load_policy(spec)
    if getattr(policy, "needs_privileged", False) is True:
        raise UserError(
            f"policy {spec!r}: it needs the simulator's privileged state, which a remote "
            "observation does not carry"
        )
    return policy


def server_metadata(spec: str, policy: Policy, suite: Suite | None) -> dict[str, Any]:
    """What a client receives on connecting: the served policy's identity (which enters the
    client's run identity), name and whether it needs images; with a suite, the camera sizes
    and control mode it was built for (a client evaluating another suite refuses it)."""

    metadata: dict[str, Any] = {
        "server": "arps-bench",
        "policy": policy_identity(spec, policy),
        "name": str(policy.name),
        "needs_images": bool(policy.needs_images),
    }
    if suite is not None:
        arguments = factory_arguments(suite)
        metadata["image_sizes"] = {k: list(v) for k, v in arguments["image_sizes"].items()}
        metadata["control_mode"] = arguments["control_mode"]
    return metadata


def observation_from_message(message: Any, cameras: tuple[str, ...] = ()) -> Observation:
    """The Observation of one received map: every `observation/..image` key is a camera
    (copied, writable), `observation/state` the proprio, `prompt` the instruction. `cameras`
    are required to be present."""
    if not isinstance(message, dict):
        raise ValueError(f"expected an observation map, got {type(message).__name__}")
    images = {
        _CAMERAS.get(key) or key.removeprefix("observation/").removesuffix("_image"): np.array(
            value, dtype=np.uint8
        )
        for key, value in message.items()
        if isinstance(key, str) and key.startswith("observation/") and key.endswith("image")
    }
    missing = [image_key(c) for c in cameras if c not in images]
    if missing or STATE_KEY not in message:
        keys = sorted(map(str, message))
        raise KeyError(f"the observation lacks {missing or [STATE_KEY]} (it has {keys})")
    proprio = np.array(message[STATE_KEY], dtype=np.float32).reshape(-1)
    return Observation(images, proprio, str(message.get(PROMPT_KEY, "")))


class PolicyServer:
    """A websocket server of one policy spec; `serve_forever()` blocks, `shutdown()` stops it.

    Args:
        spec: any policy spec but `expert` (bench/policies/specs.py).
        suite: the suite an import spec is built for (its camera sizes and control mode).
        host: the address to listen on (127.0.0.1: this machine only).
        port: the port; 0 picks a free one (see `port`).
    """

    def __init__(
        self, spec: str, suite: Suite | None = None, host: str = "127.0.0.1", port: int = 8000
    ) -> None:
        from websockets.sync.server import serve

        self.spec, self.suite = spec, suite
        first = build_served(spec, suite)
        self.metadata = server_metadata(spec, first, suite)
        self.cameras = tuple(suite.cameras) if suite is not None else tuple(IMAGE_KEYS)
        self._idle: list[Policy] = [first]
        self._lock = threading.Lock()
        try:
            # No keepalive pings, as the client sends none (bench/policies/remote.py): a client
            # busy building or stepping its simulator, on a loaded machine, misses a ping's
            # 20 s deadline and would lose its connection mid-episode; a dead client is still
            # seen when a reply cannot be sent, and a dead server by the client's timeout.
            self._server = serve(self._handle, host, port, compression=None, max_size=None,
                                 ping_interval=None, process_request=_health_check)  # fmt: skip
        except OSError as err:
            raise UserError(f"cannot listen on {host}:{port}: {err.strerror or err}") from None

    @property
    def port(self) -> int:
        """The port listened on."""
        return int(self._server.socket.getsockname()[1])

    def serve_forever(self) -> None:
        self._server.serve_forever()

    def shutdown(self) -> None:
        """Stops listening and closes every connection."""
        self._server.shutdown()

    def _acquire(self) -> Policy:
        with self._lock:
            if self._idle:
                return self._idle.pop()

        return load_policy(self.spec, self.suite)

    def _release(self, policy: Policy) -> None:
        with self._lock:
            self._idle.append(policy)

    def _handle(self, ws: ServerConnection) -> None:
        """One connection: the metadata, then a reply to every observation."""
        from websockets.exceptions import ConnectionClosed

        policy, queries, peer = None, 0, ws.remote_address
        log.info("connection from %s opened", peer)
        try:
            policy = self._acquire()
            ws.send(pack(self.metadata))
            for data in ws:
                ws.send(pack(self._reply(policy, data, started=queries > 0)))
                queries += 1
        except ConnectionClosed:
            pass
        except Exception:
            log.exception("connection from %s: policy error", peer)
            try:
                ws.send(traceback.format_exc())
                ws.close(1011, "Internal server error. Traceback included in previous frame.")
            except ConnectionClosed:
                pass
        finally:
            if policy is not None:
                self._release(policy)
            log.info("connection from %s closed after %d queries", peer, queries)

    def _reply(self, policy: Policy, data: bytes | str, started: bool) -> dict[str, Any]:
        """The actions for one observation, resetting the policy at an episode's start."""
        if not isinstance(data, bytes):
            raise ValueError("expected a binary msgpack message, got text")
        message = unpack(data)
        cameras = self.cameras if policy.needs_images else ()
        obs = observation_from_message(message, cameras)
        if message.get(RESET_KEY) or not started:
            seed = int(message.get(SEED_KEY, 0))
            policy.reset(str(message.get(TASK_KEY, "")), obs.instruction, seed)
        return {"actions": np.asarray(policy.act(obs), dtype=np.float32)}


def _health_check(connection: ServerConnection, request: Request) -> Response | None:
    """`GET /healthz` answers 200 OK; any other path goes on to the websocket handshake."""
    if request.path == "/healthz":
        return connection.respond(http.HTTPStatus.OK, "OK\n")
    return None
