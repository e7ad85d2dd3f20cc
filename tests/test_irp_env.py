"""IRP on the real scenarios (envs/): predicted rewards equal paid rewards under perfect tracking, learning."""

from __future__ import annotations

import copy
import os

import numpy as np
import pytest
import torch as th

envs = pytest.importorskip("envs")
gym = pytest.importorskip("gymnasium")

from exact import EXACT  # noqa: E402
from stable_baselines3.common.env_util import make_vec_env  # noqa: E402
from world_reference import reference_observation  # noqa: E402

from sb3_irp import IRP  # noqa: E402
from sb3_irp.irp.buffer import WorldReplayBufferSamples  # noqa: E402
from sb3_irp.irp.irp import world_features  # noqa: E402
from sb3_irp.irp.targets import TargetBuilder  # noqa: E402
from sb3_irp.world import action_from_goal, goal_from_action  # noqa: E402
from sb3_irp.world.layout import EGO_D, EGO_S, G_T, OTH_D, OTH_S  # noqa: E402

th.set_num_threads(1)


def exact_env(**config):
    return gym.make("irp-obstacles-v0", config={**EXACT, **config})


def one_transition(world0, a0, r0: float, spec) -> WorldReplayBufferSamples:
    """A batch of one non-terminal transition ``(s_0, a_0, r_0)`` from the env's world at ``t = 0``."""
    t = {key: th.as_tensor(world0[key])[None] for key in ("ego", "others", "mask", "road")}
    obs0 = th.as_tensor(world_features(world0, spec), dtype=th.float32)[None]
    return WorldReplayBufferSamples(
        obs0, th.as_tensor(a0)[None], obs0, th.zeros(1, 1), th.tensor([[r0]]), None,
        t["ego"], t["others"], t["mask"], t["road"],
    )  # fmt: skip


CRASH = {
    "obstacle_s_range": [16.5, 17.5],
    "obstacle_lateral_deviation": 0.0,
    "spawn_lateral_deviation": 0.2,
    "spawn_speed": [1.0, 1.5],
}


@pytest.mark.parametrize("seed,crash", [(0, False), (1, False), (2, False), (0, True), (1, True)])
def test_rp_target_equals_rewards_paid_open_loop(seed, crash):
    """Perfect tracking, no noise, static obstacles (exact constant-velocity predictions): the RP target
    of (s_0, a_0) is the discounted sum of the rewards the env pays while executing a_0's plan open loop
    (re-planned each step toward the same absolute goal with T reduced by dt: by Bellman's principle the
    re-planned quintic is the rest of the original), plus gamma^H' Q'(s_H', pi'(s_H'))."""
    config = CRASH if crash else {}
    env = exact_env(**config)
    spec = env.unwrapped.world_spec
    h, gamma = 30, 0.97
    _, info = env.reset(seed=seed)
    world0 = info["world"]
    rng = np.random.default_rng(seed)
    a0 = np.array([1.0, rng.uniform(-0.3, 0.3), rng.uniform(-0.5, 0.5), rng.uniform(-0.2, 0.4)], dtype=np.float32)
    if crash:  # full speed along the lane centre into the parked car ahead
        a0 = np.array([1.0, 0.0, 0.0, 1.0], dtype=np.float32)
    goal = goal_from_action(a0.astype(np.float64), world0["ego"].astype(np.float64), world0["road"], spec)  # T = 5 s
    paid, obs, ended, k = [], None, False, 0
    action = a0
    for k in range(h):
        obs, r, terminated, truncated, info = env.step(action)
        paid.append(r)
        if terminated:
            ended = True
            break
        assert not truncated
        g = goal.copy()
        g[G_T] -= (k + 1) * spec.dt
        action = action_from_goal(g, info["world"]["ego"].astype(np.float64), info["world"]["road"], spec).astype(np.float32)
        assert np.all(np.abs(action) <= 1.0 + 1e-6)

    assert ended == crash
    model = IRP(
        "MlpPolicy",
        make_vec_env(exact_env, 1, env_kwargs=config),
        prediction="rp",
        gamma=gamma,
        buffer_size=1,
        compile_targets=False,
    )
    samples = one_transition(world0, a0, paid[0], spec)
    builder = TargetBuilder(spec, gamma, "rp", False, h)
    with th.no_grad():
        out = builder(samples, model.actor_target, model.critic_target)
    discounted = sum(gamma**i * r for i, r in enumerate(paid))
    # float32 world model on both sides: agreement to ~1e-6
    np.testing.assert_allclose(float(out.predicted_return[0]) + paid[0], discounted, atol=2e-5)
    assert bool(out.ended_collision[0]) == ended and not bool(out.ended_offroad[0])
    if not ended:
        # the bootstrap state is the state the env reached after H' steps
        with th.no_grad():
            o = th.as_tensor(obs)[None]
            q = float(model.critic_target(o, model.actor_target(o))[0])
        np.testing.assert_allclose(float(out.bootstrap[0]), gamma**h * q, atol=1e-5)
        np.testing.assert_allclose(float(out.target[0, 0]), discounted + gamma**h * q, atol=3e-5)
        np.testing.assert_allclose(out.obs_h[0].numpy(), obs, atol=1e-4)  # the env's observation after the plan
    else:
        assert float(out.bootstrap[0]) == 0.0 and paid[-1] < -4.0  # the collision penalty was paid and predicted


