"""Disturbance observer and target calculation."""

import numpy as np

from companion.model import linear_model, step
from companion.observer import DisturbanceObserver, TargetCalculator
from companion.tuning import Tuning


def run_observer(noise_pos_m, noise_vel_mps, seconds):
    t = Tuning(drag_n_per_mps=0.0)  # the plant: the drag-free linear model
    obs = DisturbanceObserver(t)
    plant = linear_model(t.mass_kg, t.control_dt_s, "zoh")
    d_true = np.array([0.1, -0.3, 0.2])
    x, u = np.zeros(6), np.array([0.01, -0.02, 0.1])
    rng = np.random.default_rng(0)
    estimates = []
    for _ in range(int(seconds / t.control_dt_s)):
        noise = np.concatenate([rng.normal(0, noise_pos_m, 3), rng.normal(0, noise_vel_mps, 3)])
        obs.update(x + noise, u)
        estimates.append(obs.disturbance_mps2)
        x = step(plant, x, u, d_true)
    return np.array(estimates), d_true


def test_constant_disturbance_is_estimated_exactly_without_noise():
    estimates, d_true = run_observer(0.0, 0.0, 10.0)
    np.testing.assert_allclose(estimates[-1], d_true, atol=1e-4)
    assert np.abs(estimates[5] - d_true).max() > 1e-3  # it does take time: not a copy of the truth


def test_constant_disturbance_is_estimated_under_measurement_noise():
    estimates, d_true = run_observer(0.02, 0.05, 10.0)
    np.testing.assert_allclose(estimates[-40:].mean(axis=0), d_true, atol=0.03)


def test_observer_reset_forgets():
    t = Tuning()
    obs = DisturbanceObserver(t)
    obs.update(np.zeros(6), np.zeros(3))
    obs.update(np.array([0, 0, 0, 1.0, 0, 0]), np.zeros(3))
    assert np.abs(obs.disturbance_mps2).max() > 0
    obs.reset()
    assert np.all(obs.disturbance_mps2 == 0)


def test_target_cancels_the_disturbance_and_holds_the_reference():
    t = Tuning()
    model = linear_model(t.mass_kg, t.ts_s)
    calc = TargetCalculator(model)
    d = np.array([0.2, -0.1, 0.3])
    ref = np.array([[1.0, 2.0, -3.0, 0, 0, 0]])
    x_s, u_s = calc.targets(ref, d)
    np.testing.assert_allclose(x_s[0], ref[0], atol=1e-12)
    np.testing.assert_allclose(model.a @ x_s[0] + model.b @ u_s[0] + model.bd @ d, x_s[0], atol=1e-12)
    g = 9.80665
    np.testing.assert_allclose(u_s[0], [0.1 / g, 0.2 / g, 0.3 * t.mass_kg], atol=1e-12)  # roll, pitch, dc


def test_with_the_airframe_drag_modelled_the_estimate_is_the_wind_not_the_drag_of_motion():
    """A plant with 1 N/(m/s) of drag flown at a steady 1.5 m/s: an observer that knows the
    drag estimates the 0.2 m/s^2 wind; one that does not reads the drag of the motion as wind."""
    def estimate(drag_known: float) -> np.ndarray:
        t = Tuning(drag_n_per_mps=drag_known)
        plant = linear_model(t.mass_kg, t.control_dt_s, "zoh", drag_n_per_mps=1.0)
        obs = DisturbanceObserver(t)
        d_true = np.array([0.2, 0.0, 0.0])
        u = np.array([0.0, -1.5 / 9.80665, 0.0])    # nose down: balances 1.5 N of drag at 1.5 m/s
        x = np.array([0.0, 0.0, -2.0, 1.5 + 0.2, 0.0, 0.0])   # the steady speed with the wind
        for _ in range(int(20.0 / t.control_dt_s)):
            obs.update(x, u)
            x = step(plant, x, u, d_true)
        assert abs(x[3] - 1.7) < 1e-6                  # steady: 1.5 m/s from the tilt, 0.2 wind
        return obs.disturbance_mps2

    np.testing.assert_allclose(estimate(1.0), [0.2, 0.0, 0.0], atol=1e-4)
    np.testing.assert_allclose(estimate(0.0), [0.2 - 1.7, 0.0, 0.0], atol=1e-3)
