"""Traffic that threatens the ego (cut-ins, slower leaders, scenario roles) and the config schema."""

from __future__ import annotations

import pathlib

import gymnasium as gym
import numpy as np
import pytest

import envs
from envs import config as C
from envs.vehicles import RandomLaneChangeVehicle

ZERO_NOISE = {
    "localization_noise": {"position": 0.0, "heading": 0.0, "velocity": 0.0},
    "actuation_noise": {"acceleration": 0.0, "steering": 0.0},
    "detection_noise": {"position": 0.0, "heading": 0.0, "velocity": 0.0},
}
KEEP_LANE_8 = np.array([0.0, 0.0, 0.0, 0.0])  # T = 3 s, d = 0, s_dot = 8.35 m/s
KEEP_LANE_VDES = np.array([-1.0, 0.0, 0.0, 2 * (50 / 3.6) / 16.7 - 1])  # T = 1 s, d = 0, the desired speed


def make(env_id: str, **config):
    return gym.make(env_id, config=config).unwrapped


def traffic(env) -> list[RandomLaneChangeVehicle]:
    return [v for v in env._others if isinstance(v, RandomLaneChangeVehicle)]


# --------------------------------------------------------------------------------------- cut-ins
def run_cut_ins(ignore: float, gap: float, seeds) -> tuple[list[float], list[float]]:
    """Gaps at the start of cut-ins, and the smallest bumper gap of a participant ahead in the ego lane
    after it changed into it, over seeded episodes with the ego keeping its lane at 8.35 m/s."""
    env = make(
        "irp-traffic-v0",
        perfect_tracking=True,
        leader_probability=0.0,
        lane_change_probability=1.0,  # a random change at every decision
        ignore_ego_probability=ignore,
        cut_in_gap=gap,
        speed_change_probability=0.0,
        duration=30.0,
        **ZERO_NOISE,
    )
    starts, after = [], []
    for seed in seeds:
        env.reset(seed=seed)
        lane_y = env.road.lane_centres[env.ego_lane]
        lanes0 = {id(v): v.lane_index[2] for v in traffic(env)}
        for _ in range(150):
            _, _, term, trunc, _ = env.step(KEEP_LANE_8)
            ego_x = env.vehicle.position[0]
            for v in traffic(env):
                # its box overlaps an ego on the lane centre laterally
                arrived = lanes0[id(v)] != env.ego_lane and abs(v.position[1] - lane_y) < v.WIDTH
                if arrived and v.position[0] > ego_x:
                    after.append(v.position[0] - ego_x - v.LENGTH)
            if term or trunc:
                break
        starts += [g for v in traffic(env) for g in v.cut_in_gaps]
    return starts, after


def test_participants_cut_in_at_the_configured_gap():
    gap = 4.0
    starts, after = run_cut_ins(1.0, gap, range(20000, 20012))
    assert len(starts) >= 3, starts
    assert min(starts) >= gap  # never closer than the configured gap
    assert min(starts) < gap + 6.0, starts  # and as close as that: MOBIL's check would not allow it
    assert after and min(after) < gap + 6.0, sorted(after)[:3]  # the cut-in car ends up right in front of the ego
    # without ignoring the ego, no participant starts a change in front of it
    starts0, after0 = run_cut_ins(0.0, gap, range(20000, 20012))
    assert starts0 == []
    assert not after0 or min(after0) > min(after) + 3.0, (after0, after)


# --------------------------------------------------------------------------------------- slower leader
def test_slower_leader_must_be_followed_or_passed():
    env = make("irp-traffic-v0", perfect_tracking=True, traffic_count=1, leader_probability=1.0, **ZERO_NOISE)
    seed = 20000
    env.reset(seed=seed)
    (leader,) = traffic(env)
    assert leader.role == "leader"
    x0, y0, v0 = leader.position[0], leader.position[1], leader.speed
    cfg = env.config
    assert cfg["leader_s_range"][0] <= x0 - cfg["ego_start_s"] <= cfg["leader_s_range"][1]
    assert y0 == env.road.lane_centres[env.ego_lane]
    # an ego that keeps its lane at the desired speed runs into it before the goal
    for _ in range(200):
        _, _, term, trunc, info = env.step(KEEP_LANE_VDES)
        if term or trunc:
            break
    assert term and info["is_collision"]
    ego_x = env.vehicle.position[0]
    assert ego_x < env._road_vec[4] - 20.0  # well before the goal
    assert leader.position[0] - ego_x < leader.LENGTH + 0.5  # bumper to bumper
    assert leader.position[1] == y0  # the leader kept its lane ...
    assert leader.position[0] == pytest.approx(x0 + v0 * env.time, abs=1e-6)  # ... and its speed
    # an ego that changes to a free neighbour lane passes it
    env.reset(seed=seed)
    side = 1.0 if env.ego_lane < env.road.lanes_count - 1 else -1.0
    passed = False
    for _ in range(200):
        _, _, term, trunc, info = env.step(np.array([-0.5, 0.8 * side, 0.0, KEEP_LANE_VDES[3]]))
        passed |= env.vehicle.position[0] > leader.position[0] + leader.LENGTH
        if term or trunc:
            break
    assert passed and not info["is_collision"]


