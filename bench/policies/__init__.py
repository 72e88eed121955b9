"""Policies as the rollout engine sees them: the protocol (`protocol`: Observation, Policy),
policy specs on the command line (`specs`: expert, random, a checkpoint, an import path, a
websocket), trained checkpoints (`checkpoint`), remote policies over websockets (`remote`) and
the server that exposes any spec (`server`).

May import `bench.core`, `bench.suite`, `bench.tasks` and `models`; never the simulator or the
results store.
"""
