"""IRP the algorithm: construction checks, training, logging, save/load, critic error estimate."""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3 import DDPG
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.logger import configure
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

from sb3_irp import IRP, WorldReplayBuffer
from sb3_irp.common.envs import FakeWorldEnv
from sb3_irp.irp.irp import max_return, min_return
from sb3_irp.world.layout import RewardWeights, WorldSpec

th.set_num_threads(1)


def spec_small(inflate: bool = False) -> WorldSpec:
    return WorldSpec(max_others=3, prediction_steps=10, inflate_observation=inflate)


def venv(spec: WorldSpec | None = None, n: int = 1, **kwargs) -> DummyVecEnv:
    spec = spec or spec_small()
    return DummyVecEnv([lambda: FakeWorldEnv(spec, **kwargs)] * n)


def small_model(env=None, **kwargs) -> IRP:
    defaults = dict(
        horizon=0.5,
        buffer_size=2000,
        learning_starts=30,
        batch_size=32,
        policy_kwargs=dict(net_arch=[32]),
        seed=0,
        compile_targets=False,  # eager: no compile time per test (the compiled path has its own tests)
    )
    defaults.update(kwargs)
    return IRP("MlpPolicy", env if env is not None else venv(), **defaults)


# ------------------------------------------------------------------------------------ bad inputs
class NoWorldEnv(gym.Env):
    observation_space = spaces.Box(-5, 5, (9 + 8 * 5,), dtype=np.float32)
    action_space = spaces.Box(-1, 1, (4,), dtype=np.float32)

    def reset(self, *, seed=None, options=None):
        return np.zeros(49, dtype=np.float32), {}

    def step(self, action):
        return np.zeros(49, dtype=np.float32), 0.0, False, False, {}


def test_bad_inputs():
    with pytest.raises(ValueError, match="prediction must be one of"):
        small_model(prediction="mpc")
    with pytest.raises(ValueError, match="multiple of the env's dt"):
        small_model(horizon=0.55)
    with pytest.raises(ValueError, match="exceeds the stored prediction horizon"):
        small_model(horizon=1.5)  # stored: 10 steps of 0.1 s
    with pytest.raises(ValueError, match="horizon must be a finite positive number of seconds"):
        small_model(horizon=0.0)
    with pytest.raises(ValueError, match="rollout_dtype"):
        small_model(rollout_dtype="half")
    with pytest.raises(ValueError, match="replan_period=0.55 s must be a positive multiple"):
        small_model(replan_period=0.55)
    with pytest.raises(ValueError, match="longer than the horizon"):
        small_model(replan_period=0.6)  # horizon 0.5 s
    with pytest.raises(ValueError, match="IRP option"):
        small_model(prediction="rp", replan_period=0.2)
    with pytest.raises(ValueError, match="number of seconds"):
        small_model(replan_period="fast")
    with pytest.raises(ValueError, match="clip_bootstrap must be a bool"):
        small_model(clip_bootstrap="yes")
    with pytest.raises(ValueError, match="input_inflation must be one of"):
        small_model(input_inflation="step0")
    with pytest.raises(ValueError, match="option of uncertainty propagation"):
        small_model(input_inflation="observed")
    with pytest.raises(ValueError, match="exposing `world_spec`"):
        IRP("MlpPolicy", DummyVecEnv([NoWorldEnv]))
    with pytest.raises(ValueError, match="Minkowski-inflated"):
        small_model(uncertainty=True)  # env observations are not inflated
    with pytest.raises(ValueError, match="uncertainty=False"):
        small_model(env=venv(spec_small(inflate=True)), uncertainty=False)
    with pytest.raises(ValueError, match="WorldReplayBuffer"):
        small_model(replay_buffer_class=ReplayBuffer)
    with pytest.raises(ValueError, match="optimize_memory_usage"):
        small_model(optimize_memory_usage=True, replay_buffer_kwargs=dict(handle_timeout_termination=False))
    with pytest.raises(ValueError, match="VecNormalize"):
        small_model(env=VecNormalize(venv()))
    with pytest.raises(TypeError):
        small_model(stats_window_size=10)  # DDPG's signature: rejected, as in SB3
    # world_spec present but no info["world"]: caught when learning starts, before any step
    model = small_model(env=venv(with_world=False))
    with pytest.raises(ValueError, match=r"info\['world'\]"):
        model.learn(10)


