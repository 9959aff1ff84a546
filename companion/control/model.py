"""Eq. (1) of the paper in PX4's NED frame, and its discretisation.

State ``x = (pos_n_m, pos_e_m, pos_d_m, vel_n_mps, vel_e_mps, vel_d_mps)``, input
``u = (roll_rad, pitch_rad, dc_n)`` with ``dc_n`` the total rotor thrust minus the weight (N,
> 0 accelerates up). Linearised about hover at zero yaw, body FRD thrust ``[0, 0, -T]``:

* pitch up (``pitch_rad > 0``) tilts the thrust backwards: ``dvel_n/dt = -g * pitch_rad``
  (nose down accelerates north);
* right roll (``roll_rad > 0``) tilts it to the right: ``dvel_e/dt = +g * roll_rad``;
* more thrust accelerates up, i.e. towards -down: ``dvel_d/dt = -dc_n / mass_kg``.

The paper's axes are z-up with the opposite roll sign; these are the same physics in NED.
"""

from __future__ import annotations

import math
from collections import deque

from dataclasses import dataclass
from typing import Literal

import numpy as np
from scipy.linalg import expm

GRAVITY_MPS2 = 9.80665
"""Standard gravity, as PX4's ``CONSTANTS_ONE_G``."""

STATE_SIZE = 6
INPUT_SIZE = 3

Discretisation = Literal["euler", "zoh"]


@dataclass(frozen=True)
class LinearModel:
    """Discrete model ``x[k+1] = A x[k] + B u[k] + Bd d[k]`` over one step of ``dt_s``.

    ``d`` is an acceleration disturbance in NED (m/s^2), e.g. a wind force divided by the mass.
    """

    a: np.ndarray  # (6, 6)
    b: np.ndarray  # (6, 3)
    bd: np.ndarray  # (6, 3)
    dt_s: float
    mass_kg: float
    method: Discretisation


