"""`serve-policy`: serve a policy spec over a websocket in openpi's wire format."""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "serve-policy",
        help="serve a policy over a websocket (openpi's protocol)",
        description="Serve a policy spec to `eval --policy ws://HOST:PORT` or to openpi's "
        "WebsocketClientPolicy until interrupted (docs/policies.md, Remote policies). Prints "
        "'ready on ws://HOST:PORT' once it accepts connections; SIGTERM (`kill`) stops it "
        "cleanly with exit status 0, Ctrl-C with 130.",
    )
    p.add_argument(
        "policy",
        help="random, a checkpoint directory, module.path:factory[?key=value&...] or "
        "path/to/file.py:factory[?...] (not expert: it reads simulator state, which no "
        "observation carries)",
    )
    p.add_argument("--port", type=int, default=8000, help="port (default 8000; 0 picks a free one)")
    p.add_argument(
        "--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1; 0.0.0.0: all)"
    )
    p.add_argument(
        "--suite",
        help="suite YAML the policy is built for (needed by import specs: their factory gets its "
        "camera sizes and control mode; clients evaluating another suite are then refused)",
    )
    p.set_defaults(func=cmd_serve)


class Terminated(Exception):
    """Raised in the main thread by the SIGTERM handler, to leave `serve_forever`."""


def _terminate(signum: int, frame: object) -> None:
    raise Terminated


def cmd_serve(args: argparse.Namespace) -> int:
    import logging
    import signal

    from bench.policies.server import PolicyServer
    from bench.suite import load_suite

    suite = load_suite(args.suite) if args.suite else None
    server = PolicyServer(args.policy, suite, host=args.host, port=args.port)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s", datefmt="%H:%M:%S")
    # `kill %1` of a background job sends SIGTERM, and a background job ignores Ctrl-C: SIGTERM
    # is the way to stop it, and it should close the connections as an interrupt does.
    previous = signal.signal(signal.SIGTERM, _terminate)
    # The socket listens from here on (the server was bound in PolicyServer): a client
    # connecting after this line is accepted.
    print(
        f"ready on ws://{args.host}:{server.port} (serving {server.metadata['policy']}; "
        "Ctrl-C or kill stops)",
        flush=True,
    )
    try:
        server.serve_forever()
    except Terminated:
        print("stopped (SIGTERM)", flush=True)
    finally:
        signal.signal(signal.SIGTERM, previous)
        server.shutdown()
    return 0