def test_obs_not_matching_world_is_caught():
    class Shifted(FakeWorldEnv):
        def _obs_info(self):
            obs, info = super()._obs_info()
            return obs + 0.5, info

    model = small_model(env=DummyVecEnv([lambda: Shifted(spec_small())]))
    with pytest.raises(ValueError, match=r"differs from f\(info\['world'\]\)"):
        model.learn(10)


# ------------------------------------------------------------------------------------ training
@pytest.mark.parametrize("prediction,uncertainty", [("rp", False), ("irp", False), ("irp", True)])
def test_learn_logs_target_diagnostics(prediction, uncertainty):
    env = venv(spec_small(uncertainty), n=2, max_steps=20)
    model = small_model(env, prediction=prediction, uncertainty=uncertainty)
    model.set_logger(configure(None, []))
    model.learn(200, log_interval=1)
    model.train(gradient_steps=2, batch_size=16)
    values = model.logger.name_to_value  # recorded, not yet dumped
    for key in (
        "train/critic_loss",
        "train/actor_loss",
        "train/target_mean",
        "train/predicted_return_mean",
        "train/predicted_collision_frac",
    ):
        assert key in values and np.isfinite(values[key]), key
    assert 0.0 <= values["train/predicted_collision_frac"] <= 1.0
    assert model._n_updates > 50


def test_warns_when_critic_targets_exceed_the_largest_return():
    """A target above ``r_max / (1 - gamma)`` (plus the 10 % slack) cannot come from the reward: train() warns
    once, and logs ``train/target_max``; a fresh critic stays below the bound and does not warn, nor does a
    critic just above the bound."""
    import warnings

    spec = spec_small()
    bound = max_return(spec, 0.99)
    assert bound == pytest.approx(spec.reward.no_collision / 0.01)
    model = small_model(venv(spec, max_steps=20), gamma=0.99, clip_bootstrap=False)
    model.set_logger(configure(None, []))
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)  # any warning would fail here
        model.learn(60)
        model.train(gradient_steps=2, batch_size=16)
    assert model.logger.name_to_value["train/target_max"] < bound
    with th.no_grad():
        for q in model.critic_target.q_networks:
            q[-1].weight.zero_()
            q[-1].bias.fill_(1.04 * bound / 0.99**5)  # horizon 0.5 s = 5 steps: bootstrap 1.04 bound
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)
        model.train(gradient_steps=1, batch_size=16)
    assert bound < model.logger.name_to_value["train/target_max"] < bound * (1 + IRP.divergence_slack)
    with th.no_grad():
        for q in model.critic_target.q_networks:
            q[-1].bias.fill_(10 * bound)  # a diverged target critic
    with pytest.warns(UserWarning, match="critic is diverging"):
        model.train(gradient_steps=1, batch_size=16)
    assert model.logger.name_to_value["train/target_max"] > bound
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)
        model.train(gradient_steps=1, batch_size=16)  # once per model
    positive = WorldSpec(max_others=3, prediction_steps=10, reward=dataclasses.replace(spec.reward, v=0.1))
    assert max_return(positive, 0.99) is None


def test_warns_when_critic_targets_fall_below_the_smallest_return():
    """The downward twin: a target below :func:`min_return` (less the slack) warns once, naming the lower bound."""
    spec = spec_small()
    lower = min_return(spec, 0.99)
    model = small_model(venv(spec, max_steps=20), gamma=0.99, clip_bootstrap=False)
    model.set_logger(configure(None, []))
    model.learn(60)
    with th.no_grad():
        for q in model.critic_target.q_networks:
            q[-1].weight.zero_()
            q[-1].bias.fill_(10 * lower)
    with pytest.warns(UserWarning, match="below the smallest achievable return"):
        model.train(gradient_steps=1, batch_size=16)
    assert model.logger.name_to_value["train/target_min"] < lower


