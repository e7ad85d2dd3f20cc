"""Plan tracker: linear time-varying MPC (finite-horizon LQR) for highway-env's kinematic bicycle.

The planner (:mod:`sb3_irp.world.planner`) gives a quintic ``s(tau), d(tau)`` in the Frenet frame of a
straight road (``s`` = highway-env ``x``, ``y = y_ref + d``). :class:`PlanTracker` turns it into
highway-env's continuous action ``(acceleration [m/s^2], steering [rad])``.

Vehicle model (highway-env 1.12.1, ``Vehicle.step``, forward Euler with step ``dt`` s)::

    beta    = arctan(tan(delta) / 2)                  slip angle at the centre (rad)
    x+      = x + v cos(psi + beta) dt                (m)
    y+      = y + v sin(psi + beta) dt                (m)
    psi+    = psi + v sin(beta) / (L / 2) dt          (rad, L = vehicle length, m)
    v+      = v + a dt                                (m/s)

State ``z = [x, y, psi, v]``, input ``u = [a, delta]``.

**Reference (exact discrete inversion, read one step ahead).** The plan is sampled at
``tau_k = t_since_plan + k dt``, ``k = 0..N+1`` (``N = horizon_steps``), giving points ``p_k``
(``x = s``, ``y = y_ref + d``). The input applied now acts over ``[tau_0, tau_1]``, so the reference
input of step ``k`` is the one that moves the model from ``p_k`` exactly to ``p_{k+1}``::

    v_k    = |p_{k+1} - p_k| / dt                      (signed: negative if the plan reverses)
    chi_k  = atan2(y_{k+1} - y_k, x_{k+1} - x_k)       course of step k
    a_k    = (v_{k+1} - v_k) / dt
    beta_k = chi_k - psi_k,   delta_k = arctan(2 tan beta_k)
    psi_{k+1} = psi_k + v_k sin(beta_k) (2 / L) dt

The heading recursion is the bicycle's zero dynamics (a stable first-order lag of time constant
``L / (2 v)``: the axis trails the course by the slip angle). Its start ``psi_0`` is the reference
heading the previous call predicted for now if the plan's point now is within ``0.5 |v| dt`` (at most
0.5 m) of the point it predicted, so the heading reference is integrated along the plan (and across
re-plans that start where the vehicle is); on the first call, after :meth:`PlanTracker.reset` or after
a jump it is the measured heading. A plan does not carry the slip
angle at its start: the steady-state guess ``psi = chi - arcsin(L chi_dot / 2v)`` neglects
``d beta / dt`` and, reset at every 10 Hz re-plan, left 9 cm of cross-track error on a 3 s lane change;
restarting from the measured heading at every call removes the heading error state and slowed the
recovery from a 1 m offset at 25 m/s to a crawl (0.36 m left after 3 s, against 0.02 m).
The feedforward of "now" is the acceleration between the plan speeds of the next two steps, i.e. the
plan's acceleration at ``~t + dt``, not at ``t``: a tracker that re-plans from the measured state and
reads the plan at ``tau = 0`` replays the input the state was measured with (the speed freezes, see
the design notes on re-planning). With a perfect model and zero initial error the feedforward alone
reproduces the plan at the sample times (1e-8 m on a lane change).

**Feedback (LTV LQR = unconstrained linear MPC).** The model is linearised about the reference,
``dz_{k+1} = A_k dz_k + B_k du_k`` with ``dz = z - z_ref``, ``du = u - u_ref``, ``k = 0..N-1``
(``N = horizon_steps``, ``k = 0`` is now)::

    A_k = I + dt [[0, 0, -v s_k, c_k], [0, 0, v c_k, s_k], [0, 0, 0, 2 sin(beta)/L], [0, 0, 0, 0]]
    B_k = dt [[0, -v s_k b'], [0, v c_k b'], [0, 2 v cos(beta) b' / L], [1, 0]]

with ``c_k, s_k = cos, sin(psi + beta)`` and ``b' = d beta / d delta = 2 / (4 cos^2 delta + sin^2 delta)``.
The stage cost is ``dz^T Q_k dz + du^T R_k du``: ``Q_k`` weights the *along-track* (``q_lon``) and
*cross-track* (``q_lat``) position errors (rotated by the reference course), the heading error
(``q_heading``) and the speed error (``q_speed``); ``R_k = diag(r_acc, r_steer + r_lat_acc (v_k^2/L)^2)``
weights the acceleration and the lateral acceleration ``v^2 d_delta / L`` of the correction, so
errors are removed with a similar lateral acceleration at every speed. The terminal cost ``P_N`` is
the discrete algebraic Riccati solution of straight driving at the terminal reference speed (cached
per 0.25 m/s), rotated to the terminal course: the horizon only has to cover the time-varying part of
the plan, the tail is the infinite-horizon LQR. One backward Riccati pass::

    K_k = (R_k + B_k^T P_{k+1} B_k)^{-1} B_k^T P_{k+1} A_k,   P_k = Q_k + A_k^T P_{k+1} (A_k - B_k K_k)

gives the first gain ``K_0``; the command is ``u = u_ref,0 - K_0 dz_0``, clipped to
``|a| <= max_acceleration`` (m/s^2) and ``|delta| <= max_steering`` (rad). This is exactly the first
move of the linear MPC with the same quadratic cost and model, without input constraints; the
constraints are inactive for comfortable plans (a 3.5 m lane change at 10 m/s in 3 s needs 0.10 rad
of steering). With the default weights a 1 m lateral offset is below 5 cm after 1.35 s at 10 m/s and
1.5 s at 25 m/s, with <= 3.4 m/s^2 of lateral acceleration and 4 cm of overshoot. Cost: ~0.3 ms per
call (numpy). Numbers and the comparison with a nonlinear MPC: ``docs/tracking.md``.

Units: m, s, rad, m/s, m/s^2 throughout. Single (unbatched) plans only.
"""

