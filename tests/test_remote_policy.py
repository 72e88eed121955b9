"""Remote policies (`ws://HOST:PORT`, `serve-policy`) in openpi's websocket protocol: the wire
format, our server and client over loopback, a dead or misbehaving server ending episodes as
policy errors, and malformed or unreachable specs exiting 2 before anything is written."""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.request
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import pytest
from spec_checks import assert_spec_refused, eval_args
from websockets.sync.server import ServerConnection, serve

from bench.cli import main
from bench.commands.evaluation import EXIT_EPISODE_ERRORS
from bench.core.errors import UserError
from bench.policies.protocol import Observation
from bench.policies.remote import pack, parse_remote_spec, unpack
from bench.policies.server import PolicyServer
from bench.policies.specs import default_run_name, load_policy, policy_identity, prepare_policy
from bench.sim.rollout import _PolicyError, _query
from bench.store import DB_NAME, Store

REPO = Path(__file__).resolve().parents[1]

ROOT = Path(__file__).resolve().parents[1]
IMPORT_SPEC = "example_policy:make_policy?speed=0.5"
Reply = Callable[[dict[str, Any]], Any]  # observation -> reply map, text (an error) or None


@pytest.fixture(autouse=True)
def from_repo_root(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(ROOT)


def observation(instruction: str = "push the red cube") -> Observation:
    images = {
        "third_person": np.full((64, 64, 3), 10, np.uint8),
        "wrist": np.full((64, 64, 3), 200, np.uint8),
    }
    return Observation(images, np.arange(18, dtype=np.float32), instruction)


@contextmanager
def policy_server(spec: str, suite: Any = None) -> Iterator[PolicyServer]:
    """Our server of `spec` on a free loopback port, in a thread."""
    server = PolicyServer(spec, suite, port=0)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield server
    finally:
        server.shutdown()
        thread.join(5)


@contextmanager
def fake_server(reply: Reply, metadata: dict[str, Any], queries: int = 10**6) -> Iterator[int]:
    """A server written as openpi's is (metadata, then one reply per message; text for an error,
    then close), answering with `reply`; after `queries` replies it stops listening and drops
    every connection, as a crashed server. Yields its port."""
    answered = [0]
    holder: dict[str, Any] = {}
    closing = threading.Event()  # set on leaving: a silent handler holds its connection till then

    def handle(ws: ServerConnection) -> None:
        ws.send(pack(metadata))
        for data in ws:
            if answered[0] >= queries:
                threading.Thread(target=holder["server"].shutdown).start()
                return
            answer = reply(unpack(data))
            answered[0] += 1
            if answer is None:  # never answers
                closing.wait()
                return
            if isinstance(answer, str):
                ws.send(answer)
                ws.close(1011, "Internal server error")
                return
            ws.send(pack(answer))

    server = serve(handle, "127.0.0.1", 0, compression=None, max_size=None)
    holder["server"] = server
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        yield server.socket.getsockname()[1]
    finally:
        closing.set()
        server.shutdown()


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# -- the wire format -------------------------------------------------------------------------------


def test_arrays_travel_as_openpis_msgpack_numpy_encodes_them() -> None:
    image = np.arange(24, dtype=np.uint8).reshape(2, 4, 3)
    message = {"observation/image": image, "seed": np.int64(3), "prompt": "go"}
    # What openpi-client's msgpack_numpy writes: bytes keys, dtype.str, the shape as a list.
    expected = msgpack.packb(
        {
            "observation/image": {
                b"__ndarray__": True,
                b"data": image.tobytes(),
                b"dtype": "|u1",
                b"shape": [2, 4, 3],
            },
            "seed": {b"__npgeneric__": True, b"data": 3, b"dtype": "<i8"},
            "prompt": "go",
        }
    )
    assert pack(message) == expected
    back = unpack(expected)
    assert back["observation/image"].dtype == np.uint8
    assert np.array_equal(back["observation/image"], image) and back["prompt"] == "go"
    assert back["seed"] == 3 and isinstance(back["seed"], np.int64)
    with pytest.raises(TypeError, match="object"):
        pack({"bad": np.array([None, 1], dtype=object)})


# -- specs -----------------------------------------------------------------------------------------

MALFORMED = [
    ("ws://", "(no host)"),
    ("ws://127.0.0.1", "(no port)"),
    ("ws://127.0.0.1:0", "1..65535"),
    ("ws://127.0.0.1:99999", "1..65535"),
    ("ws://127.0.0.1:port", "1..65535"),
    ("ws://127.0.0.1:8000?timeout=0", "timeout must be a positive number"),
    ("ws://127.0.0.1:8000?retries=3", "unknown option 'retries'"),
]


@pytest.mark.parametrize(("spec", "problem"), MALFORMED, ids=[m[0] for m in MALFORMED])
def test_malformed_ws_specs_exit_2_naming_the_spec(
    spec: str, problem: str, tmp_path: Path, capsys
) -> None:
    assert_spec_refused(spec, problem, tmp_path, capsys)


def test_an_unreachable_server_exits_2_before_anything_is_written(tmp_path: Path, capsys) -> None:
    spec = f"ws://127.0.0.1:{free_port()}?timeout=2"
    args = ["eval", "suites/quick.yaml", "--policy", spec, "--results", str(tmp_path)]
    started = time.monotonic()
    assert main([*args, "--connect-timeout", "1"]) == 2
    assert time.monotonic() - started >= 1  # it waited for a server that might be starting
    err = capsys.readouterr().err
    assert err.startswith(f"error: policy {spec!r}: the policy server cannot be used"), err
    assert "ConnectionRefusedError" in err and not (tmp_path / DB_NAME).exists()
    assert "retried for 1 s, see eval --connect-timeout" in err


def test_spec_parts_identity_and_run_name() -> None:
    remote = parse_remote_spec("ws://127.0.0.1:8000/policy?timeout=5")
    assert remote is not None and remote.url == "ws://127.0.0.1:8000/policy"
    assert remote.timeout == 5.0 and parse_remote_spec("random") is None
    assert default_run_name("ws://127.0.0.1:8000?timeout=5") == "ws-127.0.0.1_8000"


# -- our server and client -------------------------------------------------------------------------


def test_a_served_import_spec_acts_like_the_local_one(quick_suite) -> None:
    local = load_policy(IMPORT_SPEC, quick_suite)
    with policy_server(IMPORT_SPEC, quick_suite) as server:
        spec = f"ws://127.0.0.1:{server.port}"
        remote = prepare_policy(spec, quick_suite)
        assert remote is not None and remote.needs_images and not remote.needs_privileged
        # The identity names the address and the served spec, weights hash included.
        assert policy_identity(spec, remote) == (f"{spec}#{policy_identity(IMPORT_SPEC, local)}")
        remote.reset("PushCube-v1", "push the red cube", 0)
        assert np.array_equal(remote.act(observation()), local.act(observation()))
        # A second client at once gets a policy object of its own.
        other = load_policy(spec, quick_suite)
        other.reset("PushCube-v1", "push", 1)
        assert other.act(observation()).shape == (8, 4)


def test_served_random_resets_with_the_episode_seed() -> None:
    with policy_server("random") as server:
        remote = load_policy(f"ws://127.0.0.1:{server.port}")
        assert remote.metadata["needs_images"] is False and not remote.needs_images
        remote.reset("PushCube-v1", "push", 5)
        first = remote.act(observation())
        remote.reset("PushCube-v1", "push", 5)
        assert np.array_equal(remote.act(observation()), first)


def test_a_client_speaking_openpis_protocol_gets_actions(quick_suite) -> None:
    """What openpi's WebsocketClientPolicy does: metadata first, a map with no episode fields."""
    from websockets.sync.client import connect

    with policy_server(IMPORT_SPEC, quick_suite) as server:
        with connect(f"ws://127.0.0.1:{server.port}", compression=None, max_size=None) as ws:
            metadata = unpack(ws.recv())
            assert metadata["control_mode"] == "pd_ee_delta_pos"
            assert metadata["image_sizes"] == {"third_person": [64, 64], "wrist": [64, 64]}
            obs = observation()
            ws.send(pack({
                "observation/image": obs.images["third_person"],
                "observation/wrist_image": obs.images["wrist"],
                "observation/state": obs.proprio,
                "prompt": obs.instruction,
            }))  # fmt: skip
            actions = unpack(ws.recv())["actions"]
            assert actions.shape == (8, 4) and actions.dtype == np.float32
            ws.send(pack({"observation/state": obs.proprio}))  # no cameras: the policy needs them
            error = ws.recv()
            assert isinstance(error, str) and "observation/image" in error


def test_a_server_for_other_cameras_is_refused(quick_suite, full_suite) -> None:
    with policy_server(IMPORT_SPEC, quick_suite) as server:
        spec = f"ws://127.0.0.1:{server.port}"
        with pytest.raises(UserError, match="expects cameras"):
            prepare_policy(spec, full_suite)


def test_serve_policy_refuses_the_expert_and_a_suiteless_import_spec(capsys) -> None:
    assert main(["serve-policy", "expert", "--port", "0"]) == 2
    assert "privileged state" in capsys.readouterr().err
    assert main(["serve-policy", IMPORT_SPEC, "--port", "0"]) == 2
    assert "give --suite" in capsys.readouterr().err


def _default_sigint() -> None:
    """Run in the child before exec: SIGINT back to its default action."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def test_serve_policy_command_serves_until_interrupted() -> None:
    """The command in its own process, as a user runs it: it answers health checks and queries,
    and Ctrl-C (SIGINT) stops it with exit status 130."""
    port, seen = free_port(), {}
    cmd = [sys.executable, "-m", "bench.cli", "serve-policy", "random", "--port", str(port)]
    # SIGINT restored to its default: a shell's background job starts with it ignored.
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True,
                            preexec_fn=_default_sigint)  # fmt: skip
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and seen.get("actions") is None:
            try:
                urllib.request.urlopen(f"http://127.0.0.1:{port}/healthz", timeout=5)
            except OSError:  # not listening yet (the first render-free start-up is a few s)
                time.sleep(0.3)
                continue
            remote = load_policy(f"ws://127.0.0.1:{port}?timeout=5")
            seen["health"] = urllib.request.urlopen(f"http://127.0.0.1:{port}/healthz").status
            remote.reset("PushCube-v1", "push", 0)
            seen["actions"] = remote.act(observation()).shape
    finally:
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=30)
    assert seen == {"health": 200, "actions": (8, 4)}
    assert proc.returncode == 130, out
    assert f"ready on ws://127.0.0.1:{port} (serving random;" in out


def child_env() -> dict[str, str]:
    """The environment of a CLI child process: this checkout's code first."""
    return {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), str(REPO / "tests")])}


