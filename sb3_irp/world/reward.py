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

from sb3_irp.world._xp import Array, namespace, replace_fields
from sb3_irp.world.collision import ego_collides
from sb3_irp.world.layout import (
    EGO_D,
    EGO_D_DDOT,
    EGO_D_DOT,
    EGO_S,
    EGO_S_DDOT,
    EGO_S_DOT,
    OTHER_DIM,
    ROAD_D_MAX,
    ROAD_D_MIN,
    ROAD_GOAL_S,
    ROAD_V_DES,
    WorldSpec,
)

#: seconds of driving at the end speed that a return to the target lane is given before the goal
#: (:func:`cruise_value`)
RETURN_TIME = 3.0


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


def cruise_value(ego: Array, road: Array, spec: WorldSpec, gamma: float, return_time: float = RETURN_TIME) -> Array:
    """``[...]`` value of cruising on from ``ego [..., 9]`` for ever on a free road: ``g(e, e) / (1 - gamma)``.

    ``e`` is ``ego`` with zero lateral speed and zero accelerations (steady driving at its speed
    ``s_dot``, so no acceleration or jerk penalty), moved to the target lane's centre (``d = 0``) when
    there is still room to get there before the goal (``GOAL_S - s > return_time * |s_dot|``), else
    left at its ``d`` (the success tolerance is judged at the goal: a lane change that comes too late
    fails). Nobody else is on the road, so ``g`` is the lateral-offset and speed-deficit terms alone;
    an ``e`` off the road pays ``offroad`` at every step. The value does not stop at the goal: with
    positive rewards on the road a value that ended there would prefer arriving late.

    The lattice planner adds it to its candidates' scores at the horizon's end, and the learner's
    critic target can take it as the bootstrap's floor (``IRP(bootstrap_floor="cruise")``): over a
    3-s horizon a pass costs as much as following (the neighbour lane's offset term against the speed
    deficit) and pays only after the return to the lane (``research/pass_value.py``).
    """
    xp = namespace(ego, road)
    zero = xp.zeros_like(ego[..., EGO_D])
    room = road[..., ROAD_GOAL_S] - ego[..., EGO_S]
    d = xp.where(room > return_time * xp.abs(ego[..., EGO_S_DOT]), zero, ego[..., EGO_D])
    cruise = replace_fields(ego, {EGO_D: d, EGO_D_DOT: zero, EGO_D_DDOT: zero, EGO_S_DDOT: zero}, xp)
    nobody = xp.zeros_like(ego[..., None, :OTHER_DIM])  # [..., 1, OTHER_DIM], masked out
    absent = xp.zeros_like(ego[..., None, EGO_D])  # [..., 1]
    r, _, _ = reward(cruise, cruise, nobody, absent, road, spec)
    return r / (1.0 - min(float(gamma), 1.0 - 1e-6))
