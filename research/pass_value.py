"""Does the reward pay a pass within the prediction horizon, or only after it?

    python research/pass_value.py --env irp-traffic-v0 --policy-frequency 5 --gamma 0.98

The env's own reward (:func:`sb3_irp.world.reward`, the env's ``world_spec`` and the road vector of its world) is
evaluated on steady states (no acceleration, nobody near): the ego at speed ``v`` with lateral offset
``d`` from its target lane's centre earns the same reward ``r(v, d)`` every policy step. Printed:

* ``r`` following a leader at each ``--leader-speeds`` (``d = 0``), cruising at ``v_des`` in its own
  lane, and cruising at ``v_des`` one lane over (``d = `` lane width) and at a few offsets in between;
* the discounted values ``V = sum_k gamma^k r_k`` of following forever, ``r_follow / (1 - gamma)``, and
  of a pass: ``--pass-seconds`` one lane over at ``v_des``, then its own lane at ``v_des`` forever
  (the lane changes' acceleration and jerk costs left out, which favours the pass);
* the break-even time: how long a pass may keep the ego one lane over before it is worth no more than
  following, and the same comparison restricted to the prediction horizon (``prediction_steps``
  policy steps): the part of the pass's value that rewards predicted along the plan can see, the rest
  must come through the bootstrap ``Q'(o_H)``.

Reaching the goal ends an episode by truncation (bootstrapped like a time-out, ``envs/base.py``), so no
success bonus enters these values.
"""

from __future__ import annotations

import argparse
import math

import gymnasium as gym
import numpy as np

import envs  # noqa: F401  (registers the scenarios)
from sb3_irp.world import reward
from sb3_irp.world.layout import (
    EGO_D,
    EGO_DIM,
    EGO_LENGTH,
    EGO_S_DOT,
    EGO_WIDTH,
    OTHER_DIM,
    ROAD_LANE_WIDTH,
    ROAD_V_DES,
    WorldSpec,
)


def scenario_world(env_id: str, config: dict) -> tuple[WorldSpec, np.ndarray]:
    """The scenario's ``world_spec`` and its road vector (``info["world"]["road"]`` at reset, float64)."""
    env = gym.make(env_id, config=config)
    _, info = env.reset(seed=0)
    spec = env.unwrapped.world_spec
    env.close()
    return spec, np.asarray(info["world"]["road"], dtype=np.float64)


def steady_reward(spec: WorldSpec, road: np.ndarray, v: float, d: float) -> float:
    """The env's reward of one policy step at constant speed ``v`` (m/s) and offset ``d`` (m), nobody near."""
    ego = np.zeros(EGO_DIM)
    ego[EGO_S_DOT], ego[EGO_D], ego[EGO_LENGTH], ego[EGO_WIDTH] = v, d, 5.0, 2.0
    others = np.zeros((1, OTHER_DIM))
    r, collided, offroad = reward(ego, ego, others, np.zeros(1, dtype=bool), road, spec)
    if bool(collided) or bool(offroad):
        raise ValueError(f"the steady state v={v}, d={d} ends the episode")
    return float(r)


def geometric(r: float, gamma: float, steps: float) -> float:
    """``sum_{k < steps} gamma^k r``."""
    return r * (1.0 - gamma**steps) / (1.0 - gamma)


def break_even_seconds(follow: float, over: float, own: float, gamma: float, hz: float) -> float:
    """Seconds one lane over (reward ``over`` per step, then ``own`` forever) at which a pass is worth
    exactly following (``follow`` forever): ``gamma^n = (follow - over) / (own - over)``; ``inf`` when the
    pass always pays more, ``0`` when it never does."""
    ratio = (follow - over) / (own - over)
    if ratio <= 0.0:
        return math.inf
    if ratio >= 1.0:
        return 0.0
    return math.log(ratio) / math.log(gamma) / hz


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="irp-traffic-v0")
    parser.add_argument("--policy-frequency", type=int, default=5, help="decisions per second (the zoo's: 5)")
    parser.add_argument("--prediction-steps", type=int, default=15, help="the horizon in policy steps (the zoo's: 15)")
    parser.add_argument("--gamma", type=float, default=0.98)
    parser.add_argument("--leader-speeds", type=float, nargs="+", default=[4.0, 5.0, 5.5, 6.0, 7.0], metavar="M/S")
    parser.add_argument("--pass-seconds", type=float, nargs="+", default=[4.0, 6.0, 8.0], metavar="S")
    args = parser.parse_args(argv)
    if not 0.0 < args.gamma < 1.0:
        parser.error("--gamma must be in (0, 1)")
    config = {"policy_frequency": args.policy_frequency, "prediction_steps": args.prediction_steps}
    spec, road = scenario_world(args.env, config)
    g, hz, h = args.gamma, args.policy_frequency, args.prediction_steps
    v_des, lane = float(road[ROAD_V_DES]), float(road[ROAD_LANE_WIDTH])
    own = steady_reward(spec, road, v_des, 0.0)
    over = steady_reward(spec, road, v_des, lane)
    print(f"{args.env}: {hz} Hz, gamma {g}, horizon {h} steps ({h / hz:g} s), v_des {v_des:.2f} m/s, lane {lane:g} m")
    print(f"reward per step: own lane at v_des {own:.3f}; one lane over at v_des {over:.3f}", end="")
    for frac in (0.5, 0.875):
        print(f"; d = {frac * lane:g} m at v_des {steady_reward(spec, road, v_des, frac * lane):.3f}", end="")
    print()
    pass_steps = [s * hz for s in args.pass_seconds]
    print(
        "leader m/s | r follow | V follow | "
        + " | ".join(f"V pass {s:g} s" for s in args.pass_seconds)
        + " | break-even s | horizon: follow | horizon: pass"
    )
    for vl in args.leader_speeds:
        follow = steady_reward(spec, road, vl, 0.0)
        v_follow = follow / (1.0 - g)
        v_pass = [geometric(over, g, n) + g**n * own / (1.0 - g) for n in pass_steps]
        even = break_even_seconds(follow, over, own, g, hz)
        print(
            f"{vl:10.2f} | {follow:8.3f} | {v_follow:8.2f} | "
            + " | ".join(f"{v:11.2f}" for v in v_pass)
            + f" | {even:12.1f} | {geometric(follow, g, h):15.2f} | {geometric(over, g, h):13.2f}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
