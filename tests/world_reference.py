"""Slow, obvious references of the world model shared by several test files (not collected by pytest)."""

from __future__ import annotations

import math

import numpy as np

from sb3_irp.world import features, inflate_ego, inflate_others
from sb3_irp.world import layout as L


def reference_observation(ego, others, mask, road, spec, ego_cov=None, others_cov=None) -> tuple[np.ndarray, list[int]]:
    """``f`` of one world at one step, the plain way, and the participants it observed (slot order).

    ``others [N, 7]``, ``mask [N]``: the present participants whose centre is within the sensor range of
    the ego's are sorted by distance with Python's stable ``sorted``; the first K fill the slots; under
    ``spec.inflate_observation`` the ego and the slots are inflated with the covariances given (``None``:
    as they are); then :func:`sb3_irp.world.features` scales them.
    """
    ego, others, mask, road = (np.asarray(x, dtype=np.float64) for x in (ego, others, mask, road))
    dist = [math.hypot(o[L.OTH_S] - ego[L.EGO_S], o[L.OTH_D] - ego[L.EGO_D]) for o in others]
    inside = [i for i in range(len(mask)) if mask[i] > 0.5 and dist[i] <= spec.sensor_range]
    order = sorted(inside, key=lambda i: dist[i])[: spec.max_others]
    slots = np.zeros((spec.max_others, L.OTHER_DIM))
    present = np.zeros(spec.max_others)
    for k, i in enumerate(order):
        slots[k], present[k] = others[i], 1.0
    if spec.inflate_observation:
        if ego_cov is not None:
            ego = inflate_ego(ego, ego_cov, spec.uncertainty.k_sigma)
        if others_cov is not None:
            slots = inflate_others(slots, others_cov, spec.uncertainty.k_sigma)
    return features(ego, slots, present, road, spec), order
