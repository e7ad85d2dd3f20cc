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
"""

from __future__ import annotations

import torch as th

#: which target scores the candidates (``IRP(guide_target=...)``): the model's own, or RP's (goals held)
GUIDE_TARGETS = ("own", "held")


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
