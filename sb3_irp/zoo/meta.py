"""Which algorithm and scenario a saved model belongs to, and the check done before loading it.

Two sources, in this order: ``zoo_meta`` in the zip's ``data`` (written by the zoo classes, travels with the
file) and rl_zoo3's run layout (``<run>/<env>/args.yml`` next to ``<run>/<env>.zip``).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import yaml

from sb3_irp.zoo import ZooError


def _zip_path(path: str | os.PathLike) -> Path:
    p = Path(os.fsdecode(path))
    if not p.exists() and p.suffix != ".zip" and p.with_name(p.name + ".zip").exists():
        p = p.with_name(p.name + ".zip")  # SB3 appends .zip as well
    return p


def read_zip_meta(path: str | os.PathLike) -> dict[str, Any] | None:
    """``zoo_meta`` stored in a saved model, None when the file has none (e.g. a plain SB3 model)."""
    from sb3_irp.common.saving import read_model_data

    p = _zip_path(path)
    if not p.is_file():
        raise ZooError(f"model file not found: {p}")
    data = read_model_data(p)  # InputError naming the file when truncated, corrupt or not a model
    meta = data.get("zoo_meta")
    return meta if isinstance(meta, dict) else None


def read_run_args(path: str | os.PathLike) -> dict[str, Any] | None:
    """rl_zoo3's ``args.yml`` of the run a model was saved in (``<run>/<anything>.zip``), if present."""
    run = _zip_path(path).resolve().parent
    candidates = sorted(run.glob("*/args.yml"))
    if len(candidates) != 1:
        return None
    with open(candidates[0]) as f:
        loaded = yaml.load(f, Loader=yaml.UnsafeLoader)  # rl_zoo3 writes python objects (OrderedDict)
    return dict(loaded) if isinstance(loaded, dict) else None


def read_run_config(path: str | os.PathLike) -> dict[str, Any] | None:
    """rl_zoo3's ``config.yml`` (the hyperparameters) of the run a model was saved in, if present."""
    run = _zip_path(path).resolve().parent
    candidates = sorted(run.glob("*/config.yml"))
    if len(candidates) != 1:
        return None
    with open(candidates[0]) as f:
        loaded = yaml.load(f, Loader=yaml.UnsafeLoader)
    return dict(loaded) if isinstance(loaded, dict) else None


def model_identity(path: str | os.PathLike) -> tuple[str | None, str | None]:
    """``(algo, env_id)`` a model was trained with, from the zip, else from the run's ``args.yml``."""
    meta = read_zip_meta(path)
    algo = env = None
    if meta is not None:
        algo, env = meta.get("algo"), meta.get("env")
    if algo is None or env is None:
        args = read_run_args(path)
        if args is not None:
            algo = algo or args.get("algo")
            env = env or args.get("env")
    return algo, env


def check_model_file(path: str | os.PathLike, algo: str | None, env_id: str | None) -> tuple[str | None, str | None]:
    """Raise :class:`ZooError` when the model at ``path`` was trained with another algorithm or env."""
    saved_algo, saved_env = model_identity(path)
    p = _zip_path(path)
    if algo is not None and saved_algo is not None and saved_algo != algo:
        raise ZooError(f"{p} was trained with --algo {saved_algo}, not --algo {algo}")
    if env_id is not None and saved_env is not None and str(saved_env) != str(env_id):
        raise ZooError(f"{p} was trained on --env {saved_env}, not --env {env_id}")
    return saved_algo, saved_env
