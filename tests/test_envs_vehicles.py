"""The fast straight-road paths of envs/vehicles.py reproduce highway-env's own implementations."""

from __future__ import annotations

import numpy as np
import pytest
from highway_env.road.road import Road
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.controller import ControlledVehicle
from highway_env.vehicle.kinematics import Vehicle
from highway_env.vehicle.objects import RoadObject

from envs import predictors
from envs.vehicles import EgoVehicle, ParkedVehicle, RandomLaneChangeVehicle, StraightRoad


class SlowRoad(StraightRoad):
    neighbour_vehicles = Road.neighbour_vehicles


class SlowTraffic(RandomLaneChangeVehicle):
    """Same decisions, highway-env's original kinematics, controllers, IDM and lane lookup."""

    step = IDMVehicle.step
    steering_control = ControlledVehicle.steering_control
    acceleration = IDMVehicle.acceleration
    desired_gap = IDMVehicle.desired_gap
    on_state_update = Vehicle.on_state_update
    lane_distance_to = RoadObject.lane_distance_to
    _is_colliding = RoadObject._is_colliding


def build(road_cls, traffic_cls, seed):
    rng = np.random.default_rng(seed)
    road = road_cls(3, 400.0, 50 / 3.6, np.random.default_rng(seed + 100))
    ego = EgoVehicle(road, [60.0, 4.3], 0.05, 3.0)
    road.vehicles.append(ego)
    road.vehicles.append(ParkedVehicle(road, [110.0, 4.2], 0.1))
    for x, lane in ((20.0, 0), (40.0, 1), (75.0, 2), (95.0, 0), (130.0, 1)):
        v = rng.uniform(8, 13)
        road.vehicles.append(traffic_cls(road, [x, 4.0 * lane], 0.0, v, target_speed=v, lane_change_probability=0.3))
    return road, ego


@pytest.mark.parametrize("seed", [0, 1])
def test_fast_paths_match_highway_env(seed):
    fast, ego_f = build(StraightRoad, RandomLaneChangeVehicle, seed)
    slow, ego_s = build(SlowRoad, SlowTraffic, seed)
    changes = 0
    for step in range(600):  # 30 s at 20 Hz
        for ego in (ego_f, ego_s):
            ego.action["acceleration"] = 1.0 if step < 100 else 0.0
            ego.action["steering"] = 0.0
        for road in (fast, slow):
            road.act()
            road.step(0.05)
        for a, b in zip(fast.vehicles, slow.vehicles):
            np.testing.assert_allclose(a.position, b.position, atol=1e-8)
            assert a.heading == pytest.approx(b.heading, abs=1e-9)
            assert a.speed == pytest.approx(b.speed, abs=1e-8)
            assert a.lane_index == b.lane_index
    changes = sum(v.lane_changes for v in fast.vehicles if isinstance(v, RandomLaneChangeVehicle))
    assert changes >= 1


def test_lane_lookup_matches_argmin():
    road = StraightRoad(3, 400.0, 13.9, np.random.default_rng(0))
    for y in np.concatenate([np.linspace(-6, 14, 401), [2.0, 6.0, -2.0, 10.0]]):
        for x in (-3.0, 0.0, 50.0, 399.0, 402.0):
            assert road._lane_indices[road.lane_id_at(y)] == road.network.get_closest_lane_index(np.array([x, y]), 0.1)


def test_ego_frenet_vector_of_the_bicycle():
    road = StraightRoad(3, 400.0, 13.9, np.random.default_rng(0))
    ego = EgoVehicle(road, [60.0, 4.5], 0.1, 10.0)
    ego.action = {"acceleration": 2.0, "steering": 0.05}
    ego.step(0.05)
    w = ego.frenet(4.0, np.empty(9))
    beta = np.arctan(0.5 * np.tan(0.05))
    psi = ego.heading + beta
    assert w[1] == pytest.approx(ego.position[1] - 4.0)
    assert w[4] == pytest.approx(ego.speed * np.cos(psi)) and w[2] == pytest.approx(ego.speed * np.sin(psi))
    # accelerations = derivative of the velocity vector: compare with a finite difference
    v0 = np.array([w[4], w[2]])
    ego.step(1e-5)
    w2 = ego.frenet(4.0, np.empty(9))
    acc_fd = (np.array([w2[4], w2[2]]) - v0) / 1e-5
    np.testing.assert_allclose([w[5], w[3]], acc_fd, atol=1e-3)
    # braking never reverses
    ego.action = {"acceleration": -5.0, "steering": 0.0}
    for _ in range(100):
        ego.step(0.05)
    assert ego.speed == 0.0 and w2[6] == ego.heading


def test_predictors():
    others = np.array(
        [
            [50.0, 0.3, 0.0, 5.0, 2.0, 10.0, 0.0],  # in lane, off centre
            [80.0, 2.5, 0.2, 5.0, 2.0, 9.0, 1.0],  # changing lane towards d = 4
            [90.0, -0.2, 0.3, 5.0, 2.0, 0.0, 0.0],  # parked
        ]
    )
    cv = predictors.constant_velocity(others, 30, 0.1)
    assert cv.shape == (3, 31, 7)
    np.testing.assert_array_equal(cv[:, 0], others)
    np.testing.assert_allclose(cv[:, 30, 0], others[:, 0] + 3.0 * others[:, 5])
    np.testing.assert_allclose(cv[:, 30, 1], others[:, 1] + 3.0 * others[:, 6])
    lf = predictors.lane_following(others, 30, 0.1, np.array([-4.0, 0.0, 4.0]), 1.0)
    np.testing.assert_array_equal(lf[:, 0], others)
    np.testing.assert_allclose(lf[:, :, 0][:2], cv[:, :, 0][:2])  # s at constant speed
    assert abs(lf[0, 30, 1]) < 0.3 * np.exp(-2.9) and lf[1, 30, 1] == pytest.approx(4.0, abs=0.1)
    np.testing.assert_array_equal(lf[2], np.repeat(others[2:3], 31, axis=0))  # parked stays
