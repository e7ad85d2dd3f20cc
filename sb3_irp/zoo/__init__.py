"""rl-zoo plumbing: our five algorithms and four scenarios registered in rl_zoo3, with thin CLI wrappers.

``python -m sb3_irp.train`` / ``sb3_irp.enjoy`` / ``sb3_irp.record_video`` call :func:`register` and then
rl_zoo3's own entry points; ``python -m sb3_irp.evaluate`` and ``python -m sb3_irp.zoo.quickstart`` are ours.
See ``docs/usage.md``.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

#: zoo algorithm names, one per row of the paper's Table 1, in the paper's order
ZOO_ALGOS: tuple[str, ...] = ("ddpg_control", "ddpg", "rp", "irp", "irp_up")
#: the paper's labels of the rows of Table 1
ALGO_LABELS: dict[str, str] = {
    "ddpg_control": "Baseline 1",
    "ddpg": "Baseline 2",
    "rp": "RP",
    "irp": "IRP",
    "irp_up": "IRP+UP",
}
#: gymnasium ids of the paper's scenarios 1-4
SCENARIOS: tuple[str, ...] = ("irp-obstacles-v0", "irp-traffic-v0", "irp-lane-change-v0", "irp-overtake-v0")

#: environment variable that points at another hyperparameter folder
CONFIG_DIR_ENV = "SB3_IRP_ZOO_CONFIGS"


class ZooError(Exception):
    """Bad user input (unknown algorithm/env, wrong hyperparameter, mismatching model file).

    The command-line wrappers print it (and :class:`sb3_irp.common.InputError`) as one line and exit with
    status 2.
    """


def config_dir() -> Path:
    """The folder holding ``<algo>.yml``, independent of the current working directory.

    Order: ``$SB3_IRP_ZOO_CONFIGS``; ``zoo_configs/`` next to the ``sb3_irp`` package (source checkout and
    editable installs, the supported way to run the project); ``<sys.prefix>/share/sb3-irp/zoo_configs``
    (where a wheel would put it as setuptools ``data-files``).
    """
    candidates = []
    if os.environ.get(CONFIG_DIR_ENV):
        candidates.append(Path(os.environ[CONFIG_DIR_ENV]))
    candidates.append(Path(__file__).resolve().parent.parent.parent / "zoo_configs")
    candidates.append(Path(sys.prefix) / "share" / "sb3-irp" / "zoo_configs")
    for candidate in candidates:
        if (candidate / "irp_up.yml").is_file():
            return candidate
    raise ZooError(
        "hyperparameter folder zoo_configs/ not found (looked in " + ", ".join(str(c) for c in candidates) + "); "
        f"set {CONFIG_DIR_ENV} or pass -conf <file.yml>"
    )


def config_path(algo: str) -> Path:
    """``zoo_configs/<algo>.yml`` of one of :data:`ZOO_ALGOS`."""
    return config_dir() / f"{algo}.yml"


def register(require_envs: bool = False) -> None:
    """Put our algorithms into ``rl_zoo3.utils.ALGOS``, register the scenarios, and wire the eval callback.

    Idempotent. ``ALGOS`` is read when rl_zoo3 parses its arguments, so this must run first.
    """
    from sb3_irp.zoo.algos import register_algorithms

    register_algorithms()
    try:
        import envs  # noqa: F401  (registers the four gymnasium ids)
    except Exception as exc:  # pragma: no cover - depends on the tree's state
        if require_envs:
            raise ZooError(f"could not import the scenarios (package 'envs'): {type(exc).__name__}: {exc}") from exc
    import rl_zoo3.exp_manager

    from sb3_irp.callbacks import MetricsEvalCallback

    # rl_zoo3's ExperimentManager builds its --eval-freq callback by this module-level name: swapping it adds
    # eval/collision_rate, eval/avg_reward_per_step and eval/offroad_rate while keeping rl_zoo3's flags.
    rl_zoo3.exp_manager.EvalCallback = MetricsEvalCallback
    # noise_tau: Ornstein-Uhlenbeck exploration with a correlation time in seconds (sb3_irp.noise)
    from sb3_irp.noise import patch_action_noise

    patch_action_noise()
    # one-line set-up errors without an empty run folder; a resume counts its restored buffer (sb3_irp.zoo.experiment)
    from sb3_irp.zoo.experiment import patch_experiment_manager

    patch_experiment_manager()
    # -optimize: all five are DDPG underneath; sample their common hyperparameters with rl_zoo3's DDPG sampler
    from rl_zoo3.hyperparams_opt import HYPERPARAMS_CONVERTER, HYPERPARAMS_SAMPLER

    for name in ZOO_ALGOS:
        HYPERPARAMS_SAMPLER.setdefault(name, HYPERPARAMS_SAMPLER["ddpg"])
        HYPERPARAMS_CONVERTER.setdefault(name, HYPERPARAMS_CONVERTER["ddpg"])


__all__ = [
    "ALGO_LABELS",
    "SCENARIOS",
    "ZOO_ALGOS",
    "ZooError",
    "config_dir",
    "config_path",
    "register",
]
