"""The state-feature map ``f`` (paper Sec. 4, State): world arrays -> observation vector.

:func:`observe` is ``f``, the one observation map of a world at one step: the env's observation is
``observe`` of the perceived world at step 0, the learner's observation of a predicted step ``k`` is
``observe`` of the predicted world at step ``k``. It selects and orders the slots (below) and then
scales the features with :func:`features`, which takes slots already selected.

Slots: the world holds ``N`` participants (``WorldSpec.world_slots``) in a fixed participant order
with a presence mask. A participant is *observed* when it is present and its centre lies within
``WorldSpec.sensor_range`` (m) of the ego's centre, ``sqrt(ds^2 + dd^2) <= sensor_range`` (true sizes:
the range test is on centres, before any inflation). The observed ones fill the ``K = max_others``
slots in order of increasing distance, ties broken by participant order (a stable sort); the
``K + 1``-th and further are dropped, slots beyond the observed count are empty.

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
from sb3_irp.world.uncertainty import inflate_ego, inflate_others


def observe_slots(ego: Array, others: Array, mask: Array, spec: WorldSpec) -> tuple[Array, Array]:
    """The ``K`` observed slots of a world at one step: ``(others_k [..., K, 7], present [..., K])``.

    ``others [..., N, 7]`` and ``mask [..., N]`` are the world's participants at that step (any order),
    ``ego [..., 9]``. Selection and order as in the module docstring: distance ``dist_i`` of each
    present participant's centre to the ego's, ``seen_i = mask_i > 0.5 and dist_i <= sensor_range``,
    rank ``r_i = #{j seen : dist_j < dist_i or (dist_j = dist_i and j < i)}`` (the position of ``i`` in
    a stable sort of the seen ones by distance), and slot ``k`` holds the seen participant of rank
    ``k``. The gather is a one-hot sum ``others_k[k] = sum_i [seen_i and r_i = k] others[i]``: no
    argsort or data-dependent indexing, so ``torch.compile`` fuses it (``N`` is a handful). Empty slots
    are zeros with ``present = 0``.
    """
    xp = namespace(ego, others, mask)
    n, k_slots = others.shape[-2], spec.max_others
    dtype = others.dtype
    dev = getattr(others, "device", None)
    ds = others[..., OTH_S] - ego[..., None, EGO_S]
    dd = others[..., OTH_D] - ego[..., None, EGO_D]
    dist = xp.sqrt(ds * ds + dd * dd)  # [..., N]
    seen = (mask > 0.5) & (dist <= spec.sensor_range)
    idx = xp.arange(n, device=dev)
    earlier = idx[None, :] < idx[:, None]  # [N (i), N (j)]: j precedes i in participant order
    d_i, d_j = dist[..., :, None], dist[..., None, :]
    before = ((d_j < d_i) | ((d_j == d_i) & earlier)) & seen[..., None, :]  # j is seen and sorts before i
    rank = xp.sum(xp.astype(before, dtype), axis=-1)  # [..., N]
    slots = xp.arange(k_slots, dtype=dtype, device=dev)
    onehot = xp.astype((rank[..., :, None] == slots) & seen[..., :, None], dtype)  # [..., N, K]
    fields = [xp.sum(onehot * others[..., :, None, f], axis=-2) for f in range(others.shape[-1])]  # each [..., K]
    return stack_fields(fields, xp), xp.sum(onehot, axis=-2)


def observe(
    ego: Array,
    others: Array,
    mask: Array,
    road: Array,
    spec: WorldSpec,
    ego_cov: Array | None = None,
    others_cov: Array | None = None,
) -> Array:
    """``f``: the observation ``[..., 11 + 8 K]`` of a world at one step.

    ``ego [..., 9]``, ``others [..., N, 7]`` (the world's ``N`` participants at that step, any order),
    ``mask [..., N]``, ``road [..., 6]``. The ``K`` observed slots (:func:`observe_slots`: sensor range,
    stable sort by distance), then, when ``spec.inflate_observation``, the Minkowski inflation of the
    ego with ``ego_cov`` and of the slots with ``others_cov`` (``[..., >=2, >=2]``, the propagated
    covariances of that step; ``None``: that array's sizes are taken as given, for a caller that
    inflated them already, as the learner does once for all ``N`` participants of its collision checks),
    then :func:`features`. Inflation changes only ``l, w``, never the centres the slots are chosen by.
    """
    slots, present = observe_slots(ego, others, mask, spec)
    if spec.inflate_observation:
        k_sigma = spec.uncertainty.k_sigma
        if ego_cov is not None:
            ego = inflate_ego(ego, ego_cov, k_sigma)
        if others_cov is not None:
            slots = inflate_others(slots, others_cov, k_sigma)
    return features(ego, slots, present, road, spec)


def features(ego: Array, others: Array, mask: Array, road: Array, spec: WorldSpec) -> Array:
    """Observation ``[..., 11 + 8 K]`` from ego ``[..., 9]``, the ``K`` observed slots at one step
    ``[..., K, 7]``, their presence ``[..., K]`` and road ``[..., 6]``: the scaling step of
    :func:`observe`, which chooses the slots (call that on world arrays)."""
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
