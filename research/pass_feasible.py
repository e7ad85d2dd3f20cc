"""Can a car pass the parked cars at all under a world model's collision check? A lattice census.

    python research/pass_feasible.py --episodes 30 --json pass_feasible.json

IRP+UP stands behind the parked cars of scenario 1 in every validation run so far, also with the
class-aware covariances (``static_speed``) and ``k_sigma = 1`` (``results/validation/period``). If its
world model (Minkowski-inflated boxes with ``k_sigma`` standard deviations of the propagated
covariances) marks *every* plan that passes a parked car as a collision, no critic target can prefer a
pass, and the failure is the uncertainty model's, not the learner's.

The script drives the lattice planner (``sb3_irp.policies.lattice``, with its default margins and the
env's default world model: no inflation), or with ``--model`` a saved goal-action model's deterministic
policy (on its training env config), through ``--episodes`` validation episodes of ``irp-obstacles-v0``
and keeps the *approach states*: a participant within ``--ahead`` m in front of the ego's centre and
less than half a lane to its side (for a model that stands behind a parked car: the standing states). At
each, the lattice's whole grid of goals is scored with the *learner's* check (``LatticePolicy.score(...,
margins=False)``: the participants' own boxes, no safety margin, as the critic targets check them) under
each world model of ``--variants`` (env config overrides; the default set is the paper's RP check,
IRP+UP at ``k_sigma`` 2 and 1, and both with the participants at rest given no process noise).
Printed (and written with ``--json``) per variant:

* ``pass_feasible``: the share of approach states with at least one feasible *passing* goal
  (``|d_target| >= 2`` m, a neighbouring lane) over the horizon (the env's ``prediction_steps``);
* ``stay_feasible``: the same for goals in the ego lane (``|d_target| < 2`` m);
* ``pass_minus_stay_horizon``: the mean, over states where both exist, of the best feasible passing goal's
  sum over the horizon of world-model rewards discounted with the lattice's ``gamma`` (what a critic
  target predicts before its bootstrap value)
  minus the best staying one's; ``pass_minus_stay_tail`` the same with the lattice's cruise value added
  at the horizon (a free road ahead: it overrates a staying goal that drives on towards the parked car,
  so it is an upper bound for staying);
* ``own_collides``: the share of approach states where the check predicts a collision within the horizon
  for the driver's *own* action there; ``own_collides_in_successes`` the same over the states of the
  driver's successful episodes (manoeuvres that did pass, which a target with this check would end at the
  collision penalty);
* ``speed`` and ``gap``: the mean ego speed (m/s) and distance to the nearest participant ahead (m) at
  those states.

The driver only chooses which states are visited; what is measured is the check, so the states are the
same for every variant.
"""

from __future__ import annotations

import argparse
import json

import gymnasium as gym
import numpy as np
from tqdm import tqdm

import envs  # noqa: F401  (registers the gymnasium ids)
from sb3_irp.policies.common import goal_of
from sb3_irp.policies.lattice import LatticePolicy
from sb3_irp.world.layout import EGO_D, EGO_S, EGO_S_DOT, G_D, OTH_D, OTH_S, ROAD_LANE_WIDTH

#: m: a lateral goal at least half a lane from the target lane's centre aims at a neighbouring lane
PASSING_D = 2.0

DEFAULT_VARIANTS = {
    "no inflation (RP, IRP)": {},
    "IRP+UP k_sigma 2": {"uncertainty": True},
    "IRP+UP k_sigma 1": {"uncertainty": True, "k_sigma": 1.0},
    "IRP+UP k_sigma 2, at rest 0.5": {"uncertainty": True, "static_speed": 0.5},
    "IRP+UP k_sigma 1, at rest 0.5": {"uncertainty": True, "k_sigma": 1.0, "static_speed": 0.5},
}


def approach_states(env, policy, episodes: int, seed: int, ahead: float) -> tuple[list[dict], int]:
    """The worlds of the approach states visited by ``policy`` (a reference policy or a model), and the
    number of its successes (episodes run by :func:`sb3_irp.evaluate.run_episode`). Each world also holds
    the driver's own ``action`` there and whether its episode was a ``success``."""
    from sb3_irp.evaluate import run_episode

    states, successes = [], 0
    for e in tqdm(range(episodes), desc="episodes", leave=False):
        episode = run_episode(policy, env, seed + e, trace=True)
        states += [{**w, "action": a, "success": bool(episode["is_success"])}
                   for w, a in zip(episode["worlds"], episode["actions"]) if np.any(ahead_mask(w, ahead))]  # fmt: skip
        successes += episode["is_success"]
    return states, successes


def ahead_mask(w: dict, ahead: float) -> np.ndarray:
    """``[K]``: the participants less than ``ahead`` m in front of the ego and less than half a lane to its side."""
    ego, now, mask = w["ego"], w["others"][:, 0], w["mask"].astype(bool)
    gap = now[:, OTH_S] - ego[EGO_S]
    side = np.abs(now[:, OTH_D] - ego[EGO_D])
    return mask & (gap > 0) & (gap < ahead) & (side < 0.5 * float(w["road"][ROAD_LANE_WIDTH]))


