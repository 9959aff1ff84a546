"""The limit-cycle detector against input sequences whose answer is known, and the handover."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.control.baselines import PidController
from companion.control.factory import make_controller, supervised
from companion.control.interface import ControlOutput
from companion.control.supervisor import LimitCycleDetector, LimitCycleParams, SupervisedController
from companion.control.tuning import Tuning

DT = 0.05
BOUND = math.radians(30.0)


DC_BOUND = 6.0


def detector(**kw) -> LimitCycleDetector:
    return LimitCycleDetector(LimitCycleParams(**kw), (BOUND, BOUND, DC_BOUND), DT)


def feed(det: LimitCycleDetector, rolls) -> list[bool]:
    return [det.update(np.array([r, 0.0, 0.0])) for r in rolls]


def square_wave(period_s: float, seconds: float, amplitude: float = BOUND) -> np.ndarray:
    t = np.arange(0.0, seconds, DT)
    return amplitude * np.where((t % period_s) < period_s / 2, 1.0, -1.0)


def test_a_bang_bang_cycle_trips_once_the_window_is_full():
    det = detector(window_s=4.0)
    trips = feed(det, square_wave(1.25, 6.0))           # PX4 SITL's ~0.8 Hz cycle
    first = trips.index(True)
    assert first == round(4.0 / DT) - 1                  # the 80th step: the window is full
    # in the last 4 s (t = 2.0 .. 5.95) the wave switches at 2.5, 3.125, ... 5.625 s
    assert det.share == 1.0 and det.reversal_count == 6


def test_a_sound_manoeuvre_does_not_trip():
    # saturated one way for 1 s, the other for 1 s to stop (one reversal), then at rest
    det = detector(window_s=4.0)
    rolls = np.concatenate([np.full(20, BOUND), np.full(20, -BOUND), np.zeros(100)])
    assert not any(feed(det, rolls))
    # and a wind beyond authority: saturated the same way throughout
    det.reset()
    assert not any(feed(det, np.full(200, BOUND)))


def test_a_cycle_short_of_the_bound_or_too_rare_does_not_trip():
    det = detector(window_s=4.0)
    assert not any(feed(det, square_wave(1.25, 8.0, amplitude=0.75 * BOUND)))   # 22.5 deg
    # two short bangs in four seconds: 4 of 80 steps at the bound, though they reverse
    det.reset()
    rolls = np.zeros(160)
    rolls[[10, 11, 40, 41, 70, 71]] = [BOUND, BOUND, -BOUND, -BOUND, BOUND, BOUND]
    assert not any(feed(det, rolls))


def test_pitch_is_watched_as_roll_is_and_window_zero_never_trips():
    det = detector(window_s=4.0)
    assert any(det.update(np.array([0.0, p, 0.0])) for p in square_wave(1.25, 6.0))
    off = detector(window_s=0.0)
    assert not any(feed(off, square_wave(1.25, 10.0)))
    with pytest.raises(ValueError, match="window"):
        detector(window_s=-1.0)


def test_a_thrust_cycle_trips_and_is_named_a_climb_and_brake_does_not():
    """The collective thrust, near its (smaller-side) bound: a cycle between +-90 % of it trips
    like a roll cycle does; full thrust to climb, then 90 % down to brake, then hover, does not
    (one reversal); nor does a cycle at 75 %."""
    det = detector(window_s=4.0)
    dcs = 0.9 * DC_BOUND * square_wave(1.25, 6.0) / BOUND
    trips = [det.update(np.array([0.0, 0.0, dc])) for dc in dcs]
    assert trips.index(True) == round(4.0 / DT) - 1 and det.cycling_input == "thrust"
    det.reset()
    climb = np.concatenate([np.full(15, DC_BOUND), np.full(15, -0.9 * DC_BOUND), np.zeros(100)])
    assert not any(det.update(np.array([0.0, 0.0, dc])) for dc in climb)
    det.reset()
    assert not any(det.update(np.array([0.0, 0.0, 0.75 * dc / 0.9])) for dc in dcs)
    with pytest.raises(ValueError, match="bounds"):
        LimitCycleDetector(LimitCycleParams(), (BOUND, BOUND, 0.0), DT)


class Banging:
    """A primary controller whose roll bangs between its bounds every 0.6 s."""

    def __init__(self) -> None:
        self.k = 0

    def reset(self) -> None:
        self.k = 0

    def step(self, x, reference, u_prev) -> ControlOutput:
        self.k += 1
        sign = 1.0 if (self.k // 12) % 2 == 0 else -1.0
        return ControlOutput(u=np.array([sign * BOUND, 0.0, 0.0]), status="optimal", fallback=False)


def test_the_supervisor_hands_the_rest_of_the_flight_to_the_fallback():
    tuning = Tuning()
    sup = SupervisedController(Banging(), PidController(tuning), detector(window_s=4.0), "pid")
    x, ref, u = np.zeros(6), np.zeros((21, 6)), np.zeros(3)
    outs = [sup.step(x, ref, u) for _ in range(120)]
    switched = [o.status.startswith("fallback: pid") for o in outs]
    k = switched.index(True)
    assert k == 79 and all(switched[k:]) and all(o.fallback for o in outs[k:])
    assert "limit cycle" in sup.handover and "pid flies from here" in sup.handover
    assert "roll reversing" in sup.handover
    assert all(np.allclose(o.u, 0.0, atol=1e-9) for o in outs[k:])   # PID at rest on target
    sup.reset()
    assert sup.handover is None and sup.step(x, ref, u).status == "optimal"


def test_only_the_mpcs_are_supervised():
    tuning = Tuning()
    for name in ("mpc", "mpc-offset-free"):
        assert isinstance(supervised(make_controller(name, tuning), name, tuning, 4.0),
                          SupervisedController)
    pid = make_controller("pid", tuning)
    assert supervised(pid, "pid", tuning, 4.0) is pid
    mpc = make_controller("mpc", tuning)
    assert supervised(mpc, "mpc", tuning, 0.0) is mpc
