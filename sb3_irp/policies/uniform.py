"""``random``: uniform actions in ``[-1, 1]^4``, one fresh draw per policy step.

The generator is reseeded with the episode's seed at :meth:`RandomPolicy.reset`, so an episode's
actions depend on its seed only (not on the episodes before it).
"""

from __future__ import annotations

import numpy as np

from sb3_irp.policies.common import ReferencePolicy, World
from sb3_irp.world.layout import WorldSpec


class RandomPolicy(ReferencePolicy):
    name = "random"

    def __init__(self, seed: int | None = None) -> None:
        self.rng = np.random.default_rng(seed)

    def reset(self, seed: int | None = None) -> None:
        if seed is not None:
            self.rng = np.random.default_rng(seed)

    def act(self, world: World, spec: WorldSpec) -> np.ndarray:
        return self.rng.uniform(-1.0, 1.0, size=4).astype(np.float32)
