"""A replay buffer that also stores the Frenet world each observation was built from.

Besides SB3's arrays it keeps, per transition ``t`` and env ``e``, the world of ``s_t``:
``ego [B, E, 9]``, ``others [B, E, N, H+1, 7]`` (the predictions made at ``t`` of all ``N = world_slots``
participants, in the env's fixed participant order), ``mask [B, E, N]`` and ``road [B, E, 6]`` (``B`` the
buffer size). Observations of the world are rebuilt with :func:`sb3_irp.world.observe`. The infos SB3
hands to :meth:`add` describe ``s_{t+1}``, so the world of ``s_t``
comes from the algorithm: :class:`sb3_irp.IRP` sets :attr:`WorldReplayBuffer.pending_world` (the world
of its ``_last_obs``) right before SB3's ``_store_transition`` calls :meth:`add`; a direct caller may
pass ``world=`` instead.

Arrays are allocated lazily, at the first :meth:`add` (or the first read of an array): a model
loaded for prediction (``IRP.load(path)``) never allocates its buffer.
"""

from __future__ import annotations

import warnings
from typing import Any, ClassVar, NamedTuple

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.vec_env import VecNormalize

from sb3_irp.world.layout import EGO_DIM, OTHER_DIM, ROAD_DIM

WORLD_KEYS = ("ego", "others", "mask", "road")

# SB3's own arrays, allocated by ReplayBuffer.__init__; we drop them and allocate them on first use
_BASE_ARRAYS = ("observations", "next_observations", "actions", "rewards", "dones", "timeouts")
_WORLD_ARRAYS = ("world_ego", "world_others", "world_mask", "world_road")


class WorldReplayBufferSamples(NamedTuple):
    """SB3's ``ReplayBufferSamples`` fields (same order) plus the world of ``s_t`` as tensors."""

    observations: th.Tensor
    actions: th.Tensor
    next_observations: th.Tensor
    dones: th.Tensor
    rewards: th.Tensor
    discounts: th.Tensor | None = None
    ego: th.Tensor | None = None  # [B, 9]
    others: th.Tensor | None = None  # [B, N, H+1, 7]
    mask: th.Tensor | None = None  # [B, N]
    road: th.Tensor | None = None  # [B, 6]


