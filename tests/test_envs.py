"""The four IRP scenarios: spawning, determinism, API conformance, one world model, config errors, rendering."""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
import world_reference
from gymnasium.utils.env_checker import check_env as gym_check_env
from shapely.geometry import Polygon
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import envs
from envs.vehicles import EgoVehicle, ParkedVehicle, RandomLaneChangeVehicle, lane_changes_per_minute
from sb3_irp.world import advance, goal_from_action, observe, plan, reward
from sb3_irp.world import layout as L

IDS = list(envs.ENV_IDS)
DEG = math.pi / 180
ZERO_NOISE = {
    "localization_noise": {"position": 0.0, "heading": 0.0, "velocity": 0.0},
    "actuation_noise": {"acceleration": 0.0, "steering": 0.0},
    "detection_noise": {"position": 0.0, "heading": 0.0, "velocity": 0.0},
}


def make(env_id: str, **config):
    return gym.make(env_id, config=config).unwrapped


def lane_of(y: float) -> int:
    return int(round(y / 4.0))


# --------------------------------------------------------------------------------------- spawning
@pytest.mark.parametrize("env_id", IDS)
def test_spawn_ranges_and_counts(env_id):
    env = make(env_id)
    cfg = env.config
    n_obs, n_traffic = set(), set()
    for seed in range(150):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            env.reset(seed=seed)
        assert not [w for w in caught if "could not place" in str(w.message)]  # every drawn car was placed
        ego = env.vehicle
        assert isinstance(ego, EgoVehicle)
        lane = env.ego_lane
        assert abs(ego.position[1] - 4.0 * lane) <= 1.5 + 1e-9
        assert abs(ego.heading) <= 20 * DEG + 1e-9
        assert 5 / 3.6 - 1e-9 <= ego.speed <= 15 / 3.6 + 1e-9
        assert ego.position[0] == cfg["ego_start_s"]
        road = env._world["road"]
        assert road[L.ROAD_GOAL_S] == pytest.approx(ego.position[0] + 130.0)
        assert road[L.ROAD_SPEED_LIMIT] == pytest.approx(50 / 3.6) and road[L.ROAD_V_DES] == road[L.ROAD_SPEED_LIMIT]
        # road edges in target-lane d: 3 lanes of 4 m
        assert road[L.ROAD_D_MAX] - road[L.ROAD_D_MIN] == pytest.approx(12.0)
        if env_id == "irp-lane-change-v0":
            assert abs(env.target_lane - lane) == 1
        else:
            assert env.target_lane == lane
        parked = [v for v in env.road.vehicles if isinstance(v, ParkedVehicle)]
        traffic = [v for v in env.road.vehicles if isinstance(v, RandomLaneChangeVehicle)]
        assert len(env.road.vehicles) == 1 + len(parked) + len(traffic)
        n_obs.add(len(parked))
        n_traffic.add(len(traffic))
        for v in parked:
            assert v.speed == 0.0
            assert abs(v.position[1] - 4.0 * lane) <= 0.5 + 1e-9
            assert abs(v.heading) <= 20 * DEG + 1e-9
            assert v.position[0] > ego.position[0]
        for v in traffic:
            speeds = cfg["leader_speed"] if v.role == "leader" else cfg["traffic_speed"]
            assert speeds[0] <= v.speed <= speeds[1] and v.target_speed == v.speed
            if v.role == "leader":  # a slower leader ahead in the target lane, keeping it
                assert v.lane_change_probability == 0.0 and not v.enable_lane_change
                assert lane_of(v.position[1]) == env.target_lane and v.position[0] > ego.position[0]
            else:
                assert v.lane_change_probability == cfg["lane_change_probability"]
                assert v.ignore_ego_probability == cfg["ignore_ego_probability"]
    expected_obs = {"irp-obstacles-v0": {1, 2}, "irp-traffic-v0": {0}, "irp-lane-change-v0": {0}, "irp-overtake-v0": {1, 2}}
    expected_traffic = {
        "irp-obstacles-v0": {0},
        "irp-traffic-v0": {1, 2, 3, 4, 5},
        "irp-lane-change-v0": {1, 2, 3, 4, 5},
        "irp-overtake-v0": {1, 2, 3},
    }
    assert n_obs == expected_obs[env_id]
    assert n_traffic == expected_traffic[env_id]


