"""A limit cycle caught, and the flight handed to a controller that tolerates the mismatch.

An MPC whose model does not match the vehicle (an attitude loop 2.5x slower than the model's,
100 ms more delay: docs/control.md 1c) does not degrade gracefully: its roll and pitch bang
between their bounds and the vehicle swings by metres. PX4's own cascade, with its low gains,
flies the same vehicles. :class:`LimitCycleDetector` recognises the banging in the inputs alone
(no model, no clock): within the last ``window_s`` a share of the steps near the tilt bound and
reversals of the saturated sign, which a large but sound manoeuvre (saturated one way, then
the other to stop: one reversal, a few steps) does not give. :class:`SupervisedController` flies the primary controller
until the detector trips and the fallback from then on, for the rest of the flight.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from companion.control.interface import ControlOutput, Controller


HANDOVER_SUFFIX = "(limit cycle)"
"""How the status of every step the fallback flies ends: ``fallback: pid (limit cycle)``."""


@dataclass(frozen=True)
class LimitCycleParams:
    window_s: float = 4.0
    """How far back the detector looks, s; 0 = never hand over."""
    saturated_share: float = 0.25
    """Share of the window's steps with roll or pitch near its bound that is too many."""
    reversals: int = 2
    """Sign reversals of one axis's near-bound input within the window that make it a cycle."""
    near_fraction: float = 0.8
    """An input at or past this fraction of its bound counts as near it (PX4 SITL's paper
    flights: at most 12 % of any 4 s near 24 deg, one reversal)."""


class LimitCycleDetector:
    """``update(u)`` per control step -> True once the roll/pitch inputs limit-cycle."""

    def __init__(self, params: LimitCycleParams, tilt_bound_rad: float, dt_s: float) -> None:
        if not (math.isfinite(params.window_s) and params.window_s >= 0.0):
            raise ValueError(f"limit-cycle window must be >= 0 s, got {params.window_s!r}")
        self.params = params
        self._bound = tilt_bound_rad * params.near_fraction
        self._size = int(round(params.window_s / dt_s))
        self._signs: deque[tuple[int, int]] = deque(maxlen=max(self._size, 1))
        self.share = 0.0
        """Share of the last window's steps near the bound."""
        self.reversal_count = 0
        """Most reversals of one axis's near-bound sign in the last window."""

    def reset(self) -> None:
        self._signs.clear()
        self.share, self.reversal_count = 0.0, 0

    def update(self, u: np.ndarray) -> bool:
        """Record the step's input ``(roll_rad, pitch_rad, dc_n)``; True if the window is full
        and cycling."""
        if self._size == 0:
            return False
        self._signs.append(tuple(int(np.sign(v)) if abs(v) >= self._bound else 0 for v in u[:2]))
        if len(self._signs) < self._size:
            return False
        self.share = sum(1 for s in self._signs if any(s)) / self._size
        self.reversal_count = max(_reversals([s[axis] for s in self._signs]) for axis in (0, 1))
        return self.share >= self.params.saturated_share and self.reversal_count >= self.params.reversals


def _reversals(signs: list[int]) -> int:
    """Sign changes between consecutive nonzero entries."""
    nonzero = [s for s in signs if s != 0]
    return sum(1 for a, b in zip(nonzero, nonzero[1:]) if a != b)


class SupervisedController:
    """``primary`` until its inputs limit-cycle, then ``fallback`` (reset at the handover) for
    the rest of the flight; its outputs then say ``fallback: limit cycle (...)``."""

    def __init__(self, primary: Controller, fallback: Controller, detector: LimitCycleDetector,
                 fallback_name: str) -> None:
        self.primary, self.fallback, self.detector = primary, fallback, detector
        self.fallback_name = fallback_name
        self.handover: str | None = None
        """Why the fallback flies (None while the primary does)."""

    def reset(self) -> None:
        """A new flight: the primary flies again."""
        self.primary.reset()
        self.fallback.reset()
        self.detector.reset()
        self.handover = None

    def step(self, x: np.ndarray, reference: np.ndarray, u_prev: np.ndarray) -> ControlOutput:
        if self.handover is None:
            out = self.primary.step(x, reference, u_prev)
            if not self.detector.update(out.u):
                return out
            d = self.detector
            self.handover = (f"limit cycle: roll/pitch near the bound in {100 * d.share:.0f} % of "
                             f"the last {d.params.window_s:g} s with {d.reversal_count} reversals; "
                             f"{self.fallback_name} flies from here")
            self.fallback.reset()
        out = self.fallback.step(x, reference, u_prev)
        return ControlOutput(u=out.u, status=f"fallback: {self.fallback_name} {HANDOVER_SUFFIX}",
                             fallback=True, iterations=out.iterations,
                             disturbance_mps2=out.disturbance_mps2)
