"""Is IRP+UP's uncertainty model calibrated? The others' real prediction errors against its sigma_k.

    python research/calibrate_uncertainty.py --untrained --env irp-traffic-v0 --episodes 20
    python research/calibrate_uncertainty.py MODEL.zip --episodes 20 --json calibration.json
    python research/calibrate_uncertainty.py --plot A.json B.json -o calibration.png   # figure from saved runs

UP inflates every box by ``k_sigma`` standard deviations of a constant-velocity Kalman prediction,
``Sigma_{k+1} = F Sigma_k F^T + Q`` (:meth:`WorldSpec.covariances`; ``Q`` from the env's
``prediction_error`` accelerations). Whether that is the right size depends on how far the env's
predictions really miss. This script drives a policy (a saved model or ``--untrained``, as
``research/prediction_error.py``) through closed-loop episodes. At every decision ``t`` it matches each
present slot of the world's others (the env's prediction made at ``t`` from perceived states) to the
true participant nearest to the slot's step-0 state (within ``--match-tolerance`` m). The prediction
error ``e_k`` is that participant's true ``(s, d)`` at ``t + k`` minus the predicted ``(s, d)`` at
step ``k``; steps past the episode's end are left out.

Printed per horizon step ``k`` (seconds ``k dt``): the number of errors, the mean and RMS of ``e_s``
and ``e_d`` (m), the model's ``sigma_s`` and ``sigma_d`` for the others, and the share of errors the
inflated box covers at 1 and 2 sigma: ``|e_u| <= k sigma_u`` and ``|e_n| <= k sigma_n`` along the
predicted box's axes (``u`` its heading, ``sigma_u^2 = u^T P u``, as in the collision check). A
calibrated Gaussian model covers ~47 % at 1 sigma and ~91 % at 2 sigma jointly on two independent axes.
Also printed: the others' acceleration stds (``prediction_error``) whose model variance fits the
measured mean square error best (least squares over ``k``, per axis, the initial covariance kept).
The ego's error along its re-planned path is ``research/prediction_error.py``'s "ego position error";
the model's ego sigma at the horizon is printed for comparison. Last, the horizon from which the inflated
boxes of the ego and a car centred in the neighbouring lane overlap, at 1 and 2 sigma: from then on UP's
collision check counts every car alongside in the next lane as a predicted collision.
"""

from __future__ import annotations

import argparse
import json
import math
from typing import Any

import numpy as np
from tqdm import tqdm

from sb3_irp.common.io import write_text
from sb3_irp.evaluate import add_policy_arguments, policy_and_env, run_episode
from sb3_irp.world.layout import (
    EGO_WIDTH,
    OTH_D,
    OTH_HEADING,
    OTH_S,
    OTH_WIDTH,
    WorldSpec,
    process_noise,
    transition_matrix,
)
from sb3_irp.world.uncertainty import inflate_size, propagate_covariance

#: the horizon steps printed (all steps go to --json)
SHOWN_STEPS = (1, 5, 10, 20, 30)


def true_others(env: Any) -> np.ndarray:
    """``[N, 7]`` true states of the env's other participants (fixed order within an episode)."""
    return np.asarray(env.unwrapped._true_others(), dtype=np.float64)


def prediction_errors(episodes: list[dict[str, Any]], steps: int, match_tolerance: float) -> dict[str, Any]:
    """Per horizon step ``k = 1 .. steps``: ``[n_k, 2]`` errors ``(e_s, e_d)`` (m) and ``[n_k]`` predicted
    headings (rad), from episodes run with ``trace=True`` and ``probe=true_others``."""
    errors: list[list[tuple[float, float]]] = [[] for _ in range(steps + 1)]
    headings: list[list[float]] = [[] for _ in range(steps + 1)]
    matched = unmatched = 0
    for ep in episodes:
        worlds, truth = ep["worlds"], ep["probes"]  # T decisions, T + 1 true states (the last after the end)
        n_decisions = len(worlds)
        for t, world in enumerate(worlds):
            now = truth[t]
            for j in np.flatnonzero(np.asarray(world["mask"]) > 0.5):
                pred = np.asarray(world["others"][j], dtype=np.float64)  # [H + 1, 7]
                if not len(now):
                    unmatched += 1
                    continue
                dist = np.hypot(now[:, OTH_S] - pred[0, OTH_S], now[:, OTH_D] - pred[0, OTH_D])
                i = int(np.argmin(dist))
                if dist[i] > match_tolerance:
                    unmatched += 1
                    continue
                matched += 1
                for k in range(1, min(steps, n_decisions - t, pred.shape[0] - 1) + 1):
                    real = truth[t + k][i]
                    errors[k].append((real[OTH_S] - pred[k, OTH_S], real[OTH_D] - pred[k, OTH_D]))
                    headings[k].append(pred[k, OTH_HEADING])
    return {
        "errors": [np.asarray(e, dtype=np.float64).reshape(-1, 2) for e in errors],
        "headings": [np.asarray(h, dtype=np.float64) for h in headings],
        "matched": matched,
        "unmatched": unmatched,
    }


