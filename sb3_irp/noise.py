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
random walk. :mod:`sb3_irp.zoo` uses :func:`exploration_noise` instead when the YAML gives ``noise_tau``.
"""

from __future__ import annotations

import numpy as np
from stable_baselines3.common.noise import ActionNoise, NormalActionNoise, OrnsteinUhlenbeckActionNoise

NOISE_KINDS = ("normal", "ou")


def exploration_noise(kind: str, std: float, tau: float, dt: float, n_actions: int = 4) -> ActionNoise:
    """``normal``: i.i.d. ``N(0, std^2)`` per policy step; ``ou``: stationary std ``std``, correlation
    time ``tau`` seconds at the policy step ``dt`` seconds (``tau > dt``)."""
    if kind not in NOISE_KINDS:
        raise ValueError(f"noise kind must be one of {NOISE_KINDS}, got {kind!r}")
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
