"""The reward ``g(s, s')`` of the paper's Eq. (reward), shared by the env and the learner.

For consecutive world states (ego ``e -> e'`` one policy step ``dt`` apart, others at the later step)::

    P = w_lat_acc |d_ddot'| + w_lat_jerk |d_ddot' - d_ddot| / dt
      + w_long_acc |s_ddot'| + w_long_jerk |s_ddot' - s_ddot| / dt
      + w_d |d'| + w_v |s_dot' - v_des|
    R = no_collision * exp(max(P, penalty_floor) / no_collision)    while the episode goes on,
    R = collision  (or offroad)                                     on the step that ends it,

``collision`` if the ego box overlaps any present participant at ``s'``, else ``offroad`` if the ego
centre left ``[D_MIN, D_MAX]``. Weights (negative penalties) live in
:class:`~sb3_irp.world.layout.RewardWeights`. Every step on the road pays ``R in (0, no_collision]``
(near ``P = 0`` it is ``no_collision + P`` to first order, and it keeps decreasing with every penalty),
and every terminal step pays ``collision`` or ``offroad`` (``-5``), so by construction no way of ending
an episode scores above going on: a learner can never prefer leaving the road or crashing to staying
(``docs/algorithm.md``, "Reward bounds"). ``penalty_floor = None`` is the paper's reward,
``R = P + r_c`` on every step (unbounded below).
The speed term uses the longitudinal (progress) speed ``s_dot``. The env calls this on the true world
(batch of one); the learner on predicted worlds (batch x horizon), with Minkowski-inflated boxes under
uncertainty propagation.
"""

from __future__ import annotations

from sb3_irp.world._xp import Array, namespace
from sb3_irp.world.collision import ego_collides
from sb3_irp.world.layout import (
    EGO_D,
    EGO_D_DDOT,
    EGO_S_DDOT,
    EGO_S_DOT,
    ROAD_D_MAX,
    ROAD_D_MIN,
    ROAD_V_DES,
    WorldSpec,
)


def is_offroad(ego: Array, road: Array) -> Array:
    """Boolean ``[...]``: the ego centre is outside the road edges ``[D_MIN, D_MAX]``."""
    return (ego[..., EGO_D] < road[..., ROAD_D_MIN]) | (ego[..., EGO_D] > road[..., ROAD_D_MAX])


def reward(
    ego: Array, ego_next: Array, others_next: Array, mask: Array, road: Array, spec: WorldSpec
) -> tuple[Array, Array, Array]:
    """``(R, collided, offroad)`` for the transition ``ego -> ego_next``; shapes ``[...]``."""
    xp = namespace(ego, ego_next, others_next, mask, road)
    w = spec.reward
    dt = spec.dt
    r = (
        w.lat_acc * xp.abs(ego_next[..., EGO_D_DDOT])
        + w.lat_jerk * xp.abs(ego_next[..., EGO_D_DDOT] - ego[..., EGO_D_DDOT]) / dt
        + w.long_acc * xp.abs(ego_next[..., EGO_S_DDOT])
        + w.long_jerk * xp.abs(ego_next[..., EGO_S_DDOT] - ego[..., EGO_S_DDOT]) / dt
        + w.d * xp.abs(ego_next[..., EGO_D])
        + w.v * xp.abs(ego_next[..., EGO_S_DOT] - road[..., ROAD_V_DES])
    )
    collided = ego_collides(ego_next, others_next, mask)
    offroad = is_offroad(ego_next, road)
    end = xp.where(collided, xp.full_like(r, w.collision), xp.full_like(r, w.offroad))
    if w.penalty_floor is None:  # the paper's reward
        return r + xp.where(collided | offroad, end, xp.full_like(r, w.no_collision)), collided, offroad
    going_on = w.no_collision * xp.exp(xp.maximum(r, xp.full_like(r, w.penalty_floor)) / w.no_collision)
    return xp.where(collided | offroad, end, going_on), collided, offroad
