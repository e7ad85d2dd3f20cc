#!/usr/bin/env python
"""Table 1 and Figure 5 of a campaign from its cell files alone: ``OUT/table1.md``, ``OUT/fig5.png``, ``OUT/profile.png``.

Reads ``OUT/cells/<method>/<env>/seed<k>.json`` (written by ``python -m sb3_irp.campaign run``) and, for the grid
of a partial campaign, ``OUT/grids/*.json`` (one per campaign file run into ``OUT``; the expected cells are their
union). Per scenario and method, over the training seeds of the final
models' evaluations (success rate, collision rate, average reward per time step on the campaign's episodes):

* the mean and the IQM (interquartile mean: the mean of the middle 50 % of the seeds, rliable's
  ``aggregate_iqm``), each with a 95 % stratified bootstrap interval over seeds (rliable, percentile method;
  one scenario is one stratum, so it is the percentile bootstrap of the seeds);
* the paper's Table 1 beside them. The paper's numbers are the best scores *during training*; ours are the
  final models on held-out episodes: the same metrics, not the same estimator;
* missing cells marked (``n=done/expected``).

Above those tables: the seed means at a glance (success and collision per scenario and averaged over the scenarios)
and how the other episodes end (time-out, off-road, off its lane at the goal).

For each neighbouring pair of the paper's order (Baseline 1 < Baseline 2 < RP < IRP < IRP+UP), the probability of
improvement P(X > Y) (rliable: the Mann-Whitney statistic per scenario, averaged over the scenarios; ties count
1/2; collision rate: lower is better) with its 95 % stratified bootstrap interval, on the seeds each method has
in every scenario. ``fig5.png``: the three metrics (columns) of the training curves against env steps for each
scenario (rows), mean over seeds with a 95 % bootstrap band of the mean (reference policies: their evaluation,
dotted). ``profile.png``: rliable's performance profile of the success rate (fraction of runs, seeds x
scenarios, above each threshold) with 95 % intervals.

    python scripts/campaign_table.py results/campaign [--reps 2000] [--readme README.md]

``--readme`` writes the at-a-glance table into the README between ``<!-- table1:start -->`` and
``<!-- table1:end -->``. rliable draws its resamples from NumPy's global RNG; the script seeds it (and restores
it), so the same cells give the same file on every run.
"""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from sb3_irp.campaign.cells import curve_of, read_curve_csv
from sb3_irp.common.io import save_figure, write_text
from sb3_irp.common.rng import seeded_global_rng
from sb3_irp.zoo import ALGO_LABELS, SCENARIOS, ZOO_ALGOS
from sb3_irp.zoo.paper import PAPER_ORDER, PAPER_TABLE_1
from sb3_irp.zoo.tblogs import METRIC_LABELS, METRICS, ordered, scenario_label

#: the table's metrics (evaluation keys), their column labels and whether higher is better
TABLE_METRICS = (("success_rate", "success", True), ("collision_rate", "collision", False),
                 ("avg_reward_per_step", "reward/step", True))  # fmt: skip
#: index of each metric in PAPER_TABLE_1's tuples
PAPER_INDEX = {"avg_reward_per_step": 0, "collision_rate": 1, "success_rate": 2}


def _rliable():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        from rliable import library as rly
        from rliable import metrics

    return rly, metrics


# ------------------------------------------------------------------------------------------------ loading
def load_cells(out: Path) -> tuple[list[dict[str, Any]], list[str]]:
    """The parsed result files under ``out/cells``, each with its learning curve (``"curve"``) read from the
    ``seed<k>.curve.csv`` beside it, and a note for each file that does not parse."""
    results, notes = [], []
    for path in sorted((out / "cells").glob("*/*/seed*.json")):
        if path.name.endswith(".failed.json"):
            continue
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
            data["evaluation"]["success_rate"], data["cell"]["method"]
        except (OSError, ValueError, KeyError, TypeError) as exc:
            notes.append(f"{path}: not a cell result ({type(exc).__name__}), skipped")
            continue
        try:
            data["curve"] = read_curve_csv(curve_of(path))
        except ValueError as exc:
            notes.append(f"{exc}: the cell's learning curve is left out of the figure")
            data["curve"] = {}
        results.append(data)
    return results, notes


