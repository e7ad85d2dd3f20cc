"""Predictions of the other participants over the horizon (``others [N, H+1, 7]``, layout order).

The env perceives every participant at ``t`` (step 0) and predicts steps ``1..H`` at the policy step
``dt``. Two cheap analytic predictors (~10-20 us for a 5-car scene) and the oracle, which simulates a
copy of the road.
"""

from __future__ import annotations

import copy

import numpy as np

from envs.perception import participant_states
from sb3_irp.world.layout import OTH_D, OTH_HEADING, OTH_S, OTH_V_D, OTH_V_S, OTHER_DIM
from sb3_irp.world.prediction import constant_velocity  # the world model's; re-exported

__all__ = ["STATIC_SPEED", "constant_velocity", "lane_following", "oracle"]

#: participants slower than this (m/s) are predicted to stand still by the lane-following predictor
STATIC_SPEED = 0.5


def lane_following(others: np.ndarray, steps: int, dt: float, lane_centres: np.ndarray, tau_lateral: float) -> np.ndarray:
    """Lane following: ``s`` at constant ``v_s``; ``d`` decays exponentially to a lane centre.

    The lateral motion is highway-env's lateral controller idealised as first order,
    ``d_dot = -(d - c) / tau_lateral``; the centre ``c`` it converges to is therefore the lane centre
    closest to ``d + tau_lateral * v_d`` (for a car in its lane that is its own lane; for a car
    mid lane change, the lane it is heading to). ``v_d`` and the heading (``atan2(v_d, v_s)``) follow
    the decay. Participants slower than :data:`STATIC_SPEED` (parked cars) stand still.

    :param lane_centres: ``[L]`` lane centres in the same ``d`` frame as ``others``.
    """
    n = others.shape[0]
    out = np.repeat(others[:, None, :], steps + 1, axis=1)
    if n == 0:
        return out
    t = dt * np.arange(steps + 1, dtype=others.dtype)
    v_s, v_d, d0 = others[:, OTH_V_S], others[:, OTH_V_D], others[:, OTH_D]
    moving = np.hypot(v_s, v_d) >= STATIC_SPEED
    aim = d0 + tau_lateral * v_d
    centre = lane_centres[np.argmin(np.abs(aim[:, None] - lane_centres[None, :]), axis=1)].astype(others.dtype)
    decay = np.exp(-t / tau_lateral)[None, :]  # [1, H+1]
    d = centre[:, None] + (d0 - centre)[:, None] * decay
    vd = -((d0 - centre) / tau_lateral)[:, None] * decay
    s = others[:, None, OTH_S] + t[None, :] * v_s[:, None]
    m = moving[:, None]
    # step 0 stays the perceived present; steps 1..H follow the model
    out[:, 1:, OTH_S] = np.where(m, s, out[:, :, OTH_S])[:, 1:]
    out[:, 1:, OTH_D] = np.where(m, d, out[:, :, OTH_D])[:, 1:]
    out[:, 1:, OTH_V_D] = np.where(m, vd, out[:, :, OTH_V_D])[:, 1:]
    out[:, 1:, OTH_HEADING] = np.where(m, np.arctan2(vd, v_s[:, None]), out[:, :, OTH_HEADING])[:, 1:]
    return out


def oracle(road, ego_states: np.ndarray | None, y_ref: float, steps: int, n_sub: int, dt_sim: float) -> np.ndarray:
    """``[N, H+1, 7]`` true future of the others (``road.vehicles[1:]``), simulated on a deep copy of ``road``.

    The copy carries the traffic generator's state, so random lane changes happen as they will in the
    real simulation; the ego in the copy (``road.vehicles[0]``, an :class:`envs.vehicles.EgoVehicle`) is
    placed on ``ego_states`` (``[steps * n_sub, 9]``, one per substep) or, when ``None``, keeps its last
    control input. The prediction is therefore exact when the ego keeps to those states (tested), and
    otherwise exact for every participant that does not react to the ego. It sees the true future: use it
    for tests and upper bounds, not as a realistic predictor. Cost: ~2-3 ms per step (H = 30 policy
    steps of the full simulation).
    """
    road = copy.deepcopy(road, memo={id(road.network): road.network})
    ego, others = road.vehicles[0], road.vehicles[1:]
    out = np.empty((len(others), steps + 1, OTHER_DIM))
    out[:, 0] = participant_states(others, y_ref)
    for k in range(steps):
        for i in range(n_sub):
            if ego_states is not None:
                ego.place(ego_states[k * n_sub + i], y_ref)
            road.act()
            road.step(dt_sim)
        out[:, k + 1] = participant_states(others, y_ref)
    return out
