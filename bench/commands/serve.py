"""`serve-policy`: serve a policy spec over a websocket in openpi's wire format."""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "serve-policy",
        help="serve a policy over a websocket (openpi's protocol)",
        description="Serve a policy spec to `eval --policy ws://HOST:PORT` or to openpi's "
        "WebsocketClientPolicy until interrupted (docs/policies.md, Remote policies).",
    )
    p.add_argument(
        "policy",
        help="random, a checkpoint directory or module.path:factory[?key=value&...] (not expert: "
        "it reads simulator state, which no observation carries)",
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


def cmd_serve(args: argparse.Namespace) -> int:
    import logging

    from bench.policies.server import PolicyServer
    from bench.suite import load_suite

    suite = load_suite(args.suite) if args.suite else None
    server = PolicyServer(args.policy, suite, host=args.host, port=args.port)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s", datefmt="%H:%M:%S")
    print(
        f"serving {server.metadata['policy']} on ws://{args.host}:{server.port} (Ctrl-C stops)",
        flush=True,
    )
    try:
        server.serve_forever()
    finally:
        server.shutdown()
    return 0
