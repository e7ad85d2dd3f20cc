"""A hand-written goal policy on scenario 1: how much of the success criterion is reachable at all.

    python scripts/scripted_policy.py --episodes 50
    python scripts/scripted_policy.py --lookahead 60 --config '{"obstacle_s_range": [25, 115]}'

The rule (goal actions, the same planner and tracker as the agents): drive at the desired speed
towards the target lane's centre; while a static obstacle's box comes within ``--clearance`` m
laterally of the ego's lane centre and lies between ``--behind`` m behind and ``--lookahead`` m
ahead, aim for the neighbouring lane on the side with more room instead (``d = -+ lane width``).
It sees the true world (``info["world"]``), not the agents' observation. Prints success /
collision / off-road / time-out / "reached the goal outside the 1.5 m tolerance" rates and the
breakdown by the position of the last obstacle, so that a low success rate can be traced to the
scenario (an obstacle too close to the goal to get back into the lane) rather than to a learner.
"""

from __future__ import annotations

import argparse
import json

import gymnasium as gym
import numpy as np

import envs  # registers the gymnasium ids
from sb3_irp.world import action_from_goal
from sb3_irp.world.layout import (
    EGO_S,
    EGO_S_DOT,
    OTH_D,
    OTH_HEADING,
    OTH_LENGTH,
    OTH_S,
    OTH_V_S,
    OTH_WIDTH,
    ROAD_D_MAX,
    ROAD_D_MIN,
    ROAD_LANE_WIDTH,
    ROAD_V_DES,
)


def obstacle_half_width(other: np.ndarray) -> float:
    """Half the lateral extent (m) of a box of length ``l``, width ``w`` at heading ``theta``."""
    h = abs(float(other[OTH_HEADING]))
    return 0.5 * (float(other[OTH_LENGTH]) * np.sin(h) + float(other[OTH_WIDTH]) * np.cos(h))


def scripted_goal(world: dict, args: argparse.Namespace) -> np.ndarray:
    """``(T, d, s, s_dot)`` goal of the rule above for the world of one step."""
    ego, road = world["ego"], world["road"]
    lane = float(road[ROAD_LANE_WIDTH])
    d_target = 0.0
    blocked = []
    for k in np.flatnonzero(world["mask"] > 0):
        o = world["others"][k, 0]
        ds = float(o[OTH_S] - ego[EGO_S])
        static = abs(float(o[OTH_V_S])) < 0.5
        if static and -args.behind <= ds <= args.lookahead and abs(o[OTH_D]) - obstacle_half_width(o) < args.clearance:
            blocked.append(float(o[OTH_D]))
    if blocked:
        side = -np.sign(np.mean(blocked)) or 1.0
        for cand in (side * lane, -side * lane):
            if road[ROAD_D_MIN] + 1.0 <= cand <= road[ROAD_D_MAX] - 1.0:
                d_target = cand
                break
    v = float(road[ROAD_V_DES])
    # s_target: the distance of a constant-acceleration speed change (the middle of the action range)
    return np.array([args.T, d_target, float(ego[EGO_S]) + args.T * 0.5 * (float(ego[EGO_S_DOT]) + v), v])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="irp-obstacles-v0")
    parser.add_argument("--config", type=json.loads, default={}, help="env config overrides (JSON)")
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--seed", type=int, default=10_000)
    parser.add_argument("--T", type=float, default=2.5, help="goal time (s)")
    parser.add_argument("--lookahead", type=float, default=60.0, help="m ahead of the ego")
    parser.add_argument("--behind", type=float, default=6.0, help="m behind the ego (still alongside)")
    parser.add_argument("--clearance", type=float, default=2.5, help="m of lateral room the ego needs")
    args = parser.parse_args(argv)
    if args.episodes < 1:
        parser.error("--episodes must be at least 1")
    env = gym.make(args.env, config=args.config)
    spec = env.unwrapped.world_spec
    outcomes = dict.fromkeys(envs.OUTCOMES, 0)
    by_last = {}
    for i in range(args.episodes):
        _, info = env.reset(seed=args.seed + i)
        world = info["world"]
        s0 = float(world["ego"][EGO_S])
        last = float("nan")  # the farthest obstacle perceived during the episode (m from the start)
        done = False
        while not done:
            seen = info["world"]["mask"] > 0
            if seen.any():
                last = np.nanmax([last, float(np.max(info["world"]["others"][seen, 0, OTH_S])) - s0])
            goal = scripted_goal(info["world"], args)
            a = np.clip(action_from_goal(goal, info["world"]["ego"], info["world"]["road"], spec), -1.0, 1.0)
            _, _, terminated, truncated, info = env.step(a)
            done = terminated or truncated
        result = envs.episode_outcome(info)
        outcomes[result] += 1
        bucket = "none" if np.isnan(last) else f"{int(last // 20) * 20}-{int(last // 20) * 20 + 20} m"
        by_last.setdefault(bucket, {}).setdefault(result, 0)
        by_last[bucket][result] += 1
    print(json.dumps({k: v / args.episodes for k, v in outcomes.items()}))
    print("by the last obstacle's distance from the ego's start:")
    for bucket in sorted(by_last):
        print(f"  {bucket:>10}: {by_last[bucket]}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
