"""A task adapter for ManiSkill's RollBall-v1, which arps-bench does not build in
(examples/custom_task/README.md): the suite `suite.yaml` beside this file names it by import path,
`adapter: examples.custom_task.roll_ball:ROLL_BALL`, and every perturbation category then works
on it. RollBall-v1 supports the Panda (`SUPPORTED_ROBOTS = ["panda"]`), so the suites' robot, the
Panda with its wrist camera, runs it. It has no scripted expert: it is evaluated, not collected.
"""

from __future__ import annotations

from bench.tasks import TaskAdapter

ROLL_BALL = TaskAdapter(
    env_id="RollBall-v1",
    obj="ball",  # the blue ball the layout category displaces
    goal="goal_region",  # the red and white target at the far end of the table
    others=(),
    solid_goal=False,  # the target has no collision shape
    table_scene="table_scene",  # its TableSceneBuilder: the background category retextures it
    instruction="roll the blue ball to the red and white target",
    language_bank={
        "synonym": ("push the blue sphere so it rolls onto the red and white bullseye",),
        "reordered": ("to the red and white target, roll the blue ball",),
        "verbose": (
            "give the blue ball on the table a push so that it rolls all the way to the red and "
            "white target at the far end",
        ),
        "indirect": ("the red and white target at the end of the table wants the blue ball",),
        "terse": ("roll ball to target",),
    },
    max_episode_steps=80,
    workspace=((-0.4, 0.2), (-0.6, 0.4)),  # distractors between the ball and the target
)
