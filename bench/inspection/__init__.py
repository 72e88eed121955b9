"""Inspection: an episode of the store re-run and recorded for the rerun viewer (`recorder`).

May import `bench.core`, `bench.suite`, `bench.tasks`, `bench.sim`, `bench.policies` and
`bench.store`.
"""
