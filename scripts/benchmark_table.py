"""Collect the reference-policy benchmark (``scripts/run_benchmark.sh``) into one table and one figure.

    python scripts/benchmark_table.py results/benchmark

Reads every ``<policy>_<env>.json`` written by ``python -m sb3_irp.evaluate --policy`` in the folder
and writes ``table.md`` (success / collision / off-road / time-out / off-lane-at-goal rates in %, with
95 % Wilson intervals, and the reward per step), ``table.csv`` (the same numbers, one row per cell)
and ``benchmark.png`` (success and collision rates with their intervals, one group per scenario).
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import sys
from pathlib import Path

from sb3_irp.common.io import save_figure, write_text
from sb3_irp.registration import ENV_IDS

#: the four scenarios in the paper's order (the registry's order)
SCENARIOS = tuple(ENV_IDS)
POLICIES = ("zero", "random", "lane_keeper", "lattice")
RATES = (
    ("success", "success_rate", "success_ci"),
    ("collision", "collision_rate", "collision_ci"),
    ("off-road", "offroad_rate", "offroad_ci"),
    ("time-out", "timeout_rate", "timeout_ci"),
    ("off lane at goal", "off_lane_at_goal_rate", "off_lane_at_goal_ci"),
)


def load_cells(folder: Path) -> dict[tuple[str, str], dict]:
    """``{(policy, env): evaluation JSON}`` of the folder's cells (unknown names are ignored)."""
    cells = {}
    for policy in POLICIES:
        for env in SCENARIOS:
            path = folder / f"{policy}_{env}.json"
            if path.is_file():
                try:
                    cells[(policy, env)] = json.loads(path.read_text())
                except json.JSONDecodeError as exc:
                    raise SystemExit(f"error: {path} is not valid JSON ({exc})") from None
    return cells


def fmt(rate: float, ci: list[float]) -> str:
    return f"{100 * rate:.1f} [{100 * ci[0]:.0f}, {100 * ci[1]:.0f}]"


def markdown(cells: dict[tuple[str, str], dict]) -> str:
    out = []
    for env in SCENARIOS:
        rows = [(p, cells[(p, env)]) for p in POLICIES if (p, env) in cells]
        if not rows:
            continue
        n = {d["episodes"] for _, d in rows}
        out.append(f"### `{env}` ({', '.join(str(x) for x in sorted(n))} episodes per policy, % [95 % Wilson interval])\n")
        out.append("| policy | " + " | ".join(name for name, _, _ in RATES) + " | reward per step |")
        out.append("| --- " * (len(RATES) + 2) + "|")
        for policy, d in rows:
            cols = [fmt(d[key], d[ci]) for _, key, ci in RATES]
            out.append(f"| `{policy}` | " + " | ".join(cols) + f" | {d['avg_reward_per_step']:.3f} |")
        out.append("")
    return "\n".join(out)


def csv_text(cells: dict[tuple[str, str], dict]) -> str:
    buf = io.StringIO()
    writer = csv.writer(buf)
    header = ["policy", "env", "episodes", "first_seed"]
    for _, key, _ in RATES:
        header += [key, key + "_lo", key + "_hi"]
    writer.writerow(header + ["avg_reward_per_step"])
    for (policy, env), d in sorted(cells.items()):
        row = [policy, env, d["episodes"], min(d["seeds"])]
        for _, key, ci in RATES:
            row += [f"{d[key]:.4f}", f"{d[ci][0]:.4f}", f"{d[ci][1]:.4f}"]
        writer.writerow(row + [f"{d['avg_reward_per_step']:.4f}"])
    return buf.getvalue()


def plot(cells: dict[tuple[str, str], dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, axes = plt.subplots(1, 2, figsize=(11, 3.6), sharey=True)
    width = 0.8 / len(POLICIES)
    x = np.arange(len(SCENARIOS))
    for ax, (label, key, ci) in zip(axes, RATES[:2], strict=True):
        for j, policy in enumerate(POLICIES):
            vals = [cells.get((policy, env)) for env in SCENARIOS]
            y = np.array([100 * d[key] if d else np.nan for d in vals])
            lo = np.array([100 * (d[key] - d[ci][0]) if d else 0 for d in vals])
            hi = np.array([100 * (d[ci][1] - d[key]) if d else 0 for d in vals])
            err = [np.maximum(lo, 0.0), np.maximum(hi, 0.0)]  # rounding can put a rate a hair outside its interval
            ax.bar(x + (j - 1.5) * width, y, width, yerr=err, capsize=2, label=policy)
        ax.set_xticks(x, [s.removeprefix("irp-").removesuffix("-v0") for s in SCENARIOS])
        ax.set_title(f"{label} rate (%)")
        ax.grid(axis="y", alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle("Reference policies on the held-out episodes (95 % Wilson intervals)", fontsize=10)
    fig.tight_layout()
    save_figure(fig, path)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("folder", type=Path)
    args = parser.parse_args(argv)
    if not args.folder.is_dir():
        print(f"error: {args.folder} is not a folder", file=sys.stderr)
        return 2
    cells = load_cells(args.folder)
    if not cells:
        print(f"error: no <policy>_<env>.json in {args.folder}", file=sys.stderr)
        return 2
    write_text(args.folder / "table.md", markdown(cells))
    write_text(args.folder / "table.csv", csv_text(cells))
    plot(cells, args.folder / "benchmark.png")
    print(markdown(cells))
    return 0


if __name__ == "__main__":
    sys.exit(main())
