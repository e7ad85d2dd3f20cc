"""sb3-irp: iterative reward prediction for trajectory-goal DDPG (Stable-Baselines3 plugin).

``import sb3_irp`` registers the gymnasium ids of the four scenarios (``irp-obstacles-v0``,
``irp-traffic-v0``, ``irp-lane-change-v0``, ``irp-overtake-v0``), so ``gymnasium.make`` finds them.
"""

from sb3_irp.registration import ENV_IDS, register_envs

register_envs()

from sb3_irp.irp import IRP, WorldReplayBuffer  # noqa: E402  (after the registration, which needs nothing)

__version__ = "0.1.0"

__all__ = ["ENV_IDS", "IRP", "WorldReplayBuffer", "__version__"]
