"""Eq. (1) in NED: every sign checked against a rotation of the body thrust vector."""

import math

import numpy as np
import pytest

from companion.control.model import GRAVITY_MPS2, continuous_matrices, discretise, linear_model, step
from companion.control.setpoint import quaternion_from_euler, rotation_from_quaternion


def nonlinear_acceleration(roll: float, pitch: float, dc_n: float, mass_kg: float) -> np.ndarray:
    """NED acceleration of a rigid body with FRD thrust [0, 0, -T], T = (m g + dc) / (cos r cos p)."""
    thrust = (mass_kg * GRAVITY_MPS2 + dc_n) / (math.cos(roll) * math.cos(pitch))
    rot = rotation_from_quaternion(quaternion_from_euler(roll, pitch, 0.0))
    return (rot @ np.array([0.0, 0.0, -thrust]) + np.array([0.0, 0.0, mass_kg * GRAVITY_MPS2])) / mass_kg


@pytest.mark.parametrize("u", [(0.0, -0.01, 0.0), (0.01, 0.0, 0.0), (0.0, 0.0, 0.3), (0.008, 0.005, -0.2)])
def test_linear_acceleration_matches_rotated_thrust(u):
    mass = 1.3
    ac, bc, _ = continuous_matrices(mass)
    linear = (bc @ np.array(u))[3:]
    exact = nonlinear_acceleration(*u, mass)
    np.testing.assert_allclose(linear, exact, atol=2e-3 * max(1.0, np.abs(exact).max()))


def test_named_signs():
    _, bc, _ = continuous_matrices(1.0)
    nose_down = bc @ np.array([0.0, -0.1, 0.0])
    right_roll = bc @ np.array([0.1, 0.0, 0.0])
    more_thrust = bc @ np.array([0.0, 0.0, 1.0])
    assert nose_down[3] > 0 and nose_down[4] == 0  # north
    assert right_roll[4] > 0 and right_roll[3] == 0  # east
    assert more_thrust[5] < 0  # up = -down


def test_euler_and_zoh_of_the_double_integrator():
    dt = 0.1
    ac, bc, _ = continuous_matrices(2.0)
    a_e, b_e = discretise(ac, bc, dt, "euler")
    a_z, b_z = discretise(ac, bc, dt, "zoh")
    np.testing.assert_allclose(a_e, a_z)  # A is exact for a double integrator either way
    np.testing.assert_allclose(b_e[:3], 0.0)  # Euler: no position effect within the step
    np.testing.assert_allclose(b_z[:3], 0.5 * dt**2 * bc[3:], atol=1e-12)
    np.testing.assert_allclose(b_z[3:], dt * bc[3:], atol=1e-12)


def test_zoh_step_is_exact_for_constant_input():
    model = linear_model(1.0, 0.05, "zoh")
    u = np.array([0.1, -0.2, 0.5])
    acc = continuous_matrices(1.0)[1][3:] @ u
    x = np.zeros(6)
    for _ in range(20):
        x = step(model, x, u, d_mps2=np.array([0.1, 0.0, 0.0]))
    t = 1.0
    np.testing.assert_allclose(x[:3], 0.5 * (acc + [0.1, 0, 0]) * t**2, atol=1e-12)
    np.testing.assert_allclose(x[3:], (acc + [0.1, 0, 0]) * t, atol=1e-12)


def test_bad_arguments():
    with pytest.raises(ValueError, match="mass_kg"):
        continuous_matrices(0.0)
    with pytest.raises(ValueError, match="dt_s"):
        linear_model(1.0, -0.1)
    with pytest.raises(ValueError, match="discretisation"):
        linear_model(1.0, 0.1, "rk4")


def test_the_latency_predictor_replays_the_attitude_in_flight_oldest_first():
    from companion.control.model import LatencyPredictor, linear_model, step
    mass, dt = 1.0, 0.05
    x0 = np.array([0.3, -0.2, -2.0, 0.5, -0.1, 0.2])
    a, b, c = np.array([0.1, -0.2, 1.0]), np.array([-0.3, 0.05, -2.0]), np.array([0.2, 0.2, 0.5])
    # L = 0.12 s over 0.05 s periods: three inputs in flight, the oldest for the 0.02 s left
    pred = LatencyPredictor(mass, 0.12, dt)
    assert pred.count == 3
    first_call = pred.predict(x0, a)                     # before any history: a held
    np.testing.assert_allclose(first_call, step(linear_model(mass, 0.12, "zoh"), x0, a), atol=1e-12)
    pred.predict(x0, b)
    got = pred.predict(x0, c)                            # in flight now: a, b, c
    # roll and pitch of a, b, c in turn; the thrust the last one sent (c's) throughout
    a_, b_ = np.r_[a[:2], c[2]], np.r_[b[:2], c[2]]
    want = step(linear_model(mass, dt, "zoh"),
                step(linear_model(mass, dt, "zoh"), step(linear_model(mass, 0.02, "zoh"), x0, a_), b_), c)
    np.testing.assert_allclose(got, want, atol=1e-12)
    # a latency of whole periods: every input for a full period; none: the state as it is
    whole = LatencyPredictor(mass, 0.1, dt)
    assert whole.count == 2
    whole.predict(x0, a)
    np.testing.assert_allclose(whole.predict(x0, b),
                               step(linear_model(mass, dt, "zoh"),
                                    step(linear_model(mass, dt, "zoh"), x0, np.r_[a[:2], b[2]]), b),
                               atol=1e-12)
    np.testing.assert_array_equal(LatencyPredictor(mass, 0.0, dt).predict(x0, a), x0)
    pred.reset()
    np.testing.assert_allclose(pred.predict(x0, c), step(linear_model(mass, 0.12, "zoh"), x0, c), atol=1e-12)


def test_the_latency_predictor_replays_the_thrust_over_its_own_delay():
    from companion.control.model import LatencyPredictor, linear_model, step
    mass, dt = 1.0, 0.05
    x0 = np.array([0.3, -0.2, -2.0, 0.5, -0.1, 0.2])
    a, b, c = np.array([0.1, -0.2, 1.0]), np.array([-0.3, 0.05, -2.0]), np.array([0.2, 0.2, 0.5])
    zoh = lambda t: linear_model(mass, t, "zoh")
    # attitude L = 0.12 s: a for 0.02 s, b, c; thrust L_T = 0.07 s: b's until 0.02 s, c's after
    pred = LatencyPredictor(mass, 0.12, dt, thrust_latency_s=0.07)
    for u in (a, b):
        pred.predict(x0, u)
    want = step(zoh(0.05), step(zoh(0.05), step(zoh(0.02), x0, np.r_[a[:2], b[2]]),
                                np.r_[b[:2], c[2]]), c)
    np.testing.assert_allclose(pred.predict(x0, c), want, atol=1e-12)
    # L_T = L: every input replayed whole, the thrust with its roll and pitch
    whole = LatencyPredictor(mass, 0.12, dt, thrust_latency_s=0.12)
    for u in (a, b):
        whole.predict(x0, u)
    want = step(zoh(0.05), step(zoh(0.05), step(zoh(0.02), x0, a), b), c)
    np.testing.assert_allclose(whole.predict(x0, c), want, atol=1e-12)
    with pytest.raises(ValueError, match="latencies"):
        LatencyPredictor(mass, 0.1, dt, thrust_latency_s=-0.01)
