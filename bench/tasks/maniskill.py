"""The built-in tasks: ManiSkill 3 tabletop tasks that need no asset download.

Each instruction names what the third-person camera shows (colours checked against renders of
every task). Each expert drives `pd_ee_delta_pos` from privileged state (`bench.tasks.experts`).
"""

from __future__ import annotations

import math

from bench.tasks.adapter import TaskAdapter, register
from bench.tasks.experts import (
    LiftPegExpert,
    PickExpert,
    PlaceSphereExpert,
    PokeExpert,
    PushExpert,
    PyramidExpert,
    StackExpert,
)


def bank(**styles: tuple[str, ...]) -> dict[str, tuple[str, ...]]:
    """A language bank: style -> rewrites."""
    return dict(styles)


PICK_CUBE = TaskAdapter(
    env_id="PickCube-v1",
    success_at_rest=True,
    obj="cube",
    goal="goal_site",
    goal_observed=True,
    instruction="pick up the red cube and lift it to the green target",
    language_bank=bank(
        synonym=(
            "grab the red block and raise it to the green marker",
            "take the red cube and lift it up to the green point",
        ),
        reordered=(
            "to the green target, lift the red cube after picking it up",
            "the red cube: pick it up and bring it to the green target",
        ),
        verbose=(
            "please carefully reach for the red cube on the table, grasp it and lift it until it "
            "reaches the green target",
            "move the gripper to the red cube, close it around the cube and carry the cube up to "
            "the green target",
        ),
        indirect=(
            "the red cube belongs where the green target is floating",
            "the green target is waiting for the red cube to be held there",
        ),
        terse=("red cube to green target", "lift red cube"),
    ),
    expert=PickExpert,
    max_episode_steps=80,
)

PUSH_CUBE = TaskAdapter(
    env_id="PushCube-v1",
    obj="obj",
    goal="goal_region",
    instruction="push the blue cube to the red and white target",
    language_bank=bank(
        synonym=(
            "shove the blue block to the red and white bullseye",
            "slide the blue cube onto the red and white target",
        ),
        reordered=(
            "to the red and white target, push the blue cube",
            "the red and white target is where you push the blue cube",
        ),
        verbose=(
            "please move the gripper behind the blue cube and push it forward along the table "
            "until it sits on the red and white target",
            "without lifting it, slide the blue cube over the table surface onto the red and "
            "white target",
        ),
        indirect=(
            "the blue cube should end up on the red and white target",
            "the red and white target looks empty without the blue cube on it",
        ),
        terse=("blue cube to target", "push blue cube"),
    ),
    expert=PushExpert,
    max_episode_steps=60,
)

PULL_CUBE = TaskAdapter(
    env_id="PullCube-v1",
    obj="obj",
    goal="goal_region",
    goal_observed=True,
    instruction="pull the blue cube back to the red and white target",
    language_bank=bank(
        synonym=(
            "drag the blue block back to the red and white bullseye",
            "draw the blue cube toward the red and white target",
        ),
        reordered=(
            "back to the red and white target, pull the blue cube",
            "the red and white target is where you pull the blue cube back to",
        ),
        verbose=(
            "please reach beyond the blue cube and pull it back along the table toward the robot "
            "until it is on the red and white target",
            "place the gripper on the far side of the blue cube and drag it back onto the red and "
            "white target",
        ),
        indirect=(
            "the blue cube should come back to rest on the red and white target",
            "the red and white target behind the blue cube needs the cube on it",
        ),
        terse=("pull blue cube", "blue cube back to target"),
    ),
    expert=PushExpert,
    max_episode_steps=60,
)

STACK_CUBE = TaskAdapter(
    env_id="StackCube-v1",
    success_at_rest=True,
    obj="cubeA",
    goal="cubeB",
    solid_goal=True,
    instruction="stack the red cube on top of the green cube",
    language_bank=bank(
        synonym=(
            "put the red block on top of the green block",
            "place the red cube onto the green cube",
        ),
        reordered=(
            "on top of the green cube, stack the red cube",
            "the green cube gets the red cube stacked on top",
        ),
        verbose=(
            "please pick up the red cube, carry it over the green cube and set it down gently on "
            "top of it",
            "grasp the red cube, lift it above the green cube and release it so that it rests on "
            "the green cube",
        ),
        indirect=(
            "the green cube should end up under the red cube",
            "a tower with the red cube above the green cube is wanted",
        ),
        terse=("red on green", "stack red cube"),
    ),
    expert=StackExpert,
    max_episode_steps=120,
)