def box_axis_errors(errors: np.ndarray, headings: np.ndarray) -> np.ndarray:
    """``[n, 2]`` errors along the predicted box's axes ``(u, n)``: ``u = (cos h, sin h)`` in ``(s, d)``."""
    c, s = np.cos(headings), np.sin(headings)
    return np.stack([c * errors[:, 0] + s * errors[:, 1], -s * errors[:, 0] + c * errors[:, 1]], axis=-1)


def axis_sigmas(cov: np.ndarray, headings: np.ndarray) -> np.ndarray:
    """``[n, 2]`` model stds along each error's box axes, ``sqrt(u^T P u)`` and ``sqrt(n^T P n)``: the growth
    :func:`inflate_size` gives a zero-size box at half a sigma on each side."""
    zero = np.zeros_like(headings)
    return np.stack(inflate_size(zero, zero, headings, cov, 0.5), axis=-1)


def fitted_acceleration_stds(spec: WorldSpec, mse: np.ndarray, counts: np.ndarray) -> tuple[float, float]:
    """The others' acceleration stds ``(a_s, a_d)`` whose position variance ``A_k + a^2 B_k`` fits the
    measured mean square errors ``mse [H + 1, 2]`` best (least squares over the steps with errors).

    ``A_k``: the initial covariance propagated without process noise; ``B_k``: the process noise's
    contribution per unit acceleration variance (the model is linear in ``a^2``).
    """
    steps = len(mse) - 1
    sigma0 = spec.covariances()[1][0]
    f = transition_matrix(spec.dt)
    a_part = propagate_covariance(sigma0, f, np.zeros((4, 4)), steps)
    out = []
    for axis, unit in ((0, (1.0, 0.0)), (1, (0.0, 1.0))):
        b_part = propagate_covariance(np.zeros((4, 4)), f, process_noise(spec.dt, *unit), steps)
        ks = np.flatnonzero(counts > 0)
        ks = ks[ks > 0]
        a_k, b_k, m_k = a_part[ks, axis, axis], b_part[ks, axis, axis], mse[ks, axis]
        var = float(np.sum(b_k * (m_k - a_k)) / np.sum(b_k * b_k)) if len(ks) else float("nan")
        out.append(math.sqrt(max(var, 0.0)))
    return out[0], out[1]


def adjacent_lane_overlap_step(
    spec: WorldSpec, lane_width: float, ego_width: float, other_width: float, k_sigma: float
) -> int | None:
    """First horizon step at which the inflated boxes of the ego and another car, both heading along the
    road and centred in neighbouring lanes, overlap laterally (``None``: not within the horizon):
    ``(w_e + w_o) / 2 + k (sigma_e,d(k) + sigma_o,d(k)) >= lane_width``."""
    ego_cov, others_cov = spec.covariances()
    for k in range(spec.prediction_steps + 1):
        grow = k_sigma * (math.sqrt(ego_cov[k][1, 1]) + math.sqrt(others_cov[k][1, 1]))
        if 0.5 * (ego_width + other_width) + grow >= lane_width:
            return k
    return None


def lane_overlap(env: Any, episodes: list[dict[str, Any]], spec: WorldSpec) -> dict[str, Any] | None:
    """:func:`adjacent_lane_overlap_step` at 1 sigma, 2 sigma and the env's ``k_sigma``, with the road's
    lane width and the vehicles' widths (the others' median); ``None`` on a one-lane road."""
    centres = np.sort(np.asarray(env.unwrapped.road.lane_centres, dtype=np.float64))
    if len(centres) < 2:
        return None
    lane_width = float(np.min(np.diff(centres)))
    ego_width = float(episodes[0]["worlds"][0]["ego"][EGO_WIDTH])
    widths = [w["others"][j, 0, OTH_WIDTH] for ep in episodes for w in ep["worlds"] for j in np.flatnonzero(w["mask"] > 0.5)]
    other_width = float(np.median(widths)) if widths else ego_width
    steps = {
        k: adjacent_lane_overlap_step(spec, lane_width, ego_width, other_width, k)
        for k in sorted({1.0, 2.0, float(spec.uncertainty.k_sigma)})
    }
    return {"lane_width": lane_width, "ego_width": ego_width, "other_width": other_width, "step": steps}


