"""Search-guided actor: regress the actor toward the best of sampled goals under the world-model target.

DDPG improves its actor only along the critic's local gradient ``dQ/da`` at ``pi(s)``. Behind a parked
car that gradient points to standing while RP's own target ranks a pass first (``research/standing.py``,
``results/validation/period/README.md``, second slice): the pass is a far-away action, and the critic is
never asked about it. The world model can be: for every sampled state ``s`` and ``K = 1 + M`` candidate
actions, the actor's own ``a_0 = pi(s)`` and ``M`` actions drawn uniformly in ``[-1, 1]^4``,
the target builder gives ``y_k = y(s, a_k)`` (the method's target: predicted rewards along the plan of
``a_k``, re-planned by ``pi'`` for IRP, plus the bootstrap ``Q'`` at the horizon; the first reward predicted,
:func:`~sb3_irp.irp.counterfactual.rows_at_actions`). With ``k* = argmax_k y_k`` and the gap
``g = y_{k*} - y_0 >= 0`` the actor's loss gains::

    L_guide = w * mean_s[ g(s) * ||pi(s) - a_{k*}(s)||^2 ]

a regression toward the best candidate weighted by how much better it is (0 where the actor's own action
is best): a sampled policy-improvement step of the world model, distilled into the actor, as in
expert iteration or MPC-guided policy search. ``w`` (``guide_weight``) is per unit of return. The
deployed policy is the actor alone (the paper's "predictions only during learning" holds). Not in the
paper; off by default (``IRP(guide_candidates=0)``).

``guide_target="held"`` scores the candidates with RP's target instead (each goal held for the whole
horizon, the model's uncertainty settings), for IRP: its own target lets a candidate act for one
re-planning period only (0.2 s in the paper's form) and then hands the rollout to ``pi'``, so a pass
scores only as far as the current policy would continue it; a held goal is a whole manoeuvre, as the
lattice planner scores them (``sb3_irp.policies.lattice``). The critic's target stays the model's own.

``guide_sampler="lanes"`` draws the ``M`` candidates as the lattice's grid does, at random
(:func:`lane_actions`): a uniform ``a_d`` ends a plan between two lanes almost surely, and a lane change
into a free lane at speed (the pass in traffic) is a small corner of ``[-1, 1]^4``.
"""

from __future__ import annotations

import torch as th

from sb3_irp.world import action_from_goal, goal_from_action, lane_index_bounds
from sb3_irp.world.layout import G_D, ROAD_LANE_WIDTH, WorldSpec

#: which target scores the candidates (``IRP(guide_target=...)``): the model's own, or RP's (goals held)
GUIDE_TARGETS = ("own", "held")
#: how the candidates are drawn (``IRP(guide_sampler=...)``): uniform actions, or lane-centre goals
GUIDE_SAMPLERS = ("uniform", "lanes")


def lane_actions(ego: th.Tensor, road: th.Tensor, spec: WorldSpec) -> th.Tensor:
    """One random lane-centre action per row of ``ego [N, 9]``, ``road [N, 6]``: ``[N, 4]`` in ``[-1, 1]``.

    ``a_T`` and ``a_v`` uniform in ``[-1, 1]`` (the goal's duration and end speed over their ranges),
    ``a_s = 0`` (``s_target`` at the constant-acceleration distance, the lattice's offset 0), and the
    action of ``d_target = k w`` with ``k`` uniform among the lanes inside the road
    (:func:`~sb3_irp.world.lane_index_bounds`; clipped where a centre lies beyond the goal range).
    """
    u = th.rand((ego.shape[0], 3), device=ego.device, dtype=ego.dtype)
    lo, hi = lane_index_bounds(road)
    k = th.minimum(lo + th.floor(u[:, 0] * (hi - lo + 1.0)), hi)
    zero = th.zeros_like(u[:, 0])
    base = goal_from_action(th.stack([2.0 * u[:, 1] - 1.0, zero, zero, 2.0 * u[:, 2] - 1.0], dim=-1), ego, road, spec)
    goal = th.cat([base[:, :G_D], (k * road[:, ROAD_LANE_WIDTH])[:, None], base[:, G_D + 1 :]], dim=-1)
    return action_from_goal(goal, ego, road, spec).clamp(-1.0, 1.0)


def best_candidates(y: th.Tensor, actions: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
    """``(a_star [B, A], gap [B])`` from targets ``y [K, B]`` of candidate ``actions [K, B, A]``, candidate 0 the
    actor's own: ``a_star`` the candidate of the largest target per state, ``gap = max_k y - y_0 >= 0``."""
    if y.dim() != 2 or actions.shape[:2] != y.shape:
        raise ValueError(f"targets {tuple(y.shape)} and actions {tuple(actions.shape)} must be [K, B] and [K, B, A]")
    best = y.argmax(dim=0)
    a_star = actions[best, th.arange(y.shape[1], device=y.device)]
    return a_star, y.max(dim=0).values - y[0]


def guidance_loss(pi: th.Tensor, a_star: th.Tensor, gap: th.Tensor) -> th.Tensor:
    """``mean_s[gap * ||pi - a_star||^2]``: the unweighted ``L_guide`` of ``pi [B, A]`` (differentiable in ``pi``)."""
    return (gap * (pi - a_star).pow(2).sum(dim=-1)).mean()
