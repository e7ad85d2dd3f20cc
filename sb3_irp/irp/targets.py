"""Batched critic targets of RP (paper Eq. rp_4), IRP (Eq. irp, Algorithm 1) and their UP variants.

Notation (``H'`` = ``horizon_steps``, ``dt`` the policy step, ``k`` indexes predicted steps):

* ``s_{t,0}`` is the stored world at ``t``; ``r_t = R_{t,delta}`` the reward the env really paid.
* Others at step ``k`` are the predictions made at ``t`` (``others[:, :, k]``), for RP and IRP alike:
  all ``N`` participants of the world.
* Observations: ``o_k = f(s_k)`` is :func:`sb3_irp.world.observe` of the predicted world at step ``k``
  (the ego at ``k``, ``others[:, :, k]``, the mask, the road): the sensor range and the ``K`` nearest
  slots are chosen at every step from the predicted positions, exactly as the env chooses them from
  what it perceives at ``t + k``, so ``pi'`` and ``Q'`` see the observations the env would produce.
* ``g`` (the predicted rewards and collision checks) uses all ``N`` present participants, like the
  env's reward uses all true ones, observed or not.
* RP:  ``ego_k = advance(ego_0, plan(ego_0, goal(a_t, ego_0)), k dt)`` (the plan of ``a_t``, never re-planned).
* IRP: ``ego_1`` as RP; ``ego_{k+1} = advance(ego_k, plan(ego_k, goal(pi'(o_k), ego_k)), dt)``, with
  ``o_k = f(s_k)``: the target actor re-plans at every predicted step.
* IRP with a re-planning period of ``c > 1`` steps (``replan_steps``): the plan made at step ``j``
  (``a_t``'s at ``j = 0``, ``pi'(o_j)``'s at ``j = c, 2c, ...``) is followed for ``c`` steps,
  ``ego_{k+1} = advance(ego_j, plan_j, (k + 1 - j) dt)`` for ``j <= k < j + c``. ``c = 1`` is the
  paper's IRP; ``c = H'`` is RP. See ``docs/algorithm.md`` ("Re-planning period") for why.
* ``R_k = g(s_k, s_{k+1})`` for ``k = 1 .. H'-1``, and::

      y = r_t + sum_{k=1}^{H'-1} gamma^k alive_k R_k + gamma^{H'} alive_{H'} Q'(o_{H'}, pi'(o_{H'}))

  where ``alive_k`` says no predicted collision/off-road happened in ``R_1 .. R_{k-1}``: the
  terminating step's reward (the collision penalty) is counted, nothing after it, no bootstrap.
  A real terminal at ``t`` (``dones``, timeouts already removed by the buffer) gives ``y = r_t``.
* With ``value_max`` (``IRP(clip_bootstrap=True)``, the default), ``Q'(o_{H'}, pi'(o_{H'}))`` is clipped
  from above at ``value_max = r_max / (1 - gamma)``, the largest return the reward can pay (as HER clips
  its targets to the returns its reward allows). No true value exceeds it, so the clip only ever removes
  the critic's extrapolation error; with rewards ``<= r_max`` it bounds ``y`` by ``value_max`` too.
  ``value_min`` (the smallest return, finite with the reward's ``penalty_floor``) clips it from below
  in the same way: ``clamp(Q', value_min, value_max)``.
* With ``bootstrap_floor="cruise"`` (not in the paper) the clipped bootstrap value is
  ``max(Q', V_c(e_{H'}))``, ``V_c`` the value of cruising on from the ego at the horizon's end on a free
  road (:func:`sb3_irp.world.reward.cruise_value`, the lattice planner's tail): the critic's
  value of the end state is never taken below what steady driving at its speed, back in the target lane,
  would pay with nobody around. ``bootstrap_floor="follow"`` takes :func:`sb3_irp.world.reward.follow_value`
  instead, the same steady driving behind the leaders of the predicted participants at ``H'`` (the ego
  never faster than the leader of its lane; from another lane, back to the target lane behind its leader
  or once past it).
* UP: ego and others at step ``k`` are Minkowski-inflated with the propagated covariances
  ``Sigma_k`` (``WorldSpec.covariances()[.][k]``; for participants at rest at ``t`` with
  ``UncertaintyModel.static_speed > 0``, ``WorldSpec.static_covariances()[k]``) both in the observation ``o_k`` fed to the
  networks and in the collision check of ``g``. All ``N`` participants are inflated once (prologue)
  and ``observe`` takes their sizes as given (the inflation does not move the centres it sorts by).
  With ``input_inflation="observed"`` (ours) the networks' inputs ``o_k`` keep the step-0 inflation
  ``Sigma_0`` that every real observation has (the env inflates with ``Sigma_0``, so every stored
  observation the critic is fitted at has it), and ``Sigma_k`` enters the collision checks of ``g`` only.
  The paper's ``"propagated"`` feeds ``pi'`` and ``Q'`` boxes that grow with ``k`` (at 3 s and
  ``k_sigma = 2`` the others' by 1.8 m per side against 0.4 m in any observation): inputs the networks
  were never fitted at (``docs/algorithm.md``, "Inflation in the networks' inputs").

The rollouts use the *target* actor and critic: ``y`` is the return of the slowly moving target
policy, like DDPG's ``Q'(s_{t+1}, pi'(s_{t+1}))``; re-planning with the online actor would make the
target chase the network being fitted to it within the same update.

The world arithmetic runs in ``dtype`` (float32 by default; float64 in the reference tests); the
networks see observations in their own dtype (float32 in training).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch as th

from sb3_irp.common.validation import check_choice, check_count
from sb3_irp.irp.compiled import CompiledOrEager, SeenSignatures
from sb3_irp.world import (
    advance,
    cruise_value,
    follow_value,
    goal_from_action,
    inflate_ego,
    inflate_others,
    observe,
    plan,
    reward,
    select_covariance,
)
from sb3_irp.world.layout import WorldSpec
from sb3_irp.world.planner import Plan

PREDICTIONS = ("rp", "irp")
ROLLOUT_DTYPES = ("float32", "bfloat16")
INPUT_INFLATIONS = ("propagated", "observed")
#: the bootstrap's floor (``TargetBuilder(bootstrap_floor=...)``): none, the free road's cruise value, or
#: the lane-level value among the predicted participants at the horizon's end
BOOTSTRAP_FLOORS = ("none", "cruise", "follow")


def min_q(critic, obs: th.Tensor, actions: th.Tensor) -> th.Tensor:
    """``min_i Q_i(o, a)`` ``[B]`` over SB3's critics ``critic(obs, actions) -> ([B, 1], ...)``: TD3's
    clipped double Q with several critics, the critic's value with one."""
    return th.cat(critic(obs, actions), dim=1).min(dim=1).values