def summarize(spec: WorldSpec, measured: dict[str, Any]) -> dict[str, Any]:
    ego_cov, others_cov = spec.covariances()
    steps = len(measured["errors"]) - 1
    rows = []
    mse = np.zeros((steps + 1, 2))
    counts = np.zeros(steps + 1, dtype=int)
    for k in range(1, steps + 1):
        e, h = measured["errors"][k], measured["headings"][k]
        counts[k] = len(e)
        cov = others_cov[k][:2, :2]
        row: dict[str, Any] = {
            "k": k,
            "seconds": round(k * spec.dt, 6),
            "n": int(len(e)),
            "model_sigma_s": float(math.sqrt(cov[0, 0])),
            "model_sigma_d": float(math.sqrt(cov[1, 1])),
        }
        if len(e):
            mse[k] = np.mean(e * e, axis=0)
            eu = np.abs(box_axis_errors(e, h))
            sig = axis_sigmas(cov, h)
            row.update(
                mean_s=float(np.mean(e[:, 0])),
                mean_d=float(np.mean(e[:, 1])),
                rms_s=float(math.sqrt(mse[k, 0])),
                rms_d=float(math.sqrt(mse[k, 1])),
                p95_abs_s=float(np.percentile(np.abs(e[:, 0]), 95)),
                p95_abs_d=float(np.percentile(np.abs(e[:, 1]), 95)),
                covered_1sigma=float(np.mean(np.all(eu <= sig, axis=1))),
                covered_2sigma=float(np.mean(np.all(eu <= 2 * sig, axis=1))),
                covered_k_sigma=float(np.mean(np.all(eu <= spec.uncertainty.k_sigma * sig, axis=1))),
            )
        rows.append(row)
    a_s, a_d = fitted_acceleration_stds(spec, mse, counts)
    unc = spec.uncertainty
    h = steps
    return {
        "steps": rows,
        "matched_slots": measured["matched"],
        "unmatched_slots": measured["unmatched"],
        "k_sigma": unc.k_sigma,
        "model_others_acc_std": [unc.others_acc_std_s, unc.others_acc_std_d],
        "fitted_others_acc_std": [a_s, a_d],
        "model_ego_sigma_at_horizon": [float(math.sqrt(ego_cov[h][0, 0])), float(math.sqrt(ego_cov[h][1, 1]))],
    }


def print_table(summary: dict[str, Any]) -> None:
    print(
        f"{'k':>3s} {'s':>5s} {'n':>6s}  {'mean e_s':>8s} {'rms e_s':>8s} {'sigma_s':>8s}  "
        f"{'mean e_d':>8s} {'rms e_d':>8s} {'sigma_d':>8s}  {'in 1 sig':>8s} {'in 2 sig':>8s}"
    )
    for row in summary["steps"]:
        if row["k"] not in SHOWN_STEPS and row["k"] != len(summary["steps"]):
            continue
        if not row["n"]:
            print(f"{row['k']:3d} {row['seconds']:5.1f} {0:6d}  (no errors at this step)")
            continue
        print(
            f"{row['k']:3d} {row['seconds']:5.1f} {row['n']:6d}  {row['mean_s']:8.3f} {row['rms_s']:8.3f} "
            f"{row['model_sigma_s']:8.3f}  {row['mean_d']:8.3f} {row['rms_d']:8.3f} {row['model_sigma_d']:8.3f}  "
            f"{row['covered_1sigma']:8.1%} {row['covered_2sigma']:8.1%}"
        )
    (ms, md), (fs, fd) = summary["model_others_acc_std"], summary["fitted_others_acc_std"]
    es, ed = summary["model_ego_sigma_at_horizon"]
    print(f"others' acceleration std (m/s^2): model s {ms:.3f}, d {md:.3f}; fitted to the errors s {fs:.3f}, d {fd:.3f}")
    print(f"model ego sigma at the horizon (m): s {es:.3f}, d {ed:.3f} (compare research/prediction_error.py)")
    print(f"slots matched to a true participant: {summary['matched_slots']}, unmatched: {summary['unmatched_slots']}")
    lanes = summary.get("adjacent_lane_overlap_step")
    if lanes:
        dt = summary["steps"][0]["seconds"]
        text = ", ".join(f"k_sigma {k}: {'never' if v is None else f'{v * dt:.1f} s'}" for k, v in lanes["step"].items())
        print(f"cars centred in neighbouring lanes ({lanes['lane_width']:g} m) collide when inflated from: {text}")