@pytest.mark.parametrize("env_id", ["irp-traffic-v0", "irp-overtake-v0"])
def test_no_overlaps_at_spawn(env_id):
    env = make(env_id, obstacles_count=2, traffic_count=8)  # crowded on purpose
    for seed in range(100):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # some of the 8 may not fit
            env.reset(seed=seed)
        polys = [Polygon(v.polygon()[:4]) for v in env.road.vehicles]
        for i in range(len(polys)):
            for j in range(i + 1, len(polys)):
                assert not polys[i].intersects(polys[j]), (seed, i, j)
        # the world model agrees: nothing collides with the ego at t = 0
        w = env._world
        assert not bool(reward(w["ego"], w["ego"], w["others"][:, 0], w["mask"], w["road"], env.world_spec)[1])


def test_traffic_lane_change_rate_grows_with_probability():
    rates = {}
    for p in (0.0, 0.5):
        env = make("irp-traffic-v0", perfect_tracking=True, lane_change_probability=p, traffic_count=5, duration=60.0)
        # the ego stops: traffic passes it
        rates[p] = lane_changes_per_minute(env, range(3), np.array([0.0, 0.0, 0.0, -1.0]), max_steps=200)
    assert rates[0.5] > rates[0.0] + 3.0, rates
    assert rates[0.5] > 5.0, rates


# --------------------------------------------------------------------------------------- determinism
@pytest.mark.parametrize("env_id", ["irp-overtake-v0", "irp-lane-change-v0"])
def test_seeded_determinism(env_id):
    shared = make(env_id)

    def rollout(seed, env=None):
        env = env or make(env_id)
        obs, _ = env.reset(seed=seed)
        actions = np.random.default_rng(0).uniform(-1, 1, (40, 4))
        out, rewards = [obs], []
        for a in actions:
            obs, r, term, trunc, _ = env.step(a)
            out.append(obs)
            rewards.append(r)
            if term or trunc:
                break
        return np.array(out), np.array(rewards)

    o1, r1 = rollout(7)
    o2, r2 = rollout(7)
    o3, _ = rollout(8)
    np.testing.assert_array_equal(o1, o2)
    np.testing.assert_array_equal(r1, r2)
    assert o1.shape != o3.shape or not np.array_equal(o1, o3)
    # the same env object, after other episodes: reset(seed) still fully determines the episode
    rollout(3, shared)
    o4, r4 = rollout(7, shared)
    np.testing.assert_array_equal(o1, o4)
    np.testing.assert_array_equal(r1, r4)


# --------------------------------------------------------------------------------------- API conformance
@pytest.mark.parametrize("action", ["goal", "control"])
@pytest.mark.parametrize("env_id", IDS)
def test_check_env(env_id, action):
    env = make(env_id, action=action)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        gym_check_env(env, skip_render_check=True)
        sb3_check_env(env, warn=False)
    assert env.action_space.shape == ((4,) if action == "goal" else (2,))
    assert env.observation_space.shape == (env.world_spec.obs_dim,)
    assert env.observation_space.dtype == np.float32


# --------------------------------------------------------------------------------------- one world model
def _rollout_worlds(env, steps, seed, actions=None):
    obs, info = env.reset(seed=seed)
    worlds, rewards, acts, observations = [info["world"]], [], [], [obs]
    rng = np.random.default_rng(seed)
    for t in range(steps):
        a = rng.uniform(-1, 1, env.action_space.shape) if actions is None else actions[t]
        obs, r, term, trunc, info = env.step(a)
        worlds.append(info["world"])
        rewards.append(r)
        acts.append(np.asarray(a, dtype=np.float32))
        observations.append(obs)
        if term or trunc:
            break
    return worlds, rewards, acts, observations


