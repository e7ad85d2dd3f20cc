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


def stack_fields(arrays: list[Array], xp=None) -> Array:
    """``xp.stack(broadcast(arrays), axis=-1)``: the fields of a world array, last axis.

    Values and shape are those of ``xp.stack(..., axis=-1)``. For torch tensors the memory layout
    differs: the result is a ``[..., F]`` view of a contiguous ``[F, ...]`` tensor, so every field
    ``x[..., i]`` is a contiguous block with the batch innermost. A compiled rollout step then reads
    and writes each field with unit stride and inductor vectorises its loops over the batch (row-major
    ``[B, F]`` fields are strided, and inductor leaves such loops scalar; ``docs/algorithm.md``, "Cost of an
    update").
    numpy arrays (the env's batch of one) are stacked as usual.
    """
    xp = xp or namespace(*arrays)
    if len({getattr(a, "shape", None) for a in arrays}) > 1:
        arrays = xp.broadcast_arrays(*arrays)
    if hasattr(arrays[0], "movedim"):
        return xp.stack(arrays, axis=0).movedim(0, -1)
    return xp.stack(arrays, axis=-1)


def replace_fields(x: Array, values: dict[int, Array], xp=None) -> Array:
    """Copy of ``x`` with last-axis fields ``values`` replaced (no in-place writes: autograd-safe)."""
    cols = [values[i] if i in values else x[..., i] for i in range(x.shape[-1])]
    return stack_fields(cols, xp or namespace(x))
