"""Baselines with the MPC's interface: saturated LQR and a PX4-style cascaded PID.

Each can take the reference preview the MPC gets (``preview=True``; the ``lqr-preview`` and
``pid-preview`` controllers), so a comparison can be like-for-like: the LQR then becomes the
optimal preview controller of the same cost (feed-forward from the reference ahead, exact for
the infinite-horizon tracking problem), and the PID tracks the reference ``pid_preview_s``
ahead (PX4's position controller has no preview of its own; this is the simplest lead a
cascade can use)."""

from __future__ import annotations

import math

import numpy as np

from companion.control.interface import ControlOutput, check_step_inputs, clip_input, rows_at
from companion.control.invariant import lqr
from companion.control.model import GRAVITY_MPS2, LatencyPredictor, linear_model
from companion.control.tuning import Tuning, TuningError, field_path


def saturated_lqr(k: np.ndarray, x: np.ndarray, x_s: np.ndarray, u_s: np.ndarray, u_prev: np.ndarray,
                  tuning: Tuning) -> np.ndarray:
    """``u_s - K (x - x_s)`` clipped to the rate band around ``u_prev`` and the input bounds."""
    return clip_input(u_s - k @ (x - x_s), u_prev, tuning)


class LqrController:
    """Infinite-horizon LQR (same Q, R as the MPC, designed at ``control_dt_s``), saturated;
    with ``preview`` the optimal preview controller of the same cost."""

    def __init__(self, tuning: Tuning, *, preview: bool = False) -> None:
        self.tuning = tuning
        self.preview = preview
        self._latency = LatencyPredictor(tuning.mass_kg, tuning.latency_s, tuning.control_dt_s,
                                         tuning.thrust_latency_s)
        model = linear_model(tuning.mass_kg, tuning.control_dt_s, tuning.discretisation)
        try:
            design = lqr(model.a, model.b, tuning.q, tuning.r)
        except ValueError as exc:
            raise TuningError(f"{field_path('state_cost_q')}: {exc}") from None
        self.k = design.k
        self._ff = PreviewFeedForward(model.a, model.b, tuning.q, tuning.r, design.p, design.a_cl)

    def reset(self) -> None:
        """Forget the inputs in flight."""
        self._latency.reset()

    def step(self, x: np.ndarray, reference: np.ndarray, u_prev: np.ndarray) -> ControlOutput:
        """``u = sat(-K (x_pred - r_0))``, or with preview ``sat(-K x_pred + F(r_1, r_2, ...))``;
        ``x_pred`` = ``x`` carried over ``tuning.latency_s``."""
        x, reference, u_prev = check_step_inputs(x, reference, u_prev)
        x = self._latency.predict(x, u_prev)
        t = self.tuning
        if not self.preview:   # the reference where the predicted state is: latency_s ahead
            row = rows_at(reference, t.ts_s, np.array([t.latency_s]))[0]
            u = saturated_lqr(self.k, x, row, np.zeros(3), u_prev, t)
            return ControlOutput(u=u, status="lqr", fallback=False)
        ahead = resample_reference(reference, t.ts_s, t.control_dt_s, start_s=t.latency_s)
        u = clip_input(-self.k @ x + self._ff(ahead[1:]), u_prev, t)
        return ControlOutput(u=u, status="lqr-preview", fallback=False)


class PreviewFeedForward:
    """The feed-forward of discrete LQ tracking with a known reference ahead.

    For the cost ``sum (x_k - r_k)' Q (x_k - r_k) + u_k' R u_k`` the optimal input is
    ``u_k = -K x_k + (R + B'PB)^-1 B' g_{k+1}`` with ``g_{k+1} = sum_j (A_cl')^j Q r_{k+1+j}``;
    the reference is taken to stay at its last row after the preview (the tail sums in closed
    form). For a reference that stands still at an equilibrium this is ``-K (x - r)``.
    """

    def __init__(self, a: np.ndarray, b: np.ndarray, q: np.ndarray, r: np.ndarray,
                 p: np.ndarray, a_cl: np.ndarray) -> None:
        self._gain = np.linalg.solve(r + b.T @ p @ b, b.T)
        self._q = q
        self._a_cl_t = a_cl.T
        self._tail = np.linalg.inv(np.eye(a.shape[0]) - a_cl.T)

    def __call__(self, ahead: np.ndarray) -> np.ndarray:
        """Feed-forward input (3,) from the reference rows r_{k+1}, r_{k+2}, ... (M, 6)."""
        g = self._tail @ self._q @ ahead[-1]
        for row in ahead[:-1][::-1]:  # g_j = A_cl' g_{j+1} + Q r_j, from the far end back
            g = self._a_cl_t @ g + self._q @ row
        return self._gain @ g


