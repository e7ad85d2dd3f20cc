"""The five zoo algorithms as tiny subclasses registered in ``rl_zoo3.utils.ALGOS``.

rl_zoo3 maps an algorithm name to a class and calls ``cls(env=..., **hyperparams)`` / ``cls.load(...)``. The
settings that define a row of the paper's Table 1 therefore live on the class:

* ``fixed_kwargs``: constructor arguments the row fixes (``prediction``, ``uncertainty`` of IRP); a YAML or
  ``-params`` value that contradicts them is an error, an equal one is accepted.
* ``env_config``: entries of the env's ``config`` the row needs (``action``, ``uncertainty``). The train
  wrapper puts them into ``env_kwargs`` and the constructor checks the env it is given.

The subclasses change nothing in learning: ``ddpg_control`` and ``ddpg`` are SB3's own ``DDPG``. They add
``zoo_meta`` (algorithm, env id, env config), which SB3 saves in the zip's ``data`` so that ``load`` can
refuse a model of another algorithm or scenario, and name the TensorBoard run after the algorithm.
"""

from __future__ import annotations

import contextlib
import json
from collections.abc import Iterator
from typing import Any, ClassVar

import numpy as np
from stable_baselines3 import DDPG

from sb3_irp.common import saving
from sb3_irp.common.actions import executed_actions
from sb3_irp.common.errors import PolicyDivergedError, policy_nan_message
from sb3_irp.common.validation import check_batch_fits, check_off_policy_args
from sb3_irp.zoo import SCENARIOS, ZooError
from sb3_irp.zoo.meta import check_model_file

# what the CLI wrappers tell ``load``: the env id the caller expects and extra load kwargs (buffer_size=1)
_LOAD_CONTEXT: dict[str, Any] = {"expected_env": None, "overrides": {}}


@contextlib.contextmanager
def load_context(expected_env: str | None = None, **overrides: Any) -> Iterator[None]:
    """Within the block, ``load`` of a zoo algorithm expects ``expected_env`` and defaults ``overrides``."""
    saved = dict(_LOAD_CONTEXT)
    _LOAD_CONTEXT.update(expected_env=expected_env, overrides=dict(overrides))
    try:
        yield
    finally:
        _LOAD_CONTEXT.clear()
        _LOAD_CONTEXT.update(saved)


def _env_attr(env: Any, name: str) -> Any:
    try:
        return env.get_attr(name)[0]
    except Exception:
        return None


def _jsonable(value: Any) -> Any:
    try:
        return json.loads(json.dumps(value))
    except (TypeError, ValueError):
        return None


def _buffer_capacity(model: Any) -> int:
    """Transitions the model's replay buffer can hold (its ``buffer_size`` before it is built)."""
    buffer = getattr(model, "replay_buffer", None)
    if buffer is not None:
        return int(buffer.buffer_size) * int(buffer.n_envs)
    return int(model.buffer_size)


class ZooAlgorithm(saving.CrashSafeSaving):
    """Mixin for the zoo classes; put it before the SB3 algorithm in the bases."""

    zoo_name: ClassVar[str] = ""
    fixed_kwargs: ClassVar[dict[str, Any]] = {}
    env_config: ClassVar[dict[str, Any]] = {}

    def __init__(self, policy: Any, env: Any, *args: Any, **kwargs: Any) -> None:
        for key, value in self.fixed_kwargs.items():
            if key in kwargs and kwargs[key] != value:
                raise ZooError(f"--algo {self.zoo_name} fixes {key}={value!r}, got {key}={kwargs[key]!r}")
            kwargs[key] = value
        checked = ("learning_rate", "buffer_size", "learning_starts", "batch_size", "tau", "gamma", "gradient_steps")
        check_off_policy_args(**{k: kwargs[k] for k in checked if k in kwargs})
        # check the env before the algorithm does (IRP refuses a wrong action space with a long ValueError)
        meta = self._check_env(env) if env is not None and hasattr(env, "get_attr") else None
        super().__init__(policy, env, *args, **kwargs)  # type: ignore[call-arg]
        if meta is None and self.env is not None:  # type: ignore[attr-defined]
            meta = self._check_env(self.env)  # type: ignore[attr-defined]
        self.zoo_meta: dict[str, Any] = meta or {"algo": self.zoo_name, "env": None, "env_config": None}

    def _check_env(self, env: Any) -> dict[str, Any]:
        spec = _env_attr(env, "spec")
        env_id = getattr(spec, "id", None)
        config = _env_attr(env, "config")
        if env_id in SCENARIOS:
            if not isinstance(config, dict):
                raise ZooError(f"env {env_id} has no 'config' dict; cannot apply the settings of --algo {self.zoo_name}")
            for key, value in self.env_config.items():
                if config.get(key) != value:
                    raise ZooError(
                        f"--algo {self.zoo_name} needs the env configured with {key}={value!r}, "
                        f"got {config.get(key)!r} (env_kwargs: config: {{{key}: ...}})"
                    )
        return {
            "algo": self.zoo_name,
            "env": env_id,
            "env_config": _jsonable(config) if isinstance(config, dict) else None,
        }

    def learn(self, *args: Any, **kwargs: Any) -> Any:
        # one TensorBoard run folder per algorithm name (ddpg and ddpg_control are both DDPG underneath)
        if len(args) < 4:
            kwargs.setdefault("tb_log_name", self.zoo_name)
        check_batch_fits(_buffer_capacity(self), int(self.batch_size))  # type: ignore[attr-defined]
        return super().learn(*args, **kwargs)  # type: ignore[misc]

    def _sample_action(self, *args: Any, **kwargs: Any) -> tuple[np.ndarray, np.ndarray]:
        # a policy whose weights turned NaN emits NaN actions; say so here rather than let the env blame the action
        action, buffer_action = super()._sample_action(*args, **kwargs)  # type: ignore[misc]
        if not np.all(np.isfinite(buffer_action)):
            raise PolicyDivergedError(policy_nan_message(getattr(self, "learning_rate", None)))
        return action, buffer_action

    @classmethod
    def load(cls, path: Any, env: Any = None, *args: Any, **kwargs: Any) -> Any:
        expected_env = getattr(_env_attr(env, "spec"), "id", None) if env is not None else None
        expected_env = expected_env or _LOAD_CONTEXT["expected_env"]
        if isinstance(path, (str, bytes)) or hasattr(path, "__fspath__"):
            check_model_file(path, cls.zoo_name, expected_env)
        for key, value in _LOAD_CONTEXT["overrides"].items():
            kwargs.setdefault(key, value)
        return super().load(path, env, *args, **kwargs)  # type: ignore[misc]


