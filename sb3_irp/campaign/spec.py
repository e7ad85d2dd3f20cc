"""The campaign file: loading and checking (every error is one line that names the file and the key).

Format (YAML; paths relative to the campaign file's folder)::

    output: ../results/campaign        # cells/, table1.md, ... go here
    methods:                           # name -> a zoo algorithm with overrides, or a reference policy
      ddpg: {algo: ddpg}
      ddpg_nstep: {algo: ddpg, params: {n_steps: 30}}          # -params style: key -> value
      irp_paper: {algo: irp, params: ["clip_bootstrap:False"]}  # or rl_zoo3's key:python-expression strings
      rp_long: {algo: rp, env_kwargs: {config: {duration: 20.0}}}
      lattice: {policy: lattice}        # evaluated without training (sb3_irp.evaluate --policy)
    scenarios: [irp-obstacles-v0, irp-traffic-v0]
    seeds: [0, 1, 2, 3, 4]             # training seeds
    budget: {n_timesteps: 200000}      # environment steps per trained cell
    evaluation: {episodes: 200, seed: 10000}   # episode i is reset with seed + i (default: the test protocol)
    models: {methods: [irp_up, ddpg], seed: 0, folder: ../results/models}  # optional: keep these trained
                                       # models, one <folder>/<method>-<scenario>.zip per scenario
"""

from __future__ import annotations

import copy
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from sb3_irp.zoo import SCENARIOS, ZOO_ALGOS, ZooError

TOP_KEYS = ("output", "methods", "scenarios", "seeds", "budget", "evaluation", "models")
MODELS_KEYS = ("methods", "seed", "folder")
METHOD_KEYS = ("algo", "policy", "params", "env_kwargs")
BUDGET_KEYS = ("n_timesteps",)
EVALUATION_KEYS = ("episodes", "seed")
#: the test protocol of docs/usage.md: 200 episodes seeded from 10000
DEFAULT_EVALUATION = {"episodes": 200, "seed": 10_000}
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.+-]*")


@dataclass(frozen=True)
class MethodSpec:
    """One row of the campaign: a zoo algorithm (``algo``, ``params``, ``env_kwargs``) or a reference ``policy``."""

    name: str
    algo: str | None = None
    policy: str | None = None
    params: dict[str, Any] = field(default_factory=dict)
    env_kwargs: dict[str, Any] = field(default_factory=dict)

    @property
    def trained(self) -> bool:
        return self.algo is not None


@dataclass(frozen=True)
class ModelsSpec:
    """Which trained models the campaign keeps: those of ``methods`` at training seed ``seed``, copied to
    ``folder/<method>-<scenario>.zip`` when their cell finishes (the rest stay in the scratch folder)."""

    methods: tuple[str, ...]
    seed: int
    folder: Path

    def path(self, method: str, env: str) -> Path:
        return self.folder / f"{method}-{env}.zip"


@dataclass(frozen=True)
class Campaign:
    path: Path
    output: Path
    methods: tuple[MethodSpec, ...]
    scenarios: tuple[str, ...]
    seeds: tuple[int, ...]
    n_timesteps: int
    eval_episodes: int
    eval_seed: int
    models: ModelsSpec | None = None

    def method(self, name: str) -> MethodSpec:
        return next(m for m in self.methods if m.name == name)

    def kept_model(self, definition: dict[str, Any]) -> Path | None:
        """Where the model of the cell ``definition`` is kept, or ``None`` (not one of ``models``)."""
        m = self.models
        if m is None or definition.get("kind") != "train" or definition["method"] not in m.methods:
            return None
        return m.path(definition["method"], definition["env"]) if definition["seed"] == m.seed else None


def _fail(path: Path, key: str, message: str) -> ZooError:
    return ZooError(f"{path}: {key}: {message}")


def _check_keys(path: Path, where: str, value: Any, allowed: tuple[str, ...]) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise _fail(path, where, f"must be a mapping, got {type(value).__name__}")
    unknown = [str(k) for k in value if k not in allowed]
    if unknown:
        prefix = f"{where}." if where else ""
        raise _fail(path, prefix + unknown[0], f"unknown key (expected one of {', '.join(allowed)})")
    return value


