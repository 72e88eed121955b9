"""Ablation grid schema: the shipped grid, its expansion into rows and every validation error."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from bench.core.errors import ConfigError, UserError
from bench.orchestrate.grid import load_grid

REPO = Path(__file__).resolve().parents[1]
ARPS_GRID = REPO / "suites" / "ablations" / "arps.yaml"
REPORT_ROWS = ["default", "teacher_none", "teacher_dino-mini", "teacher_geom-mini", "states_16",
               "states_64", "states_128", "layer_1", "layer_last", "present_only",
               "near_future_only", "delta_only", "absolute_only", "detach_video", "no_video_loss",
               "jepa_dense", "fast_wam", "conv_bc", "blind", "oracle"]  # fmt: skip

BASE = """
suite: suites/quick.yaml
demos: {episodes_per_task: {quick: 2}}
defaults: {interface: arps, teacher: jepa-mini, num_state_tokens: 32}
"""


def grid_file(tmp_path: Path, body: str, base: str = BASE) -> Path:
    path = tmp_path / "grid.yaml"
    path.write_text(textwrap.dedent(base) + textwrap.dedent(body))
    return path


def test_shipped_grid_has_the_report_rows_one_change_each() -> None:
    grid = load_grid(ARPS_GRID)
    rows = {r.name: r for r in grid.rows()}
    assert list(rows) == REPORT_ROWS
    assert grid.defaults["teacher"] == "jepa-mini" and grid.profile == "quick"
    assert rows["default"].overrides == {} and rows["default"].axis == "default"
    assert rows["states_16"].config == {**grid.defaults, "num_state_tokens": 16}
    assert rows["layer_last"].report_row == "layer_30"
    assert rows["teacher_dino-mini"].report_row == "teacher_dinov2"
    assert (
        rows["fast_wam"].axis == "baseline" and rows["fast_wam"].config["interface"] == "fast_wam"
    )
    assert rows["oracle"].axis == "reference" and rows["oracle"].policy == "expert"
    assert rows["conv_bc"].config["architecture"] == "conv_bc" and rows["conv_bc"].trained
    assert rows["blind"].config["blind"] is True and rows["blind"].axis == "reference"
    assert grid.train_overrides("paper") == {}
    quick = [r.name for r in grid.selected_rows("quick")]  # the embedded default's rows
    assert {"default", "conv_bc", "blind", "oracle"} <= set(quick)
    assert len(quick) < len(rows) and [r.name for r in grid.selected_rows("mini")] == REPORT_ROWS
    assert not rows["oracle"].trained and rows["oracle"].config == {}
    for name, row in rows.items():  # each axis variant changes exactly one switch
        if row.axis not in ("default", "baseline", "reference"):
            assert len(row.overrides) == 1, name
    assert grid.seeds_for("quick") == (0, 1, 2) and grid.seeds_for("paper") == (0, 1, 2)
    assert len(grid.seeds_for("mini")) >= 2  # a claim about a row rests on seeds
    assert grid.episodes_per_task("quick") >= 1


def test_rows_per_profile_and_only(tmp_path: Path) -> None:
    body = """
    axes:
      state_capacity:
        - {name: states_16, num_state_tokens: 16}
        - {name: states_64, num_state_tokens: 64}
    baselines: [{name: oracle, axis: reference, policy: expert}]
    rows: {quick: [default, reference]}
    """
    grid = load_grid(grid_file(tmp_path, body))
    names = lambda rows: [r.name for r in rows]  # noqa: E731
    assert names(grid.selected_rows("quick")) == ["default", "oracle"]  # by row and by axis
    assert names(grid.selected_rows("mini")) == ["default", "states_16", "states_64", "oracle"]
    assert names(grid.selected_rows("quick", ("state_capacity",))) == ["states_16", "states_64"]
    assert len(grid.selected_rows("quick", ("all",))) == 4
    with pytest.raises(UserError, match="--only nope: no such row or axis"):
        grid.selected_rows("quick", ("nope",))
    bad = grid_file(tmp_path, body.replace("[default, reference]", "[default, states_32]"))
    with pytest.raises(ConfigError, match=r"rows\.quick.*states_32"):
        load_grid(bad)


def test_parsing_imports_neither_torch_nor_the_simulator() -> None:
    code = (
        "import sys; from bench.orchestrate.grid import load_grid; "
        f"g = load_grid({str(ARPS_GRID)!r}); g.rows(); "
        "bad = [m for m in ('torch', 'mani_skill', 'sapien') if m in sys.modules]; "
        "assert not bad, bad"
    )
    subprocess.run([sys.executable, "-c", code], check=True, cwd=REPO)


def test_products_combine_axes(tmp_path: Path) -> None:
    path = grid_file(tmp_path, """
        axes:
          teacher: [{name: t_none, teacher: none}, {name: t_dino, teacher: dino-mini}]
          capacity: [{name: m16, num_state_tokens: 16}]
        products: [[teacher, capacity]]
    """)  # fmt: skip
    rows = {r.name: r for r in load_grid(path).rows()}
    assert rows["t_dino+m16"].config["teacher"] == "dino-mini"
    assert rows["t_dino+m16"].config["num_state_tokens"] == 16
    assert rows["t_none+m16"].axis == "teacher+capacity"
    assert len(rows) == 1 + 3 + 2


@pytest.mark.parametrize(
    ("body", "field", "expected"),
    [
        (
            "axes:\n  state_capacity:\n    - {name: states_16, num_state_tokens: 16}\n"
            "    - {name: states_64, num_state_tokens: many}\n",
            "axes.state_capacity[1].num_state_tokens",
            "an integer",
        ),
        (
            "axes:\n  teacher:\n    - {name: t, teachr: none}\n",
            "axes.teacher[0].teachr",
            "a known key",
        ),
        (
            "axes:\n  teacher:\n    - {name: t, teacher: clip}\n",
            "axes.teacher[0].teacher",
            "one of none",
        ),
        (
            "axes:\n  layer:\n    - {name: l, extract_layer: middle}\n",
            "axes.layer[0].extract_layer",
            "first, mid, last",
        ),
        (
            "axes:\n  layer:\n    - {name: l, extract_layer: 0}\n",
            "axes.layer[0].extract_layer",
            "a layer number",
        ),
        (
            "axes:\n  g:\n    - {name: d, detach_predictor_input: 1}\n",
            "axes.g[0].detach_predictor_input",
            "true or false",
        ),
        (
            "axes:\n  o:\n    - {name: n, video_loss_weight: -1}\n",
            "axes.o[0].video_loss_weight",
            "a number in [0.0",
        ),
        ("axes:\n  t:\n    - {teacher: none}\n", "axes.t[0].name", "a row name"),
        ("axes:\n  t:\n    - {name: has space, teacher: none}\n", "axes.t[0].name", "no spaces"),
        ("axes:\n  t:\n    - {name: t}\n", "axes.t[0]", "at least one switch"),
        ("axes:\n  t:\n    - {name: default, teacher: none}\n", "axes.t[0].name", "unique row"),
        (
            "axes:\n  t: [{name: a, teacher: none}, {name: a, teacher: dino-mini}]\n",
            "axes.t[1].name",
            "unique row name ('a' is also used at axes.t[0])",
        ),
        (
            "axes: {}\nbaselines:\n  - {name: o, policy: expert, teacher: none}\n",
            "baselines[0].teacher",
            "no training switches",
        ),
        (
            "axes: {}\nbaselines:\n  - {name: o, policy: scripted}\n",
            "baselines[0].policy",
            "one of expert, random",
        ),
        (
            "axes:\n  a: [{name: x, teacher: none}]\nproducts: [[a]]\n",
            "products[0]",
            "a list of at least 2",
        ),
        (
            "axes:\n  a: [{name: x, teacher: none}]\nproducts: [[a, b]]\n",
            "products[0][1]",
            "one of the axes",
        ),
        (
            "axes:\n  a: [{name: x, teacher: none}]\n  b: [{name: y, teacher: dino-mini}]\n"
            "products: [[a, b]]\n",
            "products[0]",
            "both set teacher",
        ),
        ("axes: {}\nseeds: [0, 0]\n", "seeds", "distinct seeds"),
        ("axes: {}\nseeds: {quick: [-1]}\n", "seeds.quick[0]", "an integer in [0"),
        ("axes: {}\neval: {categories: [camera, weather]}\n", "eval.categories[1]", "one of"),
        (
            "axes:\n  init: [{name: z, action_out_init: small}]\n",
            "axes.init[0].action_out_init",
            "one of default, zero",
        ),
        ("axes: {}\neval: {worker: 2}\n", "eval.worker", "no unknown key"),
        ("axes: {}\neval: {replan: 0}\n", "eval.replan", "an integer in [1, 32]"),
        ("axes: {}\ntypo: 1\n", "typo", "no unknown key"),
        ("axes: {}\ntrain: {quick: {steps: 0}}\n", "train.quick.steps", "an integer in [1"),
        ("axes: {}\ntrain: {quick: {width: 8}}\n", "train.quick.width", "no unknown key"),
        ("axes: {}\ntrain: {quick: {ema: 2}}\n", "train.quick.ema", "true or false"),
        ("axes: {}\ntrain: {quick: {precision: fp16}}\n", "train.quick.precision", "fp32, bf16"),
    ],
)
def test_invalid_grids_name_file_and_field(
    tmp_path: Path, body: str, field: str, expected: str
) -> None:
    path = grid_file(tmp_path, body)
    with pytest.raises(ConfigError) as err:
        load_grid(path)
    assert err.value.file == str(path)
    assert err.value.field == field
    assert expected in err.value.expected


def test_invalid_defaults_and_demos(tmp_path: Path) -> None:
    base = "suite: s.yaml\naxes: {}\n"
    cases = [
        ("demos: {episodes_per_task: {quick: 2}}\ndefaults: {seed: 3}\n", "defaults.seed"),
        ("demos: {episodes_per_task: {quick: 2}}\ndefaults: {num_state_tokens: 0}\n",
         "defaults.num_state_tokens"),
        ("demos: {episodes_per_task: {quick: 0}}\ndefaults: {}\n", "demos.episodes_per_task.quick"),
        ("demos: {episodes: 3}\ndefaults: {}\n", "demos.episodes"),
        ("defaults: {}\n", "demos"),
    ]  # fmt: skip
    for body, field in cases:
        with pytest.raises(ConfigError) as err:
            load_grid(grid_file(tmp_path, body, base=base))
        assert err.value.field == field, body


def test_profile_without_demo_count_or_seeds_is_a_clear_error(tmp_path: Path) -> None:
    grid = load_grid(grid_file(tmp_path, "axes: {}\nseeds: {quick: [0]}\n"))
    with pytest.raises(ConfigError, match="demos.episodes_per_task: expected an entry for"):
        grid.episodes_per_task("paper")
    with pytest.raises(ConfigError, match="seeds: expected an entry for profile 'paper'"):
        grid.seeds_for("paper")


def test_yaml_syntax_error_names_the_line(tmp_path: Path) -> None:
    path = tmp_path / "grid.yaml"
    path.write_text("axes: [unclosed\n")
    with pytest.raises(ConfigError, match="line"):
        load_grid(path)


def test_shipped_mini_robustness_grid_asks_the_robustness_question() -> None:
    """The four families on the mini recipe and data that met the in-domain bar, with seeds,
    evaluated on >= 70 perturbed variants with clean twins and >= 50 in-domain episodes per
    task."""
    from bench.suite import load_suite

    grid = load_grid(REPO / "suites" / "ablations" / "mini_robustness.yaml")
    rows = {r.name: r for r in grid.selected_rows("mini")}
    assert set(rows) >= {"default", "fast_wam", "conv_bc", "blind"}
    assert rows["default"].config["interface"] == "arps"
    assert rows["fast_wam"].config["interface"] == "fast_wam"
    assert rows["blind"].config["blind"] is True
    assert grid.profile == "mini" and len(grid.seeds_for("mini")) >= 2
    assert grid.episodes_per_task("mini") == 300
    assert grid.eval.replan == 4 and grid.eval.clean_arm and grid.eval.categories is None
    assert grid.suite is not None
    suite = load_suite(REPO / grid.suite if not grid.suite.is_absolute() else grid.suite)
    assert set(suite.tasks) == {"PickCube-v1", "PushCube-v1"}
    assert suite.in_domain_episodes >= 50 and len(suite.categories) == 7
    assert all(len(c.levels) >= 2 for c in suite.categories.values())
    for task in suite.tasks:
        assert len([v for v in suite.variants() if v.task == task]) >= 70


def test_shipped_seed_lever_grid_compares_spreads_over_five_seeds() -> None:
    """Each lever differs from the ARPS default in one switch; five seeds per row at `quick`,
    the same in-domain episodes, conv BC as the reference spread."""
    grid = load_grid(REPO / "suites" / "ablations" / "seed_levers.yaml")
    rows = {r.name: r for r in grid.selected_rows("quick")}
    assert grid.profile == "quick" and len(grid.seeds_for("quick")) >= 5
    assert grid.eval.categories == ("in_domain",) and not grid.eval.clean_arm
    assert rows["zero_out"].config == {**rows["default"].config, "action_out_init": "zero"}
    assert rows["conv_bc"].config["architecture"] == "conv_bc"
    levers = [r for r in rows.values() if r.axis == "recipe"]
    assert levers and all(1 <= len(r.overrides) <= 2 for r in levers)


def test_a_row_sets_its_own_schedule(tmp_path: Path) -> None:
    """`steps` and `batch_size` are row switches (the seed levers' batch-against-steps rows):
    the resolved training config of the row has them in place of the recipe its defaults pin
    (16 x 1,400, the profile the levers were measured against) and of the profile's, the other
    rows keep the defaults', and a grid-wide `train:` entry may not set them as well."""
    from bench.orchestrate.runners import HarnessBackend
    from bench.training.profiles import load_profile

    grid = load_grid(REPO / "suites" / "ablations" / "seed_levers.yaml")
    rows = {r.name: r for r in grid.selected_rows("quick")}
    backend, quick = HarnessBackend(), load_profile("quick")["train"]
    resolved = {name: backend.resolve_train("quick", {**rows[name].config, "seed": 0})[0]
                for name in ("default", "conv_bc", "batch_32", "steps_2800")}  # fmt: skip
    for name in ("default", "conv_bc"):
        assert (resolved[name]["steps"], resolved[name]["batch_size"]) == (1400, 16)
    assert (resolved["batch_32"]["steps"], resolved["batch_32"]["batch_size"]) == (700, 32)
    assert resolved["batch_32"]["steps"] * 32 == 1400 * 16
    # The profile adopted the steps_2800 recipe.
    assert (resolved["steps_2800"]["steps"], resolved["steps_2800"]["batch_size"]) == (
        quick["steps"], quick["batch_size"])  # fmt: skip
    body = "axes: {s: [{name: long, steps: 2800}]}\ntrain: {quick: {steps: 500}}\n"
    with pytest.raises(ConfigError, match=r"train\.quick\.steps: .*'long'"):
        load_grid(grid_file(tmp_path, body))
    with pytest.raises(ConfigError, match="steps"):
        load_grid(grid_file(tmp_path, "axes: {s: [{name: none, steps: 0}]}\n"))


def test_a_grid_may_train_every_row_in_bf16(tmp_path: Path) -> None:
    grid = load_grid(grid_file(tmp_path, "axes: {}\ntrain: {quick: {precision: bf16}}\n"))
    assert grid.train_overrides("quick") == {"precision": "bf16"}


def test_colour_jitter_rows_differ_from_their_plain_twins_in_that_switch_alone(
    tmp_path: Path,
) -> None:
    """The robustness grid's `augmentation` rows are the three image families trained with colour
    jitter: the same demonstrations, teacher, seeds and evaluation episodes as their plain twins,
    and only their training jobs (and so their evaluations) differ."""
    from test_orchestration_fakes import FakeBackend

    from bench.orchestrate.jobs import Layout, PlanSettings, build_graph

    grid = load_grid(REPO / "suites" / "ablations" / "mini_robustness.yaml")
    rows = {r.name: r for r in grid.selected_rows("mini")}
    twins = {"color_jitter": "default", "fast_wam_color": "fast_wam", "conv_bc_color": "conv_bc"}
    assert set(rows) == set(twins) | set(twins.values()) | {"blind"}
    for colour, plain in twins.items():
        assert rows[colour].axis == "augmentation"
        assert rows[colour].config == {**rows[plain].config, "augment_color": 0.5}
    layout = Layout(tmp_path / "runs", tmp_path / "results")
    graph = build_graph(
        PlanSettings(grid, "mini", REPO / grid.suite, layout),
        FakeBackend(log=str(tmp_path / "exec.log")),
    )
    jobs = {job.slot: job for job in graph.jobs.values()}
    for colour, plain in twins.items():
        for seed in grid.seeds_for("mini"):
            a, b = jobs[f"train/{colour}/s{seed}"], jobs[f"train/{plain}/s{seed}"]
            assert a.key != b.key and a.deps == b.deps  # same demonstrations and teacher cache
            assert a.params["switches"] == {**b.params["switches"], "augment_color": 0.5}


def test_a_field_set_by_a_row_and_grid_wide_is_refused(tmp_path: Path) -> None:
    body = "axes: {aug: [{name: jit, augment_color: 0.5}]}\ntrain: {quick: {augment_color: 0.2}}\n"
    path = grid_file(tmp_path, body)
    with pytest.raises(ConfigError, match=r"train\.quick\.augment_color: .*'jit'"):
        load_grid(path)
