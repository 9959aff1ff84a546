"""Dryden turbulence: MIL-F-8785C formulas, and the statistics of a long seeded run.

The long run uses the wind process alone (no plant) at the physics step, 0.002 s.
"""

import math

import numpy as np
import pytest

from sitl_plant.dryden import DrydenTurbulence, mil_f_8785c_low_altitude
from sitl_plant.config import ConfigError

FT = 0.3048
DT_S = 0.002
HEIGHT_M = 5.0
W20_MPS = 15.0  # about MIL-F-8785C "moderate" (30 kt)


def test_low_altitude_scale_lengths_and_intensities():
    h_ft = 50.0
    i = mil_f_8785c_low_altitude(h_ft * FT, 10.0)
    assert i.length_w_m == pytest.approx(50.0 * FT)
    assert i.length_u_m == pytest.approx(50.0 / (0.177 + 0.000823 * 50.0) ** 1.2 * FT)
    assert i.length_v_m == i.length_u_m
    assert i.sigma_w_mps == pytest.approx(1.0)
    assert i.sigma_u_mps == pytest.approx(1.0 / (0.177 + 0.000823 * 50) ** 0.4)
    assert i.mean_speed_mps == pytest.approx(10.0 * math.log(50 / 0.15) / math.log(20 / 0.15))
    # At 20 ft the mean is W20 by definition; at 1000 ft the model becomes isotropic.
    assert mil_f_8785c_low_altitude(20 * FT, 7.0).mean_speed_mps == pytest.approx(7.0)
    top = mil_f_8785c_low_altitude(1000 * FT, 7.0)
    assert top.length_u_m == pytest.approx(1000 * FT) and top.length_w_m == pytest.approx(1000 * FT)
    assert top.sigma_u_mps == pytest.approx(top.sigma_w_mps)
    # Below 10 ft the 10 ft values hold.
    assert mil_f_8785c_low_altitude(0.0, 7.0) == mil_f_8785c_low_altitude(10 * FT, 7.0)


def test_horizontal_sigma_override_keeps_the_mil_ratio():
    i = mil_f_8785c_low_altitude(HEIGHT_M, 4.0, sigma_horizontal_mps=0.8)
    ref = mil_f_8785c_low_altitude(HEIGHT_M, 4.0)
    assert i.sigma_u_mps == i.sigma_v_mps == 0.8
    assert i.sigma_w_mps / i.sigma_u_mps == pytest.approx(ref.sigma_w_mps / ref.sigma_u_mps)


def test_bad_parameters_name_the_field():
    with pytest.raises(ConfigError, match="wind_speed_20ft_mps"):
        DrydenTurbulence(-1.0)
    with pytest.raises(ConfigError, match="direction_from_deg"):
        DrydenTurbulence(3.0, direction_from_deg=math.nan)
    with pytest.raises(ConfigError, match="airspeed_min_mps"):
        DrydenTurbulence(3.0, airspeed_min_mps=0.0)


def run(model, seconds, seed=2024, dt_s=DT_S, height_m=HEIGHT_M):
    proc = model.start(np.random.default_rng(seed), dt_s)
    n = int(round(seconds / dt_s))
    return np.array([proc.sample(k * dt_s, (0.0, 0.0, -height_m), height_m) for k in range(n)])


def autocorrelation(x: np.ndarray, max_lag: int) -> np.ndarray:
    x = x - x.mean()
    f = np.fft.rfft(x, 2 * len(x))
    acf = np.fft.irfft(f * np.conj(f))[:max_lag + 1]
    return acf / acf[0]


@pytest.fixture(scope="module")
def long_run():
    """2000 s of turbulence from the west (u = east, v = south... see below), mean excluded."""
    model = DrydenTurbulence(W20_MPS, direction_from_deg=270.0, include_mean_wind=False)
    return model, run(model, 2000.0)


def test_stationary_sigma_matches_the_model(long_run):
    model, wind = long_run
    i = model.intensity(HEIGHT_M)
    # Wind from the west: the air moves east, so u (along) is east, v (to its right) is south.
    east, north, down = wind[:, 1], wind[:, 0], wind[:, 2]
    assert east.std() == pytest.approx(i.sigma_u_mps, rel=0.10)
    assert north.std() == pytest.approx(i.sigma_v_mps, rel=0.10)
    assert down.std() == pytest.approx(i.sigma_w_mps, rel=0.10)
    for axis, sigma in ((east, i.sigma_u_mps), (north, i.sigma_v_mps), (down, i.sigma_w_mps)):
        assert abs(axis.mean()) < 0.15 * sigma


