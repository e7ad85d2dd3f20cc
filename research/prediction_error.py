"""How well do RP and IRP predict the rewards the env then pays? (the premise of the paper's IRP, Sec. 3.3)

    python research/prediction_error.py MODEL.zip                  # env config from the model's run folder
    python research/prediction_error.py MODEL.zip --config '{"policy_frequency": 5}' --episodes 20
    python research/prediction_error.py --untrained --env irp-traffic-v0

The paper's argument for IRP: the AV re-plans every step, so RP's rewards, predicted along the plan of
``a_t`` held for the whole horizon, are not the rewards the AV is then paid; IRP's, predicted by
re-planning with the policy every step, are. This script measures both on closed-loop episodes.

It drives the policy deterministically in the env (re-planning every policy step, tracked, with the
env's noise), records the world at every step and the rewards paid, and for every step ``t`` whose
next ``H'`` steps lie inside the episode (or whose episode terminated within them) predicts
``P_t = sum_{k=1}^{H'-1} gamma^k R_{t+k}`` with the targets' own code (:class:`TargetBuilder`, RP and
IRP), the model's actor standing in for the target actor. It compares ``P_t`` with the realized
``G_t = sum_{k=1}^{H'-1} gamma^k r_{t+k}`` (a real termination ends it, as a predicted one ends
``P_t``). Steps whose horizon reaches past a goal or time-limit truncation are left out: the
prediction drives on, the episode does not. Printed per method: mean ``P - G``, mean ``|P - G|``,
the ego's position error at ``H'`` (m), and how the predicted crash (collision or off-road within
the horizon) agrees with the real one. ``--json`` writes the same numbers.
"""

from __future__ import annotations

import argparse
import json
from typing import Any

import numpy as np
import torch as th
from tqdm import tqdm

from sb3_irp.common.io import write_text
from sb3_irp.evaluate import add_policy_arguments, policy_and_env, run_episode
from sb3_irp.irp.buffer import WORLD_KEYS, WorldReplayBufferSamples
from sb3_irp.irp.targets import TargetBuilder, horizon_steps_from_seconds
from sb3_irp.world.layout import EGO_D, EGO_S, WorldSpec


def horizon_rows(episode: dict[str, Any], h: int, gamma: float) -> dict[str, np.ndarray]:
    """The steps ``t`` with a complete horizon, their realized ``G_t``, real crash flag and ego at ``t+H'``."""
    rewards, n = episode["rewards"], len(episode["rewards"])
    worlds = [*episode["worlds"], episode["last_world"]]  # worlds[j] is s_j, j = 0 .. n
    rows, realized, crashed, ego_h = [], [], [], []
    for t in range(n - 1 if episode["terminated"] else n):  # a terminal step t is not predicted (y_t = r_t)
        end = t + h  # the horizon covers the steps t .. t+H'-1, i.e. s_t .. s_{t+H'}
        if end > n and not episode["terminated"]:
            continue  # truncation inside the horizon
        last = min(end, n)  # rewards r_{t+1} .. r_{last-1}
        ks = np.arange(1, last - t)
        realized.append(float(np.sum(gamma**ks * rewards[t + ks])))
        crashed.append(end >= n and episode["terminated"])
        ego_h.append(worlds[end][WORLD_KEYS[0]] if end <= n else np.full(9, np.nan))
        rows.append(t)
    return {
        "t": np.asarray(rows, dtype=np.int64),
        "realized": np.asarray(realized),
        "crashed": np.asarray(crashed, dtype=bool),
        "ego_h": np.asarray(ego_h, dtype=np.float64).reshape(-1, 9),
    }