def expected_grid(out: Path, results: list[dict[str, Any]]) -> tuple[list[str], list[str], dict[tuple[str, str], int]]:
    """Methods, scenarios and expected seeds per (method, env): the union of the grids in ``OUT/grids/`` (the
    largest grid first, so that its method order leads; unreadable grid files are skipped), else what the
    files show."""
    grids = []
    for path in sorted((out / "grids").glob("*.json")):
        try:
            grids.append(json.loads(path.read_text(encoding="utf-8")))
        except ValueError:
            print(f"[table] skipped unreadable grid {path}", file=sys.stderr)
    grids.sort(key=lambda info: -len(info["cells"]))
    expected: dict[tuple[str, str], int] = {}
    if grids:
        methods = list(dict.fromkeys(m for info in grids for m in info["methods"]))
        envs = list(dict.fromkeys(e for info in grids for e in info["scenarios"]))
        for method, env, _ in {(c["method"], c["env"], c["seed"]) for info in grids for c in info["cells"]}:
            expected[(method, env)] = expected.get((method, env), 0) + 1
    else:
        methods = ordered({r["cell"]["method"] for r in results}, ZOO_ALGOS)
        envs = ordered({r["cell"]["env"] for r in results}, SCENARIOS)
    return methods, ordered(envs, SCENARIOS), expected


def scores(results: list[dict[str, Any]], method: str, env: str, metric: str) -> dict[int, float]:
    """``{seed: value}`` of one metric for one (method, scenario); a result without that metric is left out."""
    return {int(r["cell"].get("seed", 0)): float(r["evaluation"][metric]) for r in results
            if r["cell"]["method"] == method and r["cell"]["env"] == env and metric in r["evaluation"]}  # fmt: skip


# ------------------------------------------------------------------------------------------- statistics
def interval(values: np.ndarray, func: str, reps: int, seed: int = 0) -> tuple[float, float, float] | None:
    """``(estimate, low, high)`` of rliable's ``aggregate_<func>`` over ``values[seeds, tasks]`` with its 95 %
    stratified bootstrap interval; the interval is NaN for one seed; None for none."""
    if values.size == 0:
        return None
    rly, metrics = _rliable()
    agg = {"mean": metrics.aggregate_mean, "iqm": metrics.aggregate_iqm}[func]
    point = float(agg(values))
    if values.shape[0] < 2:
        return point, float("nan"), float("nan")
    with warnings.catch_warnings(), seeded_global_rng(seed):
        warnings.simplefilter("ignore")
        _, ci = rly.get_interval_estimates({"m": values}, lambda x: np.array([agg(x)]), reps=reps,
                                           random_state=np.random.RandomState(seed))  # fmt: skip
    return point, float(ci["m"][0, 0]), float(ci["m"][1, 0])


def probability_of_improvement(x: np.ndarray, y: np.ndarray, reps: int, seed: int = 0) -> tuple[float, float, float]:
    """P(X > Y) averaged over tasks (columns of ``x[runs_x, tasks]``, ``y[runs_y, tasks]``) with rliable's 95 %
    stratified bootstrap interval (NaN interval with fewer than two runs on a side)."""
    rly, metrics = _rliable()
    point = float(metrics.probability_of_improvement(x, y))
    if min(x.shape[0], y.shape[0]) < 2:
        return point, float("nan"), float("nan")
    with warnings.catch_warnings(), seeded_global_rng(seed):
        warnings.simplefilter("ignore")
        _, ci = rly.get_interval_estimates({"p": (x, y)}, metrics.probability_of_improvement, reps=reps,
                                           random_state=np.random.RandomState(seed))  # fmt: skip
    low, high = np.ravel(ci["p"])[:2]
    return point, float(low), float(high)


