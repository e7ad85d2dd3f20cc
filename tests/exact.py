"""Env config of exact perception and actuation, shared by the tests that compare predicted with paid rewards.

With ``EXACT`` the ego follows its plan exactly (``perfect_tracking``), and the localization, detection and
actuation noise are zero, so a world model's prediction of the next step must equal the env's step."""

from __future__ import annotations

#: zero noise for the ``localization_noise`` and ``detection_noise`` groups
ZERO = {"position": 0.0, "heading": 0.0, "velocity": 0.0}

EXACT = {
    "perfect_tracking": True,
    "localization_noise": ZERO,
    "detection_noise": ZERO,
    "actuation_noise": {"acceleration": 0.0, "steering": 0.0},
}

#: ``EXACT`` with the parked cars close ahead, so that random goals hit them now and then
EXACT_CLOSE = {**EXACT, "obstacle_s_range": [12.0, 60.0]}


def exact_obstacles_env():
    """Scenario 1 under ``EXACT_CLOSE`` (gymnasium imported here: the module stays importable without it)."""
    import gymnasium as gym

    return gym.make("irp-obstacles-v0", config=EXACT_CLOSE)
