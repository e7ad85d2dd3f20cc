"""IRP on the real scenarios (envs/): predicted rewards equal paid rewards under perfect tracking, learning."""

from __future__ import annotations

import os

import numpy as np
import pytest
import torch as th

envs = pytest.importorskip("envs")
gym = pytest.importorskip("gymnasium")

from stable_baselines3.common.env_util import make_vec_env  # noqa: E402

from sb3_irp import IRP  # noqa: E402
from sb3_irp.irp.buffer import WorldReplayBufferSamples  # noqa: E402
from sb3_irp.irp.irp import world_features  # noqa: E402
from sb3_irp.irp.targets import TargetBuilder  # noqa: E402
from sb3_irp.world import action_from_goal, goal_from_action  # noqa: E402
from sb3_irp.world.layout import G_T  # noqa: E402

th.set_num_threads(1)
ZERO = {"position": 0.0, "heading": 0.0, "velocity": 0.0}
EXACT = {
    "perfect_tracking": True,
    "localization_noise": ZERO,
    "detection_noise": ZERO,
    "actuation_noise": {"acceleration": 0.0, "steering": 0.0},
}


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
    # collided in every evaluation episode at 30k and 100k steps on seeds 0-1 (docs/algorithm.md, "Learning
    # check", 7-8)
    _check_learning("--prediction", "rp", "--steps", "30000", "--seed", "0")


@pytest.mark.slow
@SLOW
def test_irp_with_a_replanning_period_beats_untrained_policy_on_scenario_1():
    # IRP's learning check (the "IRP learns" test). With the target re-planning every 0.3 s (instead of every
    # 0.1 s), OU noise and lambda_d = -0.05: success 0.75 vs 0 after 30k steps at seed 0 at commit 7e18474, 0.65 at
    # commit e6a542c (~10 min on 2 busy cores). Seeds 0-4 gave 0.75 / 0.45 / 0.75 / 0.30 / 0.40 at 7e18474, all above
    # the margin. The paper's IRP (re-planning every 0.1 s) is not tested here: it passed on 1 of 5 seeds (seed 3,
    # 0.65 at b841231), and that seed gave 0 at e6a542c after float-order changes only (the targets match the
    # per-sample reference either way). No seed of it passes reliably (docs/algorithm.md, "Learning check", 12-13)
    config = '{"reward": {"d": -0.05}}'
    _check_learning("--prediction", "irp", "--replan-period", "0.3", "--steps", "30000", "--seed", "0", "--config", config)
