"""Vehicles of the IRP scenarios: the ego's kinematic bicycle, parked cars and randomly lane-changing traffic.

All three are highway-env vehicles on a straight road (see :class:`StraightRoad`), so highway-env's
simulation, IDM/MOBIL interactions and rendering work unchanged. The lane lookup that highway-env runs
after every state update (``get_closest_lane_index`` over all lanes) is replaced by an O(1) lookup that
gives the same answer on parallel straight lanes.
"""

from __future__ import annotations

import math

import numpy as np
from highway_env import utils
from highway_env.road.lane import LineType, StraightLane
from highway_env.road.road import Road, RoadNetwork
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.graphics import VehicleGraphics
from highway_env.vehicle.kinematics import Vehicle

from sb3_irp.world.layout import EGO_D, EGO_D_DOT, EGO_HEADING, EGO_S, EGO_S_DOT

LANE_WIDTH = StraightLane.DEFAULT_WIDTH  # 4 m


class StraightRoad(Road):
    """A highway-env :class:`Road` of ``lanes`` parallel straight lanes along ``+x`` from ``x = 0``.

    Lane ``i`` has its centre at ``y = i * LANE_WIDTH`` (highway-env's ``straight_road_network`` layout):
    lane 0 is the leftmost lane (smallest ``y``), ``y`` grows to the right of travel.
    """

    def __init__(self, lanes: int, length: float, speed_limit: float, np_random, record_history: bool = False):
        net = RoadNetwork()
        for i in range(lanes):
            line_types = [
                LineType.CONTINUOUS_LINE if i == 0 else LineType.STRIPED,
                LineType.CONTINUOUS_LINE if i == lanes - 1 else LineType.NONE,
            ]
            net.add_lane(
                "0",
                "1",
                StraightLane([0.0, i * LANE_WIDTH], [length, i * LANE_WIDTH], line_types=line_types, speed_limit=speed_limit),
            )
        super().__init__(network=net, np_random=np_random, record_history=record_history)
        self.lanes_count = lanes
        self.length = float(length)
        self.lane_centres = LANE_WIDTH * np.arange(lanes, dtype=np.float64)
        self._lane_indices = [("0", "1", i) for i in range(lanes)]
        self._lanes = net.graph["0"]["1"]

    def lane_id_at(self, y: float) -> int:
        """Index of the lane whose centre is closest to ``y`` (ties go to the lower index, as argmin)."""
        i = math.floor(y / LANE_WIDTH + 0.5)
        # exact tie (y half-way between two centres): highway-env's argmin picks the first lane
        if i > 0 and y - (i - 0.5) * LANE_WIDTH == 0.0:
            i -= 1
        return min(max(i, 0), self.lanes_count - 1)

    def neighbour_vehicles(self, vehicle, lane_index=None):
        """Preceding and following vehicle on a lane: highway-env's search specialised to straight lanes.

        Same result as :meth:`Road.neighbour_vehicles` on this network (one segment, so no connected
        lanes): a vehicle is on the lane if ``|y - y_lane| <= width / 2 + 1`` and
        ``-5 <= x < length + 5``; longitudinal lane coordinates are ``x``.
        """
        lane_index = lane_index or vehicle.lane_index
        if not lane_index:
            return None, None
        y_lane = self.lane_centres[lane_index[2]]
        half = 0.5 * LANE_WIDTH + 1.0
        x_max = self.length + StraightLane.VEHICLE_LENGTH
        s = vehicle.position[0]
        s_front = s_rear = None
        v_front = v_rear = None
        for v in self.vehicles + self.objects:
            if v is vehicle:
                continue
            x, y = v.position
            if abs(y - y_lane) > half or not (-StraightLane.VEHICLE_LENGTH <= x < x_max):
                continue
            if s <= x and (s_front is None or x <= s_front):
                s_front, v_front = x, v
            if x < s and (s_rear is None or x > s_rear):
                s_rear, v_rear = x, v
        return v_front, v_rear

    def edges_y(self) -> tuple[float, float]:
        """``y`` of the left and right road edges (m)."""
        return -0.5 * LANE_WIDTH, (self.lanes_count - 0.5) * LANE_WIDTH


