"""Cost of one decision of the lattice planner (``sb3_irp.policies.lattice``) on the worlds of real episodes.

    python scripts/bench_lattice.py --env irp-overtake-v0 --decisions 300

Drives the lattice policy through seeded episodes of ``--env`` (episode ``i`` reset with ``--seed + i``)
until ``--decisions`` decisions are timed, and prints the number of candidates and the wall time of
``act`` (ms per decision: mean, median and p95). Only ``act`` is timed, not the env's step.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="irp-overtake-v0")
    parser.add_argument("--config", type=json.loads, default={}, help="env config overrides (JSON)")
    parser.add_argument("--decisions", type=int, default=300, help="decisions to time (default: 300)")
    parser.add_argument("--seed", type=int, default=20000, help="first episode seed (default: 20000)")
    args = parser.parse_args(argv)
    if args.decisions < 1:
        parser.error("--decisions must be at least 1")

    import gymnasium as gym

    import envs  # noqa: F401  (registers the gymnasium ids)
    from sb3_irp.policies import LatticePolicy

    env = gym.make(args.env, config=args.config)
    spec = env.unwrapped.world_spec
    policy = LatticePolicy()
    times: list[float] = []
    sizes: list[int] = []
    episode = 0
    while len(times) < args.decisions:
        _, info = env.reset(seed=args.seed + episode)
        policy.reset(args.seed + episode)
        done = False
        while not done and len(times) < args.decisions:
            world = info["world"]
            sizes.append(len(policy.candidates(world, spec)) + (policy.continuation(world, spec) is not None))
            t0 = time.perf_counter()
            action = policy.act(world, spec)
            times.append(time.perf_counter() - t0)
            _, _, terminated, truncated, info = env.step(action)
            done = terminated or truncated
        episode += 1
    ms = 1000.0 * np.asarray(times)
    out = {
        "env": args.env,
        "decisions": len(times),
        "episodes": episode,
        "candidates": int(np.median(sizes)),
        "candidates_max": int(max(sizes)),
        "ms_mean": float(ms.mean()),
        "ms_median": float(np.median(ms)),
        "ms_p95": float(np.percentile(ms, 95)),
    }
    print(
        f"lattice on {args.env}: {out['candidates']} candidates (max {out['candidates_max']}), "
        f"{out['ms_mean']:.2f} ms per decision (median {out['ms_median']:.2f}, p95 {out['ms_p95']:.2f}) "
        f"over {out['decisions']} decisions in {episode} episodes"
    )
    return out


if __name__ == "__main__":
    main()