def samples_of(episode: dict[str, Any], rows: np.ndarray, device: th.device) -> WorldReplayBufferSamples:
    """The world of ``s_t`` for the given steps in the buffer's sample layout (one env)."""

    def tensor(x: np.ndarray) -> th.Tensor:
        return th.as_tensor(np.asarray(x, dtype=np.float32), device=device)

    world = {k: np.stack([episode["worlds"][t][k] for t in rows]) for k in WORLD_KEYS}
    n = len(rows)
    zeros = tensor(np.zeros((n, 1)))
    return WorldReplayBufferSamples(
        observations=zeros,
        actions=tensor(episode["actions"][rows]),
        next_observations=zeros,
        dones=zeros,  # the real step t is not terminal for the prediction (its reward is not compared)
        rewards=tensor(episode["rewards"][rows][:, None]),
        ego=tensor(world["ego"]),
        others=tensor(world["others"]),
        mask=tensor(world["mask"]),
        road=tensor(world["road"]),
    )


def compare(model: Any, spec: WorldSpec, episodes: list[dict[str, Any]], horizon: float, uncertainty: bool) -> dict:
    h = horizon_steps_from_seconds(horizon, spec)
    gamma = float(model.gamma)
    builders = {p: TargetBuilder(spec, gamma, p, uncertainty, h, device=model.device) for p in ("rp", "irp")}
    out: dict[str, Any] = {"horizon_steps": h, "gamma": gamma}
    per = {p: {"err": [], "pos": [], "pred_crash": []} for p in builders}
    realized, crashed = [], []
    for ep in episodes:
        rows = horizon_rows(ep, h, gamma)
        if len(rows["t"]) == 0:
            continue
        samples = samples_of(ep, rows["t"], model.device)
        realized.append(rows["realized"])
        crashed.append(rows["crashed"])
        for p, builder in builders.items():
            with th.no_grad():
                res = builder(samples, model.actor, model.critic)
            pred = res.predicted_return.double().cpu().numpy()
            per[p]["err"].append(pred - rows["realized"])
            dpos = res.ego_h.double().cpu().numpy()[:, [EGO_S, EGO_D]] - rows["ego_h"][:, [EGO_S, EGO_D]]
            per[p]["pos"].append(np.hypot(dpos[:, 0], dpos[:, 1]))
            per[p]["pred_crash"].append((res.ended_collision | res.ended_offroad).cpu().numpy())
    if not realized:
        raise SystemExit("no step with a complete horizon: run more or longer episodes, or a shorter --horizon")
    real_crash = np.concatenate(crashed)
    out["steps"] = int(real_crash.size)
    out["realized_mean"] = float(np.concatenate(realized).mean())
    out["real_crash_frac"] = float(real_crash.mean())
    for p, d in per.items():
        err, pos, pc = (np.concatenate(d[k]) for k in ("err", "pos", "pred_crash"))
        ok = ~np.isnan(pos)  # the ego at t+H' exists (not past a termination)
        out[p] = {
            "mean_error": float(err.mean()),
            "mean_abs_error": float(np.abs(err).mean()),
            "ego_position_error_at_h_m": float(pos[ok].mean()) if ok.any() else None,
            "predicted_crash_frac": float(pc.mean()),
            "crash_agreement": float((pc == real_crash).mean()),
            "missed_crashes": int((real_crash & ~pc).sum()),
            "false_crashes": int((~real_crash & pc).sum()),
        }
    return out


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_policy_arguments(p, "a saved IRP / DDPG (goal action) model .zip")
    p.add_argument("--horizon", type=float, default=3.0, help="prediction horizon (s)")
    p.add_argument("--json", default=None, help="also write the numbers here")
    return p


def main(argv: list[str] | None = None) -> dict:
    args = build_parser().parse_args(argv)
    # RP/IRP predictions need a goal-action policy
    model, env, env_id, config = policy_and_env(args.model, args.untrained, args.env, args.config, args.seed, goal_action=True)
    spec = env.unwrapped.world_spec
    seeds = tqdm(range(args.seed, args.seed + args.episodes), desc="episodes", unit="ep")
    episodes = [run_episode(model, env, seed, trace=True) for seed in seeds]
    out = {"env": env_id, "config": config, "episodes": args.episodes, "seed": args.seed}
    out.update(compare(model, spec, episodes, args.horizon, bool(spec.inflate_observation)))
    print(json.dumps(out, indent=2))
    if args.json:
        write_text(args.json, json.dumps(out, indent=2))
    return out


if __name__ == "__main__":
    main()
