"""Learning check: IRP on scenario 1 (static obstacles) beats the untrained policy's success rate.

    python scripts/check_learning.py --prediction rp                  # RP, 30k steps (~4 min on 1 CPU thread)
    python scripts/check_learning.py --config '{"reward": {"d": -0.05}}'   # IRP (~5 min)

Prints the success / collision / off-road / time-out / "reached the goal outside the 1.5 m lateral
tolerance" rates and the mean return of the deterministic policy over ``--episodes`` evaluation
episodes before and after training (same seeds), and exits 1 if training did not improve the success
rate by at least ``--margin``. Two critics with the minimum as bootstrap by default (``--n-critics 1``
is plain DDPG), and the bootstrap clipped to the returns the reward can pay (IRP's default;
``--no-clip-bootstrap`` for the paper's target). Exploration noise is Ornstein-Uhlenbeck, stationary
std ``--noise``, correlated over ``--noise-tau`` seconds (as in the zoo configs); ``--noise-type
normal`` is i.i.d. Gaussian. Why these settings: ``docs/algorithm.md``, "Choices that depart from the
paper"; the runs that decided them: ``results/archive/investigation_log.md``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import gymnasium as gym
import torch as th
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.utils import update_learning_rate

import envs  # noqa: F401  (registers the gymnasium ids)
from sb3_irp import IRP
from sb3_irp.evaluate import RATES, run_episode, summarize
from sb3_irp.noise import exploration_noise


def evaluate(model: IRP, env_id: str, config: dict, episodes: int, seed: int) -> dict[str, float]:
    """Outcome rates and mean return of ``episodes`` deterministic episodes (seeds ``seed, seed + 1, ...``),
    counted by :func:`sb3_irp.evaluate.summarize` (the rates of ``python -m sb3_irp.evaluate``)."""
    env = gym.make(env_id, config=config)
    summary = summarize([run_episode(model, env, seed + i) for i in range(episodes)])
    env.close()
    return {key: summary[key] for key in (*RATES, "mean_return")}


def build_parser() -> argparse.ArgumentParser:
    """The command line of this script."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="irp-obstacles-v0")
    parser.add_argument("--prediction", default="irp", choices=["rp", "irp"])
    parser.add_argument("--uncertainty", action="store_true")
    parser.add_argument("--steps", type=int, default=30_000)
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--seed", type=int, default=100, help="training seed (validation protocol: 100-104)")
    parser.add_argument(
        "--eval-seed",
        type=int,
        default=20_000,
        help="first evaluation episode seed (validation protocol: 20000; the test episodes start at 10000)",
    )
    parser.add_argument("--margin", type=float, default=0.2, help="required success-rate improvement")
    parser.add_argument("--net-arch", type=int, nargs="+", default=[64, 64])
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--n-critics", type=int, default=2, help="2: TD3's clipped double Q in the target (1: plain DDPG)")
    parser.add_argument("--lr", type=float, default=1e-3)
    parser.add_argument(
        "--actor-lr", type=float, default=None, help="the actor's learning rate, if not --lr (the critic keeps --lr)"
    )
    parser.add_argument("--noise", type=float, default=0.3, help="std of the exploration noise (stationary std for ou)")
    parser.add_argument(
        "--noise-type",
        default="ou",
        choices=["normal", "ou"],
        help="ou (default): Ornstein-Uhlenbeck, correlated over --noise-tau; normal: i.i.d. Gaussian per policy step",
    )
    parser.add_argument("--noise-tau", type=float, default=1.0, help="ou: correlation time (s)")
    parser.add_argument("--horizon", type=float, default=3.0)
    parser.add_argument("--replan-period", type=float, default=None, help="IRP: seconds between re-plans (default dt)")
    parser.add_argument(
        "--no-clip-bootstrap",
        dest="clip_bootstrap",
        action="store_false",
        help="do not clip Q'(o_H') to [min_return, r_max / (1 - gamma)] (the paper's target)",
    )
    parser.add_argument("--config", type=json.loads, default={}, help="env config overrides (JSON)")
    parser.add_argument("--save", default=None, help="save the trained model here")
    parser.add_argument("--eager", action="store_true", help="do not torch.compile the targets")
    parser.add_argument("--verbose", type=int, default=0, help="1: SB3's training logs every 20 episodes")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar while training")
    return parser


def env_config(args: argparse.Namespace) -> dict:
    """The env config of a run: ``--config`` plus the uncertainty flag."""
    return {**args.config, "uncertainty": bool(args.uncertainty)}


def make_model(args: argparse.Namespace) -> IRP:
    """The untrained model of a run (its training env inside), from :func:`build_parser`'s arguments."""
    env = make_vec_env(args.env, n_envs=1, seed=args.seed, env_kwargs=dict(config=env_config(args)))
    dt = env.get_attr("world_spec")[0].dt
    return IRP(
        "MlpPolicy",
        env,
        prediction=args.prediction,
        uncertainty=args.uncertainty,
        horizon=args.horizon,
        replan_period=args.replan_period,
        clip_bootstrap=args.clip_bootstrap,
        learning_rate=args.lr,
        buffer_size=args.steps,
        learning_starts=1000,
        batch_size=args.batch,
        gamma=0.99,
        action_noise=exploration_noise(args.noise_type, args.noise, args.noise_tau, dt),
        policy_kwargs=dict(net_arch=list(args.net_arch), n_critics=args.n_critics),
        compile_targets=not args.eager,
        seed=args.seed,
        verbose=args.verbose,
    )


def set_actor_lr(model: IRP, lr: float) -> None:
    """Train the actor with ``lr`` while the critic keeps the model's schedule (Lillicrap et al.'s DDPG
    used 1e-4 for the actor and 1e-3 for the critic; SB3's DDPG uses one rate for both)."""
    update_both = model._update_learning_rate

    def update(optimizers) -> None:
        update_both(optimizers)
        update_learning_rate(model.actor.optimizer, lr)

    model._update_learning_rate = update  # type: ignore[method-assign]


def main() -> int:
    args = build_parser().parse_args()
    th.set_num_threads(1)
    config = env_config(args)
    model = make_model(args)
    if args.actor_lr is not None:
        set_actor_lr(model, args.actor_lr)
    eval_seed = args.eval_seed
    before = evaluate(model, args.env, config, args.episodes, eval_seed)
    print(f"untrained: {before}", flush=True)
    t0 = time.time()
    model.learn(args.steps, log_interval=20, progress_bar=not args.no_progress)
    print(f"trained {args.steps} steps in {time.time() - t0:.0f} s", flush=True)
    if args.save:
        model.save(args.save)
    after = evaluate(model, args.env, config, args.episodes, eval_seed)
    print(f"trained:   {after}")
    ok = after["success_rate"] >= before["success_rate"] + args.margin
    print("OK" if ok else "FAILED: success rate did not improve enough")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
