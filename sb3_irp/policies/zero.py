"""``zero``: the constant zero normalized action (what an untrained actor with a zero output does).

With the default action ranges it asks for the middle of every range: ``T = 3 s``, the target lane's
centre, half the top speed, at the constant-acceleration distance.
"""

from __future__ import annotations

import numpy as np

from sb3_irp.policies.common import ReferencePolicy, World
from sb3_irp.world.layout import WorldSpec


class ZeroPolicy(ReferencePolicy):
    name = "zero"

    def act(self, world: World, spec: WorldSpec) -> np.ndarray:
        return np.zeros(4, dtype=np.float32)
