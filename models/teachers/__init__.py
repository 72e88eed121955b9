"""Teacher encoders behind one interface: frames of one camera -> an 8 x 8 grid of D features.

`bench.teachers` builds the report's 128-position field from two cameras and caches it. The
published encoders (DINOv2, V-JEPA2 via `transformers`; VGGT via `vggt`) import their packages
only when loaded.
"""

from models.teachers.base import (
    GRID,
    NUM_POSITIONS,
    VIEWS,
    MissingWeightsError,
    TeacherAdapter,
    pool_tokens,
    two_view_layout,
    weights_fingerprint,
)

__all__ = [
    "GRID",
    "NUM_POSITIONS",
    "VIEWS",
    "MissingWeightsError",
    "TeacherAdapter",
    "pool_tokens",
    "two_view_layout",
    "weights_fingerprint",
]