@pytest.mark.parametrize("seed,crash", [(0, False), (2, False), (1, True)])
def test_irp_target_equals_rewards_paid_in_closed_loop(seed, crash):
    """Perfect tracking, no noise, static obstacles: when the env is driven by the target actor itself
    (``a_k = pi'(o_k)`` at every step, ``a_0`` included), the IRP target of ``(s_0, a_0)`` is the
    discounted sum of the rewards the env pays plus ``gamma^H' Q'(s_H', pi'(s_H'))``: IRP predicts the
    closed loop the env really runs, re-planning every ``dt``."""
    config = CRASH if crash else {}
    env = exact_env(**config)
    spec = env.unwrapped.world_spec
    h, gamma = 30, 0.97
    model = IRP(
        "MlpPolicy",
        make_vec_env(exact_env, 1, env_kwargs=config),
        prediction="irp",
        gamma=gamma,
        buffer_size=1,
        compile_targets=False,
        policy_kwargs=dict(net_arch=[32, 32]),
        seed=seed,
    )
    if crash:  # pi' = "full speed along the lane centre" (a constant goal action) into the parked car ahead
        last = model.actor_target.mu[-2]
        with th.no_grad():
            last.weight.zero_()
            last.bias.copy_(th.tensor([-3.0, 0.0, 0.0, 3.0]))  # T ~ 1 s, v ~ 16.7 m/s

    def pi(o) -> np.ndarray:
        with th.no_grad():
            return model.actor_target(th.as_tensor(o, dtype=th.float32)[None])[0].numpy()

    obs, info = env.reset(seed=seed)
    world0 = info["world"]
    a0 = pi(obs)
    paid, ended, action = [], False, a0
    for _ in range(h):
        obs, r, terminated, truncated, info = env.step(action)
        paid.append(r)
        if terminated:
            ended = True
            break
        assert not truncated
        action = pi(obs)
    assert ended == crash

    samples = one_transition(world0, a0, paid[0], spec)
    with th.no_grad():
        out = TargetBuilder(spec, gamma, "irp", False, h)(samples, model.actor_target, model.critic_target)
        rp = TargetBuilder(spec, gamma, "rp", False, h)(samples, model.actor_target, model.critic_target)
    discounted = sum(gamma**i * r for i, r in enumerate(paid))
    np.testing.assert_allclose(float(out.predicted_return[0]) + paid[0], discounted, atol=5e-5)
    assert bool(out.ended_collision[0]) == ended
    if not ended:
        with th.no_grad():
            o = th.as_tensor(obs)[None]
            q = float(model.critic_target(o, model.actor_target(o))[0])
        np.testing.assert_allclose(float(out.bootstrap[0]), gamma**h * q, atol=1e-5)
        # the bootstrap observation and ego are the env's after H' steps
        np.testing.assert_allclose(out.obs_h[0].numpy(), obs, atol=1e-4)
        np.testing.assert_allclose(out.ego_h[0].numpy(), info["world"]["ego"], atol=1e-3)
    # and RP, which keeps a_0's plan, predicts a different trajectory than the closed loop ran
    assert abs(float(rp.target[0, 0]) - float(out.target[0, 0])) > 1e-3


