"""The IRP environment: a straight 3-lane road in highway-env, Frenet world state, trajectory-goal actions.

One class, :class:`IRPEnv`, implements all four scenarios of the paper (``envs/scenarios.py`` only
changes counts and the target lane). The data layout is fixed by ``docs/architecture.md``. Its parts:
the config (``envs/config.py``), the road and vehicles (``envs/vehicles.py``), spawning
(``envs/spawning.py``), the plan tracker (``envs/tracking.py``), perception (``envs/perception.py``)
and the predictors (``envs/predictors.py``).

Per policy step (``dt = 1 / policy_frequency``, default 0.1 s):

1. ``action="goal"``: the action ``[-1, 1]^4`` becomes a goal ``(T, d, s, s_dot)`` through
   :func:`sb3_irp.world.goal_from_action` and a Werling plan through :func:`sb3_irp.world.plan`, both
   anchored at the *planning start state* (below). For each of the ``simulation_frequency /
   policy_frequency`` substeps the ego is either placed exactly on the plan (``perfect_tracking``) or
   driven by :class:`envs.tracking.PlanTracker`'s ``(acceleration, steering)`` plus actuation noise.
   ``action="control"`` (baseline 1): the action is ``(acceleration, steering)`` scaled by
   ``control_ranges`` (default +-5 m/s^2, +-0.2 rad), plus actuation noise, held for the policy step.
2. The true world after the step gives the reward: :func:`sb3_irp.world.reward` on the true ego at
   ``t`` and ``t+1`` and the true participants at ``t+1`` (the one reward implementation; its
   ``collided`` / ``offroad`` flags terminate the episode).
3. Perception: localization noise on the ego, detection noise on the others, predictions over ``H``
   steps of *every* participant (``world_slots`` slots in a fixed participant order) -> the world of
   ``info["world"]``, and the observation ``observe(world at step 0)`` (:func:`sb3_irp.world.observe`:
   the sensor range and the ``K`` nearest slots are chosen there, the one place, which the learner calls
   on its predicted worlds too). ``info["world"]`` always holds the *true sizes*; with
   ``uncertainty=True`` ``observe`` inflates the ego and the ``K`` slots with the step-0 covariances of
   ``world_spec.covariances()``, so a learner that propagates uncertainty inflates from the stored
   world once, never twice.

**Planning start state.** Tracked mode re-plans from the *perceived* position ``s, d`` (what a real
planner would use), and by default (``replan_from="perceived_position"``) takes the velocities and
accelerations from the previous plan at ``dt`` (a velocity that is off by more than
``replan_velocity_tolerance`` is taken from perception instead). ``replan_from="perceived"`` also
re-plans from the perceived ``s_dot, d_dot``; measured: with the default noise (0.1 m, 0.1 m/s) and a
constant lane-keeping goal this lets the lateral velocity random-walk (every tracking transient and
every noise sample becomes the next plan's initial ``d_dot``) and the car wanders by 0.5-0.7 m rms
around the lane centre, against 0.04 m with the default. Accelerations are never measured: re-planning
from the bicycle's instantaneous accelerations would feed tracking transients back into the plan.
Perfect-tracking mode re-plans from the previous plan's state at
``dt`` (which *is* the true state): re-planning from a measured state would lose ``d_ddot``
(the design notes on re-planning). The goal is anchored at the same start state, so an action means the
same manoeuvre relative to where the plan starts. In tracked mode the world's ego
(``info["world"]["ego"]``, hence the observation and what a learner stores) *is* this planning start
state, so ``plan(world ego, goal(a))`` is the plan the env executes for ``a`` (with the bicycle's
accelerations there, an aggressive policy's world was 10-17 m/s^2 away from its plans' start:
``docs/algorithm.md``, "The world's ego is the planning start state"). The reward is paid on the true car's state.

**Collisions** are those of the world model (oriented boxes at policy steps, as the learner sees
them; an overlap that begins and ends between two policy steps is not detected). The ego is not
collidable in highway-env's physics (no push-backs); the other participants still collide with
each other the highway-env way.

**Randomness.** Everything is drawn from ``self.np_random`` (seeded by ``reset(seed=...)``): the
scene directly, and two child generators drawn from it at reset: one for traffic behaviour (the road's
``np_random``: random lane changes) and one for sensor/actuation noise. Keeping them apart lets the
oracle predictor replay the traffic's random decisions exactly on a copy of the road.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from highway_env.envs.common.abstract import AbstractEnv

from envs import perception, predictors, spawning
from envs.config import _err, irp_default_config, validate_config
from envs.rendering import IRPViewer
from envs.safety import SafetyFilter
from envs.vehicles import LANE_WIDTH, EgoVehicle, RandomLaneChangeVehicle, StraightRoad
from sb3_irp.outcomes import episode_outcome
from sb3_irp.world import (
    advance,
    evaluate,
    goal_from_action,
    inflate_ego,
    inflate_others,
    observe,
    plan,
    reward,
    select_covariance,
)
from sb3_irp.world.collision import ego_box, other_boxes
from sb3_irp.world.layout import (
    EGO_D,
    EGO_D_DDOT,
    EGO_D_DOT,
    EGO_DIM,
    EGO_S,
    EGO_S_DDOT,
    EGO_S_DOT,
    OTH_D,
    OTH_S,
    OTHER_DIM,
    P_D_DDOT,
    P_D_DOT,
    P_S_DDOT,
    P_S_DOT,
    ROAD_DIM,
    ActionRanges,
    RewardWeights,
    UncertaintyModel,
    WorldSpec,
)

# the configuration lives in envs/config.py (one declaration per key); re-exported here
__all__ = ["IRPEnv", "irp_default_config", "validate_config"]


# ---------------------------------------------------------------------------------------------------
# environment
# ---------------------------------------------------------------------------------------------------
class IRPEnv(AbstractEnv):
    """Trajectory-goal driving on a straight road (see the module docstring and ``docs/architecture.md``).

    ``env.unwrapped.world_spec`` is the :class:`~sb3_irp.world.layout.WorldSpec` built from the config.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 10}

    # ------------------------------------------------------------------ configuration
    @classmethod
    def default_config(cls) -> dict:
        config = super().default_config()
        for key in ("observation", "other_vehicles_type"):  # not used: custom spaces and vehicles
            config.pop(key, None)
        config.update(irp_default_config())
        # 86 m x 17 m around the ego (the road's 12 m and a text band above it): see envs/rendering.py
        config.update({"screen_width": 1200, "screen_height": 240, "scaling": 14.0, "centering_position": [0.25, 0.52]})
        return config

    def configure(self, config: dict | None) -> None:
        """Update the config: unknown keys raise ``ValueError``; dict values are merged one level deep.

        The new config is validated as a whole (``ValueError`` naming key and value) before it replaces
        the old one.
        """
        if config:
            if not isinstance(config, dict):
                raise ValueError(f"config must be a dict, got {type(config).__name__}")
            new = dict(self.config)
            for key, value in config.items():
                if key not in new:
                    raise ValueError(f"unknown config key {key!r} for {type(self).__name__}")
                default = new[key]
                if isinstance(default, dict):
                    if not isinstance(value, dict):
                        raise _err(key, value, "expected a dict")
                    for sub in value:
                        if sub not in default:
                            raise ValueError(f"unknown config key {key}.{sub!r} for {type(self).__name__}")
                    new[key] = {**default, **value}
                else:
                    new[key] = value
            validate_config(new)
            self.config = new
        else:
            validate_config(self.config)
        super().configure(None)  # highway-env's offscreen-rendering bookkeeping

    def make_world_spec(self) -> WorldSpec:
        """The :class:`WorldSpec` of the current config (noise stds -> uncertainty model)."""
        c = self.config
        loc, act, det = c["localization_noise"], c["actuation_noise"], c["detection_noise"]
        trk, pred = c["tracking_error"], c["prediction_error"]
        if c["perfect_tracking"] and c["action"] == "goal":
            acc_s = acc_d = 0.0  # the ego is exactly on its plan
        else:
            # lateral acceleration of a steering error: v^2 tan(delta) / L at the desired speed
            lat_from_steer = c["speed_limit"] ** 2 * math.tan(act["steering"]) / EgoVehicle.LENGTH
            acc_s = math.hypot(act["acceleration"], trk["acceleration_s"])
            acc_d = math.hypot(lat_from_steer, trk["acceleration_d"])
        unc = UncertaintyModel(
            ego_pos_std=loc["position"],
            ego_vel_std=loc["velocity"],
            ego_acc_std_s=acc_s,
            ego_acc_std_d=acc_d,
            others_pos_std=det["position"],
            others_vel_std=det["velocity"],
            others_acc_std_s=pred["acceleration_s"],
            others_acc_std_d=pred["acceleration_d"],
            k_sigma=c["k_sigma"],
            static_speed=c["static_speed"],
        )
        return WorldSpec(
            dt=1.0 / c["policy_frequency"],
            max_others=c["max_others"],
            prediction_steps=c["prediction_steps"],
            world_slots=max(c["max_others"], c["obstacles_count"] + c["traffic_count"]),
            sensor_range=c["sensor_range"],
            reward=RewardWeights(**c["reward"]),
            actions=ActionRanges(**c["action_ranges"]),
            uncertainty=unc,
            inflate_observation=bool(c["uncertainty"]),
        )

    def define_spaces(self) -> None:
        """Observation ``Box(-clip, clip, (obs_dim,))``; action ``Box(-1, 1, (4,))`` or ``(2,)`` (control).

        Rebuilt only when the action type or ``max_others`` change, so seeded action spaces survive resets.
        """
        spec = self.make_world_spec()
        key = (self.config["action"], spec.obs_dim, spec.scales.clip)
        if self.action_space is None or getattr(self, "_spaces_key", None) != key:
            clip = spec.scales.clip
            self.observation_space = spaces.Box(-clip, clip, shape=(spec.obs_dim,), dtype=np.float32)
            n = 4 if self.config["action"] == "goal" else 2
            self.action_space = spaces.Box(-1.0, 1.0, shape=(n,), dtype=np.float32)
            self._spaces_key = key

    # ------------------------------------------------------------------ reset
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        gym.Env.reset(self, seed=seed, options=options)
        if options:
            unknown = set(options) - {"config"}
            if unknown:
                raise ValueError(f"unknown reset option(s) {sorted(unknown)}; only 'config' is supported")
            if "config" in options:
                self.configure(options["config"])
        self.update_metadata()
        self.define_spaces()
        self.time = self.steps = 0
        self.done = False
        self._reset()
        if self.render_mode == "human":
            self.render()
        return self._obs, {"world": self._world}

    def _reset(self) -> None:
        c = self.config
        rng = self.np_random
        self.world_spec = spec = self.make_world_spec()
        self._n_sub = c["simulation_frequency"] // c["policy_frequency"]
        self._dt = spec.dt
        self._dt_sim = 1.0 / c["simulation_frequency"]
        self._sub_taus = self._dt_sim * np.arange(1, self._n_sub + 1, dtype=np.float64)
        # [H+1, 4, 4] propagated covariances (state-independent): step 0 for the observation, all for the frames
        self._ego_cov, self._others_cov = spec.covariances()
        self._static_cov = spec.static_covariances()
        self._traffic_rng = np.random.default_rng(int(rng.integers(2**63)))
        self._noise_rng = np.random.default_rng(int(rng.integers(2**63)))
        self._ego_noise_std = perception.ego_noise_std(c["localization_noise"])
        self._others_noise_std = perception.others_noise_std(c["detection_noise"])
        self._act_noise_std = (c["actuation_noise"]["acceleration"], c["actuation_noise"]["steering"])

        self.road = road = StraightRoad(
            c["lanes_count"], c["road_length"], c["speed_limit"], self._traffic_rng, record_history=c["show_trajectories"]
        )
        lanes = c["lanes_count"]
        ego_lane = int(rng.integers(lanes))
        if c["target_lane"] == "neighbour":
            options = [i for i in (ego_lane - 1, ego_lane + 1) if 0 <= i < lanes]
            target_lane = int(options[int(rng.integers(len(options)))])
        else:
            target_lane = ego_lane
        self.ego_lane, self.target_lane = ego_lane, target_lane
        self._y_ref = float(road.lane_centres[target_lane])
        y_lo, y_hi = road.edges_y()
        s0 = c["ego_start_s"]
        self._road_vec = np.array(
            [c["speed_limit"], c["speed_limit"], y_lo - self._y_ref, y_hi - self._y_ref, s0 + c["goal_distance"], LANE_WIDTH],
            dtype=np.float32,
        )
        assert self._road_vec.shape == (ROAD_DIM,)

        # ego
        dev, hdev = c["spawn_lateral_deviation"], c["spawn_heading_deviation"]
        y = road.lane_centres[ego_lane] + rng.uniform(-dev, dev)
        heading = rng.uniform(-hdev, hdev)
        speed = rng.uniform(*c["spawn_speed"])
        ego = EgoVehicle(road, [s0, y], heading, speed)
        road.vehicles.append(ego)
        self.vehicle = ego
        placed = [spawning.Footprint(s0, y, heading, ego.LENGTH, ego.WIDTH, speed)]
        obstacle_xs = spawning.spawn_obstacles(road, rng, c, ego_lane, placed)
        spawning.spawn_traffic(road, rng, c, ego_lane, target_lane, obstacle_xs, placed)
        self._others = road.vehicles[1:]

        if self._tracked_goal_mode:
            from envs.tracking import PlanTracker  # lazy: only the tracked mode needs it

            if getattr(self, "_tracker", None) is None or self._tracker.dt != self._dt_sim:
                self._tracker = PlanTracker(self._dt_sim, length=ego.LENGTH)
            self._tracker.reset()
        self._plan = None
        self._plan_next = None  # [8] evaluation of the current plan at dt: derivatives for the next start
        self._episode_return = 0.0
        self._episode_steps = 0
        self._filtered_steps = 0
        self._safety = (getattr(self, "_safety", None) or SafetyFilter()) if c["safety_filter"] else None
        self._last_reward, self._last_outcome = float("nan"), None  # the frame's status line
        self._true_ego = ego.frenet(self._y_ref, np.empty(EGO_DIM))
        self._perceive()

    # ------------------------------------------------------------------ step
    def step(self, action):
        a = self._check_action(action)
        filtered = False
        if self._safety is not None:  # before driving: the world is the one the observation was built from
            executed, filtered = self._safety(self._world, self.world_spec, a)
            if filtered:
                a = executed.astype(np.float64)
            self._filtered_steps += int(filtered)
        prev_true = self._true_ego
        if self.config["action"] == "control":
            self._true_ego = self._drive_controls(a)
        elif self.config["perfect_tracking"]:
            self._true_ego = self._drive_on_plan(a)
        else:
            self._true_ego = self._drive_tracking(a)
        true_others = self._true_others()
        r, collided, offroad = reward(
            prev_true.astype(np.float32),
            self._true_ego.astype(np.float32),
            true_others.astype(np.float32),
            np.ones(true_others.shape[0], dtype=np.float32),
            self._road_vec,
            self.world_spec,
        )
        r, collided, offroad = float(r), bool(collided), bool(offroad)
        self._perceive(true_others)
        terminated, truncated, info = self._episode_end(r, collided, offroad)
        if self._safety is not None:
            info.update(executed_action=a.astype(np.float32), filtered=filtered)
            if terminated or truncated:
                info["filter_rate"] = self._filtered_steps / self._episode_steps
        self._last_reward, self._last_outcome = r, info.get("outcome")  # the frame's status line only
        if self.render_mode == "human":
            self.render()
        return self._obs, r, terminated, truncated, info

    # ------------------------------------------------------------------ the three action modes
    def _drive_on_plan(self, a: np.ndarray) -> np.ndarray:
        """``action="goal"`` with ``perfect_tracking``: the ego is placed on the plan of ``a`` at every
        substep; the true ego after the step is the plan's state at ``dt``."""
        start, p = self._plan_action(a)
        states = advance(start, p, self._sub_taus)  # [n_sub, 9]
        self._simulate(lambda i: self.vehicle.place(states[i], self._y_ref))
        return np.array(states[-1], dtype=np.float64)

    def _drive_tracking(self, a: np.ndarray) -> np.ndarray:
        """``action="goal"``: :class:`envs.tracking.PlanTracker` follows the plan of ``a`` with
        ``(acceleration, steering)`` plus actuation noise at every substep."""
        _, p = self._plan_action(a)
        self._plan_next = np.asarray(evaluate(p, self._dt), dtype=np.float64)
        ego, dt_sim, y_ref = self.vehicle, self._dt_sim, self._y_ref

        def track(i: int) -> None:
            state = np.array([ego.position[0], ego.position[1], ego.heading, ego.speed])
            self._actuate(*self._tracker.control(state, p, i * dt_sim, y_ref))

        self._simulate(track)
        return self.vehicle.frenet(y_ref, np.empty(EGO_DIM))

    def _drive_controls(self, a: np.ndarray) -> np.ndarray:
        """``action="control"`` (baseline 1): ``a`` scaled by ``control_ranges``, plus actuation noise at
        every substep, held for the policy step."""
        ranges = self.config["control_ranges"]
        acc, steer = float(a[0]) * ranges["acceleration"], float(a[1]) * ranges["steering"]
        self._simulate(lambda i: self._actuate(acc, steer))
        return self.vehicle.frenet(self._y_ref, np.empty(EGO_DIM))

    def _plan_action(self, a: np.ndarray):
        """The planning start state and the Werling plan of the goal action ``a`` (kept for the frames and
        the oracle predictor)."""
        # tracked mode: the start ``_perceive`` put into the world (the same inputs, computed once)
        start = self._start if self._start is not None else self._planning_start()
        goal = goal_from_action(a, start, self._road_vec, self.world_spec)
        self._plan, self._goal = plan(start, goal), goal
        return start, self._plan

    def _actuate(self, acceleration: float, steering: float) -> None:
        """The ego's input for the next substep: the command plus actuation noise."""
        sa, sd = self._act_noise_std
        na, nd = self._noise_rng.standard_normal(2)
        self.vehicle.action["acceleration"] = acceleration + sa * na
        self.vehicle.action["steering"] = steering + sd * nd

    def _simulate(self, before_substep) -> None:
        """One policy step of ``simulation_frequency / policy_frequency`` substeps of highway-env's
        simulation; ``before_substep(i)`` sets the ego's input (or next state) of substep ``i``."""
        for i in range(self._n_sub):
            before_substep(i)
            self.road.act()
            self.road.step(self._dt_sim)
            self.steps += 1
            if i < self._n_sub - 1:
                self._automatic_rendering()
        self.enable_auto_render = False
        self.time += self._dt

    def _episode_end(self, r: float, collided: bool, offroad: bool) -> tuple[bool, bool, dict[str, Any]]:
        """``terminated``, ``truncated`` and the step's ``info``, with the outcome flags at an episode's end."""
        terminated = collided or offroad
        reached = bool(self._true_ego[EGO_S] >= self._road_vec[4])
        timeout = self.time >= self.config["duration"] - 1e-9
        truncated = (not terminated) and (reached or timeout)
        self._episode_return += r
        self._episode_steps += 1
        info: dict[str, Any] = {"world": self._world}
        if terminated or truncated:
            success = truncated and reached and abs(self._true_ego[EGO_D]) <= self.world_spec.success_lateral_tolerance
            info.update(
                is_success=bool(success),
                is_collision=collided,
                is_offroad=offroad,
                is_timeout=bool(truncated and not reached),
                is_off_lane_at_goal=bool(truncated and reached and not success),
                final_d=float(self._true_ego[EGO_D]),
                avg_reward_per_step=self._episode_return / self._episode_steps,
            )
            info["outcome"] = episode_outcome(info)
        return terminated, truncated, info

    def _check_action(self, action) -> np.ndarray:
        a = np.asarray(action, dtype=np.float64)
        shape = self.action_space.shape
        if a.shape != shape:
            if a.size != shape[0]:
                raise ValueError(f"action must have shape {shape}, got {a.shape}")
            a = a.reshape(shape)
        if not np.all(np.isfinite(a)):
            raise ValueError(
                f"action must be finite (no NaN/inf), got action={a.tolist()}; from a policy under training this "
                "means the policy produced NaN (its weights diverged): lower the learning rate"
            )
        return np.clip(a, -1.0, 1.0)

    @property
    def _tracked_goal_mode(self) -> bool:
        """Goal actions whose plans the tracker follows (not perfect tracking): the mode with a tracker
        and a planning start state apart from the perceived one."""
        return self.config["action"] == "goal" and not self.config["perfect_tracking"]

    def _planning_start(self) -> np.ndarray:
        """The state the next plan starts from (see the module docstring and ``replan_from``)."""
        if self.config["perfect_tracking"]:
            return self._true_ego  # = the previous plan's state at dt
        start = self._perceived_ego.copy()
        e = self._plan_next
        if e is None:  # first step: perceived state with the bicycle's accelerations
            return start
        start[EGO_S_DDOT], start[EGO_D_DDOT] = e[P_S_DDOT], e[P_D_DDOT]
        mode = self.config["replan_from"]
        if mode == "perceived":
            return start
        tol = self.config["replan_velocity_tolerance"]
        for field, plan_field in ((EGO_S_DOT, P_S_DOT), (EGO_D_DOT, P_D_DOT)):
            if abs(e[plan_field] - start[field]) <= tol:
                start[field] = e[plan_field]
        return start

    # ------------------------------------------------------------------ world state
    def _true_others(self) -> np.ndarray:
        """``[N, 7]`` true states of all other participants (fixed order)."""
        return perception.participant_states(self._others, self._y_ref)

    def _perceive(self, true_others: np.ndarray | None = None) -> None:
        """Noisy perception + prediction of the current true world -> ``self._world``, ``self._obs``."""
        spec = self.world_spec
        n_slots, h = spec.world_slots, spec.prediction_steps
        if true_others is None:
            true_others = self._true_others()
        noise = self._noise_rng
        ego = self._perceived_ego = perception.measure_ego(self._true_ego, self._ego_noise_std, noise)
        self._start = None
        if self._tracked_goal_mode:
            # the world's ego is the state the next plan starts from (perceived position, the plan's derivatives)
            ego = self._start = self._planning_start()
        # every participant, in the fixed order of ``self._others``; range and K slots are ``observe``'s
        n = true_others.shape[0]
        if n > n_slots:
            raise RuntimeError(f"{n} participants but world_slots={n_slots} (obstacles_count + traffic_count)")
        others = np.zeros((n_slots, h + 1, OTHER_DIM), dtype=np.float32)
        mask = np.zeros(n_slots, dtype=np.float32)
        if n:
            error = perception.measurement_error(n, self._others_noise_std, noise)
            perceived = true_others + error
            predictor = self.config["predictor"]
            if predictor == "constant_velocity":
                pred = predictors.constant_velocity(perceived, h, spec.dt)
            elif predictor == "lane_following":
                centres = self.road.lane_centres - self._y_ref
                pred = predictors.lane_following(perceived, h, spec.dt, centres, RandomLaneChangeVehicle.TAU_LATERAL)
            else:
                pred = self._oracle_future() + error[:, None, :]
            others[:n] = pred
            mask[:n] = 1.0
        ego32 = ego.astype(np.float32)
        self._world = {"ego": ego32, "others": others, "mask": mask, "road": self._road_vec.copy()}
        self._obs = np.asarray(
            observe(ego32, others[:, 0], mask, self._road_vec, spec, self._ego_cov[0], self._others_cov[0]), dtype=np.float32
        )

    def _oracle_future(self) -> np.ndarray:
        """``[N, H+1, 7]`` true future of the others (:func:`envs.predictors.oracle`): the ego on its current
        plan, which started one policy step ago (this observation is at ``tau = dt``)."""
        h, n_sub = self.world_spec.prediction_steps, self._n_sub
        states = None
        if self._plan is not None:
            taus = self._dt + self._dt_sim * np.arange(1, h * n_sub + 1)
            states = advance(self._true_ego, self._plan, taus)
        return predictors.oracle(self.road, states, self._y_ref, h, n_sub, self._dt_sim)

    # ------------------------------------------------------------------ rendering
    def render(self):
        if self.render_mode is None:
            return super().render()
        if self.viewer is None:
            self.viewer = IRPViewer(self)
        self.enable_auto_render = True
        self.viewer.display()
        if not self.viewer.offscreen:
            self.viewer.handle_events()
        if self.render_mode == "rgb_array":
            return self.viewer.get_image()
        return None

    def overlay_points(self, box_every: int = 10) -> dict[str, Any]:
        """What :class:`envs.rendering.IRPViewer` draws, in highway-env ``x, y`` (m; ``y = d + y_ref``).

        Boxes are ``[..., 5] = (x, y, heading, length, width)`` at the prediction steps
        ``k = 0, box_every, 2 box_every, ..., H`` (``k dt`` s ahead): the others' predicted boxes
        (``[n, M, 5]``, the present slots of ``info["world"]``) and the ego's along its current plan
        (``advance(world ego, plan, k dt)``, ``[M, 5]``). With ``world_spec.inflate_observation`` the
        ``*_inflated`` entries are the same boxes grown by :func:`sb3_irp.world.inflate_others` /
        :func:`~sb3_irp.world.inflate_ego` with the step-``k`` covariances of
        ``world_spec.covariances()`` (the Minkowski outlines of the paper's Fig. RP); else ``None``.
        ``plan`` is the plan's centre line ``[P, 2]``, ``predictions`` the others' centres every 3 steps,
        ``text`` the status line (time, speed, last reward, return, outcome).
        """
        spec, y_ref, w = self.world_spec, self._y_ref, self._world
        steps = np.unique(np.r_[np.arange(0, spec.prediction_steps + 1, box_every), spec.prediction_steps])
        ego_cov, others_cov = self._ego_cov, self._others_cov
        present = w["mask"] > 0.5
        others = w["others"][present][:, steps].astype(np.float64)  # [n, M, 7]
        ego_states = plan_xy = None
        if self._plan is not None:
            t_end = max(float(self._plan.T), self._dt) + 0.5
            e = evaluate(self._plan, np.arange(self._dt, t_end + 1e-9, self._dt))
            plan_xy = np.stack([e[:, 0], e[:, 4] + y_ref], axis=-1)
            ego_states = advance(w["ego"].astype(np.float64), self._plan, steps * self._dt)  # [M, 9]
        else:
            ego_states = w["ego"].astype(np.float64)[None]
        shift = np.array([0.0, y_ref, 0.0, 0.0, 0.0])
        out: dict[str, Any] = {
            "plan": plan_xy,
            "predictions": [np.stack([o[::3, OTH_S], o[::3, OTH_D] + y_ref], axis=-1) for o in w["others"][present]],
            "goal_x": float(self._road_vec[4]),
            "road_y": self.road.edges_y(),
            "steps": steps,
            "others_boxes": other_boxes(others) + shift,
            "ego_boxes": ego_box(ego_states) + shift,
            "others_inflated": None,
            "ego_inflated": None,
        }
        if spec.inflate_observation:
            k = spec.uncertainty.k_sigma
            # [1, M, 4, 4]; [n, M, 4, 4] with participants at rest (no process noise)
            cov = select_covariance(others[:, :1], others_cov[steps][None], self._static_cov[steps][None],
                                    spec.uncertainty.static_speed)  # fmt: skip
            out["others_inflated"] = other_boxes(inflate_others(others, cov, k)) + shift
            out["ego_inflated"] = ego_box(inflate_ego(ego_states, ego_cov[steps[: len(ego_states)]], k)) + shift
        text = f"t {self.time:4.1f} s   v {self.vehicle.speed * 3.6:5.1f} km/h"
        if self._episode_steps > 0:
            text += f"   r {self._last_reward:+.2f}   return {self._episode_return:+.1f}"
            if self._last_outcome:
                text += f"   outcome: {self._last_outcome}"
        out["text"] = text + ("   UP" if spec.inflate_observation else "")
        return out
