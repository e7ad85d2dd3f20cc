"""The paper's Fig. (results) from TensorBoard logs: one row per scenario, columns reward / collision / success.

One line per method (mean over seeds) with a band across seeds (``--band std``: mean +- std, ``minmax``: min to
max, ``none``), x = environment steps. Each seed's curve is optionally smoothed (TensorBoard's debiased
exponential moving average, ``--smooth`` weight in [0, 1)), then interpolated onto a common grid of steps;
at each grid step the statistics use the seeds whose curve covers it.

    python -m sb3_irp.zoo.plot_curves logs -o results/curves.png   # or scripts/plot_curves.py; rollout/* (training episodes)
    python scripts/plot_curves.py logs -o results/curves_eval.png --family eval
    python scripts/plot_curves.py logs -o results/critic.png --tags train/critic_abs_error train/target_mean

``--tags`` plots any logged scalars instead of the paper's three (one column each; IRP models log
``train/critic_error`` and ``train/critic_abs_error``, the critic's error against realized returns).
"""

from __future__ import annotations

import argparse
import sys
import warnings

import numpy as np

from sb3_irp.common.io import save_figure
from sb3_irp.zoo import SCENARIOS, ZOO_ALGOS
from sb3_irp.zoo.tblogs import (
    FAMILIES,
    METRIC_LABELS,
    METRICS,
    algo_label,
    group,
    load_runs,
    ordered,
    scenario_label,
    tag,
)

COLORS = {"ddpg_control": "tab:gray", "ddpg": "tab:brown", "rp": "tab:blue", "irp": "tab:orange", "irp_up": "tab:red"}


def ema(values: np.ndarray, weight: float) -> np.ndarray:
    """TensorBoard's smoothing: debiased exponential moving average."""
    if weight <= 0 or values.size == 0:
        return values
    out = np.empty_like(values)
    last, num = 0.0, 0
    for i, v in enumerate(values):
        last = last * weight + (1 - weight) * v
        num += 1
        out[i] = last / (1 - weight**num)
    return out


def grid_stack(curves: list[tuple[np.ndarray, np.ndarray]], points: int = 200) -> tuple[np.ndarray, np.ndarray] | None:
    """``(grid, stack)``: ``points`` steps spanning all curves and each curve linearly interpolated onto them,
    ``stack[i, j]`` = curve ``i`` at ``grid[j]`` (NaN outside the steps curve ``i`` covers); None without points."""
    curves = [(s, v) for s, v in curves if s.size > 0]
    if not curves:
        return None
    lo = min(float(s[0]) for s, _ in curves)
    hi = max(float(s[-1]) for s, _ in curves)
    grid = np.linspace(lo, hi, points) if hi > lo else np.array([lo])
    stack = np.full((len(curves), grid.size), np.nan)
    for i, (s, v) in enumerate(curves):
        inside = (grid >= s[0]) & (grid <= s[-1])
        stack[i, inside] = np.interp(grid[inside], s, v)
    return grid, stack


def aggregate(curves: list[tuple[np.ndarray, np.ndarray]], points: int = 200):
    """Grid, mean, std, min, max over seeds (NaN where no seed covers the step)."""
    gs = grid_stack(curves, points)
    if gs is None:
        return None
    grid, stack = gs
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN columns
        return grid, np.nanmean(stack, 0), np.nanstd(stack, 0), np.nanmin(stack, 0), np.nanmax(stack, 0)


def paper_columns(family: str) -> list[tuple[str, str, bool]]:
    """``(tag, title, is_a_rate)`` of the paper's three metrics in ``family``."""
    return [(tag(family, m), METRIC_LABELS[m], m != "avg_reward_per_step") for m in METRICS]


