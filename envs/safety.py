"""The action-time safety filter of the goal action (env config ``safety_filter``; not in the paper).

Before the env executes a goal action ``a`` it checks the plan of ``a`` with the world model's check
on the world the observation was built from (the ego's planning start and the env's predictions of the
others, never the true future; Minkowski-inflated with the propagated covariances when the env's
``uncertainty`` is on, as IRP+UP's own rollouts are)::

    ego_k = advance(ego_0, plan(ego_0, goal(a)), k dt),  k = 1 .. H
    unsafe(a) = any_k  collided(ego_k, others_k) or offroad(ego_k) or off_goal(ego_k)

which is :meth:`sb3_irp.policies.LatticePolicy.score` with ``margins=False``: the participants' own
boxes, the check IRP's targets end their rollouts with. A safe ``a`` is executed unchanged. An unsafe
``a`` is replaced by the lattice planner's decision among its grid and ``a`` itself
(:meth:`LatticePolicy.decide`: its score with its safety margins, then without, then :func:`select`): the feasible
candidate of highest predicted return, else the one whose first collision comes last.

Why: the trained goal policies' crashes are plans the world model had marked as colliding, driven
while a collision-free goal existed (``research/collisions.py``; ``results/validation/period/README.md``,
tenth slice): every critic overrates the crashing goal. A filter that rejects exactly what the one
world model predicts to fail is what a motion-planning stack puts between a learned goal and the
tracker. It is a departure from the paper, so it is an env switch that every goal-action method gets
alike (training and evaluation); the env reports the executed action in ``info["executed_action"]``
and the learners store that action, so a transition's reward and next state belong to its action.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from sb3_irp.policies.lattice import LatticePolicy
from sb3_irp.world.layout import WorldSpec


class SafetyFilter:
    """Replace a goal action whose plan the world model predicts to fail by the lattice's decision.

    :param lattice: the planner whose grid, margins and score choose the replacement (default: the
        reference ``lattice`` policy's settings, without its plan continuation: the filter keeps no memory)
    """

    #: check proposals with the lattice's safety margins instead of the participants' own boxes (the env's
    #: filter: ``False``; ``research/filter_hold.py``'s ``margins`` variant: ``True``)
    margins: bool = False

    def __init__(self, lattice: LatticePolicy | None = None) -> None:
        self.lattice = lattice if lattice is not None else LatticePolicy(keep_plan=False)

    def unsafe(self, world: dict[str, Any], spec: WorldSpec, actions: np.ndarray) -> np.ndarray:
        """``[N]`` bool: the plan of each action ``[N, 4]`` collides, leaves the road or misses the goal
        lane within the horizon under the world model's check (participants' own boxes; with :attr:`margins`,
        the boxes grown by the lattice's margins)."""
        return self.lattice.score(world, spec, np.asarray(actions, dtype=np.float32), margins=self.margins).collides

    def __call__(self, world: dict[str, Any], spec: WorldSpec, action: np.ndarray) -> tuple[np.ndarray, bool]:
        """The action ``[4]`` to execute and whether it replaced ``action``."""
        a = np.asarray(action, dtype=np.float32).reshape(4)
        if not self.unsafe(world, spec, a[None])[0]:
            return a, False
        cands = np.concatenate([self.lattice.candidates(world, spec), a[None]], axis=0)
        chosen, k = self.lattice.decide(world, spec, cands)
        return chosen.astype(np.float32), k != len(cands) - 1
