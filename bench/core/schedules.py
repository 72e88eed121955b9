"""Learning-rate (and EMA-momentum) schedules: linear warm-up and half-cosine decay.

Pure functions of the step, so a resumed run continues on exactly the curve it left.
"""

from __future__ import annotations

import math


def warmup_fraction(step: int, warmup_steps: int) -> float:
    """Linear ramp: (step + 1) / warmup_steps, capped at 1."""
    return min(1.0, (step + 1) / max(1, warmup_steps))


def cosine_decay(progress: float) -> float:
    """Half cosine from 1 at progress 0 to 0 at progress 1 (progress clamped to [0, 1])."""
    return 0.5 * (1.0 + math.cos(math.pi * min(1.0, max(0.0, progress))))


def warmup_then_cosine(step: int, total_steps: int, peak: float, warmup_steps: int) -> float:
    """`peak` ramped up linearly over `warmup_steps`, then decayed by a half cosine to 0 over
    the remaining steps (the policy recipe)."""
    warmup = max(1, warmup_steps)
    if step < warmup:
        return peak * warmup_fraction(step, warmup)
    return peak * cosine_decay((step - warmup) / max(1, total_steps - warmup))
