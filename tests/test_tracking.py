"""PlanTracker on highway-env's own kinematic bicycle (``Vehicle.act``/``step``) at dt_sim = 0.05 s."""

from __future__ import annotations

import math

import numpy as np
import pytest
from highway_env.vehicle.kinematics import Vehicle

from envs.tracking import PlanTracker, plan_heading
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
    P_D_DOT,
    P_S,
    P_S_DDOT,
    P_S_DOT,
)

DT = 0.05


def ego_vector(s=0.0, d=0.0, s_dot=10.0, d_dot=0.0, s_ddot=0.0, d_ddot=0.0, heading=0.0) -> np.ndarray:
    ego = np.zeros(EGO_DIM)
    fields = [EGO_S, EGO_D, EGO_S_DOT, EGO_D_DOT, EGO_S_DDOT, EGO_D_DDOT, EGO_HEADING]
    ego[fields] = s, d, s_dot, d_dot, s_ddot, d_ddot, heading
    ego[EGO_LENGTH], ego[EGO_WIDTH] = 5.0, 2.0
    return ego


def drive(tracker, p, start, duration, y_ref=0.0, noise=None):
    """Closed loop on highway-env's Vehicle; returns times, states [K, 4] and the plan samples [K, 8]."""
    veh = Vehicle(None, np.array(start[:2], dtype=float), heading=start[2], speed=start[3])
    tracker.reset()
    times, states = [], []
    for k in range(int(round(duration / DT)) + 1):
        t = k * DT
        z = np.array([*veh.position, veh.heading, veh.speed])
        times.append(t)
        states.append(z)
        acc, steer = tracker.control(z, p, t, y_ref)
        if noise is not None:
            acc, steer = acc + noise[k, 0], steer + noise[k, 1]
        veh.act({"acceleration": acc, "steering": steer})
        veh.step(DT)
    times = np.array(times)
    return times, np.array(states), np.asarray(evaluate(p, times))


def cross_track(states, p, y_ref=0.0, horizon=20.0):
    """Signed distance of the positions to the plan's path (dense polyline, nearest point)."""
    tau = np.arange(0.0, horizon, 0.002)
    e = evaluate(p, tau)
    xy = np.stack([e[:, P_S], y_ref + e[:, P_D]], axis=-1)
    theta = np.arctan2(e[:, P_D_DOT], e[:, P_S_DOT])
    i = np.argmin(((states[:, None, :2] - xy[None]) ** 2).sum(-1), axis=1)
    normal = np.stack([-np.sin(theta[i]), np.cos(theta[i])], axis=-1)
    return np.sum((states[:, :2] - xy[i]) * normal, axis=-1)


@pytest.mark.parametrize("speed", [5.0, 10.0, 20.0])
@pytest.mark.parametrize("offset, heading", [(1.0, 0.0), (-1.0, 0.1)])
def test_straight_plan_from_offset_converges(speed, offset, heading):
    y_ref = 4.0
    p = plan(ego_vector(s_dot=speed), np.array([2.0, 0.0, 2.0 * speed, speed]))
    t, z, e = drive(PlanTracker(DT), p, [0.0, y_ref + offset, heading, speed], 5.0, y_ref=y_ref)
    lat = z[:, 1] - (y_ref + e[:, P_D])
    assert abs(lat[t <= 0.5]).max() > 0.3  # the start is really off the plan...
    after = t >= 3.0
    assert abs(lat[after]).max() < 0.1  # ...and the tracker has converged 3 s later
    assert abs(lat).max() <= abs(offset) + 0.15  # without swinging far past the offset
    assert abs(z[after, 2]).max() < 0.02
    assert abs(z[after, 3] - speed).max() < 0.05