def test_autocorrelation_has_the_dryden_shape(long_run):
    model, wind = long_run
    i = model.intensity(HEIGHT_M)
    v = i.mean_speed_mps  # hovering: the airspeed in the filters is the mean wind speed
    t_u, t_v, t_w = i.length_u_m / v, i.length_v_m / v, i.length_w_m / v
    first = lambda tau, t: math.exp(-tau / t)  # noqa: E731
    second = lambda tau, t: (1 - tau / (2 * t)) * math.exp(-tau / t)  # noqa: E731
    # Long-lag estimates of the slow u and v (T ≈ 2.5 s) carry more sampling noise than w's.
    checks = [
        (wind[:, 1], t_u, first, (0.25, 0.5, 1.0), 0.05),
        (wind[:, 0], t_v, second, (0.25, 0.5, 1.0), 0.05),
        (wind[:, 2], t_w, second, (0.25, 0.5, 1.0, 2.0, 3.0), 0.03),
    ]
    for series, t, shape, lags, tol in checks:
        acf = autocorrelation(series, int(max(lags) * t / DT_S) + 1)
        for k in lags:
            assert acf[int(round(k * t / DT_S))] == pytest.approx(shape(k * t, t), abs=tol), (t, k)
    # The second-order form crosses zero at τ = 2T and goes negative, unlike a first-order one.
    acf_w = autocorrelation(wind[:, 2], int(4 * t_w / DT_S))
    assert acf_w[int(3 * t_w / DT_S)] < -0.03


def test_spectrum_of_w_rolls_off_like_the_forming_filter(long_run):
    model, wind = long_run
    i = model.intensity(HEIGHT_M)
    t_w = i.length_w_m / i.mean_speed_mps
    from scipy.signal import welch
    freq, psd = welch(wind[:, 2], fs=1 / DT_S, nperseg=2 ** 14)
    omega = 2 * np.pi * freq
    x = (t_w * omega) ** 2
    shape = (1 + 3 * x) / (1 + x) ** 2
    # Averaged over six log-spaced bands from 0.2/T to 10/T, one constant (the σ² scale)
    # explains the measured spectrum within ±10 %: the shape is the forming filter's.
    edges = np.geomspace(0.2 / t_w, 10 / t_w, 7)
    ratios = [np.mean(psd[(omega >= lo) & (omega < hi)] / shape[(omega >= lo) & (omega < hi)])
              for lo, hi in zip(edges[:-1], edges[1:])]
    assert max(ratios) / min(ratios) < 1.2
    # A first-order spectrum would fall off much faster at the top of the band.
    first_order = 1 / (1 + x)
    top = (omega >= edges[-2]) & (omega < edges[-1])
    assert np.mean(psd[top] / first_order[top]) > 1.5 * ratios[0]
    # One-sided PSD integrates to σ².
    assert np.trapezoid(psd, freq) == pytest.approx(i.sigma_w_mps ** 2, rel=0.1)


def test_statistics_do_not_depend_on_the_step():
    """Exact discretisation: the same model sampled at 0.01 s keeps its σ and correlation."""
    model = DrydenTurbulence(W20_MPS, direction_from_deg=0.0, include_mean_wind=False)
    wind = run(model, 1500.0, dt_s=0.01, seed=5)
    i = model.intensity(HEIGHT_M)
    assert wind[:, 2].std() == pytest.approx(i.sigma_w_mps, rel=0.1)
    assert wind[:, 0].std() == pytest.approx(i.sigma_u_mps, rel=0.1)  # from the north: u = south
    t_w = i.length_w_m / i.mean_speed_mps
    acf = autocorrelation(wind[:, 2], int(t_w / 0.01) + 2)
    lag = int(round(t_w / 0.01))
    tau = lag * 0.01
    assert acf[lag] == pytest.approx((1 - tau / (2 * t_w)) * math.exp(-tau / t_w), abs=0.06)


def test_mean_wind_and_direction():
    model = DrydenTurbulence(4.0, direction_from_deg=90.0)  # from the east: the air moves west
    wind = run(model, 200.0, height_m=6.096)  # 20 ft
    assert wind[:, 1].mean() == pytest.approx(-4.0, abs=0.4)
    assert abs(wind[:, 0].mean()) < 0.4


def test_reproducible_from_the_seed_and_different_across_seeds():
    model = DrydenTurbulence(5.0, direction_from_deg=200.0)
    a, b, c = run(model, 2.0, seed=1), run(model, 2.0, seed=1), run(model, 2.0, seed=2)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)


def test_height_changes_re_derive_the_filters():
    model = DrydenTurbulence(6.0)
    proc = model.start(np.random.default_rng(0), DT_S)
    low = [proc.sample(k * DT_S, (0, 0, -3.5), 3.5) for k in range(2000)]
    high = [proc.sample(k * DT_S, (0, 0, -100.0), 100.0) for k in range(2000, 4000)]
    # The mean along-wind speed follows the log profile with height.
    assert np.mean([w[0] for w in high]) < np.mean([w[0] for w in low]) - 0.5  # from north: −n
    assert all(math.isfinite(c) for w in high for c in w)
