"""The critic's error against realized returns, per saved model, on its own deterministic episodes.

    python scripts/critic_error.py logs/ddpg/irp-obstacles-v0_1/irp-obstacles-v0.zip \\
        "rp=logs/rp/irp-obstacles-v0_1/irp-obstacles-v0.zip" -n 20 --seed 20000 -o critic_error.json --plot critic_error.png

Each positional argument is a saved zoo model (``ddpg``, ``rp``, ``irp``, ``irp_up``, ``ddpg_control``),
optionally as ``LABEL=PATH``. Episode ``i`` is reset with seed ``--seed + i`` (default 20000: the validation
episodes), the env built with the model's training kwargs (``--env-kwargs`` override them, for every model).
At every step ``t`` the critic's ``Q(o_t, a_t)`` (minimum over the critics, the bootstrap value; critic 0
too) is compared with the realized ``G_t = sum_k gamma^k r_{t+k}`` (``gamma`` from the model); a truncated
episode (goal, time limit) is driven on past its end until the missing tail weighs less than
``--tail-weight`` (``--extend`` steps at most; steps whose missing weight stays above it are excluded and
counted). The rule, and why there is no table of all critics on one policy's states:
``sb3_irp/critic_error.py``.

Prints per model ``n`` (counted steps), mean ``Q - G`` and mean ``|Q - G|`` (reward units; positive error:
overestimation), the same for critic 0, and the mean error per episode outcome; writes everything (every
step of every episode too) atomically to ``--output`` and, with ``--plot``, ``Q`` against ``G`` per model.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from sb3_irp.critic_error import (
    TAIL_WEIGHT,
    default_extend,
    episode_critic_error,
    load_model_and_env,
    plot_critic_error,
    summarize_critic_error,
)
from sb3_irp.evaluate import summarize, write_json_atomic
from sb3_irp.zoo import ZooError
from sb3_irp.zoo.cli import one_line_errors, set_torch_threads, store_dict


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("models", nargs="+", help="saved zoo models (.zip), or LABEL=PATH")
    p.add_argument("-n", "--episodes", type=int, default=20, help="episodes per model (default: 20)")
    p.add_argument("--seed", type=int, default=20_000, help="episode i is reset with seed+i (default: 20000, validation)")
    p.add_argument("--env-kwargs", nargs="+", default=None, help="override env kwargs of every model, key:value")
    p.add_argument(
        "--tail-weight",
        type=float,
        default=TAIL_WEIGHT,
        help=f"a step counts when the missing return weighs gamma^(steps to the end) < this (default: {TAIL_WEIGHT})",
    )
    p.add_argument(
        "--extend",
        type=int,
        default=None,
        help="steps to drive on after a truncation (default: the fewest with gamma^E < --tail-weight; 0: none)",
    )
    p.add_argument("-o", "--output", default="critic_error.json", help="JSON output (default: critic_error.json)")
    p.add_argument("--plot", help="PNG of Q against G per model")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def split_label(arg: str) -> tuple[str | None, str]:
    label, sep, path = arg.partition("=")
    return (label, path) if sep and not Path(arg).exists() else (None, arg)


def measure(path: str, label: str | None, args: argparse.Namespace, env_kwargs: dict[str, Any]) -> dict[str, Any]:
    from tqdm.auto import tqdm

    model, env, algo, env_id, kwargs = load_model_and_env(path, env_kwargs)
    label = label or algo
    gamma = float(model.gamma)
    extend = default_extend(gamma, args.tail_weight) if args.extend is None else args.extend
    episodes = []
    for i in tqdm(range(args.episodes), desc=f"{label} on {env_id}", unit="ep", disable=args.no_progress):
        episodes.append(episode_critic_error(model, env, args.seed + i, args.tail_weight, extend))
    config = getattr(env.unwrapped, "config", None) or {}
    env.close()
    outcomes = summarize(episodes)
    return {
        "label": label,
        "model": path,
        "algo": algo,
        "env": env_id,
        "env_kwargs": kwargs,
        "gamma": gamma,
        "n_critics": len(model.critic.q_networks),
        "dt": 1.0 / float(config.get("policy_frequency", 10)),
        "tail_weight": args.tail_weight,
        "extend": extend,
        "success_rate": outcomes["success_rate"],
        "summary": summarize_critic_error(episodes),
        "per_episode": episodes,
    }


def print_table(results: list[dict[str, Any]]) -> None:
    cols = ("n", "excl", "Q-G", "|Q-G|", "Q0-G", "|Q0-G|", "mean G")
    print(f"{'model':<16} {'env':<20} " + " ".join(f"{c:>8}" for c in cols) + f" {'succ':>5}")
    for r in results:
        s = r["summary"]
        print(
            f"{r['label']:<16} {r['env']:<20} {s['n']:>8} {s['excluded']:>8} {s['mean_error']:>8.3f} "
            f"{s['mean_abs_error']:>8.3f} {s['q0_mean_error']:>8.3f} {s['q0_mean_abs_error']:>8.3f} "
            f"{s['mean_g']:>8.3f} {r['success_rate']:>5.2f}"
        )
        for outcome, o in s["by_outcome"].items():
            row = f"  {outcome:<35} {o['n']:>8} {'':>8} {o['mean_error']:>8.3f} {o['mean_abs_error']:>8.3f}"
            print(f"{row}   ({o['episodes']} episodes)")


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    with one_line_errors("critic_error.py"):
        if args.episodes <= 0:
            raise ZooError(f"-n/--episodes must be a positive number of episodes, got {args.episodes}")
        if not 0.0 < args.tail_weight < 1.0:
            raise ZooError(f"--tail-weight must be in (0, 1), got {args.tail_weight}")
        if args.extend is not None and args.extend < 0:
            raise ZooError(f"--extend must be >= 0 steps, got {args.extend}")
        env_kwargs = store_dict(args.env_kwargs or [], "--env-kwargs")
        set_torch_threads([])
        runs = [split_label(m) for m in args.models]
        for _, path in runs:
            if not Path(path).is_file():
                raise ZooError(f"no model file {path}")
        results = [measure(path, label, args, env_kwargs) for label, path in runs]
        print_table(results)
        write_json_atomic(args.output, {"seed": args.seed, "episodes": args.episodes, "models": results})
        print(f"results: {args.output}")
        if args.plot:
            plot_critic_error(results, args.plot)
            print(f"plot: {args.plot}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
