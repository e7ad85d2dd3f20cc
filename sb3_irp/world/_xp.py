"""Array-API helpers: one implementation for numpy (env, batch of one) and torch (learner)."""

from __future__ import annotations

from typing import Any

import numpy as np
from array_api_compat import array_namespace
from array_api_compat import numpy as _numpy_xp

Array = Any


def namespace(*arrays: Array):
    """The array namespace of the (non-scalar) arguments.

    All-numpy arguments (the env's batch of one) take a fast path: ``array_namespace`` costs ~10 us
    per call, a noticeable share of an env step.
    """
    arrays = [a for a in arrays if a is not None and not isinstance(a, (int, float))]
    if all(isinstance(a, (np.ndarray, np.generic)) for a in arrays):
        return _numpy_xp
    return array_namespace(*arrays)


def replace_fields(x: Array, values: dict[int, Array], xp=None) -> Array:
    """Copy of ``x`` with last-axis fields ``values`` replaced (no in-place writes: autograd-safe)."""
    xp = xp or namespace(x)
    cols = [values[i] if i in values else x[..., i] for i in range(x.shape[-1])]
    shape = xp.broadcast_arrays(*cols)
    return xp.stack(shape, axis=-1)
