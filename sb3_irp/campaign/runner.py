"""Running the missing cells of a campaign: a local spawn-context process pool, or Ray tasks.

Each cell runs in a fresh process (``maxtasksperchild=1`` locally, ``max_calls=1`` on Ray) with one torch
thread: no state of one run (rl_zoo3's globals, a 2e5-transition replay buffer) leaks into the next. The
parent writes each result when its cell returns: the learning-curve CSV, then the result JSON (the "done"
marker), both through :func:`sb3_irp.common.io.atomic_write`, so a killed run never leaves half a result.
Ctrl-C terminates the pool (or cancels the Ray tasks) and says how many cells are done; the interrupted cells
run again next time.

``max_hours``: a cell starts only if its estimated duration fits in the time left: the mean measured duration
of the finished cells of the same method, else of all finished cells of the same kind (trained / reference
policy); while no cell of its kind has finished, at most one per worker starts.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sb3_irp.campaign.cells import (
    CORRUPT,
    DONE,
    STALE,
    Cell,
    cell_state,
    curve_csv,
    curve_path,
    expand_cells,
    failed_path,
    progress_path,
    read_json,
    result_path,
    scratch_dir,
)
from sb3_irp.campaign.spec import Campaign
from sb3_irp.common.io import atomic_write, relative_inside, write_text
from sb3_irp.common.saving import without_run_folder

#: a progress file not refreshed for this long belongs to a cell that is no longer running
PROGRESS_STALE_S = 60.0
#: ``OUT/grids/``: one grid file per campaign file written into ``OUT``
GRIDS = "grids"


#: tracked paths whose changes do not change how a cell trains or is evaluated: a ``-dirty`` commit means code
#: or configuration, not the results that the runner and other runs write while a campaign goes on
RESULTS_PATHSPEC = ":(top,exclude)results"


def git_commit(root: Path | None = None) -> str:
    """``git rev-parse HEAD`` of the checkout holding this package (or ``root``), ``-dirty`` when a tracked file
    outside ``results/`` differs from ``HEAD``; ``"unknown"`` outside a git checkout.

    ``results/`` is left out of the check: the runner itself rewrites ``results/campaign/grids/`` and other
    runs append to ``results/``, none of which changes the code a cell runs."""
    root = Path(__file__).resolve().parent.parent.parent if root is None else Path(root)
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, timeout=10)
        if head.returncode != 0:
            return "unknown"
        diff = ["git", "diff", "--quiet", "HEAD", "--", ":(top)", RESULTS_PATHSPEC]
        dirty = subprocess.run(diff, cwd=root, capture_output=True, timeout=10).returncode
        return head.stdout.strip() + ("-dirty" if dirty == 1 else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


# ------------------------------------------------------------------------------------------- estimates
def durations_by_method(results: list[dict[str, Any]]) -> dict[str, list[float]]:
    out: dict[str, list[float]] = {}
    for result in results:
        out.setdefault(result["cell"]["method"], []).append(float(result["duration_s"]))
    return out


def estimate_s(cell: Cell, durations: dict[str, list[float]], kinds: dict[str, str]) -> float | None:
    """Seconds the cell is expected to take: its method's mean measured duration, else the mean over the
    finished cells of the same kind; None without any measurement."""
    own = durations.get(cell.method)
    if own:
        return sum(own) / len(own)
    same = [d for m, ds in durations.items() if kinds.get(m) == cell.definition["kind"] for d in ds]
    return sum(same) / len(same) if same else None


def write_campaign_info(campaign: Campaign, cells: list[Cell]) -> None:
    """``OUT/grids/<campaign file stem>.json`` (the grid, for the table script on a partial campaign) and
    ``OUT/.gitignore``.

    One grid file per campaign file: campaigns that share an output folder (``reference.yml`` holds rows of
    ``paper.yml``) each keep their own grid, and the table expects the union of them."""
    out = campaign.output
    info = {
        "campaign": str(campaign.path),
        "methods": {m.name: ({"algo": m.algo} if m.trained else {"policy": m.policy}) for m in campaign.methods},
        "scenarios": list(campaign.scenarios),
        "seeds": list(campaign.seeds),
        "n_timesteps": campaign.n_timesteps,
        "evaluation": {"episodes": campaign.eval_episodes, "seed": campaign.eval_seed},
        "cells": [{"method": c.method, "env": c.env, "seed": c.seed, "hash": c.hash} for c in cells],
    }
    (out / GRIDS).mkdir(parents=True, exist_ok=True)
    write_text(out / GRIDS / f"{campaign.path.stem}.json", json.dumps(info, indent=2))
    if not (out / ".gitignore").exists():
        ignore = "# training runs and live progress of the campaign runner: not results\nscratch/\nprogress/\n"
        write_text(out / ".gitignore", ignore)


def portable_path(path: str, root: Path) -> str:
    """``path`` relative to ``root`` when it lies inside it (e.g. ``scratch/<method>/<env>/seed<k>/...``), else
    its file name: a result file that is committed names no folder of the machine that ran the cell."""
    inside = relative_inside(path, root)
    return Path(path).name if inside is None else inside


def write_result(campaign: Campaign, cell: Cell, result: dict[str, Any], commit: str) -> dict[str, Any]:
    """The kept model (if the campaign keeps this cell's; without its run folder,
    :func:`~sb3_irp.common.saving.without_run_folder`), the cell's curve CSV, then its result JSON (each
    atomically; the evaluated model's path relative to the campaign's output); returns the JSON's content.

    The learning curve is in the CSV alone (:func:`~sb3_irp.campaign.cells.read_curve_csv` reads it back): the
    JSON holds the cell, its evaluation and its durations."""
    kept = campaign.kept_model(cell.definition)
    if kept is not None and result.get("model_zip") is not None:
        kept.parent.mkdir(parents=True, exist_ok=True)
        with atomic_write(kept) as f:
            f.write(without_run_folder(result["model_zip"]))
    path = result_path(campaign.output, cell)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_text(curve_path(campaign.output, cell), curve_csv(result["curve"]))
    evaluation = dict(result["evaluation"])
    if isinstance(evaluation.get("model"), str):
        evaluation["model"] = portable_path(evaluation["model"], campaign.output)
    data = {
        "hash": cell.hash,
        "cell": cell.definition,
        "commit": commit,
        "duration_s": result["duration_s"],
        "train_s": result["train_s"],
        "evaluate_s": result["evaluate_s"],
        "host": result["host"],
        "finished": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "evaluation": evaluation,
    }
    if kept is not None and result.get("model_zip") is not None:
        data["model"] = os.path.relpath(kept, path.parent)
    write_text(path, json.dumps(data, indent=1))
    with contextlib.suppress(FileNotFoundError):
        failed_path(campaign.output, cell).unlink()
    return data


def write_failure(campaign: Campaign, cell: Cell, error: str) -> None:
    path = failed_path(campaign.output, cell)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_text(path, json.dumps({"hash": cell.hash, "cell": cell.definition, "error": error, "time": time.time()}, indent=1))


# ------------------------------------------------------------------------------------------- executors
class LocalExecutor:
    """A spawn-context ``multiprocessing.Pool`` of ``workers`` processes, one fresh process per cell."""

    def __init__(self, campaign: Campaign, workers: int):
        import multiprocessing

        from sb3_irp.campaign.worker import pool_initializer

        self.campaign = campaign
        self.pool = multiprocessing.get_context("spawn").Pool(workers, initializer=pool_initializer, maxtasksperchild=1)
        self.handles: dict[str, tuple[Cell, Any]] = {}

    def submit(self, cell: Cell) -> None:
        from sb3_irp.campaign.worker import pool_task

        keep = self.campaign.kept_model(cell.definition) is not None
        out = self.campaign.output
        args = (cell.definition, str(scratch_dir(out, cell)), str(progress_path(out, cell)), keep)
        self.handles[cell.id] = (cell, self.pool.apply_async(pool_task, args))

    def finished(self) -> list[tuple[Cell, dict[str, Any]]]:
        out = []
        for key, (cell, handle) in list(self.handles.items()):
            if handle.ready():
                del self.handles[key]
                try:
                    out.append((cell, handle.get()))
                except Exception as exc:  # the worker process died
                    out.append((cell, {"error": f"worker failed: {type(exc).__name__}: {exc}"}))
        return out

    def progress(self) -> dict[str, dict[str, Any]]:
        return {key: read_json(progress_path(self.campaign.output, cell)) or {} for key, (cell, _) in self.handles.items()}

    def close(self, cancel: bool) -> None:
        if cancel:
            self.pool.terminate()
        else:
            self.pool.close()
        self.pool.join()


def ray_task(definition: dict[str, Any], board: Any, cell_id: str, keep_model: bool = False) -> dict[str, Any]:
    """A Ray task: :func:`~sb3_irp.campaign.worker.pool_task` in a temporary scratch folder on the node
    (removed afterwards), progress sent to the driver's ``ProgressBoard`` actor."""
    from sb3_irp.campaign.worker import CellError, run_cell

    scratch = tempfile.mkdtemp(prefix="sb3_irp_cell_")
    try:
        return run_cell(definition, scratch, _RayProgress(board, cell_id), keep_model)
    except CellError as exc:
        return {"error": str(exc)}
    except Exception as exc:
        return {"error": f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"}
    finally:
        shutil.rmtree(scratch, ignore_errors=True)


class _RayProgress:
    def __init__(self, board: Any, cell_id: str):
        self.board, self.cell_id = board, cell_id

    def report(self, progress: dict[str, Any]) -> None:
        self.board.report.remote(self.cell_id, progress)


class _Board:
    """Ray actor holding the latest progress of each running cell."""

    def __init__(self) -> None:
        self.progress: dict[str, dict[str, Any]] = {}

    def report(self, cell_id: str, progress: dict[str, Any]) -> None:
        self.progress[cell_id] = progress

    def snapshot(self) -> dict[str, dict[str, Any]]:
        return dict(self.progress)


class RayExecutor:
    """Each cell a ``ray.remote(num_cpus=1)`` task on the cluster at ``address`` (``auto``: the running one;
    ``local``: a new local instance with ``workers`` CPUs); an already initialised Ray is used as it is."""

    def __init__(self, campaign: Campaign, address: str, workers: int):
        try:
            import ray
        except ImportError as exc:
            from sb3_irp.zoo import ZooError

            raise ZooError(f"--ray needs the optional dependency ray: pip install -e '.[cluster]' ({exc})") from None
        self.ray, self.campaign = ray, campaign
        self.started_here = not ray.is_initialized()
        if self.started_here:
            env_vars = {"OMP_NUM_THREADS": "1"}
            if "PYTHONPATH" in os.environ:  # the driver's code on local workers
                env_vars["PYTHONPATH"] = os.environ["PYTHONPATH"]
            env = {"env_vars": env_vars}
            if address == "local":
                ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False, runtime_env=env)
            else:
                ray.init(address=address, log_to_driver=False, runtime_env=env)
        self.remote = ray.remote(num_cpus=1, max_calls=1, max_retries=0)(ray_task)
        self.board = ray.remote(num_cpus=0)(_Board).remote()
        self.handles: dict[Any, Cell] = {}

    def submit(self, cell: Cell) -> None:
        keep = self.campaign.kept_model(cell.definition) is not None
        self.handles[self.remote.remote(cell.definition, self.board, cell.id, keep)] = cell

    def finished(self) -> list[tuple[Cell, dict[str, Any]]]:
        if not self.handles:
            return []
        ready, _ = self.ray.wait(list(self.handles), num_returns=len(self.handles), timeout=0)
        out = []
        for ref in ready:
            cell = self.handles.pop(ref)
            try:
                out.append((cell, self.ray.get(ref)))
            except Exception as exc:  # the task's worker died
                out.append((cell, {"error": f"ray task failed: {type(exc).__name__}: {str(exc).splitlines()[0]}"}))
        return out

    def progress(self) -> dict[str, dict[str, Any]]:
        try:
            snapshot = self.ray.get(self.board.snapshot.remote(), timeout=10)
        except Exception:
            snapshot = {}
        return {cell.id: snapshot.get(cell.id, {}) for cell in self.handles.values()}

    def close(self, cancel: bool) -> None:
        if cancel:
            for ref in list(self.handles):
                with contextlib.suppress(Exception):
                    self.ray.cancel(ref, force=True)
        if self.started_here:
            self.ray.shutdown()