from __future__ import annotations

import math

import numpy as np

from sb3_irp.world import Plan, evaluate
from sb3_irp.world.layout import P_D, P_D_DDOT, P_D_DOT, P_S, P_S_DDOT, P_S_DOT

#: state indices of ``state = [x, y, heading, speed]``
X, Y, PSI, V = range(4)


def wrap_angle(a: np.ndarray | float) -> np.ndarray | float:
    """Angle(s) wrapped to ``[-pi, pi)``."""
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


def chord_kinematics(e: np.ndarray, y_ref: float, dt: float) -> tuple[np.ndarray, ...]:
    """Positions ``x, y [M+1]`` and per-step speed and course ``v, chi [M]`` of plan samples ``e [M+1, 8]``.

    ``e`` is :func:`sb3_irp.world.evaluate` at times ``dt`` apart; step ``j`` is the chord from sample
    ``j`` to ``j+1``, i.e. what the Euler bicycle must drive over that step.
    """
    x = e[:, P_S]
    y = float(y_ref) + e[:, P_D]
    dx, dy = np.diff(x), np.diff(y)
    sign = np.where(dx < 0.0, -1.0, 1.0)  # a reversing plan drives backwards, it does not turn around
    v = sign * np.hypot(dx, dy) / dt
    chi = np.arctan2(sign * dy, sign * dx)
    still = np.abs(v) < 1e-6  # a standing step keeps the plan's velocity direction, else straight ahead
    if np.any(still):
        chi = np.where(still, np.arctan2(e[:-1, P_D_DOT], np.abs(e[:-1, P_S_DOT]) + 1e-12), chi)
    return x, y, v, chi


def zero_dynamics_heading(
    psi0: float, chi: np.ndarray, v: np.ndarray, dt: float, length: float, max_beta: float
) -> np.ndarray:
    """Heading ``[M+1]`` of the Euler bicycle that drives the courses ``chi [M]`` at speeds ``v [M]``.

    ``psi_{j+1} = psi_j + v_j sin(beta_j) (2/L) dt`` with ``beta_j = chi_j - psi_j`` clipped to the
    slip angle of full steering ``max_beta`` (rad).
    """
    psi = np.empty(len(chi) + 1)
    psi[0] = p = float(psi0)
    gain, two_pi = 2.0 * dt / length, 2.0 * math.pi
    for j, (c, s) in enumerate(zip(chi.tolist(), v.tolist())):
        b = min(max((c - p + math.pi) % two_pi - math.pi, -max_beta), max_beta)
        p += s * math.sin(b) * gain
        psi[j + 1] = p
    return psi


