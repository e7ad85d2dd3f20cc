"""``lane_keeper``: the cautious driver. It heads for the target lane's centre (``d_target = 0``) and
never changes lane on its own; its speed follows the Intelligent Driver Model (Treiber et al. 2000)
behind the leader in its lane.

Leader: the nearest present participant ahead (centre ``s`` beyond the ego's) whose lateral extent
(``(l |sin h| + w |cos h|) / 2`` about its centre, at the perceived present, step 0 of the world)
overlaps the corridor the ego sweeps from its ``d`` to the target lane's centre, widened by half the
ego's width. With bumper gap ``g = s_l - s - (l_l + l) / 2`` (m), speed ``v`` and leader speed ``v_l``::

    s* = s0 + max(0, v T_h + v (v - v_l) / (2 sqrt(a b)))
    a_idm = a (1 - (v / v0)^4 - (s* / g)^2)        (no leader: the last term is 0)

clipped to ``[-b_max, a]``, with ``v0`` the road's desired speed. The goal comes from an IDM rollout
over ``T_goal``: the ego integrates ``a_idm`` in steps of the policy period ``dt`` (speed kept
``>= 0``) behind the leader's *predicted* positions and speeds (the world's ``others[k, j]``, held
at the last predicted step), and the goal is ``(T_goal, 0, s(T_goal), v(T_goal))``. A goal with a
position (not only a speed) lets re-planning every step stop the car behind a parked one: a
speed-only goal re-planned every ``dt`` with a fixed ``T`` decays the speed with a time constant of
``1.5 T`` (the quintic's steady state), too slow to stop. Defaults: ``a = 1.5``, ``b = 3``,
``b_max = 6`` m/s^2, ``s0 = 4`` m, ``T_h = 1.5`` s, ``T_goal = 2.5`` s.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from sb3_irp.policies.common import ReferencePolicy, World, action_of
from sb3_irp.world.layout import (
    EGO_D,
    EGO_LENGTH,
    EGO_S,
    EGO_S_DOT,
    EGO_WIDTH,
    OTH_D,
    OTH_HEADING,
    OTH_LENGTH,
    OTH_S,
    OTH_V_S,
    OTH_WIDTH,
    ROAD_V_DES,
    WorldSpec,
)


def lateral_half_extent(others: np.ndarray) -> np.ndarray:
    """Half the lateral extent (m) of boxes ``[..., 7]`` at their headings: ``(l |sin h| + w |cos h|) / 2``."""
    h = others[..., OTH_HEADING]
    return 0.5 * (others[..., OTH_LENGTH] * np.abs(np.sin(h)) + others[..., OTH_WIDTH] * np.abs(np.cos(h)))


def leader(world: World, d_target: float = 0.0) -> int | None:
    """Slot of the nearest participant ahead in the corridor from the ego's ``d`` to ``d_target`` (or None)."""
    ego, others, mask = world["ego"], world["others"][:, 0], world["mask"]
    half_w = 0.5 * float(ego[EGO_WIDTH])
    lo = min(float(ego[EGO_D]), d_target) - half_w
    hi = max(float(ego[EGO_D]), d_target) + half_w
    ext = lateral_half_extent(others)
    inside = (others[:, OTH_D] + ext > lo) & (others[:, OTH_D] - ext < hi)
    ahead = others[:, OTH_S] > ego[EGO_S]
    cand = np.flatnonzero((mask > 0.5) & inside & ahead)
    if cand.size == 0:
        return None
    return int(cand[np.argmin(others[cand, OTH_S])])


class LaneKeeperPolicy(ReferencePolicy):
    name = "lane_keeper"

    def __init__(
        self,
        accel: float = 1.5,
        comfort_brake: float = 3.0,
        max_brake: float = 6.0,
        min_gap: float = 4.0,
        headway: float = 1.5,
        goal_time: float = 2.5,
    ) -> None:
        self.accel, self.comfort_brake, self.max_brake = accel, comfort_brake, max_brake
        self.min_gap, self.headway, self.goal_time = min_gap, headway, goal_time

    def describe(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "accel": self.accel,
            "comfort_brake": self.comfort_brake,
            "max_brake": self.max_brake,
            "min_gap": self.min_gap,
            "headway": self.headway,
            "goal_time": self.goal_time,
        }

    def idm_acceleration(self, v: float, v0: float, gap: float | None, v_lead: float) -> float:
        """The IDM acceleration (m/s^2) at speed ``v`` behind a leader ``gap`` m ahead at ``v_lead`` (None: free road)."""
        v = max(v, 0.0)
        a = self.accel * (1.0 - (v / max(v0, 1e-3)) ** 4)
        if gap is not None:
            brake = 2.0 * math.sqrt(self.accel * self.comfort_brake)
            s_star = self.min_gap + max(0.0, v * self.headway + v * (v - v_lead) / brake)
            a -= self.accel * (s_star / max(gap, 1e-3)) ** 2
        return float(np.clip(a, -self.max_brake, self.accel))

    def rollout(self, world: World, dt: float) -> tuple[float, float]:
        """``(s, v)`` after ``T_goal`` s of IDM driving behind the leader's predicted trajectory."""
        ego = world["ego"]
        v0 = float(world["road"][ROAD_V_DES])
        k = leader(world)
        lead = world["others"][k] if k is not None else None  # [H+1, 7]
        s, v = float(ego[EGO_S]), max(float(ego[EGO_S_DOT]), 0.0)
        steps = max(1, int(round(self.goal_time / dt)))
        for j in range(steps):
            gap, v_lead = None, 0.0
            if lead is not None:
                o = lead[min(j, lead.shape[0] - 1)]
                gap = float(o[OTH_S]) - s - 0.5 * float(o[OTH_LENGTH] + ego[EGO_LENGTH])
                v_lead = float(o[OTH_V_S])
            a = self.idm_acceleration(v, v0, gap, v_lead)
            v_next = max(v + a * dt, 0.0)
            s += 0.5 * (v + v_next) * dt
            v = v_next
        return s, v

    def act(self, world: World, spec: WorldSpec) -> np.ndarray:
        s_goal, v_goal = self.rollout(world, spec.dt)
        goal = np.array([self.goal_time, 0.0, s_goal, v_goal], dtype=np.float32)
        return np.clip(action_of(goal, world, spec), -1.0, 1.0).astype(np.float32)
