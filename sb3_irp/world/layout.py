"""Field layout of the Frenet world state and the :class:`WorldSpec` shared by env and learner.

Conventions (see ``docs/architecture.md``): ``s`` runs along highway-env's ``+x``; ``d`` is the
lateral offset from the *target lane's* centre and grows with highway-env's ``y`` (to the right of
travel); ``heading`` is the angle to the road direction (rad). Units are SI throughout.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

# --- ego vector ``[..., EGO_DIM]`` ---------------------------------------------------------------
EGO_S, EGO_D, EGO_D_DOT, EGO_D_DDOT, EGO_S_DOT, EGO_S_DDOT, EGO_HEADING, EGO_LENGTH, EGO_WIDTH = range(9)
EGO_DIM = 9

# --- other participant vector ``[..., N, (H+1), OTHER_DIM]`` (world), ``[..., K, OTHER_DIM]`` (observed slots)
OTH_S, OTH_D, OTH_HEADING, OTH_LENGTH, OTH_WIDTH, OTH_V_S, OTH_V_D = range(7)
OTHER_DIM = 7

# --- road vector ``[..., ROAD_DIM]`` --------------------------------------------------------------
ROAD_SPEED_LIMIT, ROAD_V_DES, ROAD_D_MIN, ROAD_D_MAX, ROAD_GOAL_S, ROAD_LANE_WIDTH = range(6)
ROAD_DIM = 6

# --- plan evaluation ``[..., PLAN_DIM]`` ----------------------------------------------------------
P_S, P_S_DOT, P_S_DDOT, P_S_DDDOT, P_D, P_D_DOT, P_D_DDOT, P_D_DDDOT = range(8)
PLAN_DIM = 8

# --- goal vector ``[..., 4]`` ---------------------------------------------------------------------
G_T, G_D, G_S, G_S_DOT = range(4)

#: per-slot observation features: dS, dD, heading, l, w, dV_s, V_d, present
OTHER_FEATURES = 8
#: ego observation features: d, d_dot, d_ddot, s_dot, s_ddot, heading, v_limit, l, w (the paper's),
#: then the room to the road's edges, D_MAX - d and d - D_MIN (ours: see ``sb3_irp/world/features.py``)
EGO_FEATURES = 11


@dataclass
class RewardWeights:
    """Weights of the reward ``g(s, s')`` of the paper's Eq. (reward).

    ``R = lat_acc*|d_ddot'| + lat_jerk*|d_dddot| + long_acc*|s_ddot'| + long_jerk*|s_dddot|
    + d*|d'| + v*|s_dot' - v_des| + (collision if collided else no_collision)``,
    with jerks the finite differences of accelerations over one policy step.

    Defaults: a car at the desired speed in the centre of its lane earns ``no_collision`` = 0.5 per
    0.1 s step; standing still costs ``v * v_des`` ~ 0.56 (a stopped car earns 0.16 per step, the
    saturation below); one metre off the lane centre costs 0.1, a comfortable 1 m/s^2 costs 0.02 and a
    harsh 10 m/s^3 jerk 0.02, so comfort shapes but never dominates safety. A collision
    (or leaving the road) pays -5 and ends the episode, losing the ~+0.5/step stream as well.

    ``penalty_floor`` (ours, not in the paper): with a floor (the default), the reward is bounded and a
    step on the road always pays more than 0: ``R = no_collision * exp(max(P, penalty_floor) /
    no_collision)`` on the road (``P`` the sum of the six penalty terms; to first order ``no_collision +
    P`` near ``P = 0``, strictly decreasing in every penalty), ``R = collision`` (or ``offroad``) on the
    step that ends the episode. Every return that goes on is ``> 0`` while ending pays ``-5``: by
    construction, leaving the road or crashing never scores above staying on it, for the env's returns
    and for any target whose bootstrap is clipped below at :func:`sb3_irp.irp.irp.min_return` (both
    outcomes pay ``-5`` by default; with unequal outcomes the better one can still score above a
    continuation heading for the worse one). The paper's linear sum with a floor below
    ``-no_collision`` makes a stream of floored steps (``-2.5`` per step, ``-250`` discounted) worse than
    ending at ``-5``: near the road edge RP's targets then preferred plans that left the road. A hard
    floor at ``-no_collision`` instead would pay 0 for every step of the first seconds of an episode
    (spawned at 5-15 km/h the speed term alone is 0.4-0.5), so the action would get no immediate signal
    there; the exponential keeps one. The floor (-3) only caps plans no car drives (a far goal reached
    quickly plans arbitrary jerks). ``None``: the paper's unbounded reward, ``R = P + r_c`` on every step.
    """

    lat_acc: float = -0.02  # per m/s^2
    lat_jerk: float = -0.002  # per m/s^3
    long_acc: float = -0.02  # per m/s^2
    long_jerk: float = -0.002  # per m/s^3
    d: float = -0.1  # per m from the target lane centre
    v: float = -0.04  # per m/s from the desired speed
    no_collision: float = 0.5
    collision: float = -5.0
    offroad: float = -5.0
    penalty_floor: float | None = -3.0  # per step; None: the paper's linear, unbounded reward


@dataclass
class ActionRanges:
    """Map of the goal action ``[-1, 1]^4`` to ``(T, d_target, s_target, s_dot_target)``.

    * ``T`` in ``[t_min, t_max]`` s, linear.
    * ``d_target`` in the drivable width of the road, at most ``d_max`` m from the target lane centre
      (+-1.25 lanes of 4 m: the target lane and both neighbours are reachable where the road has
      them): ``[max(-d_max, D_MIN + w/2 + edge_margin), min(d_max, D_MAX - w/2 - edge_margin)]`` with
      ``w`` the ego's width, piecewise linear in ``a_d`` so that ``a_d = 0`` is the lane centre
      (:func:`sb3_irp.world.planner.goal_range_d`).
    * ``s_dot_target`` in ``[0, v_max]`` m/s.
    * ``s_target = s + D + a_s*(ds_ratio*|D| + ds_margin)`` with ``D = T*(s_dot + s_dot_target)/2``
      the distance a constant-acceleration profile between the two speeds covers: the longitudinal
      goal is an offset of +-50 % (+-1 m) around it. An absolute ``s_target`` range would make most
      (T, s, s_dot) combinations infeasible (reversing or overshooting quintics), and a fixed metre
      margin reverses the car at low speed; this parametrisation keeps every action a drivable goal
      (at rest, at most ``ds_margin`` m backwards).
    """

    t_min: float = 1.0
    t_max: float = 5.0
    d_max: float = 5.0
    edge_margin: float = 0.25  # m between the car's side and the road edge at the widest lateral goal
    v_max: float = 16.7
    ds_ratio: float = 0.5
    ds_margin: float = 1.0


@dataclass
class FeatureScales:
    """Fixed divisors applied inside ``f`` (no VecNormalize, so predicted states are rebuilt exactly)."""

    position_s: float = 50.0  # m (relative longitudinal position of others)
    position_d: float = 4.0  # m (lane width)
    velocity: float = 10.0  # m/s
    lateral_velocity: float = 2.0  # m/s
    acceleration: float = 3.0  # m/s^2
    heading: float = math.pi / 4  # rad
    length: float = 5.0  # m
    width: float = 2.0  # m
    speed_limit: float = 20.0  # m/s
    clip: float = 5.0  # features are clipped to [-clip, clip]


@dataclass
class UncertaintyModel:
    """Gaussian uncertainty of the ego and the others (paper Eq. up_1), no measurement update.

    State per participant ``x = [s, d, v_s, v_d]``; ``F`` is the constant-velocity transition over
    ``dt``; ``Q = diag-blocks of sigma_a^2 [[dt^4/4, dt^3/2], [dt^3/2, dt^2]]`` (white-noise
    acceleration) per axis. ``Sigma0`` comes from the localization (ego) and detection (others)
    noise levels; the process-noise accelerations from actuation noise and tracking error (ego) and
    from prediction error (others: unknown lane changes and IDM speed changes). Boxes are inflated
    by ``k_sigma`` standard deviations along each box axis.

    ``static_speed`` (ours; ``0`` = off, the paper's single model): a participant perceived slower than
    this (m/s, :func:`sb3_irp.world.uncertainty.at_rest`) at the prediction's start is parked. It has no
    unknown lane or speed changes, so its process noise is zero and its covariance is the detection
    noise carried forward by ``F`` alone (:meth:`WorldSpec.static_covariances`): the constant-velocity
    prediction extrapolates the noisy measured velocity, ``sigma_k^2 = pos^2 + (k dt vel)^2``. Measured
    on scenario 1 (``results/archive/uncertainty_calibration``): at 3 s the obstacles' RMS error is
    0.65 m, this model's sigma 0.63 m, the shared model's 0.79 m (10 Hz) / 0.92 m (5 Hz).
    """

    ego_pos_std: float = 0.1  # m, localization
    ego_vel_std: float = 0.1  # m/s
    ego_acc_std_s: float = 0.3  # m/s^2, actuation + tracking
    ego_acc_std_d: float = 0.3  # m/s^2
    others_pos_std: float = 0.2  # m, detection
    others_vel_std: float = 0.2  # m/s
    others_acc_std_s: float = 0.5  # m/s^2, prediction error (speed changes)
    others_acc_std_d: float = 0.5  # m/s^2, prediction error (unpredicted lane changes)
    k_sigma: float = 2.0
    static_speed: float = 0.0  # m/s; participants perceived slower are parked (no process noise); 0: off


def transition_matrix(dt: float) -> np.ndarray:
    """Constant-velocity ``F`` for ``x = [s, d, v_s, v_d]`` over ``dt`` seconds."""
    f = np.eye(4)
    f[0, 2] = f[1, 3] = dt
    return f


def process_noise(dt: float, acc_std_s: float, acc_std_d: float) -> np.ndarray:
    """White-noise-acceleration ``Q`` for ``x = [s, d, v_s, v_d]``."""
    q = np.zeros((4, 4))
    for pos, vel, std in ((0, 2, acc_std_s), (1, 3, acc_std_d)):
        var = std**2
        q[pos, pos] = var * dt**4 / 4
        q[pos, vel] = q[vel, pos] = var * dt**3 / 2
        q[vel, vel] = var * dt**2
    return q


@dataclass
class WorldSpec:
    """Everything the learner needs to rebuild observations and rewards of predicted worlds.

    Built by the env from its config and exposed as ``env.unwrapped.world_spec``.
    """

    dt: float = 0.1
    #: ``K``: observation slots (the nearest ``K`` participants in sensor range, see ``sb3_irp.world.features``)
    max_others: int = 5
    prediction_steps: int = 30
    #: ``N``: participant slots of the world (``info["world"]["others"]`` is ``[N, H+1, 7]``), ``>= max_others``;
    #: ``None``: ``max_others``. The envs use the scenario's largest participant count.
    world_slots: int | None = None
    #: m: a participant is observed when its centre is within this distance of the ego's centre
    sensor_range: float = 100.0
    success_lateral_tolerance: float = 1.5
    reward: RewardWeights = field(default_factory=RewardWeights)
    actions: ActionRanges = field(default_factory=ActionRanges)
    scales: FeatureScales = field(default_factory=FeatureScales)
    uncertainty: UncertaintyModel = field(default_factory=UncertaintyModel)
    #: whether the observation carries Minkowski-inflated sizes (IRP+UP); set by env config
    inflate_observation: bool = False

    def __post_init__(self) -> None:
        if self.world_slots is None:
            self.world_slots = self.max_others
        if not int(self.world_slots) >= int(self.max_others) >= 1:
            raise ValueError(f"WorldSpec needs world_slots >= max_others >= 1, got {self.world_slots} and {self.max_others}")
        self.world_slots = int(self.world_slots)
        if not float(self.sensor_range) > 0.0:
            raise ValueError(f"WorldSpec.sensor_range must be > 0 m, got {self.sensor_range!r}")

    @property
    def obs_dim(self) -> int:
        return EGO_FEATURES + self.max_others * OTHER_FEATURES

    @property
    def horizon(self) -> float:
        return self.prediction_steps * self.dt

    def covariances(self) -> tuple[np.ndarray, np.ndarray]:
        """``(ego_cov, others_cov)``, each ``[H+1, 4, 4]``: ``Sigma_k = F Sigma_{k-1} F^T + Q``.

        ``F`` and ``Q`` do not depend on the state, so the propagated covariance of step ``k`` is the
        same for every transition: it is computed once here (float64) and indexed by step.
        """
        u = self.uncertainty
        return (
            self._propagated(u.ego_pos_std, u.ego_vel_std, u.ego_acc_std_s, u.ego_acc_std_d),
            self._propagated(u.others_pos_std, u.others_vel_std, u.others_acc_std_s, u.others_acc_std_d),
        )

    def static_covariances(self) -> np.ndarray:
        """``[H+1, 4, 4]``: the others' covariances without process noise, for participants at rest
        (``UncertaintyModel.static_speed``)."""
        u = self.uncertainty
        return self._propagated(u.others_pos_std, u.others_vel_std, 0.0, 0.0)

    def _propagated(self, pos: float, vel: float, acc_s: float, acc_d: float) -> np.ndarray:
        f = transition_matrix(self.dt)
        q = process_noise(self.dt, acc_s, acc_d)
        sigma = np.diag([pos**2, pos**2, vel**2, vel**2])
        covs = [sigma]
        for _ in range(self.prediction_steps):
            sigma = f @ sigma @ f.T + q
            covs.append(sigma)
        return np.stack(covs)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> WorldSpec:
        data = dict(data)
        parts = {"reward": RewardWeights, "actions": ActionRanges, "scales": FeatureScales, "uncertainty": UncertaintyModel}
        for key, klass in parts.items():
            if key in data and isinstance(data[key], dict):
                data[key] = klass(**data[key])
        return cls(**data)