@pytest.mark.parametrize(
    "env_id,predictor",
    [("irp-traffic-v0", "oracle"), ("irp-overtake-v0", "oracle"), ("irp-obstacles-v0", "constant_velocity")],
)
def test_env_reward_is_the_world_model_reward(env_id, predictor):
    """Rewards recomputed from the recorded worlds (what the learner stores) equal what the env paid."""
    env = make(env_id, perfect_tracking=True, predictor=predictor, **ZERO_NOISE)
    spec = env.world_spec
    n_checked = 0
    for seed in range(3):
        worlds, rewards, _, _ = _rollout_worlds(env, 60, seed)
        for t, r_env in enumerate(rewards):
            w0, w1 = worlds[t], worlds[t + 1]
            r, _, _ = reward(w0["ego"], w1["ego"], w1["others"][:, 0], w1["mask"], w1["road"], spec)
            assert float(r) == r_env, (seed, t)
            n_checked += 1
    assert n_checked > 50


def test_predicted_reward_from_world_t_equals_env_reward():
    """The learner's RP step: from world_t and a_t alone, predict world_{t+1} and the reward (exact predictions)."""
    env = make("irp-obstacles-v0", perfect_tracking=True, predictor="constant_velocity", **ZERO_NOISE)
    spec = env.world_spec
    collisions = 0
    for seed in range(6):
        worlds, rewards, acts, _ = _rollout_worlds(env, 80, seed)
        for t, r_env in enumerate(rewards):
            w0, w1 = worlds[t], worlds[t + 1]
            ego0 = w0["ego"]
            p = plan(ego0, goal_from_action(acts[t], ego0, w0["road"], spec))
            ego1 = advance(ego0, p, np.float32(spec.dt))
            np.testing.assert_allclose(ego1, w1["ego"], rtol=1e-5, atol=1e-4)
            r, collided, _ = reward(ego0, ego1, w0["others"][:, 1], w0["mask"], w0["road"], spec)
            assert float(r) == pytest.approx(r_env, abs=1e-3), (seed, t)
            collisions += bool(collided)
    assert collisions >= 1  # random actions hit the obstacles now and then: the collision branch is covered


def test_oracle_sees_the_true_future():
    """With the ego on one plan (re-planned toward the same absolute goal), the oracle's H-step prediction
    is the future the simulation then produces, random lane changes included; constant velocity is not."""
    from envs import predictors
    from sb3_irp.world import action_from_goal

    env = make(
        "irp-traffic-v0",
        perfect_tracking=True,
        predictor="oracle",
        lane_change_probability=0.5,
        leader_probability=0.0,
        **ZERO_NOISE,
    )
    spec = env.world_spec
    checked, cv_error = 0, 0.0
    for seed in range(3):
        _, info = env.reset(seed=seed)
        a0 = np.array([1.0, 0.1, 0.0, 0.3])  # T = 5 s
        goal = goal_from_action(a0, info["world"]["ego"].astype(np.float64), info["world"]["road"], spec)
        env.step(a0)
        future = env._oracle_future()  # [N, H+1, 7] from t = dt
        cv = predictors.constant_velocity(env._true_others(), spec.prediction_steps, spec.dt)
        actual = [env._true_others()]
        for k in range(spec.prediction_steps):
            g = goal.copy()
            g[L.G_T] -= (k + 1) * spec.dt
            env.step(action_from_goal(g, env._true_ego, env._road_vec, spec))
            actual.append(env._true_others())
        actual = np.stack(actual, axis=1)
        np.testing.assert_allclose(future, actual, atol=1e-6)
        cv_error = max(cv_error, float(np.max(np.abs(cv - actual)[..., : L.OTH_D + 1])))
        checked += future.shape[0]
    assert checked >= 3
    assert cv_error > 0.5  # the test can tell a wrong predictor


def reference_observation(world: dict, spec) -> np.ndarray:
    """The slow reference ``f`` of a world's step 0 (covariances of step 0)."""
    ego_cov, others_cov = spec.covariances()
    w, covs = world, (ego_cov[0], others_cov[0])
    return world_reference.reference_observation(w["ego"], w["others"][:, 0], w["mask"], w["road"], spec, *covs)[0]


