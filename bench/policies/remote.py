"""A policy served by another process over a websocket, in openpi's wire format (spec
`ws://HOST:PORT[/PATH][?timeout=SECONDS]`, or `wss://`; docs/policies.md, "Remote policies").

The protocol is that of openpi's `WebsocketClientPolicy` and `WebsocketPolicyServer`
(openpi-client): every binary message is msgpack, with numpy arrays and scalars encoded the way
openpi's `msgpack_numpy` does. On connecting, the client receives the server's metadata (a map);
then each message it sends is an observation map and each reply a map with "actions" [chunk, A].
A text frame instead of a reply is the server's error (its traceback), after which the server
closes the connection.

Everything that can go wrong with a server (refused, closed mid-episode, silent past the timeout,
an error, malformed or non-finite actions) is raised from `act`, which the rollout engine records
as a policy error of that episode; the next episode connects again.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any
from urllib.parse import parse_qsl, urlsplit

import msgpack
import numpy as np

from bench.core.errors import UserError
from bench.policies.protocol import Observation, factory_arguments

if TYPE_CHECKING:
    from bench.suite import Suite

Sizes = dict[str, tuple[int, int]]  # camera name -> (height, width)

DEFAULT_TIMEOUT_S = 60.0  # per connection attempt and per reply; a first query may compile
# How long a first connection retries a server that refuses it: one started at the same time
# may still be loading its weights. Later reconnections do not wait (a server that went away
# mid-evaluation is an error of that episode at once).
DEFAULT_CONNECT_TIMEOUT_S = 60.0
RETRY_FIRST_S, RETRY_MAX_S = 0.1, 2.0  # backoff between refused attempts: doubling, capped
# What a server's metadata may say identifies the policy it serves (besides our own `policy`).
IDENTITY_KEYS = ("name", "policy_id", "weights_hash", "hash")
ACTION_DIMS = {"pd_ee_delta_pos": 4}  # control mode -> actions per step
# Observation keys, named as openpi's LIBERO example client names them.
IMAGE_KEYS = {"third_person": "observation/image", "wrist": "observation/wrist_image"}
STATE_KEY, PROMPT_KEY = "observation/state", "prompt"
# Episode fields of our own: on every observation, `reset` true on the first of an episode.
TASK_KEY, SEED_KEY, RESET_KEY = "task", "seed", "reset"
SPEC_FORM = "ws://HOST:PORT[/PATH][?timeout=SECONDS]"


# -- wire format ---------------------------------------------------------------------------------


def _encode(obj: Any) -> Any:
    """msgpack's hook for what it cannot pack: numpy arrays and scalars, as openpi encodes them."""
    if isinstance(obj, np.ndarray | np.generic) and obj.dtype.kind in "VOc":
        raise TypeError(f"numpy dtype {obj.dtype} cannot be sent")
    if isinstance(obj, np.ndarray):
        return {
            b"__ndarray__": True,
            b"data": obj.tobytes(),
            b"dtype": obj.dtype.str,
            b"shape": obj.shape,
        }
    if isinstance(obj, np.generic):
        return {b"__npgeneric__": True, b"data": obj.item(), b"dtype": obj.dtype.str}
    raise TypeError(f"{type(obj).__name__} cannot be sent")


def _decode(obj: dict[Any, Any]) -> Any:
    """msgpack's hook for every map: numpy arrays (read-only views) and scalars back."""
    if b"__ndarray__" in obj:
        dtype = np.dtype(obj[b"dtype"])
        return np.ndarray(buffer=obj[b"data"], dtype=dtype, shape=tuple(obj[b"shape"]))
    if b"__npgeneric__" in obj:
        return np.dtype(obj[b"dtype"]).type(obj[b"data"])
    return obj


def pack(obj: Any) -> bytes:
    """msgpack bytes of `obj` (maps, lists, strings, numbers, numpy arrays and scalars)."""
    return msgpack.packb(obj, default=_encode)


def unpack(data: bytes) -> Any:
    """The object `pack` (or openpi's msgpack_numpy) encoded."""
    return msgpack.unpackb(data, object_hook=_decode)


def image_key(camera: str) -> str:
    """The observation key of a camera's image."""
    return IMAGE_KEYS.get(camera, f"observation/{camera}_image")


