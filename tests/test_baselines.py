"""Baselines: PX4-style cascaded PID and saturated LQR."""

import dataclasses
import math

import numpy as np
import pytest

from companion.control.baselines import LqrController, PidController, _acceleration_to_input
from companion.control.model import GRAVITY_MPS2
from companion.control.tuning import Tuning


def test_acceleration_to_tilt_signs_and_tilt_limit():
    roll, pitch, dc = _acceleration_to_input(np.array([1.0, 0.0, 0.0]), 1.0, math.radians(45))
    assert pitch == math.atan2(-1.0, GRAVITY_MPS2) and pitch < 0 and abs(roll) < 1e-12  # north: nose down
    roll, pitch, dc = _acceleration_to_input(np.array([0.0, 1.0, -2.0]), 2.0, math.radians(45))
    assert roll > 0 and dc == 4.0  # east: right roll; up: more thrust (dc = -m a_d)
    roll, pitch, _ = _acceleration_to_input(np.array([100.0, 0.0, 0.0]), 1.0, math.radians(20))
    assert abs(math.degrees(-pitch) - 20.0) < 1e-9


def test_pid_integrator_is_held_while_saturated():
    t = Tuning()
    pid = PidController(t)
    u = np.zeros(3)
    for _ in range(400):  # 20 s pinned 500 m away: outputs saturate
        out = pid.step(np.zeros(6), np.array([500.0, 0, -500.0, 0, 0, 0]), u)
        u = out.u
    assert abs(pid._vel_int[2]) <= GRAVITY_MPS2 + 1e-12
    # tracking anti-windup keeps the horizontal integral near what the saturated output produces
    assert abs(pid._vel_int[0]) < 2 * GRAVITY_MPS2 * math.tan(math.radians(t.tilt_abs_max_deg))
    tilt = math.radians(t.tilt_abs_max_deg)
    # full tilt north kept as the horizontal margin, and the most thrust the rotors leave at that tilt
    assert u[1] == pytest.approx(-tilt) and u[0] == pytest.approx(0.0, abs=1e-9)
    assert u[2] == pytest.approx(t.thrust_usable_n - t.weight_n - t.thrust_tilt_coupling_n_per_rad * tilt)


def test_pid_reset_and_lqr_law():
    t = Tuning()
    pid = PidController(t)
    pid.step(np.zeros(6), np.array([1.0, 0, 0, 0, 0, 0]), np.zeros(3))
    assert np.any(pid._vel_int != 0)
    pid.reset()
    assert np.all(pid._vel_int == 0)
    lqr = LqrController(dataclasses.replace(t, latency_s=0.0))
    x = np.array([0.01, 0.0, 0.0, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(lqr.step(x, np.zeros(6), -lqr.k @ x).u, -lqr.k @ x)