def state_speed_gap(w: dict) -> tuple[float, float]:
    """The ego's speed (m/s) and the distance (m) to the nearest participant ahead in its lane."""
    near = ahead_mask(w, np.inf)
    gap = w["others"][near, 0, OTH_S] - w["ego"][EGO_S]
    return float(w["ego"][EGO_S_DOT]), float(np.min(gap)) if gap.size else float("nan")


def census(states: list[dict], spec, policy: LatticePolicy, short: LatticePolicy) -> dict[str, float]:
    """Feasible passing / staying goals under ``spec``'s check at each state (see the module docstring);
    ``policy`` scores with the cruise value, ``short`` (the same check) without it."""
    pass_ok, stay_ok, diffs, diffs_3s, own, own_success = [], [], [], [], [], []
    for w in states:
        if "action" in w:  # the driver's own action, under the same check
            hit = bool(policy.score(w, spec, np.asarray(w["action"])[None], margins=False).collides[0])
            own.append(hit)
            if w["success"]:
                own_success.append(hit)
        actions = policy.candidates(w, spec)
        scores = policy.score(w, spec, actions, margins=False)
        returns_3s = short.score(w, spec, actions, margins=False, egos=scores.egos).returns  # the same plans
        d_target = goal_of(actions, w, spec)[:, G_D]
        passing = np.abs(d_target) >= PASSING_D
        feasible = ~scores.collides
        pass_ok.append(bool(np.any(feasible & passing)))
        stay_ok.append(bool(np.any(feasible & ~passing)))
        if pass_ok[-1] and stay_ok[-1]:
            for out, returns in ((diffs, scores.returns), (diffs_3s, returns_3s)):
                out.append(float(np.max(returns[feasible & passing]) - np.max(returns[feasible & ~passing])))
    return {
        "pass_feasible": float(np.mean(pass_ok)) if states else float("nan"),
        "stay_feasible": float(np.mean(stay_ok)) if states else float("nan"),
        "pass_minus_stay_horizon": float(np.mean(diffs_3s)) if diffs else float("nan"),
        "pass_minus_stay_tail": float(np.mean(diffs)) if diffs else float("nan"),
        "states_with_both": len(diffs),
        "own_collides": float(np.mean(own)) if own else float("nan"),
        "own_collides_in_successes": float(np.mean(own_success)) if own_success else float("nan"),
        "states_in_successes": len(own_success),
    }


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", default=None, help="drive this saved model instead of the lattice")
    parser.add_argument("--env", default="irp-obstacles-v0")
    parser.add_argument("--config", type=json.loads, default={"policy_frequency": 5, "prediction_steps": 15},
                        help="env config of every variant (JSON; default: the zoo's 5 Hz, 15 steps)")  # fmt: skip
    parser.add_argument("--variants", type=json.loads, default=DEFAULT_VARIANTS,
                        help="JSON {name: env config overrides} of the world models to census")  # fmt: skip
    parser.add_argument("--episodes", type=int, default=30)
    parser.add_argument("--seed", type=int, default=20_000, help="first episode seed (default: validation)")
    parser.add_argument("--ahead", type=float, default=30.0, help="m: a participant this close ahead")
    parser.add_argument("--json", default=None)
    args = parser.parse_args(argv)
    if args.episodes < 1:
        parser.error(f"--episodes must be >= 1, got {args.episodes}")
    if not isinstance(args.variants, dict) or not args.variants:
        parser.error("--variants must be a non-empty JSON object {name: config}")
    if args.model:
        from sb3_irp.evaluate import policy_and_env

        policy, env, _, _ = policy_and_env(args.model, False, args.env, {}, 0, goal_action=True)
    else:
        policy, env = LatticePolicy(), gym.make(args.env, config=args.config)
    states, successes = approach_states(env, policy, args.episodes, args.seed, args.ahead)
    out: dict = {"env": args.env, "config": args.config, "driver": args.model or "lattice",
                 "episodes": args.episodes, "seed": args.seed,
                 "ahead": args.ahead, "approach_states": len(states), "driver_successes": successes,
                 "variants": {}}  # fmt: skip
    print(f"{len(states)} approach states in {args.episodes} episodes ({out['driver']}: {successes} successes)")
    if states:
        speed, gap = zip(*(state_speed_gap(w) for w in states))
        out.update(speed=float(np.mean(speed)), gap=float(np.mean(gap)))
        print(f"  mean ego speed {out['speed']:.1f} m/s, mean gap to the participant ahead {out['gap']:.1f} m")
    checker = LatticePolicy(margin_s=0.0, margin_d=0.0, headway=0.0)
    short = LatticePolicy(margin_s=0.0, margin_d=0.0, headway=0.0, tail=False)
    for name, overrides in args.variants.items():
        spec = gym.make(args.env, config={**args.config, **overrides}).unwrapped.world_spec
        out["variants"][name] = {"config": overrides, **census(states, spec, checker, short)}
        v = out["variants"][name]
        print(f"{name:32s} pass feasible {v['pass_feasible']:6.1%}  stay feasible {v['stay_feasible']:6.1%}  "
              f"pass - stay: horizon {v['pass_minus_stay_horizon']:+6.2f}, with tail {v['pass_minus_stay_tail']:+6.2f} "
              f"({v['states_with_both']} states); own action collides {v['own_collides']:6.1%}, "
              f"in successful episodes {v['own_collides_in_successes']:6.1%}")  # fmt: skip
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=2)
    return out


if __name__ == "__main__":
    main()
