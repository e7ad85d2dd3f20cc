"""Tables and curves of a method-study folder written by ``scripts/validation_run.sh``.

    python scripts/validation_table.py results/validation/period --export-curves logs/validation/period
    python scripts/validation_table.py results/validation/period          # from the committed files alone

Reads ``<study>/<label>/<env>/seed<k>.json`` (``sb3_irp.evaluate`` on the validation episodes) and
``<study>/runs.tsv`` (command, commit, budget and training seconds of each run) and writes

* ``table.md`` / ``table.csv``: per label and scenario, the number of seeds, the mean over seeds of the
  success, collision, off-road and time-out rates and of the reward per step, the per-seed success rates,
  a 95 % Student-t interval of the mean success over seeds (seeds are the unit of replication; the
  evaluation episodes of one seed are not independent replications of training), and the mean training
  minutes;
* ``curves.png``: the training success rate (rolling window of the last 100 training episodes, the
  ``rollout/success_rate`` of :class:`sb3_irp.callbacks.EpisodeMetricsCallback`) against **driving hours**
  (env steps / policy frequency: a 5-Hz step drives 0.2 s), mean over seeds with the min-max band.

``--figure NAME LABEL...`` (repeatable) also draws ``<study>/NAME.png`` with those labels only (the full
figure holds every label of the study).

``--pair A B`` (repeatable) also prints, per scenario where labels ``A`` and ``B`` share seeds, the paired
gain of ``A`` over ``B`` in success and collision rate: the mean over the common seeds of ``A - B`` (both
trained on the same seed and evaluated on the same episodes) with its 95 % Student-t interval over seeds.

``--budget NAME LABEL...`` (repeatable) also draws ``<study>/NAME.png`` and prints a table of **validation**
success against training budget for those labels: each label's runs at the budget ``runs.tsv`` records and its
checkpoints' evaluations ``<label>@<n>`` (``scripts/validation_checkpoints.py``) at ``n`` env steps, mean over
seeds per scenario (the campaign budget is chosen from these, not from the training curves).

``--export-curves LOGS`` first reads the TensorBoard runs under ``LOGS/<label>/tensorboard`` and writes
``<study>/<label>/<env>/seed<k>_curve.csv`` (env steps, driving hours, reward per step, collision and
success rate), small files that are committed so that the figure needs no TensorBoard folder.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
import re
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

from sb3_irp.common.io import save_figure, write_text
from sb3_irp.registration import ENV_IDS

METRICS = ("avg_reward_per_step", "collision_rate", "success_rate")
RATES = ("success_rate", "collision_rate", "offroad_rate", "timeout_rate", "off_lane_at_goal_rate")
T95 = {1: 12.71, 2: 4.30, 3: 3.18, 4: 2.78, 5: 2.57, 6: 2.45, 7: 2.36, 8: 2.31, 9: 2.26}


def read_runs(study: Path) -> dict[tuple[str, str, int], dict]:
    """``runs.tsv`` rows by (label, env, seed): commit, budget, training seconds, policy frequency, command."""
    runs = {}
    path = study / "runs.tsv"
    if not path.is_file():
        return runs
    for line in path.read_text().splitlines():
        when, commit, label, env, seed, n, seconds, command = line.split("\t")
        runs[(label, env, int(seed))] = {
            "when": when,
            "commit": commit,
            "n_timesteps": int(n),
            "train_seconds": float(seconds),
            "policy_frequency": policy_frequency(study / label / env / f"seed{seed}.json", command),
            "command": command,
        }
    return runs


def policy_frequency(result: Path, command: str) -> int:
    """The run's decisions per second: the env config its evaluation JSON records (the model's own, zoo
    defaults included), else a ``policy_frequency=`` in its command, else the env's default 10."""
    return result_frequency(json.loads(result.read_text()) if result.is_file() else None, command)


def result_frequency(result: dict | None, command: str) -> int:
    """:func:`policy_frequency` of an evaluation JSON already loaded (``None``: no JSON)."""
    config = ((result or {}).get("env_kwargs") or {}).get("config") or {}
    if "policy_frequency" in config:
        return int(config["policy_frequency"])
    freq = re.search(r"policy_frequency=(\d+)", command)
    return int(freq.group(1)) if freq else 10


def load_cells(study: Path) -> dict[tuple[str, str], dict[int, dict]]:
    """Evaluation JSONs by (label, env) and seed."""
    cells: dict[tuple[str, str], dict[int, dict]] = defaultdict(dict)
    for path in sorted(study.glob("*/*/seed*.json")):
        seed = re.fullmatch(r"seed(\d+)\.json", path.name)
        if seed:
            cells[(path.parent.parent.name, path.parent.name)][int(seed.group(1))] = json.loads(path.read_text())
    return cells


