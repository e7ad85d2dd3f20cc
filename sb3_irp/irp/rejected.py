"""Rejected goals: critic rows at the goals the env's safety filter replaced, with world-model targets.

With the env's safety filter on (``envs/safety.py``), a goal whose plan the world model predicts to
collide, leave the road or miss the goal lane is replaced by the lattice's decision before it is
executed, and the transition stores the executed goal (:mod:`sb3_irp.common.actions`). The critic is
then fitted only at goals that are safe, and ``Q(s, a)`` at the unsafe goal the actor proposed is an
extrapolation: measured on the validation seeds, the policies trained with the filter collide in
47-100 % of the episodes without it (``results/validation/period/README.md``, eleventh slice).

RP's and IRP's targets need no real transition beyond ``s_t``, only its world and the action (the
rewards along the plan and the bootstrap at the predicted ``o_H``), except the first reward ``r_t``,
which the world model predicts for an action the env did not execute
(:func:`~sb3_irp.irp.counterfactual.rows_at_actions`). So the rejected goal is kept, with the world of
``s_t``, in a side buffer of its own, and ``IRP(rejected_goals=K)`` adds ``K`` rows drawn uniformly from
it to every critic update: ``Q`` is fitted at the goals the actor proposes where they are unsafe, to the
target that sees them collide. The main buffer (and so ``critic_error`` and the stored episodes) is
unchanged. ``save_replay_buffer`` writes the side buffer into the same file (under
:data:`REJECTED_EXTRA`) and ``load_replay_buffer`` restores it, so a resumed run keeps its rejected goals;
``save`` (the model zip) holds neither buffer, as in SB3.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces

from sb3_irp.irp.buffer import WorldReplayBuffer, WorldReplayBufferSamples
from sb3_irp.irp.counterfactual import FirstStep, rows_at_actions

#: the name of the side buffer among the extras of a saved replay-buffer file
REJECTED_EXTRA = "rejected_goals"


class RejectedGoals:
    """The goals the env's safety filter rejected, each with the observation and world of its ``s_t``.

    :param capacity: rows kept (FIFO, the oldest overwritten first)
    :param observation_space: the env's observation space
    :param action_space: the goal action space (``Box(-1, 1, (4,))``)
    :param world_slots: ``N`` of the stored worlds (``WorldSpec.world_slots``)
    :param prediction_steps: ``H`` of the stored worlds
    :param device: where the sampled tensors go
    """

    def __init__(
        self,
        capacity: int,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        world_slots: int,
        prediction_steps: int,
        device: th.device | str = "cpu",
    ):
        # one env column: rows are added one rejected goal at a time, whichever env it came from
        self.buffer = WorldReplayBuffer(
            capacity,
            observation_space,
            action_space,
            device=device,
            n_envs=1,
            world_slots=world_slots,
            prediction_steps=prediction_steps,
        )

    def size(self) -> int:
        """Rows stored."""
        return self.buffer.size()

    def add(
        self,
        obs: np.ndarray,
        proposed: np.ndarray,
        world: dict[str, np.ndarray],
        infos: list[dict[str, Any]],
    ) -> int:
        """Keep the proposed goal of every env whose ``info["filtered"]`` is true.

        :param obs: ``[n_envs, obs_dim]``, the observations of ``s_t`` the goals were proposed at
        :param proposed: ``[n_envs, 4]``, the actions the policy gave the envs (before the filter)
        :param world: the worlds of ``s_t`` (dict of ``[n_envs, ...]`` arrays, the buffer's ``WORLD_KEYS``)
        :param infos: the step infos
        :return: the number of rows added
        """
        added = 0
        for i, info in enumerate(infos):
            if info is None or not info.get("filtered", False):
                continue
            row = {k: v[i : i + 1] for k, v in world.items()}
            # reward and done are placeholders: sample() replaces both with the world model's first step
            zero = np.zeros(1, dtype=np.float32)
            self.buffer.add(obs[i : i + 1], obs[i : i + 1], proposed[i : i + 1], zero, zero, [{}], world=row)
            added += 1
        return added

    def sample(self, k: int, first_step: FirstStep) -> WorldReplayBufferSamples:
        """``k`` rows drawn uniformly, each with the first reward and termination that ``first_step``
        (:func:`~sb3_irp.irp.counterfactual.first_step_of`) predicts for its rejected goal."""
        rows = self.buffer.sample(k)
        return rows_at_actions(rows, rows.actions, first_step)
