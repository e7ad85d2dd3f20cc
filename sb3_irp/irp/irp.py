"""``IRP``: DDPG whose critic target is built from predicted rewards (RP, IRP, with or without UP).

Everything but the critic target is SB3's DDPG (= TD3 with ``policy_delay=1``, no target policy
noise, one critic): exploration, rollout collection, actor update, Polyak averaging, logging, saving.
See ``docs/algorithm.md`` for the maths and :mod:`sb3_irp.irp.targets` for the targets.
"""

from __future__ import annotations

import warnings
from typing import Any, ClassVar, TypeVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3 import DDPG
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule
from stable_baselines3.common.utils import polyak_update
from stable_baselines3.common.vec_env import VecEnvWrapper
from stable_baselines3.td3.policies import TD3Policy
from torch.nn import functional as F

from sb3_irp.common import saving
from sb3_irp.common.actions import executed_actions
from sb3_irp.common.errors import InputError
from sb3_irp.common.validation import (
    check_batch_fits,
    check_choice,
    check_count,
    check_off_policy_args,
    check_positive,
    check_seconds,
)
from sb3_irp.irp.buffer import WORLD_KEYS, WorldReplayBuffer, WorldReplayBufferSamples
from sb3_irp.irp.counterfactual import (
    FirstStep,
    first_step_of,
    rows_at_actions,
    uniform_actions,
    with_counterfactual_actions,
    with_rows,
)
from sb3_irp.irp.guidance import GUIDE_SAMPLERS, GUIDE_TARGETS, best_candidates, guidance_loss, lane_actions
from sb3_irp.irp.rejected import REJECTED_EXTRA, RejectedGoals
from sb3_irp.irp.targets import (
    BOOTSTRAP_FLOORS,
    INPUT_INFLATIONS,
    PREDICTIONS,
    TargetBuilder,
    TargetOutput,
    horizon_steps_from_seconds,
    min_q,
    seconds_to_steps,
)
from sb3_irp.world import observe
from sb3_irp.world.layout import WorldSpec

SelfIRP = TypeVar("SelfIRP", bound="IRP")


def max_return(spec: WorldSpec, gamma: float) -> float | None:
    """``r_max / (1 - gamma)``, the largest discounted return the reward can pay, or ``None`` when a
    penalty weight is positive (the reward is then unbounded above)."""
    w = spec.reward
    penalties = (w.lat_acc, w.lat_jerk, w.long_acc, w.long_jerk, w.d, w.v)
    if any(p > 0 for p in penalties) or gamma >= 1.0:
        return None
    return max(w.no_collision, w.collision, w.offroad) / (1.0 - gamma)


def min_return(spec: WorldSpec, gamma: float) -> float | None:
    """The smallest discounted return the reward can pay, or ``None`` without ``penalty_floor`` (the
    paper's reward, unbounded below) or with a positive penalty weight.

    With a floor every step on the road pays ``> 0`` and the step that ends the episode pays exactly
    ``collision`` or ``offroad`` (:func:`sb3_irp.world.reward`), so no return is below
    ``min(collision, offroad, 0)`` (-5 by default), which is also the most an ending pays: a bootstrap
    clipped below at this value never ranks ending above going on.
    """
    w = spec.reward
    if w.penalty_floor is None or max_return(spec, gamma) is None:
        return None
    return min(w.collision, w.offroad, 0.0)


def _as_world_spec(spec: Any) -> WorldSpec:
    if isinstance(spec, WorldSpec):
        return spec
    if isinstance(spec, dict):
        return WorldSpec.from_dict(spec)
    raise TypeError(f"world_spec must be a WorldSpec or its dict, got {type(spec).__name__}")


def world_features(world: dict[str, np.ndarray], spec: WorldSpec) -> np.ndarray:
    """The observation the env builds from ``world`` (leading dims allowed): :func:`~sb3_irp.world.observe`
    of step 0 with the step-0 covariances (used iff ``spec.inflate_observation``), in the world's dtype
    (float32 for an env's world: the env's own computation, bit for bit)."""
    ego, others, mask, road = (np.asarray(world[k]) for k in WORLD_KEYS)
    covs = [c[0] for c in spec.covariances()] if spec.inflate_observation else [None, None]
    return observe(ego, others[..., 0, :], mask, road, spec, *covs)


