"""The gymnasium ids of the four scenarios, registered by ``import sb3_irp``.

The entry points are strings (``"envs.scenarios:TrafficEnv"``): gymnasium imports the scenario module only
when ``gymnasium.make`` builds the env, so registering here imports nothing from ``envs`` (which itself
imports ``sb3_irp.world``; no import cycle). ``import envs`` registers the same ids and entry points.
"""

from __future__ import annotations

from gymnasium.envs.registration import register, registry

#: gymnasium id -> entry point of the paper's scenarios 1-4
ENV_IDS: dict[str, str] = {
    "irp-obstacles-v0": "envs.scenarios:ObstaclesEnv",
    "irp-traffic-v0": "envs.scenarios:TrafficEnv",
    "irp-lane-change-v0": "envs.scenarios:LaneChangeEnv",
    "irp-overtake-v0": "envs.scenarios:OvertakeEnv",
}


def register_envs() -> None:
    """Register :data:`ENV_IDS` with gymnasium (idempotent; no ``TimeLimit``: the envs truncate themselves)."""
    for env_id, entry_point in ENV_IDS.items():
        if env_id not in registry:
            register(id=env_id, entry_point=entry_point)
