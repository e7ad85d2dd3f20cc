"""``lattice``: the sampling-based Frenet planner of Werling et al. (2010) on the project's world model.

At every policy step it samples a fixed grid of goal actions, plans each with the project's planner,
scores each plan with the world model's reward against the env's predictions, drops the plans the
world model's collision check rejects, and sends the best one's action (the env then executes that
very plan: the action goes through the same :func:`~sb3_irp.world.goal_from_action` and
:func:`~sb3_irp.world.plan` from the world's ego, ``docs/architecture.md``).

**Grid** (in action space ``[-1, 1]^4``; the values are chosen as goals and mapped to actions with
:func:`~sb3_irp.policies.common.action_of`, so the grid follows the action ranges):

* ``T`` in ``times`` (default 1.5, 2.5, 4 s): short goals for emergency braking, long ones for
  comfortable lane changes;
* ``d_target`` at every lane centre inside the road (``D_MIN``, ``D_MAX``, ``LANE_WIDTH``; ``0`` is the
  target lane) and, with ``midpoints``, half-way between neighbouring centres (5 values on a 3-lane
  road);
* ``s_target`` offsets ``a_s`` in ``offsets`` (default ``0``: the constant-acceleration distance);
* ``s_dot_target`` at ``speeds`` fractions of the top speed ``v_max`` (default 0, 1/6, ..., 1) and the
  road's desired speed ``V_DES``.

With ``keep_plan``, one more candidate continues the plan chosen at the previous step
(:meth:`LatticePolicy.continuation`). On the default 3-lane road: 3 x 5 x 1 x 8 + 1 = 121 candidates
(``scripts/bench_lattice.py`` prints the cost of a decision).

**Score** of a candidate with action ``a``: ``ego_0`` the world's ego, ``ego_k = advance(ego_0,
plan(ego_0, goal(a)), k dt)`` for ``k = 1 .. H`` (``H`` the prediction steps), others at step ``k``
the env's prediction ``others[:, k]`` (never the true future), and::

    R_k, c_k, o_k = reward(ego_{k-1}, ego_k, others_k, mask, road)
    J(a) = sum_{k=1}^{H} gamma^{k-1} alive_k R_k,    alive_k = no c_j or o_j for j < k

i.e. the predicted return ends with the first predicted collision / off-road (whose reward counts).
The others' boxes are first grown by a safety margin, ``margin_s`` (default 1 m) at each end and
``margin_d`` (0.5 m) at each side: the predictions are noisy (detection noise, 0.2 m by default) and
the tracked car deviates from its plan, so a plan that passes a box at touching distance in the world
model collides in the env. With the env's ``uncertainty`` on (``spec.inflate_observation``) every ``ego_k`` and ``others_k`` is
Minkowski-inflated with the propagated covariances ``Sigma_k`` of ``spec.covariances()`` before the
check, as IRP+UP's predicted rollouts are. A candidate is **feasible** when no ``c_k`` or ``o_k`` is
set along the horizon; the policy takes the feasible candidate of highest ``J``. When none is feasible
(the ego is already inside a margin, e.g. a leader braked), the candidates are re-scored against the
participants' own boxes, and the policy takes the feasible one of highest ``J`` there, else the one whose
first collision / off-road comes last (ties: highest ``J``). Without this second check, an ego inside a
leader's margin would see every plan collide at the first step and take the fastest, running into a
slower leader from behind.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from sb3_irp.policies.common import ReferencePolicy, World, action_of, goal_of, lane_centres
from sb3_irp.world import Plan, advance, inflate_ego, inflate_others, plan, reward, select_covariance
from sb3_irp.world._xp import replace_fields
from sb3_irp.world.layout import (
    EGO_D,
    EGO_S,
    EGO_S_DOT,
    OTH_LENGTH,
    OTH_WIDTH,
    ROAD_GOAL_S,
    ROAD_V_DES,
    WorldSpec,
)
from sb3_irp.world.reward import RETURN_TIME, cruise_value


class Scores(NamedTuple):
    """What :meth:`LatticePolicy.score` computes for ``N`` candidates."""

    actions: np.ndarray  # [N, 4] candidate actions
    returns: np.ndarray  # [N] discounted predicted return J
    first_end: np.ndarray  # [N] int: index k-1 of the first collision/off-road step, H if none
    collides: np.ndarray  # [N] bool: a predicted collision or off-road along the horizon
    egos: np.ndarray  # [N, H+1, 9] the ego along each plan (not inflated)


def select(returns: np.ndarray, first_end: np.ndarray, horizon: int) -> int:
    """Index of the best candidate: the feasible one (``first_end == horizon``) of highest return, else
    the one ending latest (ties: highest return)."""
    feasible = first_end >= horizon
    if feasible.any():
        return int(np.argmax(np.where(feasible, returns, -np.inf)))
    latest = first_end == first_end.max()
    return int(np.argmax(np.where(latest, returns, -np.inf)))


class LatticePolicy(ReferencePolicy):
    name = "lattice"

    def __init__(
        self,
        times: tuple[float, ...] = (1.5, 2.5, 4.0),
        speeds: tuple[float, ...] = (0.0, 1 / 6, 2 / 6, 3 / 6, 4 / 6, 5 / 6, 1.0),
        offsets: tuple[float, ...] = (0.0,),
        midpoints: bool = True,
        gamma: float = 0.99,
        keep_plan: bool = True,
        margin_s: float = 1.0,
        margin_d: float = 0.5,
        headway: float = 0.4,
        tail: bool = True,
        return_time: float = RETURN_TIME,
    ) -> None:
        if not times or not speeds or not offsets:
            raise ValueError("the lattice needs at least one time, speed and offset")
        if not 0.0 < gamma <= 1.0:
            raise ValueError(f"gamma must be in (0, 1], got {gamma}")
        self.times = tuple(float(t) for t in times)
        self.speeds = tuple(float(v) for v in speeds)
        self.offsets = tuple(float(o) for o in offsets)
        self.midpoints = bool(midpoints)
        self.gamma = float(gamma)
        self.keep_plan = bool(keep_plan)
        if margin_s < 0 or margin_d < 0:
            raise ValueError(f"margins must be >= 0, got margin_s={margin_s}, margin_d={margin_d}")
        self.margin_s, self.margin_d = float(margin_s), float(margin_d)
        if headway < 0:
            raise ValueError(f"headway must be >= 0 s, got {headway}")
        self.headway, self.tail = float(headway), bool(tail)
        if return_time < 0:
            raise ValueError(f"return_time must be >= 0 s, got {return_time}")
        self.return_time = float(return_time)
        self._cov_cache: tuple[int, np.ndarray, np.ndarray, np.ndarray] | None = None
        self._goal: np.ndarray | None = None  # the absolute goal of the last decision

    def describe(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "times": list(self.times),
            "speeds": list(self.speeds),
            "offsets": list(self.offsets),
            "midpoints": self.midpoints,
            "gamma": self.gamma,
            "keep_plan": self.keep_plan,
            "margin_s": self.margin_s,
            "margin_d": self.margin_d,
            "headway": self.headway,
            "tail": self.tail,
            "return_time": self.return_time,
        }

    def reset(self, seed: int | None = None) -> None:
        self._goal = None

    # ------------------------------------------------------------------ grid
    def lateral_targets(self, world: World) -> np.ndarray:
        """``d_target`` values (m): the lane centres and, with ``midpoints``, half-way between them."""
        c = lane_centres(world["road"])
        if self.midpoints and c.size > 1:
            c = np.sort(np.concatenate([c, 0.5 * (c[1:] + c[:-1])]))
        return c

    def candidates(self, world: World, spec: WorldSpec) -> np.ndarray:
        """The grid of candidate actions ``[N, 4]`` (float32, in ``[-1, 1]``) for this world."""
        ego = world["ego"]
        v_max = spec.actions.v_max
        speeds = sorted({*(f * v_max for f in self.speeds), float(world["road"][ROAD_V_DES])})
        T, D, V = np.meshgrid(np.asarray(self.times), self.lateral_targets(world), np.asarray(speeds), indexing="ij")
        T, D, V = T.ravel(), D.ravel(), V.ravel()
        # goals at the constant-acceleration distance (offset 0), mapped to actions; then the offsets
        S = float(ego[EGO_S]) + T * 0.5 * (float(ego[EGO_S_DOT]) + V)
        base = action_of(np.stack([T, D, S, V], axis=-1).astype(np.float32), world, spec)
        out = np.repeat(base[:, None, :], len(self.offsets), axis=1)
        out[..., 2] = np.asarray(self.offsets)[None, :]
        return np.clip(out.reshape(-1, 4), -1.0, 1.0).astype(np.float32)

    # ------------------------------------------------------------------ scoring
    def _covariances(self, spec: WorldSpec) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(s, d)`` blocks ``[H+1, 2, 2]`` of the propagated ego, others and others-at-rest covariances
        (cached per spec)."""
        if self._cov_cache is None or self._cov_cache[0] != id(spec):
            ego_cov, others_cov = spec.covariances()
            blocks = (ego_cov, others_cov, spec.static_covariances())
            self._cov_cache = (id(spec), *(c[:, :2, :2].astype(np.float32) for c in blocks))
        return self._cov_cache[1], self._cov_cache[2], self._cov_cache[3]

    def rollout(self, world: World, spec: WorldSpec, actions: np.ndarray) -> np.ndarray:
        """``[N, H+1, 9]``: the ego along the plan of each action ``[N, 4]`` (not inflated), from the world's ego."""
        n = actions.shape[0]
        h = world["others"].shape[1] - 1
        ego0 = np.broadcast_to(world["ego"].astype(np.float32), (n, world["ego"].shape[-1]))
        p = plan(ego0, goal_of(actions, {**world, "ego": ego0}, spec))
        taus = (spec.dt * np.arange(1, h + 1)).astype(np.float32)
        p = Plan(lon=p.lon[:, None], lat=p.lat[:, None], T=p.T[:, None])
        return np.concatenate([ego0[:, None], advance(ego0[:, None], p, taus)], axis=1).astype(np.float32)

    def score(
        self, world: World, spec: WorldSpec, actions: np.ndarray, margins: bool = True, egos: np.ndarray | None = None
    ) -> Scores:
        """Predicted returns and first collision/off-road of ``actions [N, 4]`` (see the module docstring);
        ``margins=False`` checks the participants' own boxes; ``egos``: their :meth:`rollout`, if at hand."""
        actions = np.asarray(actions, dtype=np.float32)
        h = world["others"].shape[1] - 1
        egos = self.rollout(world, spec, actions) if egos is None else egos
        others = np.swapaxes(world["others"], 0, 1).astype(np.float32)  # [H+1, K, 7]
        if margins:
            # [N, H+1, K]: a fixed margin plus a time headway at the ego's speed at that step, at each end
            grow_s = self.margin_s + self.headway * np.abs(egos[:, :, None, EGO_S_DOT])
            grown_l = others[None, ..., OTH_LENGTH] + 2.0 * grow_s
            grown_w = np.broadcast_to(others[None, ..., OTH_WIDTH] + 2.0 * self.margin_d, grown_l.shape)
            others = replace_fields(
                np.broadcast_to(others[None], (*grown_l.shape, others.shape[-1])), {OTH_LENGTH: grown_l, OTH_WIDTH: grown_w}
            )
        else:
            others = others[None]
        seen = egos
        if spec.inflate_observation:
            ego_cov, others_cov, static_cov = self._covariances(spec)
            seen = inflate_ego(egos, ego_cov[: h + 1], spec.uncertainty.k_sigma)
            # [1, H+1, 1, 2, 2]; [1, H+1, K, 2, 2] with participants at rest (no process noise)
            cov = select_covariance(world["others"][None, None, :, 0], others_cov[None, : h + 1, None],
                                    static_cov[None, : h + 1, None], spec.uncertainty.static_speed)  # fmt: skip
            others = inflate_others(others, cov, spec.uncertainty.k_sigma)
        r, collided, offroad = reward(
            seen[:, :-1], seen[:, 1:], others[:, 1:], world["mask"][None, None], world["road"], spec
        )  # [N, H]
        # the goal region: a plan that crosses GOAL_S farther than the success tolerance from the target
        # lane's centre fails there (the episode ends), so it ends the predicted return like a collision
        s_k, d_k = egos[:, 1:, EGO_S], egos[:, 1:, EGO_D]
        goal_s = float(world["road"][ROAD_GOAL_S])
        crossing = (s_k >= goal_s) & (egos[:, :-1, EGO_S] < goal_s)
        off_goal = crossing & (np.abs(d_k) > spec.success_lateral_tolerance)
        term = np.asarray(collided | offroad) | off_goal
        first_end = np.where(term.any(axis=1), np.argmax(term, axis=1), h)
        alive = np.arange(h)[None, :] <= first_end[:, None]  # the terminating step's reward counts
        discounts = self.gamma ** np.arange(h)
        returns = np.sum(np.where(alive, np.asarray(r, dtype=np.float64) * discounts, 0.0), axis=1)
        if self.tail:
            tail = self.cruise_value(egos[:, -1], world, spec) * self.gamma**h
            returns = returns + np.where(first_end >= h, tail, 0.0)
        return Scores(actions, returns, first_end, term.any(axis=1), egos)

    def cruise_value(self, ego_h: np.ndarray, world: World, spec: WorldSpec) -> np.ndarray:
        """``[N]`` value of the horizon's end: :func:`sb3_irp.world.reward.cruise_value` (cruising on at the
        end speed for ever, in the target lane when there is ``return_time`` left to get there).

        Without it the score ends at the 3-s prediction horizon, where passing a slower leader costs as
        much as following it (the lateral term of the neighbour lane against the speed deficit) and
        pays only after the return to the lane, so the lattice follows slow leaders to the time limit.
        The measurements behind each choice: ``docs/scenarios.md``, "What the lattice needed".
        """
        return np.asarray(cruise_value(ego_h, world["road"], spec, self.gamma, self.return_time), dtype=np.float64)

    def continuation(self, world: World, spec: WorldSpec) -> np.ndarray | None:
        """The action ``[4]`` that re-plans toward the last decision's absolute goal with ``dt`` less time
        (None if there is none, or its ``T`` left the action range).

        Re-planning from a state on a plan toward the same goal with the remaining time reproduces the
        rest of the plan (Bellman's principle, :mod:`sb3_irp.world.planner`), and the world's ego *is*
        the last plan's state at ``dt`` (``docs/architecture.md``), so this candidate continues the
        plan chosen a step ago: the lattice can commit to a manoeuvre (a stop, a lane change) instead of
        re-choosing a fresh ``T`` from every state, whose receding goals lag behind the plans scored.
        """
        if self._goal is None:
            return None
        goal = self._goal.copy()
        goal[0] -= spec.dt
        a = np.asarray(action_of(goal.astype(np.float32), world, spec), dtype=np.float32)
        if goal[0] < spec.actions.t_min - 1e-6 or not np.all(np.abs(a) <= 1.0 + 1e-5):
            return None
        return np.clip(a, -1.0, 1.0)

    def decide(self, world: World, spec: WorldSpec, cands: np.ndarray) -> tuple[np.ndarray, int]:
        """The chosen action ``[4]`` among ``cands [N, 4]`` and its index: :meth:`score` with the margins, and
        where no plan keeps them, against the participants' own boxes (the same rollouts); then :func:`select`."""
        h = world["others"].shape[1] - 1
        s = self.score(world, spec, cands)
        if not (s.first_end >= h).any():  # no plan keeps the margins: keep at least clear of the boxes themselves
            s = self.score(world, spec, cands, margins=False, egos=s.egos)
        k = select(s.returns, s.first_end, h)
        return s.actions[k], k

    def act(self, world: World, spec: WorldSpec) -> np.ndarray:
        cands = self.candidates(world, spec)
        keep = self.continuation(world, spec) if self.keep_plan else None
        if keep is not None:
            cands = np.concatenate([cands, keep[None]], axis=0)
        a, _ = self.decide(world, spec, cands)
        self._goal = np.asarray(goal_of(a, world, spec), dtype=np.float64)
        return a
