"""Fixed-substep explicit integration used inside the FMUs.

The RK4 steps themselves live in the model layer (:mod:`dropfoot.model.rk4`), where the
integrator generated for the FMUs' binaries is built from the same functions; they are
re-exported here for the slaves.
"""
from __future__ import annotations

import math

from dropfoot.model.rk4 import rk4_step, rk4_step_timed

__all__ = ["substeps", "rk4_step", "rk4_step_timed"]


def substeps(step: float, max_substep: float) -> int:
    """Number of equal substeps no longer than ``max_substep`` that cover ``step``."""
    return max(1, math.ceil(step / max_substep - 1e-9))
