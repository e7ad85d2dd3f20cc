"""Why does a trained goal policy stand behind an obstacle? The critic and the target over the goal plane.

    python research/standing.py results/models/rp-irp-obstacles-v0.zip --algo rp --episodes 30 \
        --json standing.json --plot standing.png

Most failures of the goal-action learners on scenario 1 are time-outs in which the car stops behind a
parked car and stays (``results/validation/period/README.md``). Three explanations predict different
things at those states:

1. **the actor is stuck**: the critic already values a pass above standing, but DDPG's actor climbs
   ``dQ/da`` from where it is, and the standing goal is a local maximum of ``Q(s, .)`` (passing left and
   passing right are two other modes, out of reach of a gradient step);
2. **the critic has not learned the pass**: the target ``y(s, a)`` prefers a pass, the fitted ``Q`` does not;
3. **the target itself prefers standing**: predicted rewards plus bootstrap rank a pass below standing.

The script drives the model's deterministic policy through ``--episodes`` validation episodes (seeds from
``--seed``) and keeps the *standing states*: the ego slower than ``--speed`` m/s at least 3 s into the
episode, one in every ``--stride`` steps. At each it evaluates, over a grid of ``--grid`` x ``--grid``
actions in ``(a_d, a_v)`` (the lateral goal and the goal speed; ``a_T`` and ``a_s`` at the policy's own),
the online critic ``Q(s, a)`` (minimum over critics) and the model's own critic target ``y(s, a)``
(``model.critic_targets``, as ``research/target_sweep.py``). Printed (and written with ``--json``):

* the number of standing states and of episodes with one;
* for ``Q`` and for ``y``: the mean of ``max_grid - value(pi(s))`` and of ``max_grid - min_grid`` (how much
  the goal matters at all), the share of states whose grid
  maximum lies at a *passing goal* (``|d_target| >= 2`` m, half a lane: a goal in a neighbouring lane)
  and is more than ``--margin`` above the policy's value, and the mean ``|d_target|`` of the maximum;
* the share of states where both ``Q`` and ``y`` peak at a passing goal (explanation 1), where only
  ``y`` does (2), where neither does (3).

``--replan-periods 0.2,0.6,1.2,3`` (IRP / IRP+UP models) recomputes the target ``y`` over the same plane
at the same states with the target actor re-planning every given period (``IRP.replan_period``; the
critics and the actors stay the model's): how much the stored goal matters to the target as the goal
is held longer (at the horizon the target is RP's). Written under ``replan_sweep``.
``--input-inflations propagated,observed`` (IRP+UP models) does the same with the boxes of the networks'
inputs at predicted steps (``IRP.input_inflation``): written under ``inflation_sweep``.

``--plot`` draws the mean over standing states of ``Q - Q(pi)`` and ``y - y(pi)`` over the plane.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
from pathlib import Path

import numpy as np
import torch as th

import envs  # noqa: F401  (registers the gymnasium ids)
from sb3_irp.irp.buffer import WORLD_KEYS
from sb3_irp.irp.targets import min_q
from sb3_irp.world import goal_from_action
from sb3_irp.world.layout import EGO_S_DOT, G_D

sys.path.insert(0, str(Path(__file__).parent))
from target_sweep import per_state, worlds_at  # noqa: E402  (the sibling script's rows at a grid of actions)

#: m: a lateral goal at least half a lane from the target lane's centre aims at a neighbouring lane
PASSING_D = 2.0


def standing_states(model, env, episodes: int, seed: int, speed: float, stride: int) -> tuple[np.ndarray, dict, int]:
    """Observations ``[n, obs_dim]`` and worlds (a dict of ``[n, ...]``) of the standing states, and the
    number of episodes that had one."""
    observations, worlds, with_standing = [], [], 0
    min_step = int(round(3.0 / env.unwrapped.world_spec.dt))
    for e in range(episodes):
        obs, info = env.reset(seed=seed + e)
        step, found, done = 0, 0, False
        while not done:
            ego_speed = float(info["world"]["ego"][EGO_S_DOT])
            if step >= min_step and ego_speed < speed:
                if found % stride == 0:
                    observations.append(obs)
                    worlds.append({k: np.asarray(info["world"][k]) for k in WORLD_KEYS})
                found += 1
            action, _ = model.predict(obs, deterministic=True)
            obs, _, terminated, truncated, info = env.step(action)
            done = terminated or truncated
            step += 1
        with_standing += found > 0
    if not observations:
        return np.zeros((0,) + env.observation_space.shape, np.float32), {}, 0
    world = {k: np.stack([w[k] for w in worlds]) for k in WORLD_KEYS}
    return np.asarray(observations, dtype=np.float32), world, with_standing


@th.no_grad()
def goal_plane(model, obs: np.ndarray, world: dict, grid: int) -> dict[str, th.Tensor]:
    """``Q``, ``y`` ``[n, grid, grid]`` (rows ``a_d``, columns ``a_v``), their values at ``pi(s)`` ``[n]``, and
    the lateral goal ``d_target`` (m) of every grid action ``[n, grid, grid]``."""
    spec = model.world_spec
    n = len(obs)
    a_pi = model.actor(th.as_tensor(obs))
    values = th.linspace(-1.0, 1.0, grid)
    a = a_pi[:, None, None, :].repeat(1, grid, grid, 1)
    a[..., 1] = values[None, :, None]
    a[..., 3] = values[None, None, :]
    a = th.cat([a.reshape(n, grid * grid, 4), a_pi[:, None]], dim=1)  # the policy's own action last
    rows = worlds_at(obs, world, a, spec)
    y = per_state(model.critic_targets(rows, model.actor_target, model.critic_target).target, n)
    q = per_state(min_q(model.critic, rows.observations, rows.actions), n)
    d = per_state(goal_from_action(rows.actions, rows.ego, rows.road, spec)[:, G_D], n)
    shape = (n, grid, grid)
    return {
        "q": q[:, :-1].reshape(shape),
        "y": y[:, :-1].reshape(shape),
        "q_pi": q[:, -1],
        "y_pi": y[:, -1],
        "d": d[:, :-1].reshape(shape),
        "d_pi": d[:, -1],
    }


def summarize(plane: dict[str, th.Tensor], margin: float) -> dict[str, object]:
    """The figures of the module docstring from :func:`goal_plane`'s output."""
    n = plane["q"].shape[0]
    out: dict[str, object] = {"states": n, "policy_abs_d_target_mean": float(plane["d_pi"].abs().mean())}
    passes = {}
    for key in ("q", "y"):
        v = plane[key].reshape(n, -1)
        best, idx = v.max(dim=1)
        d_best = plane["d"].reshape(n, -1).gather(1, idx[:, None]).squeeze(1)
        gain = best - plane[f"{key}_pi"]
        passes[key] = (d_best.abs() >= PASSING_D) & (gain > margin)
        out[key] = {
            "value_at_pi_mean": float(plane[f"{key}_pi"].mean()),
            "plane_range_mean": float((v.max(dim=1).values - v.min(dim=1).values).mean()),
            "grid_max_minus_pi_mean": float(gain.mean()),
            "share_best_is_pass": float(passes[key].float().mean()),
            "abs_d_target_of_best_mean": float(d_best.abs().mean()),
        }
    out["share_actor_stuck"] = float((passes["q"] & passes["y"]).float().mean())
    out["share_critic_behind_target"] = float((~passes["q"] & passes["y"]).float().mean())
    out["share_target_prefers_standing"] = float((~passes["q"] & ~passes["y"]).float().mean())
    out["share_critic_only"] = float((passes["q"] & ~passes["y"]).float().mean())
    return out