def resample_reference(reference: np.ndarray, ts_s: float, dt_s: float,
                       start_s: float = 0.0) -> np.ndarray:
    """Reference rows at ``t + start_s + j dt_s`` (j = 0 .. as far as the rows reach) from rows
    at ``t + k ts_s``, linearly interpolated; at least two rows (the last one repeated)."""
    span_s = (reference.shape[0] - 1) * ts_s - start_s
    count = max(2, int(round(span_s / dt_s)) + 1)
    return rows_at(reference, ts_s, start_s + np.arange(count) * dt_s)


class PidController:
    """Cascaded P-position / PID-velocity controller in the manner of PX4's mc_pos_control.

    Position error -> velocity setpoint (MPC_XY_P, MPC_Z_P, velocity limits, reference velocity
    as feed-forward); velocity error -> acceleration setpoint (P, I, D on the measured
    acceleration, here the finite difference of the velocity low-passed as PX4's MPC_VELD_LP);
    acceleration -> body z axis with PX4's tilt limit and a collective thrust. Anti-windup as
    PX4: tracking anti-windup horizontally (gain 2 / MPC_XY_VEL_P_ACC), integration stopped
    vertically while the thrust saturates in the direction of the error, |vertical integral|
    <= g. The output is then clipped to the same input and rate bounds as every controller here.
    """

    def __init__(self, tuning: Tuning, *, preview: bool = False) -> None:
        self.tuning = tuning
        self.preview = preview
        t = tuning
        self._pos_p = np.array([t.pid_xy_pos_p_per_s] * 2 + [t.pid_z_pos_p_per_s])
        self._vel_p = np.array([t.pid_xy_vel_p_per_s] * 2 + [t.pid_z_vel_p_per_s])
        self._vel_i = np.array([t.pid_xy_vel_i_per_s2] * 2 + [t.pid_z_vel_i_per_s2])
        self._vel_d = np.array([t.pid_xy_vel_d] * 2 + [t.pid_z_vel_d])
        lp_hz, dt = t.pid_vel_deriv_lp_hz, t.control_dt_s
        self._deriv_alpha = dt / (dt + 1.0 / (2.0 * math.pi * lp_hz)) if lp_hz > 0.0 else 1.0
        """PX4's AlphaFilter gain dt / (dt + 1 / (2 pi f_c)) on the velocity's difference."""
        self.reset()

    def reset(self) -> None:
        """Zero the integrator and the derivative memory."""
        self._vel_int = np.zeros(3)
        self._vel_last: np.ndarray | None = None
        self._vel_dot = np.zeros(3)

    def step(self, x: np.ndarray, reference: np.ndarray, u_prev: np.ndarray) -> ControlOutput:
        """One PX4-style position-control update over ``control_dt_s``."""
        x, reference, u_prev = check_step_inputs(x, reference, u_prev)
        t, dt = self.tuning, self.tuning.control_dt_s
        if self.preview:
            reference = reference_ahead(reference, t.ts_s, t.pid_preview_s)
        pos, vel = x[:3], x[3:]
        if self._vel_last is not None:
            self._vel_dot += self._deriv_alpha * ((vel - self._vel_last) / dt - self._vel_dot)
        self._vel_last = vel.copy()
        vel_dot = self._vel_dot
        # P position -> velocity setpoint (position part prioritised over feed-forward, as PX4)
        vel_sp_pos = (reference[0, :3] - pos) * self._pos_p
        vel_sp = vel_sp_pos + reference[0, 3:]
        vel_sp[:2] = _constrain_xy(vel_sp_pos[:2], reference[0, 3:5], t.pid_xy_vel_max_mps)
        vel_sp[2] = min(max(vel_sp[2], -t.pid_z_vel_max_up_mps), t.pid_z_vel_max_down_mps)
        # PID velocity -> acceleration setpoint
        vel_err = vel_sp - vel
        acc_sp = vel_err * self._vel_p + self._vel_int - vel_dot * self._vel_d
        u_wanted = _acceleration_to_input(acc_sp, t.mass_kg, math.radians(t.pid_tilt_max_deg))
        u = clip_input(u_wanted, u_prev, t)
        # anti-windup
        if (u[2] >= t.u_max[2] and vel_err[2] <= 0.0) or (u[2] <= t.u_min[2] and vel_err[2] >= 0.0):
            vel_err[2] = 0.0  # thrust saturated in the direction the error asks for
        produced_xy = _horizontal_acceleration(u)
        acc_xy = acc_sp[:2]
        limited_xy = produced_xy if acc_xy @ acc_xy > produced_xy @ produced_xy else acc_xy
        vel_err[:2] -= (2.0 / self._vel_p[0]) * (acc_xy - limited_xy)
        self._vel_int += vel_err * self._vel_i * dt
        self._vel_int[2] = min(abs(self._vel_int[2]), GRAVITY_MPS2) * math.copysign(1.0, self._vel_int[2])
        return ControlOutput(u=u, status="pid-preview" if self.preview else "pid",
                             fallback=False)


