"""Evaluation: a suite's variants run by a policy in persistent worker processes, each episode
written to the results store as it finishes (`evaluate`).

May import `bench.core`, `bench.suite`, `bench.sim`, `bench.policies` and `bench.store`.
"""