def plot(runs, columns: list[tuple[str, str, bool]], title: str, smooth: float, band: str, output: str, dpi: int) -> str:
    """One row per scenario, one column per ``(tag, title, is_a_rate)`` (rates get the y range [0, 1])."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = group(runs)
    envs = ordered({env for env, _ in groups}, SCENARIOS)
    fig, axes = plt.subplots(len(envs), len(columns), figsize=(4.2 * len(columns), 2.8 * len(envs)), squeeze=False)
    handles = {}
    for row, env in enumerate(envs):
        for col, (name, label, is_rate) in enumerate(columns):
            ax = axes[row][col]
            for algo in ordered({a for e, a in groups if e == env}, ZOO_ALGOS):
                members = groups[(env, algo)]
                curves = []
                for run in members:
                    steps, values = run.series(name)
                    curves.append((steps.astype(np.float64), ema(values, smooth)))
                agg = aggregate(curves)
                if agg is None:
                    continue
                grid, mean, std, vmin, vmax = agg
                n = sum(1 for s, _ in curves if s.size)
                color = COLORS.get(algo)
                (line,) = ax.plot(grid, mean, color=color, lw=1.4, label=f"{algo_label(algo)}, n={n}")
                if n > 1 and band != "none":
                    low, high = (mean - std, mean + std) if band == "std" else (vmin, vmax)
                    ax.fill_between(grid, low, high, color=line.get_color(), alpha=0.2, lw=0)
                handles[algo] = line
            if is_rate:
                ax.set_ylim(-0.03, 1.03)
            ax.grid(alpha=0.3)
            if row == 0:
                ax.set_title(label)
            if col == 0:
                ax.set_ylabel(scenario_label(env), fontsize=9)
            if row == len(envs) - 1:
                ax.set_xlabel("environment steps")
    order = ordered(set(handles), ZOO_ALGOS)
    band_text = {"std": "mean ± std over seeds", "minmax": "mean, min-max over seeds", "none": "mean over seeds"}[band]
    fig.legend(
        [handles[a] for a in order],
        [algo_label(a) for a in order],
        loc="lower center",
        ncol=len(order),
        frameon=False,
        bbox_to_anchor=(0.5, 0.0),
    )
    fig.suptitle(f"{title} during training ({band_text}" + (f", EMA {smooth}" if smooth > 0 else "") + ")", fontsize=11)
    fig.tight_layout(rect=(0, 0.05, 1, 0.97))
    save_figure(fig, output, dpi=dpi)
    return output


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument(
        "logdirs",
        nargs="+",
        help="folders searched recursively for TensorBoard runs (e.g. logs); LABEL=PATH labels its runs",
    )
    p.add_argument("-o", "--output", default="results/curves.png", help="PNG path (default: results/curves.png)")
    p.add_argument("--family", choices=FAMILIES, default="rollout", help="rollout (training episodes) or eval")
    p.add_argument("--smooth", type=float, default=0.0, help="EMA weight in [0, 1) per seed (default: 0, none)")
    p.add_argument("--band", choices=("std", "minmax", "none"), default="std", help="band across seeds")
    p.add_argument("--algos", nargs="+", default=None, help="only these algorithms")
    p.add_argument("--envs", nargs="+", default=None, help="only these scenarios")
    p.add_argument("--tags", nargs="+", default=None, help="plot these scalar tags instead (e.g. train/critic_abs_error)")
    p.add_argument("--dpi", type=int, default=120)
    args = p.parse_args(argv)
    if not 0.0 <= args.smooth < 1.0:
        p.error("--smooth must be in [0, 1)")
    if args.tags:
        columns, title = [(t, t, False) for t in args.tags], ", ".join(args.tags)
    else:
        columns, title = paper_columns(args.family), f"{args.family}/*"
    names = [c[0] for c in columns]
    runs = load_runs(args.logdirs, tags=names, algos=args.algos, envs=args.envs)
    runs = [r for r in runs if any(r.series(n)[1].size for n in names)]
    if not runs:
        print(f"plot_curves.py: error: no {title} curves under {', '.join(args.logdirs)}", file=sys.stderr)
        return 2
    out = plot(runs, columns, title, args.smooth, args.band, args.output, args.dpi)
    print(f"wrote {out} ({len(runs)} runs)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
