"""The algorithm: ``IRP`` (DDPG with RP / IRP / UP critic targets) and its world-storing replay buffer."""

from sb3_irp.irp.buffer import WorldReplayBuffer, WorldReplayBufferSamples
from sb3_irp.irp.irp import IRP
from sb3_irp.irp.targets import TargetBuilder, TargetOutput

__all__ = ["IRP", "TargetBuilder", "TargetOutput", "WorldReplayBuffer", "WorldReplayBufferSamples"]