def test_lane_change_cross_track_error():
    """3.5 m lane change at 10 m/s in T = 4 s.

    With the model exact the discrete feedforward reproduces the plan (measured 6e-10 m, bound 1e-4 m).
    With white actuator noise (steering 0.01 rad, acceleration 0.2 m/s^2 std per step) the feedback
    holds the cross-track error at 2.7 cm max / 1.1 cm rms (seed 0; bound 5 cm), and the naive
    Stanley controller of scripts/tracker_error.py makes 7.8 cm without any noise.
    """
    p = plan(ego_vector(d=-3.5), np.array([4.0, 0.0, 40.0, 10.0]))
    t, z, e = drive(PlanTracker(DT), p, [0.0, -3.5, 0.0, 10.0], 6.0)
    cte = cross_track(z, p)
    assert abs(cte).max() < 1e-4
    assert abs(z[:, 1] - e[:, P_D]).max() < 1e-4  # on time, too
    assert abs(z[:, 0] - e[:, P_S]).max() < 1e-4
    speed_ref = np.hypot(e[:, P_S_DOT], e[:, P_D_DOT])
    assert abs(z[:, 3] - speed_ref).max() < 0.02  # Euler's half-step lag of the speed: a dt / 2 ~ 3 mm/s
    psi_ref = plan_heading(p, t)
    assert abs(z[:, 2] - psi_ref).max() < 1e-5
    assert abs(z[-1, 1]) < 1e-4 and abs(z[-1, 2]) < 1e-4

    rng = np.random.default_rng(0)
    noise = rng.standard_normal((len(t), 2)) * np.array([0.2, 0.01])
    t, z, e = drive(PlanTracker(DT), p, [0.0, -3.5, 0.0, 10.0], 6.0, noise=noise)
    cte = cross_track(z, p)
    assert 0.005 < abs(cte).max() < 0.05
    assert np.sqrt(np.mean(cte**2)) < 0.02
    assert abs(z[:, 3] - np.hypot(e[:, P_S_DOT], e[:, P_D_DOT])).max() < 0.1


def test_zero_error_gives_zero_input():
    tracker = PlanTracker(DT)
    p = plan(ego_vector(s=10.0, s_dot=12.0), np.array([3.0, 0.0, 46.0, 12.0]))
    for t in (0.0, 0.5, 2.95, 4.0):  # inside and past T
        e = evaluate(p, np.asarray(t))
        tracker.reset()
        acc, steer = tracker.control(np.array([e[P_S], -2.0 + e[P_D], 0.0, 12.0]), p, t, -2.0)
        assert abs(acc) < 1e-9 and abs(steer) < 1e-9
    # and the inputs do react to an error (the test above is not vacuous)
    tracker.reset()
    acc, steer = tracker.control(np.array([10.0, -1.9, 0.0, 11.5]), p, 0.0, -2.0)
    assert acc > 0.1 and steer < -0.01  # too slow: accelerate; too far right (+y): steer left (-)


def test_feedforward_reads_the_plan_one_step_ahead():
    """DESIGN.md: a tracker that re-plans from the measured state must read the reference one step ahead.

    The feedforward acceleration of "now" is the second difference of the plan over the next two steps,
    i.e. the plan's acceleration at ``t + dt`` (to O(dt^2)), not at ``t`` (which, after a re-plan from
    the measured state, is the input the state was measured with).
    """
    tracker = PlanTracker(DT)
    p = plan(ego_vector(s_dot=10.0, s_ddot=0.0), np.array([3.0, 0.0, 40.0, 16.0]))  # jerk ~ 5 m/s^3 at 0
    for t in (0.0, 0.3, 2.4):  # where the jerk is large (6, 4, -2.3 m/s^3)
        z_ref, u_ref = tracker.reference(p, t, 0.0, heading=0.0)
        e = evaluate(p, np.array([t, t + DT]))
        step = abs(e[1, P_S_DDOT] - e[0, P_S_DDOT])
        assert step > 0.1
        assert abs(u_ref[0, 0] - e[1, P_S_DDOT]) < 0.1 * step  # a(t + dt), not a(t)


