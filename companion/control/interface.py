"""The controller interface shared by the MPC and the baselines, and the input limits they share.

Every controller maps ``(x, reference, u_prev)`` to a :class:`ControlOutput` whose ``u`` is
always finite and inside the input bounds of the tuning. ``step`` is called once per
``tuning.control_dt_s``; ``reference`` rows are reference states at ``t + k * tuning.ts_s``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from companion.control.model import INPUT_SIZE, STATE_SIZE
from companion.control.tuning import Tuning

@dataclass(frozen=True)
class ControlOutput:
    """One control decision."""

    u: np.ndarray
    """(roll_rad, pitch_rad, dc_n): finite and inside the input bounds."""
    status: str
    """``"optimal"``, ``"optimal-inaccurate"``, ``"relaxed: ..."``, ``"fallback: <reason>"``, ``"lqr"``, ``"pid"``."""
    fallback: bool
    """True when the MPC could not be used and the saturated LQR law decided."""
    iterations: int = 0
    """Solver iterations (0 for the baselines)."""
    predicted_x: np.ndarray | None = None
    """(N+1, 6) predicted states, NED (MPC only, None on fallback)."""
    disturbance_mps2: np.ndarray | None = None
    """Observer's acceleration disturbance estimate, NED (m/s^2) (offset-free only)."""


class Controller(Protocol):
    """What the flight loop calls."""

    def step(self, x: np.ndarray, reference: np.ndarray, u_prev: np.ndarray) -> ControlOutput:
        """Next input from the measured state (6,), reference (6,) or (H, 6) and last applied input (3,)."""
        ...

    def reset(self) -> None:
        """Forget all internal state (integrators, estimates, warm start)."""
        ...


def check_step_inputs(x: np.ndarray, reference: np.ndarray, u_prev: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Validated float copies of the ``step`` arguments; ValueError names the bad one."""
    x = np.array(x, dtype=float)
    reference = np.array(reference, dtype=float)
    u_prev = np.array(u_prev, dtype=float)
    if x.shape != (STATE_SIZE,) or not np.all(np.isfinite(x)):
        raise ValueError(f"x: expected 6 finite numbers, got {x!r}")
    if reference.ndim == 1:
        reference = reference[None, :]
    if reference.ndim != 2 or reference.shape[1] != STATE_SIZE or reference.shape[0] < 1:
        raise ValueError(f"reference: expected shape (6,) or (H, 6), got {reference.shape}")
    if not np.all(np.isfinite(reference)):
        raise ValueError("reference: must be finite")
    if u_prev.shape != (INPUT_SIZE,) or not np.all(np.isfinite(u_prev)):
        raise ValueError(f"u_prev: expected 3 finite numbers, got {u_prev!r}")
    return x, reference, u_prev


def rows_at(reference: np.ndarray, ts_s: float, at_s: np.ndarray) -> np.ndarray:
    """Rows ``ts_s`` apart, linearly interpolated at the times ``at_s`` (s) after row 0 (the
    last row beyond them), one row per time."""
    times = np.arange(reference.shape[0]) * ts_s
    at = np.minimum(np.asarray(at_s, dtype=float), times[-1])
    return np.column_stack([np.interp(at, times, reference[:, i])
                            for i in range(reference.shape[1])])


def reference_row_count(tuning: Tuning) -> int:
    """Rows (``ts_s`` apart from now) a controller needs to see its whole prediction grid,
    which starts ``latency_s`` ahead and has a first stage of ``control_dt_s``."""
    reach_s = tuning.latency_s + tuning.control_dt_s + (tuning.horizon_steps - 1) * tuning.ts_s
    return int(math.ceil(reach_s / tuning.ts_s - 1e-9)) + 1


def clip_input(u: np.ndarray, u_prev: np.ndarray, tuning: Tuning) -> np.ndarray:
    """``u`` clipped to the rate band around ``u_prev`` (over control_dt_s) and the bounds, then
    brought inside the thrust/tilt coupling by reducing the tilt first, as far as the rate band
    allows (vertical control has priority, as in PX4's position controller), then the thrust."""
    lo, hi = first_move_bounds(u_prev, tuning)
    u = np.clip(np.nan_to_num(u, nan=0.0), lo, hi)
    a = tuning.thrust_tilt_coupling_n_per_rad
    top = tuning.thrust_usable_n - tuning.weight_n
    tilt_sum = abs(u[0]) + abs(u[1])
    # keep a horizontal margin of up to one axis at full tilt (PX4's MPC_THR_XY_MARG idea)
    u[2] = max(min(u[2], top - a * min(tilt_sum, math.radians(tuning.tilt_abs_max_deg))), lo[2])
    tilt_room = (top - u[2]) / a
    if tilt_sum > tilt_room:
        u[:2] = np.clip(u[:2] * max(tilt_room, 0.0) / tilt_sum, lo[:2], hi[:2])
    return limit_thrust_for_tilt(u, tuning)


def limit_thrust_for_tilt(u: np.ndarray, tuning: Tuning) -> np.ndarray:
    """``u`` with ``dc <= T_usable - m g - a (|roll| + |pitch|)`` (see Tuning.input_polytope)."""
    a = tuning.thrust_tilt_coupling_n_per_rad
    top = tuning.thrust_usable_n - tuning.weight_n
    u = np.array(u, dtype=float)
    u[2] = min(u[2], top - a * (abs(u[0]) + abs(u[1])))
    return u


def first_move_bounds(u_prev: np.ndarray, tuning: Tuning) -> tuple[np.ndarray, np.ndarray]:
    """Bounds on the next input: the input bounds intersected with the rate band around
    ``u_prev``, itself first brought inside the bounds and the thrust/tilt coupling, so the band
    always holds an admissible input (the QP stays feasible)."""
    u_min, u_max = tuning.u_min, tuning.u_max
    anchor = limit_thrust_for_tilt(np.clip(u_prev, u_min, u_max), tuning)
    du = tuning.u_rate_max_per_s * tuning.control_dt_s
    return np.maximum(u_min, anchor - du), np.minimum(u_max, anchor + du)