#: the target settings a sweep varies: the models each applies to, and its value in models saved before it existed
SWEEPS = {
    "replan_period": ("an IRP or IRP+UP model (prediction='irp')", lambda m: getattr(m, "prediction", None) == "irp", None),
    "input_inflation": ("an IRP+UP model (uncertainty=True)", lambda m: bool(getattr(m, "uncertainty", False)), "propagated"),
}


@contextlib.contextmanager
def target_setting(model, name: str, value):
    """Within the block the model's critic target is built with its setting ``name`` (a key of
    :data:`SWEEPS`: ``IRP.replan_period`` or ``IRP.input_inflation``) set to ``value``; the critics and
    actors stay the model's, and its own setting is restored afterwards."""
    what, applies, default = SWEEPS[name]
    if not applies(model):
        raise ValueError(f"a sweep of {name} needs {what}")

    def set_value(v) -> None:
        setattr(model, name, v)
        model.replan_steps = model._replan_steps(model.world_spec)
        model._build_targets()

    own = getattr(model, name, default)
    try:
        set_value(value)
        yield model
    finally:
        set_value(own)


def setting_sweep(model, obs: np.ndarray, world: dict, grid: int, name: str, values: list, margin: float) -> dict:
    """``{str(value): summary of y}``: the target's plane at the same states with the model's target setting
    ``name`` set to each value (:func:`target_setting`)."""
    out = {}
    for value in values:
        with target_setting(model, name, value):
            out[str(value)] = summarize(goal_plane(model, obs, world, grid), margin)["y"]
    return out


