"""Not-found errors name the valid choices, or the nearest ones where there are many: a typo in
a task, a category, a variant id, a suite file or a `--set` key names its fix (exit status 2, no
traceback)."""

from __future__ import annotations

import pytest

from bench.cli import main
from bench.core.errors import choices_hint

NOT_FOUND = [
    (
        ["eval", "suites/quick.yaml", "--policy", "expert", "--task", "PickCube-v2"],
        "task 'PickCube-v2' is not in suite suites/quick.yaml (did you mean 'PickCube-v1'? "
        "valid: PickCube-v1, PushCube-v1)",
    ),
    (
        ["list", "suites/quick.yaml", "--task", "Pick"],
        "task 'Pick' is not in suite quick (valid: PickCube-v1, PushCube-v1)",
    ),
    (
        ["show", "suites/quick.yaml", "PickCube-v1/camera/L2/000"],
        "variant 'PickCube-v1/camera/L2/000' is not in suite quick (suites/quick.yaml) (nearest: "
        "PickCube-v1/camera/L3/000",
    ),
    (
        ["list", "suites/quik.yaml"],
        "suites/quik.yaml: expected an existing YAML file (did you mean 'quick.yaml'? YAML files "
        "in suites: ",
    ),
    (["list", "nowhere/quick.yaml"], "expected an existing YAML file (no directory nowhere)"),
    (
        ["eval", "suites/quick.yaml", "--policy", "random", "--category", "camra"],
        "unknown category 'camra' (did you mean 'camera'? valid: background, camera, in_domain, "
        "language, layout, light, noise, robot)",
    ),
    (
        ["eval", "suites/quick_push.yaml", "--policy", "random", "--category", "in-domain"],
        "unknown category 'in-domain' (did you mean 'in_domain'? valid: ",
    ),
    (
        ["train", "--data", "DIR", "--out", "CKPT", "--set", "num_state_token=4"],
        "--set: num_state_token: unknown key (nearest: num_state_tokens; ",
    ),
    (
        ["train", "--data", "DIR", "--out", "CKPT", "--set", "model.widht=4"],
        "--set: model.widht: unknown key (nearest: width; ",
    ),
]


@pytest.mark.parametrize(("argv", "message"), NOT_FOUND, ids=[a[0] + "-" + a[-1] for a, _ in
                                                             NOT_FOUND])  # fmt: skip
def test_a_name_not_found_names_the_choices(argv: list[str], message: str, capsys) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and message in err, err


def test_many_choices_give_the_nearest_or_say_none_is_near() -> None:
    many = [f"variant_{i:03d}" for i in range(40)]
    hint = choices_hint("variant_0007", many)
    assert hint.startswith(" (nearest: variant_007, ") and hint.endswith("; 40 in all)")
    assert hint.count(",") == 2  # three names: the nearest, not all 40
    assert choices_hint("zzz", many) == " (none is near it among 40)"
    assert choices_hint("c", ["a", "b2"]) == " (valid: a, b2)"
    assert choices_hint("b", ["a", "b2"]) == " (did you mean 'b2'? valid: a, b2)"
