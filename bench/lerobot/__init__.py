"""The LeRobot route (docs/policies.md, "LeRobot"): our demonstrations as a LeRobotDataset, and a
trained LeRobot policy served to the harness over the websocket protocol.

- `features`: the one mapping between this harness and LeRobot: feature names, the action space,
  images (HWC uint8 <-> CHW float), proprio, and the action chunks handed back. numpy only, so
  both environments import it and the tests need no LeRobot.
- `export`: `perturbation-suite export --format lerobot`, in the harness's environment; it writes
  the on-disk format of LeRobot 0.4 (codebase v3.0) with pyarrow, without importing lerobot.
- `serve`: runs in LeRobot's own environment (`make lerobot-env`), never in the harness's: it
  wraps a trained LeRobot policy as a `bench.policies.protocol.Policy` and serves it with
  `bench.policies.server.PolicyServer` (which needs only numpy, msgpack, websockets and yaml).
"""
