"""Test envs (as SB3 keeps its own in ``stable_baselines3.common.envs``): a tiny world-model environment
and random worlds, for tests and benchmarks of the algorithm.

:class:`FakeWorldEnv` speaks the protocol of the real envs (``envs/``): it exposes ``world_spec``,
emits ``obs = f(world)`` (inflated iff ``world_spec.inflate_observation``) and puts
``info["world"]`` (the world the observation was built from) in every reset and step info. The ego
tracks the planned trajectory perfectly and the others drive at constant velocity, so the
constant-velocity predictions in the world are exact. It is not a driving benchmark.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sb3_irp.world import advance, goal_from_action, plan, reward
from sb3_irp.world.layout import (
    EGO_DIM,
    EGO_S,
    OTH_D,
    OTH_S,
    OTH_V_D,
    OTH_V_S,
    OTHER_DIM,
    ROAD_DIM,
    WorldSpec,
)
from sb3_irp.world.prediction import constant_velocity


def random_worlds(n: int, spec: WorldSpec, rng: np.random.Generator, dtype=np.float32) -> dict[str, np.ndarray]:
    """``n`` random but plausible worlds (ego on a 3-lane road, some others close ahead, CV predictions),
    ``spec.world_slots`` participant slots, the present ones first, in no particular order."""
    k_max, h = spec.world_slots, spec.prediction_steps
    ego = np.zeros((n, EGO_DIM))
    ego[:, 0] = rng.uniform(0.0, 300.0, n)  # s
    ego[:, 1] = rng.uniform(-1.0, 1.0, n)  # d
    ego[:, 2] = rng.uniform(-0.5, 0.5, n)  # d_dot
    ego[:, 3] = rng.uniform(-0.5, 0.5, n)  # d_ddot
    ego[:, 4] = rng.uniform(3.0, 15.0, n)  # s_dot
    ego[:, 5] = rng.uniform(-1.0, 1.0, n)  # s_ddot
    ego[:, 6] = np.arctan2(ego[:, 2], ego[:, 4])
    ego[:, 7] = rng.uniform(4.0, 5.0, n)
    ego[:, 8] = rng.uniform(1.7, 2.0, n)
    others = np.zeros((n, k_max, h + 1, OTHER_DIM))
    mask = np.zeros((n, k_max))
    for i in range(n):
        m = rng.integers(0, k_max + 1)
        present = np.zeros((m, OTHER_DIM))
        present[:, OTH_S] = ego[i, 0] + rng.uniform(-10.0, 40.0, m)
        present[:, OTH_D] = rng.choice([-4.0, 0.0, 4.0], m) + rng.uniform(-0.5, 0.5, m)
        present[:, 2] = rng.uniform(-0.05, 0.05, m)
        present[:, 3] = rng.uniform(4.0, 5.0, m)
        present[:, 4] = rng.uniform(1.7, 2.0, m)
        present[:, OTH_V_S] = rng.uniform(0.0, 12.0, m)
        present[:, OTH_V_D] = rng.uniform(-0.3, 0.3, m)
        others[i, :m] = constant_velocity(np.asarray(present, dtype=np.float64), h, spec.dt)
        mask[i, :m] = 1.0
    road = np.tile(np.array([[16.7, 13.9, -6.0, 6.0, 400.0, 4.0]]), (n, 1))
    assert road.shape[1] == ROAD_DIM
    return {k: v.astype(dtype) for k, v in {"ego": ego, "others": others, "mask": mask, "road": road}.items()}


class FakeWorldEnv(gym.Env):
    """Straight 3-lane road, perfect tracking of the planned goal, constant-velocity others.

    :param spec: the :class:`WorldSpec` (``max_others``, ``prediction_steps``, ``inflate_observation`` ...)
    :param max_steps: truncation after this many steps
    :param goal_s: truncation (goal) when the ego passes this ``s``
    :param n_others: range ``(lo, hi)`` of the number of present others
    :param with_world: put ``info["world"]`` in the infos (``False`` to test the error)
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        spec: WorldSpec | None = None,
        max_steps: int = 100,
        goal_s: float = 150.0,
        n_others: tuple[int, int] = (1, 3),
        with_world: bool = True,
    ):
        self.world_spec = spec or WorldSpec()
        self.max_steps = max_steps
        self.goal_s = goal_s
        self.n_others = n_others
        self.with_world = with_world
        dim = self.world_spec.obs_dim
        clip = self.world_spec.scales.clip
        self.observation_space = spaces.Box(-clip, clip, (dim,), dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, (4,), dtype=np.float32)
        self._cov = self.world_spec.covariances() if self.world_spec.inflate_observation else None

    def _world(self) -> dict[str, np.ndarray]:
        spec = self.world_spec
        others = np.zeros((spec.world_slots, spec.prediction_steps + 1, OTHER_DIM))
        m = len(self._others)
        others[:m] = constant_velocity(np.asarray(self._others, dtype=np.float64), spec.prediction_steps, spec.dt)
        mask = np.zeros(spec.world_slots)
        mask[:m] = 1.0
        return {
            "ego": self._ego.astype(np.float32),
            "others": others.astype(np.float32),
            "mask": mask.astype(np.float32),
            "road": self._road.astype(np.float32),
        }

    def _obs_info(self) -> tuple[np.ndarray, dict]:
        from sb3_irp.irp.irp import world_features

        world = self._world()
        obs = world_features(world, self.world_spec).astype(np.float32)
        return obs, ({"world": world} if self.with_world else {})

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        rng = self.np_random
        spec = self.world_spec
        self._steps = 0
        v = rng.uniform(6.0, 12.0)
        self._ego = np.array([0.0, rng.uniform(-0.5, 0.5), 0.0, 0.0, v, 0.0, 0.0, 4.5, 1.8])
        m = int(rng.integers(self.n_others[0], self.n_others[1] + 1))
        m = min(m, spec.world_slots)
        others = np.zeros((m, OTHER_DIM))
        others[:, OTH_S] = rng.uniform(20.0, 90.0, m)
        others[:, OTH_D] = rng.choice([-4.0, 0.0, 4.0], m)
        others[:, 3], others[:, 4] = 4.5, 1.8
        others[:, OTH_V_S] = rng.uniform(0.0, 8.0, m)
        self._others = others  # fixed participant order; observe() chooses and sorts the slots
        self._road = np.array([16.7, 13.9, -6.0, 6.0, self.goal_s, 4.0])
        return self._obs_info()

    def step(self, action):
        spec = self.world_spec
        ego = self._ego
        goal = goal_from_action(np.asarray(action, dtype=np.float64), ego, self._road, spec)
        ego_next = advance(ego, plan(ego, goal), np.float64(spec.dt))
        others_next = self._others.copy()
        others_next[:, OTH_S] += others_next[:, OTH_V_S] * spec.dt
        others_next[:, OTH_D] += others_next[:, OTH_V_D] * spec.dt
        mask = np.ones(len(others_next))
        r, collided, offroad = reward(ego, ego_next, others_next, mask, self._road, spec)
        self._ego, self._others = ego_next, others_next
        self._steps += 1
        terminated = bool(collided or offroad)
        truncated = (not terminated) and (ego_next[EGO_S] >= self.goal_s or self._steps >= self.max_steps)
        obs, info = self._obs_info()
        info.update(is_collision=bool(collided), is_offroad=bool(offroad))
        if truncated:
            info["is_success"] = bool(ego_next[EGO_S] >= self.goal_s)
        return obs, float(r), terminated, truncated, info