@pytest.mark.parametrize("uncertainty", [False, True])
@pytest.mark.parametrize("env_id", ["irp-overtake-v0", "irp-lane-change-v0"])
def test_observation_is_observe_of_info_world(env_id, uncertainty):
    """The observation is ``observe(world at step 0)`` bit for bit, and the slow reference ``f``; the world
    holds every participant in a fixed order (``world_slots`` slots), the observation the K nearest in range."""
    env = make(env_id, uncertainty=uncertainty, sensor_range=20.0)
    spec = env.world_spec
    assert spec.inflate_observation is uncertainty and spec.world_slots == 5 and spec.sensor_range == 20.0
    worlds, _, _, observations = _rollout_worlds(env, 30, seed=1)
    n_dropped = 0
    for w, obs in zip(worlds, observations, strict=True):
        assert w["ego"].dtype == w["others"].dtype == w["mask"].dtype == w["road"].dtype == np.float32
        assert w["others"].shape == (spec.world_slots, spec.prediction_steps + 1, L.OTHER_DIM)
        np.testing.assert_array_equal(obs, observe(w["ego"], w["others"][:, 0], w["mask"], w["road"], spec, *covs0(spec)))
        np.testing.assert_allclose(obs, reference_observation(w, spec), atol=1e-5)
        assert obs.dtype == np.float32
        if uncertainty:
            assert obs[7] * spec.scales.length > 5.0  # the ego's inflated length
        # empty world slots are zeros, present ones come first (all participants of the episode)
        m = w["mask"] > 0.5
        assert not np.any(w["others"][~m]) and np.all(m[: m.sum()])
        assert m.sum() == len(env._others)
        n_dropped += int(m.sum() - obs[11 + 7 :: 8].sum())  # present in the world, not observed
    assert n_dropped > 0  # some participants were beyond the range: the range mask was exercised


def covs0(spec):
    ego_cov, others_cov = spec.covariances()
    return ego_cov[0], others_cov[0]


def test_observe_equals_env_observation_for_shuffled_slots_and_at_the_sensor_range():
    """Participants placed just inside and just outside the sensor range (no noise), in any slot order:
    the env observes exactly those inside, nearest first, and ``observe`` of its world (or of the world
    with its slots shuffled) is the env's observation."""
    rng = np.random.default_rng(0)
    env = make("irp-traffic-v0", sensor_range=30.0, traffic_count=5, traffic_s_range=[-40.0, 120.0], **ZERO_NOISE)
    spec = env.world_spec
    eps = 1e-3
    for seed in range(6):
        env.reset(seed=seed)
        ego = env._true_ego
        n = len(env._others)
        if n < 3:
            continue
        inside, outside = rng.choice(n, 2, replace=False)
        for i, v in enumerate(env._others):  # the others: one just inside, one just outside, the rest random
            ds = {inside: 30.0 - eps, outside: -(30.0 + eps)}.get(i, rng.uniform(-45.0, 45.0))
            if i in (inside, outside):
                v.position = np.array([ego[L.EGO_S] + ds, ego[L.EGO_D] + env._y_ref])
            else:
                v.position = np.array([ego[L.EGO_S] + ds, v.position[1]])
        env._perceive()
        w, obs = env._world, env._obs
        dist = np.hypot(w["others"][:n, 0, L.OTH_S] - w["ego"][L.EGO_S], w["others"][:n, 0, L.OTH_D] - w["ego"][L.EGO_D])
        assert dist[inside] <= 30.0 < dist[outside]
        n_seen = int(np.sum(dist <= 30.0))
        present = obs[11 + 7 :: 8]
        assert present.sum() == min(n_seen, spec.max_others)
        seen_ds = obs[11::8][present > 0] * spec.scales.position_s
        assert np.any(np.isclose(seen_ds, 30.0 - eps, atol=1e-4))  # the one just inside is observed
        assert not np.any(np.isclose(np.abs(seen_ds), 30.0 + eps, atol=1e-4))  # the one just outside is not
        np.testing.assert_allclose(obs, reference_observation(w, spec), atol=1e-5)
        for _ in range(3):
            perm = rng.permutation(spec.world_slots)
            shuffled = observe(w["ego"], w["others"][perm, 0], w["mask"][perm], w["road"], spec)
            np.testing.assert_array_equal(shuffled, obs)
        # the env's own participant order does not matter either
        env._others = [env._others[i] for i in rng.permutation(n)]
        env._perceive()
        np.testing.assert_array_equal(env._obs, obs)


