"""The interface of the reference policies and the one place where they map actions to goals.

A reference policy reads the world the agent perceived (``info["world"]``: ego ``[9]``, others
``[N, H+1, 7]`` (every participant), mask ``[N]``, road ``[6]``; ``docs/architecture.md``) and returns a normalized goal
action in ``[-1, 1]^4``, which the env turns into a Werling plan exactly as it does for a learner's
action. It never sees the true future, only the env's predictions.

Every conversion between actions and goals goes through :func:`goal_of` and :func:`action_of`, so
that a change of :func:`sb3_irp.world.goal_from_action`'s signature touches one line here.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from sb3_irp.world import action_from_goal, goal_from_action, lane_index_bounds
from sb3_irp.world.layout import ROAD_LANE_WIDTH, WorldSpec

World = dict[str, np.ndarray]


def goal_of(action: np.ndarray, world: World, spec: WorldSpec) -> np.ndarray:
    """Goal ``[..., 4]`` = ``(T, d, s, s_dot)`` of ``action [..., 4]`` from the world's ego (and road)."""
    return goal_from_action(action, world["ego"], world["road"], spec)


def action_of(goal: np.ndarray, world: World, spec: WorldSpec) -> np.ndarray:
    """Action ``[..., 4]`` of ``goal [..., 4]`` (the inverse of :func:`goal_of`, not clipped)."""
    return action_from_goal(goal, world["ego"], world["road"], spec)


def lane_centres(road: np.ndarray) -> np.ndarray:
    """Lateral offsets (m, target-lane ``d``) of the lane centres between the road edges ``D_MIN, D_MAX``.

    The target lane's centre is ``d = 0``; lanes are ``LANE_WIDTH`` apart, so the centres are the
    multiples of the lane width that lie inside the road (:func:`~sb3_irp.world.lane_index_bounds`).
    """
    road = np.asarray(road, dtype=np.float64)
    lo, hi = lane_index_bounds(road)
    return np.arange(int(lo), int(hi) + 1, dtype=np.float64) * float(road[ROAD_LANE_WIDTH])


class ReferencePolicy:
    """A hand-designed goal policy: :meth:`act` maps the perceived world to an action in ``[-1, 1]^4``.

    :meth:`reset` is called with each episode's seed before its first decision (policies with a
    random number generator reseed there, so that an episode is reproducible on its own).
    """

    #: the name ``python -m sb3_irp.evaluate --policy`` knows it by
    name: str = ""

    def reset(self, seed: int | None = None) -> None:
        """Start an episode (``seed``: the episode's seed)."""

    def act(self, world: World, spec: WorldSpec) -> np.ndarray:
        """The action ``[4]`` (float32, in ``[-1, 1]``) for the perceived ``world``."""
        raise NotImplementedError

    def describe(self) -> dict[str, Any]:
        """The policy's parameters, for the evaluation's JSON."""
        return {"name": self.name}
