"""The critic's error against realized returns of its own deterministic policy, on seeded episodes.

For a saved model with a TD3-style critic (SB3's ``DDPG`` for the baselines, :class:`sb3_irp.IRP` for RP,
IRP and IRP+UP) the deterministic policy drives episodes reset with seeds ``seed, seed + 1, ...``, and at
every decision ``t`` of an episode of ``T`` steps

    Q_min(o_t, a_t) = min_i Q_i(o_t, a_t)      (the value the bootstrap targets use),   Q_0(o_t, a_t)
    G_t = sum_{k >= 0} gamma^k r_{t+k}          (realized discounted return, reward units)

are compared: error ``Q - G`` (positive: the critic overestimates its policy), absolute error ``|Q - G|``.
``a_t`` is the action the policy sent (scaled to the critic's ``[-1, 1]`` box), ``gamma`` the model's.

Truncation. A goal or a time limit ends an episode with ``truncated=True``, and training bootstraps through
it (SB3, and IRP's rollouts drive on past the goal): the critic estimates the return of driving on. The
observation holds no clock and no goal, so the realized continuation exists: after a truncation the same
env is stepped on (``env.unwrapped.step``, the same policy) for at most ``extend`` more steps, or until a
collision or off-road terminates it. Step ``t`` counts only when the weight of the return still missing,

    w_t = 0                                  if the (continued) episode terminated,
    w_t = gamma^(T + E - t)                  otherwise (``E`` continuation steps),

is below ``tail_weight`` (default 0.05): the excluded part of ``G_t`` is ``w_t V(s_end)``, at most
``tail_weight`` times the largest value. The default ``extend`` is the smallest ``E`` with
``gamma^E < tail_weight`` (299 steps for ``gamma = 0.99``), so every step of every episode counts; with
``extend = 0`` only terminated episodes and no step of a truncated one do (for ``gamma^T >= tail_weight``).
The continuation steps themselves are not scored, only the states of the episode proper.

Why no table on shared states: ``Q^{pi_m}(s, a)`` of model ``m`` values following ``pi_m`` after ``a``; the
returns realized from a reference policy's states follow ``pi_ref``, so ``Q_m(s_t, a_t^ref) - G^ref_t`` is
the error of nothing unless ``pi_m = pi_ref``, and the returns of ``pi_m`` from those states would need the
simulator restored to each state (its traffic and noise generators included). The paper's claim is about
the approximation error of ``Q^pi`` of each method's own policy, which is what is measured here, on the
states that policy visits (as in TD3's overestimation measurements).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from sb3_irp.zoo import ZooError

#: default bound on the weight of the missing tail of a counted return
TAIL_WEIGHT = 0.05


def discounted_returns(rewards: Sequence[float] | np.ndarray, gamma: float) -> np.ndarray:
    """``G_t = sum_{k=t}^{T-1} gamma^(k-t) r_k`` for ``t = 0 .. T-1`` (float64, backward recursion)."""
    r = np.asarray(rewards, dtype=np.float64)
    g = np.empty_like(r)
    acc = 0.0
    for t in range(r.size - 1, -1, -1):
        acc = r[t] + gamma * acc
        g[t] = acc
    return g


def default_extend(gamma: float, tail_weight: float = TAIL_WEIGHT) -> int:
    """The smallest number of continuation steps ``E`` with ``gamma^E < tail_weight``."""
    if not 0.0 < tail_weight < 1.0:
        raise ZooError(f"tail weight must be in (0, 1), got {tail_weight}")
    if gamma <= 0.0:
        return 1
    if gamma >= 1.0:
        raise ZooError(f"gamma {gamma} >= 1: the discounted return has no finite horizon")
    return int(math.floor(math.log(tail_weight) / math.log(gamma))) + 1


def tail_weights(length: int, extra: int, terminated: bool, gamma: float) -> np.ndarray:
    """Weight of the return missing after the rewards seen, for each step ``t < length`` of the episode
    proper: ``0`` when the continued episode terminated, else ``gamma^(length + extra - t)``."""
    if terminated:
        return np.zeros(length)
    return gamma ** (length + extra - np.arange(length, dtype=np.float64))


def critic_values(model: Any, observations: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(Q_min, Q_0)`` of ``model.critic`` at the observations ``[T, ...]`` and env actions ``[T, A]``.

    The actions are scaled to the critic's ``[-1, 1]`` box with the policy's ``scale_action`` (what the
    replay buffer stores); ``Q_min`` is the minimum over the critics (the bootstrap value)."""
    import torch as th

    obs_t, _ = model.policy.obs_to_tensor(np.asarray(observations))
    act = model.policy.scale_action(np.asarray(actions, dtype=np.float32))
    act_t = th.as_tensor(np.asarray(act, dtype=np.float32), device=model.device)
    with th.no_grad():
        qs = th.cat(model.critic(obs_t, act_t), dim=1).double().cpu().numpy()  # [T, n_critics]
    return qs.min(axis=1), qs[:, 0]


