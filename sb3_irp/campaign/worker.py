"""One cell in one process: train through ``sb3_irp.train``, evaluate through ``sb3_irp.evaluate``, read the curve.

:func:`run_cell` calls the two commands' ``main(argv)`` in this process, exactly as ``python -m sb3_irp.train``
and ``python -m sb3_irp.evaluate`` would run them, with the cell's run folder (``-f``, ``-tb``) in a scratch
folder and their output in ``<scratch>/log.txt``. It returns the result (the evaluation JSON, the learning
curve, the durations); the caller writes the files, so the same function serves the local pool and Ray.
A thread reports the training's environment steps (the sum of the episode lengths in the run's
``*.monitor.csv``, which SB3's ``Monitor`` flushes after every episode) to a progress sink every few seconds.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import socket
import threading
import time
import zipfile
from pathlib import Path
from typing import Any, Protocol

from sb3_irp.campaign.cells import CURVE_COLUMNS, TRAIN_FLAGS, canonical_json
from sb3_irp.common.io import write_text

#: the rollout scalars of the learning curve (EpisodeMetricsCallback), in the order of ``CURVE_COLUMNS[1:]``
CURVE_TAGS = ("rollout/avg_reward_per_step", "rollout/collision_rate", "rollout/success_rate", "rollout/metrics_episodes")
PROGRESS_PERIOD_S = 2.0


class CellError(RuntimeError):
    """A cell that could not be trained or evaluated (the message is the commands' one-line error)."""


class ProgressSink(Protocol):
    def report(self, progress: dict[str, Any]) -> None: ...


class FileProgress:
    """Progress written atomically to a JSON file (local workers; the parent and ``status`` read it)."""

    def __init__(self, path: str | os.PathLike):
        self.path = str(path)

    def report(self, progress: dict[str, Any]) -> None:
        Path(self.path).parent.mkdir(parents=True, exist_ok=True)
        write_text(self.path, json.dumps(progress))


def monitor_steps(folder: Path) -> int:
    """Environment steps of the finished episodes logged in the ``*.monitor.csv`` files under ``folder``."""
    total = 0
    for path in Path(folder).rglob("*.monitor.csv"):
        try:
            lines = path.read_text(encoding="utf-8").splitlines()[2:]  # '#{json}', 'r,l,t'
        except OSError:
            continue
        for line in lines:
            parts = line.split(",")
            if len(parts) >= 2:
                with contextlib.suppress(ValueError):
                    total += int(float(parts[1]))
    return total


class _Reporter(threading.Thread):
    def __init__(self, sink: ProgressSink | None, scratch: Path, info: dict[str, Any]):
        super().__init__(daemon=True)
        self.sink, self.scratch, self.info = sink, scratch, dict(info)
        self.phase = "train"
        self.stop = threading.Event()

    def send(self) -> None:
        if self.sink is None:
            return
        steps = monitor_steps(self.scratch / "logs")
        with contextlib.suppress(Exception):  # progress is best effort
            self.sink.report({**self.info, "steps": steps, "phase": self.phase, "time": time.time()})

    def run(self) -> None:
        while not self.stop.wait(PROGRESS_PERIOD_S):
            self.send()


def saved_num_timesteps(model_zip: Path) -> int | None:
    """``num_timesteps`` recorded in an SB3 model zip (its ``data`` JSON), None when absent."""
    try:
        with zipfile.ZipFile(model_zip) as z:
            return int(json.loads(z.read("data").decode("utf-8"))["num_timesteps"])
    except (OSError, KeyError, ValueError, zipfile.BadZipFile):
        return None


def _last_line(log: Path) -> str:
    try:
        lines = [line for line in log.read_text(encoding="utf-8", errors="replace").splitlines() if line.strip()]
    except OSError:
        return ""
    errors = [line for line in lines if ": error: " in line]
    return (errors or lines or [""])[-1].strip()


def _call(main: Any, argv: list[str], log: Path, what: str) -> None:
    """``main(argv)``; a non-zero ``SystemExit`` (the commands' one-line errors) becomes :class:`CellError`."""
    try:
        main(argv)
    except SystemExit as exc:
        if exc.code not in (None, 0):
            raise CellError(f"{what} failed (exit status {exc.code}): {_last_line(log)}") from None


def read_curve(tensorboard: Path) -> dict[str, list[float]]:
    """The learning curve of the (one) TensorBoard run under ``tensorboard``: columns of :data:`CURVE_COLUMNS`
    at the steps where ``rollout/success_rate`` was logged (NaN where another tag is missing)."""
    from sb3_irp.zoo.tblogs import find_run_dirs, read_scalars

    runs = find_run_dirs([tensorboard]) if tensorboard.is_dir() else []
    out: dict[str, list[float]] = {c: [] for c in CURVE_COLUMNS}
    if not runs:
        return out
    scalars = read_scalars(runs[-1], list(CURVE_TAGS))
    steps, _ = scalars.get("rollout/success_rate", ([], []))
    lookup = {t: dict(zip(*(a.tolist() for a in scalars[t]))) for t in CURVE_TAGS if t in scalars}
    for step in list(steps):
        out["env_steps"].append(int(step))
        for tag, column in zip(CURVE_TAGS, CURVE_COLUMNS[1:]):
            out[column].append(float(lookup.get(tag, {}).get(int(step), float("nan"))))
    return out


def train_argv(definition: dict[str, Any], scratch: Path) -> list[str]:
    from sb3_irp.zoo.cli import dict_flag

    argv = ["--algo", definition["algo"], "--env", definition["env"], "--seed", str(definition["seed"]),
            "-n", str(definition["n_timesteps"]), "-f", str(scratch / "logs"), "-tb", str(scratch / "tensorboard"),
            *TRAIN_FLAGS]  # fmt: skip
    if definition["params"]:
        argv += dict_flag("-params", definition["params"])
    if definition["env_kwargs"]:
        argv += dict_flag("--env-kwargs", definition["env_kwargs"])
    return argv


def evaluate_argv(definition: dict[str, Any], output: Path, model: Path | None) -> list[str]:
    from sb3_irp.zoo.cli import dict_flag

    evaluation = definition["evaluation"]
    argv = ["-n", str(evaluation["episodes"]), "--seed", str(evaluation["seed"]), "-o", str(output), "--no-progress"]
    if model is None:
        argv = ["--policy", definition["policy"], "--env", definition["env"], *argv]
        if definition["env_kwargs"]:
            argv += dict_flag("--env-kwargs", definition["env_kwargs"])
    else:
        argv = ["--model", str(model), *argv]
    return argv


def run_cell(
    definition: dict[str, Any], scratch: str, progress: ProgressSink | None = None, keep_model: bool = False
) -> dict[str, Any]:
    """Train (for a trained method) and evaluate one cell in this process; return its result.

    ``scratch`` is emptied first (a re-run starts from nothing). The result holds ``evaluation`` (the JSON of
    ``sb3_irp.evaluate``), ``curve`` (columns of :data:`CURVE_COLUMNS`; empty for a reference policy),
    ``train_s``, ``evaluate_s``, ``duration_s`` (seconds, wall clock) and ``host``; with ``keep_model`` (a
    trained cell) also ``model_zip``, the saved model's bytes, for the caller to write where the campaign
    keeps it (a Ray node's scratch folder is removed). Raises :class:`CellError`.
    """
    import torch

    from sb3_irp import evaluate, train

    torch.set_num_threads(1)
    start = time.time()
    root = Path(scratch)
    shutil.rmtree(root, ignore_errors=True)
    root.mkdir(parents=True)
    log = root / "log.txt"
    info = {"cell": f"{definition['method']}/{definition['env']}", "seed": definition.get("seed"),
            "total": definition.get("n_timesteps", 0), "pid": os.getpid(), "host": socket.gethostname(),
            "started": start}  # fmt: skip
    reporter = _Reporter(progress, root, info)
    reporter.send()
    reporter.start()
    train_s = 0.0
    try:
        with open(log, "w", encoding="utf-8") as f, contextlib.redirect_stdout(f), contextlib.redirect_stderr(f):
            model = None
            if definition["kind"] == "train":
                write_text(root / "train_argv.json", canonical_json(train_argv(definition, root)))
                _call(train.main, train_argv(definition, root), log, "sb3_irp.train")
                train_s = time.time() - start
                env = definition["env"]
                model = root / "logs" / definition["algo"] / f"{env}_1" / f"{env}.zip"
                if not model.is_file():
                    raise CellError(f"sb3_irp.train wrote no model {model}: {_last_line(log)}")
                done = saved_num_timesteps(model)
                if done is None or done < definition["n_timesteps"]:
                    raise CellError(f"training stopped at {done} of {definition['n_timesteps']} steps: {_last_line(log)}")
            reporter.phase = "evaluate"
            reporter.send()
            eval_start = time.time()
            _call(evaluate.main, evaluate_argv(definition, root / "eval.json", model), log, "sb3_irp.evaluate")
            evaluate_s = time.time() - eval_start
        evaluation = json.loads((root / "eval.json").read_text(encoding="utf-8"))
        curve = read_curve(root / "tensorboard") if model is not None else {c: [] for c in CURVE_COLUMNS}
        model_zip = model.read_bytes() if keep_model and model is not None else None
    finally:
        reporter.stop.set()
    result = {"evaluation": evaluation, "curve": curve, "train_s": train_s, "evaluate_s": evaluate_s,
              "duration_s": time.time() - start, "host": socket.gethostname()}  # fmt: skip
    if model_zip is not None:
        result["model_zip"] = model_zip
    return result


def pool_initializer() -> None:
    """Each local worker: one torch thread, and Ctrl-C is the parent's (it terminates the pool): rl_zoo3 would
    otherwise catch the ``KeyboardInterrupt``, save the half-trained model and let the cell look finished."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import torch

    torch.set_num_threads(1)


def pool_task(definition: dict[str, Any], scratch: str, progress_file: str, keep_model: bool = False) -> dict[str, Any]:
    """The local pool's task: :func:`run_cell` with a file progress sink; a failure comes back as ``{"error": ...}``."""
    try:
        return run_cell(definition, scratch, FileProgress(progress_file), keep_model)
    except CellError as exc:
        return {"error": str(exc)}
    except Exception as exc:  # anything else: one line, the cell is marked failed and the campaign goes on
        return {"error": f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"}
