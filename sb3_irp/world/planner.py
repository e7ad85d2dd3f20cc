"""Werling (2010) jerk-optimal quintic planner in the Frenet frame, batched and array-API generic.

Lateral: ``d(tau)`` from ``[d, d_dot, d_ddot]`` at ``tau = 0`` to ``[d_target, 0, 0]`` at ``T``.
Longitudinal: ``s(tau)`` from ``[s, s_dot, s_ddot]`` to ``[s_target, s_dot_target, 0]`` at ``T``.
Each is the unique quintic meeting six boundary conditions, which minimises ``int_0^T x'''(t)^2 dt``
(Takahashi et al. 1989). With ``h = x_T - (x_0 + v_0 T + a_0 T^2/2)``, ``h_v = v_T - (v_0 + a_0 T)``,
``h_a = a_T - a_0``::

    c0 = x_0, c1 = v_0, c2 = a_0 / 2
    c3 = (10 h - 4 h_v T + h_a T^2 / 2) / T^3
    c4 = (-15 h + 7 h_v T - h_a T^2) / T^4
    c5 = (6 h - 3 h_v T + h_a T^2 / 2) / T^5

Past ``T`` the vehicle keeps the goal state: ``d = d_target``, ``s`` grows at ``s_dot_target``,
zero acceleration and jerk (the end conditions make this extension C^2-continuous).
By Bellman's principle, re-planning from a state on the plan toward the same absolute goal with the
remaining time reproduces the rest of the plan.
"""

from __future__ import annotations

from typing import NamedTuple

from sb3_irp.world._xp import Array, namespace, replace_fields, stack_fields
from sb3_irp.world.layout import (
    EGO_D,
    EGO_D_DDOT,
    EGO_D_DOT,
    EGO_HEADING,
    EGO_S,
    EGO_S_DDOT,
    EGO_S_DOT,
    EGO_WIDTH,
    G_D,
    G_S,
    G_S_DOT,
    G_T,
    ROAD_D_MAX,
    ROAD_D_MIN,
    ROAD_LANE_WIDTH,
    WorldSpec,
)


class Plan(NamedTuple):
    """Quintic coefficients ``c0..c5`` (in ``tau``, seconds) and the duration ``T`` (s)."""

    lon: Array  # [..., 6] s(tau)
    lat: Array  # [..., 6] d(tau)
    T: Array  # [...]


def quintic_coefficients(x0: Array, v0: Array, a0: Array, xT: Array, vT: Array, aT: Array, T: Array) -> Array:
    """Coefficients ``[..., 6]`` of the quintic meeting position/velocity/acceleration at 0 and ``T``."""
    xp = namespace(x0, v0, a0, xT, vT, aT, T)
    h = xT - (x0 + v0 * T + 0.5 * a0 * T**2)
    hv = vT - (v0 + a0 * T)
    ha = aT - a0
    T2 = T * T
    T3 = T2 * T
    c3 = (10.0 * h - 4.0 * hv * T + 0.5 * ha * T2) / T3
    c4 = (-15.0 * h + 7.0 * hv * T - ha * T2) / (T3 * T)
    c5 = (6.0 * h - 3.0 * hv * T + 0.5 * ha * T2) / (T3 * T2)
    return stack_fields([x0, v0, 0.5 * a0, c3, c4, c5], xp)


def plan(ego: Array, goal: Array) -> Plan:
    """Plan from the ego state ``[..., 9]`` to the absolute goal ``[..., 4]`` = (T, d, s, s_dot)."""
    xp = namespace(ego, goal)
    T = goal[..., G_T]
    zero = xp.zeros_like(T)
    lat = quintic_coefficients(ego[..., EGO_D], ego[..., EGO_D_DOT], ego[..., EGO_D_DDOT], goal[..., G_D], zero, zero, T)
    lon = quintic_coefficients(
        ego[..., EGO_S], ego[..., EGO_S_DOT], ego[..., EGO_S_DDOT], goal[..., G_S], goal[..., G_S_DOT], zero, T
    )
    return Plan(lon=lon, lat=lat, T=T)


def _poly(c: Array, t: Array, xp) -> tuple[Array, Array, Array, Array]:
    """Position, velocity, acceleration and jerk of quintic ``c`` at ``t`` (Horner)."""
    c0, c1, c2, c3, c4, c5 = (c[..., i] for i in range(6))
    pos = c0 + t * (c1 + t * (c2 + t * (c3 + t * (c4 + t * c5))))
    vel = c1 + t * (2.0 * c2 + t * (3.0 * c3 + t * (4.0 * c4 + t * 5.0 * c5)))
    acc = 2.0 * c2 + t * (6.0 * c3 + t * (12.0 * c4 + t * 20.0 * c5))
    jerk = 6.0 * c3 + t * (24.0 * c4 + t * 60.0 * c5)
    return pos, vel, acc, jerk


def evaluate(p: Plan, tau: Array) -> Array:
    """``[..., 8]`` = ``s, s_dot, s_ddot, s_dddot, d, d_dot, d_ddot, d_dddot`` at offsets ``tau`` (s).

    ``tau`` broadcasts against the plan's batch shape. Past ``T`` the goal state is held (see module).
    """
    xp = namespace(p.lon, p.T)
    if not hasattr(tau, "shape"):
        tau = xp.asarray(tau, dtype=p.T.dtype)
    tc = xp.minimum(tau, p.T)
    extra = tau - tc  # >= 0, time spent past T
    past = tau > p.T
    out = []
    for c in (p.lon, p.lat):
        pos, vel, acc, jerk = _poly(c, tc, xp)
        pos = pos + vel * extra  # lateral end velocity is 0 by construction
        zero = xp.zeros_like(acc)
        acc = xp.where(past, zero, acc)
        jerk = xp.where(past, zero, jerk)
        out.extend([pos, vel, acc, jerk])
    return stack_fields(out, xp)


