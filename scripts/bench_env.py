"""Benchmark the IRP scenarios against stock highway-v0, and measure the traffic's lane-change rate.

    python scripts/bench_env.py [--seconds 5] [--lane-change-episodes 20]

Steps/s: random actions, one env, episodes reset when they end (reset time included), policy step
0.1 s unless stated. Rows:

* ``irp-*`` with the goal action in the default (tracked) mode, with ``perfect_tracking`` (no tracker),
  and with the control action;
* stock ``highway-v0`` with ``ContinuousAction`` (``import highway_env`` before ``gym.make``): its
  default config (policy step 1 s, 15 Hz simulation, 50 vehicles), the same at a 0.1 s policy step,
  and a 0.1 s policy step with 5 vehicles at 20 Hz (the scene size of ``irp-traffic-v0``).

Lane changes per vehicle-minute: completed lane changes (lane index changes) of the traffic in
``irp-traffic-v0`` while the ego keeps its lane at ~10 m/s under perfect tracking.
"""

from __future__ import annotations

import argparse
import time
import warnings

import gymnasium as gym
import highway_env  # noqa: F401  (registers highway-v0)
import numpy as np

import envs
from envs.vehicles import lane_changes_per_minute

KEEP_LANE = np.array([0.0, 0.0, 0.0, 0.2])  # T = 3 s, d = 0, s_dot = 10 m/s


def steps_per_second(env: gym.Env, seconds: float, seed: int = 0, warmup: float = 1.0) -> tuple[float, int]:
    """Random-action steps/s over ``seconds`` after ``warmup`` seconds (lazy imports, the tracker's caches)."""
    env.reset(seed=seed)
    env.action_space.seed(seed)
    start = time.perf_counter()
    while time.perf_counter() - start < warmup:
        _, _, term, trunc, _ = env.step(env.action_space.sample())
        if term or trunc:
            env.reset()
    n, episodes, start = 0, 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        _, _, term, trunc, _ = env.step(env.action_space.sample())
        n += 1
        if term or trunc:
            env.reset()
            episodes += 1
    return n / (time.perf_counter() - start), episodes


def lane_change_rate(p: float, episodes: int) -> float:
    env = gym.make("irp-traffic-v0", config={"perfect_tracking": True, "lane_change_probability": p}).unwrapped
    return lane_changes_per_minute(env, range(episodes), KEEP_LANE)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=5.0, help="measuring time per row (s)")
    parser.add_argument("--lane-change-episodes", type=int, default=20)
    args = parser.parse_args()
    warnings.filterwarnings("ignore")

    rows: list[tuple[str, str, float, int]] = []
    stock = {
        "highway-v0 default (1 s step, 15 Hz, 50 cars)": {},
        "highway-v0 0.1 s step (20 Hz, 50 cars)": {"policy_frequency": 10, "simulation_frequency": 20},
        "highway-v0 0.1 s step (20 Hz, 5 cars)": {"policy_frequency": 10, "simulation_frequency": 20, "vehicles_count": 5},
    }
    for name, cfg in stock.items():
        env = gym.make("highway-v0", config={"action": {"type": "ContinuousAction"}, **cfg})
        rate, eps = steps_per_second(env, args.seconds)
        rows.append((name, "ContinuousAction", rate, eps))
    reference = rows[1][2]
    small_reference = rows[2][2]
    for env_id in envs.ENV_IDS:
        for mode, cfg in (
            ("goal, tracked (default)", {}),
            ("goal, perfect_tracking", {"perfect_tracking": True}),
            ("control", {"action": "control"}),
        ):
            env = gym.make(env_id, config=cfg)
            rate, eps = steps_per_second(env, args.seconds)
            rows.append((env_id, mode, rate, eps))

    print(f"{'env':48s} {'action / mode':26s} {'steps/s':>9s} {'x ref':>7s} {'x 5-car':>8s} {'episodes':>9s}")
    for name, mode, rate, eps in rows:
        print(f"{name:48s} {mode:26s} {rate:9.0f} {rate / reference:7.1f} {rate / small_reference:8.1f} {eps:9d}")
    print("x ref: relative to highway-v0 at the same 0.1 s policy step (50 cars); x 5-car: to highway-v0 with 5 cars")

    print("\nlane changes per vehicle-minute (irp-traffic-v0, ego keeping its lane at ~10 m/s):")
    for p in (0.0, 0.1, 0.2, 0.3):
        print(f"  lane_change_probability={p:.1f}: {lane_change_rate(p, args.lane_change_episodes):5.1f}")


if __name__ == "__main__":
    main()