def t_half(values: list[float]) -> float:
    """Half-width of the 95 % Student-t interval of the mean of ``values`` (nan for one value)."""
    n = len(values)
    return T95.get(n - 1, 1.96) * float(np.std(values, ddof=1)) / math.sqrt(n) if n > 1 else math.nan


def t_interval(values: list[float]) -> tuple[float, float]:
    """95 % Student-t interval of the mean (nan for one value), clipped to [0, 1]."""
    if len(values) < 2:
        return math.nan, math.nan
    mean, half = float(np.mean(values)), t_half(values)
    return max(0.0, mean - half), min(1.0, mean + half)


def paired_gains(cells: dict[tuple[str, str], dict[int, dict]], a: str, b: str) -> list[dict]:
    """Per scenario where ``a`` and ``b`` share seeds: the common seeds, the per-seed and mean differences
    ``a - b`` of the success and collision rates, and the 95 % t interval of each mean (unclipped; nan for
    one seed)."""
    out = []
    for env in sorted({e for (label, e) in cells if label == a}):
        seeds = sorted(set(cells.get((a, env), {})) & set(cells.get((b, env), {})))
        if not seeds:
            continue
        row: dict = {"env": env, "seeds": seeds}
        for key in ("success_rate", "collision_rate"):
            diffs = [cells[(a, env)][s][key] - cells[(b, env)][s][key] for s in seeds]
            mean, half = float(np.mean(diffs)), t_half(diffs)
            row[key] = {"per_seed": diffs, "mean": mean, "t95": (mean - half, mean + half)}
        out.append(row)
    return out


def pairs_markdown(a: str, b: str, gains: list[dict]) -> str:
    """The paired gains of ``a`` over ``b`` as a markdown table (points of percentage)."""

    def points(x: float) -> str:
        return "nan" if math.isnan(x) else f"{100 * x:+.1f}"

    lines = [f"Paired gain of `{a}` over `{b}` (points; mean over the common seeds, 95 % t interval)", "",
             "| env | seeds | success gain | per seed | collision gain |", "| --- | --- | --- | --- | --- |"]  # fmt: skip
    for g in gains:
        s, c = g["success_rate"], g["collision_rate"]
        lines.append(
            f"| {g['env']} | {', '.join(map(str, g['seeds']))} | {points(s['mean'])} [{points(s['t95'][0])}, "
            f"{points(s['t95'][1])}] | {' / '.join(points(x) for x in s['per_seed'])} | {points(c['mean'])} "
            f"[{points(c['t95'][0])}, {points(c['t95'][1])}] |"
        )
    return "\n".join(lines) + "\n"


def trained_run(result: dict, env: str, seed: int, runs: dict) -> dict | None:
    """The ``runs.tsv`` row that trained the model an evaluation-only result evaluated (a label of
    ``results/validation/<study>/evals.tsv``, e.g. a model re-evaluated with another env config): the row of the
    same env and seed (not a checkpoint's) whose training folder (``-f DIR``) holds the result's ``model``;
    ``None`` if there is none."""
    model = str(result.get("model", ""))
    for (run_label, run_env, run_seed), run in runs.items():
        if "@" in run_label:  # a checkpoint's evaluation (validation_checkpoints.py), not a training run
            continue
        folder = re.search(r"(?:^|\s)-f (\S+)", run["command"])
        if run_env == env and run_seed == seed and folder and model.startswith(folder.group(1).rstrip("/") + "/"):
            return run
    return None


