"""Offset-free tracking: a disturbance observer and the steady-state target calculation.

The model is augmented with a constant acceleration disturbance per NED axis,
``x+ = A x + B u + Bd d``, ``d+ = d`` (discretised at ``control_dt_s``), and a steady-state
Kalman filter estimates ``(x, d)`` from the measured state. The target calculation finds the
steady state and input that cancel ``d`` while following the reference (as ethz-asl's
mav_linear_mpc: least squares on ``[A - I, B; C, 0] [x_s; u_s] = [-Bd d; r]`` with ``C = I``).
The disturbance estimate is the wind estimate: force = ``mass_kg * disturbance_mps2``.
"""

from __future__ import annotations

from collections import deque

import numpy as np
from scipy.linalg import solve_discrete_are

from companion.control.model import INPUT_SIZE, STATE_SIZE, LinearModel, linear_model
from companion.control.tuning import Tuning

_AUG = STATE_SIZE + 3


class DisturbanceObserver:
    """Steady-state Kalman filter on the disturbance-augmented model, at ``control_dt_s``.

    Call :meth:`update` once per control period with the measured state and the input sent at
    the start of the period that just ended. Each input acts only after its delay — roll and
    pitch ``tuning.latency_s``, the thrust ``tuning.thrust_latency_s`` — so over the period the
    filter predicts across, a channel with delay ``L = (n + f) dt`` carried for its first
    ``f dt`` the input sent ``n + 1`` periods before that one and then the one sent ``n``
    before (exact discretisation with an input delay, the inputs kept): the filter does not
    mistake the latency for a disturbance.
    """

    def __init__(self, tuning: Tuning) -> None:
        dt = tuning.control_dt_s
        # exact ZOH whatever the MPC uses: the filter models the sampled plant, not the predictor
        self.model: LinearModel = linear_model(tuning.mass_kg, dt, "zoh")
        m = self.model
        self._a = np.block([[m.a, m.bd], [np.zeros((3, STATE_SIZE)), np.eye(3)]])
        b_old, b_new = np.zeros_like(m.b), np.zeros_like(m.b)
        self._periods = np.zeros(INPUT_SIZE, dtype=int)
        """n per input channel: whole periods of its delay."""
        delays = (tuning.latency_s, tuning.latency_s, tuning.thrust_latency_s)
        for c, delay in enumerate(delays):
            n = int(np.floor(delay / dt + 1e-9))
            early_s = delay - n * dt
            self._periods[c] = n
            late = linear_model(tuning.mass_kg, dt - early_s, "zoh")
            b_new[:, c] = late.b[:, c]
            if early_s > 1e-12:
                b_old[:, c] = (late.a @ linear_model(tuning.mass_kg, early_s, "zoh").b)[:, c]
        pad = np.zeros((3, INPUT_SIZE))
        self._b_old, self._b_new = np.vstack([b_old, pad]), np.vstack([b_new, pad])
        self._inputs: deque[np.ndarray] = deque(maxlen=int(self._periods.max()) + 2)
        self._c = np.hstack([np.eye(STATE_SIZE), np.zeros((STATE_SIZE, 3))])
        # White acceleration noise on each axis (pos, vel) plus a random-walk disturbance.
        sa2 = tuning.observer_accel_noise_mps2**2
        axis = sa2 * np.array([[dt**4 / 4, dt**3 / 2], [dt**3 / 2, dt**2]])
        q = np.zeros((_AUG, _AUG))
        for i in range(3):
            q[np.ix_([i, 3 + i], [i, 3 + i])] = axis
        q[6:, 6:] = np.eye(3) * tuning.observer_disturbance_rate_mps3**2 * dt
        r = np.diag([tuning.observer_pos_noise_m**2] * 3 + [tuning.observer_vel_noise_mps**2] * 3)
        p = solve_discrete_are(self._a.T, self._c.T, q, r)  # a-priori error covariance
        self.gain = p @ self._c.T @ np.linalg.inv(self._c @ p @ self._c.T + r)  # (9, 6)
        self._estimate: np.ndarray | None = None

    def reset(self) -> None:
        """Forget the estimate and the inputs; the next update starts from the measurement and
        zero disturbance."""
        self._estimate = None
        self._inputs.clear()

    def update(self, x_measured: np.ndarray, u_applied: np.ndarray) -> np.ndarray:
        """Predict with ``u_applied`` and correct with ``x_measured``; returns the estimate (9,)."""
        y = np.asarray(x_measured, float)
        u = np.asarray(u_applied, float).copy()
        while len(self._inputs) < self._inputs.maxlen - 1:   # before any history: u held
            self._inputs.append(u)
        self._inputs.append(u)
        newest_first = list(reversed(self._inputs))
        u_new = np.array([newest_first[n][c] for c, n in enumerate(self._periods)])
        u_old = np.array([newest_first[n + 1][c] for c, n in enumerate(self._periods)])
        if self._estimate is None:
            self._estimate = np.concatenate([y, np.zeros(3)])
            return self._estimate.copy()
        prior = self._a @ self._estimate + self._b_old @ u_old + self._b_new @ u_new
        self._estimate = prior + self.gain @ (y - self._c @ prior)
        return self._estimate.copy()

    @property
    def disturbance_mps2(self) -> np.ndarray:
        """Estimated acceleration disturbance, NED (m/s^2); zeros before the first update."""
        return np.zeros(3) if self._estimate is None else self._estimate[6:].copy()


class TargetCalculator:
    """Steady-state targets ``(x_s, u_s)`` that cancel a disturbance ``d`` on a given model."""

    def __init__(self, model: LinearModel) -> None:
        lhs = np.block([[model.a - np.eye(STATE_SIZE), model.b],
                        [np.eye(STATE_SIZE), np.zeros((STATE_SIZE, INPUT_SIZE))]])
        self._pinv = np.linalg.pinv(lhs)
        self._bd = model.bd

    def targets(self, reference: np.ndarray, d_mps2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """For reference rows (H, 6) and a disturbance (3,): ``x_s`` (H, 6) and ``u_s`` (H, 3)."""
        reference = np.atleast_2d(reference)
        rhs = np.hstack([np.broadcast_to(-self._bd @ d_mps2, reference.shape), reference])
        sol = rhs @ self._pinv.T
        return sol[:, :STATE_SIZE], sol[:, STATE_SIZE:]
