"""Inspection: an episode of the store re-run and recorded for the rerun viewer (`recorder`), of
the run a `--run` text names (`runs`).

May import `bench.core`, `bench.suite`, `bench.tasks`, `bench.sim`, `bench.policies` and
`bench.store`.
"""
