"""Disturbance observer and target calculation."""

import numpy as np

from companion.control.model import linear_model, step
from companion.control.observer import DisturbanceObserver, TargetCalculator
from companion.control.tuning import Tuning


def run_observer(noise_pos_m, noise_vel_mps, seconds):
    t = Tuning()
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


def test_inputs_delayed_longer_than_a_period_are_no_disturbance():
    """A plant whose roll and pitch act 0.27 s and whose thrust acts 0.12 s after they are sent
    (5.4 and 2.4 control periods), integrated finely with each channel's delay, under a
    constant disturbance and an input that keeps changing: the observer told those delays
    recovers the disturbance exactly. Told nothing of them (the delay capped at one period, as
    it was) it does not: the inputs in flight read as wind."""
    import dataclasses
    dt, fine = 0.05, 1e-3
    d_true = np.array([0.1, -0.3, 0.2])
    delays = np.array([0.27, 0.27, 0.12])

    def sent(k):                                  # the input sent at the start of period k
        return np.array([0.05 * np.sin(0.7 * k), -0.04 * np.cos(0.45 * k), 0.3 * np.sin(0.3 * k)])

    def run(tuning) -> np.ndarray:
        obs = DisturbanceObserver(tuning)
        plant = linear_model(tuning.mass_kg, fine, "zoh")
        x, steps = np.zeros(6), int(round(dt / fine))
        for k in range(300):
            obs.update(x, sent(k - 1))            # the input of the period that just ended
            for i in range(steps):               # period k: each channel its own delayed input
                t = k * dt + (i + 0.5) * fine
                acting = np.array([sent(int(np.floor((t - delays[c]) / dt)))[c] for c in range(3)])
                x = step(plant, x, acting, d_true)
        return obs.disturbance_mps2

    told = dataclasses.replace(Tuning(), control_dt_s=dt, latency_s=0.27, thrust_latency_s=0.12)
    np.testing.assert_allclose(run(told), d_true, atol=2e-3)
    capped = dataclasses.replace(told, latency_s=dt, thrust_latency_s=dt)
    assert np.abs(run(capped) - d_true).max() > 0.05