class _FastLaneMixin:
    """O(1) ``lane_index`` update on a :class:`StraightRoad` (same result as highway-env's argmin).

    highway-env's ``get_closest_lane_index`` minimises ``|lateral| + longitudinal overshoot + |angle|``
    over all lanes; on parallel straight lanes the last two terms are equal for every lane, so the
    minimiser is the lane whose centre is closest in ``y``.
    """

    def on_state_update(self) -> None:
        road = self.road
        if isinstance(road, StraightRoad):
            i = road.lane_id_at(self.position[1])
            self.lane_index = road._lane_indices[i]
            self.lane = road._lanes[i]
            if road.record_history:
                self.history.appendleft(self.create_from(self))
        else:  # pragma: no cover - generic roads
            super().on_state_update()

    def lane_distance_to(self, other, lane=None) -> float:
        if not other:
            return np.nan
        if lane is None and isinstance(self.road, StraightRoad):
            return other.position[0] - self.position[0]  # longitudinal lane coordinate is x
        return super().lane_distance_to(other, lane)

    def _is_colliding(self, other, dt):
        # highway-env's spherical pre-check, without the per-call numpy overhead
        dx, dy = other.position[0] - self.position[0], other.position[1] - self.position[1]
        if math.hypot(dx, dy) > 0.5 * (self.diagonal + other.diagonal) + self.speed * dt:
            return False, False, np.zeros(2)
        return super()._is_colliding(other, dt)


class EgoVehicle(_FastLaneMixin, Vehicle):
    """The ego: highway-env's kinematic bicycle driven by ``(acceleration, steering)``.

    * The speed is kept in ``[MIN_SPEED, MAX_SPEED] = [0, 20]`` m/s by clipping after each step, so
      braking stops the car instead of reversing it (highway-env's own ``speed_range`` only bounds the
      acceleration softly and lets the speed go negative for a step).
    * ``set_next_state`` makes the next :meth:`step` place the vehicle exactly (perfect tracking).
    * After each step, :attr:`effective_acceleration` (speed change / dt, after clipping) and
      :attr:`yaw_rate` (of the velocity direction, ``v sin(beta) / (L/2)``) give the Frenet
      accelerations of the bicycle (see :meth:`frenet`).
    """

    MIN_SPEED = 0.0
    MAX_SPEED = 20.0

    def __init__(self, road, position, heading: float = 0.0, speed: float = 0.0):
        super().__init__(road, position, heading, speed)
        self.color = VehicleGraphics.EGO_COLOR
        self.effective_acceleration = 0.0
        self.yaw_rate = 0.0
        self._next_state: tuple[float, float, float, float] | None = None
        # The ego's collisions are decided by the world model's reward (oriented boxes at policy steps),
        # not by highway-env's physics: it must not be pushed around or flagged by highway-env.
        self.collidable = False

    def set_next_state(self, x: float, y: float, heading: float, speed: float) -> None:
        """Place the vehicle at this state on the next :meth:`step` (instead of integrating)."""
        self._next_state = (x, y, heading, speed)

    def place(self, state: np.ndarray, y_ref: float) -> None:
        """:meth:`set_next_state` from a Frenet ego state ``[9]`` (``d`` relative to ``y_ref``): position
        ``(s, d + y_ref)``, its heading, speed ``hypot(s_dot, d_dot)``."""
        self.set_next_state(
            float(state[EGO_S]),
            float(state[EGO_D]) + y_ref,
            float(state[EGO_HEADING]),
            math.hypot(state[EGO_S_DOT], state[EGO_D_DOT]),
        )

    def step(self, dt: float) -> None:
        if self._next_state is not None:
            x, y, heading, speed = self._next_state
            self._next_state = None
            self.effective_acceleration = (speed - self.speed) / dt
            self.yaw_rate = 0.0
            self.position[0] = x
            self.position[1] = y
            self.heading = heading
            self.speed = speed
            self.action["steering"] = 0.0
            self.action["acceleration"] = self.effective_acceleration
            self.on_state_update()
            return
        delta = float(self.action["steering"])
        acc = float(self.action["acceleration"])
        beta = math.atan(0.5 * math.tan(delta))
        v = self.speed
        psi = self.heading + beta
        self.position[0] += v * math.cos(psi) * dt
        self.position[1] += v * math.sin(psi) * dt
        self.heading += v * math.sin(beta) / (0.5 * self.LENGTH) * dt
        new_speed = min(max(v + acc * dt, self.MIN_SPEED), self.MAX_SPEED)
        self.effective_acceleration = (new_speed - v) / dt
        self.speed = new_speed
        self.yaw_rate = new_speed * math.sin(beta) / (0.5 * self.LENGTH)
        self.on_state_update()

    def frenet(self, y_ref: float, out: np.ndarray) -> np.ndarray:
        """Write the ego world vector (``layout`` order) into ``out [9]`` and return it.

        ``psi = heading + beta`` is the direction of the velocity; ``s_dot, d_dot = v (cos, sin) psi``
        and the accelerations are the time derivatives of that velocity under the last applied input:
        ``(s_ddot, d_ddot) = a (cos, sin) psi + v psi_dot (-sin, cos) psi``.
        """
        beta = math.atan(0.5 * math.tan(float(self.action["steering"])))
        psi = self.heading + beta
        c, s = math.cos(psi), math.sin(psi)
        v, a, w = self.speed, self.effective_acceleration, self.yaw_rate
        out[0] = self.position[0]
        out[1] = self.position[1] - y_ref
        out[2] = v * s
        out[3] = a * s + v * w * c
        out[4] = v * c
        out[5] = a * c - v * w * s
        out[6] = self.heading
        out[7] = self.LENGTH
        out[8] = self.WIDTH
        return out


