"""Learning check: IRP on scenario 1 (static obstacles) beats the untrained policy's success rate.

    python scripts/check_learning.py                       # IRP, 40k steps (~10 min on 1 busy CPU thread)
    python scripts/check_learning.py --prediction rp       # RP, 40k steps (~4 min)

Measured on this project's CPU (20 evaluation episodes, defaults; the untrained policy drives into
the first obstacle on every seed: success 0, collision 1), at 30k steps over seeds 0-3: RP success
0.25 / 0 / 0 / 0, IRP 0 (40k) / 0.05 / 0.10 / 0. Neither passes reliably at this budget; single-seed
outcomes are chaotic. Details and diagnostics: ``docs/algorithm.md`` ("Learning check"), logs in
``results/scenario1/learning_check/``.

Prints the success/collision/off-road rates of the deterministic policy over ``--episodes`` evaluation
episodes before and after training (same seeds) and exits 1 if training did not improve the success
rate by at least ``--margin``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np
import torch as th
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.noise import NormalActionNoise

import envs  # noqa: F401  (registers the gymnasium ids)
from sb3_irp import IRP


def evaluate(model: IRP, env_id: str, config: dict, episodes: int, seed: int) -> dict[str, float]:
    import gymnasium as gym

    env = gym.make(env_id, config=config)
    stats = {"is_success": 0, "is_collision": 0, "is_offroad": 0}
    returns = []
    for i in range(episodes):
        obs, _ = env.reset(seed=seed + i)
        done, ret = False, 0.0
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, r, terminated, truncated, info = env.step(action)
            ret += r
            done = terminated or truncated
        for key in stats:
            stats[key] += bool(info.get(key, False))
        returns.append(ret)
    out = {k: v / episodes for k, v in stats.items()}
    out["return"] = float(np.mean(returns))
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="irp-obstacles-v0")
    parser.add_argument("--prediction", default="irp", choices=["rp", "irp"])
    parser.add_argument("--uncertainty", action="store_true")
    parser.add_argument("--steps", type=int, default=40_000)
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--margin", type=float, default=0.2, help="required success-rate improvement")
    parser.add_argument("--net-arch", type=int, nargs="+", default=[64, 64])
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--lr", type=float, default=1e-3)
    parser.add_argument("--noise", type=float, default=0.3, help="std of the Gaussian exploration noise")
    parser.add_argument("--horizon", type=float, default=3.0)
    parser.add_argument("--replan-period", type=float, default=None, help="IRP: seconds between re-plans (default dt)")
    parser.add_argument("--config", type=json.loads, default={}, help="env config overrides (JSON)")
    parser.add_argument("--save", default=None, help="save the trained model here")
    parser.add_argument("--eager", action="store_true", help="do not torch.compile the targets")
    parser.add_argument("--verbose", type=int, default=0, help="1: SB3's training logs every 20 episodes")
    args = parser.parse_args()
    th.set_num_threads(1)

    config = {**args.config, "uncertainty": bool(args.uncertainty)}
    env = make_vec_env(args.env, n_envs=1, seed=args.seed, env_kwargs=dict(config=config))
    model = IRP(
        "MlpPolicy",
        env,
        prediction=args.prediction,
        uncertainty=args.uncertainty,
        horizon=args.horizon,
        replan_period=args.replan_period,
        learning_rate=args.lr,
        buffer_size=args.steps,
        learning_starts=1000,
        batch_size=args.batch,
        gamma=0.99,
        action_noise=NormalActionNoise(np.zeros(4), args.noise * np.ones(4)),
        policy_kwargs=dict(net_arch=list(args.net_arch)),
        compile_targets=not args.eager,
        seed=args.seed,
        verbose=args.verbose,
    )
    eval_seed = 10_000 + args.seed
    before = evaluate(model, args.env, config, args.episodes, eval_seed)
    print(f"untrained: {before}", flush=True)
    t0 = time.time()
    model.learn(args.steps, log_interval=20)
    print(f"trained {args.steps} steps in {time.time() - t0:.0f} s", flush=True)
    if args.save:
        model.save(args.save)
    after = evaluate(model, args.env, config, args.episodes, eval_seed)
    print(f"trained:   {after}")
    ok = after["is_success"] >= before["is_success"] + args.margin
    print("OK" if ok else "FAILED: success rate did not improve enough")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
