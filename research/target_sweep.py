"""Does the critic target itself favour a goal, or only the critic fitted to it? (IRP-family models)

    python research/target_sweep.py runs/s2e/irp/irp-traffic-v0_1/irp-traffic-v0.zip --algo irp --env irp-traffic-v0

A trained RP/IRP actor at the bounds of its goal range sits at its own critic's optimum
(``research/action_gap.py``). This script asks where that preference comes from. It drives the model's
deterministic policy plus Gaussian noise (std ``--noise``) and keeps each visited observation with its
world (``info["world"]``, as the replay buffer stores it). Then, per action dimension, it sweeps that
dimension over ``--grid`` values in ``[-1, 1]``, the others at ``pi(s)``. For every action on the
line it evaluates:

* the model's own critic target ``y(s, a)`` (``model.critic_targets``: RP, IRP or IRP+UP, bootstrap
  clip included). The first reward ``r_t`` and whether the first step ends the episode are the world
  model's prediction for the swept action on the un-inflated world, because the env paid a reward only
  for the action that was taken (the learner's counterfactual rows, ``rows_at_actions``);
* the online critic ``Q(s, a)`` (the minimum over its critics, as the target uses).

Per dimension it prints (:func:`line_stats`) the mean over states of the spread ``max - min`` of ``y``
and of ``Q``, the mean correlation between ``y`` and ``Q`` along the line, and for each of the two the
share of states whose best value lies at a bound (the first or the last grid point). If ``y`` is flat or
peaks inside while ``Q`` peaks at a bound, the critic extrapolates; if ``y`` itself peaks at the bound,
the target does. Why it does, the remaining figures tell apart:

* ``target_r2_linear``: the median over states of the R^2 of an affine fit ``y ~ c0 + c1 a_j``. Near 1,
  ``y`` is affine along the line, and an affine function always peaks at a bound;
* ``rollout_end_flips``: the share of lines along which the predicted rollout's ending (a predicted
  collision or leaving the road) changes: a knife edge, where ``y`` jumps;
* ``best_minus_anchor``: the mean ``|argmax_a y - a_anchor|`` along the line, with ``a_anchor`` the
  policy's own action on that dimension. Near 0, the target prefers what the policy already does.

``--rollout-model OTHER`` swaps the networks the target runs: ``pi'`` and ``Q'`` (re-planning and bootstrap)
are OTHER's, and the lines are anchored at OTHER's actor, on the states MODEL's policy visits. With an
unsaturated ``pi'`` (an RP model) this asks whether an IRP target peaks at ``pi'``'s goal or at the bounds.
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch as th

import envs  # noqa: F401  (registers the gymnasium ids)
from sb3_irp.irp.buffer import WorldReplayBufferSamples
from sb3_irp.irp.counterfactual import first_step_of, rows_at_actions
from sb3_irp.irp.targets import min_q

DIMS = ("T", "d", "s", "v")


def worlds_at(obs: np.ndarray, world: dict, actions: th.Tensor, spec) -> WorldReplayBufferSamples:
    """The states ``obs`` / ``world`` (``n`` rows) at ``actions [n, m, 4]``: ``m n`` rows laid out copy-major
    (row ``j n + i`` is state ``i`` at ``actions[i, j]``; :func:`per_state` turns a result back into
    ``[n, m]``), each with the first reward and termination the world model predicts for its action, as the
    learner's counterfactual rows get them (:func:`sb3_irp.irp.counterfactual.rows_at_actions`)."""
    n = actions.shape[0]
    o = th.as_tensor(obs)
    w = {k: th.as_tensor(np.asarray(v, dtype=np.float32)) for k, v in world.items()}
    zeros = th.zeros(n, 1)
    base = WorldReplayBufferSamples(o, actions[:, 0], o, zeros, zeros, None, w["ego"], w["others"], w["mask"], w["road"])
    return rows_at_actions(base, actions.transpose(0, 1).reshape(-1, actions.shape[-1]), first_step_of(spec))


def per_state(x: th.Tensor, n: int) -> th.Tensor:
    """A ``[m n]`` result over :func:`worlds_at`'s copy-major rows as ``[n, m]`` (row: state, column: action)."""
    return x.reshape(-1, n).T