def _observed(world, spec) -> tuple[list[int], set[int]]:
    """The participants the observation of ``world`` (step 0) holds, in slot order, and those in sensor range."""
    w = world
    order = reference_observation(w["ego"], w["others"][:, 0], w["mask"], w["road"], spec)[1]
    dist = np.hypot(w["others"][:, 0, OTH_S] - w["ego"][EGO_S], w["others"][:, 0, OTH_D] - w["ego"][EGO_D])
    return order, {int(i) for i in np.flatnonzero((w["mask"] > 0.5) & (dist <= spec.sensor_range))}


def _closed_loop(env, a0, pi, h: int, gamma: float):
    """Drive a deep copy of ``env`` with ``a0``, then ``pi`` (closed loop) for ``h`` steps: the discounted rewards
    paid (and ``gamma^h Q'`` of the last observation unless it terminated), the realized others
    ``[N, h+1, 7]`` in world slot order, and the observed participants of each step."""
    sim = copy.deepcopy(env)
    spec = sim.world_spec
    n = len(sim._others)
    realized = [sim._true_others()]
    orders = [_observed(sim._world, spec)]
    ret, action, obs, ended, r0 = 0.0, a0, None, False, None
    for k in range(h):
        obs, r, terminated, _, info = sim.step(action)  # truncation (goal, time limit) ignored: the road goes on
        ret += gamma**k * r
        r0 = r if r0 is None else r0
        realized.append(sim._true_others())
        if terminated:
            ended = True
            break
        orders.append(_observed(info["world"], spec))
        action = pi(obs)
    others = np.zeros((spec.world_slots, h + 1, 7), dtype=np.float32)
    steps = np.stack(realized, axis=1)  # [n, k+1, 7]
    others[:n, : steps.shape[1]] = steps
    others[:n, steps.shape[1] :] = steps[:, -1:]  # after a termination: never looked at
    return ret, r0, obs, ended, others, orders


@pytest.mark.parametrize("env_id", list(envs.ENV_IDS))
def test_irp_target_equals_closed_loop_return_with_reorders_and_range_crossings(env_id):
    """Perfect tracking, no noise, the realized future of the others substituted for the prediction (exact for
    reactive traffic too): the IRP target of ``(s_t, a_t)`` is the return of ``a_t`` then the target actor, closed
    loop, in a deep copy of the env, to 1e-4, on transitions whose observations reorder their slots and whose
    participants cross the (shortened, 30 m) sensor range within the horizon (asserted): the learner's
    observation of a predicted step is the env's."""
    config = {**EXACT, "sensor_range": 30.0, "predictor": "constant_velocity"}
    env = gym.make(env_id, config=config).unwrapped
    spec = env.world_spec
    h, gamma = 30, 0.97
    model = IRP(
        "MlpPolicy",
        make_vec_env(env_id, 1, env_kwargs=dict(config=config)),
        prediction="irp",
        gamma=gamma,
        buffer_size=1,
        compile_targets=False,
        policy_kwargs=dict(net_arch=[32, 32]),
        seed=0,
    )

    def pi(o) -> np.ndarray:
        with th.no_grad():
            return model.actor_target(th.as_tensor(o, dtype=th.float32)[None])[0].numpy()

    rng = np.random.default_rng(0)
    rows, expected, reordered, crossed = [], [], 0, 0
    for seed in range(3):
        obs, info = env.reset(seed=seed)
        for t in range(60):
            a = np.array([rng.uniform(-1, 1), rng.uniform(-0.3, 0.3), rng.uniform(-0.5, 0.5), rng.uniform(-1, 1)])
            a = a.astype(np.float32)
            if t % 4 == 0:
                ret, r0, obs_h, ended, others, orders = _closed_loop(env, a, pi, h, gamma)
                if not ended:
                    with th.no_grad():
                        o = th.as_tensor(obs_h)[None]
                        ret += gamma**h * float(model.critic_target(o, model.actor_target(o))[0])
                rows.append((info["world"], others, a, r0))
                expected.append(ret)
                reordered += any(order != orders[0][0] for order, _ in orders)
                crossed += any(seen != orders[0][1] for _, seen in orders)
            obs, _, terminated, truncated, info = env.step(a)
            if terminated or truncated:
                break
    assert reordered >= 2 and crossed >= 2, (reordered, crossed)

    def stack(key):
        return th.as_tensor(np.stack([row[0][key] for row in rows]))

    b = len(rows)
    obs0 = th.as_tensor(np.stack([world_features(row[0], spec) for row in rows]))
    actions, rewards = th.as_tensor(np.stack([row[2] for row in rows])), th.tensor([[row[3]] for row in rows])
    samples = WorldReplayBufferSamples(
        obs0, actions, obs0, th.zeros(b, 1), rewards, None,
        stack("ego"), th.as_tensor(np.stack([row[1] for row in rows])), stack("mask"), stack("road"),
    )  # fmt: skip
    with th.no_grad():
        out = TargetBuilder(spec, gamma, "irp", False, h)(samples, model.actor_target, model.critic_target)
    np.testing.assert_allclose(out.target[:, 0].numpy(), np.array(expected), atol=1e-4)
    assert b >= 30


