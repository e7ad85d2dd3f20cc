"""Random-number helpers shared by the reporting scripts."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import numpy as np


@contextlib.contextmanager
def seeded_global_rng(seed: int) -> Iterator[None]:
    """Seed NumPy's global RNG for the block and restore its state after.

    rliable's ``StratifiedBootstrap`` and ``StratifiedIndependentBootstrap`` (rliable 1.2) draw their resampling
    indices from ``np.random.choice``, i.e. the global RNG, not from the ``random_state`` they are given. A
    bootstrap interval computed without this therefore changes from one run to the next on the same data.
    Restoring the state afterwards leaves the caller's global RNG as it was.
    """
    state = np.random.get_state()
    np.random.seed(seed)
    try:
        yield
    finally:
        np.random.set_state(state)