def continuous_matrices(mass_kg: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(Ac, Bc, Bdc)`` of ``dx/dt = Ac x + Bc u + Bdc d`` in NED (see the module docstring)."""
    if not mass_kg > 0.0:
        raise ValueError(f"mass_kg must be > 0, got {mass_kg!r}")
    ac = np.zeros((STATE_SIZE, STATE_SIZE))
    ac[0:3, 3:6] = np.eye(3)
    bc = np.zeros((STATE_SIZE, INPUT_SIZE))
    bc[3, 1] = -GRAVITY_MPS2  # pitch -> north
    bc[4, 0] = GRAVITY_MPS2  # roll -> east
    bc[5, 2] = -1.0 / mass_kg  # dc -> down
    bdc = np.zeros((STATE_SIZE, 3))
    bdc[3:6, :] = np.eye(3)
    return ac, bc, bdc


def discretise(
    ac: np.ndarray, bc: np.ndarray, dt_s: float, method: Discretisation = "euler"
) -> tuple[np.ndarray, np.ndarray]:
    """Discretise ``(Ac, Bc)`` over ``dt_s``: forward Euler (the paper) or exact zero-order hold."""
    if not dt_s > 0.0:
        raise ValueError(f"dt_s must be > 0, got {dt_s!r}")
    n, m = bc.shape
    if method == "euler":
        return np.eye(n) + dt_s * ac, dt_s * bc
    if method == "zoh":
        block = np.zeros((n + m, n + m))
        block[:n, :n] = ac
        block[:n, n:] = bc
        phi = expm(block * dt_s)
        return phi[:n, :n], phi[:n, n:]
    raise ValueError(f"unknown discretisation {method!r} (expected 'euler' or 'zoh')")


def linear_model(mass_kg: float, dt_s: float, method: Discretisation = "euler") -> LinearModel:
    """The discrete NED model of Eq. (1) for a vehicle of ``mass_kg`` over ``dt_s``."""
    ac, bc, bdc = continuous_matrices(mass_kg)
    a, b = discretise(ac, bc, dt_s, method)
    _, bd = discretise(ac, bdc, dt_s, method)
    return LinearModel(a=a, b=b, bd=bd, dt_s=float(dt_s), mass_kg=float(mass_kg), method=method)


ATTITUDE_STATE_SIZE = STATE_SIZE + 2
"""The 6 states and the vehicle's actual roll and pitch (rad), when the model has its attitude."""


def attitude_model(mass_kg: float, dt_s: float, time_constant_s: float) -> LinearModel:
    """Eq. (1) with the attitude loop in it, exact zero-order hold over ``dt_s``: state
    ``(pos, vel, roll_rad, pitch_rad)``, the input's roll and pitch now setpoints that the
    vehicle's attitude follows as a first-order lag, ``d roll/dt = (roll_sp - roll) / tau``;
    the acceleration comes from the actual attitude."""
    if not time_constant_s > 0.0:
        raise ValueError(f"time_constant_s must be > 0, got {time_constant_s!r}")
    ac6, bc6, bdc6 = continuous_matrices(mass_kg)
    n = ATTITUDE_STATE_SIZE
    ac = np.zeros((n, n))
    ac[:6, :6] = ac6
    ac[4, 6] = bc6[4, 0]  # roll -> east
    ac[3, 7] = bc6[3, 1]  # pitch -> north
    ac[6, 6] = ac[7, 7] = -1.0 / time_constant_s
    bc = np.zeros((n, INPUT_SIZE))
    bc[5, 2] = bc6[5, 2]
    bc[6, 0] = bc[7, 1] = 1.0 / time_constant_s
    bdc = np.zeros((n, 3))
    bdc[:6] = bdc6
    a, b = discretise(ac, bc, dt_s, "zoh")
    _, bd = discretise(ac, bdc, dt_s, "zoh")
    return LinearModel(a=a, b=b, bd=bd, dt_s=float(dt_s), mass_kg=float(mass_kg), method="zoh")


def attitude_lag(attitude_rad: np.ndarray, setpoint_rad: np.ndarray, dt_s: float,
                 time_constant_s: float) -> tuple[np.ndarray, np.ndarray]:
    """The first-order attitude response over ``dt_s`` to a held setpoint: (the attitude at
    the end, its mean over the interval), rad."""
    attitude_rad, setpoint_rad = np.asarray(attitude_rad, float), np.asarray(setpoint_rad, float)
    decay = np.exp(-dt_s / time_constant_s)
    end = setpoint_rad + (attitude_rad - setpoint_rad) * decay
    mean = setpoint_rad + (attitude_rad - setpoint_rad) * time_constant_s / dt_s * (1.0 - decay)
    return end, mean


def step(model: LinearModel, x: np.ndarray, u: np.ndarray, d_mps2: np.ndarray | None = None) -> np.ndarray:
    """One step of the discrete model from ``x`` with input ``u`` and disturbance ``d_mps2``."""
    x_next = model.a @ np.asarray(x, float) + model.b @ np.asarray(u, float)
    if d_mps2 is not None:
        x_next = x_next + model.bd @ np.asarray(d_mps2, float)
    return x_next


class LatencyPredictor:
    """Carries a measured state over the latency ``L`` to when the next setpoint takes effect,
    through the inputs already sent that act in between, one per control period ``dt``.

    Each channel has its own delay from a setpoint to its effect: roll and pitch ``L`` (the
    attitude's delay, which holds the attitude loop's own lag), the thrust ``L_T``
    (``thrust_latency_s``). The input sent ``j + 1`` periods ago acts on a channel over
    ``[L_c - (j + 1) dt, L_c - j dt]`` from now; past its ``L_c`` a channel gets the setpoint
    about to be sent, taken as the last one sent. ``L_T`` = 0: the thrust is the last one sent
    throughout; ``L_T`` = ``L``: every input replayed whole. Call :meth:`predict` once per
    control step."""

    def __init__(self, mass_kg: float, latency_s: float, dt_s: float,
                 thrust_latency_s: float = 0.0) -> None:
        if not (latency_s >= 0.0 and thrust_latency_s >= 0.0 and dt_s > 0.0):
            raise ValueError(f"latencies must be >= 0 and dt_s > 0, got {latency_s!r}, "
                             f"{thrust_latency_s!r}, {dt_s!r}")
        self.count = math.ceil(latency_s / dt_s - 1e-9) if latency_s > 0.0 else 0
        """m: the inputs in flight."""
        self._pieces = [(linear_model(mass_kg, duration, "zoh"), j_att, j_thr) for duration,
                        j_att, j_thr in self._plan(latency_s, thrust_latency_s, dt_s)]
        self._inputs: deque[np.ndarray] = deque(maxlen=max(self.count, 1))

    def _plan(self, latency_s: float, thrust_latency_s: float, dt_s: float
              ) -> list[tuple[float, int, int]]:
        """``(duration_s, j_attitude, j_thrust)`` per piece of ``[0, L]`` (``j``: periods ago
        minus one the input was sent, 0 the last one)."""
        delays = (latency_s, thrust_latency_s)
        cuts = {0.0, latency_s}
        for delay in delays:
            cuts.update(delay - j * dt_s for j in range(self.count + 1)
                        if 0.0 < delay - j * dt_s < latency_s)
        edges = sorted(cuts)
        pieces = []
        for s0, s1 in zip(edges[:-1], edges[1:]):
            if s1 - s0 < 1e-9:
                continue
            mid = 0.5 * (s0 + s1)
            j_att, j_thr = (min(max(math.floor((delay - mid) / dt_s), 0), self.count - 1)
                            for delay in delays)
            pieces.append((s1 - s0, j_att, j_thr))
        return pieces

    def reset(self) -> None:
        """Forget the inputs in flight."""
        self._inputs.clear()

    def predict(self, x: np.ndarray, u_acting: np.ndarray, d_mps2: np.ndarray | None = None
                ) -> np.ndarray:
        """``x`` (6,) carried over the latency; ``u_acting`` (3,) is the last setpoint sent, the
        earlier ones those of the previous calls (before the first call: ``u_acting`` held)."""
        if not self.count:
            return np.asarray(x, float)
        u = np.asarray(u_acting, float).copy()
        while len(self._inputs) < self.count - 1:
            self._inputs.append(u)
        self._inputs.append(u)
        newest_first = list(reversed(self._inputs))
        for model, j_att, j_thr in self._pieces:
            u_k = np.array([newest_first[j_att][0], newest_first[j_att][1], newest_first[j_thr][2]])
            x = step(model, x, u_k, d_mps2)
        return x