def observation_message(obs: Observation, task: str, seed: int, first: bool) -> dict[str, Any]:
    """The map sent for one query: uint8 [H, W, 3] images, float32 proprio, the instruction as
    openpi's `prompt`, and the episode's task and seed (`reset` true on its first query)."""
    message: dict[str, Any] = {
        image_key(camera): np.ascontiguousarray(image, dtype=np.uint8)
        for camera, image in obs.images.items()
    }
    message[STATE_KEY] = np.asarray(obs.proprio, dtype=np.float32)
    message[PROMPT_KEY] = obs.instruction
    message.update({TASK_KEY: task, SEED_KEY: int(seed), RESET_KEY: first})
    return message


# -- the spec ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class RemoteSpec:
    """A parsed `ws://HOST:PORT[/PATH][?timeout=SECONDS]`.

    Attributes:
        text: the spec as written, for messages.
        url: the address connected to (the spec without its options).
        timeout: seconds to wait for a connection and for each reply.
    """

    text: str
    url: str
    timeout: float = DEFAULT_TIMEOUT_S

    def fail(self, problem: str) -> UserError:
        return UserError(f"policy {self.text!r}: {problem}")


def is_remote_spec(spec: str) -> bool:
    """Whether `spec` names a websocket server (it may still be malformed)."""
    return spec.lower().startswith(("ws://", "wss://"))


def parse_remote_spec(spec: str) -> RemoteSpec | None:
    """The remote form of `spec`, or None for another form. Raises UserError naming the spec
    when it is malformed (no host, no or a bad port, unknown options)."""
    if not is_remote_spec(spec):
        return None
    parts = urlsplit(spec)
    try:
        port = parts.port
    except ValueError:
        port = -1
    bad = "no host" if not parts.hostname else "no port" if port is None else None
    if bad is None and not 0 < port < 65536:
        bad = "the port must be a number in 1..65535"
    if bad is None and parts.fragment:
        bad = "a '#' fragment is not part of the address"
    if bad:
        raise UserError(f"policy {spec!r}: expected {SPEC_FORM} ({bad})")
    remote = RemoteSpec(spec, f"{parts.scheme.lower()}://{parts.netloc}{parts.path}")
    return RemoteSpec(spec, remote.url, _parse_timeout(remote, parts.query))


def _parse_timeout(remote: RemoteSpec, query: str) -> float:
    """The `timeout` option of the query (the only one), in seconds."""
    try:
        options = dict(parse_qsl(query, keep_blank_values=True, strict_parsing=True))
    except ValueError:
        options = {"": query} if query else {}
    unknown = sorted(set(options) - {"timeout"})
    if unknown:
        raise remote.fail(f"unknown option {unknown[0]!r} (expected {SPEC_FORM})")
    try:
        timeout = float(options.get("timeout", DEFAULT_TIMEOUT_S))
    except ValueError:
        timeout = -1.0
    if not 0 < timeout < float("inf"):
        raise remote.fail(f"timeout must be a positive number of seconds (got {options!r})")
    return timeout


def remote_identity(spec: RemoteSpec, metadata: dict[str, Any]) -> str:
    """The run identity of a served policy: the address, followed by `#` + what the server's
    metadata says it serves: our servers' `policy` (the served spec's own identity), else
    openpi-style `name`, `policy_id`, `weights_hash` and `hash` where it has them."""
    if _text(metadata, "policy"):
        return f"{spec.url}#{metadata['policy']}"
    told = [f"{k}={metadata[k]}" for k in IDENTITY_KEYS if _text(metadata, k)]
    return spec.url + (f"#{','.join(told)}" if told else "")


def identity_names_code(identity: str) -> bool:
    """Whether a `remote_identity` says what is served beyond a name (from our `policy`, or a
    `policy_id`, `weights_hash` or `hash`): without it, a rerun against an edited server cannot
    tell the difference and resumes the stored episodes."""
    told = identity.partition("#")[2]
    return bool(told) and not all(part.startswith("name=") for part in told.split(","))


def _text(metadata: dict[str, Any], key: str) -> bool:
    value = metadata.get(key)
    return isinstance(value, str) and bool(value.strip())


