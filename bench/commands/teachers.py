"""`teacher-train`, `cache` and `diagnose`: the teachers, their field cache and the probes."""

from __future__ import annotations

import argparse

from bench.commands import add_progress_option, progress
from bench.core.devices import add_device_option
from bench.core.vocabulary import OFFLINE_TEACHERS

TEACHER_HELP = (
    "vjepa2, dinov2, vggt (published), jepa-mini, dino-mini, geom-mini (offline, on the demos), "
    "jepa-broad, dino-broad (offline, on a corpus: --corpus), pixels"
)
CORPUS_HELP = (
    "pretraining corpus of the broad teachers (jepa-broad, dino-broad): their weights are "
    "CORPUS/teachers/NAME/, pretrained there first when missing"
)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "teacher-train",
        help="train an offline teacher on a dataset's or a corpus's frames",
        description="Train jepa-mini, dino-mini or geom-mini on the demonstration frames of a "
        "dataset, or jepa-broad or dino-broad on a pretraining corpus (`perturbation-suite "
        "corpus`), and save model.safetensors + config.json (default DIR/teachers/NAME/; a broad "
        "teacher's config.json records the corpus's hash and recipe). Resumable: an interrupted "
        "run continues from its last training state.",
    )
    p.add_argument("name", choices=OFFLINE_TEACHERS, help="offline teacher")
    p.add_argument("--data", required=True, help="dataset directory (a corpus for *-broad)")
    p.add_argument(
        "--profile",
        default="quick",
        help="quick, mini or paper (docs/teachers.md: steps and network per profile)",
    )
    p.add_argument("--out", help="output directory (default DIR/teachers/NAME)")
    p.add_argument("--threads", type=int, help="torch CPU threads")
    add_device_option(p)
    add_progress_option(p)
    p.set_defaults(func=cmd_teacher_train)

    p = sub.add_parser(
        "cache",
        help="compute and cache a teacher's field for every episode",
        description="Compute the 128-position teacher field of every endpoint of every episode, "
        "z-scored with training-split statistics, under DIR/teacher_cache/TEACHER/. Returns at "
        "once when fresh; rebuilds when the dataset or the teacher changed; resumable.",
    )
    p.add_argument("--teacher", required=True, help=TEACHER_HELP)
    p.add_argument("--data", required=True, help="dataset directory")
    p.add_argument(
        "--profile",
        default="quick",
        help="profile at which a missing mini teacher is trained first",
    )
    p.add_argument(
        "--weights",
        help="weights directory (published teachers: else "
        "ARPS_<NAME>_WEIGHTS or the Hugging Face cache)",
    )
    p.add_argument("--corpus", help=CORPUS_HELP)
    add_device_option(p)
    p.add_argument("--batch-size", type=int, default=32, help="clips per forward pass")
    p.add_argument("--threads", type=int, help="torch CPU threads")
    add_progress_option(p)
    p.set_defaults(func=cmd_cache)

    p = sub.add_parser(
        "diagnose",
        help="the report's representation probes for teachers side by side",
        description="Action readability, future-change predictability, observed future "
        "increment and spatial concentration (ridge probes, the report's Section 3 protocol) "
        "for each teacher; writes diagnostics.csv, diagnostics.md and PNG plots. Teacher "
        "'none' is the pixels baseline. Missing caches are built first.",
    )
    p.add_argument("--teachers", required=True, help="comma-separated, e.g. jepa-mini,dino-mini")
    p.add_argument("--data", required=True, help="dataset directory")
    p.add_argument("--out", help="output directory (default DIR/diagnostics)")
    p.add_argument("--samples", type=int, default=2048, help="probe samples (protocol: 2048)")
    p.add_argument("--profile", default="quick", help="profile for missing mini teachers")
    p.add_argument("--corpus", help=CORPUS_HELP)
    p.add_argument(
        "--suite",
        help="suite whose camera, light and background levels the field invariance renders "
        "(default: the suite the dataset was collected on, from meta.json)",
    )
    p.add_argument(
        "--scenes",
        type=int,
        default=8,
        help="in-domain scenes per task of the field invariance (0: skip it)",
    )
    p.add_argument(
        "--warmup-steps",
        type=int,
        default=12,
        help="expert steps before the invariance's saved state (its clip covers the last 12)",
    )
    add_progress_option(p)
    p.set_defaults(func=cmd_diagnose)


def cmd_teacher_train(args: argparse.Namespace) -> int:
    from bench.teachers import train_teacher

    out = train_teacher(
        args.name,
        args.data,
        profile=args.profile,
        out=args.out,
        device=args.device,
        threads=args.threads,
        progress=progress(args),
    )
    print(out)
    return 0


def cmd_cache(args: argparse.Namespace) -> int:
    from bench.teachers import build_cache

    root = build_cache(
        args.teacher,
        args.data,
        args.profile,
        weights=args.weights,
        device=args.device,
        batch_size=args.batch_size,
        threads=args.threads,
        progress=progress(args),
        corpus=args.corpus,
    )
    print(root)
    return 0


def cmd_diagnose(args: argparse.Namespace) -> int:
    from bench.analysis.diagnostics import diagnose

    teachers = [t.strip() for t in args.teachers.split(",") if t.strip()]
    table = diagnose(teachers, args.data, args.out, samples=args.samples, profile=args.profile,
                     progress=progress(args), corpus=args.corpus, suite=args.suite,
                     scenes=args.scenes, warmup_steps=args.warmup_steps)  # fmt: skip
    shown = table[["teacher", "probe", "inputs", "r2_test", "lambda", "published_r2"]]
    print(shown.to_string(index=False, float_format=lambda v: f"{v:.4g}"))
    return 0
