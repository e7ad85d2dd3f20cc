"""Cross-track and heading error of a 3.5 m lane change at 10 m/s: LTV-MPC tracker vs NMPC, Stanley, pure pursuit.

The ego drives highway-env's kinematic bicycle (``highway_env.vehicle.kinematics.Vehicle``, ``act``/``step``)
at ``dt_sim = 0.05`` s along a Werling quintic from ``d = -3.5`` m to the target lane centre ``d = 0``
(``y_ref = 0``) in ``T = 3, 4, 5`` s at a constant 10 m/s. Controllers:

* ``ltv_mpc``: :class:`envs.tracking.PlanTracker` (LTV-MPC as a finite-horizon LQR, 10 steps).
* ``nmpc``: nonlinear MPC on the same Euler bicycle, cost, horizon and terminal cost, with the input
  bounds as constraints, solved to convergence by L-BFGS-B each step (the paper's MPC, ~100x slower).
* ``stanley``: Stanley's front-axle law ``delta = (theta_path - psi) - atan(k e / v)``, ``k = 2``, no
  curvature feedforward; speed by ``a = 1.0 (v_plan - v)``.
* ``pure_pursuit``: rear-axle pure pursuit, look-ahead ``2 + 0.3 v`` m, same speed loop.

Scenarios (re-plans every 0.1 s toward the same absolute goal while more than 0.5 s remain):

* ``nominal``: plan once, perfect model.
* ``noise``: white actuator noise per sim step, steering 0.01 rad and acceleration 0.2 m/s^2 std (same
  seed for every controller).
* ``replan_plan``: re-plan from the previous plan's state at ``t`` (DESIGN.md's advice under good tracking).
* ``replan_meas``: re-plan from the measured position and velocity ``v (cos, sin)(psi + beta)``, ``beta``
  the slip of the last steering, accelerations from the previous plan.
* ``replan_nobeta``: as ``replan_meas`` but ``d_dot = v sin(psi)``, ``s_dot = v cos(psi)`` (slip ignored).
* ``replan_pos``: re-plan from the measured position with the previous plan's velocities and
  accelerations (the env's default ``replan_from="perceived_position"``, without noise).
* ``env_default``: ``replan_pos`` with the env's default noise: localization 0.1 m std on ``s`` and ``d``
  of the re-planning start, actuation 0.3 m/s^2 and 0.005 rad std per sim step.

Errors, over ``[0, T + 2]`` s: cross-track = signed distance of the vehicle centre to the reference path
``y(x)`` of the original plan; heading = ``psi - psi_ref`` at the nearest path point, ``psi_ref`` the
plan's kinematically consistent axis heading (course minus slip angle); speed = ``v - |plan velocity|``;
``track`` = max lateral error ``|y - y_plan(t)|`` against the plan being tracked at the time (what the
tracker answers for when the plan moves under it).

Run: ``python scripts/tracker_error.py`` (about a minute; ``--no-nmpc`` skips the slow NMPC).
Writes ``results/tracker_lane_change.png``.
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import numpy as np
import scipy.optimize
from highway_env.vehicle.kinematics import Vehicle

from envs.tracking import PlanTracker, plan_heading, wrap_angle
from sb3_irp.world import evaluate, plan
from sb3_irp.world.layout import (
    EGO_D,
    EGO_D_DDOT,
    EGO_D_DOT,
    EGO_DIM,
    EGO_HEADING,
    EGO_LENGTH,
    EGO_S,
    EGO_S_DDOT,
    EGO_S_DOT,
    EGO_WIDTH,
    P_D,
    P_D_DDOT,
    P_D_DOT,
    P_S,
    P_S_DDOT,
    P_S_DOT,
)

DT = 0.05
LENGTH = 5.0
SPEED = 10.0
LANE = 3.5
MAX_STEER, MAX_ACC = math.pi / 4, 5.0


def lane_change_plan(T: float, speed: float = SPEED, width: float = LANE):
    ego = np.zeros(EGO_DIM)
    ego[EGO_D], ego[EGO_S_DOT], ego[EGO_LENGTH], ego[EGO_WIDTH] = -width, speed, LENGTH, 2.0
    return ego, np.array([T, 0.0, speed * T, speed])


def ego_from_state(z: np.ndarray, steering: float, prev_plan, t_prev: float, mode: str) -> np.ndarray:
    """Ego vector to re-plan from: the previous plan's state (``plan``) or the measured one (see module)."""
    e = evaluate(prev_plan, np.asarray(t_prev))
    ego = np.zeros(EGO_DIM)
    ego[EGO_S], ego[EGO_D] = z[0], z[1]
    beta = math.atan(0.5 * math.tan(steering)) if mode == "meas" else 0.0
    ego[EGO_S_DOT], ego[EGO_D_DOT] = z[3] * math.cos(z[2] + beta), z[3] * math.sin(z[2] + beta)
    if mode in ("plan", "pos"):
        ego[EGO_S_DOT], ego[EGO_D_DOT] = e[P_S_DOT], e[P_D_DOT]
    if mode == "plan":
        ego[EGO_S], ego[EGO_D] = e[P_S], e[P_D]
    ego[EGO_S_DDOT], ego[EGO_D_DDOT] = e[P_S_DDOT], e[P_D_DDOT]
    ego[EGO_HEADING], ego[EGO_LENGTH], ego[EGO_WIDTH] = z[2], LENGTH, 2.0
    return ego


