#!/usr/bin/env python
"""The paper's Table 1 from TensorBoard logs: best average reward, collision rate, success rate per method/scenario.

"Best" is taken over the training curve of each seed, per metric (max reward per time step, min collision
rate, max success rate), then averaged over seeds (runs of the same seed are one seed: their mean, with a
warning); with two or more seeds the cell also gives a 95% bootstrap
confidence interval of that mean across seeds (rliable's stratified bootstrap, percentile method; a plain
numpy percentile bootstrap, the same computation for one task, when rliable cannot be imported). One seed:
``n=1``, no interval. The paper's Table 1 is printed beside ours.

By default only rollout points whose rolling window is full count (``rollout/metrics_episodes`` >= the
window, 100): the first episodes' means over a handful of episodes are noise (e.g. a 0% collision rate of a
car that has not moved yet). ``--min-episodes 0`` uses every point. A run whose window never filled falls
back to all its points and is marked with ``*``.

    python scripts/best_scores.py logs -o results/best_scores.md --json results/best_scores.json
"""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from sb3_irp.common.io import write_text
from sb3_irp.common.rng import seeded_global_rng
from sb3_irp.zoo import ALGO_LABELS, SCENARIOS, ZOO_ALGOS
from sb3_irp.zoo.paper import PAPER_TABLE_1
from sb3_irp.zoo.tblogs import BEST, FAMILIES, METRICS, WINDOW_TAG, Run, group, load_runs, ordered, tag


def best_of_run(run: Run, family: str, min_episodes: int | None) -> tuple[dict[str, float | None], bool]:
    """Per-metric best of one run, and whether it fell back to all points (window never full)."""
    counts: dict[int, float] = {}
    if family == "rollout" and min_episodes:
        steps, values = run.series(WINDOW_TAG)
        counts = dict(zip(steps.tolist(), values.tolist()))
    best: dict[str, float | None] = {}
    fell_back = False
    for metric in METRICS:
        steps, values = run.series(tag(family, metric))
        if values.size == 0:
            best[metric] = None
            continue
        if family == "rollout" and min_episodes:
            keep = np.array([counts.get(int(s), 0.0) >= min_episodes for s in steps])
            if keep.any():
                values = values[keep]
            else:
                fell_back = True
        best[metric] = float(values.max() if BEST[metric] == "max" else values.min())
    return best, fell_back


_CI_METHOD: dict[str, str] = {}


def bootstrap_ci(values: list[float], reps: int, size: float, seed: int = 0) -> tuple[float, float] | None:
    """``size`` confidence interval of the mean of ``values`` across seeds (None for fewer than two)."""
    x = np.asarray(values, dtype=np.float64)
    if x.size < 2:
        return None
    try:
        with warnings.catch_warnings(), seeded_global_rng(seed):
            warnings.simplefilter("ignore")
            from rliable import library as rly

            _, interval = rly.get_interval_estimates(
                {"m": x.reshape(-1, 1)},
                lambda scores: np.array([np.mean(scores)]),
                reps=reps,
                confidence_interval_size=size,
                random_state=np.random.RandomState(seed),
            )
        _CI_METHOD.setdefault("method", f"rliable stratified bootstrap, percentile, {reps} reps")
        return float(interval["m"][0, 0]), float(interval["m"][1, 0])
    except Exception as exc:  # rliable 1.2 + arch 7 fail to import under pandas 3
        _CI_METHOD.setdefault(
            "method", f"numpy percentile bootstrap, {reps} reps (rliable unavailable: {type(exc).__name__}: {exc})"
        )
        rng = np.random.default_rng(seed)
        means = x[rng.integers(0, x.size, size=(reps, x.size))].mean(axis=1)
        alpha = (1.0 - size) / 2.0
        return float(np.quantile(means, alpha)), float(np.quantile(means, 1.0 - alpha))