def advance(ego: Array, p: Plan, tau: Array) -> Array:
    """The ego vector ``[..., 9]`` at offset ``tau`` along plan ``p`` (perfect tracking).

    Heading is the direction of the Frenet velocity, ``atan2(d_dot, s_dot)``; length/width are kept.
    """
    xp = namespace(ego)
    e = evaluate(p, tau)
    return replace_fields(
        ego,
        {
            EGO_S: e[..., 0],
            EGO_S_DOT: e[..., 1],
            EGO_S_DDOT: e[..., 2],
            EGO_D: e[..., 4],
            EGO_D_DOT: e[..., 5],
            EGO_D_DDOT: e[..., 6],
            EGO_HEADING: xp.atan2(e[..., 5], e[..., 1]),
        },
        xp,
    )


def goal_range_d(ego: Array, road: Array, spec: WorldSpec) -> tuple[Array, Array]:
    """``(d_lo, d_hi)`` ``[...]`` (m): the lateral goals an action can reach, the drivable width of the road.

    ``d_lo = max(-d_max, D_MIN + w/2 + edge_margin)``, ``d_hi = min(d_max, D_MAX - w/2 - edge_margin)``
    with ``w`` the ego's width: a goal keeps the whole car on the road, and never reaches further than
    ``d_max`` from the target lane's centre. A fixed ``+-d_max`` around the lane centre let one in-range
    goal of an outer lane plan the car's centre beyond the edge (``docs/algorithm.md``, "Goal range").
    """
    xp = namespace(ego, road)
    r = spec.actions
    half = 0.5 * ego[..., EGO_WIDTH] + r.edge_margin
    d_lo = xp.maximum(road[..., ROAD_D_MIN] + half, xp.full_like(half, -r.d_max))
    d_hi = xp.minimum(road[..., ROAD_D_MAX] - half, xp.full_like(half, r.d_max))
    # a road narrower than the car still maps a_d = 0 to the lane centre
    zero = xp.zeros_like(half)
    return xp.minimum(d_lo, zero), xp.maximum(d_hi, zero)


def lane_index_bounds(road: Array) -> tuple[Array, Array]:
    """``(lo, hi)`` ``[...]`` (floats holding integers): the lanes whose centres lie between the road edges,
    ``d = k w`` for ``lo <= k <= hi`` (``w`` the lane width, ``d = 0`` the target lane's centre)."""
    xp = namespace(road)
    w = road[..., ROAD_LANE_WIDTH]
    lo = xp.ceil((road[..., ROAD_D_MIN] + 0.5 * w) / w - 1e-6)
    hi = xp.floor((road[..., ROAD_D_MAX] - 0.5 * w) / w + 1e-6)
    return lo, hi


def goal_from_action(action: Array, ego: Array, road: Array, spec: WorldSpec) -> Array:
    """Map ``action in [-1, 1]^4`` to the absolute goal ``(T, d_target, s_target, s_dot_target)``.

    ``ego [..., 9]`` is the planning start state, ``road [..., 6]`` the road vector. ``d_target`` is
    piecewise linear in ``a_d``: ``a_d = 0`` is the target lane's centre, ``a_d = -1 / +1`` the ends of
    :func:`goal_range_d`, the drivable width. See :class:`sb3_irp.world.layout.ActionRanges` for the other
    ranges and why ``s_target`` is an offset around the constant-acceleration distance. Actions are
    clipped to ``[-1, 1]``.
    """
    xp = namespace(action, ego, road)
    r = spec.actions
    a = xp.clip(action, -1.0, 1.0)
    T = r.t_min + 0.5 * (a[..., 0] + 1.0) * (r.t_max - r.t_min)
    d_lo, d_hi = goal_range_d(ego, road, spec)
    ad = a[..., 1]
    d = xp.where(ad >= 0, ad * d_hi, -ad * d_lo)
    v = 0.5 * (a[..., 3] + 1.0) * r.v_max
    dist = T * 0.5 * (ego[..., EGO_S_DOT] + v)
    s = ego[..., EGO_S] + dist + a[..., 2] * (r.ds_ratio * xp.abs(dist) + r.ds_margin)
    return stack_fields([T, d, s, v], xp)


def action_from_goal(goal: Array, ego: Array, road: Array, spec: WorldSpec) -> Array:
    """Inverse of :func:`goal_from_action` (not clipped: out-of-range goals give ``|a| > 1``)."""
    xp = namespace(goal, ego, road)
    r = spec.actions
    T, d, s, v = (goal[..., i] for i in (G_T, G_D, G_S, G_S_DOT))
    a0 = 2.0 * (T - r.t_min) / (r.t_max - r.t_min) - 1.0
    d_lo, d_hi = goal_range_d(ego, road, spec)
    tiny = xp.full_like(d_hi, 1e-9)
    a1 = xp.where(d >= 0, d / xp.maximum(d_hi, tiny), d / xp.maximum(-d_lo, tiny))
    a3 = 2.0 * v / r.v_max - 1.0
    dist = T * 0.5 * (ego[..., EGO_S_DOT] + v)
    a2 = (s - ego[..., EGO_S] - dist) / (r.ds_ratio * xp.abs(dist) + r.ds_margin)
    return stack_fields([a0, a1, a2, a3], xp)
