"""Shared pieces of the command-line wrappers: pre-parsing rl_zoo3's flags, checks, one-line errors."""

from __future__ import annotations

import argparse
import contextlib
import copy
import difflib
import inspect
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import yaml

from sb3_irp.common.errors import InputError, PolicyDivergedError
from sb3_irp.common.validation import check_batch_fits, check_off_policy_args, is_real
from sb3_irp.zoo import SCENARIOS, ZOO_ALGOS, ZooError

#: hyperparameter keys rl_zoo3 consumes itself (ExperimentManager) before calling the algorithm's constructor
ZOO_KEYS = frozenset(
    {
        "n_timesteps",
        "n_envs",
        "normalize",
        "normalize_kwargs",
        "env_kwargs",
        "env_wrapper",
        "vec_env_wrapper",
        "callback",
        "frame_stack",
        "monitor_kwargs",
        "noise_type",
        "noise_std",
        "noise_tau",  # ours: sb3_irp.noise
    }
)


@contextlib.contextmanager
def one_line_errors(prog: str) -> Iterator[None]:
    """Turn :class:`ZooError` and :class:`~sb3_irp.common.InputError` into ``<prog>: error: <message>`` (one line)
    on stderr and exit status 2; a :class:`~sb3_irp.common.PolicyDivergedError` (NaN weights) into the same line
    and exit status 1."""
    try:
        yield
    except (ZooError, InputError) as exc:
        sys.stdout.flush()
        lines = str(exc).strip().splitlines() or [type(exc).__name__]
        print(f"{prog}: error: {lines[0]}", file=sys.stderr)
        raise SystemExit(2) from None
    except PolicyDivergedError as exc:
        sys.stdout.flush()
        print(f"{prog}: error: {exc}", file=sys.stderr)
        raise SystemExit(1) from None


def store_dict(values: Sequence[str], flag: str) -> dict[str, Any]:
    """rl_zoo3's ``StoreDict`` (``key:python-expression``), with a clear error on a bad expression."""
    out: dict[str, Any] = {}
    for item in values:
        key, _, value = item.partition(":")
        try:
            out[key] = eval(value)  # same semantics as rl_zoo3.utils.StoreDict
        except Exception as exc:
            raise ZooError(f"{flag}: cannot evaluate {item!r} as key:python-value ({type(exc).__name__}: {exc})") from exc
    return out


def pre_parser(flags: dict[str, dict[str, Any]]) -> argparse.ArgumentParser:
    """A tolerant parser for a few of rl_zoo3's flags (``parse_known_args``; the rest goes to rl_zoo3)."""
    parser = argparse.ArgumentParser(add_help=False)
    for names, kwargs in flags.items():
        parser.add_argument(*names.split(), **kwargs)
    return parser


def parse_known(parser: argparse.ArgumentParser, argv: list[str]) -> argparse.Namespace:
    try:
        args, _ = parser.parse_known_args(argv)
    except SystemExit as exc:  # argparse already printed its one-line error
        raise SystemExit(2) from exc
    return args


def wants_help(argv: Sequence[str]) -> bool:
    return any(a in ("-h", "--help") for a in argv)


def has_flag(argv: Sequence[str], *names: str) -> bool:
    return any(a in names or any(a.startswith(n + "=") for n in names) for a in argv)


def check_algo(algo: str) -> type:
    from rl_zoo3.utils import ALGOS

    from sb3_irp.zoo.algos import IRP_IMPORT_ERROR

    if algo in ALGOS:
        return ALGOS[algo]
    if algo in ZOO_ALGOS and IRP_IMPORT_ERROR is not None:
        raise ZooError(f"--algo {algo} needs sb3_irp.IRP, which failed to import: {IRP_IMPORT_ERROR}")
    others = sorted(set(ALGOS) - set(ZOO_ALGOS))
    raise ZooError(f"unknown --algo {algo!r}; ours: {', '.join(ZOO_ALGOS)} (rl_zoo3's: {', '.join(others)})")


def check_env(env_id: str) -> None:
    import gymnasium as gym

    if env_id in gym.envs.registry:
        return
    if env_id in SCENARIOS:
        try:
            import envs  # noqa: F401
        except Exception as exc:
            raise ZooError(f"--env {env_id}: the scenarios failed to import: {type(exc).__name__}: {exc}") from exc
        if env_id in gym.envs.registry:
            return
    close = difflib.get_close_matches(env_id, list(SCENARIOS) + list(gym.envs.registry), n=1)
    hint = f"; did you mean {close[0]}?" if close else ""
    raise ZooError(f"unknown --env {env_id!r}{hint} (scenarios: {', '.join(SCENARIOS)})")


def set_torch_threads(argv: Sequence[str]) -> None:
    """One torch thread unless the user passed rl_zoo3's ``--num-threads`` (1 is right on small CPUs)."""
    if not has_flag(argv, "--num-threads"):
        import torch

        torch.set_num_threads(1)