def plan_heading(plan: Plan, taus: np.ndarray, length: float = 5.0, max_steering: float = math.pi / 4) -> np.ndarray:
    """The kinematically consistent axis heading ``[M]`` of the plan on a uniform grid ``taus [M]`` (s).

    The zero dynamics integrated from the plan's start, where the slip angle is taken as the steady
    state of the plan's course rate (exact when the plan starts straight, e.g. a lane change from lane
    keeping). Used to measure heading errors; the tracker itself starts from the measured heading.
    """
    taus = np.asarray(taus, dtype=np.float64)
    dt = float(taus[1] - taus[0])
    e = np.asarray(evaluate(plan, np.append(taus, taus[-1] + dt)), dtype=np.float64)
    _, _, v, chi = chord_kinematics(e, 0.0, dt)
    s_dot, d_dot = e[0, P_S_DOT], e[0, P_D_DOT]
    speed2 = s_dot * s_dot + d_dot * d_dot
    max_beta = math.atan(0.5 * math.tan(max_steering))
    psi0 = float(chi[0])
    if speed2 > 1e-4 and abs(v[0]) > 0.1:
        sgn = 1.0 if v[0] > 0 else -1.0
        chi_dot = (s_dot * e[0, P_D_DDOT] - d_dot * e[0, P_S_DDOT]) / speed2
        psi0 = math.atan2(sgn * d_dot, sgn * s_dot) - math.asin(float(np.clip(chi_dot * length / (2 * v[0]), -1, 1)))
    return zero_dynamics_heading(psi0, chi, v, dt, length, max_beta)[:-1]