def test_perception_noise_and_sensor_range():
    env = make("irp-traffic-v0", sensor_range=30.0, traffic_count=10, traffic_s_range=[-40.0, 150.0])
    seen = 0
    for seed in range(10):
        env.reset(seed=seed)
        true = env._true_others()
        dist = np.hypot(true[:, 0] - env._true_ego[0], true[:, 1] - env._true_ego[1])
        w = env._world
        assert int(w["mask"].sum()) == len(true)  # the world holds every participant
        n = int(env._obs[11 + 7 :: 8].sum())  # the observation the nearest ones in range
        assert n <= np.sum(dist <= 31.0)  # noise is 0.2 m
        seen += n
        # noisy: perceived ego differs from the true one, and so do the others
        assert not np.allclose(w["ego"][:2], env._true_ego[:2].astype(np.float32))
        assert not np.allclose(w["others"][: len(true), 0, :2], true[:, :2].astype(np.float32))
    assert seen > 0


def test_world_spec_follows_config():
    env = make(
        "irp-traffic-v0",
        localization_noise={"position": 0.3},
        detection_noise={"velocity": 0.7},
        prediction_error={"acceleration_d": 1.5},
        k_sigma=3.0,
        max_others=3,
        prediction_steps=10,
        policy_frequency=5,
    )
    u = env.world_spec.uncertainty
    assert u.ego_pos_std == 0.3 and env.config["localization_noise"]["velocity"] == 0.1  # merged, not replaced
    assert u.others_vel_std == 0.7 and u.others_acc_std_d == 1.5 and u.k_sigma == 3.0
    assert u.ego_acc_std_s > 0.3
    assert env.world_spec.dt == pytest.approx(0.2) and env.world_spec.max_others == 3
    assert env.observation_space.shape == (11 + 3 * 8,)
    assert env.world_spec.world_slots == 5  # the scenario's 5 traffic participants, K = 3 of them observed
    _, info = env.reset(seed=0)
    assert info["world"]["others"].shape == (5, 11, 7)
    perfect = make("irp-traffic-v0", perfect_tracking=True).world_spec.uncertainty
    assert perfect.ego_acc_std_s == 0.0 and perfect.ego_acc_std_d == 0.0


# --------------------------------------------------------------------------------------- dynamics and episodes
def test_perfect_tracking_reaches_goal_in_lane_centre():
    env = make("irp-traffic-v0", perfect_tracking=True, traffic_count=0, **ZERO_NOISE)
    env.reset(seed=0)
    a = np.array([0.0, 0.0, 0.0, 0.6])  # T = 3 s, d = 0, ~13.4 m/s
    for _ in range(300):
        _, r, term, trunc, info = env.step(a)
        if term or trunc:
            break
    assert trunc and not term
    assert info["is_success"] and not info["is_collision"] and not info["is_offroad"]
    assert not info["is_timeout"] and abs(info["final_d"]) < 0.1
    assert envs.episode_outcome(info) == "is_success"
    info_off_lane = {**info, "is_success": False}  # the goal reached outside the 1.5 m tolerance
    assert envs.episode_outcome(info_off_lane) == "off_lane_at_goal"
    assert r > 0.4
    assert info["world"]["ego"][L.EGO_S] >= info["world"]["road"][L.ROAD_GOAL_S] - 1.0
    assert np.isfinite(info["avg_reward_per_step"])


def test_tracked_mode_follows_the_plan():
    """The tracker keeps the car close to where perfect tracking would put it (same actions)."""

    def run(**cfg):
        env = make("irp-traffic-v0", traffic_count=0, **cfg)
        env.reset(seed=2)
        out = []
        for t in range(60):
            a = np.array([-0.5, 0.3 if t < 30 else 0.0, 0.0, 0.2])  # T = 2 s; d = +1.5 m then 0; v = 10 m/s
            _, _, term, _, _ = env.step(a)
            assert not term
            out.append(env._true_ego.copy())
        return np.array(out)

    perfect = run(perfect_tracking=True, **ZERO_NOISE)
    tracked = run(**ZERO_NOISE)
    noisy = run()
    assert np.max(np.abs(tracked[:, L.EGO_D] - perfect[:, L.EGO_D])) < 0.3
    assert np.max(np.abs(tracked[:, L.EGO_S_DOT] - perfect[:, L.EGO_S_DOT])) < 0.5
    assert np.max(np.abs(tracked[:, L.EGO_S] - perfect[:, L.EGO_S])) < 1.0
    assert np.max(np.abs(noisy[-10:, L.EGO_D] - perfect[-10:, L.EGO_D])) < 0.3
    assert perfect[29, L.EGO_D] == pytest.approx(1.5, abs=0.1) and abs(perfect[-1, L.EGO_D]) < 0.1


