"""The state-feature map ``f`` (paper Sec. 4, State): world arrays -> observation vector.

Ego features (11): the paper's ``d, d_dot, d_ddot, s_dot, s_ddot, heading, v_speed_limit, l, w``,
then the room to the road's edges ``D_MAX - d`` and ``d - D_MIN`` (m). The last two are this
project's addition: the scenarios spawn the ego in any of three lanes, and without them the state
does not say on which side a neighbouring lane exists. Measured without them (scenario 1, RP, 30k
steps): the policy learned one swerve direction for all episodes (``d -> -5 m``, the action bound)
and left the road in every episode that started in the lane at that edge (6 of 20).
Per slot (8): ``s - s_ego, d - d_ego, heading, l, w, v_s - s_dot_ego, v_d, present``; the ``present``
flag is 1 for a real participant and every feature of an empty slot is 0, so a network can tell an
empty slot from a car at the ego's position. All features are divided by the fixed scales of
:class:`~sb3_irp.world.layout.FeatureScales` and clipped to ``[-clip, clip]``. ``l, w`` are whatever
the arrays hold: Minkowski-inflated sizes when the caller inflated them (IRP+UP).
"""

from __future__ import annotations

from sb3_irp.world._xp import Array, namespace, stack_fields
from sb3_irp.world.layout import (
    EGO_D,
    EGO_D_DDOT,
    EGO_D_DOT,
    EGO_HEADING,
    EGO_LENGTH,
    EGO_S,
    EGO_S_DDOT,
    EGO_S_DOT,
    EGO_WIDTH,
    OTH_D,
    OTH_HEADING,
    OTH_LENGTH,
    OTH_S,
    OTH_V_D,
    OTH_V_S,
    OTH_WIDTH,
    ROAD_D_MAX,
    ROAD_D_MIN,
    ROAD_SPEED_LIMIT,
    WorldSpec,
)


def features(ego: Array, others: Array, mask: Array, road: Array, spec: WorldSpec) -> Array:
    """Observation ``[..., 11 + 8 K]`` from ego ``[..., 9]``, others at one step ``[..., K, 7]``,
    mask ``[..., K]`` and road ``[..., 6]``."""
    xp = namespace(ego, others, mask, road)
    sc = spec.scales
    cols = [
        ego[..., EGO_D] / sc.position_d,
        ego[..., EGO_D_DOT] / sc.lateral_velocity,
        ego[..., EGO_D_DDOT] / sc.acceleration,
        ego[..., EGO_S_DOT] / sc.velocity,
        ego[..., EGO_S_DDOT] / sc.acceleration,
        ego[..., EGO_HEADING] / sc.heading,
        road[..., ROAD_SPEED_LIMIT] / sc.speed_limit,
        ego[..., EGO_LENGTH] / sc.length,
        ego[..., EGO_WIDTH] / sc.width,
        (road[..., ROAD_D_MAX] - ego[..., EGO_D]) / sc.position_d,
        (ego[..., EGO_D] - road[..., ROAD_D_MIN]) / sc.position_d,
    ]
    m = xp.astype(mask, others.dtype)
    e = ego[..., None, :]
    per_slot = [  # each [..., K]
        (others[..., OTH_S] - e[..., EGO_S]) / sc.position_s * m,
        (others[..., OTH_D] - e[..., EGO_D]) / sc.position_d * m,
        others[..., OTH_HEADING] / sc.heading * m,
        others[..., OTH_LENGTH] / sc.length * m,
        others[..., OTH_WIDTH] / sc.width * m,
        (others[..., OTH_V_S] - e[..., EGO_S_DOT]) / sc.velocity * m,
        others[..., OTH_V_D] / sc.lateral_velocity * m,
        m,
    ]
    cols += [f[..., k] for k in range(others.shape[-2]) for f in per_slot]  # slot-major: index 11 + 8 k + j
    return xp.clip(stack_fields(cols, xp), -sc.clip, sc.clip)
