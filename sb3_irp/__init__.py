"""sb3-irp: iterative reward prediction for trajectory-goal DDPG (Stable-Baselines3 plugin)."""

__version__ = "0.1.0"
