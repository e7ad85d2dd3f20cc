"""What does a trained goal policy collide with? The partner and the geometry of each crash.

    python research/collisions.py MODEL.zip --episodes 30 --json collisions.json

With the bootstrap floor the learners pass, and collisions rose with the passes (overtaking: 24 % of
the validation episodes for IRP+UP, `results/validation/period/README.md`, ninth and tenth slices).
Wider boxes (``k_sigma``) are the lever only if the crashes are ones that an inflated box would have
seen coming: a participant that drifts into a gap the ego planned through. A rear-end on a parked car
or a crash with a car the ego cuts in front of asks for something else.

The script drives the model's deterministic policy (on its training env config; ``--config`` overrides)
through ``--episodes`` validation episodes (seeds from ``--seed``) and, at every collision, takes the
*true* states the env hides behind its perception noise: the ego and every participant whose box
overlaps it (``sb3_irp.world.collision.boxes_overlap``, the env's own test), one decision earlier too.
Each crash is classified by the partner (``parked``: speed below ``--parked-speed`` m/s; else
``moving``) and by where the partner was at the decision before the crash relative to the ego (Frenet,
m): ``ahead`` (``ds > 0``, less than half a lane to the side), ``behind`` (``ds < 0``, same), or
``side`` (half a lane or more to the side); and whether the ego was changing lanes then (``|d_dot|`` at
least ``--lateral-speed`` m/s). Printed (and written with ``--json``): the counts per class and each
crash's row (seed, step, partner speed, ego speed, ``ds``, ``dd``, ego ``d_dot``).

Each crash also says what the model's own world model knew at that last decision, from the perceived world
the policy acted on (``info["world"]``) and the env's ``world_spec`` (the model's check: its inflation
included), scored by the lattice's scorer without its margins (``LatticePolicy.score(margins=False)``, the
learner's check): ``check_first_end``, the index of the first step of the policy's plan that the check
predicts to collide or leave the road (``H`` if none; ``0``: the step that crashed); and
``escape_feasible``, whether any of the lattice's candidate goals was free of both over the horizon there.
``--look-back N`` gives both as lists over the last ``N`` decisions (the last one first), so that one
sees when the crash became unavoidable and whether the policy's plans predicted it.
A crash the check did not predict in its first step is a mismatch between the world model and the car
(tracking, perception); one it predicted with a free candidate left is the policy's choice.

``--targets`` asks why the policy kept such a plan. At the earliest of those decisions where its own plan
was predicted to collide and a lattice goal was free, it compares the policy's own goal with the best free
one (the highest lattice score) under the model's critic ``Q`` (minimum over critics), its own critic
target ``y`` and, for IRP / IRP+UP models, the target with the goal held over the whole horizon
(``replan_period`` = the horizon: RP's target, as ``research/standing.py --replan-periods``). Written per
crash under ``targets``; printed: the share of those states where each value ranks the crashing goal at
least as high as the free one.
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
from sb3_irp.policies.lattice import LatticePolicy
from sb3_irp.world.collision import boxes_overlap, ego_box, other_boxes
from sb3_irp.world.layout import EGO_D, EGO_D_DOT, EGO_S, EGO_S_DOT, OTH_D, OTH_S, OTH_V_S

sys.path.insert(0, str(Path(__file__).parent))
from calibrate_uncertainty import true_others  # noqa: E402  (the sibling scripts' true states, rows and settings)
from standing import SWEEPS, target_setting  # noqa: E402
from target_sweep import per_state, worlds_at  # noqa: E402


def true_state(env) -> tuple[np.ndarray, np.ndarray]:
    """``(ego [9], others [N, 7])``: the true Frenet states of the env's current world."""
    return np.array(env.unwrapped._true_ego, dtype=np.float64), true_others(env)


