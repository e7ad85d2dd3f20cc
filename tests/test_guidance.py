"""The search-guided actor (sb3_irp.irp.guidance): the best candidate and its gap against a loop over
candidates, IRP's candidate targets against one target call per candidate, and the option's plumbing."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th

pytest.importorskip("gymnasium")
pytest.importorskip("envs")

from exact import exact_obstacles_env as exact_env  # noqa: E402
from stable_baselines3.common.env_util import make_vec_env  # noqa: E402

from sb3_irp import IRP  # noqa: E402
from sb3_irp.common.envs import random_worlds  # noqa: E402
from sb3_irp.common.errors import InputError  # noqa: E402
from sb3_irp.irp.counterfactual import first_step_of, rows_at_actions, uniform_actions  # noqa: E402
from sb3_irp.irp.guidance import best_candidates, guidance_loss, lane_actions  # noqa: E402
from sb3_irp.policies import lane_centres  # noqa: E402
from sb3_irp.world import goal_from_action, goal_range_d  # noqa: E402
from sb3_irp.world.layout import ROAD_D_MAX, ROAD_D_MIN, WorldSpec  # noqa: E402

th.set_num_threads(1)


def test_best_candidates_is_the_loop_over_candidates():
    gen = th.Generator().manual_seed(0)
    k, b = 5, 40
    y = th.randn(k, b, generator=gen)
    y[:, :7] = th.linspace(1.0, 0.0, k)[:, None]  # the actor's own action is the best for these states
    actions = th.rand(k, b, 4, generator=gen) * 2 - 1
    a_star, gap = best_candidates(y, actions)
    for i in range(b):
        j = max(range(k), key=lambda c: float(y[c, i]))
        assert th.equal(a_star[i], actions[j, i])
        assert float(gap[i]) == pytest.approx(float(y[j, i] - y[0, i]))
    assert bool((gap >= 0).all()) and bool((gap[:7] == 0).all()) and bool((gap[7:] > 0).any())
    with pytest.raises(ValueError, match="must be"):
        best_candidates(y, actions[:, :-1])


def test_guidance_loss_pulls_only_where_a_candidate_is_better():
    pi = th.tensor([[0.0, 0.0, 0.0, 0.0], [0.5, 0.5, 0.5, 0.5]], requires_grad=True)
    a_star = th.tensor([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0]])
    gap = th.tensor([2.0, 0.0])
    loss = guidance_loss(pi, a_star, gap)
    assert float(loss.detach()) == pytest.approx(2.0 * 1.0 / 2)
    loss.backward()
    np.testing.assert_allclose(pi.grad.numpy(), [[-2.0, 0, 0, 0], [0, 0, 0, 0]])  # d/dpi gap ||pi - a*||^2 / B


def test_lane_actions_are_lane_centre_goals():
    """Each drawn action's goal ends at a lane centre of its own road (the numpy ``lane_centres`` of the
    lattice, or the goal range's end where that centre lies beyond it), at the constant-acceleration
    distance (``a_s = 0``); every lane of a road is drawn, and ``a_T``, ``a_v`` spread over ``[-1, 1]``."""
    spec = WorldSpec()
    n = 600
    worlds = random_worlds(n, spec, np.random.default_rng(0))
    road = worlds["road"].copy()
    lane = np.arange(n) % 3  # the target lane of a 3-lane road 12 m wide: its edges relative to that centre
    road[:, ROAD_D_MIN], road[:, ROAD_D_MAX] = -2.0 - 4.0 * lane, 10.0 - 4.0 * lane
    ego, road_t = th.as_tensor(worlds["ego"]), th.as_tensor(road)
    th.manual_seed(0)
    a = lane_actions(ego, road_t, spec)
    assert a.shape == (n, 4) and float(a.abs().max()) <= 1.0
    assert float(a[:, 2].abs().max()) < 1e-5
    assert float(a[:, 0].std()) > 0.5 and float(a[:, 3].std()) > 0.5
    d = goal_from_action(a, ego, road_t, spec)[:, 1].numpy()
    d_lo, d_hi = (x.numpy() for x in goal_range_d(ego, road_t, spec))
    for i in range(n):
        allowed = np.clip(lane_centres(road[i]), d_lo[i], d_hi[i])
        assert np.min(np.abs(allowed - d[i])) < 1e-4, (i, d[i], allowed)
    for target in range(3):  # each of the three lanes (clipped alike) is drawn from every target lane
        rows = np.flatnonzero(lane == target)
        allowed = np.clip(lane_centres(road[rows[0]]), d_lo[rows[0]], d_hi[rows[0]])
        drawn = {int(np.argmin(np.abs(allowed - x))) for x in d[rows]}
        assert drawn == set(range(len(allowed)))


@pytest.mark.parametrize(
    ("prediction", "guide_target", "sampler"),
    [("rp", "own", "uniform"), ("irp", "own", "uniform"), ("irp", "held", "uniform"), ("rp", "own", "lanes")],
)
def test_irp_guide_scores_every_candidate_with_its_target(prediction, guide_target, sampler):
    """``IRP._guide`` on a replay batch: its best action and gap are those of one target call per
    candidate (the actor's own action and the draws of the sampler, reproduced from the same seed), with the
    model's own target, or with RP's (a separately built RP model's builder) for ``guide_target="held"``."""
    m = 3
    model = IRP(
        "MlpPolicy", make_vec_env(exact_env, 1), prediction=prediction, batch_size=16, learning_starts=20,
        buffer_size=200, compile_targets=False, guide_candidates=m, guide_target=guide_target,
        guide_sampler=sampler, seed=0,
    )  # fmt: skip
    scorer = model.target_builder
    if guide_target == "held":
        scorer = IRP("MlpPolicy", make_vec_env(exact_env, 1), prediction="rp", compile_targets=False).target_builder
    model.learn(40)
    samples = model.replay_buffer.sample(12)
    th.manual_seed(7)
    with th.no_grad():
        own = model.actor(samples.observations)
    a_star, gap = model._guide(samples, own)
    th.manual_seed(7)

    def targets(builder):
        """``[K, B]``: one target call per candidate."""
        rows = (rows_at_actions(samples, c, first_step_of(model.world_spec)) for c in candidates)
        return th.stack([builder(r, model.actor_target, model.critic_target).target[:, 0] for r in rows])

    with th.no_grad():
        if sampler == "lanes":
            drawn = lane_actions(samples.ego.repeat(m, 1), samples.road.repeat(m, 1), model.world_spec)
        else:
            drawn = uniform_actions(m * 12, own)
        candidates = [own, *drawn.reshape(m, 12, 4)]
        y = targets(scorer)
    best = y.argmax(0)
    for i in range(12):
        assert th.allclose(a_star[i], candidates[int(best[i])][i])
    th.testing.assert_close(gap, y.max(0).values - y[0], atol=1e-5, rtol=1e-5)
    assert bool((gap > 0).any())  # some uniform draw beats the untrained actor somewhere
    if guide_target == "held":  # RP's scores are not IRP's: the option changes what the search sees
        with th.no_grad():
            assert not th.allclose(targets(model.target_builder), y, atol=1e-3)


def test_irp_guide_option_trains_logs_saves_and_checks(tmp_path):
    model = IRP(
        "MlpPolicy", make_vec_env(exact_env, 1), prediction="rp", batch_size=16, learning_starts=20,
        buffer_size=200, compile_targets=False, guide_candidates=2, guide_weight=0.5, guide_target="held",
        guide_sampler="lanes", seed=0,
    )  # fmt: skip
    model.learn(30)
    model.train(gradient_steps=2, batch_size=16)  # records into the logger; learn() dumps at its end
    logged = model.logger.name_to_value
    assert logged["train/guide_gap_mean"] >= 0 and 0 <= logged["train/guide_improved_frac"] <= 1
    before = model.actor(th.zeros(1, model.observation_space.shape[0]))
    model.save(tmp_path / "m.zip")
    loaded = IRP.load(tmp_path / "m.zip")
    assert (loaded.guide_candidates, loaded.guide_weight, loaded.guide_target, loaded.guide_sampler) == (
        2, 0.5, "held", "lanes",
    )  # fmt: skip
    th.testing.assert_close(loaded.actor(th.zeros(1, model.observation_space.shape[0])), before)
    bad_values = (("guide_candidates", -1), ("guide_candidates", 1.5), ("guide_weight", 0.0), ("guide_weight", "1"),
                  ("guide_target", "rp"), ("guide_sampler", "lattice"))  # fmt: skip
    for key, bad in bad_values:
        with pytest.raises(InputError, match=key):
            IRP("MlpPolicy", make_vec_env(exact_env, 1), **{key: bad})