def test_tracked_world_ego_is_the_planning_start():
    """Tracked mode, with noise and random (often infeasible) goals: the plan the env executes for ``a`` is
    ``plan(world ego, goal(a))`` from the world it reported before the step, although the car's own
    accelerations (``_true_ego``) are far from the plan's."""
    env = make("irp-obstacles-v0", obstacles_count=0)
    spec = env.world_spec
    rng = np.random.default_rng(0)
    _, info = env.reset(seed=3)
    taus = np.linspace(0.0, 1.0, 11)
    gaps, checked = [], 0
    for _ in range(40):
        ego = info["world"]["ego"].astype(np.float64)
        a = rng.uniform(-1.0, 1.0, 4)
        expected = advance(ego, plan(ego, goal_from_action(a, ego, info["world"]["road"], spec)), taus)
        _, _, term, trunc, info = env.step(a)
        executed = advance(ego, env._plan, taus)
        np.testing.assert_allclose(executed[:, :6], expected[:, :6], rtol=1e-5, atol=2e-3)
        gaps.append(abs(env._true_ego[L.EGO_S_DDOT] - info["world"]["ego"][L.EGO_S_DDOT]))
        checked += 1
        if term or trunc:
            break
    assert checked >= 20 and max(gaps) > 1.0  # the world does not carry the bicycle's accelerations


def test_control_action_semantics_and_no_reversing():
    env = make("irp-traffic-v0", action="control", traffic_count=0, **ZERO_NOISE)
    env.reset(seed=0)
    v0 = env.vehicle.speed
    env.step(np.array([1.0, 0.0]))
    assert env.vehicle.speed == pytest.approx(v0 + 0.5, abs=1e-6)  # +5 m/s^2 for 0.1 s
    for _ in range(20):
        env.step(np.array([-1.0, 0.0]))
    assert env.vehicle.speed == 0.0  # brakes to a stop, never reverses
    env.reset(seed=0)
    h0 = env.vehicle.heading
    env.step(np.array([0.0, 1.0]))
    assert env.vehicle.heading > h0  # positive steering turns towards +y (= +d)


def test_termination_collision_offroad_and_time_limit():
    env = make("irp-obstacles-v0", perfect_tracking=True, **ZERO_NOISE)
    env.reset(seed=0)
    for _ in range(300):
        _, r, term, trunc, info = env.step(np.array([0.0, 0.0, 0.0, 0.6]))
        if term or trunc:
            break
    assert term and not trunc and info["is_collision"] and not info["is_success"] and not info["is_timeout"]
    assert envs.episode_outcome(info) == "is_collision"
    assert r < -4.0

    # the widest lateral goal keeps the car on a one-lane road (the goal range is the drivable width) ...
    env = make("irp-traffic-v0", perfect_tracking=True, lanes_count=1, traffic_count=0, duration=8.0, **ZERO_NOISE)
    env.reset(seed=0)
    for _ in range(100):
        _, r, term, trunc, info = env.step(np.array([-1.0, 1.0, 0.0, 0.0]))
        if term or trunc:
            break
    edge = 2.0 - 0.5 * env.vehicle.WIDTH - env.world_spec.actions.edge_margin
    assert trunc and not info["is_offroad"] and info["final_d"] == pytest.approx(edge, abs=0.02)
    # ... while a steering command leaves it
    env = make("irp-traffic-v0", action="control", lanes_count=1, traffic_count=0, **ZERO_NOISE)
    env.reset(seed=0)
    for _ in range(100):
        _, r, term, trunc, info = env.step(np.array([0.5, 1.0]))
        if term or trunc:
            break
    assert term and info["is_offroad"] and not info["is_collision"]
    assert envs.episode_outcome(info) == "is_offroad"

    env = make("irp-traffic-v0", perfect_tracking=True, duration=1.0, traffic_count=0)
    env.reset(seed=0)
    for i in range(10):
        _, _, term, trunc, info = env.step(np.array([0.0, 0.0, -1.0, -1.0]))
        assert trunc == (i == 9) and not term
    assert not info["is_success"] and info["is_timeout"]
    assert envs.episode_outcome(info) == "is_timeout"


