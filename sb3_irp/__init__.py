"""sb3-irp: iterative reward prediction for trajectory-goal DDPG (Stable-Baselines3 plugin)."""

from sb3_irp.irp import IRP, WorldReplayBuffer

__version__ = "0.1.0"

__all__ = ["IRP", "WorldReplayBuffer", "__version__"]
