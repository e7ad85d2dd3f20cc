"""Oriented-rectangle collision test (separating axis theorem), batched and array-API generic.

A box is ``[..., 5] = (s, d, heading, length, width)``. Two convex polygons are disjoint iff their
projections are disjoint on some edge normal; for rectangles these are the two axes of each box.
On axis ``u`` a box with axes ``e1 = (cos h, sin h)``, ``e2 = (-sin h, cos h)`` projects to a
half-width ``r(u) = l/2 |u.e1| + w/2 |u.e2|``; the boxes are separated on ``u`` when
``|(c_b - c_a).u| > r_a(u) + r_b(u)``. Touching boxes (equality) count as overlapping.
"""

from __future__ import annotations

from sb3_irp.world._xp import Array, namespace
from sb3_irp.world.layout import (
    EGO_D,
    EGO_HEADING,
    EGO_LENGTH,
    EGO_S,
    EGO_WIDTH,
    OTH_D,
    OTH_HEADING,
    OTH_LENGTH,
    OTH_S,
    OTH_WIDTH,
)


def boxes_overlap(a: Array, b: Array) -> Array:
    """Boolean ``[...]``: whether boxes ``a [..., 5]`` and ``b [..., 5]`` (broadcast) overlap."""
    xp = namespace(a, b)
    ca, sa = xp.cos(a[..., 2]), xp.sin(a[..., 2])
    cb, sb = xp.cos(b[..., 2]), xp.sin(b[..., 2])
    hla, hwa = 0.5 * a[..., 3], 0.5 * a[..., 4]
    hlb, hwb = 0.5 * b[..., 3], 0.5 * b[..., 4]
    dx, dy = b[..., 0] - a[..., 0], b[..., 1] - a[..., 1]
    separated = None
    for ux, uy in ((ca, sa), (-sa, ca), (cb, sb), (-sb, cb)):
        ra = hla * xp.abs(ux * ca + uy * sa) + hwa * xp.abs(-ux * sa + uy * ca)
        rb = hlb * xp.abs(ux * cb + uy * sb) + hwb * xp.abs(-ux * sb + uy * cb)
        sep = xp.abs(dx * ux + dy * uy) > ra + rb
        separated = sep if separated is None else (separated | sep)
    return ~separated


def ego_box(ego: Array) -> Array:
    """``[..., 5]`` box of the ego vector ``[..., 9]``."""
    xp = namespace(ego)
    return xp.stack([ego[..., i] for i in (EGO_S, EGO_D, EGO_HEADING, EGO_LENGTH, EGO_WIDTH)], axis=-1)


def other_boxes(others: Array) -> Array:
    """``[..., K, 5]`` boxes of others ``[..., K, 7]``."""
    xp = namespace(others)
    return xp.stack([others[..., i] for i in (OTH_S, OTH_D, OTH_HEADING, OTH_LENGTH, OTH_WIDTH)], axis=-1)


def ego_collides(ego: Array, others: Array, mask: Array) -> Array:
    """Boolean ``[...]``: the ego ``[..., 9]`` overlaps any present slot of ``others [..., K, 7]``."""
    xp = namespace(ego, others, mask)
    hit = boxes_overlap(ego_box(ego)[..., None, :], other_boxes(others)) & (mask > 0.5)
    return xp.any(hit, axis=-1)