def classify(
    before: tuple[np.ndarray, np.ndarray],
    after: tuple[np.ndarray, np.ndarray],
    parked_speed: float,
    lateral_speed: float,
) -> list[dict]:
    """One row per participant that overlaps the ego in ``after``, described by its state in ``before``.

    The participants keep their order between the two decisions (``participant_states`` has a fixed order).
    """
    ego, others = after
    if others.shape[0] == 0:
        return []
    hit = boxes_overlap(ego_box(ego)[None, :], other_boxes(others))
    ego0, others0 = before
    rows = []
    for k in np.flatnonzero(hit):
        ds = float(others0[k, OTH_S] - ego0[EGO_S])
        dd = float(others0[k, OTH_D] - ego0[EGO_D])
        if abs(dd) >= 0.5 * LANE_WIDTH:
            where = "side"
        else:
            where = "ahead" if ds > 0 else "behind"
        speed = float(abs(others0[k, OTH_V_S]))
        rows.append(
            {
                "partner": "parked" if speed < parked_speed else "moving",
                "where": where,
                "ego_changing_lane": bool(abs(ego0[EGO_D_DOT]) >= lateral_speed),
                "partner_speed": speed,
                "ego_speed": float(ego0[EGO_S_DOT]),
                "ds": ds,
                "dd": dd,
                "ego_d_dot": float(ego0[EGO_D_DOT]),
            }
        )
    return rows


def what_the_check_knew(world: dict, action: np.ndarray, spec, scorer: LatticePolicy) -> dict:
    """At one decision: the first predicted collision / off-road step of ``action``'s plan under ``spec``'s
    check (``H`` if none) and whether any lattice candidate is free of both over the horizon."""
    own = scorer.score(world, spec, np.asarray(action, dtype=np.float32)[None], margins=False)
    grid = scorer.score(world, spec, scorer.candidates(world, spec), margins=False)
    return {"check_first_end": int(own.first_end[0]), "escape_feasible": bool(np.any(~grid.collides))}


def compare_at_choice(model, out: dict, back: range, seen: list[dict], spec, scorer: LatticePolicy) -> dict | None:
    """:func:`goal_values` of the own and the best free goal at the earliest decision of ``back`` where the
    own plan was predicted to collide and a lattice goal was free (``None`` if there is none)."""
    horizon = spec.prediction_steps
    for k, s in reversed(list(zip(back, seen, strict=True))):
        if s["check_first_end"] < horizon and s["escape_feasible"]:
            world = out["worlds"][-k]
            grid = scorer.score(world, spec, scorer.candidates(world, spec), margins=False)
            free = np.flatnonzero(~grid.collides)
            best = grid.actions[free[np.argmax(grid.returns[free])]]
            values = goal_values(model, out["observations"][-k], world, np.stack([out["actions"][-k], best]))
            return {"decisions_before": k, **values}
    return None


