"""The IRP scenarios on highway-env. Importing this package registers the gymnasium ids.

``irp-obstacles-v0``, ``irp-traffic-v0``, ``irp-lane-change-v0``, ``irp-overtake-v0``; configure
with ``gym.make(id, config={...})`` (keys: ``envs/config.py``, ``docs/config.md``; the scenarios:
``docs/scenarios.md``).
"""

from __future__ import annotations

from gymnasium.envs.registration import register, registry

from sb3_irp.outcomes import OUTCOMES, episode_outcome  # re-exported: envs.OUTCOMES

ENV_IDS = {
    "irp-obstacles-v0": "envs.scenarios:ObstaclesEnv",
    "irp-traffic-v0": "envs.scenarios:TrafficEnv",
    "irp-lane-change-v0": "envs.scenarios:LaneChangeEnv",
    "irp-overtake-v0": "envs.scenarios:OvertakeEnv",
}

for _id, _entry_point in ENV_IDS.items():
    if _id not in registry:
        # no TimeLimit wrapper: the env truncates itself after config["duration"] seconds
        register(id=_id, entry_point=_entry_point)

__all__ = ["ENV_IDS", "OUTCOMES", "episode_outcome"]