def plot(summaries: list[dict[str, Any]], path: str) -> None:
    """Per run (a scenario): coverage of the inflated box at 1 and 2 sigma against the horizon, with the
    Gaussian's 47 % and 91 %; and the lateral RMS error against the model's ``sigma_d``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_c, ax_e) = plt.subplots(1, 2, figsize=(11, 4), constrained_layout=True)
    for i, summary in enumerate(summaries):
        rows = [r for r in summary["steps"] if r["n"]]
        t = [r["seconds"] for r in rows]
        color = f"C{i}"
        label = summary.get("env", f"run {i}")
        ax_c.plot(t, [r["covered_2sigma"] for r in rows], color=color, label=f"{label}, 2 sigma")
        ax_c.plot(t, [r["covered_1sigma"] for r in rows], color=color, ls="--", label=f"{label}, 1 sigma")
        ax_e.plot(t, [r["rms_d"] for r in rows], color=color, label=f"{label}, RMS e_d")
    rows = [r for r in summaries[0]["steps"] if r["n"]]
    t = [r["seconds"] for r in rows]
    ax_e.plot(t, [r["model_sigma_d"] for r in rows], color="k", ls=":", label="model sigma_d (others)")
    for level in (0.954**2, 0.683**2):
        ax_c.axhline(level, color="grey", lw=0.8, ls=":")
    ax_c.set(xlabel="horizon (s)", ylabel="share of errors inside the inflated box", ylim=(0, 1.02))
    ax_c.set_title("coverage (dotted: a calibrated Gaussian, 91 % and 47 %)", fontsize=10)
    ax_e.set(xlabel="horizon (s)", ylabel="m")
    ax_e.set_title("lateral prediction error of the others", fontsize=10)
    ax_c.legend(fontsize=7, ncol=2)
    ax_e.legend(fontsize=7)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_policy_arguments(p, "a saved model .zip (its scenario and training env config)")
    p.add_argument("--match-tolerance", type=float, default=2.0, help="m between a slot's step 0 and its true participant")
    p.add_argument("--json", default=None, help="also write the numbers here")
    p.add_argument("--plot", nargs="+", default=None, metavar="JSON", help="only plot these saved --json runs")
    p.add_argument("-o", "--output", default="calibration.png", help="figure path for --plot")
    return p


def main(argv: list[str] | None = None) -> dict[str, Any]:
    args = build_parser().parse_args(argv)
    if args.plot:
        summaries = []
        for path in args.plot:
            with open(path) as f:
                summaries.append(json.load(f))
        plot(summaries, args.output)
        print(f"figure: {args.output}")
        return {"figure": args.output}
    if args.episodes < 1:
        raise SystemExit("--episodes must be at least 1")
    if not args.match_tolerance > 0:
        raise SystemExit("--match-tolerance must be positive")
    model, env, env_id, config = policy_and_env(args.model, args.untrained, args.env, args.config, args.seed)
    spec = env.unwrapped.world_spec
    seeds = tqdm(range(args.seed, args.seed + args.episodes), desc="episodes", unit="ep")
    episodes = [run_episode(model, env, seed, trace=True, probe=true_others) for seed in seeds]
    measured = prediction_errors(episodes, spec.prediction_steps, args.match_tolerance)
    summary = summarize(spec, measured)
    lanes = lane_overlap(env, episodes, spec)
    if lanes:
        summary["adjacent_lane_overlap_step"] = lanes
    out = {"env": env_id, "config": config, "model": args.model, "episodes": args.episodes, "seed": args.seed, **summary}
    print(f"{env_id}, {args.episodes} episodes from seed {args.seed}, k_sigma {spec.uncertainty.k_sigma}")
    print_table(summary)
    if args.json:
        write_text(args.json, json.dumps(out, indent=2))
    return out


if __name__ == "__main__":
    main()