class IRP(saving.CrashSafeSaving, DDPG):
    """DDPG with reward prediction in the critic target (paper Sec. 3).

    :param prediction: ``"rp"`` (roll the plan of ``a_t`` forward, Eq. rp_4) or ``"irp"`` (re-plan
        with the target actor at every predicted step, Eq. irp / Algorithm 1)
    :param uncertainty: uncertainty propagation (UP): Minkowski-inflated boxes in the predicted
        observations and collision checks; requires an env with ``uncertainty`` on
        (``world_spec.inflate_observation``), and conversely
    :param horizon: prediction horizon ``T`` in seconds; a multiple of the env's ``dt``, at most the
        env's stored prediction horizon
    :param compile_targets: ``torch.compile`` the world-model arithmetic of the targets (about 4x less
        time in it; the first update compiles for ~30 s with an empty inductor cache, a few s with a warm one;
        falls back to eager if compiling fails)
    :param rollout_dtype: ``"float32"`` (default, exact) or ``"bfloat16"`` (the target actor's forwards
        in the IRP re-planning loop under bf16 autocast: ~1.5x faster IRP updates on CPUs with bf16
        matrix units, at ~1e-2 deviations of the predicted actions)
    :param replan_period: IRP only: seconds between the target actor's re-plans inside the predicted
        rollout; each plan (``a_t``'s first) is followed for this long. ``None`` (default) is the env's
        ``dt``, the paper's IRP; ``horizon`` gives RP's target. A multiple of ``dt`` in ``[dt, horizon]``.
        See ``docs/algorithm.md`` ("Re-planning period" and "Implementation choices"): re-planning every
        ``dt``, the target is nearly affine in ``a_t`` (it moves the car for one ``dt``) and the actor
        saturates at the bounds.
    :param clip_bootstrap: clip the bootstrap value ``Q'(o_{H'}, pi'(o_{H'}))`` to the returns the reward
        can pay: from above at ``r_max / (1 - gamma)`` (:func:`max_return`) and, with the reward's
        ``penalty_floor``, from below at :func:`min_return` (-5 by default). A value outside is the
        critic's extrapolation, which can feed on itself and diverge even with two critics, upward and
        downward (``docs/algorithm.md``, "Bootstrap clip"). Not in the paper; ``False`` is the paper's
        target. Needs a reward bounded above (no positive penalty weight); without a floor only the
        upper clip applies.
    :param counterfactual_actions: ``M``: every critic update also fits ``Q`` at ``M`` actions per sampled
        transition drawn uniformly in ``[-1, 1]^4``, with targets from the same world model (the first
        reward predicted instead of received; :mod:`sb3_irp.irp.counterfactual`). ``0`` (default) is the
        paper's update, at the stored actions only. Not in the paper.
    :param rejected_goals: ``K``: with the env's safety filter on (config ``safety_filter``), every goal the filter
        replaced is kept with the world of its ``s_t`` in a side buffer, and every critic update also fits ``Q`` at
        ``K`` of them drawn uniformly, with world-model targets (the first reward predicted;
        :mod:`sb3_irp.irp.rejected`): the critic learns what the goals the actor proposes do where the filter
        would not let them run. ``0`` (default) fits ``Q`` at the executed goals only. Not in the paper.
    :param bootstrap_candidates: ``M``: the bootstrap value at the horizon's end is the best of
        ``Q'(o_H', pi'(o_H'))`` and ``Q'`` at ``M`` uniform actions (a greedy bootstrap, as in Q-learning over
        sampled actions); ``0`` (default) is the paper's ``pi'`` alone (:class:`~sb3_irp.irp.targets.TargetBuilder`).
        Not in the paper.
    :param bootstrap_floor: ``"none"`` (default, the paper's bootstrap), ``"cruise"`` or ``"follow"``.
        ``"cruise"``: the bootstrap value is never taken below the value of cruising on at the horizon's end
        on a free road, back in the target lane (:func:`~sb3_irp.world.reward.cruise_value`, the lattice
        planner's tail): a pass pays only after the prediction horizon, and a ``Q'`` learned from a policy
        that follows does not know it
        (:class:`~sb3_irp.irp.targets.TargetBuilder`). ``"follow"``: the same with the predicted participants
        at the horizon's end (:func:`~sb3_irp.world.reward.follow_value`: never faster than the leader of the
        ego's lane; from another lane, back to the target lane behind its leader or once past it). The
        guide's candidates are scored with the same floor. Not in the paper.
    :param guide_candidates: ``M``: every actor update also regresses the actor toward the best of its own
        action and ``M`` uniform actions under the world-model target, weighted by the target's gain over its
        own (:mod:`sb3_irp.irp.guidance`). ``0`` (default) is DDPG's actor update. Not in the paper.
    :param guide_weight: ``w`` of that regression, per unit of return (only with ``guide_candidates > 0``)
    :param guide_target: the target that scores the candidates: ``"own"`` (default) this model's critic
        target; ``"held"`` RP's target with this model's uncertainty settings, each candidate goal held for
        the whole horizon (for IRP a candidate otherwise acts for one re-planning period only, and the
        search sees a pass only as far as ``pi'`` continues it). The same for RP.
    :param guide_sampler: how the ``M`` candidates are drawn: ``"uniform"`` (default) uniformly in
        ``[-1, 1]^4``; ``"lanes"`` with ``a_T`` and ``a_v`` uniform, ``a_s = 0`` (the constant-acceleration
        distance) and ``d_target`` a lane centre drawn uniformly among the road's lanes: the lattice
        planner's grid (``sb3_irp.policies.lattice``) sampled at random, where a uniform ``a_d`` rarely ends a
        plan in another lane's centre (:func:`~sb3_irp.irp.guidance.lane_actions`).
    :param input_inflation: UP only: the boxes in the networks' inputs ``o_k`` at predicted steps.
        ``"propagated"`` (default, the paper's Algorithm 1) inflates them with the propagated covariance
        ``Sigma_k``, as the collision checks do; ``"observed"`` keeps the step-0 inflation ``Sigma_0`` that
        every real, and so every stored, observation has, and ``Sigma_k`` enters the collision checks only
        (``docs/algorithm.md``, "Inflation in the networks' inputs"). Not in the paper.

    The env must expose ``world_spec`` (a :class:`~sb3_irp.world.layout.WorldSpec`) and put
    ``info["world"]`` in every reset and step info. The other arguments are DDPG's.
    """

    policy_aliases: ClassVar = DDPG.policy_aliases
    #: completed episodes (most recent first) used for ``train/critic_error``
    critic_error_episodes: ClassVar[int] = 20
    critic_error_max_transitions: ClassVar[int] = 5000
    #: ``train()`` warns when a target leaves ``[min_return, max_return]`` by more than this fraction of the bound
    divergence_slack: ClassVar[float] = 0.1

    def __init__(
        self,
        policy: str | type[TD3Policy],
        env: GymEnv | str,
        learning_rate: float | Schedule = 1e-3,
        buffer_size: int = 1_000_000,
        learning_starts: int = 100,
        batch_size: int = 256,
        tau: float = 0.005,
        gamma: float = 0.99,
        train_freq: int | tuple[int, str] = 1,
        gradient_steps: int = 1,
        action_noise: ActionNoise | None = None,
        replay_buffer_class: type[ReplayBuffer] | None = None,
        replay_buffer_kwargs: dict[str, Any] | None = None,
        optimize_memory_usage: bool = False,
        prediction: str = "irp",
        uncertainty: bool = False,
        horizon: float = 3.0,
        compile_targets: bool = True,
        rollout_dtype: str = "float32",
        replan_period: float | None = None,
        clip_bootstrap: bool = True,
        counterfactual_actions: int = 0,
        rejected_goals: int = 0,
        bootstrap_candidates: int = 0,
        bootstrap_floor: str = "none",
        guide_candidates: int = 0,
        guide_weight: float = 1.0,
        guide_target: str = "own",
        guide_sampler: str = "uniform",
        input_inflation: str = "propagated",
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ):
        # one-line errors naming the bad argument, before SB3 builds anything (SB3 accepts some silently)
        check_off_policy_args(
            learning_rate=learning_rate,
            buffer_size=buffer_size,
            learning_starts=learning_starts,
            batch_size=batch_size,
            tau=tau,
            gamma=gamma,
            gradient_steps=gradient_steps,
        )
        check_seconds("horizon", horizon)
        check_count("counterfactual_actions", counterfactual_actions)
        check_count("rejected_goals", rejected_goals)
        check_count("bootstrap_candidates", bootstrap_candidates)
        check_count("guide_candidates", guide_candidates)
        check_positive("guide_weight", guide_weight)
        check_choice("guide_target", guide_target, GUIDE_TARGETS)
        check_choice("guide_sampler", guide_sampler, GUIDE_SAMPLERS)
        if replan_period is not None:
            check_seconds("replan_period", replan_period)
        check_choice("input_inflation", input_inflation, INPUT_INFLATIONS)
        check_choice("bootstrap_floor", bootstrap_floor, BOOTSTRAP_FLOORS)
        super().__init__(
            policy=policy,
            env=env,
            learning_rate=learning_rate,
            buffer_size=buffer_size,
            learning_starts=learning_starts,
            batch_size=batch_size,
            tau=tau,
            gamma=gamma,
            train_freq=train_freq,
            gradient_steps=gradient_steps,
            action_noise=action_noise,
            replay_buffer_class=replay_buffer_class,
            replay_buffer_kwargs=replay_buffer_kwargs,
            optimize_memory_usage=optimize_memory_usage,
            tensorboard_log=tensorboard_log,
            policy_kwargs=policy_kwargs,
            verbose=verbose,
            seed=seed,
            device=device,
            _init_setup_model=False,
        )
        self.prediction = prediction
        self.uncertainty = uncertainty
        self.horizon = horizon
        self.compile_targets = compile_targets
        self.rollout_dtype = rollout_dtype
        self.replan_period = replan_period
        self.clip_bootstrap = clip_bootstrap
        self.counterfactual_actions = int(counterfactual_actions)
        self.rejected_goals = int(rejected_goals)
        self.bootstrap_candidates = int(bootstrap_candidates)
        self.bootstrap_floor = bootstrap_floor
        self.guide_candidates = int(guide_candidates)
        self.guide_weight = float(guide_weight)
        self.guide_target = guide_target
        self.guide_sampler = guide_sampler
        self.input_inflation = input_inflation
        #: IRP re-planning period in policy steps (from ``replan_period``)
        self.replan_steps: int = 1
        #: the divergence warning of ``train()`` was given (once per model)
        self._warned_divergence = False
        #: the env's WorldSpec as a dict (saved with the model, so a model loads without an env)
        self.world_spec_dict: dict | None = None
        self.horizon_steps: int | None = None
        self._world_spec: WorldSpec | None = None
        self._target_builder: TargetBuilder | None = None
        #: the builder that scores the guide's candidates (``_target_builder`` unless ``guide_target="held"``)
        self._guide_builder: TargetBuilder | None = None
        #: the predicted first reward of counterfactual and guide rows (compiled with ``compile_targets``)
        self._first_step: FirstStep | None = None
        #: the goals the env's safety filter rejected (``rejected_goals > 0``; built in ``_setup_model``)
        self._rejected: RejectedGoals | None = None
        #: world of ``_last_obs`` per env (dict of ``[n_envs, ...]`` arrays)
        self._last_world: dict[str, np.ndarray] | None = None
        if _init_setup_model:
            self._setup_model()

    # ------------------------------------------------------------------ setup and checks
    def _resolve_world_spec(self, env) -> WorldSpec:
        if env is not None:
            try:
                spec = env.get_attr("world_spec")[0]
            except AttributeError as e:
                raise ValueError(
                    "IRP needs an environment exposing `world_spec` (a sb3_irp.world.WorldSpec, e.g. the envs of `envs/`) "
                    "and putting info['world'] in every reset/step info; this env has no `world_spec`."
                ) from e
            if spec is None:
                raise ValueError("The env's `world_spec` is None: IRP needs the env's WorldSpec")
            return _as_world_spec(spec)
        if self.world_spec_dict is not None:
            return WorldSpec.from_dict(self.world_spec_dict)
        raise ValueError("IRP needs an env (exposing `world_spec`) or a saved world_spec to build its targets")

    def _check_config(self, spec: WorldSpec) -> None:
        check_choice("prediction", self.prediction, PREDICTIONS)
        if not isinstance(self.uncertainty, (bool, np.bool_)):
            raise ValueError(f"uncertainty must be a bool, got {self.uncertainty!r}")
        self.horizon_steps = horizon_steps_from_seconds(self.horizon, spec)
        self.replan_steps = self._replan_steps(spec)
        if not isinstance(self.clip_bootstrap, (bool, np.bool_)):
            raise ValueError(f"clip_bootstrap must be a bool, got {self.clip_bootstrap!r}")
        if self.clip_bootstrap and max_return(spec, self.gamma) is None:
            raise ValueError(
                "clip_bootstrap=True clips Q' at the largest return r_max / (1 - gamma), but this reward is unbounded "
                "above (a positive penalty weight, or gamma >= 1): use clip_bootstrap=False"
            )
        if self.input_inflation != "propagated" and not self.uncertainty:
            raise ValueError(
                f"input_inflation={self.input_inflation!r} is an option of uncertainty propagation (uncertainty=True)"
            )
        if self.uncertainty and not spec.inflate_observation:
            raise ValueError(
                "IRP(uncertainty=True) needs observations with Minkowski-inflated sizes: turn the env's `uncertainty` "
                "config on (world_spec.inflate_observation is False)."
            )
        if not self.uncertainty and spec.inflate_observation:
            raise ValueError(
                "The env's observations are Minkowski-inflated (world_spec.inflate_observation) but uncertainty=False: "
                "the predicted observations would not match the real ones; use uncertainty=True or turn the env's "
                "`uncertainty` config off."
            )
        space = self.action_space
        if not (
            isinstance(space, spaces.Box)
            and space.shape == (4,)
            and np.allclose(space.low, -1.0)
            and np.allclose(space.high, 1.0)
        ):
            raise ValueError(f"IRP needs the goal action space Box(-1, 1, (4,)) (env config action='goal'), got {space}")
        obs_space = self.observation_space
        if not (isinstance(obs_space, spaces.Box) and obs_space.shape == (spec.obs_dim,)):
            raise ValueError(
                f"IRP needs the feature observation Box(({spec.obs_dim},)) of world_spec, got {obs_space} "
                "(no frame stacking or dict observations: observations are rebuilt with f)"
            )
        if self._vec_normalize_env is not None:
            raise ValueError(
                "IRP cannot be used with VecNormalize: predicted observations are rebuilt with f (fixed scaling inside f)."
            )
        if self.optimize_memory_usage:
            raise ValueError("IRP does not support optimize_memory_usage=True (WorldReplayBuffer)")

    def _replan_steps(self, spec: WorldSpec) -> int:
        period = self.replan_period
        if period is None:
            return 1
        if self.prediction != "irp":
            raise ValueError(f"replan_period is an IRP option (prediction='irp'), got prediction={self.prediction!r}")
        steps = seconds_to_steps("replan_period", period, spec.dt)
        if steps > self.horizon_steps:
            raise ValueError(f"replan_period={period} s is longer than the horizon={self.horizon} s")
        return steps

    def _setup_model(self) -> None:
        spec = self._resolve_world_spec(self.env)
        self._check_config(spec)
        self._world_spec = spec
        self.world_spec_dict = spec.to_dict()
        if self.replay_buffer_class is None:
            self.replay_buffer_class = WorldReplayBuffer
        if not (isinstance(self.replay_buffer_class, type) and issubclass(self.replay_buffer_class, WorldReplayBuffer)):
            raise ValueError(
                f"IRP needs a WorldReplayBuffer (sub)class as replay_buffer_class, not {self.replay_buffer_class}"
            )
        self.replay_buffer_kwargs = dict(self.replay_buffer_kwargs or {})
        self.replay_buffer_kwargs.pop("max_others", None)  # the former name of world_slots (older saved models)
        self.replay_buffer_kwargs.update(world_slots=spec.world_slots, prediction_steps=spec.prediction_steps)
        super()._setup_model()
        if self.rejected_goals > 0:
            self._rejected = RejectedGoals(
                self.buffer_size,
                self.observation_space,
                self.action_space,
                spec.world_slots,
                spec.prediction_steps,
                device=self.device,
            )
        self._build_targets()

    def _build_targets(self) -> None:
        assert self._world_spec is not None and self.horizon_steps is not None

        def builder(prediction: str, replan_steps: int) -> TargetBuilder:
            return TargetBuilder(
                self._world_spec,
                self.gamma,
                prediction,
                bool(self.uncertainty),
                self.horizon_steps,
                device=self.device,
                compile=bool(self.compile_targets),
                rollout_dtype=self.rollout_dtype,
                replan_steps=replan_steps,
                value_max=max_return(self._world_spec, self.gamma) if self.clip_bootstrap else None,
                value_min=min_return(self._world_spec, self.gamma) if self.clip_bootstrap else None,
                bootstrap_candidates=self.bootstrap_candidates,
                input_inflation=self.input_inflation,
                bootstrap_floor=self.bootstrap_floor,
            )

        self._target_builder = builder(self.prediction, self.replan_steps)
        # a second builder only where it scores differently and is used
        held = self.guide_target == "held" and self.prediction != "rp" and self.guide_candidates > 0
        self._guide_builder = builder("rp", 1) if held else self._target_builder
        self._first_step = first_step_of(self._world_spec, compile=bool(self.compile_targets))

    def set_env(self, env: GymEnv, force_reset: bool = True) -> None:
        super().set_env(env, force_reset=force_reset)
        spec = self._resolve_world_spec(self.env)
        if self.world_spec_dict is not None and spec.to_dict() != self.world_spec_dict:
            warnings.warn(
                "The new env's world_spec differs from the one the model was trained with; using the new one", stacklevel=2
            )
        self._check_config(spec)
        self._world_spec = spec
        self.world_spec_dict = spec.to_dict()
        self._build_targets()

    @property
    def world_spec(self) -> WorldSpec:
        assert self._world_spec is not None
        return self._world_spec

    @property
    def target_builder(self) -> TargetBuilder:
        """The :class:`~sb3_irp.irp.targets.TargetBuilder` that computes this model's critic targets
        (RP, IRP or IRP+UP with this model's horizon, re-planning period and bootstrap clip;
        ``docs/algorithm.md``, "The targets"). Rebuilt by ``set_env`` and ``load``, so do not keep it
        across them."""
        assert self._target_builder is not None, "the targets are built in _setup_model"
        return self._target_builder

    def critic_targets(
        self,
        samples: WorldReplayBufferSamples,
        actor_target: th.nn.Module | None = None,
        critic_target: th.nn.Module | None = None,
    ) -> TargetOutput:
        """The critic targets ``y_t`` of a batch of buffer samples, as ``train()`` computes them, without
        gradients: ``target`` ``[B, 1]`` and the diagnostics of :class:`~sb3_irp.irp.targets.TargetOutput`
        (the predicted return ``sum_k gamma^k alive_k R_k``, the bootstrap, how each rollout ended).

        :param samples: ``WorldReplayBufferSamples`` (``self.replay_buffer.sample(n)``)
        :param actor_target: the policy ``pi'`` that re-plans in the predicted rollout (default: this model's
            ``actor_target``); another model's networks evaluate the same target with another ``pi'``
        :param critic_target: the critic ``Q'`` of the bootstrap (default: this model's ``critic_target``)
        """
        with th.no_grad():
            return self.target_builder(
                samples,
                self.actor_target if actor_target is None else actor_target,
                self.critic_target if critic_target is None else critic_target,
            )

    def _excluded_save_params(self) -> list[str]:
        excluded = ["_world_spec", "_target_builder", "_guide_builder", "_first_step", "_rejected"]
        return [*super()._excluded_save_params(), *excluded]

    # ------------------------------------------------------------------ save / load
    @classmethod
    def load(cls, path: Any, env: GymEnv | None = None, *args: Any, **kwargs: Any) -> Any:  # type: ignore[override]
        """SB3's ``load``, after checking that ``path`` is a complete IRP model (one-line :class:`InputError`
        naming the file otherwise: a truncated zip, another algorithm's model)."""
        if isinstance(path, (str, bytes)) or hasattr(path, "__fspath__"):
            data = saving.read_model_data(path)
            if "prediction" not in data or "world_spec_dict" not in data:
                algo = (data.get("zoo_meta") or {}).get("algo") if isinstance(data.get("zoo_meta"), dict) else None
                kind = f"a {algo!r} model" if algo else "a model of another algorithm"
                raise InputError(
                    f"{path} is {kind}, not an IRP model (it has no IRP settings: prediction, world_spec_dict); "
                    "load it with its own class, e.g. stable_baselines3.DDPG.load"
                )
        return super().load(path, env, *args, **kwargs)

    def _replay_extras(self) -> dict[str, ReplayBuffer]:
        """The side buffer of rejected goals (``rejected_goals > 0``), saved in the replay buffer's file."""
        return {REJECTED_EXTRA: self._rejected.buffer} if self._rejected is not None else {}

    def _restore_replay_extras(self, extras: dict[str, ReplayBuffer], where: str) -> None:
        """With ``rejected_goals > 0``, the side buffer saved with the replay buffer; a file without one (saved
        with ``rejected_goals=0``, or by SB3) leaves it empty, with a warning. A side buffer in the file is
        ignored when this model keeps none."""
        if self._rejected is None:
            return
        side = extras.get(REJECTED_EXTRA)
        if side is None:
            warnings.warn(
                f"{where} holds no rejected goals (saved with rejected_goals=0?): the side buffer starts empty",
                stacklevel=3,
            )
            return
        self._check_replay_buffer(side, f"{where} (rejected goals)")
        self._rejected.buffer = side

    def _check_replay_buffer(self, buffer: ReplayBuffer, where: str) -> None:
        if not isinstance(buffer, WorldReplayBuffer):
            raise InputError(f"{where} holds a {type(buffer).__name__}; IRP needs a WorldReplayBuffer saved by an IRP model")
        if self._world_spec is not None:
            want = (self._world_spec.world_slots, self._world_spec.prediction_steps)
            got = (buffer.world_slots, buffer.prediction_steps)
            if None not in got and got != want:
                raise InputError(
                    f"{where}: the buffer stores N={got[0]} participants over H={got[1]} steps, "
                    f"the model's env N={want[0]}, H={want[1]}"
                )

    # ------------------------------------------------------------------ world bookkeeping
    def _world_from_infos(self, infos: list[dict[str, Any]], where: str) -> dict[str, np.ndarray]:
        worlds = []
        for i, info in enumerate(infos):
            world = None if info is None else info.get("world")
            if world is None:
                raise ValueError(
                    f"IRP needs info['world'] in every {where} info (env {i} has none): use an env of `envs/`, which "
                    "describes the world the observation was built from."
                )
            worlds.append(world)
        return {k: np.stack([np.asarray(w[k], dtype=np.float32) for w in worlds]) for k in WORLD_KEYS}

    def _reset_infos(self) -> list[dict[str, Any]]:
        """``reset_infos`` of the innermost VecEnv: a ``VecEnvWrapper`` (e.g. ``VecMonitor``) has its own,
        never-filled ``reset_infos`` list that shadows the wrapped env's."""
        venv = self.env
        while isinstance(venv, VecEnvWrapper):
            venv = venv.venv
        return venv.reset_infos  # type: ignore[union-attr]

    def _check_world_matches_obs(self, obs: np.ndarray, world: dict[str, np.ndarray]) -> None:
        expected = world_features(world, self.world_spec)
        err = float(np.max(np.abs(expected - np.asarray(obs, dtype=np.float64)))) if expected.size else 0.0
        if not err <= 1e-3:
            raise ValueError(
                f"The env's observation differs from f(info['world']) by {err:.3g}: IRP rebuilds observations with f, "
                "so the env must emit obs = sb3_irp.world.observe(world at step 0) "
                "(inflated iff world_spec.inflate_observation)."
            )

    def _setup_learn(
        self,
        total_timesteps: int,
        callback: MaybeCallback = None,
        reset_num_timesteps: bool = True,
        tb_log_name: str = "run",
        progress_bar: bool = False,
    ):
        will_reset = reset_num_timesteps or self._last_obs is None
        out = super()._setup_learn(total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar)
        assert self.env is not None
        if not will_reset and self._last_world is None:
            # the world of the kept _last_obs is unknown: start fresh episodes
            self._last_obs = self.env.reset()  # type: ignore[assignment]
            will_reset = True
        if will_reset:
            self._last_world = self._world_from_infos(self._reset_infos(), "reset")
            self._check_world_matches_obs(self._last_obs, self._last_world)  # type: ignore[arg-type]
        return out

    def _store_transition(
        self,
        replay_buffer: ReplayBuffer,
        buffer_action: np.ndarray,
        new_obs: np.ndarray | dict[str, np.ndarray],
        reward: np.ndarray,
        dones: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        assert self._last_world is not None, "IRP._last_world is not set (call learn())"
        assert self.env is not None
        replay_buffer.pending_world = self._last_world  # type: ignore[attr-defined]
        if self._rejected is not None:
            # the policy's goals where the filter replaced them (no VecNormalize: _last_obs is the original)
            self._rejected.add(self._last_obs, buffer_action, self._last_world, infos)  # type: ignore[arg-type]
        # the executed action: the env's safety filter may have replaced the policy's (sb3_irp.common.actions)
        buffer_action = executed_actions(buffer_action, infos)
        super()._store_transition(replay_buffer, buffer_action, new_obs, reward, dones, infos)
        # world of the new _last_obs: s_{t+1}, or the first state of the next episode after an auto-reset
        reset_infos = self._reset_infos()
        next_infos = [reset_infos[i] if done else infos[i] for i, done in enumerate(dones)]
        self._last_world = self._world_from_infos(next_infos, "step/reset")

    # ------------------------------------------------------------------ training
    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        # Same structure as TD3.train (policy_delay=1, no target policy noise: DDPG); only the target differs.
        self.policy.set_training_mode(True)
        self._update_learning_rate([self.actor.optimizer, self.critic.optimizer])
        assert self._target_builder is not None and self._first_step is not None

        actor_losses, critic_losses = [], []
        target_means, target_maxes, target_mins, predicted_means = [], [], [], []
        collision_fracs, offroad_fracs, clipped_fracs, floored_fracs = [], [], [], []
        guide_gaps, guide_moved = [], []
        for _ in range(gradient_steps):
            self._n_updates += 1
            replay_data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)  # type: ignore[union-attr]

            with th.no_grad():
                # the stored rows first, then the counterfactual ones (none by default)
                batch = with_counterfactual_actions(replay_data, self.counterfactual_actions, self._first_step)
                if self._rejected is not None and self._rejected.size() >= self.rejected_goals:
                    batch = with_rows(batch, self._rejected.sample(self.rejected_goals, self._first_step))
                out = self._target_builder(batch, self.actor_target, self.critic_target)
                target_q_values = out.target
                out = TargetOutput(*(x[: replay_data.actions.shape[0]] for x in out))  # diagnostics: stored rows

            current_q_values = self.critic(batch.observations, batch.actions)
            critic_loss = sum(F.mse_loss(current_q, target_q_values) for current_q in current_q_values)
            assert isinstance(critic_loss, th.Tensor)
            critic_losses.append(critic_loss.item())

            self.critic.optimizer.zero_grad()
            critic_loss.backward()
            self.critic.optimizer.step()

            if self._n_updates % self.policy_delay == 0:
                pi = self.actor(replay_data.observations)
                actor_loss = -self.critic.q1_forward(replay_data.observations, pi).mean()
                if self.guide_candidates > 0:
                    a_star, gap = self._guide(replay_data, pi.detach())
                    actor_loss = actor_loss + self.guide_weight * guidance_loss(pi, a_star, gap)
                    guide_gaps.append(gap.mean().item())
                    guide_moved.append((gap > 0).float().mean().item())
                actor_losses.append(actor_loss.item())

                self.actor.optimizer.zero_grad()
                actor_loss.backward()
                self.actor.optimizer.step()

                polyak_update(self.critic.parameters(), self.critic_target.parameters(), self.tau)
                polyak_update(self.actor.parameters(), self.actor_target.parameters(), self.tau)
                polyak_update(self.critic_batch_norm_stats, self.critic_batch_norm_stats_target, 1.0)
                polyak_update(self.actor_batch_norm_stats, self.actor_batch_norm_stats_target, 1.0)

            valid = out.valid
            n_valid = max(int(valid.sum()), 1)
            target_means.append(out.target.mean().item())
            target_maxes.append(out.target.max().item())
            target_mins.append(out.target.min().item())
            predicted_means.append((out.predicted_return.sum() / n_valid).item())
            collision_fracs.append(out.ended_collision.sum().item() / n_valid)
            offroad_fracs.append(out.ended_offroad.sum().item() / n_valid)
            clipped_fracs.append(out.clipped.sum().item() / n_valid)
            floored_fracs.append(out.floored.sum().item() / n_valid)

        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        if len(actor_losses) > 0:
            self.logger.record("train/actor_loss", np.mean(actor_losses))
        self.logger.record("train/critic_loss", np.mean(critic_losses))
        self.logger.record("train/target_mean", np.mean(target_means))
        self.logger.record("train/target_max", np.max(target_maxes))
        self.logger.record("train/target_min", np.min(target_mins))
        self._warn_if_diverging(float(np.max(target_maxes)), float(np.min(target_mins)))
        self.logger.record("train/predicted_return_mean", np.mean(predicted_means))
        self.logger.record("train/predicted_collision_frac", np.mean(collision_fracs))
        self.logger.record("train/predicted_offroad_frac", np.mean(offroad_fracs))
        if self.clip_bootstrap:
            self.logger.record("train/bootstrap_clipped_frac", np.mean(clipped_fracs))
        if self.bootstrap_floor != "none":
            self.logger.record("train/bootstrap_floored_frac", np.mean(floored_fracs))
        if self._rejected is not None:
            self.logger.record("train/rejected_goals_stored", self._rejected.size())
        if guide_gaps:
            self.logger.record("train/guide_gap_mean", np.mean(guide_gaps))
            self.logger.record("train/guide_improved_frac", np.mean(guide_moved))

    @th.no_grad()
    def _guide(self, samples: WorldReplayBufferSamples, own: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """``(a_star [B, 4], gap [B])`` of :mod:`sb3_irp.irp.guidance`: the best of the actor's actions
        ``own = pi(s) [B, 4]`` and ``guide_candidates`` actions drawn by the ``guide_sampler`` under the
        ``guide_target``, and its gain over ``pi(s)``."""
        b, m = samples.actions.shape[0], self.guide_candidates
        if self.guide_sampler == "lanes":
            drawn = lane_actions(samples.ego.repeat(m, 1), samples.road.repeat(m, 1), self._world_spec).to(own.dtype)
        else:
            drawn = uniform_actions(m * b, own)
        candidates = th.cat([own, drawn], dim=0)
        assert self._guide_builder is not None and self._first_step is not None
        rows = rows_at_actions(samples, candidates, self._first_step)
        y = self._guide_builder(rows, self.actor_target, self.critic_target).target.reshape(-1, b)
        return best_candidates(y, candidates.reshape(y.shape[0], b, -1))

    def _warn_if_diverging(self, target_max: float, target_min: float) -> None:
        """Warn (once per model) when a critic target leaves the returns the reward can pay by more than
        ``divergence_slack`` (a fraction of the bound).

        With every penalty weight ``<= 0`` a step pays at most ``r_max = max(no_collision, collision,
        offroad)``, so no return exceeds ``r_max / (1 - gamma)``; with a ``penalty_floor`` none is below
        :func:`min_return`. A target outside is the critic's extrapolation feeding on itself (the
        bootstrap ``Q'(o_H', pi'(o_H'))`` at predicted states the buffer never visits, see
        ``docs/algorithm.md``, "Bootstrap clip"). The upward case shows up without a clip
        (``clip_bootstrap=False``); a downward one also with it, when the floor is off.
        """
        if self._warned_divergence or self._world_spec is None:
            return
        upper = max_return(self._world_spec, self.gamma)
        lower = min_return(self._world_spec, self.gamma)
        # the slack: near the bound (a policy that earns ~r_max every step), the critic's own
        # approximation error puts single targets slightly above it without diverging
        message = None
        if upper is not None and target_max > upper + self.divergence_slack * abs(upper):
            message = f"a critic target ({target_max:.3g}) exceeds the largest achievable return "
            message += f"r_max / (1 - gamma) = {upper:.3g}"
        elif lower is not None and target_min < lower - self.divergence_slack * abs(lower):
            message = f"a critic target ({target_min:.3g}) is below the smallest achievable return {lower:.3g}"
        if message is not None:
            self._warned_divergence = True
            warnings.warn(
                f"IRP: {message} by more than {100 * self.divergence_slack:.0f}%: "
                "the critic is diverging. clip_bootstrap=True, clipped double Q "
                "(policy_kwargs=dict(n_critics=2)) or a lower learning rate usually cure it; see docs/algorithm.md.",
                stacklevel=2,
            )

    # ------------------------------------------------------------------ critic error vs realized returns
    def critic_error(self, n_episodes: int | None = None, max_transitions: int | None = None) -> dict[str, float] | None:
        """Mean ``Q(s_t, a_t) - G_t`` over the transitions of the last completed episodes in the buffer.

        ``G_t = sum_j gamma^(j-t) r_j`` to the episode's end; a terminated episode ends with its last
        reward, a truncated one (time limit or goal) is bootstrapped with ``gamma Q(s_end, pi(s_end))``
        like SB3 bootstraps truncations. The returns are those of the behaviour (noisy) policy, so the
        error also contains the exploration noise's effect. ``None`` when no episode is complete.
        """
        buf = self.replay_buffer
        if buf is None or buf.size() == 0:
            return None
        n_episodes = n_episodes or self.critic_error_episodes
        max_transitions = max_transitions or self.critic_error_max_transitions
        n = buf.buffer_size
        order = np.arange(buf.pos, buf.pos + n) % n if buf.full else np.arange(buf.pos)
        episodes = []  # (end position in chronological order, env, chronological indices)
        for e in range(buf.n_envs):
            dones = buf.dones[order, e] > 0.5
            ends = np.flatnonzero(dones)
            starts = np.concatenate([[0], ends[:-1] + 1])
            for a, b in zip(starts, ends, strict=True):
                if a == 0 and buf.full:
                    continue  # the beginning of this episode was overwritten
                episodes.append((b, e, order[a : b + 1]))
        if not episodes:
            return None
        episodes.sort(key=lambda x: x[0], reverse=True)
        chosen, total = [], 0
        for _, e, idx in episodes[:n_episodes]:
            if total and total + len(idx) > max_transitions:
                break
            chosen.append((e, idx))
            total += len(idx)
        gamma = self.gamma
        obs, act, ret = [], [], []
        with th.no_grad():
            for e, idx in chosen:
                r = buf.rewards[idx, e].astype(np.float64)
                last = idx[-1]
                tail = 0.0
                if buf.timeouts[last, e] > 0.5:
                    next_obs = th.as_tensor(buf.next_observations[last, e][None], device=self.device)
                    tail = float(min_q(self.critic, next_obs, self.actor(next_obs))[0])
                g = np.empty_like(r)
                acc = tail
                for j in range(len(r) - 1, -1, -1):
                    acc = r[j] + gamma * acc
                    g[j] = acc
                obs.append(buf.observations[idx, e])
                act.append(buf.actions[idx, e])
                ret.append(g)
            obs_t = th.as_tensor(np.concatenate(obs), device=self.device)
            act_t = th.as_tensor(np.concatenate(act), device=self.device)
            q = self.critic.q1_forward(obs_t, act_t)[:, 0].double().cpu().numpy()
        diff = q - np.concatenate(ret)
        return {"critic_error": float(diff.mean()), "critic_abs_error": float(np.abs(diff).mean()), "n": int(diff.size)}

    def dump_logs(self) -> None:
        if self._n_updates > 0:
            stats = self.critic_error()
            if stats is not None:
                self.logger.record("train/critic_error", stats["critic_error"])
                self.logger.record("train/critic_abs_error", stats["critic_abs_error"])
        super().dump_logs()

    def learn(
        self: SelfIRP,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str = "IRP",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfIRP:
        buffer = self.replay_buffer
        capacity = buffer.buffer_size * buffer.n_envs if buffer is not None else self.buffer_size
        check_batch_fits(int(capacity), int(self.batch_size))  # the constructor's argument check, deferred to learning
        return super().learn(
            total_timesteps=total_timesteps,
            callback=callback,
            log_interval=log_interval,
            tb_log_name=tb_log_name,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )
