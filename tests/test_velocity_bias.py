"""The velocity held to the rate of its own position (`companion.control.velocity_bias`)."""

import math

import numpy as np
import pytest

from companion.control.velocity_bias import VelocityBiasFilter, VelocityBiasParams


def _times(count: int, seed: int = 0) -> np.ndarray:
    """Sample times about 50 ms apart with +-15 ms of jitter, s."""
    rng = np.random.default_rng(seed)
    return np.cumsum(0.05 + rng.uniform(-0.015, 0.015, count))


def test_a_consistent_estimate_under_constant_acceleration_has_no_bias():
    f = VelocityBiasFilter(VelocityBiasParams(time_constant_s=1.0))
    p0, v0, a = np.array([1.0, -2.0, -3.0]), np.array([0.5, -1.0, 0.2]), np.array([2.0, -1.5, 0.7])
    for t in _times(200):
        v = v0 + a * t
        out = f.update(t, p0 + v0 * t + 0.5 * a * t * t, v)
        np.testing.assert_allclose(out, v, atol=1e-9)
    np.testing.assert_allclose(f.bias_mps, 0.0, atol=1e-9)


def test_a_constant_bias_is_learnt_at_the_time_constant():
    """Closed form: at a fixed step dt each update takes 1 - exp(-dt/T) of the remaining error,
    so after time t the estimate is b (1 - exp(-t/T))."""
    tc, dt, bias = 0.8, 0.05, np.array([0.0, -0.3, 0.2])
    f = VelocityBiasFilter(VelocityBiasParams(time_constant_s=tc))
    v_true = np.array([0.4, 0.0, -0.1])
    for k in range(41):
        t = k * dt
        out = f.update(t, v_true * t, v_true + bias)
    elapsed = 40 * dt
    np.testing.assert_allclose(f.bias_mps, bias * (1.0 - math.exp(-elapsed / tc)), atol=1e-12)
    for k in range(41, 400):
        t = k * dt
        out = f.update(t, v_true * t, v_true + bias)
    np.testing.assert_allclose(out, v_true, atol=1e-6)


def test_a_drifting_bias_on_a_swinging_vehicle_is_removed():
    """Motion at 0.5 Hz (above 1/T) with a bias that wanders over seconds, as measured on SIH:
    the corrected velocity is within 0.05 m/s of the truth once the filter has settled."""
    f = VelocityBiasFilter(VelocityBiasParams(time_constant_s=1.0))
    worst = 0.0
    for t in _times(600, seed=1):
        w = 2 * math.pi * 0.5
        pos = np.array([0.3 * math.sin(w * t), 0.2 * math.cos(w * t), 0.0])
        vel = np.array([0.3 * w * math.cos(w * t), -0.2 * w * math.sin(w * t), 0.0])
        bias = np.array([0.1, -0.3 + 0.1 * math.sin(0.2 * t), 0.2])
        out = f.update(t, pos, vel + bias)
        if t > 6.0:
            worst = max(worst, float(np.abs(out - vel).max()))
    assert worst < 0.05


def test_a_position_jump_is_skipped_as_an_estimator_reset():
    f = VelocityBiasFilter(VelocityBiasParams(time_constant_s=1.0))
    f.update(0.0, np.zeros(3), np.zeros(3))
    f.update(0.05, np.zeros(3), np.zeros(3))
    out = f.update(0.10, np.array([0.0, 1.0, 0.0]), np.zeros(3))  # 1 m in 50 ms: 20 m/s
    assert f.resets == 1
    np.testing.assert_array_equal(f.bias_mps, 0.0)
    np.testing.assert_array_equal(out, 0.0)
    f.update(0.15, np.array([0.0, 1.0, 0.0]), np.zeros(3))  # from the new position on, as before
    np.testing.assert_array_equal(f.bias_mps, 0.0)


def test_the_bias_removed_is_capped():
    params = VelocityBiasParams(time_constant_s=0.1, bias_max_mps=0.5)
    f = VelocityBiasFilter(params)
    for k in range(100):
        out = f.update(k * 0.05, np.zeros(3), np.array([1.2, 0.0, 0.0]))  # 1.2 m/s, standing
    assert f.bias_mps[0] == pytest.approx(0.5) and out[0] == pytest.approx(0.7)


def test_zero_time_constant_passes_the_velocity_through_and_a_bad_one_is_refused():
    f = VelocityBiasFilter(VelocityBiasParams(time_constant_s=0.0))
    for k in range(10):
        out = f.update(k * 0.05, np.zeros(3), np.array([0.3, 0.0, 0.0]))
    np.testing.assert_array_equal(out, [0.3, 0.0, 0.0])
    for bad in (-1.0, math.nan, math.inf):
        with pytest.raises(ValueError, match="time constant"):
            VelocityBiasFilter(VelocityBiasParams(time_constant_s=bad))
