"""The env's action-time safety filter (``envs/safety.py``, config ``safety_filter``) and the executed action
that the learners store (``sb3_irp.common.actions``)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from test_policies import ROAD3, SPEC, ego_state, make_world

import envs  # noqa: F401  (registers the scenarios)
from envs.safety import SafetyFilter
from sb3_irp.common.actions import executed_actions
from sb3_irp.policies import action_of
from sb3_irp.world.layout import EGO_S

FAST = {"policy_frequency": 5, "prediction_steps": 15}


def keep_lane(world: dict, speed: float) -> np.ndarray:
    """The action of the goal: 3 s ahead, in the target lane's centre, at ``speed`` m/s."""
    ego = world["ego"]
    s = float(ego[EGO_S]) + 3.0 * 0.5 * (float(ego[4]) + speed)
    return action_of(np.array([[3.0, 0.0, s, speed]], dtype=np.float32), world, SPEC)[0]


def test_a_plan_into_a_parked_car_is_replaced_by_a_safe_one_and_a_free_plan_is_kept():
    filt = SafetyFilter()
    blocked = make_world(ego_state(0.0, 0.0), [(30.0, 0.0, 0.0)], ROAD3)
    a = keep_lane(blocked, 13.89)
    assert filt.unsafe(blocked, SPEC, a[None])[0]
    executed, replaced = filt(blocked, SPEC, a)
    assert replaced and not np.allclose(executed, a)
    assert not filt.unsafe(blocked, SPEC, executed[None])[0]
    assert executed.shape == (4,) and np.all(np.abs(executed) <= 1.0)
    # the parked car in the neighbouring lane leaves the lane free: the same action is executed unchanged
    free = make_world(ego_state(0.0, 0.0), [(30.0, 4.0, 0.0)], ROAD3)
    a = keep_lane(free, 13.89)
    executed, replaced = filt(free, SPEC, a)
    assert not replaced and np.array_equal(executed, a.astype(np.float32))


@pytest.mark.parametrize("env_id", ["irp-obstacles-v0", "irp-overtake-v0"])
def test_the_filter_stops_the_constant_goal_crashing(env_id):
    """The zero goal drives into the parked cars; with the filter on the same episodes end without a collision,
    the env reports every action it replaced, and the episode's filter rate counts them."""
    outcomes = {}
    for flt in (False, True):
        env = gym.make(env_id, config={**FAST, "safety_filter": flt}).unwrapped
        rows = []
        for seed in (0, 1):
            env.reset(seed=seed)
            done, replaced, steps = False, 0, 0
            while not done:
                _, _, term, trunc, info = env.step(np.zeros(4))
                done, steps = term or trunc, steps + 1
                if flt:
                    assert info["executed_action"].shape == (4,)
                    assert info["filtered"] == (not np.allclose(info["executed_action"], 0.0))
                    replaced += int(info["filtered"])
                else:
                    assert "executed_action" not in info and "filter_rate" not in info
            if flt:
                assert info["filter_rate"] == pytest.approx(replaced / steps)
            rows.append(info["outcome"])
        outcomes[flt] = rows
    assert outcomes[False] == ["is_collision", "is_collision"]
    assert "is_collision" not in outcomes[True]


def test_the_filter_needs_goal_actions():
    with pytest.raises(ValueError, match="safety_filter.*action='goal'"):
        gym.make("irp-obstacles-v0", config={"safety_filter": True, "action": "control"})


def test_executed_actions_replaces_only_reporting_rows():
    policy = np.array([[0.1, 0.2, 0.3, 0.4], [0.5, 0.6, 0.7, 0.8]], dtype=np.float32)
    out = executed_actions(policy, [{"executed_action": np.array([1, -1, 0, 0.5])}, {}])
    np.testing.assert_array_equal(out[0], [1, -1, 0, 0.5])
    np.testing.assert_array_equal(out[1], policy[1])
    assert policy[0, 0] == np.float32(0.1)  # the input is not modified
    assert executed_actions(policy, [{}, None]) is policy


@pytest.mark.parametrize("algo", ["ddpg", "rp"])
def test_learners_store_the_executed_action(algo):
    """With the filter on, every stored action is the env's executed one, not the policy's."""
    from stable_baselines3.common.callbacks import BaseCallback

    from sb3_irp.zoo.algos import register_algorithms

    cls = register_algorithms()[algo]
    seen: list[np.ndarray] = []
    given: list[np.ndarray] = []

    class Record(BaseCallback):
        def _on_step(self) -> bool:
            seen.append(np.asarray(self.locals["infos"][0]["executed_action"]))
            given.append(np.asarray(self.locals["actions"][0]))
            return True

    env = gym.make("irp-obstacles-v0", config={**FAST, "safety_filter": True, "action": "goal"})
    kwargs = {"horizon": 3.0} if algo != "ddpg" else {}
    model = cls("MlpPolicy", env, learning_starts=10_000, buffer_size=200, batch_size=32, seed=3, **kwargs)
    model.learn(120, callback=Record())
    stored = model.replay_buffer.actions[: len(seen), 0]
    np.testing.assert_allclose(stored, np.stack(seen), atol=1e-6)
    # the filter did replace some of the policy's actions, so storing the policy's would differ
    assert any(not np.allclose(a, b) for a, b in zip(seen, given))