# --------------------------------------------------------------------------------------- scenario roles
def test_scenario_roles():
    """Scenario 3 puts traffic in the target lane beside the ego; scenario 4 in the lane next to the parked cars."""
    env = make("irp-lane-change-v0")
    near = 0
    for seed in range(30):
        env.reset(seed=seed)
        for v in traffic(env):
            if v.role == "target_lane":
                near += 1
                assert v.lane_index[2] == env.target_lane
                lo, hi = env.config["target_lane_s_range"]
                assert lo <= v.position[0] - env.config["ego_start_s"] <= hi
    assert near >= 30
    env = make("irp-overtake-v0")
    passing = 0
    for seed in range(30):
        env.reset(seed=seed)
        parked_x = min(v.position[0] for v in env._others if not isinstance(v, RandomLaneChangeVehicle))
        for v in traffic(env):
            if v.role == "passing_lane":
                passing += 1
                assert abs(v.lane_index[2] - env.ego_lane) == 1 and v.position[0] < parked_x
    assert passing >= 25
    env = make("irp-lane-change-v0", leader_lane="ego", leader_probability=1.0)
    for seed in range(10):
        env.reset(seed=seed)
        leaders = [v for v in traffic(env) if v.role == "leader"]
        assert all(v.lane_index[2] == env.ego_lane != env.target_lane for v in leaders)


def test_speed_changes_brake():
    env = make("irp-traffic-v0", perfect_tracking=True, speed_change_probability=1.0, speed_change_range=[3.0, 3.0])
    env.reset(seed=20000)
    for _ in range(25):
        env.step(KEEP_LANE_8)
    for v in traffic(env):
        if v.role != "leader":
            assert v.target_speed == 3.0 and v.speed < 6.0  # braked from 8-13 m/s


# --------------------------------------------------------------------------------------- config schema
BAD = {
    "leader_probability": 1.5,
    "leader_s_range": [50.0, 10.0],
    "leader_lane": "left",
    "leader_speed": [-1.0, 3.0],
    "target_lane_traffic": -1,
    "target_lane_s_range": "near",
    "passing_lane_traffic": 1.5,
    "ignore_ego_probability": -0.1,
    "cut_in_gap": -2.0,
    "speed_change_probability": 2.0,
    "speed_change_range": [5.0],
    "duration": 0.0,
}


@pytest.mark.parametrize("key", sorted(BAD))
def test_new_keys_give_one_line_errors(key):
    with pytest.raises(ValueError) as err:
        make("irp-traffic-v0", **{key: BAD[key]})
    msg = str(err.value)
    assert "\n" not in msg and repr(key) in msg and repr(BAD[key]) in msg, msg


def test_defaults_validate_and_every_key_is_documented():
    cfg = C.irp_default_config()
    C.validate_config(cfg)
    assert set(cfg) == set(C.KEYS_BY_NAME)
    for key in C.KEYS:
        for k in key.fields or (key,):
            assert k.doc and len(k.doc.splitlines()) == 1, k.name
    assert cfg is not C.irp_default_config() and cfg["reward"] is not C.irp_default_config()["reward"]


def test_config_docs_are_generated():
    path = pathlib.Path(__file__).resolve().parents[1] / "docs" / "config.md"
    assert path.read_text() == C.config_table(), "regenerate: python -m envs.config > docs/config.md"


def test_ids_unchanged():
    assert list(envs.ENV_IDS) == ["irp-obstacles-v0", "irp-traffic-v0", "irp-lane-change-v0", "irp-overtake-v0"]