def reference_ahead(reference: np.ndarray, ts_s: float, ahead_s: float) -> np.ndarray:
    """The reference row ``ahead_s`` after row 0 (rows ``ts_s`` apart, interpolated; the last
    row beyond the preview), as a (1, 6) reference."""
    return rows_at(reference, ts_s, np.array([ahead_s]))


def _constrain_xy(v_pos: np.ndarray, v_ff: np.ndarray, v_max: float) -> np.ndarray:
    """PX4's ControlMath::constrainXY: keep the position part, add as much feed-forward as fits."""
    total = v_pos + v_ff
    if np.linalg.norm(total) <= v_max:
        return total
    if np.linalg.norm(v_pos) >= v_max:
        return v_pos / np.linalg.norm(v_pos) * v_max
    # largest s in [0, 1] with |v_pos + s v_ff| = v_max
    a, b, c = v_ff @ v_ff, 2 * v_pos @ v_ff, v_pos @ v_pos - v_max**2
    s = (-b + math.sqrt(max(b * b - 4 * a * c, 0.0))) / (2 * a)
    return v_pos + s * v_ff


def _acceleration_to_input(acc_sp_ned: np.ndarray, mass_kg: float, tilt_max_rad: float) -> np.ndarray:
    """PX4's acceleration control: the thrust direction (-a_n, -a_e, g) with its tilt limited
    (``tilt_max_rad``, PX4's limitTilt), then the input that asks the setpoint conversion
    (companion.control.setpoint, thrust vector) for the horizontal acceleration of that
    direction with the vertical acceleration a_d: ``(a_e / g, -a_n / g, -m a_d)``."""
    body_z = np.array([-acc_sp_ned[0], -acc_sp_ned[1], GRAVITY_MPS2])
    body_z /= np.linalg.norm(body_z)
    tilt = math.acos(min(1.0, body_z[2]))
    if tilt > tilt_max_rad:
        horizontal = body_z[:2] / np.linalg.norm(body_z[:2])
        body_z = np.array([*(horizontal * math.sin(tilt_max_rad)), math.cos(tilt_max_rad)])
    # the collective thrust along that direction that gives a_d vertically, as PX4 projects
    # it: the horizontal acceleration it then gives grows with the vertical one
    a_n, a_e = -(GRAVITY_MPS2 - acc_sp_ned[2]) * body_z[:2] / body_z[2]
    return np.array([a_e / GRAVITY_MPS2, -a_n / GRAVITY_MPS2, -mass_kg * acc_sp_ned[2]])


def _horizontal_acceleration(u: np.ndarray) -> np.ndarray:
    """Horizontal NED acceleration (m/s^2) that ``u`` asks for (the setpoint conversion gives
    exactly the linear model's)."""
    roll, pitch, _ = u
    return GRAVITY_MPS2 * np.array([-pitch, roll])
