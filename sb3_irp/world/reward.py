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
    EGO_LENGTH,
    EGO_S,
    EGO_S_DDOT,
    EGO_S_DOT,
    OTH_D,
    OTH_LENGTH,
    OTH_S,
    OTH_V_S,
    OTHER_DIM,
    ROAD_D_MAX,
    ROAD_D_MIN,
    ROAD_GOAL_S,
    ROAD_LANE_WIDTH,
    ROAD_V_DES,
    WorldSpec,
)

#: seconds of driving at the end speed that a return to the target lane is given before the goal
#: (:func:`cruise_value`)
RETURN_TIME = 3.0
#: a stand-in for "no leader" distances and times in :func:`follow_value` (finite: no inf - inf in a batch)
_FAR = 1e6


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
    return steady_reward(ego, d, ego[..., EGO_S_DOT], road, spec) / _one_minus(gamma)


def _one_minus(gamma: float) -> float:
    """``1 - gamma``, kept above 1e-6: a steady per-step reward divided by it is its value for ever."""
    return 1.0 - min(float(gamma), 1.0 - 1e-6)


def steady_reward(ego: Array, d: Array, speed: Array, road: Array, spec: WorldSpec) -> Array:
    """``[...]`` the reward ``g(e, e)`` of one step of steady driving at lateral offset ``d`` and speed
    ``speed`` (m, m/s; no lateral motion, no acceleration) on an empty road: the lateral-offset and
    speed-deficit terms alone, or ``offroad`` off the road."""
    xp = namespace(ego, d, speed, road)
    zero = xp.zeros_like(ego[..., EGO_D])
    steady = replace_fields(ego, {EGO_D: d, EGO_D_DOT: zero, EGO_D_DDOT: zero, EGO_S_DOT: speed, EGO_S_DDOT: zero}, xp)
    nobody = xp.zeros_like(ego[..., None, :OTHER_DIM])  # [..., 1, OTHER_DIM], masked out
    absent = xp.zeros_like(ego[..., None, EGO_D])  # [..., 1]
    r, _, _ = reward(steady, steady, nobody, absent, road, spec)
    return r


def lane_leader(ego: Array, lane_d: Array, others: Array, mask: Array, road: Array) -> tuple[Array, Array, Array]:
    """``(gap, speed, length)``, each ``[...]``, of the nearest present participant ahead of ``ego [..., 9]``
    (centre ahead of the ego's centre) whose centre lies within half a lane of ``lane_d`` (m), among
    ``others [..., N, 7]`` with ``mask [..., N]``: the centre-to-centre distance (m), its longitudinal speed
    (m/s) and its length (m); ``(_FAR, _FAR, 0)`` where the lane ahead is empty."""
    xp = namespace(ego, lane_d, others, mask, road)
    ahead = others[..., OTH_S] - ego[..., None, EGO_S]
    half = 0.5 * road[..., None, ROAD_LANE_WIDTH]
    leads = (mask > 0.5) & (ahead > 0.0) & (xp.abs(others[..., OTH_D] - lane_d[..., None]) < half)
    far = xp.full_like(ahead, _FAR)
    gap = xp.min(xp.where(leads, ahead, far), axis=-1)
    nearest = leads & (ahead <= gap[..., None])
    speed = xp.min(xp.where(nearest, others[..., OTH_V_S], far), axis=-1)
    length = xp.max(xp.where(nearest, others[..., OTH_LENGTH], xp.zeros_like(ahead)), axis=-1)
    return gap, speed, length


def follow_value(
    ego: Array,
    others: Array,
    mask: Array,
    road: Array,
    spec: WorldSpec,
    gamma: float,
    return_time: float = RETURN_TIME,
) -> Array:
    """``[...]`` value of driving on from ``ego [..., 9]`` among the participants ``others [..., N, 7]`` (at
    the same instant, ``mask [..., N]``) under a lane-level model of the road ahead: :func:`cruise_value`
    with the leaders taken into account.

    Every car keeps its speed; the ego drives steadily, never faster than its own speed ``v`` nor than the
    leader of its lane (:func:`lane_leader`), ``v_a = min(v, v_lead)``. Up to three continuations are
    valued and the best one is taken:

    * **stay**: steady at ``v_a`` in its lane for ever, ``g(d, v_a) / (1 - gamma)``. In the target lane
      (``|d|`` below half a lane) the car is put at its centre, as :func:`cruise_value` does when there is
      room before the goal; so following a leader is worth the leader's speed, not the ego's;
    * **behind** (outside the target lane): back to the target lane's centre now, steady behind its leader
      ``v_t``: ``g(0, min(v_a, v_t)) / (1 - gamma)`` (the leader faster than ``v_a`` or none: at ``v_a``);
    * **past** (outside the target lane, closing on its leader): steady at ``v_a`` in its lane until the
      bumpers are past the target lane's leader (the centre gap plus the two half-lengths, closed at
      ``v_a - v_t``), then steady in the target lane's centre at ``v_a``:
      ``g(d, v_a) (1 - gamma^n) / (1 - gamma) + gamma^n g(0, v_a) / (1 - gamma)``, ``n`` the policy steps
      to get past.

    A return counts only where it ends at least ``return_time`` at its speed before the goal (the success
    tolerance is judged there); stay is always possible.

    A pass in progress is so worth what it will earn once back in the lane, which neither steady state
    alone says (following at 5 m/s pays 0.246 per step, the neighbour lane at ``v_des`` 0.225,
    ``research/pass_value.py``), and driving up behind a slow leader is worth the leader's speed. The free
    road's :func:`cruise_value` is the special case of no participants ahead. Nobody changes lanes or
    speed, so it is a heuristic value, not a bound; used as the floor of the learner's bootstrap
    (``IRP(bootstrap_floor="follow")``).
    """
    xp = namespace(ego, others, mask, road)
    g = _one_minus(gamma)
    d, v = ego[..., EGO_D], xp.abs(ego[..., EGO_S_DOT])
    zero = xp.zeros_like(d)
    _, v_lead, _ = lane_leader(ego, d, others, mask, road)
    v_a = xp.minimum(v, xp.maximum(v_lead, zero))
    in_target = xp.abs(d) < 0.5 * road[..., ROAD_LANE_WIDTH]
    room = road[..., ROAD_GOAL_S] - ego[..., EGO_S]
    centred = in_target & (room > return_time * v_a)
    r_stay = steady_reward(ego, xp.where(centred, zero, d), v_a, road, spec)  # at d itself outside the target lane
    stay = r_stay / g
    # the target lane's leader (none: at _FAR ahead, at _FAR speed)
    gap_t, v_t, len_t = lane_leader(ego, zero, others, mask, road)
    outside = ~in_target
    v_behind = xp.minimum(v_a, xp.maximum(v_t, zero))
    behind = steady_reward(ego, zero, v_behind, road, spec) / g
    value = xp.where(outside & (room > return_time * v_behind), xp.maximum(stay, behind), stay)
    closing = v_a - v_t  # > 0 only with a slower leader
    clear = xp.maximum(gap_t + 0.5 * (len_t + ego[..., EGO_LENGTH]), zero)
    t_past = clear / xp.maximum(closing, xp.full_like(d, 1e-3))
    possible = outside & (closing > 1e-3) & (room > v_a * (t_past + return_time))
    discount = float(gamma) ** xp.minimum(t_past / spec.dt, xp.full_like(d, 1e4))
    # only outside the target lane (possible), where r_stay is the reward at d
    past = (r_stay * (1.0 - discount) + discount * steady_reward(ego, zero, v_a, road, spec)) / g
    return xp.where(possible, xp.maximum(value, past), value)