def plot(plane: dict[str, th.Tensor], path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from sb3_irp.common.io import save_figure

    fig, axes = plt.subplots(1, 2, figsize=(9, 3.8))
    for ax, key, title in zip(axes, ("q", "y"), ("critic Q - Q(pi)", "target y - y(pi)")):
        rel = (plane[key] - plane[f"{key}_pi"][:, None, None]).mean(0).numpy()
        im = ax.imshow(rel, origin="lower", extent=(-1, 1, -1, 1), aspect="auto", cmap="viridis")
        ax.set_xlabel("a_v (goal speed, -1 = 0 m/s, +1 = v_max)")
        ax.set_ylabel("a_d (lateral goal, 0 = target lane centre)")
        ax.set_title(f"{title}, mean over {plane[key].shape[0]} standing states", fontsize=9)
        fig.colorbar(im, ax=ax)
    fig.tight_layout()
    save_figure(fig, path)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("model", help="an RP / IRP / IRP+UP model (zoo run)")
    parser.add_argument("--algo", default="rp", help="zoo algorithm of MODEL (rp, irp, irp_up)")
    parser.add_argument("--env", default="irp-obstacles-v0")
    parser.add_argument("--config", type=json.loads, default={}, help="env config overrides (JSON)")
    parser.add_argument("--episodes", type=int, default=30)
    parser.add_argument("--seed", type=int, default=20_000, help="first episode seed (default: validation)")
    parser.add_argument("--speed", type=float, default=1.0, help="m/s: slower than this counts as standing")
    parser.add_argument("--stride", type=int, default=5, help="keep one in every STRIDE standing steps")
    parser.add_argument("--grid", type=int, default=11)
    parser.add_argument("--margin", type=float, default=0.5, help="a pass must beat pi(s) by this much")
    parser.add_argument("--replan-periods", default=None, help="comma-separated seconds: the re-planning sweep")
    parser.add_argument("--input-inflations", default=None,
                        help="comma-separated input_inflation values (propagated,observed): the inflation sweep")  # fmt: skip
    parser.add_argument("--json", default=None)
    parser.add_argument("--plot", default=None)
    args = parser.parse_args()
    periods = [float(p) for p in args.replan_periods.split(",")] if args.replan_periods else []
    inflations = args.input_inflations.split(",") if args.input_inflations else []
    if args.episodes < 1 or args.grid < 3 or args.stride < 1:
        parser.error("--episodes and --stride must be at least 1, --grid at least 3")
    if args.algo in ("ddpg", "ddpg_control"):
        parser.error(f"{args.algo} has no model-based target")
    th.set_num_threads(1)
    import gymnasium as gym
    from action_gap import load

    model, config = load(args.model, args.algo, args.env, args.config)
    env = gym.make(args.env, config=config)
    obs, world, episodes_with = standing_states(model, env, args.episodes, args.seed, args.speed, args.stride)
    result: dict[str, object] = {"model": args.model, "episodes": args.episodes, "episodes_with_standing": episodes_with}
    if len(obs):
        plane = goal_plane(model, obs, world, args.grid)
        result.update(summarize(plane, args.margin))
        if args.plot:
            plot(plane, args.plot)
        if periods:
            result["replan_sweep"] = setting_sweep(model, obs, world, args.grid, "replan_period", periods, args.margin)
        if inflations:
            result["inflation_sweep"] = setting_sweep(model, obs, world, args.grid, "input_inflation", inflations, args.margin)
    else:
        result["states"] = 0
    text = json.dumps(result, indent=1)
    print(text)
    if args.json:
        from sb3_irp.common.io import write_text

        write_text(args.json, text + "\n")


if __name__ == "__main__":
    main()
