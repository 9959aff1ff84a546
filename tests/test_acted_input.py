"""The input the vehicle actually had (`companion.acted_input`) and the observer driven by it."""

import math

import numpy as np
import pytest

from companion.acted_input import ActedInput, body_z_ned, equivalent_input
from companion.model import GRAVITY_MPS2, continuous_matrices, linear_model, step
from companion.observer import DisturbanceObserver
from companion.setpoint import attitude_setpoint
from companion.tuning import Tuning

G = GRAVITY_MPS2


def test_hover_thrust_level_is_no_input():
    np.testing.assert_allclose(equivalent_input(1.5, 1.5 * G, body_z_ned(0.0, 0.0, 0.3)), 0.0,
                               atol=1e-12)


@pytest.mark.parametrize("yaw_deg", [0.0, 90.0, -135.0])
def test_the_setpoint_conversion_acted_exactly_gives_back_the_command(yaw_deg):
    """A command converted to PX4's attitude + thrust, and that attitude and thrust acting, is
    the command: dc exactly, tilt to its small-angle approximation, whatever the heading."""
    mass, hover = 1.0, 0.49
    u = np.array([math.radians(4.0), math.radians(-6.0), 1.2])   # right roll, nose down, up
    sp = attitude_setpoint(u, math.radians(yaw_deg), mass, hover)
    thrust_n = sp.thrust_norm / hover * mass * G
    z = body_z_ned(math.radians(sp.roll_deg), math.radians(sp.pitch_deg), math.radians(sp.yaw_deg))
    acted = equivalent_input(mass, thrust_n, z)
    assert acted[2] == pytest.approx(u[2], abs=1e-9)
    np.testing.assert_allclose(acted[:2], u[:2], rtol=0.15)
    # the model's signs: nose-down pitch accelerates north, right roll east
    ac, bc, _ = continuous_matrices(mass)
    accel = (bc @ acted)[3:]
    assert accel[0] > 0 and accel[1] > 0 and accel[2] < 0


def test_the_thrust_in_effect_follows_the_delay():
    acted = ActedInput(mass_kg=1.0, hover_thrust_norm=0.5, delay_s=0.03, period_s=0.1)
    assert acted.over_period([(0.0, 0.0, 0.0)]) is None          # nothing sent yet
    acted.sent(0.5)                                              # hover: m g
    assert acted.over_period([]) is None                        # no attitude sample
    acted.sent(0.6)                                              # 1.2 m g from 30 ms in
    (dc,) = acted.over_period([(0.0, 0.0, 0.0)] * 3)[2:]
    assert dc == pytest.approx((0.3 * 1.0 + 0.7 * 1.2) * G - G)
    # two samples, level and rolled 20 deg right: the mean thrust axis
    roll = math.radians(20.0)
    u = acted.over_period([(0.0, 0.0, 0.0), (roll, 0.0, 0.0)])
    thrust = (0.3 + 0.7 * 1.2) * G
    assert u[0] == pytest.approx(thrust * math.sin(roll) / 2 / G)
    assert u[2] == pytest.approx(thrust * (1 + math.cos(roll)) / 2 - G)


def _peak_estimate_error(use_acted: bool) -> float:
    """A 10 Hz observer on the exact model behind a 0.1 s first-order inner loop, commanded a
    1 Hz square wave of 20 deg pitch and 3 N: the peak error of its disturbance estimate once
    converged (m/s^2)."""
    tuning = Tuning(control_dt_s=0.1, latency_s=0.06, drag_n_per_mps=0.0)
    dt, tau, sub = tuning.control_dt_s, 0.1, 50
    fine = linear_model(tuning.mass_kg, dt / sub, "zoh")
    observer = DisturbanceObserver(tuning)
    d_true = np.array([0.1, -0.1, 0.1])
    x, lagged = np.zeros(6), np.zeros(3)
    peak = 0.0
    for k in range(100):
        command = np.array([0.0, math.radians(20.0), 3.0]) * (1 if (k // 5) % 2 else -1)
        mean = np.zeros(3)
        for _ in range(sub):
            lagged = lagged + (command - lagged) * (dt / sub) / tau
            x = step(fine, x, lagged, d_true)
            mean += lagged / sub
        observer.update(x, command, mean if use_acted else None)
        if k >= 30:
            peak = max(peak, float(np.abs(observer.disturbance_mps2 - d_true).max()))
    return peak


def test_an_observer_driven_by_the_acted_input_does_not_take_the_inner_loop_for_wind():
    commanded, acted = _peak_estimate_error(False), _peak_estimate_error(True)
    assert commanded > 0.15   # even with the latency modelled, the lag reads as a disturbance
    assert acted < 0.01
