"""Would another action-time safety filter stop the crashes the env's filter lets through?

    python research/filter_hold.py MODEL.zip --episodes 30 --json hold.json
    python research/filter_hold.py MODEL.zip --episodes 30 --filters env,lookahead,margins --json look.json

The env's filter (``envs/safety.py``) replaces an unsafe goal by a fresh lattice decision at every step: it
keeps no plan. On lane change, IRP's crashes with lane-centre candidates are merges behind a slower car that
the filter rejected at each of the last five decisions while a free goal existed, until none was left
(``research/collisions.py``; ``results/validation/period/README.md``, seventeenth slice). The policy proposes
the merge again 0.2 s after each replacement, and each replacement is chosen afresh from the new state.

The holding filter differs in one way. When the proposal is unsafe, the candidates also hold the continuation
of the filter's own last replacement (:meth:`sb3_irp.policies.LatticePolicy.continuation`, the reference
lattice's ``keep_plan``), so the filter can carry on with a manoeuvre it has started. It forgets that plan when
a proposal is executed unchanged, and at every episode start. The check, the grid, the margins and the
selection are the env filter's own.

Two more variants (``--filters``; the default ``env,hold`` compares the two above):

* ``lookahead``: a proposal also fails when it leads into a dead end: from the state its plan reaches one
  decision later (the ego at step 1 of the plan; the others at their predicted step 1, their predictions
  shifted by one step and extended at constant velocity) no candidate of the lattice's grid passes the check
  over a whole horizon. Its replacement is the lattice's decision among the candidates that lead into no
  dead end (tried in the lattice's order, at most ``LookaheadFilter.tries`` of them), else the env filter's
  decision. Aimed at the crashes where the filter rejected a merge with no free goal left: the proposals
  before them had been executed although they left none.
* ``margins``: a proposal fails when its plan violates the lattice's safety margins (1 m at each end of the
  others' boxes, 0.5 m at each side), not only the boxes themselves; the replacement is the env filter's.
  Aimed at the crashes the check predicted free, at lateral speeds of 3.3-4.0 m/s, where the tracked car
  deviates from its plan.

The script drives the model's deterministic policy through the same ``--episodes`` episodes (seeds from
``--seed``) under each filter, on its training env config (which must have ``safety_filter`` on). It prints
each filter's success, collision, off-road and time-out rates, the share of filtered steps, and the episodes
whose outcome differs. This is action time only: the model was trained with the env's filter.
"""

from __future__ import annotations

import argparse
import json
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

import envs  # noqa: F401  (registers the gymnasium ids)
from envs.safety import SafetyFilter
from sb3_irp.common.io import recorded_path
from sb3_irp.evaluate import add_policy_arguments, policy_and_env, run_episode
from sb3_irp.policies.common import goal_of
from sb3_irp.policies.lattice import LatticePolicy
from sb3_irp.world.layout import WorldSpec
from sb3_irp.world.prediction import constant_velocity


class HoldingFilter(SafetyFilter):
    """The env's filter whose candidates also continue its own last replacement (until a proposal passes)."""

    def __init__(self) -> None:
        super().__init__(LatticePolicy(keep_plan=True))

    def reset(self) -> None:
        """Forget the held plan (an episode starts)."""
        self.lattice._goal = None

    def __call__(self, world: dict[str, Any], spec: WorldSpec, action: np.ndarray) -> tuple[np.ndarray, bool]:
        a = np.asarray(action, dtype=np.float32).reshape(4)
        if not self.unsafe(world, spec, a[None])[0]:
            self.reset()
            return a, False
        keep = self.lattice.continuation(world, spec)
        parts = [self.lattice.candidates(world, spec)] + ([] if keep is None else [keep[None]]) + [a[None]]
        cands = np.concatenate(parts, axis=0)
        chosen, k = self.lattice.decide(world, spec, cands)
        chosen = chosen.astype(np.float32)
        self.lattice._goal = np.asarray(goal_of(chosen, world, spec), dtype=np.float64)
        return chosen, k != len(cands) - 1


def next_world(world: dict[str, Any], ego_1: np.ndarray, spec: WorldSpec) -> dict[str, Any]:
    """The world one prediction step ahead: the ego at ``ego_1`` and the others' predictions shifted by a step,
    their last step extended at constant velocity, so that the horizon keeps its ``H`` steps."""
    others = np.asarray(world["others"])
    tail = constant_velocity(others[:, -1], 1, spec.dt)[:, 1:]
    return {**world, "ego": np.asarray(ego_1, dtype=np.float32), "others": np.concatenate([others[:, 1:], tail], axis=1)}


