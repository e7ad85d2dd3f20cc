"""WorldReplayBuffer: the world stored with transition t is the world of obs t, across episode boundaries."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_irp import IRP, WorldReplayBuffer
from sb3_irp.common.envs import FakeWorldEnv, random_worlds
from sb3_irp.irp.buffer import WorldReplayBufferSamples
from sb3_irp.irp.irp import world_features
from sb3_irp.world.layout import WorldSpec

th.set_num_threads(1)


def small_spec(inflate: bool = False) -> WorldSpec:
    return WorldSpec(max_others=3, prediction_steps=10, inflate_observation=inflate)


def collect(inflate: bool, n_steps: int = 120, vec_env_cls=DummyVecEnv) -> IRP:
    """Two envs with different episode lengths (9 and 14 steps) so that boundaries interleave."""
    spec = small_spec(inflate)
    env = vec_env_cls([lambda: FakeWorldEnv(spec, max_steps=9), lambda: FakeWorldEnv(spec, max_steps=14)])
    model = IRP(
        "MlpPolicy",
        env,
        uncertainty=inflate,
        horizon=0.5,
        buffer_size=1000,
        learning_starts=10_000,  # collection only
        policy_kwargs=dict(net_arch=[16]),
        seed=0,
        compile_targets=False,
    )
    model.learn(n_steps)
    return model


def assert_aligned(buf: WorldReplayBuffer, spec: WorldSpec) -> int:
    n = buf.size()
    assert n > 0
    world = {
        "ego": buf.world_ego[:n],
        "others": buf.world_others[:n],
        "mask": buf.world_mask[:n],
        "road": buf.world_road[:n],
    }
    np.testing.assert_allclose(world_features(world, spec), buf.observations[:n], atol=1e-5)
    return n


@pytest.mark.parametrize("inflate", [False, True])
def test_stored_world_is_world_of_obs_across_episodes(inflate):
    model = collect(inflate)
    buf = model.replay_buffer
    spec = model.world_spec
    n = assert_aligned(buf, spec)
    assert n == 60 and buf.n_envs == 2
    dones = buf.dones[:n]
    # several episode boundaries in each env, at different rows
    assert dones[:, 0].sum() >= 5 and dones[:, 1].sum() >= 3
    assert not np.array_equal(dones[:, 0], dones[:, 1])
    # continuity: next_obs of t is obs of t+1 within an episode; after a boundary the ego starts at s = 0
    for e in range(2):
        for t in range(n - 1):
            if dones[t, e]:
                assert buf.world_ego[t + 1, e, 0] == 0.0
            else:
                np.testing.assert_array_equal(buf.next_observations[t, e], buf.observations[t + 1, e])
    # time-limit truncations are timeouts (bootstrapped), the worlds are the pre-step ones
    assert buf.timeouts[:n][dones > 0].all()


def test_alignment_through_a_vec_env_wrapper():
    """VecMonitor has its own (empty) reset_infos: IRP must read the wrapped env's."""
    from stable_baselines3.common.vec_env import VecMonitor

    model = collect(False, n_steps=60, vec_env_cls=lambda fns: VecMonitor(DummyVecEnv(fns)))
    assert assert_aligned(model.replay_buffer, model.world_spec) == 30
    assert model.replay_buffer.dones[:30].sum() >= 3


def test_alignment_with_subproc_vec_env():
    from stable_baselines3.common.vec_env import SubprocVecEnv

    model = collect(False, n_steps=40, vec_env_cls=lambda fns: SubprocVecEnv(fns, start_method="fork"))
    assert assert_aligned(model.replay_buffer, model.world_spec) == 20
    model.env.close()


def test_samples_carry_matching_world():
    model = collect(False)
    buf = model.replay_buffer
    np.random.seed(0)
    s = buf.sample(64)
    assert isinstance(s, WorldReplayBufferSamples)
    assert s.others.shape == (64, 3, 11, 7) and s.ego.shape == (64, 9) and s.mask.shape == (64, 3) and s.road.shape == (64, 6)
    world = {k: getattr(s, k).numpy() for k in ("ego", "others", "mask", "road")}
    np.testing.assert_allclose(world_features(world, model.world_spec), s.observations.numpy(), atol=1e-5)
    assert s.discounts is None and s.dones.shape == (64, 1) and s.rewards.shape == (64, 1)


