"""``python -m sb3_irp.zoo.quickstart``: a pretrained IRP+UP agent in traffic, then a short training run.

First, the first pretrained model the repository ships among :data:`PRETRAINED` (``results/models/``, see
its README: the campaign's IRP+UP in traffic once it exists, else on scenario 1) is evaluated
on a few validation episodes (seeds from 20000) and a GIF of the first one it succeeds in is written: the
product working. Then the training demo:
Runs ``python -m sb3_irp.train --algo irp_up --env irp-obstacles-v0`` with ``zoo_configs/irp_up.yml`` and a
small budget (``-n``, default 5000 steps, with ``learning_starts`` 1000 and ``batch_size`` 64 instead of the
configs' 1000 / 128 so that it fits in a few minutes on 2 CPU cores), a progress bar and two small
evaluations; then ``python -m sb3_irp.evaluate`` on a few seeded episodes with a GIF of the first one, and the
training curves (reward, collision and success rate of the training episodes) as a PNG next to the
model. Prints where the model, the TensorBoard logs, the GIF and the curves are. Extra arguments go to ``sb3_irp.train``
(e.g. ``-- --seed 3``). The budget is far too small to learn the task: it shows the pipeline.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from pathlib import Path

ALGO = "irp_up"
ENV = "irp-obstacles-v0"
MODELS = Path(__file__).resolve().parents[2] / "results" / "models"  # next to the package in a source checkout
#: the shipped models the demo looks for, in order: the campaign's seed-0 IRP+UP in traffic, then on scenario 1,
#: then the method study's RP run of scenario 1
PRETRAINED = (
    MODELS / "irp_up-irp-traffic-v0.zip",
    MODELS / "irp_up-irp-obstacles-v0.zip",
    MODELS / "rp-irp-obstacles-v0.zip",
)


def show_pretrained(model: Path, out_dir: Path, tries: int = 10) -> dict | None:
    """Evaluate ``model`` on ``tries`` validation episodes and GIF the first success (else the first episode).

    Returns the evaluation summary with the GIF's path under ``"gif"``, or None if ``model`` does not exist.
    """
    from sb3_irp import evaluate

    if not model.is_file():
        print(f"No pretrained model at {model}: skipping the pretrained demo.")
        return None
    out_dir.mkdir(parents=True, exist_ok=True)
    print(f"Evaluating the pretrained model {model} on {tries} validation episodes")
    summary = evaluate.evaluate(
        ["--model", str(model), "-n", str(tries), "--no-progress", "-o", str(out_dir / "pretrained_eval.json")]
    )
    episodes = summary["per_episode"]
    shown = next((e for e in episodes if e["is_success"]), episodes[0])
    gif = out_dir / "pretrained.gif"
    evaluate.evaluate(
        ["--model", str(model), "-n", "1", "--seed", str(shown["seed"]), "--no-progress", "--gif", str(gif),
         "--gif-stride", "2", "-o", str(out_dir / "pretrained_gif_episode.json")]
    )  # fmt: skip
    return {**summary, "gif": str(gif), "gif_outcome": shown["outcome"]}


def main(argv: Sequence[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m sb3_irp.zoo.quickstart", description=__doc__.splitlines()[0])
    p.add_argument("-n", "--n-timesteps", type=int, default=5000, help="training steps (default: 5000)")
    p.add_argument("-f", "--log-folder", default="logs", help="rl_zoo3 log folder (default: logs)")
    p.add_argument("--seed", type=int, default=0, help="training seed (default: 0)")
    p.add_argument("--episodes", type=int, default=5, help="evaluation episodes after training (default: 5)")
    p.add_argument("--pretrained", type=Path, default=None, help="pretrained model shown first (default: PRETRAINED)")
    p.add_argument("train_args", nargs=argparse.REMAINDER, help="extra sb3_irp.train arguments after --")
    args = p.parse_args(argv)
    extra = [a for a in args.train_args if a != "--"]

    from huggingface_sb3 import EnvironmentName
    from rl_zoo3.utils import get_latest_run_id

    from sb3_irp import evaluate, train
    from sb3_irp.zoo.cli import one_line_errors

    shipped = args.pretrained or next((m for m in PRETRAINED if m.is_file()), PRETRAINED[0])
    pretrained = show_pretrained(shipped, Path(args.log_folder) / "pretrained")

    learning_starts = min(1000, max(args.n_timesteps // 5, 1))
    train_argv = [
        "--algo", ALGO,
        "--env", ENV,
        "-n", str(args.n_timesteps),
        "--seed", str(args.seed),
        "-f", args.log_folder,
        "--eval-freq", str(max(args.n_timesteps // 2, 1)),
        "--eval-episodes", "3",
        "--verbose", "0",
        "-P",
        "-params", f"learning_starts:{learning_starts}", "batch_size:64",
        *extra,
    ]  # fmt: skip
    print(f"Training {ALGO} on {ENV} for {args.n_timesteps} steps: python -m sb3_irp.train {' '.join(train_argv)}")
    start = time.time()
    train.main(train_argv)
    trained = time.time() - start

    log_path = Path(args.log_folder) / ALGO
    run_dir = log_path / f"{ENV}_{get_latest_run_id(str(log_path), EnvironmentName(ENV))}"
    model = run_dir / f"{ENV}.zip"
    gif = run_dir / f"{ALGO}-{ENV}.gif"
    print(f"Evaluating {model} on {args.episodes} seeded episodes")
    with one_line_errors("sb3_irp.zoo.quickstart"):
        summary = evaluate.evaluate(["--model", str(model), "-n", str(args.episodes), "--gif", str(gif), "--gif-stride", "2"])
    tb = Path(args.log_folder) / "tensorboard" / ENV
    from sb3_irp.zoo import plot_curves

    curves = run_dir / "curves.png"
    print(f"Plotting the training curves of {tb}")
    if plot_curves.main([str(tb), "-o", str(curves), "--algos", ALGO]) != 0:
        curves = None  # too short a run for a finished episode: said on stderr
    print()
    print(f"Done in {time.time() - start:.0f} s (training {trained:.0f} s).")
    if pretrained is not None:
        print(
            f"  pretrained:  {pretrained['gif']}   (GIF of the pretrained {pretrained['algo']} agent on {pretrained['env']},"
            f" outcome {pretrained['gif_outcome']};"
            f" success {pretrained['success_rate']:.0%} on {pretrained['episodes']} validation episodes)"
        )
    print("  demo run (too short to learn the task; it shows the pipeline):")
    print(f"  model:       {model}   (the demo's trained agent)")
    print(f"  TensorBoard: {tb}   (tensorboard --logdir {Path(args.log_folder) / 'tensorboard'})")
    print(f"  GIF:         {gif}   (the demo agent's first evaluation episode)")
    print(f"  curves:      {curves if curves else '(no finished training episode to plot)'}   (training curves)")
    print(f"  evaluation:  {summary['output']}   (outcome rates with intervals, per episode)")
    sys.stdout.flush()


if __name__ == "__main__":
    main()
