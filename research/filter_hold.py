"""Would a safety filter that holds its replacement plan stop the crashes the env's filter lets through?

    python research/filter_hold.py MODEL.zip --episodes 30 --json hold.json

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

The script drives the model's deterministic policy through the same ``--episodes`` episodes (seeds from
``--seed``) under both filters, on its training env config (which must have ``safety_filter`` on). It prints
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
from sb3_irp.evaluate import add_policy_arguments, policy_and_env, run_episode
from sb3_irp.policies.common import goal_of
from sb3_irp.policies.lattice import LatticePolicy
from sb3_irp.world.layout import WorldSpec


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
    args = parser.parse_args(argv)
    if args.episodes < 1:
        parser.error("--episodes must be at least 1")
    model, env, env_id, _ = policy_and_env(args.model, args.untrained, args.env, args.config, args.seed, True)
    if not env.unwrapped.config["safety_filter"]:
        raise SystemExit(f"{env_id}: the env config has safety_filter off; this script compares two filters")
    seeds = [args.seed + i for i in range(args.episodes)]
    result: dict[str, Any] = {"model": args.model, "env": env_id, "episodes": args.episodes, "first_seed": args.seed}
    for name, filt in (("env_filter", SafetyFilter()), ("holding_filter", HoldingFilter())):
        rows = run(model, env, seeds, filt)
        rates = summary(rows)
        result[name] = {**rates, "episodes": rows}
        line = ", ".join(f"{k} {100 * v:.1f} %" for k, v in rates.items())
        print(f"{env_id} {name}: {line}")
    pairs = zip(result["env_filter"]["episodes"], result["holding_filter"]["episodes"], strict=True)
    changed = [{"seed": a["seed"], "env_filter": a["outcome"], "holding_filter": b["outcome"]}
               for a, b in pairs if a["outcome"] != b["outcome"]]  # fmt: skip
    result["changed"] = changed
    print(f"episodes whose outcome differs: {len(changed)}")
    for c in changed:
        print(f"  seed {c['seed']}: {c['env_filter']} -> {c['holding_filter']}")
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=1))
    return result


if __name__ == "__main__":
    main()
