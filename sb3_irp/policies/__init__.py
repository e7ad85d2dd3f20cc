"""Reference policies: hand-designed goal policies that run through the same evaluation as a trained model.

``python -m sb3_irp.evaluate --policy NAME --env ID`` evaluates them. Each reads the world the agent
perceived (``info["world"]``) and returns a goal action in ``[-1, 1]^4``:

* ``zero`` (:mod:`~sb3_irp.policies.zero`): the constant zero action;
* ``random`` (:mod:`~sb3_irp.policies.uniform`): uniform actions, reseeded per episode;
* ``lane_keeper`` (:mod:`~sb3_irp.policies.lane_keeper`): the target lane with IDM speed control;
* ``lattice`` (:mod:`~sb3_irp.policies.lattice`): Werling et al.'s sampling planner on the world model.
"""

from __future__ import annotations

from typing import Any

from sb3_irp.policies.common import ReferencePolicy, World, action_of, goal_of, lane_centres
from sb3_irp.policies.lane_keeper import LaneKeeperPolicy
from sb3_irp.policies.lattice import LatticePolicy
from sb3_irp.policies.uniform import RandomPolicy
from sb3_irp.policies.zero import ZeroPolicy

#: policy name -> class
POLICIES: dict[str, type[ReferencePolicy]] = {
    "zero": ZeroPolicy,
    "random": RandomPolicy,
    "lane_keeper": LaneKeeperPolicy,
    "lattice": LatticePolicy,
}


def make_policy(name: str, **kwargs: Any) -> ReferencePolicy:
    """The reference policy called ``name`` (one of :data:`POLICIES`); ``ValueError`` for another name."""
    if name not in POLICIES:
        raise ValueError(f"unknown policy {name!r}; expected one of {', '.join(POLICIES)}")
    return POLICIES[name](**kwargs)


__all__ = [
    "POLICIES",
    "LaneKeeperPolicy",
    "LatticePolicy",
    "RandomPolicy",
    "ReferencePolicy",
    "World",
    "ZeroPolicy",
    "action_of",
    "goal_of",
    "lane_centres",
    "make_policy",
]
