"""`export`: demonstrations in another library's format (today LeRobot's LeRobotDataset)."""

from __future__ import annotations

import argparse

from bench.lerobot.features import DEFAULT_FPS


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "export",
        help="write demonstrations as a LeRobotDataset",
        description="Write the demonstrations of DATA (perturbation-suite collect) as a "
        "LeRobotDataset at OUT, in LeRobot 0.4's on-disk format (codebase v3.0): both cameras "
        "as observation.images.third_person / .wrist, proprio as observation.state, "
        "pd_ee_delta_pos actions (dx, dy, dz, gripper in [-1, 1]) as action, the instruction "
        "as the task. OUT is written whole or not at all. See docs/policies.md, LeRobot.",
    )
    p.add_argument("data", metavar="DATA", help="dataset directory (perturbation-suite collect)")
    p.add_argument("out", metavar="OUT", help="the LeRobotDataset's root directory (new)")
    p.add_argument("--format", required=True, choices=["lerobot"], help="the format to write")
    p.add_argument("--task", action="append", help="only this task's episodes (repeatable)")
    p.add_argument(
        "--split",
        choices=["all", "train", "val"],
        default="all",
        help="which of the dataset's episodes: all, or the training or validation split that "
        "`train` uses (every 10th episode of a task is validation; docs/data.md)",
    )
    p.add_argument(
        "--fps",
        type=int,
        default=DEFAULT_FPS,
        help=f"frames per second recorded in meta/info.json (default {DEFAULT_FPS}, ManiSkill3's "
        "control frequency; LeRobot turns its policies' time offsets into frames with it)",
    )
    p.add_argument("--overwrite", action="store_true", help="replace an existing OUT")
    p.set_defaults(func=cmd_export)


def cmd_export(args: argparse.Namespace) -> int:
    from bench.lerobot.export import export_lerobot

    report = export_lerobot(
        args.data,
        args.out,
        tasks=args.task,
        split=args.split,
        fps=args.fps,
        overwrite=args.overwrite,
    )
    print(report.summary())
    return 0