# --- naive baselines --------------------------------------------------------------------------------
class PathController:
    """Shared geometry of the geometric baselines: a dense polyline of the plan."""

    def __init__(self, dt: float, length: float = LENGTH) -> None:
        self.dt, self.length = dt, length
        self._key = None

    def _path(self, p, y_ref):
        key = (p.lon.tobytes(), p.lat.tobytes(), float(p.T), y_ref)
        if key != self._key:
            tau = np.arange(0.0, float(p.T) + 10.0, 0.01)
            e = evaluate(p, tau)
            self._xy = np.stack([e[:, P_S], y_ref + e[:, P_D]], axis=-1)
            self._theta = np.arctan2(e[:, P_D_DOT], e[:, P_S_DOT])
            self._arc = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(self._xy, axis=0).T))])
            self._key = key
        return self._xy, self._theta, self._arc

    @staticmethod
    def speed_loop(p, t: float, v: float) -> float:
        e = evaluate(p, np.asarray(t))
        return float(np.clip(1.0 * (math.hypot(e[P_S_DOT], e[P_D_DOT]) - v), -MAX_ACC, MAX_ACC))

    def reset(self) -> None:
        self._key = None


class Stanley(PathController):
    gain = 2.0

    def control(self, z, p, t, y_ref):
        xy, theta, _ = self._path(p, y_ref)
        front = z[:2] + 0.5 * self.length * np.array([math.cos(z[2]), math.sin(z[2])])
        i = int(np.argmin(np.sum((xy - front) ** 2, axis=-1)))
        normal = np.array([-math.sin(theta[i]), math.cos(theta[i])])
        e = float(normal @ (front - xy[i]))
        delta = float(wrap_angle(theta[i] - z[2])) - math.atan2(self.gain * e, max(z[3], 0.1))
        return self.speed_loop(p, t, z[3]), float(np.clip(delta, -MAX_STEER, MAX_STEER))


class PurePursuit(PathController):
    def control(self, z, p, t, y_ref):
        xy, _, arc = self._path(p, y_ref)
        rear = z[:2] - 0.5 * self.length * np.array([math.cos(z[2]), math.sin(z[2])])
        i = int(np.argmin(np.sum((xy - rear) ** 2, axis=-1)))
        look = 2.0 + 0.3 * max(z[3], 0.0)
        j = min(int(np.searchsorted(arc, arc[i] + look)), len(arc) - 1)
        dx, dy = xy[j] - rear
        alpha = math.atan2(dy, dx) - z[2]
        delta = math.atan2(2.0 * self.length * math.sin(alpha), math.hypot(dx, dy))
        return self.speed_loop(p, t, z[3]), float(np.clip(delta, -MAX_STEER, MAX_STEER))


