"""Cells: one (method, scenario, seed) of a campaign, its definition and hash, its files and its state.

A cell's *definition* is everything that decides its result: the method (algorithm, ``params``,
``env_kwargs``, and the zoo YAML section they override, so that a changed default invalidates the cell), the
scenario and its default env config (``env_defaults``: the benchmark's keys of ``envs/config.py``, the
scenario's own and highway-env's, so that a changed benchmark invalidates every cell of it), the training
seed, the budget, the fixed training flags and the evaluation episodes. Its *hash* is the first 16 hex digits
of the SHA-256 of the definition as canonical JSON. A cell is **done** when
``OUT/cells/<method>/<env>/seed<k>.json`` exists, parses, records the same hash and has its learning curve
``seed<k>.curve.csv`` beside it; a file that does not parse (or lacks its curve) is **corrupt** and one with
another hash is **stale**; both are run again.

Order: seed-major (all scenarios and methods of the first seed, then the next seed, ...), so that a partial
campaign is balanced across methods. A reference policy is not trained: its episodes are seeded by the
evaluation alone, so it is one cell per scenario, filed under the campaign's first seed.
"""

from __future__ import annotations

import hashlib
import importlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sb3_irp.campaign.spec import Campaign, MethodSpec

#: flags of ``sb3_irp.train`` that every trained cell gets (part of the definition): a rollout dump (and a
#: point of the learning curve) after every episode, and no in-training evaluation (the campaign evaluates
#: the final model on its own episodes)
TRAIN_FLAGS = ("--log-interval", "1", "--eval-freq", "-1")

DONE, MISSING, CORRUPT, STALE = "done", "missing", "corrupt", "stale"


@dataclass(frozen=True, eq=False)
class Cell:
    method: str
    env: str
    seed: int
    definition: dict[str, Any]

    @property
    def id(self) -> str:
        return f"{self.method}/{self.env}/seed{self.seed}"

    @property
    def hash(self) -> str:
        return definition_hash(self.definition)

    @property
    def trained(self) -> bool:
        return self.definition["kind"] == "train"


@dataclass(frozen=True)
class CellState:
    """``state`` is one of ``done``, ``missing``, ``corrupt``, ``stale``; ``result`` the parsed file when done."""

    state: str
    detail: str = ""
    result: dict[str, Any] | None = None


def canonical_json(data: Any) -> str:
    return json.dumps(data, sort_keys=True, separators=(",", ":"), default=repr)


def definition_hash(definition: dict[str, Any]) -> str:
    return hashlib.sha256(canonical_json(definition).encode("utf-8")).hexdigest()[:16]


def _hyperparams(method: MethodSpec, env: str) -> dict[str, Any]:
    """The zoo YAML section of ``method.algo`` for ``env`` updated by ``method.params`` (what rl_zoo3 will use)."""
    from sb3_irp.zoo import config_path
    from sb3_irp.zoo.cli import load_yaml_section

    section = load_yaml_section(str(config_path(method.algo)), env, method.algo) or {}
    return {**section, **method.params}


def scenario_defaults(env: str) -> dict[str, Any]:
    """The default config of scenario ``env`` (``cls.default_config()`` of its entry point), JSON-canonical.

    A cell's result depends on it as much as on the zoo YAML: the reward weights, the scene, the time limit and
    the action ranges are env defaults, not hyperparameters."""
    from sb3_irp.registration import ENV_IDS

    if env not in ENV_IDS:
        raise ValueError(f"unknown scenario {env!r}; expected one of {tuple(ENV_IDS)}")
    module, name = ENV_IDS[env].split(":")
    cls = getattr(importlib.import_module(module), name)
    return json.loads(canonical_json(cls.default_config()))


def cell_definition(campaign: Campaign, method: MethodSpec, env: str, seed: int) -> dict[str, Any]:
    evaluation = {"episodes": campaign.eval_episodes, "seed": campaign.eval_seed}
    if not method.trained:
        return {"method": method.name, "kind": "policy", "policy": method.policy, "env": env,
                "env_kwargs": method.env_kwargs, "env_defaults": scenario_defaults(env),
                "evaluation": evaluation}  # fmt: skip
    hyperparams = _hyperparams(method, env)
    hyperparams.pop("n_timesteps", None)  # the budget below
    # a canonical, JSON-round-trip form: the result file records exactly what was hashed
    return json.loads(
        canonical_json(
            {
                "method": method.name,
                "kind": "train",
                "algo": method.algo,
                "env": env,
                "seed": seed,
                "n_timesteps": campaign.n_timesteps,
                "params": method.params,
                "env_kwargs": method.env_kwargs,
                "env_defaults": scenario_defaults(env),
                "hyperparams": hyperparams,
                "train_flags": list(TRAIN_FLAGS),
                "evaluation": evaluation,
            }
        )
    )