@pytest.mark.parametrize("gamma", [0.9, 0.99])
@pytest.mark.parametrize("ends", [-5.0, -400.0])
def test_min_return_is_the_smallest_return_the_reward_pays(gamma, ends):
    """Brute force: the worst return is either the floor's stream forever or ``k`` floored steps and then
    the worst ending (which pays its outcome alone); :func:`min_return` is the minimum over ``k`` (and
    ``None`` without a floor). On the road a step pays at least ``no_collision * exp(floor / no_collision)``."""
    w = dataclasses.replace(RewardWeights(), collision=ends, offroad=min(ends, -5.0))
    spec = WorldSpec(reward=w)
    r_on, r_end = w.no_collision * np.exp(w.penalty_floor / w.no_collision), min(w.collision, w.offroad)
    ks = np.arange(5000)
    worst_ending = np.min(r_on * (1 - gamma**ks) / (1 - gamma) + gamma**ks * r_end)
    assert min_return(spec, gamma) == pytest.approx(min(worst_ending, r_on / (1 - gamma)), rel=1e-9)
    assert min_return(WorldSpec(), 0.99) == pytest.approx(-5.0)
    assert min_return(WorldSpec(reward=dataclasses.replace(w, penalty_floor=None)), gamma) is None


def test_clip_bootstrap_bounds_a_diverged_target_critic():
    """With clip_bootstrap (the default) a target critic far above ``r_max / (1 - gamma)`` gives targets at or
    below the bound, no divergence warning, and ``train/bootstrap_clipped_frac`` = 1 (every bootstrapped
    transition was clipped); a reward unbounded above cannot be clipped: a clear error."""
    import warnings

    spec = spec_small()
    bound = max_return(spec, 0.99)
    model = small_model(venv(spec, max_steps=20), gamma=0.99)
    model.set_logger(configure(None, []))
    model.learn(60)
    model.train(gradient_steps=1, batch_size=16)
    assert model.logger.name_to_value["train/bootstrap_clipped_frac"] == 0.0  # a fresh critic is far below
    with th.no_grad():
        for q in model.critic_target.q_networks:
            q[-1].weight.zero_()
            q[-1].bias.fill_(10 * bound)
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)
        model.train(gradient_steps=1, batch_size=16)
    logged = model.logger.name_to_value
    assert logged["train/target_max"] <= bound + 1e-3
    # predicted collisions / off-road and real terminals are not bootstrapped, hence not clipped
    assert 0.5 < logged["train/bootstrap_clipped_frac"] <= 1.0
    samples = model.replay_buffer.sample(64)
    with th.no_grad():
        out = model._target_builder(samples, model.actor_target, model.critic_target)
    bootstrapped = out.bootstrap != 0
    assert th.equal(out.clipped, bootstrapped)
    np.testing.assert_allclose(out.bootstrap[bootstrapped].numpy(), 0.99**5 * bound, rtol=1e-5)
    # and from below, with the reward's penalty floor: a target critic diverged downward
    lower = min_return(spec, 0.99)
    with th.no_grad():
        for q in model.critic_target.q_networks:
            q[-1].bias.fill_(10 * lower)
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)
        model.train(gradient_steps=1, batch_size=16)
    # floored rewards and a bootstrap at the bound still make a return the reward can pay: at least min_return
    assert model.logger.name_to_value["train/target_min"] >= lower - 1e-3
    with th.no_grad():
        out = model._target_builder(samples, model.actor_target, model.critic_target)
    bootstrapped = out.bootstrap != 0
    assert th.equal(out.clipped, bootstrapped) and int(bootstrapped.sum()) > 0
    np.testing.assert_allclose(out.bootstrap[bootstrapped].numpy(), 0.99**5 * lower, rtol=1e-5)

    positive = WorldSpec(max_others=3, prediction_steps=10, reward=dataclasses.replace(spec.reward, v=0.1))
    with pytest.raises(ValueError, match="unbounded"):
        small_model(venv(positive, max_steps=20), gamma=0.99)
    small_model(venv(positive, max_steps=20), gamma=0.99, clip_bootstrap=False)  # the paper's target: fine


