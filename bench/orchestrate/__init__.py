"""Orchestration: the ablation grid (`grid`), its jobs keyed by config and code hashes and
their ledger (`jobs`), the scheduler that skips finished work and resumes interrupted work
(`scheduler`), the local and Ray executors (`executors`) and the runners that call each stage's
library function (`runners`).

May import `bench.core` and `models.config` at module level; the stages themselves only inside
the runners, so planning (`run --dry-run`) needs neither torch nor the simulator.
"""
