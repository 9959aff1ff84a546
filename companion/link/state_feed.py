"""The state handed to the controller at each control step.

Normally the latest telemetry sample. When none has arrived since the last step (the link or the
host starved the telemetry), feeding the same sample again would tell the controller that a
moving vehicle stopped dead; a disturbance observer takes that for a gust of several m/s^2 and
the loop pays for it for seconds. Instead the state used at the last step is carried over the
time since with the model, the input sent then and the disturbance estimate.

A fresh sample's velocity is first held to the rate of its own position
(companion.control.velocity_bias): PX4 SITL's estimator was measured biased by up to 0.4 m/s.
"""

from __future__ import annotations

import numpy as np

from companion.control.model import linear_model, step as model_step
from companion.control.velocity_bias import VelocityBiasFilter, VelocityBiasParams


class StateFeed:
    """Per step: ``state(sample, x, t_s, u_sent, d_mps2)`` -> (6,) state (pos NED m, vel m/s)."""

    def __init__(self, mass_kg: float, velocity_bias: VelocityBiasParams = VelocityBiasParams()) -> None:
        self.mass_kg = mass_kg
        self.velocity_bias = VelocityBiasFilter(velocity_bias)
        self._last: tuple[object, np.ndarray, float] | None = None
        self.carried = 0
        """Steps that had no fresh sample."""

    def reset(self) -> None:
        self._last = None
        self.velocity_bias.reset()

    def state(self, sample: object, x_measured: np.ndarray, t_s: float, u_sent: np.ndarray,
              d_mps2: np.ndarray, sample_time_s: float) -> np.ndarray:
        """The state at flight time ``t_s`` (s): ``x_measured`` (its velocity less the bias) if
        ``sample`` (the telemetry sample it came from, compared by identity, taken at
        ``sample_time_s``, s on any time base) is new since the last call, else the last
        returned state carried to ``t_s`` under ``u_sent`` (the input sent at the last call)
        and the acceleration disturbance ``d_mps2`` (NED, m/s^2)."""
        x = np.asarray(x_measured, dtype=float)
        if self._last is None or self._last[0] is not sample:
            x = np.concatenate([x[:3], self.velocity_bias.update(sample_time_s, x[:3], x[3:])])
        else:
            _, x_then, t_then = self._last
            x = x_then
            if t_s > t_then:
                model = linear_model(self.mass_kg, t_s - t_then, "zoh")
                x = model_step(model, x_then, u_sent, d_mps2)
            self.carried += 1
        self._last = (sample, x, t_s)
        return x