# ------------------------------------------------------------------------------------------- the run
@dataclass
class RunReport:
    total: int
    done_before: int
    finished: list[str] = field(default_factory=list)
    failed: list[str] = field(default_factory=list)
    not_started: list[str] = field(default_factory=list)
    interrupted: bool = False

    @property
    def done(self) -> int:
        return self.done_before + len(self.finished)


def _fmt_hours(seconds: float | None) -> str:
    if seconds is None:
        return "unknown"
    return f"{seconds / 3600:.2f} h" if seconds >= 360 else f"{seconds:.0f} s"


def progress_lines(done: int, total: int, running: dict[str, dict[str, Any]], eta_s: float | None) -> list[str]:
    """The progress display: cells done / total, each running cell with its step count, ETA."""
    lines = [f"[campaign] {done}/{total} cells done, {len(running)} running, ETA {_fmt_hours(eta_s)}"]
    for cell_id, p in sorted(running.items()):
        if p.get("phase") == "evaluate":
            what = "evaluating"
        elif p.get("total"):
            what = f"{p.get('steps', 0)}/{p['total']} steps"
        else:
            what = "starting" if not p else "running"
        lines.append(f"  {cell_id}: {what}")
    return lines


def _sigterm_as_interrupt() -> Any:
    """Make SIGTERM (``kill``, a batch system's stop) stop the run as Ctrl-C does; returns the previous
    handler (``None`` off the main thread, where no handler can be set)."""
    if threading.current_thread() is not threading.main_thread():
        return None

    def interrupt(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt

    return signal.signal(signal.SIGTERM, interrupt)


def run_campaign(
    campaign: Campaign,
    workers: int | None = None,
    ray_address: str | None = None,
    max_hours: float | None = None,
    dry_run: bool = False,
    display_s: float = 30.0,
    poll_s: float = 1.0,
    echo: Callable[[str], None] = print,
) -> RunReport:
    """Run the cells of ``campaign`` that are not done (see the module docstring); returns what happened."""
    workers = int(workers or os.cpu_count() or 1)
    cells = expand_cells(campaign)
    states = {cell.id: cell_state(campaign.output, cell) for cell in cells}
    for cell in cells:
        state = states[cell.id]
        if state.state in (CORRUPT, STALE):
            echo(f"[campaign] {state.state}: {state.detail}; it runs again")
    done_results = [s.result for s in states.values() if s.state == DONE]
    todo = [cell for cell in cells if states[cell.id].state != DONE]
    report = RunReport(total=len(cells), done_before=len(done_results))
    echo(f"[campaign] {campaign.path}: {len(cells)} cells, {report.done_before} done, {len(todo)} to run -> {campaign.output}")
    if dry_run:
        for cell in todo:
            echo(f"  would run {cell.id} ({states[cell.id].state})")
        report.not_started = [c.id for c in todo]
        return report
    write_campaign_info(campaign, cells)
    if not todo:
        return report

    kinds = {m.name: ("train" if m.trained else "policy") for m in campaign.methods}
    durations = durations_by_method(done_results)
    deadline = None if max_hours is None else time.time() + 3600.0 * max_hours
    unmeasured_started: dict[str, int] = {}
    # each cell's commit is read when it starts: a cell runs in a fresh process that imports the checkout as it is
    # then, so a commit made while the campaign runs belongs to the cells started after it
    commits: dict[str, str] = {}
    executor: LocalExecutor | RayExecutor | None = None
    running: dict[str, Cell] = {}
    last_display = 0.0

    def may_start(cell: Cell) -> bool:
        if deadline is None:
            return True
        left = deadline - time.time()
        if left <= 0:
            return False
        est = estimate_s(cell, durations, kinds)
        if est is None:  # no measurement yet: at most one per worker
            return unmeasured_started.get(cell.definition["kind"], 0) < workers
        return est <= left

    def eta_s() -> float | None:
        total = 0.0
        progress = executor.progress() if executor is not None else {}
        for cell in todo + list(running.values()):
            est = estimate_s(cell, durations, kinds)
            if est is None:
                return None
            p = progress.get(cell.id) or {}
            frac = min(1.0, p.get("steps", 0) / p["total"]) if p.get("total") else 0.0
            total += est * (1.0 - frac)
        return total / max(1, min(workers, len(todo) + len(running)))

    previous_sigterm = _sigterm_as_interrupt()
    try:
        while todo or running:
            while len(running) < workers:
                startable = next((c for c in todo if may_start(c)), None)
                if startable is None:
                    break
                if executor is None:
                    executor = RayExecutor(campaign, ray_address, workers) if ray_address else LocalExecutor(campaign, workers)
                todo.remove(startable)
                if estimate_s(startable, durations, kinds) is None:
                    kind = startable.definition["kind"]
                    unmeasured_started[kind] = unmeasured_started.get(kind, 0) + 1
                commits[startable.id] = git_commit()
                executor.submit(startable)
                running[startable.id] = startable
                echo(f"[campaign] start {startable.id}")
            if not running:
                break
            for cell, result in executor.finished():
                running.pop(cell.id, None)
                commit = commits.pop(cell.id, "unknown")
                with contextlib.suppress(FileNotFoundError):
                    progress_path(campaign.output, cell).unlink()
                if "error" in result:
                    write_failure(campaign, cell, result["error"])
                    report.failed.append(cell.id)
                    echo(f"[campaign] FAILED {cell.id}: {result['error']}")
                    continue
                data = write_result(campaign, cell, result, commit)
                durations.setdefault(cell.method, []).append(float(data["duration_s"]))
                report.finished.append(cell.id)
                ev = data["evaluation"]
                echo(f"[campaign] done {cell.id} in {_fmt_hours(data['duration_s'])}: success {ev['success_rate']:.3f}, "
                     f"collision {ev['collision_rate']:.3f}, reward/step {ev['avg_reward_per_step']:.4f} "
                     f"({report.done}/{report.total})")  # fmt: skip
            now = time.time()
            if running and now - last_display >= display_s:
                last_display = now
                for line in progress_lines(report.done, report.total, executor.progress(), eta_s()):
                    echo(line)
            if running:
                time.sleep(poll_s)
    except KeyboardInterrupt:
        report.interrupted = True
        if executor is not None:
            executor.close(cancel=True)
            executor = None
        for cell in running.values():
            with contextlib.suppress(FileNotFoundError):
                progress_path(campaign.output, cell).unlink()
        echo(f"[campaign] interrupted: {report.done}/{report.total} cells done ({len(report.finished)} in this run); "
             f"{len(running)} running cell(s) stopped, they run again next time")  # fmt: skip
        report.not_started = [c.id for c in todo] + list(running)
        return report
    finally:
        if executor is not None:
            executor.close(cancel=False)
        if previous_sigterm is not None:
            signal.signal(signal.SIGTERM, previous_sigterm)
    report.not_started = [c.id for c in todo]
    if todo:
        echo(f"[campaign] --max-hours {max_hours}: {len(todo)} cell(s) not started (they would not finish in time)")
    echo(
        f"[campaign] {report.done}/{report.total} cells done ({len(report.finished)} in this run, {len(report.failed)} failed)"
    )
    sys.stdout.flush()
    return report


__all__ = ["RunReport", "estimate_s", "git_commit", "progress_lines", "run_campaign"]
