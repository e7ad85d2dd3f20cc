"""The four scenarios of the paper (Sec. 4.1) as :class:`~envs.base.IRPEnv` configurations.

=========================  =====================  ==============================================
gymnasium id               class                  scene (counts are maxima, drawn in [1, max])
=========================  =====================  ==============================================
``irp-obstacles-v0``       :class:`ObstaclesEnv`  2 static obstacles in the ego lane
``irp-traffic-v0``         :class:`TrafficEnv`    5 traffic participants
``irp-lane-change-v0``     :class:`LaneChangeEnv` 5 traffic participants, target = a neighbour lane
``irp-overtake-v0``        :class:`OvertakeEnv`   2 parked cars in the ego lane + 3 traffic participants
=========================  =====================  ==============================================

The traffic is the same in every scenario (``envs/spawning.py`` gives the participants their roles,
``envs/vehicles.py`` their behaviour): a slower leader in the ego lane without obstacles, traffic in the
target lane beside the ego in scenario 3, traffic in the lane next to the parked cars in scenario 4,
cut-ins that ignore the ego and random speed changes everywhere (``docs/scenarios.md``).
"""

from __future__ import annotations

from envs.base import IRPEnv


class ObstaclesEnv(IRPEnv):
    """Scenario 1: lane following with up to two static obstacles (vehicles) ahead in the ego lane."""

    @classmethod
    def default_config(cls) -> dict:
        config = super().default_config()
        config.update(obstacles_count=2, traffic_count=0, target_lane="ego")
        return config


class TrafficEnv(IRPEnv):
    """Scenario 2: lane following with up to five randomly lane-changing traffic participants."""

    @classmethod
    def default_config(cls) -> dict:
        config = super().default_config()
        config.update(obstacles_count=0, traffic_count=5, target_lane="ego")
        return config


class LaneChangeEnv(IRPEnv):
    """Scenario 3: as scenario 2, but the target lane is a random neighbour of the ego lane."""

    @classmethod
    def default_config(cls) -> dict:
        config = super().default_config()
        config.update(obstacles_count=0, traffic_count=5, target_lane="neighbour")
        return config


class OvertakeEnv(IRPEnv):
    """Scenario 4: overtake up to two parked cars in the ego lane among up to three traffic participants."""

    @classmethod
    def default_config(cls) -> dict:
        config = super().default_config()
        config.update(obstacles_count=2, traffic_count=3, target_lane="ego")
        return config