def test_save_load_replay_buffer(tmp_path):
    model = collect(False)
    path = tmp_path / "buffer.pkl"
    model.save_replay_buffer(path)
    spec = model.world_spec
    env = DummyVecEnv([lambda: FakeWorldEnv(spec)] * 2)
    other = IRP("MlpPolicy", env, horizon=0.5, buffer_size=1000, policy_kwargs=dict(net_arch=[16]), compile_targets=False)
    other.load_replay_buffer(path)
    a, b = model.replay_buffer, other.replay_buffer
    assert isinstance(b, WorldReplayBuffer) and b.size() == a.size() and b.pos == a.pos
    for name in ("observations", "actions", "rewards", "dones", "timeouts", "world_ego", "world_others", "world_mask"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert_aligned(b, spec)
    other.learn(20, reset_num_timesteps=False)  # keeps filling the loaded buffer
    assert b.size() == a.size() + 10


def test_lazy_allocation_and_bytes_per_transition():
    spec = WorldSpec()  # K = 5, H = 30
    obs_space = spaces.Box(-5, 5, (spec.obs_dim,), dtype=np.float32)
    act_space = spaces.Box(-1, 1, (4,), dtype=np.float32)
    buf = WorldReplayBuffer(10_000_000, obs_space, act_space, n_envs=2, world_slots=5, prediction_steps=30)
    assert "observations" not in buf.__dict__ and "world_others" not in buf.__dict__
    bpt = buf.bytes_per_transition()
    assert bpt["sb3"] == 2 * 51 * 4 + 4 * 4 + 12  # obs and next_obs (11 + 5 * 8 features), action, reward, done, timeout
    assert bpt["world"] == (9 + 5 * 31 * 7 + 5 + 6) * 4
    assert bpt["total"] == bpt["sb3"] + bpt["world"]
    small = WorldReplayBuffer(4, obs_space, act_space, n_envs=2, world_slots=5, prediction_steps=30)
    w = random_worlds(2, spec, np.random.default_rng(0))
    obs = world_features(w, spec).astype(np.float32)
    small.add(obs, obs, np.zeros((2, 4)), np.zeros(2), np.zeros(2), [{}, {}], world=w)
    assert small.world_others.shape == (2, 2, 5, 31, 7) and small.observations.shape == (2, 2, 51)
    np.testing.assert_array_equal(small.world_others[0], w["others"])


def test_buffer_errors():
    spec = small_spec()
    obs_space = spaces.Box(-5, 5, (spec.obs_dim,), dtype=np.float32)
    act_space = spaces.Box(-1, 1, (4,), dtype=np.float32)
    with pytest.raises(ValueError, match="optimize_memory_usage"):
        WorldReplayBuffer(10, obs_space, act_space, optimize_memory_usage=True, handle_timeout_termination=False)
    buf = WorldReplayBuffer(10, obs_space, act_space, n_envs=1)
    obs = np.zeros((1, spec.obs_dim), dtype=np.float32)
    with pytest.raises(RuntimeError, match="world of s_t"):
        buf.add(obs, obs, np.zeros((1, 4)), np.zeros(1), np.zeros(1), [{}])
    w = random_worlds(1, spec, np.random.default_rng(0))
    with pytest.raises(KeyError, match="lacks"):
        buf.add(obs, obs, np.zeros((1, 4)), np.zeros(1), np.zeros(1), [{}], world={"ego": w["ego"]})
    buf.add(obs, obs, np.zeros((1, 4)), np.zeros(1), np.zeros(1), [{}], world=w)  # infers N=3, H=10
    bad = dict(w, others=np.zeros((1, 3, 8, 7), dtype=np.float32))
    with pytest.raises(ValueError, match="N=3, H=7"):
        buf.add(obs, obs, np.zeros((1, 4)), np.zeros(1), np.zeros(1), [{}], world=bad)


def test_sb3_fields_equal_replay_buffer_samples():
    """The SB3 part of a sample equals what ReplayBuffer._get_samples returns for the same rows."""
    from stable_baselines3.common.buffers import ReplayBuffer

    model = collect(False)
    buf = model.replay_buffer
    inds = np.arange(buf.size())
    np.random.seed(3)
    ours = buf._get_samples(inds)
    np.random.seed(3)
    theirs = ReplayBuffer._get_samples(buf, inds)
    for a, b in zip(ours[:5], theirs[:5], strict=True):
        assert a.dtype == b.dtype and th.equal(a, b)


def test_world_of_all_participants_save_load_and_former_name(tmp_path):
    """Worlds with N = 6 participant slots and K = 3 observed (40 m range): the buffer stores all N, the
    observations are rebuilt from them, save/load round-trips, and ``max_others`` (the former name of
    ``world_slots``, in older pickles and saved kwargs) still loads."""
    spec = WorldSpec(max_others=3, world_slots=6, sensor_range=40.0, prediction_steps=10)

    def make_model():
        env = DummyVecEnv([lambda: FakeWorldEnv(spec, max_steps=12, n_others=(2, 6))])
        kwargs = dict(horizon=0.5, buffer_size=200, batch_size=32, learning_starts=10_000, policy_kwargs=dict(net_arch=[16]))
        return IRP("MlpPolicy", env, seed=0, compile_targets=False, **kwargs)

    model = make_model()
    model.learn(60)
    buf = model.replay_buffer
    assert buf.world_slots == 6 and buf.world_others.shape[2:] == (6, 11, 7)
    n = assert_aligned(buf, spec)
    present = buf.world_mask[:n, 0].sum(axis=-1)
    observed = buf.observations[:n, 0, 11 + 7 :: 8].sum(axis=-1)
    assert np.all(observed <= np.minimum(present, 3)) and np.any(observed < present)
    path = tmp_path / "buffer.pkl"
    model.save_replay_buffer(path)
    other = make_model()
    other.load_replay_buffer(path)
    for name in ("observations", "world_ego", "world_others", "world_mask", "world_road"):
        np.testing.assert_array_equal(getattr(buf, name), getattr(other.replay_buffer, name))
    state = dict(buf.__dict__)
    state["max_others"] = state.pop("world_slots")
    old = WorldReplayBuffer.__new__(WorldReplayBuffer)
    old.__setstate__(state)
    assert old.world_slots == 6
    obs_space, act_space = model.observation_space, model.action_space
    assert WorldReplayBuffer(4, obs_space, act_space, max_others=6, prediction_steps=10).world_slots == 6
    with pytest.raises(ValueError, match="disagree"):
        WorldReplayBuffer(4, obs_space, act_space, world_slots=5, max_others=6)
