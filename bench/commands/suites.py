"""`list`, `show` and `render`: look at a suite's variants."""

from __future__ import annotations

import argparse
import json

from bench.core.errors import UserError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "list",
        help="list a suite's variants",
        description="List the variants of a suite with their category and level.",
    )
    p.add_argument("suite", help="suite YAML file")
    p.add_argument("--task", help="only this task")
    p.add_argument("--category", help="only this category (or in_domain)")
    p.add_argument("--json", action="store_true", help="one JSON object per variant")
    p.set_defaults(func=cmd_list)

    p = sub.add_parser(
        "show",
        help="resolved parameters of one variant",
        description="Print a variant's resolved parameters, seed and instruction.",
    )
    p.add_argument("suite", help="suite YAML file")
    p.add_argument("variant_id", help="e.g. PickCube-v1/camera/L3/000")
    p.set_defaults(func=cmd_show)

    p = sub.add_parser(
        "render",
        help="render a variant beside its clean twin",
        description="Render clean and perturbed scenes (same seed), both cameras, "
        "side by side into one PNG.",
    )
    p.add_argument("suite", help="suite YAML file")
    p.add_argument("variant_id", help="e.g. PickCube-v1/light/L3/000")
    p.add_argument("-o", "--out", required=True, help="output PNG path")
    p.add_argument("--scale", type=int, default=3, help="pixel upscaling factor")
    p.set_defaults(func=cmd_render)
    register_describe(sub)


def _variant(suite_path: str, variant_id: str):  # noqa: ANN202
    from bench.suite import load_suite

    suite = load_suite(suite_path)
    try:
        return suite, suite.variant(variant_id)
    except KeyError as err:
        raise UserError(str(err.args[0])) from None


def cmd_list(args: argparse.Namespace) -> int:
    from bench.suite import load_suite

    suite = load_suite(args.suite)
    try:
        variants = suite.all_variants(args.task, args.category)
    except KeyError as err:
        raise UserError(str(err.args[0])) from None
    if args.json:
        for v in variants:
            print(json.dumps(v.to_dict()))
        return 0
    for v in variants:
        print(f"{v.id}\t{v.category}\tL{v.level}\tseed={v.seed}")
    counts: dict[str, int] = {}
    for v in variants:
        counts[v.category] = counts.get(v.category, 0) + 1
    summary = ", ".join(f"{c}: {n}" for c, n in counts.items())
    print(f"# {len(variants)} variants ({summary})")
    return 0


def cmd_show(args: argparse.Namespace) -> int:
    _, v = _variant(args.suite, args.variant_id)
    print(json.dumps(v.to_dict(), indent=2))
    return 0


def cmd_render(args: argparse.Namespace) -> int:
    from bench.sim.preview import render_side_by_side

    suite, v = _variant(args.suite, args.variant_id)
    path = render_side_by_side(suite, v, args.out, scale=args.scale)
    print(f"wrote {path}")
    return 0


def register_describe(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "describe",
        help="Markdown table of a suite's levels",
        description="Print every perturbation parameter, its allowed range and its "
        "value at each level of the suite, as Markdown.",
    )
    p.add_argument("suite", help="suite YAML file")
    p.set_defaults(func=cmd_describe)


def cmd_describe(args: argparse.Namespace) -> int:
    from bench.suite import describe_levels

    print(describe_levels(args.suite))
    return 0