class WorldReplayBuffer(ReplayBuffer):
    """:class:`~stable_baselines3.common.buffers.ReplayBuffer` that also stores the world at ``t``.

    :param world_slots: ``N``, the participant slots of a world (``WorldSpec.world_slots``); inferred from
        the first world added when ``None``
    :param prediction_steps: ``H`` (the others array holds ``H+1`` steps); inferred when ``None``
    :param max_others: former name of ``world_slots`` (models saved before the rename pass it)

    ``optimize_memory_usage=True`` is not supported (the world of ``s_{t+1}`` is not needed, and
    SB3's memory-optimised layout cannot be combined with timeout handling anyway).
    """

    #: dtype of the stored world arrays (float32 like the env's ``info["world"]``)
    world_dtype: ClassVar[np.dtype] = np.dtype(np.float32)

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        device: th.device | str = "auto",
        n_envs: int = 1,
        optimize_memory_usage: bool = False,
        handle_timeout_termination: bool = True,
        world_slots: int | None = None,
        prediction_steps: int | None = None,
        max_others: int | None = None,
    ):
        if optimize_memory_usage:
            raise ValueError(
                "WorldReplayBuffer does not support optimize_memory_usage=True: pass optimize_memory_usage=False "
                "(the stored world dominates the memory of a transition anyway, see bytes_per_transition())."
            )
        if not isinstance(observation_space, spaces.Box):
            raise ValueError(f"WorldReplayBuffer needs a Box observation space (the features f), got {observation_space}")
        super().__init__(
            buffer_size,
            observation_space,
            action_space,
            device=device,
            n_envs=n_envs,
            optimize_memory_usage=False,
            handle_timeout_termination=handle_timeout_termination,
        )
        # Drop SB3's eagerly created arrays: they (and the world arrays) are created on first use.
        for name in _BASE_ARRAYS:
            self.__dict__.pop(name, None)
        if world_slots is not None and max_others is not None and world_slots != max_others:
            raise ValueError(f"world_slots={world_slots} and its former name max_others={max_others} disagree")
        self.world_slots = world_slots if world_slots is not None else max_others
        self.prediction_steps = prediction_steps
        self._base_allocated = False
        self._world_allocated = False
        #: world of ``s_t`` (dict of ``[n_envs, ...]`` arrays) consumed by the next :meth:`add`
        self.pending_world: dict[str, np.ndarray] | None = None

    def __setstate__(self, state: dict) -> None:
        # buffers pickled before ``max_others`` was renamed ``world_slots``
        if "world_slots" not in state and "max_others" in state:
            state["world_slots"] = state.pop("max_others")
        self.__dict__.update(state)

    # ------------------------------------------------------------------ lazy allocation
    def __getattr__(self, name: str):
        # only called when normal lookup fails, i.e. for arrays not allocated yet
        d = self.__dict__
        if name in _BASE_ARRAYS and d.get("_base_allocated") is False:
            self._allocate_base()
            return d[name]
        if name in _WORLD_ARRAYS and d.get("_world_allocated") is False:
            self._allocate_world()
            return d[name]
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    def _allocate_base(self) -> None:
        n, e = self.buffer_size, self.n_envs
        self.observations = np.zeros((n, e, *self.obs_shape), dtype=self.observation_space.dtype)
        self.next_observations = np.zeros((n, e, *self.obs_shape), dtype=self.observation_space.dtype)
        self.actions = np.zeros((n, e, self.action_dim), dtype=self._maybe_cast_dtype(self.action_space.dtype))
        self.rewards = np.zeros((n, e), dtype=np.float32)
        self.dones = np.zeros((n, e), dtype=np.float32)
        self.timeouts = np.zeros((n, e), dtype=np.float32)
        self._base_allocated = True

    def _allocate_world(self) -> None:
        if self.world_slots is None or self.prediction_steps is None:
            raise RuntimeError(
                "WorldReplayBuffer: the world shapes (world_slots, prediction_steps) are unknown before the first add(); "
                "pass them to the constructor (IRP does)."
            )
        n, e, k, h1 = self.buffer_size, self.n_envs, self.world_slots, self.prediction_steps + 1
        total = n * e * self._world_floats_per_transition() * self.world_dtype.itemsize
        try:
            import psutil

            if total > psutil.virtual_memory().available:
                warnings.warn(
                    f"The world arrays of the replay buffer need {total / 1e9:.2f} GB, more than available", stacklevel=3
                )
        except ImportError:
            pass
        self.world_ego = np.zeros((n, e, EGO_DIM), dtype=self.world_dtype)
        self.world_others = np.zeros((n, e, k, h1, OTHER_DIM), dtype=self.world_dtype)
        self.world_mask = np.zeros((n, e, k), dtype=self.world_dtype)
        self.world_road = np.zeros((n, e, ROAD_DIM), dtype=self.world_dtype)
        self._world_allocated = True

    def _world_floats_per_transition(self) -> int:
        k, h1 = self.world_slots or 0, (self.prediction_steps or 0) + 1
        return EGO_DIM + k * h1 * OTHER_DIM + k + ROAD_DIM

    def bytes_per_transition(self) -> dict[str, int]:
        """Bytes one transition of one env costs, split into SB3's arrays and the world arrays."""
        obs = int(np.prod(self.obs_shape)) * np.dtype(self.observation_space.dtype).itemsize
        act = self.action_dim * np.dtype(self._maybe_cast_dtype(self.action_space.dtype)).itemsize
        sb3 = 2 * obs + act + 3 * 4  # obs, next_obs, action, reward, done, timeout
        world = self._world_floats_per_transition() * self.world_dtype.itemsize
        k, h1 = self.world_slots or 0, (self.prediction_steps or 0) + 1
        return {
            "sb3": sb3,
            "world": world,
            "world_others": k * h1 * OTHER_DIM * self.world_dtype.itemsize,
            "total": sb3 + world,
        }

    # ------------------------------------------------------------------ add / sample
    def _check_world(self, world: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        missing = [key for key in WORLD_KEYS if key not in world]
        if missing:
            raise KeyError(f"world dict lacks {missing}; expected keys {WORLD_KEYS}")
        others = np.asarray(world["others"])
        if others.ndim != 4 or others.shape[0] != self.n_envs or others.shape[-1] != OTHER_DIM:
            raise ValueError(f"world['others'] must be [n_envs={self.n_envs}, N, H+1, {OTHER_DIM}], got {others.shape}")
        k, h1 = others.shape[1], others.shape[2]
        if self.world_slots is None:
            self.world_slots = k
        if self.prediction_steps is None:
            self.prediction_steps = h1 - 1
        if (k, h1 - 1) != (self.world_slots, self.prediction_steps):
            raise ValueError(
                f"world['others'] has N={k}, H={h1 - 1} but the buffer was built for "
                f"N={self.world_slots}, H={self.prediction_steps}"
            )
        expected = {"ego": (self.n_envs, EGO_DIM), "mask": (self.n_envs, k), "road": (self.n_envs, ROAD_DIM)}
        for key, shape in expected.items():
            if np.shape(world[key]) != shape:
                raise ValueError(f"world[{key!r}] must have shape {shape}, got {np.shape(world[key])}")
        return world

    def add(
        self,
        obs: np.ndarray,
        next_obs: np.ndarray,
        action: np.ndarray,
        reward: np.ndarray,
        done: np.ndarray,
        infos: list[dict[str, Any]],
        world: dict[str, np.ndarray] | None = None,
    ) -> None:
        """SB3's ``add`` plus the world of ``obs`` (``world=`` or :attr:`pending_world`, consumed)."""
        if world is None:
            world = self.pending_world
        if world is None:
            raise RuntimeError(
                "WorldReplayBuffer.add() needs the world of s_t: pass world= or set pending_world before add() "
                "(sb3_irp.IRP does this; plain SB3 algorithms cannot fill a WorldReplayBuffer)."
            )
        world = self._check_world(world)
        self.pending_world = None
        pos = self.pos
        self.world_ego[pos] = world["ego"]
        self.world_others[pos] = world["others"]
        self.world_mask[pos] = world["mask"]
        self.world_road[pos] = world["road"]
        super().add(obs, next_obs, action, reward, done, infos)

    def _get_samples(self, batch_inds: np.ndarray, env: VecNormalize | None = None) -> WorldReplayBufferSamples:
        # Same as ReplayBuffer._get_samples (non memory-optimised branch), keeping the env indices
        env_indices = np.random.randint(0, high=self.n_envs, size=(len(batch_inds),))
        return self._get_samples_at(batch_inds, env_indices, env)

    def _get_samples_at(
        self, batch_inds: np.ndarray, env_indices: np.ndarray, env: VecNormalize | None = None
    ) -> WorldReplayBufferSamples:
        """Samples at explicit ``(batch_inds, env_indices)``: the world rows match the transitions.

        Same values as ``ReplayBuffer._get_samples``; the rows are gathered with one flat index per
        array (``np.take``) and wrapped without a second copy (the gather already copied).
        """
        flat = np.asarray(batch_inds) * self.n_envs + np.asarray(env_indices)

        def take(arr: np.ndarray) -> np.ndarray:
            return np.take(arr.reshape(-1, *arr.shape[2:]), flat, axis=0)

        def tensor(arr: np.ndarray) -> th.Tensor:
            return th.as_tensor(arr, device=self.device)

        dones = take(self.dones) * (1 - take(self.timeouts))  # only dones that are not due to timeouts
        return WorldReplayBufferSamples(
            tensor(self._normalize_obs(take(self.observations), env)),
            tensor(take(self.actions)),
            tensor(self._normalize_obs(take(self.next_observations), env)),
            tensor(dones.reshape(-1, 1)),
            tensor(self._normalize_reward(take(self.rewards).reshape(-1, 1), env)),
            None,
            tensor(take(self.world_ego)),
            tensor(take(self.world_others)),
            tensor(take(self.world_mask)),
            tensor(take(self.world_road)),
        )
