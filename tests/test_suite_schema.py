"""Suite parsing, validation errors and deterministic variant enumeration (no simulator)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from bench.core.errors import ConfigError
from bench.core.vocabulary import CATEGORIES
from bench.suite import load_suite

ROOT = Path(__file__).resolve().parents[1]
QUICK = ROOT / "suites" / "quick.yaml"
FULL = ROOT / "suites" / "maniskill_plus.yaml"


def write_variant(tmp_path: Path, edit) -> Path:
    raw = yaml.safe_load(QUICK.read_text())
    edit(raw)
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(raw))
    return path


def test_shipped_suites_parse_and_cover_all_categories() -> None:
    full = load_suite(FULL)
    assert set(full.tasks) >= {"PickCube-v1", "PushCube-v1", "PullCube-v1", "StackCube-v1"}
    assert tuple(full.categories) == CATEGORIES
    assert all(len(c.levels) == 5 for c in full.categories.values())
    assert len(full.variants()) == 4 * 7 * 5 * 10
    quick = load_suite(QUICK)
    assert all(len(c.levels) == 1 for c in quick.categories.values())
    assert 0 < len(quick.variants()) <= 30


def test_enumeration_is_stable_and_ids_are_unique() -> None:
    a, b = load_suite(FULL).all_variants(), load_suite(FULL).all_variants()
    assert [v.to_dict() for v in a] == [v.to_dict() for v in b]
    ids = [v.id for v in a]
    assert len(set(ids)) == len(ids)
    v = load_suite(FULL).variant("PushCube-v1/camera/L3/007")
    assert (v.task, v.category, v.level, v.index) == ("PushCube-v1", "camera", 3, 7)
    assert load_suite(FULL).category_map()["PushCube-v1/camera/L3/007"] == ("camera", 3)


def test_seeds_do_not_depend_on_how_many_variants_exist(tmp_path: Path) -> None:
    more = write_variant(tmp_path, lambda r: r["categories"]["camera"].update(variants_per_level=3))
    before = {v.id: v.seed for v in load_suite(QUICK).variants()}
    after = {v.id: v.seed for v in load_suite(more).variants()}
    assert all(after[k] == s for k, s in before.items())


def test_instructions_carry_no_variant_tokens() -> None:
    suite = load_suite(FULL)
    for v in suite.all_variants():
        text = v.instruction.lower()
        assert v.instruction and "/" not in text and "l3" not in text and "variant" not in text
        if v.category == "language":
            assert v.instruction != suite.tasks[v.task].instruction
            assert v.instruction in suite.tasks[v.task].language_bank[v.params["style"]]
        else:
            assert v.instruction == suite.tasks[v.task].instruction


def test_level_severity_grows() -> None:
    cats = load_suite(FULL).categories
    offsets = [lv.params["joint_offset_norm"] for lv in cats["robot"].levels]
    assert offsets == sorted(offsets) and offsets[0] == 0.1 and offsets[-1] == 0.5
    assert [lv.params["severity"] for lv in cats["noise"].levels] == [1, 2, 3, 4, 5]


BAD_INPUTS = [
    (lambda r: r.update(colour="red"), "colour", "no unknown key"),
    (
        lambda r: r["categories"]["camera"]["levels"][0].update(azimuth_deg="far"),
        "categories.camera.levels[0].azimuth_deg",
        "a number",
    ),
    (
        lambda r: r["categories"]["camera"]["levels"][0].update(azimuth_deg=400),
        "categories.camera.levels[0].azimuth_deg",
        "in [0, 90]",
    ),
    (
        lambda r: r["tasks"].update({"OpenDoor-v9": r["tasks"]["PickCube-v1"]}),
        "tasks.OpenDoor-v9",
        "a registered task (PickCube-v1, PushCube-v1",
    ),
    (
        lambda r: r["categories"].update(weather={"levels": [{"rain": 1}]}),
        "categories.weather",
        "no unknown key",
    ),
    (lambda r: r["categories"]["light"].update(levels=[]), "categories.light.levels", "at least 1"),
    (
        lambda r: r["categories"]["noise"]["levels"][0].update(severity=9),
        "categories.noise.levels[0].severity",
        "integer in [1, 5]",
    ),
    (
        lambda r: r["categories"]["noise"]["levels"][0].update(kinds=["snow"]),
        "categories.noise.levels[0].kinds[0]",
        "one of",
    ),
    (
        lambda r: r["categories"]["robot"]["levels"][0].pop("joint_offset_norm"),
        "categories.robot.levels[0]",
        "at least one parameter",
    ),
    (lambda r: r["in_domain"].update(episodes="ten"), "in_domain.episodes", "an integer"),
    (
        lambda r: r["tasks"]["PickCube-v1"]["language_bank"].pop("verbose"),
        "tasks.PickCube-v1.language_bank.verbose",
        "a bank of rewrites",
    ),
    (lambda r: r.pop("cameras"), "cameras", "required key"),
    (lambda r: r["cameras"]["wrist"].update(width=True), "cameras.wrist.width", "an integer"),
]


@pytest.mark.parametrize("edit,field,expected", BAD_INPUTS)
def test_bad_input_names_file_field_and_expectation(tmp_path, edit, field, expected) -> None:
    path = write_variant(tmp_path, edit)
    with pytest.raises(ConfigError) as info:
        load_suite(path)
    err = info.value
    assert err.file == str(path) and err.field == field, str(err)
    assert expected in err.expected, str(err)


def test_yaml_syntax_error_and_missing_file(tmp_path: Path) -> None:
    broken = tmp_path / "broken.yaml"
    broken.write_text("name: [unclosed\n")
    with pytest.raises(ConfigError, match="valid YAML"):
        load_suite(broken)
    with pytest.raises(ConfigError, match="existing YAML file"):
        load_suite(tmp_path / "absent.yaml")


def test_cli_exits_2_without_traceback(tmp_path: Path) -> None:
    path = write_variant(
        tmp_path, lambda r: r["categories"]["camera"]["levels"][0].update(azimuth_deg=-5)
    )
    proc = subprocess.run(
        [sys.executable, "-m", "bench.cli", "list", str(path)],
        capture_output=True,
        text=True,
        cwd=ROOT,
    )
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert "categories.camera.levels[0].azimuth_deg" in proc.stderr


def test_cli_list_counts_and_json() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "bench.cli", "list", str(QUICK), "--category", "noise", "--json"],
        capture_output=True,
        text=True,
        cwd=ROOT,
    )
    assert proc.returncode == 0, proc.stderr
    lines = [yaml.safe_load(line) for line in proc.stdout.splitlines()]
    assert len(lines) == 2 and all(v["category"] == "noise" for v in lines)


def test_parsing_imports_neither_torch_nor_the_simulator() -> None:
    code = (
        "import sys; from bench.suite import load_suite; load_suite(sys.argv[1]); "
        "bad = [m for m in ('torch', 'mani_skill', 'sapien') if m in sys.modules]; "
        "print(bad); sys.exit(1 if bad else 0)"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code, str(FULL)], capture_output=True, text=True, cwd=ROOT
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_light_fill_defaults_to_half_the_key_and_reaches_the_scene() -> None:
    """The overhead fill light is a level parameter; its default (0.5 of the key light) keeps
    every existing light level as it was, and the clean scene's full fill is `fill: 1`."""
    from bench.sim.perturb.scene import apply_lighting
    from bench.suite import RESOLVERS

    rng = np.random.default_rng(0)
    base = RESOLVERS["light"]({"intensity": 2.0}, rng, 0)
    assert base["fill"] == 0.5
    full = RESOLVERS["light"]({"intensity": 2.0, "fill": 1.0}, np.random.default_rng(0), 0)

    class Scene:
        def __init__(self) -> None:
            self.lights: list[tuple[list[float], list[float]]] = []

        def set_ambient_light(self, color: list[float]) -> None:
            self.ambient = color

        def add_directional_light(self, direction, color, **_: object) -> None:
            self.lights.append((list(direction), list(color)))

    for params, share in ((base, 0.5), (full, 1.0)):
        scene = Scene()
        apply_lighting(scene, params)
        (_, key), (fill_dir, fill) = scene.lights
        assert fill_dir == [0, 0, -1] and np.allclose(fill, share * np.asarray(key))