def complete_matrix(results: list[dict[str, Any]], method: str, envs: list[str], metric: str) -> np.ndarray:
    """``[seeds, scenarios]`` of the seeds that ``method`` has in every scenario of ``envs`` (sorted by seed)."""
    per_env = [scores(results, method, env, metric) for env in envs]
    common = sorted(set.intersection(*(set(s) for s in per_env))) if per_env else []
    return np.array([[s[seed] for s in per_env] for seed in common], dtype=np.float64).reshape(len(common), len(envs))


# ------------------------------------------------------------------------------------------------- table
def _fmt(metric: str, est: tuple[float, float, float] | None) -> str:
    if est is None:
        return "missing"
    scale, digits = (100.0, 1) if metric != "avg_reward_per_step" else (1.0, 4)
    point, low, high = (v * scale for v in est)
    text = f"{point:.{digits}f}"
    return text if np.isnan(low) else f"{text} [{low:.{digits}f}, {high:.{digits}f}]"


def paper_value(method: str, env: str, metric: str) -> float | None:
    """The paper's number for ``method`` (a zoo algorithm name, or ``<algo>_paper``), None for other rows."""
    row = PAPER_TABLE_1.get(env, {}).get(method) or PAPER_TABLE_1.get(env, {}).get(method.removesuffix("_paper"))
    return None if row is None else row[PAPER_INDEX[metric]]


#: names of the rows of ``campaigns/paper.yml`` that are no zoo algorithm of their own
ROW_LABELS: dict[str, str] = {
    "irp_paper": "IRP, the paper's form",
    "irp_up_paper": "IRP+UP, the paper's form",
    "ddpg_paper": "Baseline 2 without the filter",
    "ddpg_nstep": "n-step DDPG",
}


def method_label(method: str) -> str:
    label = ALGO_LABELS.get(method) or ROW_LABELS.get(method)
    return f"{label} (`{method}`)" if label else f"`{method}`"


def metric_rows(results: list[dict[str, Any]], methods: list[str], envs: list[str], metrics: tuple[str, ...]) -> list[str]:
    """Markdown table lines: one row per method, one column per scenario, ``m0 % (m1 %, m2 %, ...) · n`` as seed
    means of the evaluation metrics ``metrics``, and a last column with the mean of those seed means over the
    scenarios (``missing`` unless the method has every scenario)."""

    def fmt(values: np.ndarray) -> str:
        rest = ", ".join(f"{100 * v:.1f}" for v in values[1:])
        return f"{100 * values[0]:.1f} ({rest})"

    head = ["method", *(f"scenario {i + 1}" for i in range(len(envs))), f"mean of {len(envs)}"]
    out = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    for method in methods:
        cells, means = [], []
        for env in envs:
            per_metric = [scores(results, method, env, metric) for metric in metrics]
            if not per_metric[0] or any(set(m) != set(per_metric[0]) for m in per_metric):
                cells.append("missing")
                continue
            seed_means = np.array([np.mean(list(m.values())) for m in per_metric])
            cells.append(f"{fmt(seed_means)} · {len(per_metric[0])}")
            means.append(seed_means)
        cells.append(fmt(np.mean(means, axis=0)) if len(means) == len(envs) else "missing")
        out.append("| " + " | ".join([method_label(method), *cells]) + " |")
    return out


def glance_rows(results: list[dict[str, Any]], methods: list[str], envs: list[str]) -> list[str]:
    """Success % (collision %): the table of ``## At a glance`` and of the README's results section."""
    return metric_rows(results, methods, envs, ("success_rate", "collision_rate"))


def glance_table(results: list[dict[str, Any]], methods: list[str], envs: list[str]) -> list[str]:
    """The ``## At a glance`` section of ``table1.md``: :func:`glance_rows` under a heading and a sentence."""
    intro = ("Success % (collision %) as the mean over the seeds done; `n`: seeds; the last column averages the "
             "scenarios' means. The intervals are in the scenario tables below.")  # fmt: skip
    return ["## At a glance", "", intro, "", *glance_rows(results, methods, envs), ""]


FAILURES = ("timeout_rate", "offroad_rate", "off_lane_at_goal_rate")