class PlanTracker:
    """Tracks a Frenet quintic plan with a linear time-varying MPC (finite-horizon LQR).

    :param dt_sim: simulation step of the bicycle (s); the controller is re-evaluated every step.
    :param length: vehicle length ``L`` (m) in ``heading' = v sin(beta) / (L/2)``.
    :param horizon_steps: MPC horizon ``N`` in simulation steps.
    :param q_lat: weight of the squared cross-track error (1/m^2).
    :param q_lon: weight of the squared along-track error (1/m^2).
    :param q_heading: weight of the squared heading error (1/rad^2).
    :param q_speed: weight of the squared speed error (s^2/m^2).
    :param r_acc: weight of the squared acceleration correction (s^4/m^2).
    :param r_lat_acc: weight of the squared lateral-acceleration correction ``v^2 d_delta / L``
        (s^4/m^2): the steering weight grows with ``v^4`` so that a given error is removed with a
        similar lateral acceleration at every speed, not in the same time.
    :param r_steer: speed-independent floor of the steering weight (1/rad^2).
    :param max_steering: steering clip (rad), highway-env's ``ContinuousAction`` range.
    :param max_acceleration: acceleration clip (m/s^2), highway-env's ``ContinuousAction`` range.
    """

    def __init__(
        self,
        dt_sim: float,
        length: float = 5.0,
        horizon_steps: int = 10,
        q_lat: float = 100.0,
        q_lon: float = 4.0,
        q_heading: float = 10.0,
        q_speed: float = 4.0,
        r_acc: float = 1.0,
        r_lat_acc: float = 7.5,
        r_steer: float = 10.0,
        max_steering: float = math.pi / 4,
        max_acceleration: float = 5.0,
    ) -> None:
        if dt_sim <= 0 or horizon_steps < 1:
            raise ValueError("dt_sim must be > 0 and horizon_steps >= 1")
        self.dt = float(dt_sim)
        self.length = float(length)
        self.horizon_steps = int(horizon_steps)
        self.q = np.array([q_lon, q_lat, q_heading, q_speed], dtype=np.float64)
        self.r_acc, self.r_lat_acc, self.r_steer = float(r_acc), float(r_lat_acc), float(r_steer)
        self._dare_cache: dict[float, np.ndarray] = {}
        self.max_steering = float(max_steering)
        self.max_acceleration = float(max_acceleration)
        self.max_beta = math.atan(0.5 * math.tan(self.max_steering))
        self._taus = self.dt * np.arange(self.horizon_steps + 2, dtype=np.float64)
        self.reset()

    def reset(self) -> None:
        """Forget the reference heading carried between calls (call at the start of an episode)."""
        self.last_reference: tuple[np.ndarray, np.ndarray] | None = None
        self.last_error: np.ndarray | None = None
        self._next: np.ndarray | None = None  # reference (x, y, heading) predicted for the next call

    # ------------------------------------------------------------------------------------------
    def reference(self, plan: Plan, t_since_plan: float, y_ref: float, heading: float) -> tuple[np.ndarray, np.ndarray]:
        """Reference states ``[N+1, 4]`` (x, y, heading, speed) and inputs ``[N, 2]`` (a, steering).

        Sampled at ``t_since_plan + k dt``; the heading recursion starts at ``heading`` (rad).
        See the module docstring for the inversion.
        """
        return self._reference(self._sample(plan, t_since_plan), y_ref, heading)

    def _sample(self, plan: Plan, t_since_plan: float) -> np.ndarray:
        return np.asarray(evaluate(plan, self._taus + float(t_since_plan)), dtype=np.float64)

    def _reference(self, e: np.ndarray, y_ref: float, heading: float) -> tuple[np.ndarray, np.ndarray]:
        n, dt = self.horizon_steps, self.dt
        x, y, v, chi = chord_kinematics(e, y_ref, dt)
        psi = zero_dynamics_heading(float(heading), chi[:n], v[:n], dt, self.length, self.max_beta)
        beta = np.clip(wrap_angle(chi[:n] - psi[:n]), -self.max_beta, self.max_beta)
        z_ref = np.stack([x[: n + 1], y[: n + 1], psi, v[: n + 1]], axis=-1)
        u_ref = np.stack([np.diff(v) / dt, np.arctan(2.0 * np.tan(beta))], axis=-1)
        return z_ref, u_ref

    def reference_for(self, state: np.ndarray, plan: Plan, t_since_plan: float, y_ref: float) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`reference` now, with the heading carried from the previous call; advances that memory."""
        z = np.asarray(state, dtype=np.float64).reshape(4)
        e = self._sample(plan, t_since_plan)
        z_ref, u_ref = self._reference(e, y_ref, self._reference_heading(e, y_ref, z))
        self._next = z_ref[1, :3].copy()
        return z_ref, u_ref

    def _reference_heading(self, e: np.ndarray, y_ref: float, z: np.ndarray) -> float:
        """Reference heading now: the previous call's prediction if the reference is continuous, else ``z``'s.

        Continuous means the plan's point now is within ``0.5 |v| dt`` (at most 0.5 m) of the reference
        point the previous call predicted for now: the same plan one step later, or a re-plan from the
        previous plan's (or the measured) state. Otherwise (first call, after :meth:`reset`, a repeated
        call at the same time, a jump) the measured heading starts the recursion.
        """
        if self._next is None:
            return float(z[PSI])
        gap = math.hypot(e[0, P_S] - self._next[X], float(y_ref) + e[0, P_D] - self._next[Y])
        tol = min(0.5, max(0.5 * abs(float(e[0, P_S_DOT])) * self.dt, 1e-3))
        return float(self._next[PSI]) if gap <= tol else float(z[PSI])

    def linearise(self, psi: np.ndarray, v: np.ndarray, delta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``A [..., 4, 4]`` and ``B [..., 4, 2]`` of the Euler bicycle about ``(psi, v, delta)``."""
        dt, half_l = self.dt, 0.5 * self.length
        psi, v, delta = np.broadcast_arrays(*(np.asarray(a, dtype=np.float64) for a in (psi, v, delta)))
        beta = np.arctan(0.5 * np.tan(delta))
        c, s = np.cos(psi + beta), np.sin(psi + beta)
        db = 2.0 / (4.0 * np.cos(delta) ** 2 + np.sin(delta) ** 2)  # d beta / d delta
        a_mat = np.broadcast_to(np.eye(4), (*psi.shape, 4, 4)).copy()
        a_mat[..., X, PSI] = -v * s * dt
        a_mat[..., X, V] = c * dt
        a_mat[..., Y, PSI] = v * c * dt
        a_mat[..., Y, V] = s * dt
        a_mat[..., PSI, V] = np.sin(beta) / half_l * dt
        b_mat = np.zeros((*psi.shape, 4, 2))
        b_mat[..., X, 1] = -v * s * db * dt
        b_mat[..., Y, 1] = v * c * db * dt
        b_mat[..., PSI, 1] = v * np.cos(beta) * db / half_l * dt
        b_mat[..., V, 0] = dt
        return a_mat, b_mat

    def input_weight(self, speed: np.ndarray) -> np.ndarray:
        """``R [..., 2, 2]`` = diag(r_acc, r_steer + r_lat_acc (v^2 / L)^2) at reference speed ``v``."""
        v2 = np.asarray(speed, dtype=np.float64) ** 2
        r = np.zeros((*v2.shape, 2, 2))
        r[..., 0, 0] = self.r_acc
        r[..., 1, 1] = self.r_steer + self.r_lat_acc * (v2 / self.length) ** 2
        return r

    def terminal_cost(self, speed: float, course: float) -> np.ndarray:
        """Infinite-horizon cost-to-go ``P [4, 4]`` of straight driving at ``speed`` along ``course``.

        The discrete algebraic Riccati solution of the straight-line model (cached per 0.25 m/s bin,
        ``|speed| >= 1`` m/s so that the lateral dynamics stay controllable), rotated to ``course``.
        """
        v_bin = round(float(speed) / 0.25) * 0.25
        v_bin = math.copysign(max(abs(v_bin), 1.0), v_bin if v_bin != 0 else 1.0)
        p0 = self._dare_cache.get(v_bin)
        if p0 is None:
            import scipy.linalg

            a_mat, b_mat = self.linearise(0.0, v_bin, 0.0)
            p0 = scipy.linalg.solve_discrete_are(a_mat, b_mat, np.diag(self.q), self.input_weight(v_bin))
            self._dare_cache[v_bin] = p0
        rot = np.eye(4)
        c, s = math.cos(course), math.sin(course)
        rot[:2, :2] = ((c, -s), (s, c))
        return rot @ p0 @ rot.T

    def costs(self, z_ref: np.ndarray, u_ref: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Stage state weights ``Q [N, 4, 4]``, input weights ``R [N, 2, 2]`` and terminal cost ``P_N [4, 4]``.

        Position errors are weighted along (``q_lon``) and across (``q_lat``) the reference course
        ``psi + beta`` of each step.
        """
        n = self.horizon_steps
        psi, v = z_ref[:, PSI], z_ref[:, V]
        chi = psi[:n] + np.arctan(0.5 * np.tan(u_ref[:, 1]))
        c, s = np.cos(chi), np.sin(chi)
        q_lon, q_lat = self.q[0], self.q[1]
        q_mat = np.zeros((n, 4, 4))
        q_mat[:, X, X] = q_lon * c * c + q_lat * s * s
        q_mat[:, Y, Y] = q_lon * s * s + q_lat * c * c
        q_mat[:, X, Y] = q_mat[:, Y, X] = (q_lon - q_lat) * c * s
        q_mat[:, PSI, PSI] = self.q[2]
        q_mat[:, V, V] = self.q[3]
        return q_mat, self.input_weight(v[:n]), self.terminal_cost(v[n], float(chi[-1]))

    def gain(self, z_ref: np.ndarray, u_ref: np.ndarray) -> np.ndarray:
        """First feedback gain ``K_0`` ``[2, 4]`` of the LTV LQR about the reference (one Riccati pass)."""
        n = self.horizon_steps
        a_mat, b_mat = self.linearise(z_ref[:n, PSI], z_ref[:n, V], u_ref[:, 1])
        q_mat, r_mat, p = self.costs(z_ref, u_ref)
        k_gain = np.zeros((2, 4))
        for k in range(n - 1, -1, -1):
            a, b = a_mat[k], b_mat[k]
            bp = b.T @ p
            h = r_mat[k] + bp @ b
            det = h[0, 0] * h[1, 1] - h[0, 1] * h[1, 0]
            h_inv = np.array(((h[1, 1], -h[0, 1]), (-h[1, 0], h[0, 0]))) / det
            k_gain = h_inv @ (bp @ a)
            p = q_mat[k] + a.T @ p @ (a - b @ k_gain)
        return k_gain

    def control(self, state: np.ndarray, plan: Plan, t_since_plan: float, y_ref: float) -> tuple[float, float]:
        """``(acceleration [m/s^2], steering [rad])`` for ``state = [x, y, heading, speed]`` (m, m, rad, m/s).

        :param plan: the Frenet plan; its ``d`` is measured from ``y_ref`` (``y = y_ref + d``).
        :param t_since_plan: time (s) since the plan's ``tau = 0``.
        :param y_ref: highway-env ``y`` (m) of the plan's reference line (the target lane centre).
        """
        z = np.asarray(state, dtype=np.float64).reshape(4)
        z_ref, u_ref = self.reference_for(z, plan, t_since_plan, y_ref)
        k_gain = self.gain(z_ref, u_ref)
        dz = z - z_ref[0]
        dz[PSI] = wrap_angle(dz[PSI])
        u = u_ref[0] - k_gain @ dz
        self.last_reference, self.last_error = (z_ref, u_ref), dz
        acc = float(np.clip(u[0], -self.max_acceleration, self.max_acceleration))
        steer = float(np.clip(u[1], -self.max_steering, self.max_steering))
        return acc, steer