def continue_episode(model: Any, env: Any, obs: np.ndarray, max_steps: int) -> tuple[np.ndarray, bool, str | None]:
    """Step ``env.unwrapped`` on from ``obs`` (after a truncation) with the deterministic policy for at most
    ``max_steps`` steps or until termination: ``(rewards, terminated, outcome of the termination)``."""
    base = env.unwrapped
    rewards: list[float] = []
    for _ in range(max_steps):
        action, _ = model.predict(obs, deterministic=True)
        obs, reward, terminated, _, info = base.step(action)
        rewards.append(float(reward))
        if terminated:
            return np.asarray(rewards), True, info.get("outcome")
    return np.asarray(rewards), False, None


def episode_critic_error(
    model: Any, env: Any, seed: int, tail_weight: float = TAIL_WEIGHT, extend: int | None = None
) -> dict[str, Any]:
    """One deterministic episode reset with ``seed``: per step ``Q_min``, ``Q_0``, ``G`` and whether it counts.

    ``extend``: continuation steps after a truncation (default :func:`default_extend`); see the module
    docstring for the rule. Returns the episode's record of :func:`sb3_irp.evaluate.run_episode` (without
    its trace) plus ``q_min``, ``q0``, ``g``, ``tail`` (``w_t``) and ``counted`` lists, ``extra_steps``
    and ``continuation`` (``None``, ``"cut"`` or the terminal outcome of the continuation)."""
    from sb3_irp.evaluate import run_episode

    gamma = float(model.gamma)
    extend = default_extend(gamma, tail_weight) if extend is None else int(extend)
    ep = run_episode(model, env, seed, deterministic=True, trace=True)
    rewards = ep.pop("rewards")
    observations, actions, last_obs = ep.pop("observations"), ep.pop("actions"), ep.pop("last_obs")
    for key in ("worlds", "last_world"):
        ep.pop(key)
    length = int(rewards.size)
    terminated = bool(ep["terminated"])
    extra = np.zeros(0)
    continuation: str | None = None
    if not terminated and extend > 0:
        extra, terminated, outcome = continue_episode(model, env, last_obs, extend)
        continuation = outcome if terminated else "cut"
    g = discounted_returns(np.concatenate([rewards, extra]), gamma)[:length]
    w = tail_weights(length, int(extra.size), terminated, gamma)
    q_min, q0 = critic_values(model, observations, actions)
    ep.update(
        q_min=q_min.tolist(),
        q0=q0.tolist(),
        g=g.tolist(),
        tail=w.tolist(),
        counted=(w < tail_weight).tolist(),
        extra_steps=int(extra.size),
        continuation=continuation,
    )
    return ep


def _stats(q: np.ndarray, g: np.ndarray) -> dict[str, float]:
    d = q - g
    nan = float("nan")
    return {
        "mean_error": float(d.mean()) if d.size else nan,
        "mean_abs_error": float(np.abs(d).mean()) if d.size else nan,
        "mean_q": float(q.mean()) if q.size else nan,
        "mean_g": float(g.mean()) if g.size else nan,
    }


