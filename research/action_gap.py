"""How much does a trained critic's ``Q(s, a)`` depend on the action? (the action gap)

    python research/action_gap.py MODEL.zip --config '{"policy_frequency": 5}'
    python research/action_gap.py runs/s1e/ddpg/irp-obstacles-v0_1/irp-obstacles-v0.zip --algo ddpg

``--algo`` loads a zoo model (``ddpg``, ``rp``, ``irp``, ``irp_up``; not ``ddpg_control``, whose actions
are no goals) with the env config it was trained with; without it, an ``IRP`` model of
``check_learning.py --save`` and ``--config``. The goal baseline (``ddpg``) bootstraps at the real next
state, so its action also drives the car for one ``dt`` only: its gap is the yardstick for IRP's.

DDPG improves the actor along ``dQ/da`` at ``a = pi(s)``; when ``Q(s, .)`` is flat next to its
state-to-state spread, that gradient is mostly fitting noise. With a goal re-planned every policy
step ``dt``, the stored action of an IRP transition drives the car for one ``dt`` before the target
actor takes over, so the spread of ``Q(s, .)`` over actions shrinks with ``dt`` (in RP the action
fixes the whole 3-s plan of the target).

The script drives the model's deterministic policy plus Gaussian noise (std ``--noise``) in the env
for ``--states`` steps, then for every visited state ``s`` sweeps each action dimension over
``--grid`` values in ``[-1, 1]`` (the other dimensions at ``pi(s)``) and prints, per dimension,
the mean over states of ``max_a Q - min_a Q`` and the fraction of states whose greedy value along
that line is more than 1 above ``Q(s, pi(s))`` (the actor is far from the critic's optimum), next
to the std over states of ``Q(s, pi(s))``. Also the fraction of actor outputs at ``|a| > 0.99``.
"""

from __future__ import annotations

import argparse
import json

import gymnasium as gym
import numpy as np
import torch as th

import envs  # noqa: F401  (registers the gymnasium ids)
from sb3_irp import IRP
from sb3_irp.irp.buffer import WORLD_KEYS

DIMS = ("T", "d", "s", "v")


def visited_worlds(model, env_id: str, config: dict, n: int, noise: float, seed: int) -> tuple[np.ndarray, dict]:
    """``n`` observations ``[n, obs_dim]`` visited by the deterministic policy plus Gaussian noise ``noise``,
    and their worlds (``info["world"]`` stacked: a dict of ``[n, ...]`` arrays, as the replay buffer stores them)."""
    env = gym.make(env_id, config=config)
    rng = np.random.default_rng(seed)
    obs, info = env.reset(seed=seed)
    observations, worlds = [], []
    while len(observations) < n:
        observations.append(obs)
        worlds.append({k: np.asarray(info["world"][k]) for k in WORLD_KEYS})
        action, _ = model.predict(obs, deterministic=True)
        action = np.clip(action + noise * rng.standard_normal(action.shape), -1.0, 1.0)
        obs, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            obs, info = env.reset(seed=int(rng.integers(1 << 30)))
    world = {k: np.stack([w[k] for w in worlds]) for k in WORLD_KEYS}
    return np.asarray(observations, dtype=np.float32), world


def visited_states(model: IRP, env_id: str, config: dict, n: int, noise: float, seed: int) -> np.ndarray:
    """The observations of :func:`visited_worlds`."""
    return visited_worlds(model, env_id, config, n, noise, seed)[0]


@th.no_grad()
def action_gap(model: IRP, obs: np.ndarray, grid: int) -> dict[str, object]:
    policy = model.policy
    o = th.as_tensor(obs, device=model.device)
    a_pi = policy.actor(o)  # [N, 4], normalized actions
    q_pi = policy.critic(o, a_pi)[0].squeeze(-1)
    values = th.linspace(-1.0, 1.0, grid, device=model.device)
    out: dict[str, object] = {
        "states": len(obs),
        "q_pi_mean": float(q_pi.mean()),
        "q_pi_std_over_states": float(q_pi.std()),
        "saturated_frac": {k: float((a_pi[:, j].abs() > 0.99).float().mean()) for j, k in enumerate(DIMS)},
    }
    spread, improvable = {}, {}
    for j, name in enumerate(DIMS):
        a = a_pi.unsqueeze(1).repeat(1, grid, 1)  # [N, G, 4]
        a[:, :, j] = values
        q = policy.critic(o.unsqueeze(1).expand(-1, grid, -1).reshape(-1, o.shape[-1]), a.reshape(-1, 4))[0]
        q = q.reshape(len(obs), grid)
        spread[name] = float((q.max(1).values - q.min(1).values).mean())
        improvable[name] = float((q.max(1).values > q_pi + 1.0).float().mean())
    out["q_range_over_action"] = spread
    out["frac_states_greedy_1_above_pi"] = improvable
    return out


def load(path: str, algo: str | None, env_id: str, config: dict) -> tuple[object, dict]:
    """The model at ``path`` and the env config to visit states with.

    ``algo=None``: an :class:`IRP` of ``check_learning.py --save`` and ``config`` as given. A zoo name: that
    zoo class, with the env config saved at training time updated by ``config``.
    """
    if algo is None:
        return IRP.load(path, device="cpu"), config
    from stable_baselines3.common.vec_env import DummyVecEnv

    from sb3_irp.evaluate import load_model, training_env_kwargs
    from sb3_irp.zoo.algos import register_algorithms
    from sb3_irp.zoo.cli import check_algo

    register_algorithms()
    config = {**training_env_kwargs(path).get("config", {}), **config}
    env = gym.make(env_id, config=config)
    return load_model(check_algo(algo), path, DummyVecEnv([lambda: env]), "cpu"), config


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("model", help="a model saved by IRP.save (e.g. check_learning.py --save)")
    parser.add_argument("--env", default="irp-obstacles-v0")
    parser.add_argument("--config", type=json.loads, default={}, help="env config overrides (JSON), as in training")
    parser.add_argument("--algo", default=None, help="zoo algorithm of MODEL (ddpg, rp, irp, irp_up)")
    parser.add_argument("--states", type=int, default=512)
    parser.add_argument("--grid", type=int, default=21)
    parser.add_argument("--noise", type=float, default=0.3)
    parser.add_argument("--seed", type=int, default=123)
    args = parser.parse_args()
    if args.states < 2 or args.grid < 2:
        parser.error("--states and --grid must be at least 2")
    th.set_num_threads(1)
    if args.algo == "ddpg_control":
        parser.error("ddpg_control outputs control commands, not goals: no action gap along (T, d, s, v)")
    model, config = load(args.model, args.algo, args.env, args.config)
    obs = visited_states(model, args.env, config, args.states, args.noise, args.seed)
    print(json.dumps({"model": args.model, **action_gap(model, obs, args.grid)}, indent=1))


if __name__ == "__main__":
    main()