def batch_innermost(x: th.Tensor) -> th.Tensor:
    """``x`` with the same shape and values, laid out with dim 0 (the batch) innermost: stride 1.

    The world arrays a re-planning step reads (others, mask, road) get this layout once per batch in
    the prologue, so that the step reads every field with unit stride (see
    :func:`sb3_irp.world._xp.stack_fields`, which gives the step's own outputs the same layout).
    """
    if x.dim() < 2:
        return x
    return x.movedim(0, -1).contiguous().movedim(-1, 0)


class TargetOutput(NamedTuple):
    """Critic target and diagnostics, all ``[B]`` except ``target`` (``[B, 1]``, the networks' dtype),
    ``obs_h`` and ``ego_h``."""

    target: th.Tensor
    predicted_return: th.Tensor  # sum_{k=1}^{H'-1} gamma^k alive_k R_k (0 where the real step was terminal)
    bootstrap: th.Tensor  # gamma^{H'} alive_{H'} Q'(o_{H'}, pi'(o_{H'})) (0 where terminal/ended)
    ended_collision: th.Tensor  # bool: the predicted rollout ended with a collision
    ended_offroad: th.Tensor  # bool: ... with leaving the road (and no collision)
    valid: th.Tensor  # bool: the real transition was not terminal (a predicted rollout was used)
    obs_h: th.Tensor  # [B, obs_dim] the observation o_{H'} the bootstrap is evaluated at (for diagnostics)
    ego_h: th.Tensor  # [B, 9] the predicted ego at H' (Minkowski-inflated l, w under UP)
    clipped: th.Tensor  # bool: the bootstrap value Q'(o_H', .) was outside [value_min, value_max] and was clipped
    floored: th.Tensor  # bool: the bootstrap value was the floor (above the clipped Q'), bootstrap_floor != "none"