def goal_values(model, obs: np.ndarray, world: dict, actions: np.ndarray) -> dict[str, list[float]]:
    """``Q`` (minimum over critics), the critic target ``y`` and, for a model with IRP's re-planning
    target, the held-goal target ``y_held`` of ``actions [m, 4]`` at one state."""
    import torch as th

    from sb3_irp.irp.buffer import WORLD_KEYS
    from sb3_irp.irp.targets import min_q

    a = th.as_tensor(np.asarray(actions, dtype=np.float32)[None])
    w = {k: np.asarray(world[k])[None] for k in WORLD_KEYS}
    rows = worlds_at(np.asarray(obs, dtype=np.float32)[None], w, a, model.world_spec)

    def target() -> list[float]:
        with th.no_grad():
            return per_state(model.critic_targets(rows, model.actor_target, model.critic_target).target, 1)[0].tolist()

    with th.no_grad():
        out = {"q": per_state(min_q(model.critic, rows.observations, rows.actions), 1)[0].tolist(), "y": target()}
    if SWEEPS["replan_period"][1](model):
        with target_setting(model, "replan_period", model.horizon):
            out["y_held"] = target()
    return out


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_policy_arguments(parser, "a saved goal-action model (.zip)")
    parser.add_argument("--parked-speed", type=float, default=0.5, help="m/s: a slower partner counts as parked")
    parser.add_argument("--lateral-speed", type=float, default=0.3, help="m/s: the ego changes lanes above this |d_dot|")
    parser.add_argument("--look-back", type=int, default=5, help="decisions before each crash to check")
    parser.add_argument("--targets", action="store_true", help="compare the crashing goal with a free one")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)
    if args.episodes < 1 or args.look_back < 1:
        parser.error("--episodes and --look-back must be at least 1")
    model, env, env_id, _ = policy_and_env(args.model, args.untrained, args.env, args.config, args.seed)
    spec, scorer = env.unwrapped.world_spec, LatticePolicy()
    crashes: list[dict] = []
    for i in range(args.episodes):
        seed = args.seed + i
        out = run_episode(model, env, seed, probe=true_state, trace=True)
        if out["is_collision"]:
            probes = out["probes"]
            rows = classify(probes[-2], probes[-1], args.parked_speed, args.lateral_speed)
            if not rows:  # touching at the substep but apart at the step's end: keep the episode counted
                rows = [{"partner": "unknown", "where": "unknown", "ego_changing_lane": False}]
            back = range(1, min(args.look_back, out["length"]) + 1)
            seen = [what_the_check_knew(out["worlds"][-k], out["actions"][-k], spec, scorer) for k in back]
            knew = {key: [s[key] for s in seen] for key in ("check_first_end", "escape_feasible")}
            if args.targets:
                knew["targets"] = compare_at_choice(model, out, back, seen, spec, scorer)
            for row in rows:
                crashes.append({"seed": seed, "step": out["length"], **row, **knew})
        print(
            f"\repisode {i + 1}/{args.episodes}: {len({c['seed'] for c in crashes})} with a collision", end="", file=sys.stderr
        )
    print(file=sys.stderr)
    horizon = spec.prediction_steps
    compared = [c["targets"] for c in crashes if c.get("targets")]
    prefers_crash = {
        key: float(np.mean([v[key][0] >= v[key][1] for v in compared if key in v]))
        for key in ("q", "y", "y_held")
        if any(key in v for v in compared)
    }
    unforeseen = sum(c["check_first_end"][0] > 0 for c in crashes)
    trapped = sum(not c["escape_feasible"][0] for c in crashes)
    # the earliest decision looked at: did the policy's plan then predict a crash within the horizon?
    early_free = sum(c["check_first_end"][-1] >= horizon for c in crashes)
    counts = Counter(f"{c['partner']} {c['where']}{' (ego changing lane)' if c['ego_changing_lane'] else ''}" for c in crashes)
    summary = {
        "model": args.model,
        "env": env_id,
        "episodes": args.episodes,
        "first_seed": args.seed,
        "episodes_with_collision": len({c["seed"] for c in crashes}),
        "counts": dict(counts.most_common()),
        "unforeseen_by_check": unforeseen,
        "no_free_candidate": trapped,
        "look_back": args.look_back,
        "plan_free_at_earliest": early_free,
        "targets_compared": len(compared),
        "share_ranking_the_crashing_goal_first": prefers_crash,
        "crashes": crashes,
    }
    print(f"{env_id}: {summary['episodes_with_collision']} of {args.episodes} episodes end in a collision")
    for key, n in counts.most_common():
        print(f"  {n:3d}  {key}")
    print(f"  the check did not predict the crashing step in {unforeseen} of {len(crashes)} crashes; "
          f"no lattice goal was free there in {trapped}; {args.look_back} decisions earlier the policy's plan "
          f"was predicted free over the horizon in {early_free}")  # fmt: skip
    if compared:
        ranks = ", ".join(f"{key} {share:.0%}" for key, share in prefers_crash.items())
        print(f"  at {len(compared)} decisions with a free goal, the crashing goal ranked first by: {ranks}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(summary, indent=1))
    return summary


if __name__ == "__main__":
    main()