def failure_table(results: list[dict[str, Any]], methods: list[str], envs: list[str]) -> list[str]:
    """The ``## How the other episodes end`` section: time-out % (off-road %, off lane at the goal %) as seed means.
    An episode ends in exactly one of these or success or collision, so with the two above they add up to 100 %."""
    intro = ("Time-out % (off-road %, off its lane at the goal %) as the mean over the seeds done; with success and "
             "collision above they add up to 100 %. A time-out neither reached the goal nor crashed within the time "
             "limit: a car too cautious to pass.")  # fmt: skip
    return ["## How the other episodes end", "", intro, "", *metric_rows(results, methods, envs, FAILURES), ""]


README_START, README_END = "<!-- table1:start -->", "<!-- table1:end -->"


def replace_readme_table(text: str, table: list[str], name: str = "README") -> str:
    """``text`` with the lines between :data:`README_START` and :data:`README_END` replaced by ``table``.

    Raises ValueError naming ``name`` when the two markers are not there once each, in that order."""
    if text.count(README_START) != 1 or text.count(README_END) != 1 or text.index(README_START) > text.index(README_END):
        raise ValueError(f"{name}: needs one {README_START} line and, after it, one {README_END} line")
    head, rest = text.split(README_START, 1)
    _, tail = rest.split(README_END, 1)
    return head + README_START + "\n" + "\n".join(table) + "\n" + README_END + tail


def build_table(out: Path, results: list[dict[str, Any]], notes: list[str], reps: int = 2000) -> str:
    """``table1.md``'s text from the cells :func:`load_cells` read under ``out`` (``results``, ``notes``)."""
    methods, envs, expected = expected_grid(out, results)
    lines = [
        "# Table 1: final models on the campaign's evaluation episodes",
        "",
        "Generated by `python scripts/campaign_table.py` from the cell files alone. Per scenario and method: mean and "
        "IQM over training seeds, each with a 95 % stratified bootstrap interval (rliable, "
        f"{reps} reps; none for one seed); success and collision in %. `paper`: the paper's Table 1 (its best scores "
        "during training, not final-model evaluations). `n`: cells done / expected.",
        "",
    ]
    header = list(lines)
    for env in envs:
        lines += [f"## {scenario_label(env)}", ""]
        head = ["method", "n"] + [f"{label} {kind}" for _, label, _ in TABLE_METRICS for kind in ("mean", "IQM")]
        head += [f"paper {label}" for _, label, _ in TABLE_METRICS]
        lines += ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
        for method in methods:
            n_expected = expected.get((method, env))
            if n_expected is None and not scores(results, method, env, "success_rate"):
                continue
            row = [method_label(method)]
            seeds = scores(results, method, env, "success_rate")
            n_text = f"{len(seeds)}/{n_expected}" if n_expected else str(len(seeds))
            row.append(n_text + (" (missing)" if n_expected and len(seeds) < n_expected else ""))
            for metric, _, _ in TABLE_METRICS:
                values = np.array(list(scores(results, method, env, metric).values()), dtype=np.float64).reshape(-1, 1)
                for kind in ("mean", "iqm"):
                    row.append(_fmt(metric, interval(values, kind, reps)))
            for metric, _, _ in TABLE_METRICS:
                value = paper_value(method, env, metric)
                row.append("" if value is None else _fmt(metric, (value, float("nan"), float("nan"))))
            lines.append("| " + " | ".join(row) + " |")
        lines.append("")

    lines[len(header) : len(header)] = glance_table(results, methods, envs) + failure_table(results, methods, envs)

    lines += ["## Probability of improvement, neighbouring pairs of the paper's order", "",
              "P(X > Y) averaged over the scenarios (collision: lower is better), 95 % stratified bootstrap interval, "
              "on the seeds each method has in every scenario listed.", "",
              "| X vs Y | scenarios | seeds X / Y | success | collision | reward/step |",
              "| --- | --- | --- | --- | --- | --- |"]  # fmt: skip
    present = [m for m in PAPER_ORDER if m in methods]
    for lower, higher in zip(present, present[1:]):
        row = [f"{ALGO_LABELS[higher]} vs {ALGO_LABELS[lower]}"]
        shared = [e for e in envs if scores(results, higher, e, "success_rate") and scores(results, lower, e, "success_rate")]
        if not shared:
            lines.append("| " + " | ".join(row + ["missing", "", "", "", ""]) + " |")
            continue
        cells = []
        n_x = n_y = 0
        for metric, _, higher_is_better in TABLE_METRICS:
            x, y = complete_matrix(results, higher, shared, metric), complete_matrix(results, lower, shared, metric)
            n_x, n_y = x.shape[0], y.shape[0]
            if not (n_x and n_y):
                cells.append("missing")
                continue
            sign = 1.0 if higher_is_better else -1.0
            p = probability_of_improvement(sign * x, sign * y, reps)
            cells.append(f"{p[0]:.2f}" + ("" if np.isnan(p[1]) else f" [{p[1]:.2f}, {p[2]:.2f}]"))
        row += [str(len(shared)), f"{n_x} / {n_y}", *cells]
        lines.append("| " + " | ".join(row) + " |")
    if notes:
        lines += ["", *(f"- {n}" for n in notes)]
    return "\n".join(lines) + "\n"


