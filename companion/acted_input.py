"""The input the vehicle actually had over a control period, in the model's terms.

The controller commands (roll, pitch, dc) and assumes the inner loop delivers them; the real
attitude lags (about 0.1 s on the bundled plant) and overshoots, and at large tilt the thrust's
vertical share is smaller than the tilt compensation assumed. Driven by the commanded input, the
offset-free observer takes all of that for a disturbance: in the paper's 1 m step it estimated
2.5 m/s^2 downwards in a 0.1 m/s^2 wind, and the loop overshot 15 cm vertically while it
unwound. Driven by the acted input, measured attitude and the thrust in effect, it estimates what
is not the vehicle's doing: the wind (and drag).

Equivalent input: the model (Eq. 1, NED) has ``a = (-g pitch, g roll, -dc / m) + d``; a thrust T
(N) along ``-z_b`` (z_b: body z axis in NED) gives ``a = g e_down - T z_b / m``, so
``pitch = T z_b[0] / (m g)``, ``roll = -T z_b[1] / (m g)``, ``dc = T z_b[2] - m g``.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np

from companion.model import GRAVITY_MPS2


def body_z_ned(roll_rad: float, pitch_rad: float, yaw_rad: float) -> np.ndarray:
    """The body (FRD) z axis in NED for ZYX Euler angles."""
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([cr * sp * cy + sr * sy, cr * sp * sy - sr * cy, cr * cp])


def equivalent_input(mass_kg: float, thrust_n: float, body_z: np.ndarray) -> np.ndarray:
    """(roll_rad, pitch_rad, dc_n) of the linear model giving the acceleration of ``thrust_n``
    along ``-body_z`` (NED)."""
    weight = mass_kg * GRAVITY_MPS2
    z = np.asarray(body_z, dtype=float)
    return np.array([-thrust_n * z[1] / weight, thrust_n * z[0] / weight,
                     thrust_n * z[2] - weight])


class ActedInput:
    """Per control period: the equivalent input the vehicle had over it, from the attitude
    samples that arrived during it and the thrust setpoints in effect.

    A thrust setpoint takes effect ``delay_s`` (capped at the period) after it was sent, so the
    first ``delay_s`` of a period still had the one sent before (as in the observer's model).
    Thrust in newtons from the normalised setpoint by the hover thrust (PX4's MPC_THR_HOVER).
    """

    def __init__(self, mass_kg: float, hover_thrust_norm: float, delay_s: float,
                 period_s: float) -> None:
        self.mass_kg = mass_kg
        self.newtons_per_unit = mass_kg * GRAVITY_MPS2 / hover_thrust_norm
        self.old_share = min(max(delay_s, 0.0), period_s) / period_s
        self._sent: list[float] = []  # the last two thrust setpoints, N

    def sent(self, thrust_norm: float) -> None:
        """A setpoint with normalised thrust ``thrust_norm`` went out at this step."""
        self._sent = (self._sent + [thrust_norm * self.newtons_per_unit])[-2:]

    def reset(self) -> None:
        self._sent = []

    def over_period(self, attitudes_rad: Iterable[tuple[float, float, float]]) -> np.ndarray | None:
        """The equivalent input over the period that ends now, from the (roll, pitch, yaw)
        samples (rad) received in it; None without a sample or a setpoint sent before."""
        axes = [body_z_ned(*a) for a in attitudes_rad]
        if not axes or not self._sent:
            return None
        older = self._sent[0]
        latest = self._sent[-1]
        thrust = self.old_share * older + (1.0 - self.old_share) * latest
        return equivalent_input(self.mass_kg, thrust, np.mean(axes, axis=0))
