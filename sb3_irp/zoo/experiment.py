"""Patches of rl_zoo3's ``ExperimentManager`` (applied by :func:`sb3_irp.zoo.register`, idempotent).

* **Set-up errors are one line.** A ``ValueError``/``TypeError`` raised while rl_zoo3 builds the envs and the
  model (a bad ``--env-kwargs`` key, ``-params horizon:5.0`` beyond the env's prediction horizon, ...) becomes
  a :class:`~sb3_irp.zoo.ZooError` (``<prog>: error: <message>``, exit status 2), and the run folder that
  rl_zoo3 had just created is removed: an empty folder would otherwise be the "latest run" that
  ``enjoy``/``evaluate`` pick.
* **A resume counts the restored buffer.** ``--trained-agent`` with a ``replay_buffer.pkl`` beside it loads the
  buffer, but rl_zoo3 restarts the step counter at 0, so the YAML's ``learning_starts`` (5000 random steps)
  would run again before any update. After the buffer is loaded, ``learning_starts`` is lowered by the
  transitions it holds (``size * n_envs``, at least 0): a resume with a buffer of at least ``learning_starts``
  transitions updates from its first step.
* **The run folder is known in-process.** :data:`sb3_irp.callbacks.ZOO_RUN_DIR` is set to the folder rl_zoo3
  creates, so the metrics callback need not ask the (possibly subprocess) envs for their ``Monitor``.
"""

from __future__ import annotations

import os
import shutil
import sys
from typing import Any

from sb3_irp.common.errors import InputError
from sb3_irp.zoo import ZooError


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    line = text[0] if text else ""
    if isinstance(exc, (InputError, ZooError, ValueError)):
        return line or type(exc).__name__
    return f"{type(exc).__name__}: {line}" if line else type(exc).__name__


def restored_learning_starts(learning_starts: int, buffer: Any) -> int:
    """``learning_starts`` counted against a restored buffer: ``max(0, learning_starts - size * n_envs)``."""
    held = int(buffer.size()) * int(getattr(buffer, "n_envs", 1))
    return max(0, int(learning_starts) - held)


def patch_experiment_manager() -> None:
    from rl_zoo3.exp_manager import ExperimentManager

    if getattr(ExperimentManager, "_sb3_irp_patched", False):
        return
    original_create = ExperimentManager.create_log_folder
    original_setup = ExperimentManager.setup_experiment
    original_load = ExperimentManager._load_pretrained_agent

    def create_log_folder(self) -> None:
        self._sb3_irp_created = not os.path.exists(self.params_path)
        original_create(self)
        import sb3_irp.callbacks

        sb3_irp.callbacks.ZOO_RUN_DIR = os.path.abspath(self.save_path)

    def setup_experiment(self):
        try:
            return original_setup(self)
        except (ValueError, TypeError, ZooError) as exc:
            if getattr(self, "_sb3_irp_created", False) and os.path.isdir(self.save_path):
                shutil.rmtree(self.save_path, ignore_errors=True)
            raise ZooError(_one_line(exc)) from exc

    def _load_pretrained_agent(self, hyperparams: dict[str, Any], env: Any):
        model = original_load(self, hyperparams, env)
        buffer = getattr(model, "replay_buffer", None)
        path = os.path.join(os.path.dirname(self.trained_agent), "replay_buffer.pkl")
        if buffer is not None and os.path.exists(path) and hasattr(model, "learning_starts"):
            before = int(model.learning_starts)
            model.learning_starts = restored_learning_starts(before, buffer)
            held = int(buffer.size()) * int(getattr(buffer, "n_envs", 1))
            print(f"Restored replay buffer: {held} transitions; learning_starts {before} -> {model.learning_starts}")
            if 0 < self.n_timesteps <= model.learning_starts:
                print(
                    f"Warning: -n {self.n_timesteps} is not above the remaining learning_starts={model.learning_starts}: "
                    "no gradient update will happen",
                    file=sys.stderr,
                )
        return model

    ExperimentManager.create_log_folder = create_log_folder
    ExperimentManager.setup_experiment = setup_experiment
    ExperimentManager._load_pretrained_agent = _load_pretrained_agent
    ExperimentManager._sb3_irp_patched = True
