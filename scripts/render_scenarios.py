"""Save one rendered frame of each scenario (after a few goal steps, so the planned path shows).

python scripts/render_scenarios.py -o results/scenario.png
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import envs  # noqa: E402,F401  (registers the scenarios)

SCENARIOS = {
    "irp-obstacles-v0": "1: static obstacles",
    "irp-traffic-v0": "2: traffic",
    "irp-lane-change-v0": "3: lane change",
    "irp-overtake-v0": "4: overtaking parked cars",
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("-o", "--output", default="results/scenario.png")
    parser.add_argument("--seed", type=int, default=3)
    parser.add_argument("--steps", type=int, default=8)
    args = parser.parse_args()
    fig, axes = plt.subplots(len(SCENARIOS), 1, figsize=(10, 2.2 * len(SCENARIOS)))
    for ax, (env_id, title) in zip(axes, SCENARIOS.items()):
        env = gym.make(env_id, render_mode="rgb_array")
        env.reset(seed=args.seed)
        action = np.array([0.0, 0.0, 0.0, 0.6], dtype=np.float32)  # 3 s plan to the lane centre at ~13 m/s
        for _ in range(args.steps):
            env.step(action)
        ax.imshow(env.render())
        ax.set_title(f"scenario {title} ({env_id})", fontsize=9)
        ax.axis("off")
        env.close()
    fig.tight_layout()
    fig.savefig(args.output, dpi=110)
    print(f"wrote {args.output}")


if __name__ == "__main__":
    main()
