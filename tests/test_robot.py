"""The boxed wrist-camera Panda: the same robot as ManiSkill's, only the housing drawn cheaply."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from bench.sim.robot import boxed_urdf


@pytest.fixture(scope="module")
def original() -> Path:
    from mani_skill import PACKAGE_ASSET_DIR

    return Path(PACKAGE_ASSET_DIR) / "robots/panda/panda_v3.urdf"


def _blocks(text: str, tag: str) -> list[str]:
    return re.findall(rf"<{tag}>.*?</{tag}>", text, flags=re.S)


def test_only_the_housing_visual_changes(original: Path, tmp_path: Path) -> None:
    src, out = original.read_text(), boxed_urdf(original, tmp_path).read_text()
    assert "d415.stl" in src and "d415.stl" not in out
    strip = lambda t: re.sub(r'filename="[^"]*/', 'filename="', re.sub(r"\s+", "", t))  # noqa: E731
    # Every joint and every collision shape is the original's; one visual differs.
    assert [strip(b) for b in _blocks(out, "joint")] == [strip(b) for b in _blocks(src, "joint")]
    assert [strip(b) for b in _blocks(out, "collision")] == [
        strip(b) for b in _blocks(src, "collision")
    ]
    visual_src, visual_out = _blocks(src, "visual"), _blocks(out, "visual")
    assert len(visual_src) == len(visual_out)
    changed = [b for a, b in zip(visual_src, visual_out, strict=True) if strip(a) != strip(b)]
    assert len(changed) == 1 and '<box size="0.02005 0.099 0.023"/>' in changed[0]


def test_mesh_paths_are_absolute_and_exist(original: Path, tmp_path: Path) -> None:
    out = boxed_urdf(original, tmp_path)
    paths = re.findall(r'filename="([^"]+)"', out.read_text())
    assert paths and all(Path(p).is_absolute() and Path(p).exists() for p in paths)
    assert boxed_urdf(original, tmp_path) == out  # idempotent, same file


def test_suite_envs_use_the_boxed_robot(env_pool) -> None:
    agent = env_pool.get("PushCube-v1").base.agent
    assert agent.uid == "panda_wristcam"
    assert "panda_v3_box" in agent.urdf_path
