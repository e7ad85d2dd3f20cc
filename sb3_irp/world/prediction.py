"""Constant-velocity prediction of the other participants (``others [N, H+1, 7]``, layout order).

The env's default predictor (``envs/predictors.py``) and the test worlds of :mod:`sb3_irp.common.envs` use
this one function.
"""

from __future__ import annotations

import numpy as np

from sb3_irp.world.layout import OTH_D, OTH_S, OTH_V_D, OTH_V_S


def constant_velocity(others: np.ndarray, steps: int, dt: float) -> np.ndarray:
    """Constant Frenet velocity: ``s_k = s + k dt v_s``, ``d_k = d + k dt v_d``; heading, size, velocity kept.

    :param others: ``[N, 7]`` present states.
    :return: ``[N, steps + 1, 7]``; step 0 equals ``others``.
    """
    tau = dt * np.arange(steps + 1, dtype=others.dtype)
    out = np.repeat(others[:, None, :], steps + 1, axis=1)
    out[:, :, OTH_S] += tau * others[:, None, OTH_V_S]
    out[:, :, OTH_D] += tau * others[:, None, OTH_V_D]
    return out
