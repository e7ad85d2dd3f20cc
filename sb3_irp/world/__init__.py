"""The world model: planner, state features ``f``, reward ``g``, collision check and uncertainty.

Written once, array-API generic and batched over leading dimensions: the environments call it with
numpy arrays (batch of one), the learner with torch tensors (batch x horizon).
"""

from sb3_irp.world.collision import boxes_overlap, ego_collides
from sb3_irp.world.features import features, observe, observe_slots
from sb3_irp.world.layout import WorldSpec
from sb3_irp.world.planner import (
    Plan,
    action_from_goal,
    advance,
    evaluate,
    goal_from_action,
    goal_range_d,
    lane_index_bounds,
    plan,
    quintic_coefficients,
)
from sb3_irp.world.reward import cruise_value, follow_value, is_offroad, reward
from sb3_irp.world.uncertainty import (
    at_rest,
    inflate_ego,
    inflate_others,
    inflate_size,
    inflate_world,
    propagate_covariance,
    select_covariance,
)

__all__ = [
    "Plan",
    "WorldSpec",
    "action_from_goal",
    "advance",
    "at_rest",
    "boxes_overlap",
    "cruise_value",
    "ego_collides",
    "evaluate",
    "features",
    "follow_value",
    "goal_from_action",
    "goal_range_d",
    "inflate_ego",
    "inflate_others",
    "inflate_size",
    "inflate_world",
    "is_offroad",
    "lane_index_bounds",
    "observe",
    "observe_slots",
    "plan",
    "propagate_covariance",
    "quintic_coefficients",
    "reward",
    "select_covariance",
]
