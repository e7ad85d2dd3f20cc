"""Does the critic target itself favour a goal, or only the critic fitted to it? (IRP-family models)

    python scripts/target_sweep.py runs/s2e/irp/irp-traffic-v0_1/irp-traffic-v0.zip --algo irp --env irp-traffic-v0

A trained RP/IRP actor at the bounds of its goal range sits at its own critic's optimum
(``scripts/action_gap.py``). This script asks where that preference comes from. It drives the model's
deterministic policy plus Gaussian noise (std ``--noise``) and keeps each visited observation with its
world (``info["world"]``, as the replay buffer stores it). Then, per action dimension, it sweeps that
dimension over ``--grid`` values in ``[-1, 1]``, the others at ``pi(s)``. For every action on the
line it evaluates:

* the model's own critic target ``y(s, a)`` (``model._target_builder``: RP, IRP or IRP+UP, bootstrap
  clip included). The first reward ``r_t`` is the world model's prediction for the swept action on the
  un-inflated world, because the env paid a reward only for the action that was taken;
* the online critic ``Q(s, a)`` (the minimum over its critics, as the target uses).

Per dimension it prints the mean over states of the spread ``max - min`` of ``y`` and of ``Q``, the
mean correlation between ``y`` and ``Q`` along the line, and for each of the two the share of states
whose best value lies at a bound (the first or the last grid point). If ``y`` is flat or peaks inside
while ``Q`` peaks at a bound, the critic extrapolates; if ``y`` itself peaks at the bound, the target
does.
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch as th

import envs  # noqa: F401  (registers the gymnasium ids)
from sb3_irp.irp.buffer import WorldReplayBufferSamples
from sb3_irp.world import advance, goal_from_action, plan, reward

DIMS = ("T", "d", "s", "v")


def first_reward(ego, action, others, mask, road, spec) -> th.Tensor:
    """``R_{t, delta}`` the world model predicts for ``action`` (``[B, 1]``): one ``dt`` along its plan."""
    ego1 = advance(ego, plan(ego, goal_from_action(action, ego, spec)), th.tensor(spec.dt, dtype=ego.dtype))
    r, _, _ = reward(ego, ego1, others[:, :, 1], mask, road, spec)
    return r[:, None]


@th.no_grad()
def target_sweep(model, obs: np.ndarray, world: dict, grid: int) -> dict[str, object]:
    builder, spec = model._target_builder, model.world_spec
    n = len(obs)
    o = th.as_tensor(obs)
    w = {k: th.as_tensor(np.asarray(v, dtype=np.float32)) for k, v in world.items()}
    a_pi = model.actor(o)
    values = th.linspace(-1.0, 1.0, grid)
    rep = lambda x: x.repeat_interleave(grid, dim=0)  # noqa: E731  [n * grid, ...], grid-major per state
    out: dict[str, object] = {"states": n, "grid": grid}
    for j, name in enumerate(DIMS):
        a = a_pi.unsqueeze(1).repeat(1, grid, 1)
        a[:, :, j] = values
        a = a.reshape(-1, 4)
        ego, others, mask, road = rep(w["ego"]), rep(w["others"]), rep(w["mask"]), rep(w["road"])
        samples = WorldReplayBufferSamples(
            rep(o),
            a,
            rep(o),
            th.zeros(n * grid, 1),
            first_reward(ego, a, others, mask, road, spec),
            None,
            ego,
            others,
            mask,
            road,
        )
        y = builder(samples, model.actor_target, model.critic_target).target.reshape(n, grid)
        q = th.cat(model.critic(rep(o), a), dim=1).min(dim=1).values.reshape(n, grid)
        yc, qc = y - y.mean(1, keepdim=True), q - q.mean(1, keepdim=True)
        corr = (yc * qc).sum(1) / (yc.norm(dim=1) * qc.norm(dim=1)).clamp_min(1e-12)
        at_bound = lambda v: float(((v.argmax(1) == 0) | (v.argmax(1) == grid - 1)).float().mean())  # noqa: E731
        out[name] = {
            "target_spread": float((y.max(1).values - y.min(1).values).mean()),
            "critic_spread": float((q.max(1).values - q.min(1).values).mean()),
            "corr": float(corr.mean()),
            "target_best_at_bound": at_bound(y),
            "critic_best_at_bound": at_bound(q),
        }
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("model", help="an RP / IRP / IRP+UP model (zoo run or check_learning.py --save)")
    parser.add_argument("--env", default="irp-obstacles-v0")
    parser.add_argument("--config", type=json.loads, default={}, help="env config overrides (JSON)")
    parser.add_argument("--algo", default=None, help="zoo algorithm of MODEL (rp, irp, irp_up)")
    parser.add_argument("--states", type=int, default=256)
    parser.add_argument("--grid", type=int, default=11)
    parser.add_argument("--noise", type=float, default=0.3)
    parser.add_argument("--seed", type=int, default=123)
    args = parser.parse_args()
    if args.states < 1 or args.grid < 3:
        parser.error("--states must be at least 1 and --grid at least 3")
    if args.algo in ("ddpg", "ddpg_control"):
        parser.error(f"{args.algo} has no model-based target to sweep")
    th.set_num_threads(1)
    from action_gap import load, visited_worlds  # the same loader and state visits (sibling script)

    model, config = load(args.model, args.algo, args.env, args.config)
    obs, world = visited_worlds(model, args.env, config, args.states, args.noise, args.seed)
    print(json.dumps({"model": args.model, **target_sweep(model, obs, world, args.grid)}, indent=1))


if __name__ == "__main__":
    main()