def runs_by_seed(members: list[Run], what: str) -> dict[Any, list[Run]]:
    """The runs of one cell grouped by seed (one seed is one sample of the interval, however many runs it has).

    Two runs of the same seed (e.g. a run and its resume, or a repeated command) are averaged into one value
    for that seed, with a warning naming them; a run of unknown seed counts as its own seed.
    """
    groups: dict[Any, list[Run]] = {}
    for i, run in enumerate(members):
        key = run.seed if run.seed is not None else ("unknown", i)
        groups.setdefault(key, []).append(run)
    for key, seed_runs in groups.items():
        if len(seed_runs) > 1:
            warnings.warn(
                f"{what}: {len(seed_runs)} runs of seed {key} ({', '.join(str(r.path) for r in seed_runs)}) count as "
                "one seed (their mean); keep resumed or repeated runs in another log folder",
                stacklevel=2,
            )
    return groups


def compute(runs: list[Run], family: str, min_episodes: int | None, reps: int, size: float) -> list[dict[str, Any]]:
    groups = group(runs)
    rows = []
    envs = ordered({env for env, _ in groups}, SCENARIOS)
    for env in envs:
        algos = {a for e, a in groups if e == env} | (set(ZOO_ALGOS) if env in PAPER_TABLE_1 else set())
        for algo in ordered(algos, ZOO_ALGOS):
            # a run that never logged a metric (e.g. stopped before its first episode ended) is not a seed
            members = [r for r in groups.get((env, algo), []) if any(r.series(tag(family, m))[1].size for m in METRICS)]
            by_seed = runs_by_seed(members, f"{algo} on {env}")
            per_seed: dict[str, list[float]] = {m: [] for m in METRICS}
            fallback = []
            for seed_runs in by_seed.values():
                bests = []
                for run in seed_runs:
                    threshold = min_episodes if min_episodes is not None else (run.window or 100)
                    best, fell_back = best_of_run(run, family, threshold)
                    fallback.append(fell_back)
                    bests.append(best)
                for metric in METRICS:
                    values = [b[metric] for b in bests if b[metric] is not None]
                    if values:  # duplicate runs of one seed: their mean is that seed's value
                        per_seed[metric].append(float(np.mean(values)))
            paper = PAPER_TABLE_1.get(env, {}).get(algo)
            rows.append(
                {
                    "env": env,
                    "algo": algo,
                    "n": len(by_seed),
                    "seeds": [seed_runs[0].seed for seed_runs in by_seed.values()],
                    "duplicate_seeds": sorted(str(seed_runs[0].seed) for seed_runs in by_seed.values() if len(seed_runs) > 1),
                    "runs": [str(r.path) for r in members],
                    "per_seed": per_seed,
                    "mean": {m: (float(np.mean(v)) if v else None) for m, v in per_seed.items()},
                    "ci": {m: bootstrap_ci(v, reps, size) for m, v in per_seed.items()},
                    "window_never_full": any(fallback),
                    "paper": dict(zip(METRICS, paper)) if paper else None,
                }
            )
    return rows


def fmt(metric: str, value: float | None) -> str:
    if value is None:
        return "–"
    return f"{value:.4f}" if metric == "avg_reward_per_step" else f"{100 * value:.2f}%"


def fmt_cell(row: dict[str, Any], metric: str) -> str:
    mean = row["mean"][metric]
    if mean is None:
        return "–"
    text = fmt(metric, mean)
    ci = row["ci"][metric]
    if ci is not None:
        text += f" [{fmt(metric, ci[0])}, {fmt(metric, ci[1])}]"
    if row["window_never_full"]:
        text += "*"
    return text