# -- the client ----------------------------------------------------------------------------------


class RemotePolicy:
    """The Policy protocol over a websocket connection to a policy server.

    It connects when built; should that fail, `error` holds why (`prepare_policy` refuses such a
    spec before an evaluation starts) and the first `act` tries again. Reconnecting after a lost
    connection checks that the server still serves what it served at first.

    Args:
        spec: the parsed spec.
        control_mode: the suite's control mode: replies must have its number of actions per step.
        image_sizes: the suite's camera sizes, checked against the server's `image_sizes`.
        connect_timeout: seconds the first connection retries a refused one (with backoff)
            before giving up; None: DEFAULT_CONNECT_TIMEOUT_S.
    """

    needs_privileged = False  # only images, proprio and the instruction travel

    def __init__(
        self,
        spec: RemoteSpec,
        control_mode: str | None = None,
        image_sizes: Sizes | None = None,
        connect_timeout: float | None = None,
    ) -> None:
        self.spec, self.control_mode, self.image_sizes = spec, control_mode, image_sizes
        self.connect_timeout = (
            DEFAULT_CONNECT_TIMEOUT_S if connect_timeout is None else connect_timeout
        )
        self.action_dim = ACTION_DIMS.get(control_mode) if control_mode else None
        self.name, self.needs_images = "remote", True  # until the server's metadata says more
        self.metadata: dict[str, Any] = {}
        self.identity: str | None = None
        self._ws: Any = None
        self._task, self._seed, self._first = "", 0, True
        try:
            self._connect()
            self.error: Exception | None = None
        except Exception as err:  # refused, no handshake, bad metadata: reported when used
            self.error = err

    def reset(self, task: str, instruction: str, seed: int) -> None:
        """Starts an episode: its first query carries `reset` with the task and seed. No network
        traffic here, so that a server's failure is always an error of `act`."""
        self._task, self._seed, self._first = task, int(seed), True

    def act(self, obs: Observation) -> np.ndarray:
        """Sends the observation and returns the reply's actions as float32 [chunk, A]."""
        if self._ws is None:
            self._connect()
        message = observation_message(obs, self._task, self._seed, self._first)
        reply = self._exchange(pack(message))
        self._first = False
        return self._actions(reply)

    def close(self) -> None:
        """Closes the connection (the next `act` opens another)."""
        if self._ws is not None:
            ws, self._ws = self._ws, None
            ws.close()

    def _open(self) -> Any:
        """One connection attempt."""
        from websockets.sync.client import connect

        # As openpi's client: no compression, no message size limit. No keepalive pings: a
        # server busy in a long first inference would miss them; the timeout covers a dead one.
        # `__enter__` gives the connection with websockets before and after 17.1 (which wants
        # connect() in a `with`); it is closed by `close`.
        return connect(self.spec.url, compression=None, max_size=None,
                       open_timeout=self.spec.timeout, ping_interval=None,
                       proxy=None).__enter__()  # fmt: skip

    def _open_waiting(self) -> Any:
        """A connection; before the server was ever reached, a refused attempt is retried with
        backoff for `connect_timeout` seconds, then its error is raised."""
        if self.identity is not None:
            return self._open()
        deadline = time.monotonic() + self.connect_timeout
        pause = RETRY_FIRST_S
        while True:
            try:
                return self._open()
            except ConnectionRefusedError:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise
                time.sleep(min(pause, left))
                pause = min(2 * pause, RETRY_MAX_S)

    def _connect(self) -> None:
        ws = self._open_waiting()
        try:
            first = ws.recv(timeout=self.spec.timeout)
            metadata = unpack(first) if isinstance(first, bytes) else first
            if not isinstance(metadata, dict):
                raise ValueError(f"expected a metadata map on connecting, got {metadata!r:.200}")
            self._adopt(metadata)
        except BaseException:
            ws.close()
            raise
        self._ws = ws

    def _adopt(self, metadata: dict[str, Any]) -> None:
        """Takes the server's metadata, refusing a server that serves something else than at
        first or a policy built for other cameras or another control mode."""
        identity = remote_identity(self.spec, metadata)
        if self.identity is not None and identity != self.identity:
            raise RuntimeError(f"the server now serves {identity}, it served {self.identity}")
        sizes = metadata.get("image_sizes")
        if self.image_sizes is not None and isinstance(sizes, dict):
            theirs = {str(k): tuple(v) for k, v in sizes.items()}
            if theirs != {k: tuple(v) for k, v in self.image_sizes.items()}:
                raise ValueError(f"the served policy expects cameras {theirs}, the suite renders "
                                 f"{self.image_sizes}")  # fmt: skip
        mode = metadata.get("control_mode")
        if self.control_mode is not None and isinstance(mode, str) and mode != self.control_mode:
            raise ValueError(f"the served policy acts in {mode}, the suite in {self.control_mode}")
        self.metadata, self.identity = metadata, identity
        self.needs_images = bool(metadata.get("needs_images", True))
        self.name = f"remote:{metadata['name']}" if _text(metadata, "name") else "remote"

    def _exchange(self, data: bytes) -> Any:
        """One request and its reply; a failed exchange drops the connection."""
        from websockets.exceptions import ConnectionClosed

        try:
            self._ws.send(data)
            reply = self._ws.recv(timeout=self.spec.timeout)
        except TimeoutError:
            self.close()
            raise TimeoutError(f"no reply within {self.spec.timeout:g} s") from None
        except ConnectionClosed as err:
            self._ws = None
            raise ConnectionError(f"the server closed the connection ({_closing(err)})") from None
        if isinstance(reply, str):  # openpi's servers send their traceback as text, then close
            self.close()
            lines = [line for line in reply.strip().splitlines() if line.strip()]
            raise RuntimeError(f"the server failed: {lines[-1] if lines else '(no message)'}")
        return unpack(reply)

    def _actions(self, reply: Any) -> np.ndarray:
        """The reply's actions, checked to be a finite float [chunk, A] array."""
        if not isinstance(reply, dict) or "actions" not in reply:
            keys = sorted(map(str, reply)) if isinstance(reply, dict) else type(reply).__name__
            raise ValueError(f"expected a reply with 'actions', got {keys}")
        actions = np.array(reply["actions"], dtype=np.float32)
        dim = self.action_dim
        shape_ok = actions.ndim == 2 and actions.shape[0] >= 1
        if not shape_ok or actions.shape[1] != (dim or actions.shape[1]):
            raise ValueError(
                f"the server at {self.spec.url} ({self.name!r}) replied with actions of shape "
                f"{actions.shape}; expected actions [chunk, {dim or 'A'}] ({self.control_mode})"
            )
        if not np.all(np.isfinite(actions)):
            raise ValueError(f"the {actions.shape} actions are not all finite")
        return actions


