"""The input the vehicle actually had over a control period, in the model's terms.

The controller commands (roll, pitch, dc) and assumes the inner loop delivers them; the real
attitude lags (about 0.1 s on the bundled plant) and overshoots, and at large tilt the thrust's
vertical share is smaller than the tilt compensation assumed. Driven by the commanded input, the
offset-free observer takes all of that for a disturbance: in the paper's 1 m step it estimated
2.5 m/s^2 downwards in a 0.1 m/s^2 wind, and the loop overshot 15 cm vertically while it
unwound. Driven by the acted input, measured attitude and the thrust in effect, it estimates what
is not the vehicle's doing: the wind (and drag).

Equivalent input: the command that the setpoint conversion would have turned into the attitude
and thrust the vehicle had (its inverse), so that a vehicle doing as it is told gives back the
command exactly and the observer's steady state, and with it offset-free tracking, is unchanged;
what the linear model gets wrong about large tilts stays in the disturbance, as before.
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
    """The command (roll_rad, pitch_rad, dc_n) that :func:`companion.setpoint.attitude_setpoint`
    would have turned into a thrust ``thrust_n`` (N) along ``-body_z`` (NED): the inverse of the
    setpoint conversion, so that a vehicle that does as it is told gives back the command."""
    z = np.asarray(body_z, dtype=float)   # a mean of unit vectors may be a little shorter
    # the conversion's thrust direction R(roll, pitch, 0) e_z = (cr sp, -sr, cr cp), any heading
    roll = math.asin(max(-1.0, min(1.0, -z[1] / np.linalg.norm(z))))
    pitch = math.atan2(z[0], z[2])
    return np.array([roll, pitch, thrust_n * z[2] - mass_kg * GRAVITY_MPS2])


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
