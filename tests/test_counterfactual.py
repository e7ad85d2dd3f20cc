"""Counterfactual critic samples (sb3_irp.irp.counterfactual): the predicted first step is the env's step,
the extra rows are copies of the stored worlds at fresh actions, and IRP fits its critic on all rows."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th

pytest.importorskip("gymnasium")
pytest.importorskip("envs")

from exact import exact_obstacles_env as exact_env  # noqa: E402
from stable_baselines3.common.env_util import make_vec_env  # noqa: E402

from sb3_irp import IRP  # noqa: E402
from sb3_irp.common.errors import InputError  # noqa: E402
from sb3_irp.irp.buffer import WorldReplayBufferSamples  # noqa: E402
from sb3_irp.irp.counterfactual import first_step_of, predicted_first_step, with_counterfactual_actions  # noqa: E402
from sb3_irp.irp.irp import world_features  # noqa: E402

th.set_num_threads(1)


def transitions(n_episodes: int, steps: int) -> tuple[WorldReplayBufferSamples, object]:
    """Random-action transitions of the exact env as one batch (rewards and terminations as the env paid)."""
    env = exact_env()
    spec = env.unwrapped.world_spec
    rows = []
    for seed in range(n_episodes):
        rng = np.random.default_rng(seed)
        _, info = env.reset(seed=seed)
        for _ in range(steps):
            a = rng.uniform(-1, 1, 4).astype(np.float32)
            world = info["world"]
            _, r, terminated, truncated, info = env.step(a)
            rows.append((world, a, r, terminated))
            if terminated or truncated:
                break
    t = lambda key: th.stack([th.as_tensor(np.asarray(w[key])) for w, *_ in rows])  # noqa: E731
    obs = th.as_tensor(np.stack([world_features(w, spec) for w, *_ in rows]), dtype=th.float32)
    samples = WorldReplayBufferSamples(
        obs, th.as_tensor(np.stack([a for _, a, _, _ in rows])), obs,
        th.tensor([[float(d)] for *_, d in rows]), th.tensor([[float(r)] for _, _, r, _ in rows]), None,
        t("ego"), t("others"), t("mask"), t("road"),
    )  # fmt: skip
    return samples, spec


def test_predicted_first_step_is_what_the_env_paid():
    """Under exact tracking and perception, the world model's first step of the *taken* action reproduces the
    env's reward and its termination, collisions included: the counterfactual rows get the env's step."""
    samples, spec = transitions(6, 60)
    r0, done = predicted_first_step(samples.ego, samples.others, samples.mask, samples.road, samples.actions, spec)
    np.testing.assert_allclose(r0.numpy(), samples.rewards[:, 0].numpy(), atol=1e-3)
    np.testing.assert_array_equal(done.float().numpy(), samples.dones[:, 0].numpy())
    assert samples.dones.sum() >= 1  # the termination branch is covered


def test_compiled_first_step_equals_eager():
    """``first_step_of(spec, compile=True)`` (IRP's default with ``compile_targets``) predicts the rewards and
    terminations of the eager :func:`predicted_first_step`, at the taken actions and at uniform ones."""
    samples, spec = transitions(6, 60)
    world = (samples.ego, samples.others, samples.mask, samples.road)
    compiled = first_step_of(spec, compile=True)
    th.manual_seed(1)
    for actions in (samples.actions, 2 * th.rand_like(samples.actions) - 1):
        r_eager, done_eager = predicted_first_step(*world, actions, spec)
        r, done = compiled(*world, actions)
        assert not compiled.failed  # the compiled graph ran, not the eager fallback
        np.testing.assert_allclose(r.numpy(), r_eager.numpy(), atol=1e-5)
        assert th.equal(done, done_eager)
    assert samples.dones.any()  # the taken actions cover the termination branch


def test_counterfactual_rows_are_stored_worlds_at_new_actions():
    """Layout: the stored rows first and unchanged, then ``m`` copies of every world at uniform actions in
    ``[-1, 1]^4``, each with the first step a batch of one predicts for that world and action."""
    samples, spec = transitions(2, 20)
    b, m = samples.actions.shape[0], 3
    th.manual_seed(0)
    out = with_counterfactual_actions(samples, m, first_step_of(spec))
    assert out.actions.shape == ((1 + m) * b, 4)
    for stored, full in zip(samples, out):
        if stored is not None:
            assert th.equal(full[:b], stored)
    extra = out.actions[b:]
    assert float(extra.abs().max()) <= 1.0 and float(extra.std()) > 0.4  # spread over the cube
    assert not th.equal(extra[:b], samples.actions)
    for j in range(m):
        for i in range(0, b, 7):
            row = (1 + j) * b + i
            for key in ("ego", "others", "mask", "road", "observations"):
                assert th.equal(getattr(out, key)[row], getattr(samples, key)[i])
            world = (x[i : i + 1] for x in (samples.ego, samples.others, samples.mask, samples.road))
            r0, done = predicted_first_step(*world, out.actions[row : row + 1], spec)
            assert float(out.rewards[row, 0]) == pytest.approx(float(r0[0]), abs=1e-6)
            assert float(out.dones[row, 0]) == float(done[0])
    assert with_counterfactual_actions(samples, 0, first_step_of(spec)) is samples


def test_irp_fits_the_critic_on_stored_and_counterfactual_rows():
    """``IRP(counterfactual_actions=M)`` evaluates its critics on ``(1 + M) * batch_size`` rows per update;
    ``M = 0`` keeps the paper's batch; a bad ``M`` is a one-line error."""
    seen: list[int] = []
    for m in (0, 2):
        model = IRP(
            "MlpPolicy", make_vec_env(exact_env, 1), prediction="rp", batch_size=16, learning_starts=20,
            buffer_size=200, compile_targets=False, counterfactual_actions=m, seed=0,
        )  # fmt: skip
        forward = model.critic.forward
        sizes: list[int] = []

        def spy(obs, actions, forward=forward, sizes=sizes):
            sizes.append(obs.shape[0])
            return forward(obs, actions)

        model.critic.forward = spy
        model.learn(30)
        # the critic's forwards in train(): the update batch (the actor loss uses q1_forward)
        seen.append(max(sizes))
    assert seen == [16, 48]
    for bad in (-1, 1.5, True):
        for key in ("counterfactual_actions", "bootstrap_candidates"):
            with pytest.raises(InputError, match=key):
                IRP("MlpPolicy", make_vec_env(exact_env, 1), **{key: bad})