class ParkedVehicle(_FastLaneMixin, Vehicle):
    """A static obstacle: a car with speed 0 that never moves (not even when hit)."""

    def __init__(self, road, position, heading: float = 0.0):
        super().__init__(road, position, heading, 0.0)
        self.color = (110, 110, 110)
        # others check their collisions against it; it has nothing to check itself
        self.check_collisions = False

    def act(self, action=None) -> None:
        return

    def step(self, dt: float) -> None:
        self.impact = None


class RandomLaneChangeVehicle(_FastLaneMixin, IDMVehicle):
    """IDM/MOBIL traffic that also changes lanes at random, cuts in on the ego and changes speed.

    At each lane-change decision (every ``LANE_CHANGE_DELAY`` = 1 s, as in highway-env), with probability
    :attr:`lane_change_probability` the vehicle picks a random adjacent lane and starts a change to it if
    the change is *MOBIL-safe* (neither the new follower nor the vehicle itself would have to brake harder
    than ``LANE_CHANGE_MAX_BRAKING_IMPOSED``), whatever the incentive; otherwise it runs plain MOBIL.
    This makes predictions that assume lane keeping wrong now and then, which the uncertainty model
    accounts for (``prediction_error``). Measured (``scripts/bench_env.py``, ``irp-traffic-v0``, ego keeping
    its lane): ~1.5 completed lane changes per vehicle-minute at ``p = 0`` (plain MOBIL), ~5 at 0.1, ~7 at
    0.2, ~10 at 0.3. Lane changes are smoother than highway-env's default
    (``TAU_LATERAL`` 1.0 s instead of 0.6 s; ``KP_LATERAL`` is derived from it at class definition in
    highway-env, so it is re-derived here).

    **Cut-ins.** At each decision, with probability :attr:`ignore_ego_probability` the safety checks
    (random changes and MOBIL) treat the ego as absent when it would be the new follower: the change
    then only needs a bumper gap of :attr:`cut_in_gap` (m) ahead of the ego, so the ego has to brake or
    swerve. Other participants are always respected, and every participant still brakes (IDM) for the
    ego once it is ahead in its lane.

    **Speed changes.** At each 1-s decision, with probability :attr:`speed_change_probability` the
    target speed is redrawn uniformly in :attr:`speed_change_range` (m/s); IDM then accelerates or
    brakes towards it (up to highway-env's ``ACC_MAX`` = 6 m/s^2): a low new target is a brake event.

    Random draws use ``road.np_random`` (the traffic generator), and only for the behaviours whose
    probability is positive, so that the default stream of plain random lane changes is unchanged.
    """

    TAU_LATERAL = 1.0  # [s]
    KP_LATERAL = 1.0 / TAU_LATERAL  # [1/s]
    SPEED_CHANGE_DELAY = 1.0  # [s]

    def __init__(
        self,
        road,
        position,
        heading: float = 0.0,
        speed: float = 0.0,
        target_lane_index=None,
        target_speed: float | None = None,
        route=None,
        enable_lane_change: bool = True,
        timer: float | None = None,
        lane_change_probability: float = 0.2,
        ignore_ego_probability: float = 0.0,
        cut_in_gap: float = 3.0,
        speed_change_probability: float = 0.0,
        speed_change_range: tuple[float, float] = (8.0, 13.0),
    ):
        super().__init__(road, position, heading, speed, target_lane_index, target_speed, route, enable_lane_change, timer)
        self.lane_change_probability = float(lane_change_probability)
        self.ignore_ego_probability = float(ignore_ego_probability)
        self.cut_in_gap = float(cut_in_gap)
        self.speed_change_probability = float(speed_change_probability)
        self.speed_change_range = (float(speed_change_range[0]), float(speed_change_range[1]))
        #: what the spawner placed it for (``"free"``, ``"leader"``, ``"target_lane"``, ``"passing_lane"``)
        self.role = "free"
        #: number of lane changes started (for statistics)
        self.lane_changes = 0
        #: bumper gaps (m) ahead of the ego of the lane changes that ignored it (cut-ins), when they started
        self.cut_in_gaps: list[float] = []
        self._ignore_ego = False
        self._speed_timer = 0.0

    def keep_lane(self) -> None:
        """Never change lanes and never change speed (a slow leader the ego must follow or pass)."""
        self.enable_lane_change = False
        self.lane_change_probability = 0.0
        self.ignore_ego_probability = 0.0
        self.speed_change_probability = 0.0

    # -- highway-env's controllers, specialised to straight lanes along +x with plain floats ----------
    def step(self, dt: float) -> None:
        """``IDMVehicle.step`` + ``Vehicle.step`` (same kinematic bicycle), with math instead of numpy;
        plus the random speed changes."""
        self.timer += dt
        if self.speed_change_probability > 0:
            self._speed_timer += dt
            if self._speed_timer >= self.SPEED_CHANGE_DELAY - 1e-9:
                self._speed_timer = 0.0
                rng = self.road.np_random
                if rng.uniform() < self.speed_change_probability:
                    self.target_speed = float(rng.uniform(*self.speed_change_range))
        self.clip_actions()
        beta = math.atan(0.5 * math.tan(self.action["steering"]))
        v, psi = self.speed, self.heading + beta
        self.position[0] += v * math.cos(psi) * dt
        self.position[1] += v * math.sin(psi) * dt
        if self.impact is not None:
            self.position += self.impact
            self.crashed = True
            self.impact = None
        self.heading += v * math.sin(beta) / (0.5 * self.LENGTH) * dt
        self.speed += self.action["acceleration"] * dt
        self.on_state_update()

    def steering_control(self, target_lane_index) -> float:
        """``ControlledVehicle.steering_control`` on a straight lane (lane heading 0, lateral = y - y_lane)."""
        if not isinstance(self.road, StraightRoad):  # pragma: no cover
            return super().steering_control(target_lane_index)
        lateral = self.position[1] - self.road.lane_centres[target_lane_index[2]]
        speed = utils.not_zero(self.speed)
        heading_command = math.asin(min(max(-self.KP_LATERAL * lateral / speed, -1.0), 1.0))
        heading_ref = min(max(heading_command, -math.pi / 4), math.pi / 4)
        heading_rate_command = self.KP_HEADING * (((heading_ref - self.heading) + math.pi) % (2 * math.pi) - math.pi)
        slip_angle = math.asin(min(max(0.5 * self.LENGTH / speed * heading_rate_command, -1.0), 1.0))
        steering_angle = math.atan(2 * math.tan(slip_angle))
        return float(min(max(steering_angle, -self.MAX_STEERING_ANGLE), self.MAX_STEERING_ANGLE))

    def acceleration(self, ego_vehicle, front_vehicle=None, rear_vehicle=None) -> float:
        """IDM acceleration (``IDMVehicle.acceleration``) with plain floats."""
        if not ego_vehicle or not isinstance(ego_vehicle, Vehicle):
            return 0
        target = getattr(ego_vehicle, "target_speed", 0)
        if ego_vehicle.lane and ego_vehicle.lane.speed_limit is not None:
            target = min(max(target, 0), ego_vehicle.lane.speed_limit)
        acc = self.COMFORT_ACC_MAX * (1 - (max(ego_vehicle.speed, 0) / abs(utils.not_zero(target))) ** self.DELTA)
        if front_vehicle:
            d = ego_vehicle.lane_distance_to(front_vehicle)
            acc -= self.COMFORT_ACC_MAX * (self.desired_gap(ego_vehicle, front_vehicle) / utils.not_zero(d)) ** 2
        return acc

    def desired_gap(self, ego_vehicle, front_vehicle=None, projected: bool = True) -> float:
        """IDM desired gap (``IDMVehicle.desired_gap``) with plain floats."""
        ab = -self.COMFORT_ACC_MAX * self.COMFORT_ACC_MIN
        if projected:
            c, s = math.cos(ego_vehicle.heading), math.sin(ego_vehicle.heading)
            fc, fs = math.cos(front_vehicle.heading), math.sin(front_vehicle.heading)
            dv = (ego_vehicle.speed * c - front_vehicle.speed * fc) * c + (
                ego_vehicle.speed * s - front_vehicle.speed * fs
            ) * s
        else:
            dv = ego_vehicle.speed - front_vehicle.speed
        return self.DISTANCE_WANTED + ego_vehicle.speed * self.TIME_WANTED + ego_vehicle.speed * dv / (2 * math.sqrt(ab))

    def change_lane_policy(self) -> None:
        if self.lane_index != self.target_lane_index:
            super().change_lane_policy()  # ongoing change: highway-env's abort logic
            return
        if not utils.do_every(self.LANE_CHANGE_DELAY, self.timer):
            return
        self.timer = 0
        if abs(self.speed) < 1:
            return
        candidates = [
            i
            for i in self.road.network.side_lanes(self.lane_index)
            if self.road.network.get_lane(i).is_reachable_from(self.position)
        ]
        if not candidates:
            return
        rng = self.road.np_random
        self._ignore_ego = self.ignore_ego_probability > 0 and rng.uniform() < self.ignore_ego_probability
        try:
            if self.lane_change_probability > 0 and rng.uniform() < self.lane_change_probability:
                lane_index = candidates[int(rng.integers(len(candidates)))]
                if self._safe_change(lane_index):
                    self._start_change(lane_index)
                return
            for lane_index in candidates:
                if self.mobil(lane_index):
                    self._start_change(lane_index)
                    return
        finally:
            self._ignore_ego = False

    def _start_change(self, lane_index) -> None:
        if self._ignore_ego:
            follower = self.road.neighbour_vehicles(self, lane_index)[1]
            if isinstance(follower, EgoVehicle):
                self.cut_in_gaps.append(self._gap_ahead_of(follower))
        self.target_lane_index = lane_index
        self.lane_changes += 1

    def _new_neighbours(self, lane_index):
        """New leader and follower in ``lane_index``; while ignoring the ego, an ego follower is dropped
        (``None``) if the bumper gap ahead of it is at least :attr:`cut_in_gap`."""
        preceding, following = self.road.neighbour_vehicles(self, lane_index)
        if self._ignore_ego and isinstance(following, EgoVehicle) and self._gap_ahead_of(following) >= self.cut_in_gap:
            following = None
        return preceding, following

    def _gap_ahead_of(self, follower) -> float:
        """Bumper-to-bumper gap (m) between ``follower`` and this vehicle ahead of it."""
        return self.position[0] - follower.position[0] - 0.5 * (self.LENGTH + follower.LENGTH)

    def _safe_change(self, lane_index) -> bool:
        """MOBIL's safety criterion alone: no one (incl. self) must brake harder than allowed."""
        new_preceding, new_following = self._new_neighbours(lane_index)
        if self.acceleration(ego_vehicle=new_following, front_vehicle=self) < -self.LANE_CHANGE_MAX_BRAKING_IMPOSED:
            return False
        return self.acceleration(ego_vehicle=self, front_vehicle=new_preceding) >= -self.LANE_CHANGE_MAX_BRAKING_IMPOSED

    def mobil(self, lane_index) -> bool:
        """highway-env's MOBIL; while ignoring the ego, the ego is not a new follower to protect."""
        if not self._ignore_ego:
            return super().mobil(lane_index)
        return _mobil_without(self, *self._new_neighbours(lane_index))