def seconds_to_steps(name: str, seconds: float, dt: float) -> int:
    """``seconds / dt`` as a whole number ``>= 1`` of policy steps (``ValueError`` naming ``name`` otherwise)."""
    try:
        steps = int(round(float(seconds) / dt))
    except (TypeError, ValueError) as e:
        raise ValueError(f"{name} must be a number of seconds, got {seconds!r}") from e
    if steps < 1 or abs(steps * dt - float(seconds)) > 1e-6 * max(1.0, float(seconds)):
        raise ValueError(f"{name}={seconds} s must be a positive multiple of the env's dt={dt} s")
    return steps


def horizon_steps_from_seconds(horizon: float, spec: WorldSpec) -> int:
    """``H' = horizon / dt`` with the checks of the IRP constructor (clear ``ValueError`` otherwise)."""
    steps = seconds_to_steps("horizon", horizon, spec.dt)
    if steps > spec.prediction_steps:
        raise ValueError(
            f"horizon={horizon} s ({steps} steps) exceeds the stored prediction horizon "
            f"{spec.horizon:g} s ({spec.prediction_steps} steps of {spec.dt} s): raise the env's prediction_steps "
            "or lower the horizon"
        )
    return steps


class TargetBuilder:
    """Computes :class:`TargetOutput` for a batch; holds the per-step constants (covariances, gammas).

    :param spec: the env's :class:`WorldSpec`
    :param gamma: discount factor
    :param prediction: ``"rp"`` or ``"irp"``
    :param uncertainty: inflate boxes with the propagated covariances (requires inflated observations)
    :param horizon_steps: ``H'`` (``1 <= H' <= spec.prediction_steps``)
    :param dtype: dtype of the world arithmetic
    :param compile: ``torch.compile`` the :attr:`PIECES` (:mod:`sb3_irp.irp.compiled`). Falls back to eager,
        with a warning, if compilation fails (e.g. no C++ compiler).
    :param rollout_dtype: ``"float32"`` (exact) or ``"bfloat16"``: the target actor's forwards inside
        the IRP re-planning loop run under bf16 autocast (~3x faster matmuls on CPUs with AMX/AVX512-BF16;
        actions differ by ~1e-2). The bootstrap ``Q'(o_H', pi'(o_H'))`` and RP stay float32.
    :param replan_steps: IRP only: the target actor re-plans every ``replan_steps`` predicted steps
        (``1``, the default, is the paper's IRP: every step); ``1 <= replan_steps <= horizon_steps``
    :param value_max: upper clip of the bootstrap value ``Q'(o_{H'}, pi'(o_{H'}))`` (``None``: no clip);
        :func:`sb3_irp.irp.irp.max_return` gives the reward's bound ``r_max / (1 - gamma)``
    :param value_min: lower clip of the bootstrap value (``None``: no clip); :func:`sb3_irp.irp.irp.min_return`
        gives the reward's bound (finite with a ``penalty_floor``)
    :param input_inflation: UP only: the boxes of the networks' inputs ``o_k``: ``"propagated"`` (the
        paper's Algorithm 1: inflated with ``Sigma_k``, as in the collision checks) or ``"observed"``
        (inflated with ``Sigma_0``, as the env's observations are; ``Sigma_k`` in the collision checks only)
    :param bootstrap_candidates: ``M``: the bootstrap value is the best of ``Q'(o_{H'}, pi'(o_{H'}))`` and
        ``Q'(o_{H'}, a_j)`` for ``M`` actions ``a_j`` drawn uniformly in ``[-1, 1]^4`` per sample
        (:meth:`draw_candidates`; each value the minimum over critics, then clipped); ``0`` (default) is the
        paper's ``pi'`` alone. A greedy bootstrap evaluates the horizon's end by the best action the critic
        knows rather than by what the current policy would do there (see :mod:`sb3_irp.irp.counterfactual`).
    :param bootstrap_floor: ``"none"`` (default, the paper's bootstrap), ``"cruise"`` or ``"follow"``.
        ``"cruise"``: the bootstrap value is ``max(clip(Q'), V_c(e_{H'}))`` with ``V_c``
        :func:`~sb3_irp.world.reward.cruise_value` of the (seen) ego at the horizon's end. A pass in
        traffic pays only after the horizon, once the car is back in its lane, and ``Q'`` learned from a
        policy that follows does not know it; the floor is the lattice's tail, which made the lattice pass
        (``docs/scenarios.md``, "What the lattice needed"). It ignores everybody after the horizon, so it is
        optimistic where the road ahead is blocked; the predicted collisions inside the horizon still end a
        plan without bootstrap. ``"follow"``: the floor is :func:`~sb3_irp.world.reward.follow_value` among
        the (seen) predicted participants at ``H'`` instead: steady behind the leader of the ego's lane, or
        back in the target lane behind its leader or once past it, whichever pays most.
    """

    #: the methods compiled when ``compile=True``: each fuses ~100-300 small tensor ops into a few C++
    #: loops around the networks' matmuls. The paper's IRP (re-planning every step) runs its steps two per
    #: call (``replan_two_steps``; the remainder of an odd count alone): each call of a compiled graph costs
    #: ~30-65 us of dynamo / AOT entry on a CPU (``docs/algorithm.md``, "Cost of an update").
    PIECES = ("prologue", "replan_step", "replan_two_steps", "follow_plan", "epilogue")

    def __init__(
        self,
        spec: WorldSpec,
        gamma: float,
        prediction: str,
        uncertainty: bool,
        horizon_steps: int,
        device: th.device | str = "cpu",
        dtype: th.dtype = th.float32,
        compile: bool = False,
        rollout_dtype: str = "float32",
        replan_steps: int = 1,
        value_max: float | None = None,
        value_min: float | None = None,
        bootstrap_candidates: int = 0,
        input_inflation: str = "propagated",
        bootstrap_floor: str = "none",
    ):
        check_choice("prediction", prediction, PREDICTIONS)
        check_choice("bootstrap_floor", bootstrap_floor, BOOTSTRAP_FLOORS)
        self.bootstrap_floor = bootstrap_floor
        if not 1 <= int(horizon_steps) <= spec.prediction_steps:
            raise ValueError(f"horizon_steps must be in [1, {spec.prediction_steps}], got {horizon_steps}")
        self.spec = spec
        self.gamma = float(gamma)
        self.prediction = prediction
        self.uncertainty = bool(uncertainty)
        self.horizon_steps = int(horizon_steps)
        if (
            not isinstance(replan_steps, (int, np.integer))
            or isinstance(replan_steps, bool)
            or not (1 <= int(replan_steps) <= self.horizon_steps)
        ):
            raise ValueError(f"replan_steps must be an int in [1, horizon_steps={self.horizon_steps}], got {replan_steps!r}")
        self.replan_steps = int(replan_steps)
        if value_max is not None and not np.isfinite(float(value_max)):
            raise ValueError(f"value_max must be a finite number or None, got {value_max!r}")
        self.value_max = None if value_max is None else float(value_max)
        if value_min is not None and not np.isfinite(float(value_min)):
            raise ValueError(f"value_min must be a finite number or None, got {value_min!r}")
        self.value_min = None if value_min is None else float(value_min)
        if self.value_min is not None and self.value_max is not None and self.value_min > self.value_max:
            raise ValueError(f"value_min ({value_min}) must not exceed value_max ({value_max})")
        self.bootstrap_candidates = check_count("bootstrap_candidates", bootstrap_candidates)
        check_choice("input_inflation", input_inflation, INPUT_INFLATIONS)
        if input_inflation != "propagated" and not self.uncertainty:
            raise ValueError(f"input_inflation={input_inflation!r} needs uncertainty propagation (uncertainty=True)")
        self.input_inflation = input_inflation
        #: the networks' inputs keep the step-0 inflation of the real observations
        self.observed_inputs = input_inflation == "observed"
        self.device = th.device(device)
        self.dtype = dtype
        h = self.horizon_steps
        ego_cov, others_cov = spec.covariances()
        # only the (s, d) block enters the inflation; [H'+1, 2, 2]
        self.ego_cov = th.as_tensor(ego_cov[: h + 1, :2, :2], dtype=dtype, device=self.device)
        self.others_cov = th.as_tensor(others_cov[: h + 1, :2, :2], dtype=dtype, device=self.device)
        self.static_speed = float(spec.uncertainty.static_speed)
        static_cov = spec.static_covariances()
        self.others_static_cov = th.as_tensor(static_cov[: h + 1, :2, :2], dtype=dtype, device=self.device)
        self.k_sigma = float(spec.uncertainty.k_sigma)
        # gamma^k for the predicted rewards k = 1 .. H'-1, and gamma^{H'} for the bootstrap
        self.discounts = th.as_tensor(self.gamma ** np.arange(1, h), dtype=dtype, device=self.device)
        self.bootstrap_discount = self.gamma**h
        # one contiguous [2, 2] per step: the compiled step sees the same input layout for every k
        self._ego_cov_steps = [c.clone() for c in self.ego_cov]
        self._ego_cov0 = self.ego_cov[0].clone()  # the inputs' ego inflation under input_inflation="observed"
        self.compile = bool(compile)
        check_choice("rollout_dtype", rollout_dtype, ROLLOUT_DTYPES)
        self.rollout_dtype = rollout_dtype
        # offsets (k + 1 - j) dt along the plan made at step j, as 0-d tensors (no recompilation per value)
        self._taus = [th.tensor((i + 1) * spec.dt, dtype=dtype, device=self.device) for i in range(self.replan_steps)]
        #: repeated compiled calls skip dynamo's guards (:class:`~sb3_irp.irp.compiled.SeenSignatures`)
        self._guards = SeenSignatures()
        if self.compile:  # each piece becomes its compiled version; the calls in _targets stay the same
            for name in self.PIECES:
                setattr(self, name, CompiledOrEager(name, getattr(self, name)))

    # ------------------------------------------------------------------ pieces
    def _inflate_ego(self, ego: th.Tensor, cov: th.Tensor) -> th.Tensor:
        """Ego ``[..., 9]`` with Minkowski-inflated length/width for the covariance ``cov [..., 2, 2]``."""
        return inflate_ego(ego, cov, self.k_sigma)

    def _inflate_others(self, others: th.Tensor, cov: th.Tensor) -> th.Tensor:
        return inflate_others(others, cov, self.k_sigma)

    def _net_ego(self, ego: th.Tensor, seen: th.Tensor) -> th.Tensor:
        """The ego as the networks see it: ``seen`` (the collision checks' inflation), or under
        ``input_inflation="observed"`` the un-inflated ``ego`` inflated with ``Sigma_0``."""
        return inflate_ego(ego, self._ego_cov0, self.k_sigma) if self.observed_inputs else seen

    # ------------------------------------------------------------------ pure tensor pieces (compiled)
    def prologue(self, ego0, action0, others, mask, road):
        """Others along the horizon (inflated under UP) and the first predicted ego state(s).

        RP: all seen egos ``[B, H'+1, 9]`` and the bootstrap observation. IRP: ``ego_1``, its seen
        (inflated) version and ``o_1``.
        """
        spec, h, dt = self.spec, self.horizon_steps, self.spec.dt
        others = others[:, :, : h + 1].transpose(1, 2)  # [B, H'+1, N, 7]: all world participants
        if self.uncertainty:
            # [H'+1, 1, 2, 2]; [B, H'+1, N, 2, 2] with participants at rest at t (no process noise)
            static_cov = self.others_static_cov[:, None]
            cov = select_covariance(others[:, :1], self.others_cov[:, None], static_cov, self.static_speed)
            raw, others = others, self._inflate_others(others, cov)
            # the networks' inputs: the same boxes, or the step-0 inflation of the real observations
            inputs = self._inflate_others(raw, cov[..., :1, :, :, :]) if self.observed_inputs else others
        else:
            inputs = others
        plan0 = plan(ego0, goal_from_action(action0, ego0, road, spec))
        if self.prediction == "rp":
            taus = dt * th.arange(1, h + 1, dtype=ego0.dtype, device=ego0.device)
            p = Plan(lon=plan0.lon[:, None], lat=plan0.lat[:, None], T=plan0.T[:, None])
            egos = th.cat([ego0[:, None], advance(ego0[:, None], p, taus)], dim=1)  # [B, H'+1, 9]
            seen = self._inflate_ego(egos, self.ego_cov) if self.uncertainty else egos
            return others, seen, observe(self._net_ego(egos[:, h], seen[:, h]), inputs[:, h], mask, road, spec)
        ego1 = advance(ego0, plan0, dt)
        seen0 = self._inflate_ego(ego0, self.ego_cov[0]) if self.uncertainty else ego0
        seen1 = self._inflate_ego(ego1, self.ego_cov[1]) if self.uncertainty else ego1
        obs1 = observe(self._net_ego(ego1, seen1), inputs[:, 1], mask, road, spec)
        bi = batch_innermost
        return others, bi(inputs), bi(mask), bi(road), plan0, ego1, seen0, seen1, obs1

    def replan_step(self, actor, ego, obs, others_next, mask, road, cov_next):
        """Re-plan from ``ego_k`` with ``a_k = pi'(o_k)``: the new plan, ``ego_{k+1}``, its seen version, ``o_{k+1}``."""
        return self._replan(actor, ego, obs, others_next, mask, road, cov_next)

    def replan_two_steps(self, actor, ego, obs, others_a, others_b, mask, road, cov_a, cov_b):
        """Two consecutive re-planning steps (``k`` and ``k + 1``) in one graph: the plan made at ``k + 1``,
        ``ego_{k+2}``, the seen versions of ``ego_{k+1}`` and ``ego_{k+2}``, and ``o_{k+2}``."""
        _, ego_a, seen_a, obs_a = self._replan(actor, ego, obs, others_a, mask, road, cov_a)
        p, ego_b, seen_b, obs_b = self._replan(actor, ego_a, obs_a, others_b, mask, road, cov_b)
        return p, ego_b, seen_a, seen_b, obs_b

    def follow_plan(self, ego_j, p, tau, others_next, mask, road, cov_next):
        """Follow plan ``p`` made at ``ego_j`` for ``tau`` seconds: ``ego_{k+1}``, its seen version, ``o_{k+1}``."""
        return self._follow(ego_j, p, tau, others_next, mask, road, cov_next)

    def _replan(self, actor, ego, obs, others_next, mask, road, cov_next):
        """The body of :meth:`replan_step` (pieces call bodies, not pieces: one graph each)."""
        obs = obs.to(next(actor.parameters()).dtype)
        if self.rollout_dtype == "bfloat16":
            with th.autocast(device_type=obs.device.type, dtype=th.bfloat16):
                action = actor(obs)
        else:
            action = actor(obs)
        p = plan(ego, goal_from_action(action.to(ego.dtype), ego, road, self.spec))
        return (p, *self._follow(ego, p, self._taus[0], others_next, mask, road, cov_next))

    def _follow(self, ego_j, p, tau, others_next, mask, road, cov_next):
        """The body of :meth:`follow_plan`."""
        ego_next = advance(ego_j, p, tau)
        seen = self._inflate_ego(ego_next, cov_next) if self.uncertainty else ego_next
        return ego_next, seen, observe(self._net_ego(ego_next, seen), others_next, mask, road, self.spec)

    def draw_candidates(self, batch: int, device: th.device) -> th.Tensor | None:
        """``[M * batch, 4]`` uniform actions in ``[-1, 1]^4`` for the greedy bootstrap (candidate-major), or
        ``None`` with ``bootstrap_candidates = 0``."""
        if self.bootstrap_candidates == 0:
            return None
        return 2.0 * th.rand((self.bootstrap_candidates * batch, 4), device=device) - 1.0

    def epilogue(self, actor, critic, obs_h, egos, others, mask, road, r0, done, candidates=None):
        """Bootstrap value, predicted rewards ``R_1 .. R_{H'-1}``, termination masks, discounting, terminals."""
        h = self.horizon_steps
        net_dtype = next(actor.parameters()).dtype
        obs_h = obs_h.to(net_dtype)
        q_h = min_q(critic, obs_h, actor(obs_h))
        if candidates is not None:  # the greedy bootstrap: the best of pi'(o_H) and the candidates
            m = candidates.shape[0] // obs_h.shape[0]
            q_c = min_q(critic, obs_h.repeat(m, 1), candidates.to(net_dtype)).reshape(m, obs_h.shape[0])
            q_h = th.maximum(q_h, q_c.amax(dim=0))
        q_h = q_h.to(r0.dtype)
        clipped = th.zeros_like(done)
        if self.value_max is not None:
            clipped = clipped | (q_h > self.value_max)
        if self.value_min is not None:
            clipped = clipped | (q_h < self.value_min)
        if self.value_max is not None or self.value_min is not None:
            q_h = q_h.clamp(min=self.value_min, max=self.value_max)
        floored = th.zeros_like(done)
        if self.bootstrap_floor != "none":
            if self.bootstrap_floor == "cruise":
                floor = cruise_value(egos[:, -1], road, self.spec, self.gamma)
            else:  # the participants at H' ([B, H'+1, N, 7] here)
                floor = follow_value(egos[:, -1], others[:, h], mask, road, self.spec, self.gamma)
            floor = floor.to(q_h.dtype)
            floored = floor > q_h
            q_h = th.maximum(q_h, floor)
        if h > 1:
            rew, collided, offroad = reward(
                egos[:, 1:h], egos[:, 2 : h + 1], others[:, 2 : h + 1], mask[:, None], road[:, None], self.spec
            )  # [B, H'-1]
            term = collided | offroad
            # alive_k: no termination strictly before step k (k = 1 .. H'-1)
            not_before = th.cat([th.ones_like(term[:, :1]), ~term[:, :-1]], dim=1)
            alive = th.cumprod(not_before.to(rew.dtype), dim=1) > 0.5
            predicted = th.where(alive, self.discounts * rew, th.zeros_like(rew)).sum(dim=1)
            first = term & alive
            ended_collision = (first & collided).any(dim=1)
            ended_offroad = (first & offroad & ~collided).any(dim=1)
            boot_alive = ~term.any(dim=1)
        else:
            predicted = th.zeros_like(r0)
            ended_collision = th.zeros_like(done)
            ended_offroad = th.zeros_like(done)
            boot_alive = ~ended_collision
        zero = th.zeros_like(r0)
        valid = ~done
        bootstrap = th.where(boot_alive & valid, self.bootstrap_discount * q_h, zero)
        predicted = th.where(done, zero, predicted)
        clipped = clipped & boot_alive & valid
        floored = floored & boot_alive & valid
        return (
            r0 + predicted + bootstrap,
            predicted,
            bootstrap,
            ended_collision & valid,
            ended_offroad & valid,
            valid,
            clipped,
            floored,
        )

    # ------------------------------------------------------------------ main
    def __call__(self, samples, actor_target, critic_target) -> TargetOutput:
        """The targets of a batch; compiled, a batch of a signature seen before skips dynamo's guards."""
        if not self.compile:
            return self._targets(samples, actor_target, critic_target)
        signature = (
            tuple(samples.ego.shape),
            tuple(samples.others.shape),
            samples.ego.dtype,
            samples.ego.device,
            next(actor_target.parameters()).dtype,
            th.is_grad_enabled(),
            th.is_autocast_enabled(samples.ego.device.type),
        )
        return self._guards(
            (actor_target, critic_target), signature, lambda: self._targets(samples, actor_target, critic_target)
        )

    def _irp_rollout(self, actor, ego0, others, mask, road, p, ego, seen0, seen, obs):
        """IRP's steps ``k = 1 .. H'-1`` after the prologue (``others``, ``mask``, ``road`` batch-innermost;
        ``p`` the plan of ``a_t``, ``ego`` = ``ego_1``, ``obs`` = ``o_1``): the seen egos ``[B, H'+1, 9]``
        and ``o_{H'}``."""
        h, c = self.horizon_steps, self.replan_steps
        covs = self._ego_cov_steps
        seen_list = [seen0, seen]
        ego_j = ego0  # the plan in force, p, was made at ego_j (step j)
        first = 1  # the first step the loop below takes (the pairs before it run two per call)
        while c == 1 and first + 1 < h:  # the paper's IRP: two steps per call
            k = first
            p, ego, seen_a, seen, obs = self.replan_two_steps(
                actor, ego, obs, others[:, k + 1], others[:, k + 2], mask, road, covs[k + 1], covs[k + 2]
            )
            seen_list += [seen_a, seen]
            first += 2
        for k in range(first, h):
            if k % c == 0:  # re-plan with pi'(o_k)
                ego_j = ego
                p, ego, seen, obs = self.replan_step(actor, ego, obs, others[:, k + 1], mask, road, covs[k + 1])
            else:  # keep following the plan made at step j = c * (k // c)
                ego, seen, obs = self.follow_plan(ego_j, p, self._taus[k % c], others[:, k + 1], mask, road, covs[k + 1])
            seen_list.append(seen)
        return th.stack(seen_list, dim=1), obs

    def _targets(self, samples, actor_target, critic_target) -> TargetOutput:
        h, dtype = self.horizon_steps, self.dtype
        if samples.others.shape[2] < h + 1:
            raise ValueError(f"samples hold {samples.others.shape[2] - 1} predicted steps, fewer than horizon_steps={h}")
        net_dtype = next(actor_target.parameters()).dtype  # float32 in training
        ego0, action0, others, mask, road = (
            x.to(dtype) for x in (samples.ego, samples.actions, samples.others, samples.mask, samples.road)
        )
        if self.prediction == "rp":
            others, egos, obs_h = self.prologue(ego0, action0, others, mask, road)
        else:
            others, *first = self.prologue(ego0, action0, others, mask, road)
            egos, obs_h = self._irp_rollout(actor_target, ego0, *first)
        r0 = samples.rewards[:, 0].to(dtype)
        done = samples.dones[:, 0] > 0.5
        candidates = self.draw_candidates(obs_h.shape[0], obs_h.device)
        target, predicted, bootstrap, ended_collision, ended_offroad, valid, clipped, floored = self.epilogue(
            actor_target, critic_target, obs_h, egos, others, mask, road, r0, done, candidates
        )
        return TargetOutput(
            target=target.to(net_dtype)[:, None],
            predicted_return=predicted,
            bootstrap=bootstrap,
            ended_collision=ended_collision,
            ended_offroad=ended_offroad,
            valid=valid,
            obs_h=obs_h,
            ego_h=egos[:, -1],
            clipped=clipped,
            floored=floored,
        )