def test_cruise_floor_lifts_a_low_target_critic_and_is_saved(tmp_path):
    """``bootstrap_floor="cruise"``: with a target critic at the reward's lowest return, every bootstrapped
    value is ``gamma^H`` times the cruise value of the ego at the horizon's end
    (``train/bootstrap_floored_frac`` high); the guide's held-goal builder has the same floor; the choice
    survives save / load; an unknown name is a one-line error."""
    from sb3_irp.common.errors import InputError
    from sb3_irp.world import cruise_value

    spec = spec_small()
    model = small_model(venv(spec, max_steps=20), gamma=0.99, bootstrap_floor="cruise", guide_candidates=2,
                        guide_target="held", replan_period=0.2)  # fmt: skip
    assert model._guide_builder is not model._target_builder
    assert model._guide_builder.bootstrap_floor == model._target_builder.bootstrap_floor == "cruise"
    model.set_logger(configure(None, []))
    model.learn(60)
    with th.no_grad():
        for q in model.critic_target.q_networks:
            q[-1].weight.zero_()
            q[-1].bias.fill_(min_return(spec, 0.99))
    model.train(gradient_steps=1, batch_size=16)
    assert 0.5 < model.logger.name_to_value["train/bootstrap_floored_frac"] <= 1.0
    samples = model.replay_buffer.sample(64)
    with th.no_grad():
        out = model._target_builder(samples, model.actor_target, model.critic_target)
    bootstrapped = out.bootstrap != 0
    assert int(bootstrapped.sum()) > 0 and th.equal(out.floored, bootstrapped)
    floor = cruise_value(out.ego_h, samples.road, spec, 0.99)
    np.testing.assert_allclose(out.bootstrap[bootstrapped].numpy(), 0.99**5 * floor[bootstrapped].numpy(), rtol=1e-5)
    model.save(tmp_path / "floored")
    assert IRP.load(tmp_path / "floored", env=venv(spec, max_steps=20))._target_builder.bootstrap_floor == "cruise"
    with pytest.raises(InputError, match="bootstrap_floor"):
        small_model(bootstrap_floor="max")


def test_learn_with_compiled_targets():
    """IRP's default path: the target pieces are torch.compiled (and equal eager, see test_irp_targets)."""
    model = small_model(venv(spec_small(True), max_steps=20), uncertainty=True, compile_targets=True, learning_starts=20)
    model.learn(40)
    assert model._n_updates == 20
    builder = model.target_builder
    assert not any(getattr(builder, name).failed for name in builder.PIECES)


def test_critic_error_logged_at_dump():
    env = venv(max_steps=15)
    model = small_model(env)
    logged = {}
    logger = configure(None, [])
    original = logger.dump

    def dump(step=0):
        logged.update(logger.name_to_value)
        original(step)

    logger.dump = dump
    model.set_logger(logger)
    model.learn(150, log_interval=2)
    assert "train/critic_error" in logged and "train/critic_abs_error" in logged
    assert logged["train/critic_abs_error"] >= abs(logged["train/critic_error"]) - 1e-9


def test_critic_error_estimator_by_hand():
    """Terminated episodes: G is the discounted sum; truncated ones bootstrap with gamma Q(s_end, pi(s_end))."""
    model = small_model(gamma=0.9)
    buf = model.replay_buffer
    rng = np.random.default_rng(0)
    spec = model.world_spec
    from sb3_irp.common.envs import random_worlds

    # env 0: episode A (3 steps, terminated), episode B (2 steps, truncated), then 2 steps of an open episode
    dones = [0, 0, 1, 0, 1, 0, 0]
    timeouts = [0, 0, 0, 0, 1, 0, 0]
    rewards = [1.0, 2.0, -5.0, 0.5, 0.25, 9.0, 9.0]
    obs = rng.uniform(-1, 1, (len(dones), spec.obs_dim)).astype(np.float32)
    next_obs = rng.uniform(-1, 1, (len(dones), spec.obs_dim)).astype(np.float32)
    acts = rng.uniform(-1, 1, (len(dones), 4)).astype(np.float32)
    for t in range(len(dones)):
        w = random_worlds(1, spec, rng)
        info = [{"TimeLimit.truncated": bool(timeouts[t])}]
        buf.add(
            obs[t : t + 1], next_obs[t : t + 1], acts[t : t + 1], np.array([rewards[t]]), np.array([dones[t]]), info, world=w
        )
    stats = model.critic_error()
    with th.no_grad():
        q = model.critic.q1_forward(th.as_tensor(obs[:5]), th.as_tensor(acts[:5]))[:, 0].double().numpy()
        s_end = th.as_tensor(next_obs[4:5])
        tail = float(model.critic(s_end, model.actor(s_end))[0])
    g_a = [1 + 0.9 * 2 + 0.81 * -5, 2 + 0.9 * -5, -5]
    g_b = [0.5 + 0.9 * (0.25 + 0.9 * tail), 0.25 + 0.9 * tail]
    diff = q - np.array(g_a + g_b)
    assert stats["n"] == 5
    np.testing.assert_allclose(stats["critic_error"], diff.mean(), rtol=1e-5)
    np.testing.assert_allclose(stats["critic_abs_error"], np.abs(diff).mean(), rtol=1e-5)