def test_actions_are_clipped():
    def first_step(a):
        env = make("irp-traffic-v0")
        env.reset(seed=5)
        return env.step(a)[0]

    np.testing.assert_array_equal(first_step(np.array([3.0, -7.0, 0.2, 1.0])), first_step(np.array([1.0, -1.0, 0.2, 1.0])))


# --------------------------------------------------------------------------------------- configuration errors
def test_config_errors_name_the_key():
    with pytest.raises(ValueError, match="not_a_key"):
        make("irp-traffic-v0", not_a_key=1)
    with pytest.raises(ValueError, match=r"lane_change_probability.*1\.5"):
        make("irp-traffic-v0", lane_change_probability=1.5)
    with pytest.raises(ValueError, match=r"predictor.*psychic"):
        make("irp-traffic-v0", predictor="psychic")
    with pytest.raises(ValueError, match=r"actuation_noise\.acceleration.*-0\.1"):
        make("irp-traffic-v0", actuation_noise={"acceleration": -0.1})
    with pytest.raises(ValueError, match="localization_noise.*'pos'"):
        make("irp-traffic-v0", localization_noise={"pos": 0.1})
    with pytest.raises(ValueError, match="max_others"):
        make("irp-traffic-v0", max_others=0)
    with pytest.raises(ValueError, match="duration"):
        make("irp-traffic-v0", duration=float("nan"))
    with pytest.raises(ValueError, match=r"reward\.penalty_floor.*0\.5"):
        make("irp-traffic-v0", reward={"penalty_floor": 0.5})
    assert make("irp-traffic-v0", reward={"penalty_floor": None}).unwrapped.world_spec.reward.penalty_floor is None
    env = make("irp-traffic-v0")
    with pytest.raises(ValueError, match="typo"):
        env.reset(options={"config": {"typo": 3}})
    with pytest.raises(ValueError, match="typo"):
        env.configure({"typo": 3})
    env.reset(options={"config": {"traffic_count": 1}})
    assert len(env._others) == 1


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_action_raises(bad):
    env = make("irp-traffic-v0")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(np.array([0.0, bad, 0.0, 0.0]))
    with pytest.raises(ValueError, match="action"):
        env.step(np.zeros(3))


# --------------------------------------------------------------------------------------- rendering
def test_render_rgb_array_shows_the_plan():
    env = gym.make("irp-overtake-v0", render_mode="rgb_array").unwrapped
    env.reset(seed=0)
    env.step(np.array([0.5, 0.3, 0.0, 0.5]))
    frame = env.render()
    assert frame.ndim == 3 and frame.shape == (env.config["screen_height"], env.config["screen_width"], 3)
    assert frame.std() > 10  # not blank
    plan_pixels = np.all(frame == np.array([220, 30, 30], dtype=np.uint8), axis=-1).sum()
    assert plan_pixels > 50
    env.close()


@pytest.mark.parametrize("env_id", ["irp-obstacles-v0", "irp-lane-change-v0"])
def test_every_episode_end_carries_exactly_one_outcome(env_id):
    """The five ways an episode ends are flags of the last info, exactly one true, and ``outcome`` names it;
    random actions and a too-short time limit make several of them occur."""
    seen = set()
    for seed in range(12):
        env = make(env_id, duration=[4.0, 16.0][seed % 2], **ZERO_NOISE)
        env.reset(seed=seed)
        rng = np.random.default_rng(seed)
        done, info = False, {}
        while not done:
            a = rng.uniform(-1, 1, 4) if seed % 3 else np.array([1.0, 0.0, 0.0, 1.0])
            _, _, term, trunc, info = env.step(a)
            done = term or trunc
            if not done:
                assert "outcome" not in info
        flag = {k: k for k in envs.OUTCOMES} | {"off_lane_at_goal": "is_off_lane_at_goal"}
        assert sum(bool(info[flag[k]]) for k in envs.OUTCOMES) == 1, info
        assert info["outcome"] == envs.episode_outcome(info) and info[flag[info["outcome"]]]
        seen.add(info["outcome"])
    assert len(seen) >= 2, seen