class NonlinearMPC:
    """Constrained nonlinear MPC with PlanTracker's model, reference, cost and terminal cost."""

    def __init__(self, dt: float, horizon_steps: int = 10) -> None:
        self.lin = PlanTracker(dt, length=LENGTH, horizon_steps=horizon_steps)
        self.n, self.dt = horizon_steps, dt
        self._warm = None

    def reset(self) -> None:
        self.lin.reset()
        self._warm = None

    def _rollout(self, z0, u):  # u [B, N, 2] -> states [B, N+1, 4]
        half_l, dt = 0.5 * LENGTH, self.dt
        b = u.shape[0]
        z = np.empty((b, self.n + 1, 4))
        z[:, 0] = z0
        for k in range(self.n):
            beta = np.arctan(0.5 * np.tan(u[:, k, 1]))
            x, y, psi, v = z[:, k].T
            z[:, k + 1, 0] = x + v * np.cos(psi + beta) * dt
            z[:, k + 1, 1] = y + v * np.sin(psi + beta) * dt
            z[:, k + 1, 2] = psi + v * np.sin(beta) / half_l * dt
            z[:, k + 1, 3] = v + u[:, k, 0] * dt
        return z

    def control(self, z0, p, t, y_ref):
        lin, n = self.lin, self.n
        z_ref, u_ref = lin.reference_for(z0, p, t, y_ref)  # same reference as the LTV tracker
        q_stage, r, p_n = lin.costs(z_ref, u_ref)
        q = np.concatenate([q_stage, p_n[None]])  # state weights of stages 0..N (N: terminal)

        def cost(flat):  # flat [B, 2N]
            u = flat.reshape(-1, n, 2)
            dz = self._rollout(z0, u) - z_ref
            dz[..., 2] = wrap_angle(dz[..., 2])
            du = u - u_ref
            # stage k = 0 is the measured state: a constant, left out; stages 1..N-1 and terminal N
            return np.einsum("bki,kij,bkj->b", dz[:, 1:], q[1:], dz[:, 1:]) + np.einsum("bki,kij,bkj->b", du, r, du)

        def fun(x):
            eps = 1e-6
            pts = np.vstack([x, x + eps * np.eye(x.size)])
            f = cost(pts)
            return f[0], (f[1:] - f[0]) / eps

        x0 = u_ref.reshape(-1) if self._warm is None else self._warm
        bounds = [(-MAX_ACC, MAX_ACC), (-MAX_STEER, MAX_STEER)] * n
        lo, hi = np.array(bounds).T
        opts = {"maxiter": 200, "ftol": 1e-12, "gtol": 1e-9}
        res = scipy.optimize.minimize(fun, np.clip(x0, lo, hi), jac=True, method="L-BFGS-B", bounds=bounds, options=opts)
        u = res.x.reshape(n, 2)
        self._warm = np.concatenate([u[1:], u[-1:]]).reshape(-1)
        return float(u[0, 0]), float(u[0, 1])


# --- simulation and metrics ---------------------------------------------------------------------------
def simulate(ctrl, T: float, scenario: str, seed: int = 0):
    """Closed loop; returns the original plan, states ``[K+1, 4]``, lateral errors vs the tracked plan, ms/call."""
    ego0, goal = lane_change_plan(T)
    p0 = plan(ego0, goal)
    p, t_plan = p0, 0.0
    veh = Vehicle(None, np.array([0.0, -LANE]), heading=0.0, speed=SPEED)
    rng = np.random.default_rng(seed)
    ctrl.reset()
    steps = int(round((T + 2.0) / DT))
    log, track, cpu, steer = [], [], 0.0, 0.0
    for k in range(steps + 1):
        t = k * DT
        z = np.array([*veh.position, veh.heading, veh.speed])
        if scenario.startswith(("replan", "env")) and k > 0 and k % 2 == 0 and T - t > 0.5 - 1e-9:
            mode = "pos" if scenario == "env_default" else scenario.split("_")[1]
            perceived = z.copy()
            if scenario == "env_default":
                perceived[:2] += 0.1 * rng.standard_normal(2)
            ego = ego_from_state(perceived, steer, p, t - t_plan, mode)
            p, t_plan = plan(ego, np.array([T - t, goal[1], goal[2], goal[3]])), t
        log.append(z)
        track.append(z[1] - float(evaluate(p, np.asarray(t - t_plan))[P_D]))
        if k == steps:
            break
        c0 = time.perf_counter()
        acc, steer = ctrl.control(z, p, t - t_plan, 0.0)
        cpu += time.perf_counter() - c0
        if scenario == "noise":
            steer += 0.01 * rng.standard_normal()
            acc += 0.2 * rng.standard_normal()
        elif scenario == "env_default":
            steer += 0.005 * rng.standard_normal()
            acc += 0.3 * rng.standard_normal()
        veh.act({"acceleration": acc, "steering": steer})
        veh.step(DT)
    return p0, np.array(log), np.array(track), 1e3 * cpu / steps


