"""Why does a trained goal policy run out of time? What the ego was doing in each time-out's last seconds.

    python research/timeouts.py MODEL.zip --episodes 30 --json timeouts.json

In lane change every learner fails mostly by time-outs (37-52 % of the validation episodes,
``results/validation/period/README.md``, tenth slice) where the lattice succeeds in 93 %. The script
drives the model's deterministic policy (on its training env config; ``--config`` overrides) through
``--episodes`` validation episodes (seeds from ``--seed``) and, for every time-out, looks at the last
``--window`` seconds of decisions (default: the whole episode) in the perceived world the policy acted on (``info["world"]``):

* the ego's lane (the nearest lane centre) and its *leader*: the nearest participant ahead within
  ``--gap`` m whose centre is less than half a lane from that lane's centre;
* ``behind_slow_leader``: the share of those decisions with a leader slower than ``--slow`` times the
  road's desired speed;
* ``in_target_lane``: the share with the ego in the target lane (``d`` within half a lane of 0);
* ``lattice_changes_lane``: the share where the lattice planner (``sb3_irp.policies.LatticePolicy``,
  the reference planner on the same world model) would aim at another lane than the ego's; i.e. a
  pass or a lane change that the world model rates above what the ego does.

Each time-out is classified by the majority over the window: ``slow leader`` (behind a slow leader in at
least half of the decisions), else ``off the target lane`` (outside it in at least half), else
``slow on a free lane``. ``--lattice`` also drives the lattice itself through each time-out's episode seed
and records its outcome there. Printed (and written with ``--json``): the counts per class, the mean
shares and each time-out's row.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from pathlib import Path

import numpy as np

import envs  # noqa: F401  (registers the gymnasium ids)
from envs.vehicles import LANE_WIDTH
from sb3_irp.evaluate import add_policy_arguments, policy_and_env, run_episode
from sb3_irp.policies import LatticePolicy, goal_of, lane_centres
from sb3_irp.world.layout import EGO_D, EGO_S, EGO_S_DOT, ROAD_V_DES
from sb3_irp.world.reward import lane_leader


def lane_of(d: float, centres: np.ndarray) -> float:
    """The centre (m) of the lane nearest to the lateral position ``d``."""
    return float(centres[np.argmin(np.abs(centres - d))])


def leader(world: dict, gap: float) -> float | None:
    """The longitudinal speed (m/s, step 0) of the ego's leader: the nearest participant ahead within ``gap`` m
    whose centre is less than half a lane from the centre of the ego's lane (the world model's
    :func:`~sb3_irp.world.reward.lane_leader` at that centre); ``None`` if there is none."""
    ego = world["ego"]
    lane = np.float32(lane_of(float(ego[EGO_D]), lane_centres(world["road"])))
    ahead, speed, _ = lane_leader(ego, lane, world["others"][:, 0], world["mask"], world["road"])
    return float(speed) if float(ahead) <= gap else None


def decision_facts(world: dict, gap: float, slow: float) -> dict[str, bool]:
    """At one decision: is the ego behind a leader slower than ``slow`` times the desired speed, and in the
    target lane (``|d| < LANE_WIDTH / 2``)."""
    speed = leader(world, gap)
    v_des = float(world["road"][ROAD_V_DES])
    return {
        "behind_slow_leader": bool(speed is not None and abs(speed) < slow * v_des),
        "in_target_lane": bool(abs(float(world["ego"][EGO_D])) < 0.5 * LANE_WIDTH),
    }


def classify(facts: list[dict[str, bool]]) -> str:
    """The time-out's class from the decisions of its last window (see the module docstring)."""
    if np.mean([f["behind_slow_leader"] for f in facts]) >= 0.5:
        return "slow leader"
    if np.mean([f["in_target_lane"] for f in facts]) < 0.5:
        return "off the target lane"
    return "slow on a free lane"


def lattice_changes_lane(world: dict, spec, lattice: LatticePolicy) -> bool:
    """Whether the lattice's decision at ``world`` aims at another lane than the ego's."""
    lattice.reset(None)
    goal = goal_of(lattice.act(world, spec)[None], world, spec)[0]
    centres = lane_centres(world["road"])
    return lane_of(float(goal[1]), centres) != lane_of(float(world["ego"][EGO_D]), centres)


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_policy_arguments(parser, "a saved goal-action model (.zip)")
    parser.add_argument(
        "--window", type=float, default=None, help="s: the last seconds of each time-out to look at (default: all)"
    )
    parser.add_argument("--gap", type=float, default=30.0, help="m: a participant ahead within this is a leader")
    parser.add_argument("--slow", type=float, default=0.8, help="a leader below this share of v_des is slow")
    parser.add_argument("--lattice", action="store_true", help="also drive the lattice on each time-out's seed")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)
    if args.episodes < 1 or (args.window is not None and args.window <= 0) or args.gap <= 0 or args.slow <= 0:
        parser.error("--episodes, --window, --gap and --slow must be positive")
    model, env, env_id, _ = policy_and_env(args.model, args.untrained, args.env, args.config, args.seed)
    spec, lattice = env.unwrapped.world_spec, LatticePolicy()
    n_window = None if args.window is None else max(1, round(args.window / spec.dt))
    rows: list[dict] = []
    outcomes: Counter = Counter()
    for i in range(args.episodes):
        seed = args.seed + i
        out = run_episode(model, env, seed, trace=True)
        outcomes[out["outcome"]] += 1
        if out["is_timeout"]:
            worlds = out["worlds"] if n_window is None else out["worlds"][-n_window:]
            facts = [decision_facts(w, args.gap, args.slow) for w in worlds]
            egos = np.stack([w["ego"] for w in worlds])
            row = {
                "seed": seed,
                "class": classify(facts),
                "s_end": float(out["worlds"][-1]["ego"][EGO_S]),
                "goal_s": float(out["worlds"][-1]["road"][4]),
                "ego_speed": float(np.mean(egos[:, EGO_S_DOT])),
                **{key: float(np.mean([f[key] for f in facts])) for key in ("behind_slow_leader", "in_target_lane")},
                "lattice_changes_lane": float(np.mean([lattice_changes_lane(w, spec, lattice) for w in worlds])),
            }
            if args.lattice:
                row["lattice_outcome"] = run_episode(LatticePolicy(), env, seed)["outcome"]
            rows.append(row)
        print(f"\repisode {i + 1}/{args.episodes}: {len(rows)} time-outs", end="", file=sys.stderr)
    print(file=sys.stderr)
    classes = Counter(r["class"] for r in rows)
    means = {
        key: float(np.mean([r[key] for r in rows])) if rows else float("nan")
        for key in ("ego_speed", "behind_slow_leader", "in_target_lane", "lattice_changes_lane")
    }
    result = {
        "model": args.model,
        "env": env_id,
        "episodes": args.episodes,
        "seed": args.seed,
        "settings": {"window": args.window, "gap": args.gap, "slow": args.slow},
        "outcomes": dict(outcomes),
        "classes": dict(classes),
        "means": means,
        "timeouts": rows,
    }
    if args.lattice:
        result["lattice_outcomes"] = dict(Counter(r["lattice_outcome"] for r in rows))
    print(f"{env_id}: {len(rows)} time-outs in {args.episodes} episodes; classes {dict(classes)}")
    print("  over their last window: " + ", ".join(f"{k} {v:.2f}" for k, v in means.items()))
    if args.lattice:
        print(f"  the lattice on the same seeds: {result['lattice_outcomes']}")
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=1))
    return result


if __name__ == "__main__":
    main()