def expand_cells(campaign: Campaign) -> list[Cell]:
    """All cells, seed-major: for each seed, for each scenario, for each method (reference policies: first seed only)."""
    cells: list[Cell] = []
    for i, seed in enumerate(campaign.seeds):
        for env in campaign.scenarios:
            for method in campaign.methods:
                if not method.trained and i > 0:
                    continue
                definition = cell_definition(campaign, method, env, seed)
                if not method.trained:
                    definition = json.loads(canonical_json(definition))
                cells.append(Cell(method.name, env, seed, definition))
    return cells


# ------------------------------------------------------------------------------------------------ files
def cell_dir(output: Path, cell: Cell) -> Path:
    return Path(output) / "cells" / cell.method / cell.env


def result_path(output: Path, cell: Cell) -> Path:
    return cell_dir(output, cell) / f"seed{cell.seed}.json"


def curve_of(result_file: Path) -> Path:
    """The learning-curve CSV beside a result file: ``seed<k>.json`` -> ``seed<k>.curve.csv``."""
    return Path(result_file).with_name(f"{Path(result_file).stem}.curve.csv")


def curve_path(output: Path, cell: Cell) -> Path:
    return curve_of(result_path(output, cell))


#: the learning curve's columns, in the order of ``seed<k>.curve.csv`` (env steps, then the rollout scalars of
#: ``EpisodeMetricsCallback`` logged at those steps)
CURVE_COLUMNS = ("env_steps", "avg_reward_per_step", "collision_rate", "success_rate", "metrics_episodes")


def curve_csv(curve: dict[str, list[float]]) -> str:
    """The text of a curve CSV: a header of :data:`CURVE_COLUMNS`, then one row per logged step; every value is
    written with ``repr`` so that :func:`read_curve_csv` gives back the same floats."""
    lines = [",".join(CURVE_COLUMNS)]
    lines += [",".join(repr(curve[c][i]) for c in CURVE_COLUMNS) for i in range(len(curve["env_steps"]))]
    return "\n".join(lines) + "\n"


def read_curve_csv(path: Path) -> dict[str, list[float]]:
    """The columns of a curve CSV (``env_steps`` as int); empty columns when the file is missing, and a
    ``ValueError`` naming the file when its header is not :data:`CURVE_COLUMNS` or a row does not parse."""
    curve: dict[str, list[float]] = {c: [] for c in CURVE_COLUMNS}
    try:
        lines = Path(path).read_text(encoding="utf-8").splitlines()
    except FileNotFoundError:
        return curve
    if not lines or tuple(lines[0].split(",")) != CURVE_COLUMNS:
        raise ValueError(f"{path}: header is not {','.join(CURVE_COLUMNS)}")
    for n, line in enumerate(lines[1:], start=2):
        values = line.split(",")
        if len(values) != len(CURVE_COLUMNS):
            raise ValueError(f"{path}:{n}: {len(values)} values, expected {len(CURVE_COLUMNS)}")
        curve["env_steps"].append(int(float(values[0])))
        for column, value in zip(CURVE_COLUMNS[1:], values[1:]):
            curve[column].append(float(value))
    return curve


def failed_path(output: Path, cell: Cell) -> Path:
    return cell_dir(output, cell) / f"seed{cell.seed}.failed.json"


def progress_path(output: Path, cell: Cell) -> Path:
    return Path(output) / "progress" / f"{cell.method}__{cell.env}__seed{cell.seed}.json"


def scratch_dir(output: Path, cell: Cell) -> Path:
    """Where the cell's training run (model, TensorBoard, logs) lives; not part of the results."""
    return Path(output) / "scratch" / cell.method / cell.env / f"seed{cell.seed}"


def cell_state(output: Path, cell: Cell) -> CellState:
    path = result_path(output, cell)
    if not path.is_file():
        return CellState(MISSING)
    try:
        result = json.loads(path.read_text(encoding="utf-8"))
        recorded = result["hash"]
        result["evaluation"]["success_rate"]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        return CellState(CORRUPT, f"{path} does not parse as a cell result ({type(exc).__name__}: {exc})")
    if recorded != cell.hash:
        return CellState(STALE, f"{path} records another cell definition (hash {recorded}, now {cell.hash})")
    curve = curve_path(output, cell)
    if not curve.is_file():
        return CellState(CORRUPT, f"{path} has no learning curve beside it ({curve.name})")
    return CellState(DONE, result=result)


def read_json(path: Path) -> dict[str, Any] | None:
    """A JSON file's content, None when it is missing or does not parse."""
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None