def test_replanning_from_measured_state_reaches_the_goal():
    """Re-plan every 0.1 s from the measured state with ``s_ddot`` = the applied acceleration, toward
    15 m/s at an absolute time: the speed follows the first plan within 0.3 m/s (measured 0.22 m/s; a
    variant reading the plan's acceleration at ``tau = 0`` lags 0.41 m/s) and reaches the goal.
    """
    tracker = PlanTracker(DT)
    veh = Vehicle(None, np.array([0.0, 0.0]), heading=0.0, speed=10.0)
    t_goal, v_goal = 4.0, 15.0
    s_goal = t_goal * (10.0 + v_goal) / 2
    ideal = plan(ego_vector(), np.array([t_goal, 0.0, s_goal, v_goal]))
    acc = steer = 0.0
    lag = []
    for k in range(int(round(6.0 / DT))):
        t = k * DT
        z = np.array([*veh.position, veh.heading, veh.speed])
        lag.append(z[3] - float(evaluate(ideal, np.asarray(t))[P_S_DOT]))
        if k % 2 == 0:
            beta = math.atan(0.5 * math.tan(steer))
            ego = ego_vector(z[0], z[1], z[3] * math.cos(z[2] + beta), z[3] * math.sin(z[2] + beta), s_ddot=acc)
            remaining = max(t_goal - t, 0.5)
            p = plan(ego, np.array([remaining, 0.0, s_goal + (remaining - (t_goal - t)) * v_goal, v_goal]))
            t_plan = t
        acc, steer = tracker.control(z, p, t - t_plan, 0.0)
        veh.act({"acceleration": acc, "steering": steer})
        veh.step(DT)
    assert abs(np.array(lag)).max() < 0.3
    assert abs(veh.speed - v_goal) < 0.05
    assert abs(veh.position[0] - (s_goal + 2.0 * v_goal)) < 0.5


def test_gain_is_the_first_move_of_the_linear_mpc():
    """K_0 dz equals the minimiser of the condensed linear MPC with the same model and cost."""
    tracker = PlanTracker(DT, horizon_steps=8)
    p = plan(ego_vector(d=-3.5, s_ddot=0.5), np.array([3.0, 0.0, 33.0, 12.0]))
    z_ref, u_ref = tracker.reference(p, 0.8, 0.0, heading=0.05)
    n = tracker.horizon_steps
    a_mat, b_mat = tracker.linearise(z_ref[:n, 2], z_ref[:n, 3], u_ref[:, 1])
    q_mat, r_mat, p_n = tracker.costs(z_ref, u_ref)
    dz0 = np.array([0.1, -0.2, 0.03, 0.4])
    # dz_k = Phi_k dz0 + sum_j Gamma_kj du_j, k = 1..N
    phi = [np.eye(4)]
    gam = np.zeros((n + 1, 4, 2 * n))
    for k in range(n):
        phi.append(a_mat[k] @ phi[-1])
        gam[k + 1] = a_mat[k] @ gam[k]
        gam[k + 1][:, 2 * k : 2 * k + 2] = b_mat[k]
    weights = [None] + [q_mat[k] for k in range(1, n)] + [p_n]
    hess = np.zeros((2 * n, 2 * n))
    grad = np.zeros(2 * n)
    for k in range(1, n + 1):
        hess += gam[k].T @ weights[k] @ gam[k]
        grad += gam[k].T @ weights[k] @ phi[k] @ dz0
    for k in range(n):
        hess[2 * k : 2 * k + 2, 2 * k : 2 * k + 2] += r_mat[k]
    du = np.linalg.solve(hess, -grad)
    k_gain = tracker.gain(z_ref, u_ref)
    np.testing.assert_allclose(-k_gain @ dz0, du[:2], rtol=1e-8, atol=1e-10)


def test_stopping_plan_is_finite_and_stops():
    p = plan(ego_vector(s_dot=8.0), np.array([4.0, 0.0, 16.0, 0.0]))
    t, z, e = drive(PlanTracker(DT), p, [0.0, 0.0, 0.0, 8.0], 7.0)
    assert np.isfinite(z).all()
    assert abs(z[-1, 3]) < 0.05 and abs(z[-1, 0] - 16.0) < 0.1 and abs(z[:, 1]).max() < 1e-3