def rows(cells: dict[tuple[str, str], dict[int, dict]], runs: dict) -> list[dict]:
    """One row per (label, env): rates averaged over seeds, the success interval, and from ``runs.tsv`` the
    training minutes, budget and policy frequency. A label evaluated without training (not in ``runs.tsv``) takes
    its budget from the run that trained the evaluated model (:func:`trained_run`) and its frequency from its own
    evaluation JSON, else that run's command; its training minutes stay unmeasured (``nan``)."""
    out = []
    for (label, env), by_seed in sorted(cells.items()):
        seeds = sorted(by_seed)
        row: dict = {"label": label, "env": env, "seeds": len(seeds), "seed_list": seeds}
        for key in (*RATES, "avg_reward_per_step"):
            row[key] = float(np.mean([by_seed[s][key] for s in seeds]))
        row["success_per_seed"] = [by_seed[s]["success_rate"] for s in seeds]
        row["success_t95"] = t_interval(row["success_per_seed"])
        row["episodes"] = by_seed[seeds[0]]["episodes"]
        minutes = [runs[(label, env, s)]["train_seconds"] / 60 for s in seeds if (label, env, s) in runs]
        row["train_minutes"] = float(np.mean(minutes)) if minutes else math.nan
        own = {s: runs[(label, env, s)] for s in seeds if (label, env, s) in runs}
        if not own:  # evaluation only: the runs that trained the evaluated models
            own = {s: run for s in seeds if (run := trained_run(by_seed[s], env, s, runs)) is not None}
            own = {s: {**run, "policy_frequency": result_frequency(by_seed[s], run["command"])} for s, run in own.items()}
        budgets = {run["n_timesteps"] for run in own.values()}
        row["n_timesteps"] = budgets.pop() if len(budgets) == 1 else None
        freqs = {run["policy_frequency"] for run in own.values()}
        row["policy_frequency"] = freqs.pop() if len(freqs) == 1 else None
        out.append(row)
    return out


def pct(x: float) -> str:
    return "-" if math.isnan(x) else f"{100 * x:.1f}"


def minutes(x: float) -> str:
    """Training minutes, ``-`` where not measured (a checkpoint's row of ``validation_checkpoints.py``)."""
    return "-" if math.isnan(x) else f"{x:.1f}"


