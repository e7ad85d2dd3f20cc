"""How an episode of the IRP envs ends, read from its last ``info``: one outcome per episode.

The envs put ``is_success``, ``is_collision``, ``is_offroad``, ``is_timeout`` and ``is_off_lane_at_goal``
(the goal reached more than the success tolerance, 1.5 m, off the lane centre) in the episode-end
``info``, exactly one of them true, and the outcome's name in ``info["outcome"]``; an info without the
last flag (older logs) that has none of the others set is the off-lane outcome. Shared by ``envs``,
:mod:`sb3_irp.evaluate` and the scripts, so that all count the same way.
"""

from __future__ import annotations

from typing import Any

#: the ways an episode ends, in the order they are checked (the last one is the remainder)
OUTCOMES = ("is_success", "is_collision", "is_offroad", "is_timeout", "off_lane_at_goal")


def episode_outcome(info: dict[str, Any]) -> str:
    """Which of :data:`OUTCOMES` an episode-end ``info`` describes."""
    return next((key for key in OUTCOMES[:-1] if info.get(key)), OUTCOMES[-1])
