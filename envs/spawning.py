"""Spawning the scene of an IRP episode: static obstacles and traffic, by rejection sampling (no overlaps).

Everything is drawn from the scene generator passed in (the env's ``np_random``). Counts are maxima:
each episode draws a count uniformly in ``[1, max]`` (0 if the maximum is 0), as in the paper
("a maximum of two static obstacles", "a maximum of five traffic participants").

Traffic participants take roles in this order (each from the drawn count, so the maxima hold):

1. with obstacles: ``passing_lane_traffic`` participants in a lane next to the obstacles, behind the
   first obstacle (they run in the lane the ego needs to pass them, so the overtake needs timing);
2. with a target lane other than the ego's (scenario 3): ``target_lane_traffic`` participants in the
   target lane within ``target_lane_s_range`` of the ego at ``target_lane_speed`` (the change needs a gap);
3. without obstacles, with probability ``leader_probability``: a slower leader in the target lane
   (``leader_lane``) ahead of the ego (``leader_s_range``, ``leader_speed``), which keeps its lane: it must be followed or
   passed in time;
4. the rest anywhere on the road (any lane, ``traffic_s_range``, ``traffic_speed``).

A candidate position is redrawn (up to 200 times) until its footprint is clear of everything placed
before it (:meth:`Footprint.clear_of`). A participant whose role's range has no room left becomes an
ordinary one (role 4); one that cannot be placed at all is dropped with a warning.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from typing import Any

import numpy as np

from envs.vehicles import LANE_WIDTH, ParkedVehicle, RandomLaneChangeVehicle, StraightRoad

ATTEMPTS = 200


def draw_count(rng: np.random.Generator, maximum: int) -> int:
    """ "Up to ``maximum``": uniform in ``[1, maximum]`` (0 when ``maximum`` is 0)."""
    return int(rng.integers(1, maximum + 1)) if maximum > 0 else 0


@dataclasses.dataclass
class Footprint:
    """A spawned box for rejection sampling (x, y highway-env; heading rad; size m; speed m/s)."""

    x: float
    y: float
    heading: float
    length: float
    width: float
    speed: float

    #: clearance between axis-aligned bounding boxes (m): along the road, across
    MARGIN_X = 2.0
    MARGIN_Y = 0.3
    #: same-lane gap (m, bumper to bumper) a follower needs: GAP_MIN + GAP_TIME * closing speed
    GAP_MIN = 8.0
    GAP_TIME = 2.0

    def half_extents(self) -> tuple[float, float]:
        c, s = abs(math.cos(self.heading)), abs(math.sin(self.heading))
        return 0.5 * (self.length * c + self.width * s), 0.5 * (self.length * s + self.width * c)

    def lanes(self) -> tuple[int, int]:
        """First and last lane (index, lane ``i`` centred at ``y = 4 i``) the bounding box reaches into."""
        _, ey = self.half_extents()
        return math.floor((self.y - ey) / LANE_WIDTH + 0.5), math.floor((self.y + ey) / LANE_WIDTH + 0.5)

    def clear_of(self, other: Footprint) -> bool:
        """No overlap of the bounding boxes (with margins), and a safe gap when sharing a lane.

        Bounding boxes of the rotated rectangles contain them, so clear boxes never overlap. When both
        reach into a common lane (a car straddling two lanes occupies both), the follower must be able to
        brake comfortably for the leader (static obstacles and the slow ego included):
        ``gap >= GAP_MIN + GAP_TIME * max(0, v_follower - v_leader)``.
        """
        ax, ay = self.half_extents()
        bx, by = other.half_extents()
        if abs(self.x - other.x) < ax + bx + self.MARGIN_X and abs(self.y - other.y) < ay + by + self.MARGIN_Y:
            return False
        (a_lo, a_hi), (b_lo, b_hi) = self.lanes(), other.lanes()
        if a_lo <= b_hi and b_lo <= a_hi:
            lead, follow = (self, other) if self.x >= other.x else (other, self)
            gap = lead.x - follow.x - 0.5 * (lead.length + follow.length)
            if gap < self.GAP_MIN + self.GAP_TIME * max(0.0, follow.speed - lead.speed):
                return False
        return True


def spawn_obstacles(
    road: StraightRoad, rng: np.random.Generator, c: dict[str, Any], lane: int, placed: list[Footprint]
) -> list[float]:
    """Up to ``obstacles_count`` parked cars in ``lane``; returns their ``x`` (m)."""
    n = draw_count(rng, c["obstacles_count"])
    lo, hi = c["obstacle_s_range"]
    dev, hdev = c["obstacle_lateral_deviation"], c["obstacle_heading_deviation"]
    s0 = c["ego_start_s"]
    xs = []
    for i in range(n):
        for _attempt in range(ATTEMPTS):
            x = s0 + rng.uniform(lo, hi)
            y = road.lane_centres[lane] + rng.uniform(-dev, dev)
            h = rng.uniform(-hdev, hdev)
            f = Footprint(x, y, h, ParkedVehicle.LENGTH, ParkedVehicle.WIDTH, 0.0)
            if all(f.clear_of(p) for p in placed):
                placed.append(f)
                road.vehicles.append(ParkedVehicle(road, [x, y], h))
                xs.append(x)
                break
        else:
            warnings.warn(f"could not place obstacle {i + 1} of {n} without overlap: scene too crowded", stacklevel=3)
    return xs


def traffic_behaviour(c: dict[str, Any]) -> dict[str, float]:
    """The :class:`RandomLaneChangeVehicle` keyword arguments of the config's traffic behaviour."""
    return {
        "lane_change_probability": c["lane_change_probability"],
        "ignore_ego_probability": c["ignore_ego_probability"],
        "cut_in_gap": c["cut_in_gap"],
        "speed_change_probability": c["speed_change_probability"],
        "speed_change_range": tuple(c["speed_change_range"]),
    }