def test_target_networks_are_used_for_rollouts():
    """Changing the online actor does not change the targets; changing the target actor does (IRP)."""
    env = venv(n=1, max_steps=20)
    model = small_model(env, prediction="irp", learning_starts=1000)
    model.learn(64)
    np.random.seed(0)
    samples = model.replay_buffer.sample(32)
    builder = model._target_builder
    with th.no_grad():
        y0 = builder(samples, model.actor_target, model.critic_target).target
        for p in model.actor.parameters():
            p.add_(1.0)
        y1 = builder(samples, model.actor_target, model.critic_target).target
        for p in model.actor_target.parameters():
            p.add_(0.5)
        y2 = builder(samples, model.actor_target, model.critic_target).target
    assert th.equal(y0, y1) and not th.equal(y1, y2)


def test_critic_targets_accessor_is_the_training_target():
    """``IRP.critic_targets(samples)`` is the target ``train()`` fits (the builder with the target
    networks), has no graph, and another ``pi'`` passed in re-plans the rollout (IRP)."""
    model = small_model(venv(n=1, max_steps=20), prediction="irp", learning_starts=1000)
    model.learn(64)
    np.random.seed(0)
    samples = model.replay_buffer.sample(32)
    assert model.target_builder is model._target_builder
    out = model.critic_targets(samples)
    with th.no_grad():
        ref = model._target_builder(samples, model.actor_target, model.critic_target).target
    assert th.equal(out.target, ref) and out.target.shape == (32, 1) and not out.target.requires_grad
    other = small_model(venv(n=1, max_steps=20), prediction="irp", seed=1)
    assert not th.equal(model.critic_targets(samples, other.actor_target).target, ref)


# ------------------------------------------------------------------------------------ save / load
def test_save_load_round_trip(tmp_path):
    env = venv(spec_small(inflate=True), max_steps=20)
    model = small_model(
        env,
        prediction="rp",
        uncertainty=True,
        horizon=0.8,
        gamma=0.95,
        tau=0.01,
        learning_rate=3e-4,
        batch_size=16,
        buffer_size=1234,
        train_freq=(2, "step"),
        gradient_steps=3,
        policy_kwargs=dict(net_arch=[24, 12]),
        replay_buffer_kwargs=dict(handle_timeout_termination=True),
        rollout_dtype="bfloat16",
    )
    model.learn(60)
    path = tmp_path / "model.zip"
    model.save(path)

    # prediction only: no env, no buffer allocated
    loaded = IRP.load(path)
    assert (loaded.prediction, loaded.uncertainty, loaded.horizon, loaded.horizon_steps) == ("rp", True, 0.8, 8)
    assert (loaded.gamma, loaded.tau, loaded.batch_size, loaded.buffer_size, loaded.gradient_steps) == (
        0.95,
        0.01,
        16,
        1234,
        3,
    )
    assert loaded.train_freq.frequency == 2 and loaded.learning_rate == 3e-4
    assert loaded.policy_kwargs["net_arch"] == [24, 12] and loaded.policy_kwargs["n_critics"] == 1
    assert loaded.replay_buffer_class is WorldReplayBuffer
    assert (loaded.compile_targets, loaded.rollout_dtype) == (False, "bfloat16")
    assert loaded._target_builder.rollout_dtype == "bfloat16" and loaded._target_builder.horizon_steps == 8
    assert loaded.world_spec.to_dict() == model.world_spec.to_dict()
    assert "observations" not in loaded.replay_buffer.__dict__ and "world_others" not in loaded.replay_buffer.__dict__
    obs = env.reset()
    np.testing.assert_allclose(loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])

    assert loaded.clip_bootstrap and loaded._target_builder.value_max == pytest.approx(max_return(model.world_spec, 0.95))
    irp = small_model(env, uncertainty=True, horizon=0.8, replan_period=0.4, clip_bootstrap=False,
                      input_inflation="observed")  # fmt: skip
    assert irp._target_builder.observed_inputs and not model._target_builder.observed_inputs
    irp.save(tmp_path / "irp.zip")
    loaded_irp = IRP.load(tmp_path / "irp.zip")
    assert (loaded_irp.replan_period, loaded_irp.replan_steps) == (0.4, 4)
    assert loaded_irp.input_inflation == "observed" and loaded_irp._target_builder.observed_inputs
    assert loaded_irp._target_builder.replan_steps == 4
    assert not loaded_irp.clip_bootstrap and loaded_irp._target_builder.value_max is None

    small = IRP.load(path, buffer_size=1)
    assert small.replay_buffer.buffer_size == 1

    # with an env: continue training
    again = IRP.load(path, env=venv(spec_small(inflate=True), max_steps=20))
    again.learn(40)
    assert again.replay_buffer.size() == 40 and again._n_updates > 0

    # env whose spec contradicts the saved config (no inflated observations) is rejected
    with pytest.raises(ValueError, match="Minkowski-inflated"):
        IRP.load(path, env=venv(spec_small(inflate=False)))