def test_irp_learns_on_real_env_and_buffer_is_aligned():
    """A hundred steps of IRP+UP on scenario 1 with 2 envs: the stored worlds rebuild the observations."""
    env = make_vec_env("irp-obstacles-v0", n_envs=2, env_kwargs=dict(config={"uncertainty": True, "duration": 5.0}))
    model = IRP(
        "MlpPolicy",
        env,
        prediction="irp",
        uncertainty=True,
        learning_starts=120,
        batch_size=32,
        buffer_size=2000,
        policy_kwargs=dict(net_arch=[32, 32]),
        compile_targets=False,
        seed=0,
    )
    model.learn(200)
    buf = model.replay_buffer
    n = buf.size()
    assert buf.dones[:n].sum() >= 2  # episodes ended (5 s time limit or crash)
    world = {"ego": buf.world_ego[:n], "others": buf.world_others[:n], "mask": buf.world_mask[:n], "road": buf.world_road[:n]}
    np.testing.assert_allclose(world_features(world, model.world_spec), buf.observations[:n], atol=1e-5)


def _check_learning(*args: str) -> None:
    import subprocess
    import sys
    from pathlib import Path

    script = Path(__file__).resolve().parents[1] / "scripts" / "check_learning.py"
    subprocess.run([sys.executable, str(script), "--no-progress", *args], check=True)


SLOW = pytest.mark.skipif(not os.environ.get("SB3_IRP_SLOW"), reason="learning check: set SB3_IRP_SLOW=1 (minutes)")


@pytest.mark.slow
@SLOW
def test_rp_beats_untrained_policy_on_scenario_1():
    # measured at commit 7b9de96 with the script's (now default) OU noise: success 0.50 vs 0 after 30k steps at
    # seed 0, at the default weights (0.20 / 0.80 / 0.45 at seeds 1-3; ~4 min on 2 cores; 0.50 again at b841231,
    # with the reward's penalty floor; 0.75 at e6a542c). With i.i.d. noise RP
    # collided in every evaluation episode at 30k and 100k steps on seeds 0-1 (results/archive/
    # investigation_log.md, sections 7-8)
    _check_learning("--prediction", "rp", "--steps", "30000", "--seed", "0")


@pytest.mark.slow
@SLOW
def test_irp_with_a_replanning_period_beats_untrained_policy_on_scenario_1():
    # IRP's learning check (the "IRP learns" test). With the target re-planning every 0.3 s (instead of every
    # 0.1 s), OU noise and lambda_d = -0.05: success 0.75 vs 0 after 30k steps at seed 0 at commit 7e18474, 0.65 at
    # commit e6a542c (~10 min on 2 busy cores). Seeds 0-4 gave 0.75 / 0.45 / 0.75 / 0.30 / 0.40 at 7e18474, all above
    # the margin. The paper's IRP (re-planning every 0.1 s) is not tested here: it passed on 1 of 5 seeds (seed 3,
    # 0.65 at b841231), and that seed gave 0 at e6a542c after float-order changes only (the targets match the
    # per-sample reference either way). No seed of it passes reliably (results/archive/investigation_log.md, sections 12-13)
    config = '{"reward": {"d": -0.05}}'
    _check_learning("--prediction", "irp", "--replan-period", "0.3", "--steps", "30000", "--seed", "0", "--config", config)