def traffic_roles(
    c: dict[str, Any], rng: np.random.Generator, lanes: int, ego_lane: int, target_lane: int, obstacle_xs: list[float]
) -> list[tuple[str, list[int], tuple[float, float], tuple[float, float]]]:
    """The drawn participants as ``(role, lanes to draw from, s range rel. to the ego start, speed range)``."""
    n = draw_count(rng, c["traffic_count"])
    roles = []
    if obstacle_xs:
        side = [i for i in (ego_lane - 1, ego_lane + 1) if 0 <= i < lanes]
        if side:
            lane = side[int(rng.integers(len(side)))]
            first = min(obstacle_xs) - c["ego_start_s"]
            lo = c["traffic_s_range"][0]
            for _ in range(min(c["passing_lane_traffic"], n)):
                roles.append(("passing_lane", [lane], (lo, max(lo, first)), tuple(c["traffic_speed"])))
    elif target_lane != ego_lane:
        for _ in range(min(c["target_lane_traffic"], n)):
            roles.append(("target_lane", [target_lane], tuple(c["target_lane_s_range"]), tuple(c["target_lane_speed"])))
    if not obstacle_xs and len(roles) < n and rng.uniform() < c["leader_probability"]:
        lane = target_lane if c["leader_lane"] == "target" else ego_lane
        roles.append(("leader", [lane], tuple(c["leader_s_range"]), tuple(c["leader_speed"])))
    while len(roles) < n:
        roles.append(("free", list(range(lanes)), tuple(c["traffic_s_range"]), tuple(c["traffic_speed"])))
    return roles


def spawn_traffic(
    road: StraightRoad,
    rng: np.random.Generator,
    c: dict[str, Any],
    ego_lane: int,
    target_lane: int,
    obstacle_xs: list[float],
    placed: list[Footprint],
) -> None:
    """Up to ``traffic_count`` participants in the roles of :func:`traffic_roles`, clear of ``placed``."""
    roles = traffic_roles(c, rng, road.lanes_count, ego_lane, target_lane, obstacle_xs)
    free = (list(range(road.lanes_count)), tuple(c["traffic_s_range"]), tuple(c["traffic_speed"]))
    behaviour = traffic_behaviour(c)
    for i, (role, lanes, s_range, v_range) in enumerate(roles):
        placed_car = _place(road, rng, c, lanes, s_range, v_range, placed)
        if placed_car is None and role != "free":  # no room in the role's range: an ordinary participant instead
            role = "free"
            placed_car = _place(road, rng, c, *free, placed)
        if placed_car is None:
            warnings.warn(
                f"could not place traffic participant {i + 1} of {len(roles)} without overlap: scene too crowded",
                stacklevel=3,
            )
            continue
        x, y, speed = placed_car
        v = RandomLaneChangeVehicle(road, [x, y], 0.0, speed, target_speed=speed, **behaviour)
        v.role = role
        if role == "leader":
            v.keep_lane()
        road.vehicles.append(v)


def _place(
    road: StraightRoad,
    rng: np.random.Generator,
    c: dict[str, Any],
    lanes: list[int],
    s_range: tuple[float, float],
    v_range: tuple[float, float],
    placed: list[Footprint],
) -> tuple[float, float, float] | None:
    """Rejection-sample ``(x, y, speed)`` of a participant clear of ``placed`` (appended), or None."""
    s0 = c["ego_start_s"]
    for _attempt in range(ATTEMPTS):
        lane = lanes[int(rng.integers(len(lanes)))]
        x = s0 + rng.uniform(*s_range)
        speed = rng.uniform(*v_range)
        y = float(road.lane_centres[lane])
        f = Footprint(x, y, 0.0, RandomLaneChangeVehicle.LENGTH, RandomLaneChangeVehicle.WIDTH, speed)
        if all(f.clear_of(p) for p in placed):
            placed.append(f)
            return x, y, speed
    return None