def line_stats(y: th.Tensor, q: th.Tensor, ends: th.Tensor, values: th.Tensor, anchor: th.Tensor) -> dict:
    """Statistics of ``n`` action lines: target ``y [n, grid]``, critic ``q [n, grid]``, the predicted
    rollout's ending ``ends [n, grid]`` (bool), the swept ``values [grid]`` and the anchor action ``[n]``."""
    grid = len(values)
    yc, qc = y - y.mean(1, keepdim=True), q - q.mean(1, keepdim=True)
    corr = (yc * qc).sum(1) / (yc.norm(dim=1) * qc.norm(dim=1)).clamp_min(1e-12)
    at_bound = lambda v: float(((v.argmax(1) == 0) | (v.argmax(1) == grid - 1)).float().mean())  # noqa: E731
    # affine least squares along each line, in float64: R^2 = 1 - SS_res / SS_tot (1 for a flat line)
    x = values.double() - values.double().mean()
    yd = y.double() - y.double().mean(1, keepdim=True)
    slope = (yd * x).sum(1) / (x * x).sum()
    ss_res, ss_tot = (yd - slope[:, None] * x).pow(2).sum(1), yd.pow(2).sum(1)
    r2 = th.where(ss_tot > 1e-12, 1.0 - ss_res / ss_tot.clamp_min(1e-12), th.ones_like(ss_tot))
    return {
        "target_mean": float(y.mean()),
        "target_spread": float((y.max(1).values - y.min(1).values).mean()),
        "critic_spread": float((q.max(1).values - q.min(1).values).mean()),
        "corr": float(corr.mean()),
        "target_best_at_bound": at_bound(y),
        "critic_best_at_bound": at_bound(q),
        "target_r2_linear": float(r2.median()),
        "rollout_end_flips": float((ends[:, 1:] != ends[:, :-1]).any(1).float().mean()),
        "best_minus_anchor": float((values[y.argmax(1)] - anchor).abs().mean()),
    }


@th.no_grad()
def target_sweep(model, obs: np.ndarray, world: dict, grid: int, rollout_model=None) -> dict[str, object]:
    """Sweep every action dimension of the states ``obs`` / ``world`` (see the module docstring).

    ``rollout_model``: the model whose ``actor_target``/``critic_target`` the target runs and whose actor
    anchors the lines (default: ``model``); ``model``'s target builder and online critic are used either way.
    """
    spec = model.world_spec
    nets = model if rollout_model is None else rollout_model
    n = len(obs)
    a_pi = nets.actor(th.as_tensor(obs))
    values = th.linspace(-1.0, 1.0, grid)
    out: dict[str, object] = {"states": n, "grid": grid}
    for j, name in enumerate(DIMS):
        a = a_pi.unsqueeze(1).repeat(1, grid, 1)
        a[:, :, j] = values
        rows = worlds_at(obs, world, a, spec)
        t = model.critic_targets(rows, nets.actor_target, nets.critic_target)
        y = per_state(t.target, n)
        q = per_state(min_q(model.critic, rows.observations, rows.actions), n)
        ends = per_state(t.ended_collision | t.ended_offroad, n)
        out[name] = line_stats(y, q, ends, values, a_pi[:, j])
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("model", help="an RP / IRP / IRP+UP model (zoo run or check_learning.py --save)")
    parser.add_argument("--env", default="irp-obstacles-v0")
    parser.add_argument("--config", type=json.loads, default={}, help="env config overrides (JSON)")
    parser.add_argument("--algo", default=None, help="zoo algorithm of MODEL (rp, irp, irp_up)")
    parser.add_argument("--rollout-model", default=None, help="run the target with this model's pi' and Q' instead")
    parser.add_argument("--rollout-algo", default=None, help="zoo algorithm of --rollout-model")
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
    other = None
    if args.rollout_model is not None:
        if args.rollout_algo in ("ddpg", "ddpg_control"):
            parser.error(
                f"--rollout-algo {args.rollout_algo}: the rollout needs a goal policy of the same env (rp, irp, irp_up)"
            )
        other, _ = load(args.rollout_model, args.rollout_algo, args.env, args.config)
        if other.observation_space.shape != model.observation_space.shape:
            parser.error(
                f"--rollout-model observes {other.observation_space.shape}, MODEL {model.observation_space.shape}: "
                "the two must come from the same env"
            )
    obs, world = visited_worlds(model, args.env, config, args.states, args.noise, args.seed)
    result = target_sweep(model, obs, world, args.grid, rollout_model=other)
    print(json.dumps({"model": args.model, "rollout_model": args.rollout_model or args.model, **result}, indent=1))


if __name__ == "__main__":
    main()