def load_yaml_section(conf: str, env_id: str, algo: str) -> dict[str, Any] | None:
    """The hyperparameters rl_zoo3 will read for ``env_id`` from a YAML file, None for .py/package configs."""
    if not (conf.endswith(".yml") or conf.endswith(".yaml")):
        return None
    path = Path(conf)
    if not path.is_file():
        raise ZooError(f"hyperparameter file not found: {conf}")
    try:
        with open(path) as f:
            data = yaml.safe_load(f) or {}
    except yaml.YAMLError as exc:
        raise ZooError(f"{conf} is not valid YAML: {str(exc).splitlines()[0]}") from exc
    if env_id in data:
        return copy.deepcopy(data[env_id])
    if "default" in data:
        return copy.deepcopy(data["default"])
    raise ZooError(f"{conf} has no section for --env {env_id} (sections: {', '.join(map(str, data))})")


def accepted_kwargs(cls: type) -> set[str]:
    """Names the constructor of ``cls`` takes, following ``**kwargs`` up the MRO."""
    names: set[str] = set()
    for klass in cls.__mro__:
        init = klass.__dict__.get("__init__")
        if init is None:
            continue
        params = inspect.signature(init).parameters.values()
        names |= {p.name for p in params if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)}
        if not any(p.kind == p.VAR_KEYWORD for p in params):
            break
    return names - {"self"}


def check_hyperparams(cls: type, algo: str, hyperparams: dict[str, Any], source: str) -> None:
    accepted = accepted_kwargs(cls) | ZOO_KEYS
    unknown = sorted(k for k in hyperparams if k not in accepted)
    if unknown:
        raise ZooError(f"{source}: {algo} ({cls.__name__}) does not take hyperparameter(s) {', '.join(unknown)}")
    for key, value in (getattr(cls, "fixed_kwargs", None) or {}).items():
        if key in hyperparams and hyperparams[key] != value:
            raise ZooError(f"{source}: --algo {algo} fixes {key}={value!r}, got {key}={hyperparams[key]!r}")


def check_hyperparam_values(hyperparams: dict[str, Any], source: str) -> None:
    """Values of the off-policy hyperparameters (``-params batch_size:-5``, ``learning_rate:'fast'``, a buffer
    smaller than a batch): :class:`ZooError` naming the key, before rl_zoo3 creates the run folder.

    A string ``learning_rate`` must be rl_zoo3's linear schedule ``lin_<initial value>``.
    """
    values = {k: hyperparams[k] for k in ("learning_rate", "buffer_size", "learning_starts", "batch_size", "tau", "gamma",
                                           "gradient_steps") if k in hyperparams}  # fmt: skip
    lr = values.get("learning_rate")
    if isinstance(lr, str):
        kind, _, initial = lr.partition("_")
        try:
            values["learning_rate"] = float(initial) if kind == "lin" else lr
        except ValueError:
            pass
    try:
        check_off_policy_args(**values)
        if is_real(values.get("buffer_size")) and is_real(values.get("batch_size")):
            check_batch_fits(values["buffer_size"], values["batch_size"])  # the CLI always trains
    except InputError as exc:
        hint = " (or rl_zoo3's linear schedule 'lin_<value>')" if "learning_rate" in str(exc) else ""
        raise ZooError(f"{source}: {exc}{hint}") from None


def check_n_timesteps(n: int | None, learning_starts: Any) -> str | None:
    """``-n`` must be positive (rl_zoo3 reads 0 and negatives as "use the YAML's n_timesteps"); returns a
    warning when ``-n`` is at most ``learning_starts`` (SB3 updates only once ``num_timesteps > learning_starts``)."""
    if n is None or n == -1:
        return None  # not given: the YAML's n_timesteps
    if n <= 0:
        raise ZooError(f"-n/--n-timesteps must be a positive number of environment steps, got {n}")
    if isinstance(learning_starts, int) and n <= learning_starts:
        return (
            f"-n {n} is not above learning_starts={learning_starts}: the run takes random actions and makes no "
            "gradient update (lower it with -params learning_starts:N)"
        )
    return None


def merge_env_kwargs(base: dict[str, Any] | None, override: dict[str, Any] | None) -> dict[str, Any]:
    """``base`` updated with ``override``; the nested ``config`` dict is merged key by key."""
    out = copy.deepcopy(dict(base or {}))
    for key, value in (override or {}).items():
        if key == "config" and isinstance(value, dict) and isinstance(out.get("config"), dict):
            out["config"] = {**out["config"], **value}
        else:
            out[key] = copy.deepcopy(value)
    return out


def apply_fixed_env_config(cls: type, algo: str, env_kwargs: dict[str, Any], flag: str) -> dict[str, Any]:
    """Put the algorithm's fixed env settings into ``env_kwargs['config']``; refuse contradicting ones."""
    fixed = getattr(cls, "env_config", {}) or {}
    if not fixed:
        return env_kwargs
    config = dict(env_kwargs.get("config") or {})
    for key, value in fixed.items():
        if key in config and config[key] != value:
            raise ZooError(f"--algo {algo} runs with env config {key}={value!r}; {flag} sets {key}={config[key]!r}")
        config[key] = value
    env_kwargs["config"] = config
    return env_kwargs


def dict_flag(flag: str, values: dict[str, Any]) -> list[str]:
    """argv tokens that rl_zoo3's ``StoreDict`` turns back into ``values``."""
    return [flag] + [f"{key}:{value!r}" for key, value in values.items()]


@contextlib.contextmanager
def patched_argv(argv: Sequence[str]) -> Iterator[None]:
    saved = sys.argv
    sys.argv = [saved[0] if saved else "sb3_irp", *argv]
    try:
        yield
    finally:
        sys.argv = saved