def _closing(err: Exception) -> str:
    """How a connection closed: its close code and reason, when there was a close frame."""
    from websockets.frames import CloseCode

    frame = getattr(err, "rcvd", None)
    if frame is None:
        return "no close frame"
    known = {c.value: c.name.lower() for c in CloseCode}
    name = known.get(frame.code, "code")
    return f"{name} {frame.code}" + (f": {frame.reason}" if frame.reason else "")


def open_remote(
    spec: RemoteSpec, suite: Suite | None = None, connect_timeout: float | None = None
) -> RemotePolicy:
    """The client of `spec`, checked against the suite's cameras and control mode if given; its
    first connection waits up to `connect_timeout` s for a server that refuses it."""
    if suite is None:
        return RemotePolicy(spec, connect_timeout=connect_timeout)
    arguments = factory_arguments(suite)
    return RemotePolicy(spec, arguments["control_mode"], arguments["image_sizes"], connect_timeout)


def connected(policy: object) -> RemotePolicy:
    """`policy`, refused with a UserError naming its spec where it never reached its server."""
    if not isinstance(policy, RemotePolicy):
        raise ValueError(f"expected a RemotePolicy, got {type(policy).__name__}")
    if policy.identity is None:
        err = policy.error
        why = f"{type(err).__name__}: {err}" if err is not None else "never connected"
        waited = ""
        if isinstance(err, ConnectionRefusedError) and policy.connect_timeout > 0:
            waited = f"; retried for {policy.connect_timeout:g} s, see eval --connect-timeout"
        raise policy.spec.fail(f"the policy server cannot be used ({why}){waited}")
    return policy
