"""What the env's ego perceives: the true states of the participants and their noisy measurements.

The env (:meth:`envs.base.IRPEnv._perceive`) measures the true world at every policy step with these
functions, predicts the others from the measurement (``envs/predictors.py``) and stores the result as
``info["world"]``. Noise is drawn from the env's sensor generator, in a fixed order (ego, then others).
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np

from sb3_irp.world.layout import EGO_D, EGO_D_DOT, EGO_HEADING, EGO_S, EGO_S_DOT, OTHER_DIM

#: the ego fields localization noise perturbs, in the order of :func:`ego_noise_std`
EGO_MEASURED = [EGO_S, EGO_D, EGO_HEADING, EGO_S_DOT, EGO_D_DOT]


def participant_states(vehicles: Iterable, y_ref: float) -> np.ndarray:
    """``[N, 7]`` true states ``(s, d, heading, l, w, v_s, v_d)`` of highway-env vehicles, ``d = y - y_ref``.

    The velocity points along ``psi = heading + beta``, the kinematic bicycle's slip angle
    ``beta = atan(tan(steering) / 2)`` (centre of gravity midway between the axles).
    """
    rows = []
    for v in vehicles:
        psi = v.heading + math.atan(0.5 * math.tan(float(v.action["steering"])))
        speed = v.speed
        rows.append(
            (v.position[0], v.position[1] - y_ref, v.heading, v.LENGTH, v.WIDTH, speed * math.cos(psi), speed * math.sin(psi))
        )
    if not rows:
        return np.zeros((0, OTHER_DIM))
    return np.array(rows, dtype=np.float64)


def ego_noise_std(localization: dict[str, float]) -> np.ndarray:
    """Standard deviations of the :data:`EGO_MEASURED` fields (m, m, rad, m/s, m/s) from the config's
    ``localization_noise``."""
    pos, vel = localization["position"], localization["velocity"]
    return np.array([pos, pos, localization["heading"], vel, vel])


def others_noise_std(detection: dict[str, float]) -> np.ndarray:
    """Standard deviations of the 7 fields of a participant (sizes exact) from ``detection_noise``."""
    pos, vel = detection["position"], detection["velocity"]
    return np.array([pos, pos, detection["heading"], 0.0, 0.0, vel, vel])


def measure_ego(true_ego: np.ndarray, std: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """The localized ego: ``true_ego`` with Gaussian noise of ``std`` on the :data:`EGO_MEASURED` fields."""
    ego = true_ego.copy()
    ego[EGO_MEASURED] += rng.standard_normal(5) * std
    return ego


def measurement_error(n: int, std: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """``[n, 7]`` Gaussian detection errors of ``n`` participants (added to their true states and, by the
    oracle predictor, to their whole true future)."""
    return rng.standard_normal((n, OTHER_DIM)) * std
