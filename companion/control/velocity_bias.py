"""The vehicle's velocity estimate held to its own position estimate.

PX4 SITL (SIH) was measured reporting LOCAL_POSITION_NED velocities 0.1-0.65 m/s off the rate of
change of its own position for seconds at a time, while that position followed the ground truth
(docs/flying-px4.md). A controller that trusts such a velocity settles where the bias and the
position error balance. This filter estimates the slow part of the disagreement,

    r_k = (v_k + v_{k-1}) / 2 - (p_k - p_{k-1}) / (t_k - t_{k-1})      (trapezoid: exact for a
    b_k = b_{k-1} + (1 - exp(-dt / T)) (r_k - b_{k-1})                   constant acceleration)

and the controller gets ``v_k - b_k``: the velocity measurement above 1/T, the position's rate
below it. Where the estimator is consistent (the bundled plant, a healthy EKF) ``b`` stays near
zero. A residual larger than ``reset_mps`` on any axis is taken for an estimator reset (a
position jump) and skipped; ``|b|`` is capped at ``bias_max_mps`` per axis.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class VelocityBiasParams:
    time_constant_s: float = 1.0
    """T: how slowly the bias may change, s (vehicle time). 0 = no correction."""
    reset_mps: float = 1.5
    """A residual beyond this on an axis is an estimator reset, not a bias, m/s."""
    bias_max_mps: float = 1.0
    """Largest bias removed per axis, m/s (PX4 SITL's east velocity was measured 0.5-0.65 m/s
    off its position's rate in a hover, docs/flying-px4.md)."""


class VelocityBiasFilter:
    """``update(t_s, pos_ned_m, vel_ned_mps)`` per fresh sample -> velocity with the bias removed."""

    def __init__(self, params: VelocityBiasParams) -> None:
        if not (math.isfinite(params.time_constant_s) and params.time_constant_s >= 0.0):
            raise ValueError(f"velocity bias time constant must be >= 0 s, got {params.time_constant_s!r}")
        self.params = params
        self.reset()

    def reset(self) -> None:
        """Forget the bias and the previous sample."""
        self.bias_mps = np.zeros(3)
        """The current bias estimate, NED m/s."""
        self.resets = 0
        """Samples skipped as estimator resets."""
        self._last: tuple[float, np.ndarray, np.ndarray] | None = None

    def update(self, t_s: float, pos_ned_m: np.ndarray, vel_ned_mps: np.ndarray) -> np.ndarray:
        """The velocity (NED m/s) of the sample at vehicle time ``t_s`` (s) less the bias."""
        p = np.asarray(pos_ned_m, dtype=float)
        v = np.asarray(vel_ned_mps, dtype=float)
        tc = self.params.time_constant_s
        if tc == 0.0:
            return v
        last, self._last = self._last, (t_s, p, v)
        if last is not None and t_s > last[0]:
            dt = t_s - last[0]
            residual = 0.5 * (v + last[2]) - (p - last[1]) / dt
            if np.all(np.abs(residual) <= self.params.reset_mps):
                self.bias_mps += (1.0 - math.exp(-dt / tc)) * (residual - self.bias_mps)
                cap = self.params.bias_max_mps
                np.clip(self.bias_mps, -cap, cap, out=self.bias_mps)
            else:
                self.resets += 1
        return v - self.bias_mps