def markdown(rows: list[dict[str, Any]], family: str, min_episodes: int | None, roots: list[str], size: float) -> str:
    threshold = "the full window" if min_episodes is None else f">= {min_episodes} episodes in the window"
    if min_episodes == 0:
        threshold = "all points"
    if family != "rollout":
        threshold = "every evaluation"
    lines = [
        "# Best scores during training (the paper's Table 1)",
        "",
        f"Ours: `{family}/*` TensorBoard scalars under {', '.join(f'`{r}`' for r in roots)}. Per seed, best = max "
        f"average reward per time step, min collision rate, max success rate over the curve (points with {threshold}); "
        f"the cell is the mean over the `n` seeds, with its {int(round(100 * size))}% confidence interval across seeds "
        "in brackets when n >= 2 "
        f"({_CI_METHOD.get('method', 'bootstrap')}); n=1: a single seed, no interval.",
        "",
        "Paper: Table 1 of the paper (CARLA), copied as reference data. The paper's reward weights are not published: "
        "compare rankings and rates, not the absolute reward values.",
        "",
        "| Scenario | Method | n | Avg reward (ours) | Avg reward (paper) | Collision rate (ours) | Collision rate (paper) "
        "| Success rate (ours) | Success rate (paper) |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for row in rows:
        env = row["env"]
        scenario = f"{SCENARIOS.index(env) + 1} (`{env}`)" if env in SCENARIOS else f"`{env}`"
        method = f"{ALGO_LABELS.get(row['algo'], row['algo'])} (`{row['algo']}`)"
        cells = [scenario, method, str(row["n"])]
        for metric in METRICS:
            cells.append(fmt_cell(row, metric))
            cells.append(fmt(metric, row["paper"][metric]) if row["paper"] else "–")
        lines.append("| " + " | ".join(cells) + " |")
    if any(r["window_never_full"] for r in rows):
        lines += ["", "\\* the rolling window never filled in at least one seed: best over all its points (noisy)."]
    seeds = [f"{r['algo']} on {r['env']}: seeds {r['seeds']}" for r in rows if r["n"]]
    lines += ["", "Seeds: " + "; ".join(seeds) + "." if seeds else "No runs found."]
    dups = [f"{r['algo']} on {r['env']}: seed(s) {', '.join(r['duplicate_seeds'])}" for r in rows if r.get("duplicate_seeds")]
    if dups:
        lines += ["", "Several runs of one seed, counted as one seed (their mean): " + "; ".join(dups) + "."]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument(
        "logdirs",
        nargs="+",
        help="folders searched recursively for TensorBoard runs (e.g. logs); LABEL=PATH labels its runs",
    )
    p.add_argument("--family", choices=FAMILIES, default="rollout", help="rollout (training episodes) or eval")
    p.add_argument("--min-episodes", type=int, default=None, help="min episodes in the rolling window (default: full)")
    p.add_argument("--algos", nargs="+", default=None, help="only these algorithms")
    p.add_argument("--envs", nargs="+", default=None, help="only these scenarios")
    p.add_argument("--reps", type=int, default=2000, help="bootstrap replications (default: 2000)")
    p.add_argument("--ci", type=float, default=0.95, help="confidence interval size (default: 0.95)")
    p.add_argument("-o", "--output", help="write the Markdown table here (also printed)")
    p.add_argument("--json", help="write the numbers as JSON here")
    args = p.parse_args(argv)

    tags = [tag(args.family, m) for m in METRICS] + [WINDOW_TAG]
    runs = load_runs(args.logdirs, tags=tags, algos=args.algos, envs=args.envs)
    if not runs:
        print(f"best_scores.py: error: no TensorBoard runs under {', '.join(args.logdirs)}", file=sys.stderr)
        return 2
    rows = compute(runs, args.family, args.min_episodes, args.reps, args.ci)
    text = markdown(rows, args.family, args.min_episodes, args.logdirs, args.ci)
    print(text, end="")
    if args.output:
        Path(args.output).parent.mkdir(parents=True, exist_ok=True)
        write_text(args.output, text)
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        payload = {
            "family": args.family,
            "min_episodes": args.min_episodes,
            "ci_method": _CI_METHOD.get("method"),
            "rows": rows,
        }
        write_text(args.json, json.dumps(payload, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
