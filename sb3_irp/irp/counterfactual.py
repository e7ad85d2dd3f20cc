"""Counterfactual actions: critic samples at actions the agent did not take, with world-model targets.

DDPG fits ``Q(s, a)`` only at the stored actions, which cluster around the actor's output plus
exploration noise; away from them ``Q`` is an extrapolation. RP's target needs no real transition
beyond ``s_t``: the planned trajectory of any goal and the stored predictions of the others give
``y(s_t, a)`` for every ``a``, except the first reward ``r_t``, which the env paid for the taken action
only. For a counterfactual action the world model predicts that reward too, on the stored (true,
un-inflated) world, as the env computes it::

    ego_1 = advance(ego_0, plan(ego_0, goal(a, ego_0)), dt)
    r_0, collided, offroad = g(ego_0, ego_1, others[:, :, 1])          (sb3_irp.world.reward)

and a predicted collision or exit in that first step ends the rollout there (``done``), as a real
terminal does. ``IRP(counterfactual_actions=M)`` adds ``M`` such actions per sampled transition to
every critic update, drawn uniformly in ``[-1, 1]^4``. The reason (``results/validation/``,
``research/standing.py``): behind a parked car RP's own target ranks a pass above standing, but the
critic, fitted only near the actions the standing policy takes, does not, so the actor never turns.
"""

from __future__ import annotations

import functools
from collections.abc import Callable

import torch as th

from sb3_irp.irp.buffer import WorldReplayBufferSamples
from sb3_irp.irp.compiled import CompiledOrEager
from sb3_irp.world import advance, goal_from_action, plan, reward
from sb3_irp.world.layout import WorldSpec


def predicted_first_step(
    ego: th.Tensor, others: th.Tensor, mask: th.Tensor, road: th.Tensor, actions: th.Tensor, spec: WorldSpec
) -> tuple[th.Tensor, th.Tensor]:
    """``(r_0, done)``, each ``[B]``: the world model's reward of ``actions [B, 4]`` over the first ``dt`` from
    the stored worlds (``ego [B, 9]``, ``others [B, N, H+1, 7]`` at their step-1 predictions, ``mask``,
    ``road``), and whether that step ends the episode (bool: a collision or leaving the road)."""
    goal = goal_from_action(actions.to(ego.dtype), ego, road, spec)
    ego1 = advance(ego, plan(ego, goal), th.tensor(spec.dt, dtype=ego.dtype))
    r, collided, offroad = reward(ego, ego1, others[:, :, 1], mask, road, spec)
    return r, collided | offroad


#: ``(ego, others, mask, road, actions) -> (r_0, done)``: :func:`predicted_first_step` of one spec
FirstStep = Callable[..., tuple[th.Tensor, th.Tensor]]


def first_step_of(spec: WorldSpec, compile: bool = False) -> FirstStep:
    """:func:`predicted_first_step` with ``spec`` bound; ``compile=True`` torch.compiles it
    (:class:`~sb3_irp.irp.compiled.CompiledOrEager`: the same numbers, ~15x faster on a CPU for the guide's
    ``(1 + M) B`` rows, where eager it took a quarter of a guided update)."""
    fn = functools.partial(predicted_first_step, spec=spec)
    return CompiledOrEager("predicted_first_step", fn) if compile else fn


def rows_at_actions(samples: WorldReplayBufferSamples, actions: th.Tensor, first_step: FirstStep) -> WorldReplayBufferSamples:
    """The stored worlds of ``samples`` (``B`` rows) at ``actions [K * B, 4]`` (copy-major: row ``j * B + i``
    is world ``i`` at ``actions[j * B + i]``), each with the first reward and termination of ``first_step``
    (:func:`first_step_of`): ``K * B`` rows, as the env would have paid them for those actions."""
    b = samples.actions.shape[0]
    if actions.shape[0] % b:
        raise ValueError(f"{actions.shape[0]} actions for {b} worlds: need a multiple")
    k = actions.shape[0] // b
    rep = lambda x: x.repeat(k, *([1] * (x.dim() - 1)))  # noqa: E731  [k * B, ...], copy-major
    actions = actions.to(samples.actions.dtype)
    ego, others, mask, road = (rep(x) for x in (samples.ego, samples.others, samples.mask, samples.road))
    r0, done = first_step(ego, others, mask, road, actions)
    return WorldReplayBufferSamples(
        rep(samples.observations),
        actions,
        rep(samples.next_observations),
        done[:, None].to(samples.dones.dtype),
        r0[:, None].to(samples.rewards.dtype),
        None if samples.discounts is None else rep(samples.discounts),
        ego,
        others,
        mask,
        road,
    )


def uniform_actions(n: int, like: th.Tensor) -> th.Tensor:
    """``n`` actions drawn uniformly in ``[-1, 1]^A`` (``A``, dtype and device of ``like [B, A]``)."""
    actions = th.rand((n, like.shape[1]), device=like.device)
    return (2.0 * actions - 1.0).to(like.dtype)


def with_counterfactual_actions(samples: WorldReplayBufferSamples, m: int, first_step: FirstStep) -> WorldReplayBufferSamples:
    """``samples`` followed by ``m`` copies of each transition's world with actions drawn uniformly in
    ``[-1, 1]^4`` and the first reward and termination of ``first_step`` (:func:`first_step_of`):
    ``(1 + m) B`` rows, the stored ones first (unchanged)."""
    if m < 1:
        return samples
    drawn = uniform_actions(m * samples.actions.shape[0], samples.actions)
    return with_rows(samples, rows_at_actions(samples, drawn, first_step))


def with_rows(samples: WorldReplayBufferSamples, extra: WorldReplayBufferSamples | None) -> WorldReplayBufferSamples:
    """``samples`` followed by ``extra`` row-wise (``samples`` itself when ``extra`` is ``None``); a field absent
    (``None``) in ``samples`` stays absent."""
    if extra is None:
        return samples
    return WorldReplayBufferSamples(*(None if a is None else th.cat([a, x], dim=0) for a, x in zip(samples, extra)))