def _mobil_without(v: RandomLaneChangeVehicle, new_preceding, new_following) -> bool:
    """``IDMVehicle.mobil`` with the given new neighbours (``new_following`` None: nobody to protect)."""
    new_following_a = v.acceleration(ego_vehicle=new_following, front_vehicle=new_preceding)
    new_following_pred_a = v.acceleration(ego_vehicle=new_following, front_vehicle=v)
    if new_following_pred_a < -v.LANE_CHANGE_MAX_BRAKING_IMPOSED:
        return False
    old_preceding, old_following = v.road.neighbour_vehicles(v)
    self_pred_a = v.acceleration(ego_vehicle=v, front_vehicle=new_preceding)
    if v.route and v.route[0][2] is not None:  # pragma: no cover - no routes on the straight road
        return False
    self_a = v.acceleration(ego_vehicle=v, front_vehicle=old_preceding)
    old_following_a = v.acceleration(ego_vehicle=old_following, front_vehicle=v)
    old_following_pred_a = v.acceleration(ego_vehicle=old_following, front_vehicle=old_preceding)
    jerk = (
        self_pred_a - self_a + v.POLITENESS * (new_following_pred_a - new_following_a + old_following_pred_a - old_following_a)
    )
    return jerk >= v.LANE_CHANGE_MIN_ACC_GAIN


def lane_changes_per_minute(env, seeds, action: np.ndarray, max_steps: int | None = None) -> float:
    """Lane changes per vehicle-minute of the traffic of an ``IRPEnv`` (unwrapped), over seeded episodes.

    Each episode is driven with the fixed ``action`` until it ends (or ``max_steps`` policy steps); a
    change is a step at which a participant's lane index differs from the previous step's.
    """
    changes, vehicle_seconds = 0, 0.0
    for seed in seeds:
        env.reset(seed=seed)
        lanes = {id(v): v.lane_index for v in env._others}
        steps = 0
        while max_steps is None or steps < max_steps:
            _, _, term, trunc, _ = env.step(action)
            steps += 1
            for v in env._others:
                changes += v.lane_index != lanes[id(v)]
                lanes[id(v)] = v.lane_index
            vehicle_seconds += len(env._others) * env.world_spec.dt
            if term or trunc:
                break
    return changes / (vehicle_seconds / 60.0)
