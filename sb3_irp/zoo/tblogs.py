"""Reading the TensorBoard logs of zoo runs (for ``scripts/plot_curves.py`` and ``scripts/best_scores.py``).

A *run* is a folder with ``events.out.tfevents.*`` files, anywhere under the given roots (``python -m
sb3_irp.train`` writes ``<log-folder>/tensorboard/<env>/<algo>_<n>/``). Its algorithm, env and seed come from
the ``sb3_irp_run.json`` that :class:`sb3_irp.callbacks.EpisodeMetricsCallback` writes beside the events,
else from the folder names (``.../<env>/<algo>_<n>``). A root given as ``LABEL=PATH`` names the runs under
``PATH`` ``LABEL`` instead of their algorithm, so that variants of one algorithm (``irp`` with and without
``-params replan_period:0.5``) are drawn and tabulated apart. Scalars are read with tensorboard's
``EventAccumulator``, every point kept (no down-sampling).
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sb3_irp.zoo import ALGO_LABELS, SCENARIOS, ZOO_ALGOS

#: the paper's three metrics, in the order of the figure's columns and the table's
METRICS = ("avg_reward_per_step", "collision_rate", "success_rate")
#: which end of each metric is "best" (Table 1: max reward, min collision rate, max success rate)
BEST = {"avg_reward_per_step": "max", "collision_rate": "min", "success_rate": "max"}
METRIC_LABELS = {
    "avg_reward_per_step": "average reward per time step",
    "collision_rate": "collision rate",
    "success_rate": "success rate",
}
#: episodes in the rolling window at each rollout point (see EpisodeMetricsCallback)
WINDOW_TAG = "rollout/metrics_episodes"
FAMILIES = ("rollout", "eval")


def tag(family: str, metric: str) -> str:
    return f"{family}/{metric}"


@dataclass
class Run:
    path: Path
    algo: str
    env: str
    seed: int | None = None
    window: int | None = None
    run_dir: str | None = None
    scalars: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)

    def series(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """``(steps, values)`` of a scalar tag, sorted by step (empty arrays when absent)."""
        return self.scalars.get(name, (np.zeros(0, dtype=np.int64), np.zeros(0)))


def find_run_dirs(roots: list[str | Path]) -> list[Path]:
    dirs: set[Path] = set()
    for root in roots:
        root = Path(root)
        if root.is_file() and root.name.startswith("events.out.tfevents"):
            dirs.add(root.parent)
            continue
        for events in root.rglob("events.out.tfevents.*"):
            dirs.add(events.parent)
    return sorted(dirs)


def parse_root(root: str | Path) -> tuple[str | None, Path]:
    """``(label, path)`` of a root: ``LABEL=PATH`` gives ``LABEL``; a plain path (or one that exists with a
    ``=`` in its name) gives ``None``."""
    text = str(root)
    if isinstance(root, Path) or "=" not in text or Path(text).exists():
        return None, Path(text)
    label, path = text.split("=", 1)
    if not label or not path:
        raise ValueError(f"a labelled log folder is LABEL=PATH, got {text!r}")
    return label, Path(path)


def identify(run_dir: Path) -> dict[str, Any]:
    """``algo``, ``env``, ``seed``, ``window``, ``run_dir`` of a TensorBoard run folder."""
    info_file = run_dir / "sb3_irp_run.json"
    info: dict[str, Any] = {}
    if info_file.is_file():
        with open(info_file) as f:
            info = json.load(f)
    if not info.get("algo"):
        match = re.fullmatch(r"(.+)_(\d+)", run_dir.name)
        info["algo"] = match.group(1) if match else run_dir.name
    if not info.get("env"):
        info["env"] = run_dir.parent.name
    return info


def read_scalars(run_dir: Path, tags: list[str] | None = None) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """All scalar points of ``run_dir`` (or of ``tags``), as sorted ``(steps, values)`` arrays."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(run_dir), size_guidance={"scalars": 0})
    acc.Reload()
    out: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for name in acc.Tags().get("scalars", []):
        if tags is not None and name not in tags:
            continue
        events = acc.Scalars(name)
        steps = np.array([e.step for e in events], dtype=np.int64)
        values = np.array([e.value for e in events], dtype=np.float64)
        order = np.argsort(steps, kind="stable")
        out[name] = (steps[order], values[order])
    return out


def load_runs(
    roots: list[str | Path],
    tags: list[str] | None = None,
    algos: list[str] | None = None,
    envs: list[str] | None = None,
) -> list[Run]:
    """The runs under ``roots`` (folders, event files, or ``LABEL=PATH``), with their scalars.

    ``algos`` and ``envs`` filter by algorithm (or label) and env id. A run found under two roots is kept
    once, with the first root's label.
    """
    runs, seen = [], set()
    for root in roots:
        label, path = parse_root(root)
        for run_dir in find_run_dirs([path]):
            key = run_dir.resolve()
            if key in seen:
                continue
            seen.add(key)
            run = _load_run(run_dir, label, tags, algos, envs)
            if run is not None:
                runs.append(run)
    return runs


def _load_run(
    run_dir: Path, label: str | None, tags: list[str] | None, algos: list[str] | None, envs: list[str] | None
) -> Run | None:
    info = identify(run_dir)
    if label is not None:
        info["algo"] = label
    if algos is not None and info["algo"] not in algos:
        return None
    if envs is not None and info["env"] not in envs:
        return None
    return Run(
        path=run_dir,
        algo=str(info["algo"]),
        env=str(info["env"]),
        seed=info.get("seed"),
        window=info.get("window"),
        run_dir=info.get("run_dir"),
        scalars=read_scalars(run_dir, tags),
    )


def ordered(values: set[str] | list[str], reference: tuple[str, ...]) -> list[str]:
    """``values`` in the paper's order (``reference``), unknown ones after, sorted."""
    values = set(values)
    return [v for v in reference if v in values] + sorted(values - set(reference))


def group(runs: list[Run]) -> dict[tuple[str, str], list[Run]]:
    """Runs by ``(env, algo)``, envs and algorithms in the paper's order."""
    out: dict[tuple[str, str], list[Run]] = {}
    for env in ordered({r.env for r in runs}, SCENARIOS):
        for algo in ordered({r.algo for r in runs}, ZOO_ALGOS):
            members = sorted((r for r in runs if r.env == env and r.algo == algo), key=lambda r: str(r.path))
            if members:
                out[(env, algo)] = members
    return out


def algo_label(algo: str) -> str:
    return f"{ALGO_LABELS[algo]} ({algo})" if algo in ALGO_LABELS else algo


def scenario_label(env: str) -> str:
    return f"Scenario {SCENARIOS.index(env) + 1} ({env})" if env in SCENARIOS else env