def test_the_client_waits_for_a_server_that_starts_late() -> None:
    """A refused first connection is retried with backoff until the server listens."""
    port, servers = free_port(), []

    def start_later() -> None:
        time.sleep(1.0)
        servers.append(PolicyServer("random", None, port=port))
        servers[0].serve_forever()

    thread = threading.Thread(target=start_later, daemon=True)
    started = time.monotonic()
    thread.start()
    try:
        remote = load_policy(f"ws://127.0.0.1:{port}?timeout=10")
        waited = time.monotonic() - started
        assert remote.identity == f"ws://127.0.0.1:{port}#random", remote.error
        assert waited >= 1.0
    finally:
        while not servers and thread.is_alive():
            time.sleep(0.05)
        if servers:
            servers[0].shutdown()
        thread.join(5)


@pytest.mark.slow
def test_eval_started_before_its_server_succeeds_and_sigterm_stops_the_server(
    tmp_path: Path,
) -> None:
    """As the README runs them, in the other order: `eval --policy ws://...` first, then, 3 s
    later, `serve-policy` (real processes on 127.0.0.1). The evaluation waits for the server;
    SIGTERM (`kill %1`) then stops the server cleanly, with exit status 0."""
    port = free_port()
    spec = f"ws://127.0.0.1:{port}"
    evaluation = subprocess.Popen(
        [sys.executable, "-m", "bench.cli", *eval_args(spec, tmp_path), "--no-progress"],
        cwd=REPO, env=child_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    time.sleep(3)
    server = subprocess.Popen(
        [sys.executable, "-m", "bench.cli", "serve-policy", "random", "--port", str(port)],
        cwd=REPO, env=child_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    try:
        eval_out, _ = evaluation.communicate(timeout=300)
    finally:
        evaluation.kill()
        server.send_signal(signal.SIGTERM)
        server_out, _ = server.communicate(timeout=60)
    assert evaluation.returncode == 0, eval_out
    assert "0 episodes stored, 4 evaluated (new run" in eval_out
    assert re.search(r"run \w+ \(ws-127\.0\.0\.1_\d+\): \d/4 successes, 0 errors", eval_out)
    assert server.returncode == 0, server_out
    assert server_out.count(f"ready on ws://127.0.0.1:{port}") == 1, server_out
    assert "stopped (SIGTERM)" in server_out and "Traceback" not in server_out


def test_a_rerun_against_a_server_without_a_policy_id_says_it_reused_episodes(
    tmp_path: Path, capsys, quick_suite
) -> None:
    """An openpi-style server that sends only a name cannot tell an edited policy apart: every
    rerun says the stored episodes were reused. One that sends a `policy_id` is a new run when
    the id changes."""
    zeros: Reply = lambda obs: {"actions": np.zeros((8, 4), np.float32)}  # noqa: E731
    with fake_server(zeros, {"name": "openpi-style", "needs_images": False}) as port:
        args = eval_args(f"ws://127.0.0.1:{port}", tmp_path)
        assert main(args) == 0
        assert "sends no policy_id" not in capsys.readouterr().out  # nothing was reused
        assert main(args) == 0
        again = capsys.readouterr().out
    assert "4 episodes stored, 0 evaluated (resumed run" in again
    assert "sends no policy_id or hash in its metadata, so the 4 stored episodes were reused" in (
        again
    )
    told = []
    for policy_id in ("v1", "v2"):
        with fake_server(zeros, {"policy_id": policy_id, "needs_images": False}) as port:
            spec = f"ws://127.0.0.1:{port}"
            told.append(policy_identity(spec, prepare_policy(spec, quick_suite)))
    assert [identity.split("#")[1] for identity in told] == ["policy_id=v1", "policy_id=v2"]


# -- misbehaving servers: policy errors --------------------------------------------------------


# The timeout covers the opening handshake too: a fraction of a second failed it on a CI host
# with both cores busy ("timed out while waiting for handshake response"); 3 s keeps the
# silent server's case short and the handshake clear of load.
REPLY_TIMEOUT_S = 3.0
MISBEHAVING: list[tuple[str, Reply, str]] = [
    ("nan", lambda obs: {"actions": np.full((8, 4), np.nan)}, "not all finite"),
    (
        "wrong_width",
        lambda obs: {"actions": np.zeros((8, 7))},
        "('remote:openpi-style') replied with actions of shape (8, 7); expected actions [chunk, 4] "
        "(pd_ee_delta_pos)",
    ),
    ("one_dim", lambda obs: {"actions": np.zeros(4)}, "actions of shape (4,)"),
    ("no_actions", lambda obs: {"action": np.zeros((8, 4))}, "expected a reply with 'actions'"),
    ("error", lambda obs: "Traceback ...\nValueError: bad prompt\n", "ValueError: bad prompt"),
    ("silent", lambda obs: None, f"no reply within {REPLY_TIMEOUT_S:g} s"),
]


@pytest.mark.parametrize(("reply", "problem"), [m[1:] for m in MISBEHAVING],
                         ids=[m[0] for m in MISBEHAVING])  # fmt: skip
def test_a_misbehaving_server_is_a_policy_error(reply: Reply, problem: str, quick_suite) -> None:
    with fake_server(reply, {"name": "openpi-style"}) as port:
        policy = prepare_policy(f"ws://127.0.0.1:{port}?timeout={REPLY_TIMEOUT_S:g}", quick_suite)
        policy.reset("PushCube-v1", "push", 0)
        with pytest.raises(_PolicyError) as raised:  # what run_episode records as "policy: ..."
            _query(policy, observation())
        assert problem in str(raised.value), raised.value


def test_episodes_carry_the_task_seed_and_reset(quick_suite) -> None:
    seen: list[dict[str, Any]] = []

    def record(obs: dict[str, Any]) -> dict[str, Any]:
        seen.append(obs)
        return {"actions": np.zeros((8, 4))}

    with fake_server(record, {}) as port:
        policy = prepare_policy(f"ws://127.0.0.1:{port}", quick_suite)
        assert policy_identity(f"ws://127.0.0.1:{port}", policy) == f"ws://127.0.0.1:{port}"
        policy.reset("PushCube-v1", "push", 11)
        policy.act(observation())
        policy.act(observation())
    assert [m["reset"] for m in seen] == [True, False]
    assert seen[0]["task"] == "PushCube-v1" and seen[0]["seed"] == 11
    assert seen[0]["observation/image"].shape == (64, 64, 3)
    assert (
        seen[0]["observation/state"].dtype == np.float32
        and seen[0]["prompt"] == "push the red cube"
    )


# -- evaluations through the CLI ---------------------------------------------------------------


def test_eval_through_a_policy_server_records_a_run(tmp_path: Path, capsys) -> None:
    with policy_server("random") as server:
        spec = f"ws://127.0.0.1:{server.port}"
        assert main(eval_args(spec, tmp_path)) == 0
    assert "0 errors" in capsys.readouterr().out
    store = Store(tmp_path)
    run = store.runs_df().iloc[0]
    assert json.loads(run["config_json"])["policy"] == f"{spec}#random"
    assert run["policy"] == spec and run["status"] == "done"
    episodes = store.episodes_df([run["run_id"]])
    assert len(episodes) == 4 and episodes["error"].isna().all()


def test_a_server_that_dies_mid_run_ends_episodes_as_policy_errors(tmp_path: Path, capsys) -> None:
    zeros: Reply = lambda obs: {"actions": np.zeros((8, 4), np.float32)}  # noqa: E731
    with fake_server(zeros, {"name": "dying", "needs_images": False}, queries=2) as port:
        assert main(eval_args(f"ws://127.0.0.1:{port}", tmp_path)) == EXIT_EPISODE_ERRORS
    assert "4 errors" in capsys.readouterr().out
    store = Store(tmp_path)
    episodes = store.episodes_df([store.runs_df().iloc[0]["run_id"]])
    assert len(episodes) == 4 and episodes["success"].isna().all()
    errors = list(episodes["error"])
    assert all(e.startswith("policy: ") for e in errors), errors
    assert sum("closed the connection" in e for e in errors) == 1, errors
    assert sum("ConnectionRefusedError" in e for e in errors) >= 2, errors


def test_eval_exits_3_when_a_server_replies_with_the_wrong_shape(tmp_path: Path, capsys) -> None:
    """Every episode an error (actions [8, 7] for a 4-action control mode): `eval` says so and
    exits with its documented status 3, not 0; the errored records stay in the store."""
    wrong: Reply = lambda obs: {"actions": np.zeros((8, 7), np.float32)}  # noqa: E731
    with fake_server(wrong, {"name": "wrong-shape", "needs_images": False}) as port:
        assert main(eval_args(f"ws://127.0.0.1:{port}", tmp_path)) == EXIT_EPISODE_ERRORS
    captured = capsys.readouterr()
    assert "0/4 successes, 4 errors" in captured.out
    assert "4 of 4 episodes" in captured.err and "expected actions [chunk, 4]" in captured.err
    assert "--retry-errors" in captured.err
    episodes = Store(tmp_path).episodes_df()
    assert len(episodes) == 4 and episodes["error"].str.startswith("policy: ").all()
