"""sb3_irp.critic_error and scripts/critic_error.py: Q against realized returns on a tiny untrained model."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest
import torch as th

gym = pytest.importorskip("gymnasium")
envs = pytest.importorskip("envs")

from sb3_irp.critic_error import (  # noqa: E402
    default_extend,
    episode_critic_error,
    summarize_critic_error,
    tail_weights,
)

ROOT = Path(__file__).resolve().parents[1]
GAMMA = 0.9  # short discount horizon: default_extend(0.9, 0.05) = 29 continuation steps
COLLISION, TIMEOUT = 20_000, 20_002  # how the tiny model's episodes with these seeds end


def tiny_model(env):
    """An untrained zoo ``irp`` model with two [16, 16] critics (its deterministic policy times out)."""
    from stable_baselines3.common.vec_env import DummyVecEnv

    from sb3_irp.zoo.cli import check_algo

    return check_algo("irp")(
        "MlpPolicy",
        DummyVecEnv([lambda: env]),
        buffer_size=1,
        gamma=GAMMA,
        seed=0,
        compile_targets=False,
        policy_kwargs=dict(net_arch=[16, 16], n_critics=2),
    )


@pytest.fixture(scope="module")
def model_env():
    from sb3_irp.zoo import register

    register(require_envs=False)
    env = gym.make("irp-obstacles-v0")
    return tiny_model(env), env


def slow_episode(model, env, seed, extend):
    """The episode by hand: observations, env actions and rewards, then ``extend`` steps past a truncation."""
    obs, _ = env.reset(seed=seed)
    observations, actions, rewards = [], [], []
    while True:
        action, _ = model.predict(obs, deterministic=True)
        observations.append(obs)
        actions.append(action)
        obs, r, terminated, truncated, _ = env.step(action)
        rewards.append(float(r))
        if terminated or truncated:
            break
    length = len(rewards)
    extra = 0
    while not terminated and extra < extend:
        action, _ = model.predict(obs, deterministic=True)
        obs, r, terminated, _, _ = env.unwrapped.step(action)
        rewards.append(float(r))
        extra += 1
    return np.array(observations), np.array(actions), rewards, length, extra, terminated


def test_default_extend_is_the_fewest_steps_below_the_tail_weight():
    for gamma, w in ((0.99, 0.05), (0.9, 0.05), (0.95, 0.01)):
        e = default_extend(gamma, w)
        assert gamma**e < w <= gamma ** (e - 1)
    assert default_extend(0.99, 0.05) == 299


def test_returns_and_values_match_a_slow_loop_and_the_critics_called_directly(model_env):
    model, env = model_env
    extend = default_extend(GAMMA, 0.05)
    for seed, outcome in ((COLLISION, "is_collision"), (TIMEOUT, "is_timeout")):
        ep = episode_critic_error(model, env, seed, tail_weight=0.05)
        assert ep["outcome"] == outcome
        obs, actions, rewards, length, extra, terminated = slow_episode(model, env, seed, extend)
        assert len(ep["g"]) == ep["length"] == length
        assert ep["extra_steps"] == extra == (0 if outcome == "is_collision" else extend)
        slow_g = [sum(GAMMA**k * rewards[t + k] for k in range(len(rewards) - t)) for t in range(length)]
        np.testing.assert_allclose(ep["g"], slow_g, rtol=1e-9, atol=1e-9)
        with th.no_grad():
            # the env's action box is [-1, 1], so env actions are the critic's (scaled) actions
            qs = model.critic(th.as_tensor(obs, dtype=th.float32), th.as_tensor(actions, dtype=th.float32))
        q0, q1 = qs[0][:, 0].double().numpy(), qs[1][:, 0].double().numpy()
        assert np.abs(q0 - q1).max() > 1e-6  # two different critics: the minimum is not critic 0
        np.testing.assert_allclose(ep["q0"], q0, rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(ep["q_min"], np.minimum(q0, q1), rtol=1e-5, atol=1e-5)
        # continued to the default extension, every step's missing weight is gamma^(T+E-t) < 0.05
        assert all(ep["counted"]) and max(ep["tail"]) < 0.05


def test_without_continuation_a_time_out_counts_only_steps_far_from_its_end(model_env):
    model, env = model_env
    ep = episode_critic_error(model, env, TIMEOUT, tail_weight=0.05, extend=0)
    assert ep["is_timeout"] and not ep["terminated"] and ep["extra_steps"] == 0
    T = ep["length"]
    counted = np.array(ep["counted"])
    expected = np.array([GAMMA ** (T - t) < 0.05 for t in range(T)])
    np.testing.assert_array_equal(counted, expected)
    assert counted[0] and not counted[-1]
    assert int((~counted).sum()) == default_extend(GAMMA, 0.05) - 1  # the last 28 steps: 0.9^28 >= 0.05
    s = summarize_critic_error([ep])
    assert s["n"] == int(counted.sum()) and s["excluded"] == T - s["n"]
    d = np.array(ep["q_min"])[counted] - np.array(ep["g"])[counted]
    assert s["mean_error"] == pytest.approx(d.mean()) and s["mean_abs_error"] == pytest.approx(np.abs(d).mean())
    # a terminated episode's return is complete: every step counts, whatever its distance to the end
    crash = episode_critic_error(model, env, COLLISION, tail_weight=0.05, extend=0)
    assert crash["terminated"] and all(crash["counted"]) and max(crash["tail"]) == 0.0
    assert tail_weights(5, 0, True, GAMMA).tolist() == [0.0] * 5
    np.testing.assert_allclose(tail_weights(3, 2, False, 0.5), [0.5**5, 0.5**4, 0.5**3])


def load_script():
    spec = importlib.util.spec_from_file_location("critic_error_script", ROOT / "scripts" / "critic_error.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_script_writes_the_table_json_and_plot_and_refuses_bad_input(model_env, tmp_path, capsys):
    model, _ = model_env
    path = tmp_path / "irp.zip"
    model.save(path)
    script = load_script()
    out, png = tmp_path / "ce.json", tmp_path / "ce.png"
    assert script.main([f"tiny={path}", "-n", "1", "-o", str(out), "--plot", str(png), "--no-progress"]) == 0
    data = json.loads(out.read_text())
    (res,) = data["models"]
    assert res["label"] == "tiny" and res["algo"] == "irp" and res["gamma"] == pytest.approx(GAMMA)
    assert res["n_critics"] == 2 and res["summary"]["n"] == res["per_episode"][0]["length"]
    assert png.stat().st_size > 0
    assert "tiny" in capsys.readouterr().out
    with pytest.raises(SystemExit) as exc:
        script.main([str(tmp_path / "missing.zip"), "-o", str(out)])
    assert exc.value.code == 2
    assert "no model file" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:  # the goal-action model on the control-action env
        script.main([str(path), "-n", "1", "--env-kwargs", "config:{'action':'control'}", "-o", str(out)])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "error:" in err
