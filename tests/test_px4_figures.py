"""The figures `companion px4` reports, against closed forms (no PX4 needed)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.evaluation.px4_sitl import EARTH_RADIUS_M, measure, median_table, truth_ned_m


def test_rise_overshoot_hold_and_rms_of_a_synthetic_step():
    tau = 0.4
    t = np.arange(0.0, 12.0, 0.01)
    step_at = 2.0
    ref = np.zeros((t.size, 3))
    ref[t >= step_at] = [1.0, 0.0, -1.0]
    y = np.zeros((t.size, 3))
    after = t >= step_at
    y[after, 0] = 1 - np.exp(-(t[after] - step_at) / tau)
    y[after, 2] = -(1 - np.exp(-(t[after] - step_at) / tau)) - 0.02 * np.sin(2 * math.pi * t[after])
    f = measure(t, y, t, ref, np.ones(t.size, dtype=bool))
    assert f.rise_s[0] == pytest.approx(tau * math.log(9), abs=0.01)     # 10 % -> 90 %
    assert math.isnan(f.rise_s[1])                                       # no step on east
    assert f.overshoot_m[0] == pytest.approx(0.0, abs=1e-9)
    assert f.overshoot_m[2] == pytest.approx(0.02, abs=1e-3)             # the ripple past -1
    assert f.hold_p2p_m[2] == pytest.approx(0.04, abs=1e-3)
    assert f.hold_rms_3d_m == pytest.approx(0.02 / math.sqrt(2), rel=0.02)  # the ripple


def test_truth_positions_relative_to_where_the_vehicle_armed():
    rows = np.array([[10.0, 47.0, 8.0, 500.0], [11.0, 47.0 + 1e-5, 8.0 + 2e-5, 502.0]])
    t, ned = truth_ned_m(rows, 10.0)
    assert ned[0] == pytest.approx([0, 0, 0])
    assert ned[1, 0] == pytest.approx(math.radians(1e-5) * EARTH_RADIUS_M)
    assert ned[1, 1] == pytest.approx(math.radians(2e-5) * EARTH_RADIUS_M * math.cos(math.radians(47)))
    assert ned[1, 2] == pytest.approx(-2.0)


def test_the_median_table_takes_each_figure_over_the_flights_that_have_it():
    def flight(rise_n, rms, outcome="landed"):
        return {"mission": "paper", "controller": "mpc", "outcome": outcome,
                "estimate": {"rise_s": (rise_n, 1.0, math.nan), "overshoot_m": (0.01, 0.02, 0.03),
                             "hold_p2p_m": (0.04, 0.05, 0.06), "hold_rms_3d_m": rms}}
    text = median_table([flight(0.8, 0.05), flight(math.nan, 0.07), flight(1.2, 0.30),
                         flight(9.0, 9.0, outcome="aborted: watchdog")])
    row = text.splitlines()[2]
    # north: the median of 0.8 and 1.2, from 2 of the 3 that landed; down: none had a rise;
    # the aborted flight counts as flown, not in the figures
    assert row == ("| paper | mpc | estimate | 3/4 | 1.00 (2) / 1.00 / – | 1.0 / 2.0 / 3.0 | "
                   "4.0 / 5.0 / 6.0 | 7.0 |")
