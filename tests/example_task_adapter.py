"""A task brought by a user, without touching the package: ManiSkill's PullCubeTool-v1, which
arps-bench does not register, described by a TaskAdapter and named from a suite by import path
(`adapter: example_task_adapter:PULL_CUBE_TOOL`). It has no scripted expert, so it can be
evaluated but not collected. docs/tasks.md shows the same adapter."""

from __future__ import annotations

from dataclasses import replace

from bench.tasks import TaskAdapter

PULL_CUBE_TOOL = TaskAdapter(
    env_id="PullCubeTool-v1",
    obj="cube",  # the blue cube out of the arm's reach
    goal=None,  # success is a distance to the robot's base, not an actor
    others=("l_shape_tool",),  # the red L-shaped tool: distractors keep clear of it
    table_scene="scene_builder",  # this task names its TableSceneBuilder differently
    instruction="use the red hook to pull the blue cube towards the robot",
    language_bank={
        "synonym": ("drag the blue block closer with the red hook",),
        "reordered": ("towards the robot, pull the blue cube with the red hook",),
        "verbose": ("grasp the red L-shaped tool and use its hook to draw the blue cube back",),
        "indirect": ("the blue cube is too far away to reach without the red hook",),
        "terse": ("hook the blue cube",),
    },
    max_episode_steps=100,
)


def make_adapter() -> TaskAdapter:
    """The same adapter from a factory (a suite may name either)."""
    return PULL_CUBE_TOOL


# For the tests of error messages.
NOT_AN_ADAPTER = {"env_id": "PullCubeTool-v1"}
MISNAMED = replace(PULL_CUBE_TOOL, obj="no_such_actor")


# A task whose ManiSkill env declares another robot only (PushT-v1: SUPPORTED_ROBOTS =
# ["panda_stick"]): the suite loads, but building its scene is refused, naming the robots.
PUSH_T = TaskAdapter(
    env_id="PushT-v1",
    obj="tee",
    goal="goal_tee",
    instruction="push the grey T-shaped block onto the green T-shaped target",
    language_bank={
        "synonym": ("slide the grey T block onto the green T outline",),
        "reordered": ("onto the green T-shaped target, push the grey T-shaped block",),
        "verbose": ("move the grey block shaped like a T until it covers the green T target",),
        "indirect": ("the grey T-shaped block belongs on the green T-shaped target",),
        "terse": ("push the T",),
    },
    max_episode_steps=100,
)
