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
