"""Documented variants of the built-in tasks, made through the task adapter alone.

A variant changes what the policy observes or how the task is set up, never ManiSkill itself.
A suite names one by import path (`adapter: bench.tasks.variants:PULL_CUBE_GOAL_UNSEEN`).
"""

from __future__ import annotations

from dataclasses import replace

from bench.tasks.maniskill import PULL_CUBE

# PullCube-v1 places its goal region at a fixed offset from the cube (0.1 m plus the region's
# radius behind it, along -x), and the built-in adapter passes the goal's position in the
# proprio, as ManiSkill's own state observations do. So the proprio alone says where the cube
# is, and a blind control solves the task. Without the goal in the proprio (as PushCube-v1
# has it), the cube's position can only be seen.
PULL_CUBE_GOAL_UNSEEN = replace(PULL_CUBE, goal_observed=False)