def test_ddpg_baseline_unchanged_on_same_env():
    """The baselines are SB3's own DDPG, untouched by this package: on the same env it keeps the library's
    update (TD3's, with SB3's plain replay buffer), trains, and stores the env's feature observations."""
    from stable_baselines3.td3.td3 import TD3

    import sb3_irp.zoo

    sb3_irp.zoo.register()  # everything this package patches or registers
    assert DDPG.train is TD3.train and DDPG._store_transition is TD3._store_transition
    model = DDPG("MlpPolicy", venv(max_steps=20), learning_starts=20, batch_size=16, policy_kwargs=dict(net_arch=[16]))
    before = [p.detach().clone() for p in model.critic.parameters()]
    model.learn(50)
    assert type(model.replay_buffer) is ReplayBuffer and type(model) is DDPG
    assert model._n_updates == 30  # one gradient step per env step after learning_starts
    assert any(not th.equal(a, b) for a, b in zip(before, model.critic.parameters(), strict=True))
    obs = model.replay_buffer.observations[:50, 0]
    spec = model.get_env().get_attr("world_spec")[0]
    assert obs.shape == (50, spec.obs_dim) and np.all(np.isfinite(obs)) and np.abs(obs).max() > 0


@pytest.mark.parametrize("prediction", ["rp", "irp"])
def test_sampled_targets_never_rank_ending_above_going_on(prediction):
    """The invariant of the reward bounds on sampled targets, with a target critic diverged far below any
    return: a predicted rollout that stays on the road collects rewards >= 0 and a bootstrap >= gamma^H'
    min_return, and min_return is the most an ending pays; so staying on the road is never assigned less
    than ending at the horizon, and a rollout that ends earlier forgoes rewards >= 0."""
    spec = spec_small()
    model = small_model(venv(spec, max_steps=40, n_others=(2, 3)), prediction=prediction, gamma=0.99)
    model.learn(300)
    lower = min_return(spec, 0.99)
    w = spec.reward
    assert lower == max(w.collision, w.offroad)  # the most an ending pays is the lowest clip
    with th.no_grad():
        for q in model.critic_target.q_networks:
            q[-1].weight.zero_()
            q[-1].bias.fill_(-1e4)
        out = model._target_builder(model.replay_buffer.sample(256), model.actor_target, model.critic_target)
    h = model._target_builder.horizon_steps
    going_on = out.valid & ~out.ended_collision & ~out.ended_offroad
    ended = out.valid & (out.ended_collision | out.ended_offroad)
    assert int(going_on.sum()) > 10
    assert th.all(out.predicted_return[going_on] >= 0.0)
    assert th.all(out.bootstrap[going_on] >= 0.99**h * lower - 1e-4)
    assert th.all(out.bootstrap[ended] == 0.0)
