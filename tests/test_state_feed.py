"""The state handed to the controller when telemetry starves (`companion.link.state_feed`)."""

import numpy as np

from companion.control.model import linear_model, step
from companion.control.observer import DisturbanceObserver
from companion.link.state_feed import StateFeed
from companion.control.tuning import Tuning
from companion.control.velocity_bias import VelocityBiasParams


def test_a_fresh_sample_is_passed_through_and_a_repeated_one_is_carried():
    feed = StateFeed(mass_kg=1.0, velocity_bias=VelocityBiasParams(time_constant_s=0.0))
    sample, x = object(), np.array([0.0, 0.0, -2.0, 1.0, 0.0, 0.0])
    u = np.array([0.0, -0.1, 0.5])  # pitch nose-down: accelerates north
    d = np.array([0.0, 0.2, 0.0])
    np.testing.assert_array_equal(feed.state(sample, x, 10.0, u, d, 10.0), x)
    carried = feed.state(sample, x, 10.1, u, d, 10.0)
    np.testing.assert_allclose(carried, step(linear_model(1.0, 0.1, "zoh"), x, u, d))
    assert carried[0] > 0.1 and carried[3] > 1.0 and carried[4] > 0.0 and feed.carried == 1
    # a second missed sample continues from the carried state, not from the old measurement
    again = feed.state(sample, x, 10.2, u, d, 10.0)
    np.testing.assert_allclose(again, step(linear_model(1.0, 0.1, "zoh"), carried, u, d))
    fresh, x_new = object(), x + 0.3
    np.testing.assert_array_equal(feed.state(fresh, x_new, 10.3, u, d, 10.3), x_new)
    feed.reset()
    np.testing.assert_array_equal(feed.state(fresh, x_new, 10.4, u, d, 10.3), x_new)


def _peak_disturbance_error(use_feed: bool) -> float:
    """A 10 Hz observer on the exact plant moving at 1 m/s under a steady input, with telemetry
    that misses three samples in a row: the peak error of its disturbance estimate (m/s^2)."""
    tuning = Tuning(control_dt_s=0.1)
    plant = linear_model(tuning.mass_kg, tuning.control_dt_s, "zoh")
    observer, feed = DisturbanceObserver(tuning), StateFeed(tuning.mass_kg)
    d_true = np.array([0.1, 0.1, -0.1])
    u = np.array([0.05, -0.05, 0.1])
    x = np.array([0.0, 0.0, -2.0, 1.0, 1.0, -0.5])
    sample, sample_x, sample_t = object(), x, 0.0
    peak = 0.0
    for k in range(80):
        if not 40 <= k < 43:  # samples 40..42 never arrive: the last one stays the latest
            sample, sample_x, sample_t = object(), x, k * 0.1
        fed = feed.state(sample, sample_x, k * 0.1, u, observer.disturbance_mps2, sample_t) \
            if use_feed else sample_x
        observer.update(fed, u)
        if k >= 30:  # converged by then
            peak = max(peak, float(np.abs(observer.disturbance_mps2 - d_true).max()))
        x = step(plant, x, u, d_true)
    return peak


def test_missed_samples_do_not_read_as_a_gust():
    assert _peak_disturbance_error(use_feed=False) > 0.3   # the repeated sample: a sudden stop
    assert _peak_disturbance_error(use_feed=True) < 0.001