# ----------------------------------------------------------------------------------------------- figures
def bootstrap_band(stack: np.ndarray, reps: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pointwise mean over the rows of ``stack[seeds, grid]`` (NaN-aware) and its 95 % percentile bootstrap band."""
    rng = np.random.default_rng(seed)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        mean = np.nanmean(stack, axis=0)
        if stack.shape[0] < 2:
            return mean, mean, mean
        idx = rng.integers(0, stack.shape[0], size=(reps, stack.shape[0]))
        means = np.nanmean(stack[idx], axis=1)
        return mean, np.nanquantile(means, 0.025, axis=0), np.nanquantile(means, 0.975, axis=0)


def method_styles(methods: list[str]) -> dict[str, tuple[str, str]]:
    """A distinct ``(color, linestyle)`` per method for the figures.

    The five methods of the paper keep the colours of ``sb3_irp.zoo.plot_curves`` with solid lines; a
    ``<algo>_paper`` row takes its algorithm's colour, dashed; every other row (``ddpg_nstep``, the reference
    policies) the next colour of a palette that none of those use, solid (Figure 5 draws a reference policy as
    a dotted level in its colour).
    """
    from sb3_irp.zoo.plot_curves import COLORS

    extra = iter(["tab:purple", "tab:olive", "tab:cyan", "tab:pink", "tab:green", "black", "gold", "navy"])
    styles: dict[str, tuple[str, str]] = {}
    for method in methods:
        if method in COLORS:
            styles[method] = (COLORS[method], "-")
        elif method.endswith("_paper") and method.removesuffix("_paper") in COLORS:
            styles[method] = (COLORS[method.removesuffix("_paper")], "--")
        else:
            styles[method] = (next(extra, "tab:gray"), "-")
    return styles


def plot_fig5(out: Path, results: list[dict[str, Any]], methods: list[str], envs: list[str], reps: int) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from sb3_irp.zoo.plot_curves import grid_stack

    styles = method_styles(methods)
    fig, axes = plt.subplots(len(envs), len(METRICS), figsize=(4.2 * len(METRICS), 2.8 * len(envs)), squeeze=False)
    handles: dict[str, Any] = {}
    for row, env in enumerate(envs):
        for col, metric in enumerate(METRICS):
            ax = axes[row][col]
            for method in methods:
                mine = [r for r in results if r["cell"]["method"] == method and r["cell"]["env"] == env]
                color, ls = styles[method]
                if mine and mine[0]["cell"].get("kind") == "policy":
                    value = float(np.mean([r["evaluation"][metric] for r in mine]))
                    handles[method] = ax.axhline(value, color=color, ls=":", lw=1.2)
                    continue
                curves = [(np.asarray(r["curve"]["env_steps"], dtype=np.float64),
                           np.asarray(r["curve"][metric], dtype=np.float64))
                          for r in mine if r.get("curve", {}).get("env_steps")]  # fmt: skip
                gs = grid_stack(curves)
                if gs is None:
                    continue
                grid, stack = gs
                mean, low, high = bootstrap_band(stack, reps)
                (handles[method],) = ax.plot(grid, mean, color=color, ls=ls, lw=1.4)
                if stack.shape[0] > 1:
                    ax.fill_between(grid, low, high, color=color, alpha=0.2, lw=0)
            if metric != "avg_reward_per_step":
                ax.set_ylim(-0.03, 1.03)
            ax.grid(alpha=0.3)
            if row == 0:
                ax.set_title(METRIC_LABELS[metric])
            if col == 0:
                ax.set_ylabel(scenario_label(env), fontsize=9)
            if row == len(envs) - 1:
                ax.set_xlabel("environment steps")
    names = [m for m in methods if m in handles]
    fig.legend([handles[m] for m in names], [ALGO_LABELS.get(m, m) for m in names], loc="lower center",
               ncol=min(len(names), 6), frameon=False)  # fmt: skip
    fig.suptitle("Training curves (rolling 100 training episodes): mean over seeds, 95 % bootstrap band", fontsize=11)
    fig.tight_layout(rect=(0, 0.06, 1, 0.97))
    path = out / "fig5.png"
    save_figure(fig, path)
    return path


def plot_profile(out: Path, results: list[dict[str, Any]], methods: list[str], envs: list[str], reps: int) -> Path:
    """rliable's performance profile of the success rate over runs (seeds x scenarios) with 95 % intervals."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    styles = method_styles(methods)
    rly, _ = _rliable()
    taus = np.linspace(0.0, 1.0, 51)
    fig, ax = plt.subplots(figsize=(6.0, 4.0))
    for method in methods:
        matrix = complete_matrix(results, method, envs, "success_rate")
        if matrix.size == 0:
            continue
        with warnings.catch_warnings(), seeded_global_rng(0):
            warnings.simplefilter("ignore")
            profile, cis = rly.create_performance_profile({method: matrix}, taus, reps=reps)
        color, ls = styles[method]
        ax.plot(taus, profile[method], color=color, ls=ls, label=f"{ALGO_LABELS.get(method, method)} (n={matrix.shape[0]})")
        if matrix.shape[0] > 1:
            ax.fill_between(taus, cis[method][0], cis[method][1], color=color, alpha=0.2, lw=0)
    ax.set_xlabel(r"success rate $\tau$")
    ax.set_ylabel(r"fraction of runs with success rate $> \tau$")
    ax.set_title(f"Performance profile over {len(envs)} scenario(s)", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, frameon=False)
    fig.tight_layout()
    path = out / "profile.png"
    save_figure(fig, path)
    return path


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("out", help="the campaign's output folder (holding cells/)")
    p.add_argument("--reps", type=int, default=2000, help="bootstrap resamples (default: 2000)")
    p.add_argument("--readme", metavar="PATH", help="also write the at-a-glance table into PATH, between the lines "
                   f"{README_START} and {README_END}")  # fmt: skip
    args = p.parse_args(argv)
    out = Path(args.out)
    results, notes = load_cells(out)
    if not results:
        print(f"campaign_table.py: error: no cell results under {out / 'cells'}", file=sys.stderr)
        return 2
    text = build_table(out, results, notes, args.reps)
    methods, envs, _ = expected_grid(out, results)
    if args.readme:
        readme = Path(args.readme)
        try:
            updated = replace_readme_table(
                readme.read_text(encoding="utf-8"), glance_rows(results, methods, envs), str(readme)
            )
        except (OSError, ValueError) as exc:
            print(f"campaign_table.py: error: {exc}", file=sys.stderr)
            return 2
    write_text(out / "table1.md", text)
    if args.readme:
        write_text(readme, updated)
    fig = plot_fig5(out, results, methods, envs, args.reps)
    profile = plot_profile(out, results, methods, envs, args.reps)
    print(f"wrote {out / 'table1.md'}, {fig}, {profile} ({len(results)} cells)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
