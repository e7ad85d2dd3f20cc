"""Evaluate the intermediate checkpoints of a method-study label's runs on the validation episodes.

    scripts/validation_run.sh period irpup6e4 irp_up irp-traffic-v0 100 60000 --save-freq 30000
    python scripts/validation_checkpoints.py results/validation/period irpup6e4 --logs logs/validation/period

For every run of ``LABEL`` in ``<study>/runs.tsv`` (one row per env and seed, written by
``scripts/validation_run.sh``), the training log ``<logs>/<LABEL>/<env>_seed<k>.log`` names the run folder
(rl_zoo3's ``Log path:``), where ``--save-freq N`` made rl_zoo3 save ``rl_model_<n>_steps.zip`` every ``N``
env steps. Each checkpoint below the run's budget is evaluated with ``sb3_irp.evaluate`` on the same
episodes as the final model (``--episodes``, default 30, seeded from 20000) into
``<study>/<LABEL>@<n>/<env>/seed<k>.json``, and ``runs.tsv`` gets a row for ``<LABEL>@<n>``: budget ``n``,
training seconds ``nan`` (the share of the run's time is not measured), the command of the checkpoint's
evaluation followed by the run's training command. ``validation_table.py`` then lists ``<LABEL>@<n>``
beside ``<LABEL>``: success against budget on the same seeds and episodes from one training run per seed
(up to step ``n`` a run with a larger budget is the same run as one with budget ``n``, as long as its
replay buffer has not filled). Checkpoints already
evaluated are skipped; a run without checkpoints is reported and skipped.
"""

from __future__ import annotations

import argparse
import re
import sys
from collections.abc import Callable, Sequence
from datetime import UTC, datetime
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from eval_checkpoints import checkpoints as run_checkpoints  # noqa: E402  (the sibling script's checkpoint finder)
from validation_table import read_runs  # noqa: E402  (the one runs.tsv reader)


def label_runs(study: Path, label: str) -> list[tuple[str, str, int, int, str]]:
    """``(commit, env, seed, budget, training command)`` of every ``runs.tsv`` row of ``label`` (the last row per
    env and seed)."""
    path = study / "runs.tsv"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file (run scripts/validation_run.sh first)")
    runs = read_runs(study)
    return [
        (r["commit"], env, seed, r["n_timesteps"], r["command"])
        for (row_label, env, seed), r in sorted(runs.items())
        if row_label == label
    ]


def run_folder(logs: Path, label: str, env: str, seed: int) -> Path | None:
    """The run folder that the training log of ``(label, env, seed)`` names (``Log path:``), or ``None``."""
    log = logs / label / f"{env}_seed{seed}.log"
    if not log.is_file():
        return None
    paths = re.findall(r"^Log path: (.+)$", log.read_text(), flags=re.M)
    return Path(paths[-1]) if paths else None


def checkpoints(folder: Path, budget: int) -> list[tuple[int, Path]]:
    """``(steps, path)`` of the checkpoints in ``folder`` below ``budget`` env steps, in step order."""
    return [(n, p) for n, p in run_checkpoints(folder).items() if n < budget]


def evaluate_checkpoints(
    study: Path,
    label: str,
    logs: Path,
    episodes: int = 30,
    evaluate: Callable[[list[str]], object] | None = None,
) -> list[Path]:
    """Evaluate every checkpoint of ``label``'s runs not yet evaluated (see the module docstring); the JSONs written."""
    if evaluate is None:
        from sb3_irp.evaluate import main as evaluate
    written = []
    for commit, env, seed, budget, train_command in label_runs(study, label):
        folder = run_folder(logs, label, env, seed)
        found = checkpoints(folder, budget) if folder is not None and folder.is_dir() else []
        if not found:
            print(f"{label} {env} seed {seed}: no checkpoints below {budget} steps (train with --save-freq)", file=sys.stderr)
            continue
        for steps, path in found:
            out = study / f"{label}@{steps}" / env / f"seed{seed}.json"
            if out.is_file():
                continue
            argv = ["--model", str(path), "-n", str(episodes), "--seed", "20000", "--no-progress", "-o", str(out)]
            evaluate(argv)
            if not out.is_file():
                raise RuntimeError(f"sb3_irp.evaluate wrote no {out}")
            when = datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
            command = f"python -m sb3_irp.evaluate {' '.join(argv)}  # the checkpoint at {steps} steps of: {train_command}"
            with (study / "runs.tsv").open("a") as f:
                f.write(f"{when}\t{commit}\t{label}@{steps}\t{env}\t{seed}\t{steps}\tnan\t{command}\n")
            print(f"{label}@{steps} {env} seed {seed}: {out}")
            written.append(out)
    return written


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("study", type=Path)
    parser.add_argument("label")
    parser.add_argument("--logs", type=Path, required=True, help="the study's training logs (logs/validation/<study>)")
    parser.add_argument("--episodes", type=int, default=30, help="validation episodes per checkpoint (default: 30)")
    args = parser.parse_args(argv)
    if args.episodes < 1:
        parser.error("--episodes must be at least 1")
    try:
        evaluate_checkpoints(args.study, args.label, args.logs, args.episodes)
    except (FileNotFoundError, RuntimeError) as err:
        print(f"validation_checkpoints: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