def markdown(table: list[dict]) -> str:
    lines = [
        "| label | scenario | Hz | steps | seeds | success % (mean [95 % t]) | per seed | collision % | off-road % "
        "| time-out % | reward/step | train min |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in table:
        lo, hi = r["success_t95"]
        ci = "" if math.isnan(lo) else f" [{pct(lo)}, {pct(hi)}]"
        lines.append(
            f"| {r['label']} | {r['env']} | {r['policy_frequency'] or '?'} | {r['n_timesteps'] or '?'} | {r['seeds']} "
            f"| {pct(r['success_rate'])}{ci} | {', '.join(pct(s) for s in r['success_per_seed'])} "
            f"| {pct(r['collision_rate'])} | {pct(r['offroad_rate'])} | {pct(r['timeout_rate'])} "
            f"| {r['avg_reward_per_step']:.3f} | {minutes(r['train_minutes'])} |"
        )
    episodes = sorted({r["episodes"] for r in table})
    lines.append("")
    lines.append(f"Evaluation: {', '.join(map(str, episodes))} validation episodes per seed (seeds from 20000).")
    return "\n".join(lines) + "\n"


def csv_text(table: list[dict]) -> str:
    buf = io.StringIO()
    keys = ["label", "env", "policy_frequency", "n_timesteps", "seeds", *RATES, "avg_reward_per_step", "train_minutes"]
    writer = csv.writer(buf)
    writer.writerow([*keys, "success_per_seed"])
    for r in table:
        writer.writerow([r[k] for k in keys] + [" ".join(f"{s:.4f}" for s in r["success_per_seed"])])
    return buf.getvalue()


def export_curves(study: Path, logs: Path, runs: dict) -> int:
    """Write ``seed<k>_curve.csv`` for every TensorBoard run under ``logs/<label>/tensorboard``."""
    from sb3_irp.zoo.tblogs import find_run_dirs, identify, read_scalars, tag

    written = 0
    for label_dir in sorted(p for p in logs.iterdir() if p.is_dir()):
        for run_dir in find_run_dirs([label_dir / "tensorboard"]):
            meta = identify(run_dir)
            env, seed = meta.get("env"), meta.get("seed")
            if env is None or seed is None:
                continue
            freq = runs.get((label_dir.name, env, int(seed)), {}).get("policy_frequency", 10)
            scalars = read_scalars(run_dir, [tag("rollout", m) for m in METRICS])
            if tag("rollout", "success_rate") not in scalars:
                continue
            steps = scalars[tag("rollout", "success_rate")][0]
            buf = io.StringIO()
            writer = csv.writer(buf)
            writer.writerow(["env_steps", "driving_hours", *METRICS])
            columns = [np.interp(steps, *scalars[tag("rollout", m)]) for m in METRICS]
            for i, step in enumerate(steps):
                writer.writerow([int(step), f"{step / freq / 3600:.4f}", *(f"{c[i]:.4f}" for c in columns)])
            out = study / label_dir.name / env / f"seed{int(seed)}_curve.csv"
            write_text(out, buf.getvalue())
            written += 1
    return written


def label_colors(labels: list[str]) -> dict[str, tuple[float, float, float, float]]:
    """One colour per label, the same in every panel: matplotlib's ``tab10`` for up to 10 labels, ``tab20``
    beyond (repeating after 20), in sorted label order."""
    from matplotlib import colormaps

    names = sorted(set(labels))
    cmap = colormaps["tab10" if len(names) <= 10 else "tab20"]
    return {name: cmap(i % cmap.N) for i, name in enumerate(names)}


def plot_curves(study: Path, path: Path, labels: list[str] | None = None) -> list[str]:
    """Draw the training success curves of ``labels`` (all labels with curves when ``None``) to ``path``, one
    panel per scenario with its legend below it, each label in one colour across the panels; return the labels
    drawn (none: nothing written)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    curves: dict[tuple[str, str], list[tuple[np.ndarray, np.ndarray]]] = defaultdict(list)
    for f in sorted(study.glob("*/*/seed*_curve.csv")):
        label = f.parent.parent.name
        if labels is not None and label not in labels:
            continue
        data = np.genfromtxt(f, delimiter=",", names=True)
        if data.size > 1:
            curves[(label, f.parent.name)].append((data["driving_hours"], data["success_rate"]))
    if not curves:
        return []
    envs = sorted({env for _, env in curves})
    colors = label_colors([label for label, _ in curves])
    most = max(sum(e == env for _, e in curves) for env in envs)
    rows_of_legend = math.ceil(most / 2)
    fig, axes = plt.subplots(1, len(envs), figsize=(5 * len(envs), 3.6 + 0.2 * rows_of_legend), squeeze=False)
    for ax, env in zip(axes[0], envs, strict=True):
        for (label, e), runs in sorted(curves.items()):
            if e != env:
                continue
            end = min(h[-1] for h, _ in runs)
            grid = np.linspace(0, end, 200)
            ys = np.stack([np.interp(grid, h, y) for h, y in runs])
            ax.plot(grid, ys.mean(0), color=colors[label], label=f"{label} ({len(runs)} seeds)")
            ax.fill_between(grid, ys.min(0), ys.max(0), color=colors[label], alpha=0.2)
        ax.set_title(env)
        ax.set_xlabel("driving hours (env steps / policy frequency)")
        ax.set_ylabel("training success rate (last 100 episodes)")
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
        # below the panel, so that many labels never cover the curves
        ax.legend(fontsize=7, ncol=2, loc="upper center", bbox_to_anchor=(0.5, -0.2), frameon=False)
    fig.tight_layout()
    save_figure(fig, path)
    return sorted({label for label, _ in curves})


def scenario_order(envs: set[str]) -> list[str]:
    """``envs`` in the paper's scenario order (1-4, :data:`sb3_irp.registration.ENV_IDS`), unknown ids last."""
    known = list(ENV_IDS)
    return sorted(envs, key=lambda env: (known.index(env) if env in known else len(known), env))


def budget_curves(
    cells: dict[tuple[str, str], dict[int, dict]], runs: dict, labels: list[str]
) -> dict[tuple[str, str], dict[int, dict[int, float]]]:
    """Validation success against budget: for each label of ``labels`` and env, ``{env steps: {seed: success}}``
    over the label's own runs and its checkpoints' evaluations (``<label>@<n>``, ``validation_checkpoints.py``),
    each at the budget its ``runs.tsv`` row records; results without a row are left out."""
    out: dict[tuple[str, str], dict[int, dict[int, float]]] = defaultdict(lambda: defaultdict(dict))
    for (cell_label, env), seeds in cells.items():
        base = cell_label.split("@")[0]
        if base not in labels:
            continue
        for seed, result in seeds.items():
            run = runs.get((cell_label, env, seed))
            if run is not None:
                out[(base, env)][run["n_timesteps"]][seed] = float(result["success_rate"])
    return {key: dict(sorted(steps.items())) for key, steps in sorted(out.items())}


def budget_markdown(curves: dict[tuple[str, str], dict[int, dict[int, float]]]) -> str:
    """Per label and budget, the mean success over seeds per scenario (``(n)``: seeds) and the mean over the
    scenarios where every scenario has a result at that budget."""
    envs = scenario_order({env for _, env in curves})
    labels = sorted({label for label, _ in curves})
    lines = [
        "| label | env steps | " + " | ".join(envs) + " | mean |",
        "| --- | --- | " + " | ".join("---" for _ in envs) + " | --- |",
    ]
    for label in labels:
        budgets = sorted({n for (lab, _), steps in curves.items() if lab == label for n in steps})
        for n in budgets:
            means = [
                float(np.mean(list(curves[(label, env)][n].values()))) if n in curves.get((label, env), {}) else None
                for env in envs
            ]
            cols = [
                "-" if m is None else f"{pct(m)} ({len(curves[(label, env)][n])})" for m, env in zip(means, envs, strict=True)
            ]
            mean = "-" if any(m is None for m in means) else pct(float(np.mean(means)))
            lines.append(f"| {label} | {n:.0e} | " + " | ".join(cols) + f" | {mean} |")
    return "\n".join(lines) + "\n"


def plot_budget(curves: dict[tuple[str, str], dict[int, dict[int, float]]], path: Path) -> None:
    """Draw validation success against env steps, one panel per scenario: per label the mean over seeds
    (line) and each seed's result (dots), each label in one colour across the panels."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    envs = scenario_order({env for _, env in curves})
    colors = label_colors([label for label, _ in curves])
    most = max(n for steps in curves.values() for n in steps)
    fig, axes = plt.subplots(1, len(envs), figsize=(4.5 * len(envs), 3.8), squeeze=False)
    for ax, env in zip(axes[0], envs, strict=True):
        for (label, e), steps in curves.items():
            if e != env:
                continue
            xs = np.array(sorted(steps))
            ax.plot(xs, [np.mean(list(steps[n].values())) for n in xs], "-o", color=colors[label], ms=4,
                    label=f"{label} (max {max(len(v) for v in steps.values())} seeds)")  # fmt: skip
            for n in xs:
                ax.plot([n] * len(steps[n]), list(steps[n].values()), ".", color=colors[label], alpha=0.35)
        ax.set_title(env)
        ax.set_xlim(0, 1.05 * most)  # one x range in every panel
        ax.set_xlabel("env steps (training budget)")
        ax.set_ylabel("validation success rate")
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    save_figure(fig, path)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("study", type=Path)
    parser.add_argument("--export-curves", type=Path, default=None, metavar="LOGS")
    parser.add_argument(
        "--figure",
        nargs="+",
        action="append",
        default=[],
        metavar=("NAME", "LABEL"),
        help="also draw <study>/NAME.png with the curves of the given labels only (repeatable)",
    )
    parser.add_argument(
        "--budget",
        nargs="+",
        action="append",
        default=[],
        metavar=("NAME", "LABEL"),
        help="also draw <study>/NAME.png and print a table of validation success against budget for the given "
        "labels, from their runs and their checkpoints' evaluations <label>@<n> (repeatable)",
    )
    parser.add_argument(
        "--pair",
        nargs=2,
        action="append",
        default=[],
        metavar=("A", "B"),
        help="also print the paired gain of label A over label B per scenario on their common seeds (repeatable)",
    )
    args = parser.parse_args(argv)
    if not args.study.is_dir():
        print(f"validation_table: no such folder: {args.study}", file=sys.stderr)
        return 2
    runs = read_runs(args.study)
    if args.export_curves is not None:
        if not args.export_curves.is_dir():
            print(f"validation_table: no such log folder: {args.export_curves}", file=sys.stderr)
            return 2
        print(f"exported {export_curves(args.study, args.export_curves, runs)} curves")
    cells = load_cells(args.study)
    table = rows(cells, runs)
    if not table:
        print(f"validation_table: no seed<k>.json under {args.study}/<label>/<env>/", file=sys.stderr)
        return 2
    write_text(args.study / "table.md", markdown(table))
    write_text(args.study / "table.csv", csv_text(table))
    known = {r["label"] for r in table}
    for flag, specs in (("--figure", args.figure), ("--budget", args.budget)):
        for name, *labels in specs:
            unknown = sorted(set(labels) - known)
            if not labels or unknown:
                print(f"validation_table: {flag} {name} needs labels of {args.study}, unknown: {unknown}", file=sys.stderr)
                return 2
    for a, b in args.pair:
        if not {a, b} <= known:
            print(f"validation_table: --pair {a} {b}: unknown labels {sorted({a, b} - known)}", file=sys.stderr)
            return 2
    drew = plot_curves(args.study, args.study / "curves.png")
    figures = [f"{name}.png" for name, *labels in args.figure if plot_curves(args.study, args.study / f"{name}.png", labels)]
    print(markdown(table))
    for a, b in args.pair:
        print(pairs_markdown(a, b, paired_gains(cells, a, b)))
    for name, *labels in args.budget:
        curves = budget_curves(cells, runs, labels)
        plot_budget(curves, args.study / f"{name}.png")
        figures.append(f"{name}.png")
        print(budget_markdown(curves))
    print(f"wrote {args.study / 'table.md'}, table.csv" + (", curves.png" if drew else " (no curves)"), *figures, sep=", ")
    return 0


if __name__ == "__main__":
    sys.exit(main())