def _int(path: Path, key: str, value: Any, minimum: int) -> int:
    """An integer (a float such as YAML's 2e5 that is a whole number counts) of at least ``minimum``."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or value != value or int(value) != value:
        raise _fail(path, key, f"must be an integer, got {value!r}")
    if value < minimum:
        raise _fail(path, key, f"must be at least {minimum}, got {value!r}")
    return int(value)


def _params(path: Path, key: str, value: Any) -> dict[str, Any]:
    """``params`` as a mapping: a YAML mapping as it is, or a list of rl_zoo3 ``key:python-expression`` strings."""
    from sb3_irp.zoo.cli import store_dict

    if value is None:
        return {}
    if isinstance(value, dict):
        return copy.deepcopy(value)
    if isinstance(value, list) and all(isinstance(v, str) and ":" in v for v in value):
        try:
            return store_dict(value, key)
        except ZooError as exc:
            raise _fail(path, key, str(exc)) from None
    raise _fail(path, key, f"must be a mapping or a list of 'key:value' strings, got {value!r}")


def _method(path: Path, name: Any, raw: Any) -> MethodSpec:
    from sb3_irp.policies import POLICIES

    where = f"methods.{name}"
    if not isinstance(name, str) or not _NAME.fullmatch(name):
        raise _fail(path, where, "a method name must be a folder name (letters, digits, _ . + -)")
    raw = _check_keys(path, where, raw if raw is not None else {}, METHOD_KEYS)
    algo, policy = raw.get("algo"), raw.get("policy")
    if (algo is None) == (policy is None):
        raise _fail(path, where, "give exactly one of algo (a zoo algorithm) or policy (a reference policy)")
    if policy is not None:
        if policy not in POLICIES:
            raise _fail(path, f"{where}.policy", f"unknown policy {policy!r} (expected one of {', '.join(POLICIES)})")
        if "params" in raw:
            raise _fail(path, f"{where}.params", "a reference policy is not trained: it takes no params")
        env_kwargs = raw.get("env_kwargs") or {}
        if not isinstance(env_kwargs, dict):
            raise _fail(path, f"{where}.env_kwargs", f"must be a mapping, got {env_kwargs!r}")
        return MethodSpec(name=name, policy=str(policy), env_kwargs=copy.deepcopy(env_kwargs))
    if algo not in ZOO_ALGOS:
        raise _fail(path, f"{where}.algo", f"unknown algo {algo!r} (expected one of {', '.join(ZOO_ALGOS)})")
    params = _params(path, f"{where}.params", raw.get("params"))
    for fixed in ("n_timesteps", "env_kwargs"):
        if fixed in params:
            raise _fail(path, f"{where}.params.{fixed}", "set by the campaign (budget / the method's env_kwargs)")
    env_kwargs = raw.get("env_kwargs") or {}
    if not isinstance(env_kwargs, dict):
        raise _fail(path, f"{where}.env_kwargs", f"must be a mapping, got {env_kwargs!r}")
    from sb3_irp.zoo.cli import check_algo, check_hyperparam_values, check_hyperparams

    try:
        cls = check_algo(algo)
        check_hyperparams(cls, algo, params, f"{where}.params")
        check_hyperparam_values(params, f"{where}.params")
    except ZooError as exc:
        raise ZooError(f"{path}: {exc}") from None
    return MethodSpec(name=name, algo=str(algo), params=params, env_kwargs=copy.deepcopy(env_kwargs))


def load_campaign(path: str | Path) -> Campaign:
    """Read and check a campaign file; :class:`ZooError` (one line naming the key) on anything wrong."""
    from sb3_irp.zoo import register
    from sb3_irp.zoo.cli import check_env

    register(require_envs=False)
    path = Path(path)
    if not path.is_file():
        raise ZooError(f"campaign file not found: {path}")
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except yaml.YAMLError as exc:
        raise ZooError(f"{path} is not valid YAML: {str(exc).splitlines()[0]}") from None
    data = _check_keys(path, "", data if data is not None else {}, TOP_KEYS)
    for key in ("output", "methods", "scenarios", "seeds", "budget"):
        if key not in data:
            raise _fail(path, key, "missing (required)")

    output = data["output"]
    if not isinstance(output, str) or not output:
        raise _fail(path, "output", f"must be a folder path, got {output!r}")
    methods_raw = data["methods"]
    if not isinstance(methods_raw, dict) or not methods_raw:
        raise _fail(path, "methods", "must be a non-empty mapping name -> {algo: ...} or {policy: ...}")
    methods = tuple(_method(path, name, raw) for name, raw in methods_raw.items())

    scenarios = data["scenarios"]
    if not isinstance(scenarios, list) or not scenarios:
        raise _fail(path, "scenarios", "must be a non-empty list of scenario ids")
    for i, env in enumerate(scenarios):
        try:
            check_env(str(env))
        except ZooError as exc:
            raise _fail(path, f"scenarios[{i}]", str(exc).replace("--env ", "scenario ")) from None
        if env not in SCENARIOS:
            raise _fail(path, f"scenarios[{i}]", f"{env!r} is not one of the scenarios {', '.join(SCENARIOS)}")
    if len(set(scenarios)) != len(scenarios):
        raise _fail(path, "scenarios", "a scenario is listed twice")

    seeds = data["seeds"]
    if not isinstance(seeds, list) or not seeds:
        raise _fail(path, "seeds", f"must be a non-empty list of non-negative integers, got {seeds!r}")
    seeds = [_int(path, f"seeds[{i}]", s, 0) for i, s in enumerate(seeds)]
    if len(set(seeds)) != len(seeds):
        raise _fail(path, "seeds", f"a seed is listed twice: {seeds}")

    budget = _check_keys(path, "budget", data["budget"], BUDGET_KEYS)
    if "n_timesteps" not in budget:
        raise _fail(path, "budget.n_timesteps", "missing (required)")
    n_timesteps = _int(path, "budget.n_timesteps", budget["n_timesteps"], 1)

    evaluation = {**DEFAULT_EVALUATION, **_check_keys(path, "evaluation", data.get("evaluation") or {}, EVALUATION_KEYS)}
    episodes = _int(path, "evaluation.episodes", evaluation["episodes"], 1)
    eval_seed = _int(path, "evaluation.seed", evaluation["seed"], 0)

    models = _models(path, data.get("models"), methods, seeds)

    return Campaign(
        path=path,
        output=(path.parent / output).resolve(),
        methods=methods,
        scenarios=tuple(str(s) for s in scenarios),
        seeds=tuple(seeds),
        n_timesteps=n_timesteps,
        eval_episodes=episodes,
        eval_seed=eval_seed,
        models=models,
    )


def _models(path: Path, raw: Any, methods: tuple[MethodSpec, ...], seeds: list[int]) -> ModelsSpec | None:
    if raw is None:
        return None
    raw = _check_keys(path, "models", raw, MODELS_KEYS)
    for key in MODELS_KEYS:
        if key not in raw:
            raise _fail(path, f"models.{key}", "missing (required)")
    names = raw["methods"]
    if not isinstance(names, list) or not names or not all(isinstance(n, str) for n in names):
        raise _fail(path, "models.methods", f"must be a non-empty list of method names, got {names!r}")
    trained = {m.name for m in methods if m.trained}
    for i, name in enumerate(names):
        if name not in trained:
            raise _fail(path, f"models.methods[{i}]", f"{name!r} is not a trained method of this campaign")
    seed = _int(path, "models.seed", raw["seed"], 0)
    if seed not in seeds:
        raise _fail(path, "models.seed", f"{seed} is not one of the campaign's seeds {seeds}")
    folder = raw["folder"]
    if not isinstance(folder, str) or not folder:
        raise _fail(path, "models.folder", f"must be a folder path, got {folder!r}")
    return ModelsSpec(methods=tuple(names), seed=seed, folder=(path.parent / folder).resolve())
