"""Exploration noise in the normalized action space, with a correlation time in seconds.

A goal policy that re-plans every policy step ``dt`` drives the *average* of its recent goals: i.i.d.
goal offsets cancel within a few re-plans, so Gaussian noise barely moves the car off the policy's
path (on an empty road, the std of the lateral offset ``d`` was 0.51 m under i.i.d. noise of std 0.3,
1.15 m under the Ornstein-Uhlenbeck noise below with the same std and ``tau = 1 s``). A goal offset
held for about ``tau`` seconds is a manoeuvre the car actually drives.

``ou`` is SB3's :class:`~stable_baselines3.common.noise.OrnsteinUhlenbeckActionNoise`
``x' = x - (dt / tau) x + sigma sqrt(dt) N(0, 1)`` (``theta = 1 / tau``) with ``sigma`` chosen so that
the stationary std is ``std``: ``Var = sigma^2 dt / (1 - (1 - dt/tau)^2)``. The lag-``k``
autocorrelation is ``(1 - dt/tau)^k``. SB3 resets it to 0 at every episode start.

rl_zoo3's own ``noise_type: ornstein-uhlenbeck`` keeps SB3's defaults (``theta = 0.15``, ``dt = 0.01``),
a correlation of ~670 steps whose stationary std is ~1.8 ``noise_std``: within an episode it is a
random walk. With ``noise_tau: TAU`` (seconds) in the zoo YAML or ``-params``, :func:`patch_action_noise`
makes rl_zoo3 (which turns ``noise_type`` / ``noise_std`` into an action noise in
``ExperimentManager._preprocess_action_noise``) build :func:`exploration_noise` instead: stationary std
``noise_std``, correlation time ``TAU`` at the env's policy step (its ``world_spec.dt``). ``noise_tau``
needs ``noise_type: ornstein-uhlenbeck``; anything else is an error. ``noise_tau: None``
(``-params noise_tau:None``) leaves the noise to rl_zoo3, e.g. with ``noise_type:"'normal'"`` for i.i.d.
Gaussian noise.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from stable_baselines3.common.noise import ActionNoise, NormalActionNoise, OrnsteinUhlenbeckActionNoise

from sb3_irp.common.validation import check_choice
from sb3_irp.zoo import ZooError

NOISE_KINDS = ("normal", "ou")
NOISE_TAU_KEY = "noise_tau"


def exploration_noise(kind: str, std: float, tau: float, dt: float, n_actions: int = 4) -> ActionNoise:
    """``normal``: i.i.d. ``N(0, std^2)`` per policy step; ``ou``: stationary std ``std``, correlation
    time ``tau`` seconds at the policy step ``dt`` seconds (``tau > dt``)."""
    check_choice("noise kind", kind, NOISE_KINDS)
    if not (np.isfinite(std) and std >= 0):
        raise ValueError(f"noise std must be a finite number >= 0, got {std!r}")
    if kind == "normal":
        return NormalActionNoise(np.zeros(n_actions), std * np.ones(n_actions))
    if not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"the policy step dt must be > 0 s, got {dt!r}")
    a = dt / tau if tau > 0 else np.inf
    if not 0.0 < a < 1.0:
        raise ValueError(f"the noise correlation time tau must exceed the policy step {dt} s, got {tau}")
    sigma = std * np.sqrt((2.0 * a - a * a) / dt)
    return OrnsteinUhlenbeckActionNoise(np.zeros(n_actions), sigma * np.ones(n_actions), theta=1.0 / tau, dt=dt)


# ---------------------------------------------------------------- the zoo's noise_tau key
def policy_step(env: Any) -> float:
    """The policy period ``dt`` (s) of a vec env of the IRP scenarios (``world_spec.dt``)."""
    try:
        return float(env.get_attr("world_spec")[0].dt)
    except Exception as exc:
        raise ZooError(f"{NOISE_TAU_KEY} needs an env with a world_spec (the policy step dt): {exc}") from exc


def correlated_noise(hyperparams: dict[str, Any], env: Any) -> dict[str, Any]:
    """``hyperparams`` with ``noise_type/noise_std/noise_tau`` replaced by ``action_noise`` (a copy)."""
    out = dict(hyperparams)
    tau = out.pop(NOISE_TAU_KEY)
    kind = str(out.pop("noise_type", "")).strip()
    if "ornstein-uhlenbeck" not in kind:
        raise ZooError(f"{NOISE_TAU_KEY} is the correlation time of noise_type: ornstein-uhlenbeck, got noise_type {kind!r}")
    if "noise_std" not in out:
        raise ZooError(f"{NOISE_TAU_KEY} needs noise_std (the stationary std of the noise)")
    std = out.pop("noise_std")
    try:
        out["action_noise"] = exploration_noise("ou", float(std), float(tau), policy_step(env), env.action_space.shape[0])
    except (TypeError, ValueError) as exc:
        raise ZooError(f"noise_std={std!r}, {NOISE_TAU_KEY}={tau!r}: {exc}") from exc
    print(f"Applying ornstein-uhlenbeck noise with stationary std {std} and correlation time {tau} s")
    return out


def patch_action_noise() -> None:
    """Make rl_zoo3's ``ExperimentManager`` honour ``noise_tau`` (idempotent)."""
    from rl_zoo3.exp_manager import ExperimentManager

    original = ExperimentManager._preprocess_action_noise
    if getattr(original, "_sb3_irp", False):
        return

    def _preprocess_action_noise(self, hyperparams, saved_hyperparams, env):
        if hyperparams.get(NOISE_TAU_KEY) is not None:
            self.n_actions = env.action_space.shape[0]
            return correlated_noise(hyperparams, env)
        # noise_tau: None (e.g. -params noise_tau:None) hands noise_type/noise_std back to rl_zoo3
        rest = {k: v for k, v in hyperparams.items() if k != NOISE_TAU_KEY}
        return original(self, rest, saved_hyperparams, env)

    _preprocess_action_noise._sb3_irp = True  # type: ignore[attr-defined]
    ExperimentManager._preprocess_action_noise = _preprocess_action_noise
