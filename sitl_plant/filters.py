"""The discrete filters PX4's inner loop runs its signals through, sample by sample.

``LowPass2p`` is PX4's ``math::LowPassFilter2p`` (second-order Butterworth, direct form II, the
gyro's IMU_GYRO_CUTOFF); ``AlphaFilter`` is PX4's first-order ``AlphaFilter`` (the D term's
IMU_DGYRO_CUTOFF, the yaw torque's MC_YAW_TQ_CUTOFF). A cut-off of 0, or at or above the Nyquist
frequency for the second-order one, passes the signal through unchanged, as in PX4.
"""

from __future__ import annotations

import math


class LowPass2p:
    """Second-order Butterworth low-pass at ``cutoff_hz`` for samples at ``sample_rate_hz``."""

    def __init__(self, sample_rate_hz: float, cutoff_hz: float) -> None:
        self.enabled = 0.0 < cutoff_hz < 0.5 * sample_rate_hz
        if self.enabled:
            ohm = math.tan(math.pi * cutoff_hz / sample_rate_hz)
            c = 1.0 + math.sqrt(2.0) * ohm + ohm * ohm
            self.b0 = ohm * ohm / c
            self.b1 = 2.0 * self.b0
            self.b2 = self.b0
            self.a1 = 2.0 * (ohm * ohm - 1.0) / c
            self.a2 = (1.0 - math.sqrt(2.0) * ohm + ohm * ohm) / c
        self._d1 = self._d2 = 0.0
        self._primed = False

    def reset(self, sample: float) -> float:
        """Settle on ``sample`` (the output is ``sample`` from now on until it changes)."""
        if self.enabled:
            self._d1 = self._d2 = sample / (self.b0 + self.b1 + self.b2)
        self._primed = True
        return sample

    def apply(self, sample: float) -> float:
        if not self._primed:
            return self.reset(sample)
        if not self.enabled:
            return sample
        d0 = sample - self._d1 * self.a1 - self._d2 * self.a2
        out = d0 * self.b0 + self._d1 * self.b1 + self._d2 * self.b2
        self._d2, self._d1 = self._d1, d0
        return out


class AlphaFilter:
    """First-order low-pass y += α (x − y), α = dt / (dt + 1 / (2π f_c))."""

    def __init__(self, dt_s: float, cutoff_hz: float) -> None:
        self.alpha = 1.0 if cutoff_hz <= 0.0 else dt_s / (dt_s + 1.0 / (2.0 * math.pi * cutoff_hz))
        self.state = 0.0

    def reset(self, value: float = 0.0) -> None:
        self.state = value

    def apply(self, sample: float) -> float:
        self.state += self.alpha * (sample - self.state)
        return self.state
