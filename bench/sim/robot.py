"""The robot every suite uses: ManiSkill's Panda with its wrist camera, drawn cheaply.

ManiSkill's `panda_wristcam` mounts the hand camera on a RealSense D415 whose visual mesh is a
21 MB STL (about 425,000 triangles). On a CPU rasteriser (Mesa lavapipe) every camera that sees
the arm pays for those triangles: a 64 x 64 third-person image took 130 ms with it and 49 ms
without. `boxed_wristcam_agent()` is the same robot, the same joints, collision shapes and camera
mount; only the housing's *visual* is its collision box (same size, same material), which is
what the housing looks like at the suites' resolutions anyway.
"""

from __future__ import annotations

import hashlib
import os
import re
import tempfile
from collections.abc import Sequence
from functools import cache
from pathlib import Path
from typing import Any

ROBOT_UID = "panda_wristcam"
ROBOT_FAMILY = (ROBOT_UID, "panda")
"""The robot uids under which a ManiSkill task's `SUPPORTED_ROBOTS` admits the suites' robot:
itself, or the plain Panda (the same arm; the wrist camera adds a sensor, nothing the task's scene
or success depends on)."""
_HOUSING_MESH = re.compile(
    r'<origin rpy="[^"]*" xyz="[^"]*"/>\s*<geometry>\s*'
    r'<mesh filename="realsense2_description/meshes/d415\.stl"/>\s*</geometry>'
)
# The housing's collision box in panda_v3.urdf, used as its visual.
_HOUSING_BOX = (
    '<origin rpy="0 0 0" xyz="-0.0125 -0.02 0"/>'
    '<geometry><box size="0.02005 0.099 0.023"/></geometry>'
)


def robot_supported(supported: Sequence[Any] | None) -> bool:
    """Whether a task declaring `SUPPORTED_ROBOTS = supported` runs with the suites' robot: it
    declares none, or names a uid of ROBOT_FAMILY (tuples name multi-robot setups: never)."""
    return supported is None or any(uid in ROBOT_FAMILY for uid in supported)


def boxed_urdf(source: Path, out_dir: Path) -> Path:
    """Writes a copy of `source` with the D415 housing visual replaced by its collision box and
    every relative mesh path made absolute (so the copy can live anywhere). Idempotent."""
    text = source.read_text()
    text, n = _HOUSING_MESH.subn(_HOUSING_BOX, text)
    if n != 1:
        raise RuntimeError(f"{source}: expected one D415 housing visual, found {n}")
    base = source.parent
    text = re.sub(
        r'filename="(?!/)([^"]+)"', lambda m: f'filename="{(base / m.group(1)).as_posix()}"', text
    )
    digest = hashlib.sha256(text.encode()).hexdigest()[:12]
    out = out_dir / f"panda_v3_box-{digest}.urdf"
    if not out.exists():
        out_dir.mkdir(parents=True, exist_ok=True)
        tmp = out.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(text)
        tmp.replace(out)  # atomic: concurrent workers never read a half-written file
    return out


@cache
def boxed_wristcam_agent() -> type:
    """The agent class: ManiSkill's `PandaWristCam` loading the boxed URDF. It keeps the uid
    `panda_wristcam`, so every check ManiSkill's tasks and scene builders make on the robot uid
    (initial joint positions, supported robots) behaves exactly as for the original."""
    from mani_skill import PACKAGE_ASSET_DIR
    from mani_skill.agents.robots.panda.panda_wristcam import PandaWristCam

    source = Path(PACKAGE_ASSET_DIR) / "robots/panda/panda_v3.urdf"
    cache_dir = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "arps-bench"
    try:
        urdf = boxed_urdf(source, cache_dir)
    except OSError:  # an unwritable home: the temporary directory will do
        urdf = boxed_urdf(source, Path(tempfile.gettempdir()))

    class PandaWristCamBox(PandaWristCam):
        """`panda_wristcam` with the camera housing drawn as its collision box."""

        urdf_path = str(urdf)

    return PandaWristCamBox