PLACE_SPHERE = TaskAdapter(
    env_id="PlaceSphere-v1",
    success_at_rest=True,
    obj="obj",
    goal="bin",
    goal_observed=True,
    solid_goal=True,
    instruction="put the blue ball into the small white bin",
    language_bank=bank(
        synonym=(
            "drop the blue sphere into the little white tray",
            "place the blue ball in the small white box",
        ),
        reordered=(
            "into the small white bin, put the blue ball",
            "the small white bin is where the blue ball goes",
        ),
        verbose=(
            "please pick up the blue ball from the table, carry it over the small white bin and "
            "let go of it so that it rests inside",
            "grasp the blue ball, lift it above the small white bin, lower it in and open the "
            "gripper",
        ),
        indirect=(
            "the blue ball should end up resting inside the small white bin",
            "the small white bin is empty until the blue ball is in it",
        ),
        terse=("blue ball in bin", "ball into bin"),
    ),
    expert=PlaceSphereExpert,
    max_episode_steps=50,
)

STACK_PYRAMID = TaskAdapter(
    env_id="StackPyramid-v1",
    success_at_rest=True,
    obj="cubeA",
    goal="cubeB",
    others=("cubeC",),
    solid_goal=True,
    instruction="put the red cube next to the green cube and the blue cube on top of both",
    language_bank=bank(
        synonym=(
            "set the red block beside the green block, then rest the blue block across them",
            "place the red cube against the green cube and stack the blue cube over the pair",
        ),
        reordered=(
            "the blue cube goes on top of the red and green cubes, once the red cube is next to "
            "the green one",
            "on top of both, the blue cube; next to the green cube, the red cube",
        ),
        verbose=(
            "please pick up the red cube and set it down right beside the green cube, then pick "
            "up the blue cube and place it so that it rests on both of them",
            "first carry the red cube next to the green cube, then lift the blue cube and lower "
            "it onto the two cubes so that it bridges them",
        ),
        indirect=(
            "a small pyramid is wanted: red and green cubes side by side with the blue cube on top",
            "the blue cube should end up resting on the red and green cubes",
        ),
        terse=("build a pyramid", "red beside green, blue on top"),
    ),
    expert=PyramidExpert,
    max_episode_steps=150,
)

POKE_CUBE = TaskAdapter(
    env_id="PokeCube-v1",
    success_at_rest=True,
    obj="cube",
    goal="goal_region",
    others=("peg",),
    instruction="push the blue peg so that it pokes the red cube onto the red and white target",
    language_bank=bank(
        synonym=(
            "shove the blue stick so that it nudges the red block onto the red and white bullseye",
            "use the blue peg to push the red cube onto the red and white target",
        ),
        reordered=(
            "onto the red and white target, poke the red cube with the blue peg",
            "the red cube goes onto the red and white target, pushed by the blue peg",
        ),
        verbose=(
            "please line the blue peg up with the red cube, then push the peg forward so that its "
            "tip drives the cube onto the red and white target",
            "without touching the red cube yourself, slide the blue peg into it and keep going "
            "until the cube sits on the red and white target",
        ),
        indirect=(
            "the red cube should end up on the red and white target, moved by the blue peg",
            "the blue peg is the tool that gets the red cube onto the red and white target",
        ),
        terse=("poke red cube to target", "peg pushes cube"),
    ),
    expert=PokeExpert,
    workspace=((-0.25, 0.45), (-0.3, 0.3)),  # the cube and the target lie beyond the usual area
    max_episode_steps=60,
)

LIFT_PEG_UPRIGHT = TaskAdapter(
    env_id="LiftPegUpright-v1",
    obj="peg",
    goal=None,
    instruction="stand the red and blue peg upright on the table",
    language_bank=bank(
        synonym=(
            "set the red and blue stick up on its end",
            "make the red and blue peg stand up straight on the table",
        ),
        reordered=(
            "upright on the table, stand the red and blue peg",
            "on its end on the table is where the red and blue peg should stand",
        ),
        verbose=(
            "please grasp the red and blue peg lying on the table near one end and tip it up "
            "until it stands vertically on its other end",
            "lift one end of the red and blue peg and swing it over the other end so that the peg "
            "ends up standing upright on the table",
        ),
        indirect=(
            "the red and blue peg should not be lying flat on the table",
            "the red and blue peg looks better standing on its end",
        ),
        terse=("peg upright", "stand the peg up"),
    ),
    expert=LiftPegExpert,
    # The end-effector position controller keeps the hand's orientation; a quarter turn of the
    # last joint makes the fingers close across the peg (which lies along x) instead of along it.
    joint_offsets=((6, math.pi / 2),),
    max_episode_steps=80,
)

BUILTIN = (
    PICK_CUBE,
    PUSH_CUBE,
    PULL_CUBE,
    STACK_CUBE,
    PLACE_SPHERE,
    STACK_PYRAMID,
    POKE_CUBE,
    LIFT_PEG_UPRIGHT,
)
for _adapter in BUILTIN:
    register(_adapter)
