"""TensorBoard metrics of the paper's Fig. (results): reward per time step, collision rate, success rate.

* :class:`EpisodeMetricsCallback` (named in ``zoo_configs/*.yml`` under ``callback:``): rolling means over the
  last ``window`` training episodes, logged as ``rollout/avg_reward_per_step``, ``rollout/collision_rate``,
  ``rollout/success_rate``, ``rollout/offroad_rate`` and ``rollout/metrics_episodes`` (episodes in the window)
  whenever SB3 dumps its rollout logs (every ``log_interval`` episodes).
* :class:`MetricsEvalCallback`: rl_zoo3's ``--eval-freq`` ``EvalCallback`` plus ``eval/avg_reward_per_step``,
  ``eval/collision_rate`` and ``eval/offroad_rate`` (means over the evaluation's deterministic episodes);
  ``eval/success_rate`` and ``eval/mean_reward`` are SB3's own. :func:`sb3_irp.zoo.register` wires it in.

Both read the episode-end ``info`` (``is_success``, ``is_collision``, ``is_offroad``, ``avg_reward_per_step``);
an env without ``avg_reward_per_step`` gets return / length from the ``Monitor`` record instead.
"""

from __future__ import annotations

import glob
import json
import os
from collections import deque
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback, EvalCallback
from stable_baselines3.common.logger import TensorBoardOutputFormat
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnvWrapper

from sb3_irp.common.io import atomic_write

#: name of the file written next to the TensorBoard events: which algorithm, env and seed the run is
RUN_INFO_FILE = "sb3_irp_run.json"

METRICS = ("avg_reward_per_step", "collision_rate", "success_rate", "offroad_rate")
_INFO_KEYS = {"collision_rate": "is_collision", "success_rate": "is_success", "offroad_rate": "is_offroad"}


def episode_metrics(info: dict[str, Any]) -> dict[str, float]:
    """The per-episode values of :data:`METRICS` found in an episode-end ``info``."""
    values: dict[str, float] = {}
    rps = info.get("avg_reward_per_step")
    if rps is None and isinstance(info.get("episode"), dict) and info["episode"].get("l"):
        rps = float(info["episode"]["r"]) / float(info["episode"]["l"])
    if rps is not None:
        values["avg_reward_per_step"] = float(rps)
    for metric, key in _INFO_KEYS.items():
        if info.get(key) is not None:
            values[metric] = float(bool(info[key]))
    return values


def _tensorboard_dir(logger: Any) -> str | None:
    for fmt in getattr(logger, "output_formats", []):
        if isinstance(fmt, TensorBoardOutputFormat):
            return fmt.writer.log_dir
    return None


#: the run folder rl_zoo3 created for the current training (set by :mod:`sb3_irp.zoo.experiment`)
ZOO_RUN_DIR: str | None = None


def _monitor_dir(vec_env: Any) -> str | None:
    """rl_zoo3's run folder (``<log-folder>/<algo>/<env>_<n>``): where the training env's Monitor writes.

    Read in-process from the ``Monitor`` of a ``DummyVecEnv``; the envs of a ``SubprocVecEnv`` live in
    worker processes whose ``Monitor.results_writer`` (an open file) cannot be sent back (asking for it
    kills the worker), so there the folder rl_zoo3 created (:data:`ZOO_RUN_DIR`) is used when it holds the
    workers' ``*.monitor.csv``.
    """
    venv = vec_env
    while isinstance(venv, VecEnvWrapper):
        venv = venv.venv
    if isinstance(venv, DummyVecEnv):
        env = venv.envs[0] if venv.envs else None
        while env is not None:
            if isinstance(env, Monitor):
                writer = getattr(env, "results_writer", None)
                handler = getattr(writer, "file_handler", None)
                return os.path.dirname(os.path.abspath(handler.name)) if handler is not None else None
            env = getattr(env, "env", None)
        return None
    if ZOO_RUN_DIR is not None and glob.glob(os.path.join(ZOO_RUN_DIR, "*.monitor.csv")):
        return ZOO_RUN_DIR
    return None


class EpisodeMetricsCallback(BaseCallback):
    """Rolling means of the paper's three per-episode metrics over training episodes.

    :param window: episodes in the rolling window; None uses the model's ``stats_window_size`` (100), the
        window SB3 uses for its own ``rollout/success_rate`` and ``rollout/ep_rew_mean``, so the two agree.
    """

    def __init__(self, window: int | None = None, verbose: int = 0):
        super().__init__(verbose)
        self.window = window
        self._buffers: dict[str, deque] = {}
        self.n_episodes = 0

    def _on_training_start(self) -> None:
        window = self.window or int(getattr(self.model, "_stats_window_size", 100))
        self.window = window
        self._buffers = {metric: deque(maxlen=window) for metric in METRICS}
        tb_dir = _tensorboard_dir(self.logger)
        if tb_dir is not None:
            meta = getattr(self.model, "zoo_meta", None) or {}
            env_id = meta.get("env")
            if env_id is None:
                spec = self.training_env.get_attr("spec")[0]
                env_id = getattr(spec, "id", None)
            info = {
                "algo": meta.get("algo") or type(self.model).__name__.lower(),
                "env": env_id,
                "seed": self.model.seed,
                "window": window,
                "start_timesteps": int(self.model.num_timesteps),
                "run_dir": _monitor_dir(self.training_env),
            }
            os.makedirs(tb_dir, exist_ok=True)
            with atomic_write(os.path.join(tb_dir, RUN_INFO_FILE), "w") as f:
                json.dump(info, f, indent=2)

    def _on_step(self) -> bool:
        dones = self.locals.get("dones")
        infos = self.locals.get("infos")
        if dones is None or infos is None:
            return True
        ended = False
        for done, info in zip(dones, infos):
            if not done:
                continue
            ended = True
            self.n_episodes += 1
            for metric, value in episode_metrics(info).items():
                self._buffers[metric].append(value)
        if ended:
            for metric, buffer in self._buffers.items():
                if len(buffer) > 0:
                    self.logger.record(f"rollout/{metric}", float(np.mean(buffer)))
            self.logger.record("rollout/metrics_episodes", min(self.n_episodes, self.window or 0))
        return True


class MetricsEvalCallback(EvalCallback):
    """``EvalCallback`` that also logs collision rate, off-road rate and reward per step of its episodes."""

    def __init__(self, *args: Any, **kwargs: Any):
        super().__init__(*args, **kwargs)
        self._episode_values: list[dict[str, float]] = []

    def _log_success_callback(self, locals_: dict[str, Any], globals_: dict[str, Any]) -> None:
        super()._log_success_callback(locals_, globals_)
        if not locals_["done"]:
            return
        self._episode_values.append(episode_metrics(locals_["info"]))
        if len(self._episode_values) == self.n_eval_episodes:
            # the last episode of this evaluation: record now so that EvalCallback's own dump writes it
            for metric in METRICS:
                if metric == "success_rate":
                    continue  # SB3 logs eval/success_rate itself
                values = [v[metric] for v in self._episode_values if metric in v]
                if values:
                    self.logger.record(f"eval/{metric}", float(np.mean(values)))

    def _on_step(self) -> bool:
        if self.eval_freq > 0 and self.n_calls % self.eval_freq == 0:
            self._episode_values = []
        return super()._on_step()