def metrics(p0, log: np.ndarray):
    taus = np.arange(len(log)) * DT
    fine = np.arange(0.0, taus[-1] + 1.0, 0.001)
    e = evaluate(p0, fine)
    xy = np.stack([e[:, P_S], e[:, P_D]], axis=-1)
    theta = np.arctan2(e[:, P_D_DOT], e[:, P_S_DOT])
    psi_ref = np.interp(fine, taus, plan_heading(p0, taus, LENGTH))  # consistent axis heading
    i = np.argmin(((log[:, None, :2] - xy[None]) ** 2).sum(-1), axis=1)
    normal = np.stack([-np.sin(theta[i]), np.cos(theta[i])], axis=-1)
    cte = np.sum((log[:, :2] - xy[i]) * normal, axis=-1)
    head = wrap_angle(log[:, 2] - psi_ref[i])
    et = evaluate(p0, taus)
    speed = log[:, 3] - np.hypot(et[:, P_S_DOT], et[:, P_D_DOT])
    return cte, head, speed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--no-nmpc", action="store_true", help="skip the (slow) nonlinear MPC")
    parser.add_argument("--out", default="results/tracker_lane_change.png")
    args = parser.parse_args()
    ctrls = {"ltv_mpc": PlanTracker(DT, length=LENGTH)}
    if not args.no_nmpc:
        ctrls["nmpc"] = NonlinearMPC(DT)
    ctrls |= {"stanley": Stanley(DT), "pure_pursuit": PurePursuit(DT)}
    traces = {}
    print(f"3.5 m lane change at {SPEED:.0f} m/s, highway-env bicycle, dt_sim = {DT} s; errors over [0, T+2] s")
    print(
        f"{'scenario':13s} {'T':>2s} {'controller':12s} {'cte max':>9s} {'cte rms':>9s} {'head max':>8s} {'head rms':>8s}"
        f" {'v max':>6s} {'track':>9s} {'ms/call':>7s}"
    )
    print(f"{'':13s} {'s':>2s} {'':12s} {'m':>9s} {'m':>9s} {'deg':>8s} {'deg':>8s} {'m/s':>6s} {'m':>9s}")
    for scenario in ("nominal", "noise", "replan_plan", "replan_pos", "replan_meas", "replan_nobeta", "env_default"):
        for T in (3.0, 4.0, 5.0):
            for name, ctrl in ctrls.items():
                p0, log, track, ms = simulate(ctrl, T, scenario)
                cte, head, speed = metrics(p0, log)
                traces[(scenario, T, name)] = (log, cte)
                hd = np.degrees(head)
                print(
                    f"{scenario:13s} {T:2.0f} {name:12s} {np.abs(cte).max():9.2e} {np.sqrt(np.mean(cte**2)):9.2e} "
                    f"{np.abs(hd).max():8.3f} {np.sqrt(np.mean(hd**2)):8.3f} {np.abs(speed).max():6.3f} "
                    f"{np.abs(track).max():9.2e} {ms:7.2f}"
                )
    plot(traces, ctrls, Path(args.out))


def plot(traces, ctrls, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 3, figsize=(15, 10.5), sharex="col")
    styles = {"ltv_mpc": "-", "nmpc": ":", "stanley": "--", "pure_pursuit": "-."}
    replans = {
        "env_default": "env default (perceived position, noise)",
        "replan_meas": "from measured v (psi + beta)",
        "replan_nobeta": "from measured v (psi), slip ignored",
    }
    for col, T in enumerate((3.0, 4.0, 5.0)):
        ego0, goal = lane_change_plan(T)
        e = evaluate(plan(ego0, goal), np.arange(0.0, T + 2.0 + 1e-9, 0.01))
        ax, ax_err, ax_re = axes[:, col]
        for a in (ax, ax_re):
            a.plot(e[:, P_S], e[:, P_D], "k-", lw=4, alpha=0.25, label="reference")
            a.set_ylabel("y (m, highway-env; + = right)")
            a.invert_yaxis()  # highway-env draws +y downwards
            a.grid(alpha=0.3)
        for name in ctrls:
            log, cte = traces[("nominal", T, name)]
            ax.plot(log[:, 0], log[:, 1], styles[name], label=name)
            ax_err.plot(log[:, 0], 100 * cte, styles[name], label=name)
        log, cte = traces[("noise", T, "ltv_mpc")]
        ax_err.plot(log[:, 0], 100 * cte, "-", color="gray", lw=0.8, label="ltv_mpc, actuator noise")
        for scenario, label in replans.items():
            log, _ = traces[(scenario, T, "ltv_mpc")]
            ax_re.plot(log[:, 0], log[:, 1], label=f"ltv_mpc, 10 Hz re-plan {label}")
        ax.set_title(f"3.5 m lane change at 10 m/s, T = {T:.0f} s")
        ax_err.set_ylabel("cross-track error (cm)")
        ax_err.grid(alpha=0.3)
        ax_re.set_xlabel("x (m)")
    axes[0, 0].legend()
    axes[1, 0].legend(fontsize=8)
    axes[2, 0].legend(fontsize=8)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100)
    print(f"saved {out}")


if __name__ == "__main__":
    main()
