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

**Reference (exact discrete inversion, read one step ahead).** The plan is sampled on the grid
``tau_j = phase + j dt`` (``phase = t_since_plan mod dt``) giving points ``p_j``. The input applied now
acts over ``[tau_j, tau_{j+1}]``, so the reference input of step ``j`` is the one that moves the model
from ``p_j`` exactly to ``p_{j+1}``::

    v_j    = |p_{j+1} - p_j| / dt                      (signed: negative if the plan reverses)
    chi_j  = atan2(y_{j+1} - y_j, x_{j+1} - x_j)       course of step j
    a_j    = (v_{j+1} - v_j) / dt
    beta_j = chi_j - psi_j,   delta_j = arctan(2 tan beta_j)
    psi_{j+1} = psi_j + v_j sin(beta_j) (2 / L) dt

The heading recursion is the bicycle's zero dynamics (a stable first-order lag of time constant
``L / (2 v)``: the axis trails the course by the slip angle). It is integrated from the plan's start,
``psi_0 = atan2(d_dot, s_dot) - arcsin(L chi_dot / (2 v))`` with the course rate
``chi_dot = (s_dot d_ddot - d_dot s_ddot) / (s_dot^2 + d_dot^2)`` at ``tau_0``, and cached per plan. (A
local formula ``psi = chi - beta_ss(curvature)`` is not consistent: it neglects ``d beta / dt``; its
feedforward alone drifted 0.4 m on a 3 s lane change and the feedback had to fight it.)
The feedforward of "now" is the acceleration between the plan speeds of the next two steps, i.e. the
plan's acceleration at ``~t + dt``, not at ``t``: a tracker that re-plans from the measured state and
reads the plan at ``tau = 0`` replays the input the state was measured with (the speed freezes, see
``/work/shared/DESIGN.md``). With a perfect model and zero initial error the feedforward alone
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
of steering). With the default weights a 1 m lateral offset is removed in ~1.4 s with <= 3.4 m/s^2
of lateral acceleration and ~4 cm of overshoot at 10 and 25 m/s. Cost: ~0.2 ms per call (numpy).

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
        self._sin_max_beta = math.sin(self.max_beta)
        self._taus = self.dt * np.arange(self.horizon_steps + 2, dtype=np.float64)
        self.reset()

    def reset(self) -> None:
        """Forget the diagnostics of the last call (the controller itself carries no state)."""
        self.last_reference: tuple[np.ndarray, np.ndarray] | None = None
        self.last_error: np.ndarray | None = None
        self._cache: tuple | None = None

    # ------------------------------------------------------------------------------------------
    def _profile(self, plan: Plan, t_since_plan: float, y_ref: float, samples: int) -> tuple[int, np.ndarray]:
        """``(j0, profile)``: reference ``[M, 4]`` (x, y, heading, speed) on the grid ``phase + j dt``.

        ``phase = t_since_plan mod dt`` and ``j0`` is the grid index of ``t_since_plan``. The heading
        comes from the zero dynamics ``psi_{j+1} = psi_j + v_j sin(chi_j - psi_j) (2/L) dt`` integrated
        from the plan's start. The profile is cached per (plan, y_ref, phase): each plan is inverted once.
        """
        dt = self.dt
        t = float(t_since_plan)
        j0 = int(math.floor(t / dt + 1e-6))
        phase = max(t - j0 * dt, 0.0)
        key = (np.asarray(plan.lon).tobytes(), np.asarray(plan.lat).tobytes(), np.asarray(plan.T).tobytes(), float(y_ref))
        cached = self._cache
        if cached is not None and cached[0] == key and abs(cached[1] - phase) < 1e-6 and len(cached[2]) >= j0 + samples:
            return j0, cached[2]
        n_grid = max(j0 + samples, int(math.ceil(float(np.max(plan.T)) / dt)) + samples, 2 * j0)
        profile = self._invert(plan, phase + dt * np.arange(n_grid + 1), y_ref)
        self._cache = (key, phase, profile)
        return j0, profile

    def _invert(self, plan: Plan, taus: np.ndarray, y_ref: float) -> np.ndarray:
        """Exact discrete inverse of the plan sampled at ``taus`` ``[M+1]``: states ``[M, 4]``."""
        dt, half_l = self.dt, 0.5 * self.length
        e = np.asarray(evaluate(plan, taus), dtype=np.float64)
        x = e[:, P_S]
        y = float(y_ref) + e[:, P_D]
        dx, dy = np.diff(x), np.diff(y)
        sign = np.where(dx < 0.0, -1.0, 1.0)  # a reversing plan drives backwards, it does not turn around
        v = sign * np.hypot(dx, dy) / dt
        chi = np.arctan2(sign * dy, sign * dx)
        still = np.abs(v) < 1e-6  # standing step: the plan's velocity direction, else straight ahead
        if np.any(still):
            chi = np.where(still, np.arctan2(e[:-1, P_D_DOT], np.abs(e[:-1, P_S_DOT]) + 1e-12), chi)
        # initial heading: the plan's tangent at the first sample, less the steady-state slip angle
        s_dot, d_dot = e[0, P_S_DOT], e[0, P_D_DOT]
        speed2 = s_dot * s_dot + d_dot * d_dot
        p = float(chi[0])
        if speed2 > 1e-4 and abs(v[0]) > 0.1:
            p = math.atan2(sign[0] * d_dot, sign[0] * s_dot)
            chi_dot = (s_dot * e[0, P_D_DDOT] - d_dot * e[0, P_S_DDOT]) / speed2
            p -= math.asin(min(max(chi_dot * half_l / v[0], -self._sin_max_beta), self._sin_max_beta))
        m = len(v)
        psi = np.empty(m)
        psi[0] = p
        gain, two_pi, max_b = dt / half_l, 2.0 * math.pi, self.max_beta
        chi_l, v_l = chi.tolist(), v.tolist()
        for j in range(m - 1):
            b = min(max((chi_l[j] - p + math.pi) % two_pi - math.pi, -max_b), max_b)
            p += v_l[j] * math.sin(b) * gain
            psi[j + 1] = p
        return np.stack([x[:m], y[:m], psi, v], axis=-1)

    def reference(self, plan: Plan, t_since_plan: float, y_ref: float) -> tuple[np.ndarray, np.ndarray]:
        """Reference states ``[N+1, 4]`` (x, y, heading, speed) and inputs ``[N, 2]`` (a, steering).

        Sampled at ``t_since_plan + k dt``, ``k = 0..N+1``; see the module docstring for the inversion.
        """
        n, dt = self.horizon_steps, self.dt
        j0, profile = self._profile(plan, t_since_plan, y_ref, n + 2)
        z = profile[j0 : j0 + n + 2]  # one extra sample for the course and acceleration of step N
        chi = np.arctan2(np.diff(z[:, Y]), np.diff(z[:, X]))
        chi = np.where(z[:-1, V] < 0.0, chi + np.pi, chi)
        beta = np.clip(wrap_angle(chi[:n] - z[:n, PSI]), -self.max_beta, self.max_beta)
        u_ref = np.stack([np.diff(z[: n + 1, V]) / dt, np.arctan(2.0 * np.tan(beta))], axis=-1)
        return z[: n + 1].copy(), u_ref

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

    def gain(self, z_ref: np.ndarray, u_ref: np.ndarray) -> np.ndarray:
        """First feedback gain ``K_0`` ``[2, 4]`` of the LTV LQR about the reference (one Riccati pass)."""
        n = self.horizon_steps
        psi, v = z_ref[:, PSI], z_ref[:, V]
        a_mat, b_mat = self.linearise(psi[:n], v[:n], u_ref[:, 1])
        # stage costs: position error weighted along (tangent) and across (normal) the reference course
        beta = np.arctan(0.5 * np.tan(u_ref[:, 1]))
        chi = psi[:n] + beta
        c, s = np.cos(chi), np.sin(chi)
        q_lon, q_lat = self.q[0], self.q[1]
        q_mat = np.zeros((n, 4, 4))
        q_mat[:, X, X] = q_lon * c * c + q_lat * s * s
        q_mat[:, Y, Y] = q_lon * s * s + q_lat * c * c
        q_mat[:, X, Y] = q_mat[:, Y, X] = (q_lon - q_lat) * c * s
        q_mat[:, PSI, PSI] = self.q[2]
        q_mat[:, V, V] = self.q[3]
        p = self.terminal_cost(v[n], float(chi[-1]))
        r_mat = self.input_weight(v[:n])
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
        z_ref, u_ref = self.reference(plan, t_since_plan, y_ref)
        k_gain = self.gain(z_ref, u_ref)
        dz = z - z_ref[0]
        dz[PSI] = wrap_angle(dz[PSI])
        u = u_ref[0] - k_gain @ dz
        self.last_reference, self.last_error = (z_ref, u_ref), dz
        acc = float(np.clip(u[0], -self.max_acceleration, self.max_acceleration))
        steer = float(np.clip(u[1], -self.max_steering, self.max_steering))
        return acc, steer