def test_rp_keeps_the_goals_the_filter_rejected_and_fits_its_critic_at_them():
    """``rejected_goals=K``: every goal the filter replaced goes to the side buffer with its ``s_t`` (the main
    buffer still stores the executed goal there); its sampled rows carry the world model's first step at the
    rejected goal; every critic update sees ``K`` more rows; most rejected goals are predicted to end the rollout
    in a collision or off the road, where the executed goals at the same states are not."""
    import torch as th
    from stable_baselines3.common.callbacks import BaseCallback

    from sb3_irp.irp.counterfactual import predicted_first_step
    from sb3_irp.zoo.algos import register_algorithms

    steps: list[tuple[bool, np.ndarray]] = []

    class Record(BaseCallback):
        def _on_step(self) -> bool:
            info = self.locals["infos"][0]
            steps.append((bool(info["filtered"]), np.asarray(self.locals["buffer_actions"][0], dtype=np.float32)))
            return True

    env = gym.make("irp-obstacles-v0", config={**FAST, "safety_filter": True, "action": "goal"})
    model = register_algorithms()["rp"](
        "MlpPolicy", env, learning_starts=10_000, buffer_size=400, batch_size=16, seed=3, horizon=3.0, rejected_goals=8
    )
    model.learn(150, callback=Record())
    filtered = [i for i, (f, _) in enumerate(steps) if f]
    rejected = model._rejected
    assert rejected is not None and rejected.size() == len(filtered) > 0
    side = rejected.buffer
    np.testing.assert_allclose(side.actions[: len(filtered), 0], np.stack([steps[i][1] for i in filtered]), atol=1e-6)
    main = model.replay_buffer
    np.testing.assert_array_equal(side.observations[: len(filtered), 0], main.observations[filtered, 0])
    np.testing.assert_array_equal(side.world_ego[: len(filtered), 0], main.world_ego[filtered, 0])
    assert not np.allclose(side.actions[: len(filtered), 0], main.actions[filtered, 0])

    rows = rejected.sample(32, model._first_step)
    r0, done = predicted_first_step(rows.ego, rows.others, rows.mask, rows.road, rows.actions, model.world_spec)
    np.testing.assert_allclose(rows.rewards[:, 0].numpy(), r0.numpy(), atol=1e-6)
    np.testing.assert_array_equal(rows.dones[:, 0].numpy() > 0.5, done.numpy())
    ended = lambda out: (out.ended_collision | out.ended_offroad).float().mean().item()  # noqa: E731
    executed = main._get_samples_at(np.array(filtered), np.zeros(len(filtered), dtype=int))
    assert ended(model.critic_targets(rows)) >= 0.5 > ended(model.critic_targets(executed)) + 0.25

    seen: list[int] = []
    forward = model.critic.forward
    model.critic.forward = lambda obs, act: (seen.append(obs.shape[0]), forward(obs, act))[1]
    model.train(gradient_steps=2, batch_size=16)
    assert seen[:1] == [16 + 8] and th.isfinite(th.as_tensor(model.logger.name_to_value["train/critic_loss"]))


def test_the_rejected_goals_are_saved_with_the_replay_buffer_and_restored_on_load(tmp_path):
    """``save_replay_buffer`` writes the side buffer of rejected goals into the buffer's file and
    ``load_replay_buffer`` restores it, row for row, so a resumed run fits ``Q`` at the same rejected goals;
    a model that keeps none ignores it, and a file without one leaves the side buffer empty with a warning."""
    from sb3_irp.zoo.algos import register_algorithms

    rp = register_algorithms()["rp"]

    def make(k: int):
        env = gym.make("irp-obstacles-v0", config={**FAST, "safety_filter": True, "action": "goal"})
        kwargs = dict(learning_starts=10_000, buffer_size=400, batch_size=16, seed=3, horizon=3.0)
        return rp("MlpPolicy", env, rejected_goals=k, **kwargs)

    model = make(8)
    model.learn(120)
    side = model._rejected.buffer
    assert side.size() > 0
    path = tmp_path / "buffer.pkl"
    model.save_replay_buffer(path)

    resumed = make(8)
    assert resumed._rejected.size() == 0
    resumed.load_replay_buffer(path)
    got = resumed._rejected.buffer
    assert got is not side and got.size() == side.size() and got.pos == side.pos
    for name in ("observations", "actions", "world_ego", "world_others", "world_mask", "world_road"):
        np.testing.assert_array_equal(getattr(got, name), getattr(side, name))
    assert resumed.replay_buffer.size() == model.replay_buffer.size()
    rows = resumed._rejected.sample(4, resumed._first_step)
    assert rows.actions.shape == (4, 4)

    plain = make(0)
    plain.load_replay_buffer(path)  # a side buffer it does not keep: ignored
    assert plain._rejected is None and plain.replay_buffer.size() == model.replay_buffer.size()
    plain.save_replay_buffer(tmp_path / "plain.pkl")
    with pytest.warns(UserWarning, match="no rejected goals"):
        make(8).load_replay_buffer(tmp_path / "plain.pkl")
