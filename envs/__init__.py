"""The IRP scenarios on highway-env. Importing this package registers the gymnasium ids.

``irp-obstacles-v0``, ``irp-traffic-v0``, ``irp-lane-change-v0``, ``irp-overtake-v0``; configure
with ``gym.make(id, config={...})`` (keys: ``envs/config.py``, ``docs/config.md``; the scenarios:
``docs/scenarios.md``).
"""

from __future__ import annotations

from sb3_irp.outcomes import OUTCOMES, episode_outcome  # re-exported: envs.OUTCOMES
from sb3_irp.registration import ENV_IDS, register_envs

register_envs()

__all__ = ["ENV_IDS", "OUTCOMES", "episode_outcome"]
