"""Held-out success against training steps: evaluate a run's checkpoints on the same seeded episodes.

    python scripts/eval_checkpoints.py "irp 0.5 s=runs/s2_2e5/irp/irp-traffic-v0_1" \\
        "rp=runs/s2_2e5_rp/rp/irp-traffic-v0_1" --every 50000 -n 50 --seed 1000 \\
        -o results/archive/scenario2/budget/checkpoints.json --plot results/archive/scenario2/budget/checkpoints.png

Each positional argument is a zoo run folder (the one with ``rl_model_<steps>_steps.zip``, written by
``python -m sb3_irp.train --save-freq N``), optionally as ``LABEL=PATH``. Every checkpoint whose step
count is a multiple of ``--every`` (or is listed in ``--steps``) is evaluated with
``python -m sb3_irp.evaluate`` (deterministic policy, episode ``i`` reset with seed ``--seed + i``, the
env built with the run's training kwargs), so that all checkpoints and runs see the same episodes.

The TensorBoard ``eval/`` curves of a run use 10 episodes on the callback's own seeds; this gives the
held-out numbers (``--episodes`` of them) at chosen budgets, with a 95 % Wilson interval on each rate.
The output JSON is rewritten after every checkpoint and read back on the next call: an interrupted call
resumes, and adding a run or a budget evaluates only what is new. Earlier entries of a run given again
are kept (also budgets not asked for this time) when their episodes, seed and checkpoint file match, and
runs of earlier calls that are not given again stay in the file. Another ``--episodes`` or ``--seed``
starts a new file. ``--plot`` draws success, collision and off-road rate against steps.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import re
import sys
import tempfile
from pathlib import Path
from typing import Any

from sb3_irp.common.io import write_text
from sb3_irp.evaluate import wilson  # noqa: F401  (re-exported: the one Wilson interval)

CHECKPOINT = re.compile(r"rl_model_(\d+)_steps\.zip")
RATES = ("success_rate", "collision_rate", "offroad_rate", "timeout_rate", "off_lane_at_goal_rate")


def checkpoints(run_dir: Path) -> dict[int, Path]:
    """``{steps: path}`` of the checkpoints in a run folder (``rl_model_<steps>_steps.zip``)."""
    found = {}
    for path in run_dir.glob("rl_model_*_steps.zip"):
        match = CHECKPOINT.fullmatch(path.name)
        if match:
            found[int(match.group(1))] = path
    return dict(sorted(found.items()))


def select(available: dict[int, Path], every: int | None, steps: list[int] | None) -> dict[int, Path]:
    """The checkpoints to evaluate: those at multiples of ``every`` and/or at ``steps``."""
    wanted = {s: p for s, p in available.items() if (every and s % every == 0) or (steps and s in steps)}
    missing = sorted(set(steps or []) - set(available))
    if missing:
        raise SystemExit(f"no checkpoint at {missing} steps (have {sorted(available)})")
    return wanted


def evaluate_checkpoint(path: Path, episodes: int, seed: int) -> dict[str, Any]:
    """Rates of one checkpoint over ``episodes`` seeded episodes (``sb3_irp.evaluate``), with intervals."""
    from sb3_irp.evaluate import evaluate

    with tempfile.TemporaryDirectory() as tmp, contextlib.redirect_stdout(io.StringIO()):
        argv = ["--model", str(path), "-n", str(episodes), "--seed", str(seed), "-o", str(Path(tmp) / "e.json")]
        summary = evaluate([*argv, "--no-progress"])
    out: dict[str, Any] = {"model": str(path), "algo": summary["algo"], "env": summary["env"]}
    for rate in RATES:
        value = float(summary[rate])
        out[rate] = value
        out[rate.replace("_rate", "_ci")] = wilson(round(value * episodes), episodes)
    out["avg_reward_per_step"] = float(summary["avg_reward_per_step"])
    return out


def parse_run(text: str) -> tuple[str, Path]:
    """``(label, folder)`` of ``LABEL=PATH`` or ``PATH`` (label: the folder's path)."""
    from sb3_irp.zoo.tblogs import parse_root

    label, path = parse_root(text)
    if not path.is_dir():
        raise SystemExit(f"{path} is not a run folder")
    return (label or str(path)), path


def load_previous(output: Path, episodes: int, seed: int) -> dict[str, dict[str, dict[str, Any]]]:
    """The entries of an earlier call with the same episodes and seed (others are evaluated anew)."""
    if not output.is_file():
        return {}
    data = json.loads(output.read_text())
    if data.get("episodes") != episodes or data.get("seed") != seed:
        return {}
    return data.get("runs", {})


def plot(runs: dict[str, dict[str, dict[str, Any]]], path: str, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    columns = (("success_rate", "success"), ("collision_rate", "collision"), ("offroad_rate", "off-road"))
    fig, axes = plt.subplots(1, len(columns), figsize=(4.2 * len(columns), 3.4), sharex=True)
    for label, entries in runs.items():
        steps = sorted(entries, key=int)
        x = [int(s) for s in steps]
        for ax, (rate, name) in zip(axes, columns):
            y = [entries[s][rate] for s in steps]
            lo = [entries[s][rate.replace("_rate", "_ci")][0] for s in steps]
            hi = [entries[s][rate.replace("_rate", "_ci")][1] for s in steps]
            (line,) = ax.plot(x, y, marker="o", ms=3, lw=1.4, label=label)
            ax.fill_between(x, lo, hi, color=line.get_color(), alpha=0.15, lw=0)
            ax.set_title(name)
            ax.set_ylim(-0.02, 1.02)
            ax.set_xlabel("environment steps (thousands)")
            ax.xaxis.set_major_formatter(lambda v, _pos: f"{v / 1000:g}")
            ax.grid(alpha=0.3)
    axes[0].set_ylabel("rate (band: 95 % Wilson)")
    axes[0].legend(fontsize=8, loc="best")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", nargs="+", help="zoo run folders with rl_model_<steps>_steps.zip, or LABEL=PATH")
    p.add_argument("--every", type=int, default=None, help="evaluate the checkpoints at multiples of this many steps")
    p.add_argument("--steps", type=int, nargs="+", default=None, help="evaluate the checkpoints at these step counts")
    p.add_argument("-n", "--episodes", type=int, default=50, help="held-out episodes per checkpoint (default: 50)")
    p.add_argument("--seed", type=int, default=20_000, help="episode i is reset with seed+i (default: 20000, validation)")
    p.add_argument("-o", "--output", required=True, help="JSON path (read back to resume)")
    p.add_argument("--plot", default=None, help="PNG of the rates against steps")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = p.parse_args(argv)
    if args.every is None and args.steps is None:
        p.error("pass --every N and/or --steps S [S ...]")
    if args.every is not None and args.every < 1:
        p.error("--every must be a positive number of steps")
    if args.episodes < 1:
        p.error("--episodes must be at least 1")

    from tqdm.auto import tqdm

    output = Path(args.output)
    previous = load_previous(output, args.episodes, args.seed)
    todo: list[tuple[str, int, Path]] = []
    runs: dict[str, dict[str, dict[str, Any]]] = {}
    given: set[str] = set()
    for text in args.runs:
        label, folder = parse_run(text)
        if label in given:
            raise SystemExit(f"two runs are labelled {label!r}: give them distinct LABEL=PATH names")
        available = checkpoints(folder)
        if not available:
            raise SystemExit(f"{folder} has no rl_model_<steps>_steps.zip (train with --save-freq)")
        chosen = select(available, args.every, args.steps)
        if not chosen:
            raise SystemExit(f"{folder}: no checkpoint at a multiple of --every {args.every} (have {sorted(available)})")
        given.add(label)
        # earlier entries of this run are kept, also budgets not asked for this time
        runs[label] = {
            steps: entry
            for steps, entry in previous.get(label, {}).items()
            if (path := available.get(int(steps))) is not None and Path(entry["model"]).resolve() == path.resolve()
        }
        todo += [(label, steps, path) for steps, path in chosen.items() if str(steps) not in runs[label]]
    # runs of earlier calls not given this time stay in the file (and in the table and plot)
    runs.update({label: entries for label, entries in previous.items() if label not in given})

    def save() -> None:
        output.parent.mkdir(parents=True, exist_ok=True)
        data = {"episodes": args.episodes, "seed": args.seed, "deterministic": True, "runs": runs}
        write_text(output, json.dumps(data, indent=2))

    for label, steps, path in tqdm(todo, desc="checkpoints", unit="ckpt", disable=args.no_progress):
        runs[label][str(steps)] = evaluate_checkpoint(path, args.episodes, args.seed)
        save()  # nothing lost on interruption
    save()

    print(f"{args.episodes} held-out episodes per checkpoint (seeds {args.seed}..{args.seed + args.episodes - 1})")
    print(f"{'run':<28} {'steps':>8} {'success':>8} {'collision':>10} {'off-road':>9} {'time-out':>9}")
    for label, entries in runs.items():
        for steps in sorted(entries, key=int):
            e = entries[steps]
            rates = [f"{100 * e[r]:.0f}%" for r in RATES[:4]]
            print(f"{label:<28} {int(steps):>8} {rates[0]:>8} {rates[1]:>10} {rates[2]:>9} {rates[3]:>9}")
    print(f"results: {output}")
    if args.plot:
        envs = sorted({e["env"] for entries in runs.values() for e in entries.values()})
        plot(runs, args.plot, f"{', '.join(envs)}: {args.episodes} held-out episodes per checkpoint")
        print(f"plot: {args.plot}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
