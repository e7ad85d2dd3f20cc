"""The advantage-decomposed critic (``AdvantagePolicy``): its algebra, training and save/load."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.torch_layers import FlattenExtractor
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_irp import IRP
from sb3_irp.irp.fake import FakeWorldEnv
from sb3_irp.irp.policies import AdvantageCritic, AdvantagePolicy
from sb3_irp.world.layout import WorldSpec

th.set_num_threads(1)
OBS, ACT = spaces.Box(-1, 1, (6,)), spaces.Box(-1, 1, (4,))


def critic(scale: float, n_critics: int = 2, seed: int = 0) -> AdvantageCritic:
    th.manual_seed(seed)
    return AdvantageCritic(OBS, ACT, [16, 8], FlattenExtractor(OBS), 6, n_critics=n_critics, advantage_scale=scale)


def test_q_is_value_plus_scaled_advantage_difference():
    c = critic(0.1)
    obs, a = th.randn(9, 6), th.rand(9, 4) * 2 - 1
    q = c(obs, a)
    assert len(q) == 2 and all(x.shape == (9, 1) for x in q)
    for i in range(2):
        # by hand, one critic at a time, one row at a time
        for b in range(9):
            v = c.v_networks[i](obs[b : b + 1])
            adv = c.a_networks[i](th.cat([obs[b : b + 1], a[b : b + 1]], 1))
            adv0 = c.a_networks[i](th.cat([obs[b : b + 1], th.zeros(1, 4)], 1))
            th.testing.assert_close(q[i][b : b + 1], v + 0.1 * (adv - adv0))
        # at the reference action the value is V(s) for every state
        th.testing.assert_close(c(obs, th.zeros(9, 4))[i], c.v_networks[i](obs))
    th.testing.assert_close(c.q1_forward(obs, a), q[0])


def test_scale_multiplies_only_the_action_dependence():
    small, big = critic(0.1), critic(1.0)  # same seed: same weights
    obs, a, b = th.randn(5, 6), th.rand(5, 4) * 2 - 1, th.rand(5, 4) * 2 - 1
    gap_small = small.q1_forward(obs, a) - small.q1_forward(obs, b)
    gap_big = big.q1_forward(obs, a) - big.q1_forward(obs, b)
    th.testing.assert_close(gap_big, 10 * gap_small)
    assert gap_big.abs().max() > 1e-4  # the action does matter (else the check above is empty)
    th.testing.assert_close(small(obs, th.zeros(5, 4))[0], big(obs, th.zeros(5, 4))[0])


@pytest.mark.parametrize("scale", [0.0, -1.0, float("nan"), float("inf")])
def test_bad_scale(scale):
    with pytest.raises(ValueError, match="advantage_scale"):
        critic(scale)


def env() -> DummyVecEnv:
    spec = WorldSpec(max_others=3, prediction_steps=10)
    return DummyVecEnv([lambda: FakeWorldEnv(spec, max_steps=20)])


def test_irp_trains_and_round_trips_with_the_advantage_policy(tmp_path):
    model = IRP(
        "AdvantagePolicy",
        env(),
        prediction="irp",
        horizon=0.5,
        buffer_size=500,
        learning_starts=20,
        batch_size=16,
        policy_kwargs=dict(net_arch=[16], n_critics=2, advantage_scale=0.1),
        compile_targets=False,
        seed=0,
    )
    assert isinstance(model.policy, AdvantagePolicy) and model.critic.advantage_scale == 0.1
    before = [p.detach().clone() for p in model.critic.a_networks[0].parameters()]
    model.learn(60)
    assert model._n_updates > 0
    # the advantage network is trained (the critic loss reaches it through the scaled difference)
    assert any(not th.equal(p0, p) for p0, p in zip(before, model.critic.a_networks[0].parameters()))
    model.save(tmp_path / "adv.zip")
    loaded = IRP.load(tmp_path / "adv.zip")
    assert isinstance(loaded.policy, AdvantagePolicy)
    assert loaded.critic.advantage_scale == 0.1 and loaded.critic_target.advantage_scale == 0.1
    obs = th.as_tensor(np.random.default_rng(0).uniform(-1, 1, (4, *model.observation_space.shape)), dtype=th.float32)
    act = th.rand(4, 4) * 2 - 1
    for q, q_loaded in zip(model.critic(obs, act), loaded.critic(obs, act)):
        th.testing.assert_close(q, q_loaded)