def summarize_critic_error(episodes: list[dict[str, Any]]) -> dict[str, Any]:
    """Over the counted steps of all episodes: ``n``, ``excluded``, then for ``Q_min`` ``mean_error``,
    ``mean_abs_error``, ``mean_q``, ``mean_g`` and for critic 0 ``q0_mean_error``, ``q0_mean_abs_error``;
    ``by_outcome``: the ``Q_min`` statistics per episode outcome."""

    def gather(eps: list[dict[str, Any]], key: str) -> np.ndarray:
        parts = [np.asarray(e[key], dtype=np.float64)[np.asarray(e["counted"], dtype=bool)] for e in eps]
        return np.concatenate(parts) if parts else np.zeros(0)

    q_min, q0, g = gather(episodes, "q_min"), gather(episodes, "q0"), gather(episodes, "g")
    out: dict[str, Any] = {
        "n": int(g.size),
        "excluded": int(sum(len(e["counted"]) for e in episodes) - g.size),
        **_stats(q_min, g),
    }
    s0 = _stats(q0, g)
    out["q0_mean_error"], out["q0_mean_abs_error"] = s0["mean_error"], s0["mean_abs_error"]
    by_outcome: dict[str, Any] = {}
    for outcome in sorted({str(e["outcome"]) for e in episodes}):
        eps = [e for e in episodes if str(e["outcome"]) == outcome]
        qo, go = gather(eps, "q_min"), gather(eps, "g")
        by_outcome[outcome] = {"episodes": len(eps), "n": int(go.size), **_stats(qo, go)}
    out["by_outcome"] = by_outcome
    return out


def load_model_and_env(model_path: str, env_kwargs: dict[str, Any] | None = None) -> tuple[Any, Any, str, str, dict]:
    """``(model, env, algo, env_id, env_kwargs)`` for a saved zoo model: the env built with the kwargs of its
    training (updated by ``env_kwargs``) and the algorithm's fixed env settings, like
    ``python -m sb3_irp.evaluate``. ``ZooError`` (one line) for a missing file, a model without a critic or
    one that does not fit the env."""
    import gymnasium as gym
    from stable_baselines3.common.vec_env import DummyVecEnv

    from sb3_irp.evaluate import load_model, training_env_kwargs
    from sb3_irp.zoo import SCENARIOS, ZOO_ALGOS, register
    from sb3_irp.zoo.cli import apply_fixed_env_config, check_algo, check_env, merge_env_kwargs
    from sb3_irp.zoo.meta import model_identity

    register(require_envs=False)
    algo, env_id = model_identity(model_path)  # raises on a missing / non-model file
    if algo is None or env_id is None:
        raise ZooError(f"{model_path} does not record its algorithm/scenario (not a zoo model)")
    cls = check_algo(algo)
    check_env(str(env_id))
    kwargs = merge_env_kwargs(training_env_kwargs(model_path), dict(env_kwargs or {}))
    if algo in ZOO_ALGOS and env_id in SCENARIOS:
        kwargs = apply_fixed_env_config(cls, algo, kwargs, "--env-kwargs")
    kwargs.pop("render_mode", None)
    try:
        env = gym.make(str(env_id), **kwargs)
    except (TypeError, ValueError) as exc:
        raise ZooError(f"--env {env_id}: {exc}") from exc
    model = load_model(cls, model_path, DummyVecEnv([lambda: env]), "cpu")
    if not hasattr(model, "critic") or not hasattr(model.policy, "scale_action"):
        raise ZooError(f"{model_path} ({algo}) has no TD3-style critic Q(s, a) to measure")
    return model, env, algo, str(env_id), kwargs


def plot_critic_error(results: list[dict[str, Any]], path: str) -> None:
    """One panel per model: ``Q_min`` against ``G`` of the counted steps, coloured by the step's time in the
    episode (s), with the line ``Q = G``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from sb3_irp.common.io import save_figure

    fig, axes = plt.subplots(1, len(results), figsize=(4.2 * len(results), 4), squeeze=False)
    for ax, res in zip(axes[0], results, strict=True):
        q, g, t = [], [], []
        for e in res["per_episode"]:
            keep = np.asarray(e["counted"], dtype=bool)
            q.append(np.asarray(e["q_min"])[keep])
            g.append(np.asarray(e["g"])[keep])
            t.append(np.arange(keep.size)[keep] * res["dt"])
        q_all, g_all = np.concatenate(q), np.concatenate(g)
        sc = ax.scatter(g_all, q_all, c=np.concatenate(t), s=4, cmap="viridis")
        if q_all.size:
            lo, hi = min(q_all.min(), g_all.min()), max(q_all.max(), g_all.max())
            ax.plot([lo, hi], [lo, hi], "k--", lw=0.8)
        s = res["summary"]
        ax.set_title(f"{res['label']}: Q-G {s['mean_error']:+.2f}, |Q-G| {s['mean_abs_error']:.2f} (n={s['n']})", fontsize=9)
        ax.set_xlabel("realized return G_t")
        ax.set_ylabel("critic min_i Q_i(o_t, a_t)")
        fig.colorbar(sc, ax=ax, label="time in episode (s)")
    fig.tight_layout()
    save_figure(fig, path)
