"""Array-API helpers: one implementation for numpy (env, batch of one) and torch (learner)."""

from __future__ import annotations

from typing import Any

from array_api_compat import array_namespace

Array = Any


def namespace(*arrays: Array):
    """The array namespace of the (non-scalar) arguments."""
    return array_namespace(*[a for a in arrays if a is not None and not isinstance(a, (int, float))])


def replace_fields(x: Array, values: dict[int, Array], xp=None) -> Array:
    """Copy of ``x`` with last-axis fields ``values`` replaced (no in-place writes: autograd-safe)."""
    xp = xp or namespace(x)
    cols = [values[i] if i in values else x[..., i] for i in range(x.shape[-1])]
    shape = xp.broadcast_arrays(*cols)
    return xp.stack(shape, axis=-1)