class LookaheadFilter(SafetyFilter):
    """The env's filter that also rejects a proposal (and skips a replacement) that leads into a dead end."""

    #: replacements tried in the lattice's order before falling back to the env filter's decision
    tries = 8

    def dead_end(self, world: dict[str, Any], spec: WorldSpec, action: np.ndarray) -> bool:
        """No grid candidate passes the check from where the plan of ``action [4]`` is one decision later."""
        ego_1 = self.lattice.rollout(world, spec, np.asarray(action, dtype=np.float32)[None])[0, 1]
        ahead = next_world(world, ego_1, spec)
        return bool(self.unsafe(ahead, spec, self.lattice.candidates(ahead, spec)).all())

    def __call__(self, world: dict[str, Any], spec: WorldSpec, action: np.ndarray) -> tuple[np.ndarray, bool]:
        a = np.asarray(action, dtype=np.float32).reshape(4)
        if not self.unsafe(world, spec, a[None])[0] and not self.dead_end(world, spec, a):
            return a, False
        cands = np.concatenate([self.lattice.candidates(world, spec), a[None]], axis=0)
        left = np.arange(len(cands))
        first = None
        for _ in range(self.tries):
            chosen, k = self.lattice.decide(world, spec, cands[left])
            first = (chosen, left[k]) if first is None else first
            if not self.dead_end(world, spec, chosen):
                return chosen.astype(np.float32), bool(left[k] != len(cands) - 1)
            left = np.delete(left, k)
            if left.size == 0:
                break
        chosen, k = first
        return chosen.astype(np.float32), bool(k != len(cands) - 1)


class MarginFilter(SafetyFilter):
    """The env's filter whose check of the proposal keeps the lattice's safety margins."""

    margins = True


#: the filters ``--filters`` names, by result key
FILTERS: dict[str, tuple[str, type[SafetyFilter]]] = {
    "env": ("env_filter", SafetyFilter),
    "hold": ("holding_filter", HoldingFilter),
    "lookahead": ("lookahead_filter", LookaheadFilter),
    "margins": ("margin_filter", MarginFilter),
}


def run(model: Any, env: Any, seeds: list[int], filt: SafetyFilter) -> list[dict]:
    """One row per episode (seed, outcome, filter rate) with ``filt`` as the env's filter."""
    env.unwrapped._safety = filt
    rows = []
    for seed in seeds:
        if isinstance(filt, HoldingFilter):
            filt.reset()
        out = run_episode(model, env, seed)
        rows.append({"seed": seed, "outcome": out["outcome"], "filter_rate": out.get("filter_rate", 0.0)})
    return rows


def summary(rows: list[dict]) -> dict[str, float]:
    """Outcome rates (``success``, ``collision``, ``offroad``, ``timeout``, ...) and the mean filter rate."""
    counts = Counter(r["outcome"] for r in rows)
    out = {f"{str(k).removeprefix('is_')}_rate": v / len(rows) for k, v in sorted(counts.items())}
    out["filter_rate"] = float(np.mean([r["filter_rate"] for r in rows]))
    return out


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_policy_arguments(parser, "a saved goal-action model (.zip) trained with the safety filter")
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument(
        "--filters", default="env,hold", help=f"comma-separated, the first is the reference: {', '.join(FILTERS)}"
    )
    args = parser.parse_args(argv)
    if args.episodes < 1:
        parser.error("--episodes must be at least 1")
    names = [n.strip() for n in args.filters.split(",") if n.strip()]
    if len(names) < 2 or len(set(names)) < len(names) or any(n not in FILTERS for n in names):
        parser.error(f"--filters: two or more distinct names of {', '.join(FILTERS)}, got {args.filters!r}")
    model, env, env_id, _ = policy_and_env(args.model, args.untrained, args.env, args.config, args.seed, True)
    if not env.unwrapped.config["safety_filter"]:
        raise SystemExit(f"{env_id}: the env config has safety_filter off; this script compares two filters")
    seeds = [args.seed + i for i in range(args.episodes)]
    model_path = None if args.model is None else recorded_path(args.model)
    result: dict[str, Any] = {"model": model_path, "env": env_id, "episodes": args.episodes, "first_seed": args.seed}
    if env.unwrapped.world_spec.dt != 1.0 / env.unwrapped.config["policy_frequency"] and "lookahead" in names:
        raise SystemExit(f"{env_id}: the lookahead filter needs one prediction step per decision")
    for name in names:
        key, cls = FILTERS[name]
        rows = run(model, env, seeds, cls())
        rates = summary(rows)
        result[key] = {**rates, "episodes": rows}
        line = ", ".join(f"{k} {100 * v:.1f} %" for k, v in rates.items())
        print(f"{env_id} {key}: {line}")
    ref = FILTERS[names[0]][0]
    result["changed"] = {}
    for name in names[1:]:
        key = FILTERS[name][0]
        pairs = zip(result[ref]["episodes"], result[key]["episodes"], strict=True)
        changed = [{"seed": a["seed"], ref: a["outcome"], key: b["outcome"]}
                   for a, b in pairs if a["outcome"] != b["outcome"]]  # fmt: skip
        result["changed"][key] = changed
        print(f"episodes whose outcome differs ({ref} -> {key}): {len(changed)}")
        for c in changed:
            print(f"  seed {c['seed']}: {c[ref]} -> {c[key]}")
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=1))
    return result


if __name__ == "__main__":
    main()
