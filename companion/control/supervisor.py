"""A limit cycle caught, and the flight handed to a controller that tolerates the mismatch.

An MPC whose model does not match the vehicle (an attitude loop 2.5x slower than the model's,
100 ms more delay: docs/control.md 1c) does not degrade gracefully: its roll and pitch bang
between their bounds and the vehicle swings by metres. PX4's own cascade, with its low gains,
flies the same vehicles. With the link's delay unknown to it, the collective thrust cycles the
same way (100 ms more: the vehicle bobs by tens of cm). :class:`LimitCycleDetector` recognises
the banging in the inputs alone (no model, no clock): within the last ``window_s`` a share of
the steps with an input near its bound and reversals of one input's near-bound sign, which a
large but sound manoeuvre (saturated one way, then the other to stop: one reversal, a few
steps) does not give. :class:`SupervisedController` flies the primary controller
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
    """Share of the window's steps with an input near its bound that is too many."""
    reversals: int = 2
    """Sign reversals of one input's near-bound sign within the window that make it a cycle."""
    near_fraction: float = 0.8
    """An input at or past this fraction of its bound counts as near it (PX4 SITL's paper
    flights: at most 12 % of any 4 s near 24 deg, one reversal; the thrust never near)."""


INPUT_NAMES = ("roll", "pitch", "thrust")


class LimitCycleDetector:
    """``update(u)`` per control step -> True once the inputs limit-cycle.

    ``bounds``: the magnitude each input ``(roll_rad, pitch_rad, dc_n)`` is bounded by (for an
    asymmetric bound, the smaller side's: near means near it either way)."""

    def __init__(self, params: LimitCycleParams, bounds: tuple[float, float, float],
                 dt_s: float) -> None:
        if not (math.isfinite(params.window_s) and params.window_s >= 0.0):
            raise ValueError(f"limit-cycle window must be >= 0 s, got {params.window_s!r}")
        if len(bounds) != len(INPUT_NAMES) or not all(b > 0.0 for b in bounds):
            raise ValueError(f"limit-cycle bounds must be 3 numbers > 0, got {bounds!r}")
        self.params = params
        self._near = np.asarray(bounds, float) * params.near_fraction
        self._size = int(round(params.window_s / dt_s))
        self._signs: deque[np.ndarray] = deque(maxlen=max(self._size, 1))
        self.share = 0.0
        """Share of the last window's steps with an input near its bound."""
        self.reversal_count = 0
        """Most reversals of one input's near-bound sign in the last window."""
        self.cycling_input = ""
        """Which input reversed most (``"roll"``, ``"pitch"`` or ``"thrust"``)."""

    def reset(self) -> None:
        self._signs.clear()
        self.share, self.reversal_count, self.cycling_input = 0.0, 0, ""

    def update(self, u: np.ndarray) -> bool:
        """Record the step's input ``(roll_rad, pitch_rad, dc_n)``; True if the window is full
        and cycling."""
        if self._size == 0:
            return False
        u = np.asarray(u, float)[:3]
        self._signs.append(np.where(np.abs(u) >= self._near, np.sign(u), 0.0).astype(int))
        if len(self._signs) < self._size:
            return False
        signs = np.array(self._signs)
        self.share = float(np.mean(np.any(signs != 0, axis=1)))
        counts = [_reversals(list(signs[:, k])) for k in range(len(INPUT_NAMES))]
        worst = int(np.argmax(counts))
        self.reversal_count, self.cycling_input = counts[worst], INPUT_NAMES[worst]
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
            self.handover = (f"limit cycle: inputs near their bounds in {100 * d.share:.0f} % of "
                             f"the last {d.params.window_s:g} s, {d.cycling_input} reversing "
                             f"{d.reversal_count} times; {self.fallback_name} flies from here")
            self.fallback.reset()
        out = self.fallback.step(x, reference, u_prev)
        return ControlOutput(u=out.u, status=f"fallback: {self.fallback_name} {HANDOVER_SUFFIX}",
                             fallback=True, iterations=out.iterations,
                             disturbance_mps2=out.disturbance_mps2)