class DDPGControl(ZooAlgorithm, DDPG):
    """Baseline 1: SB3 DDPG whose action is the control command ``[acceleration, steering]``."""

    zoo_name = "ddpg_control"
    env_config = {"action": "control", "uncertainty": False}


class DDPGGoal(ZooAlgorithm, DDPG):
    """Baseline 2: SB3 DDPG whose action is the trajectory goal ``(T, d, s, s_dot)``."""

    zoo_name = "ddpg"
    env_config = {"action": "goal", "uncertainty": False}

    def _store_transition(
        self,
        replay_buffer: Any,
        buffer_action: np.ndarray,
        new_obs: Any,
        reward: np.ndarray,
        dones: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        # the executed goal: the env's safety filter may have replaced the policy's (sb3_irp.common.actions;
        # IRP does the same in its own _store_transition, Baseline 1's control commands are never filtered)
        buffer_action = executed_actions(buffer_action, infos)
        super()._store_transition(replay_buffer, buffer_action, new_obs, reward, dones, infos)


def _irp_classes() -> dict[str, type]:
    from sb3_irp import IRP

    class RP(ZooAlgorithm, IRP):
        """Reward prediction: targets from rolling the planned trajectory of ``a_t`` forward."""

        zoo_name = "rp"
        fixed_kwargs = {"prediction": "rp", "uncertainty": False}
        env_config = {"action": "goal", "uncertainty": False}

    class IRPOnly(ZooAlgorithm, IRP):
        """Iterative reward prediction: re-plan with the target actor at every predicted step."""

        zoo_name = "irp"
        fixed_kwargs = {"prediction": "irp", "uncertainty": False}
        env_config = {"action": "goal", "uncertainty": False}

    class IRPUP(ZooAlgorithm, IRP):
        """IRP with uncertainty propagation (needs the env's ``uncertainty`` config on)."""

        zoo_name = "irp_up"
        fixed_kwargs = {"prediction": "irp", "uncertainty": True}
        env_config = {"action": "goal", "uncertainty": True}

    for klass, name in ((RP, "RP"), (IRPOnly, "IRPOnly"), (IRPUP, "IRPUP")):
        klass.__name__ = klass.__qualname__ = name
        klass.__module__ = __name__
        globals()[name] = klass
    return {"rp": RP, "irp": IRPOnly, "irp_up": IRPUP}


#: set when sb3_irp.IRP could not be imported (the error message)
IRP_IMPORT_ERROR: str | None = None


def register_algorithms() -> dict[str, type]:
    """Add the zoo classes to ``rl_zoo3.utils.ALGOS`` (the dict rl_zoo3's parsers read) and return them."""
    global IRP_IMPORT_ERROR
    from rl_zoo3.utils import ALGOS

    classes: dict[str, type] = {"ddpg_control": DDPGControl, "ddpg": DDPGGoal}
    if all(name in globals() for name in ("RP", "IRPOnly", "IRPUP")):
        classes.update(rp=globals()["RP"], irp=globals()["IRPOnly"], irp_up=globals()["IRPUP"])
    else:
        try:
            classes.update(_irp_classes())
            IRP_IMPORT_ERROR = None
        except Exception as exc:  # pragma: no cover - only while sb3_irp.irp is missing
            IRP_IMPORT_ERROR = f"{type(exc).__name__}: {exc}"
    ALGOS.update(classes)
    return classes
