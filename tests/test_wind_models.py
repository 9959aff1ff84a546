"""Signal wind models, scenario files and the ArduPilot-style wind builder."""

import math

import numpy as np
import pytest

from sitl_plant.dryden import DrydenTurbulence
from sitl_plant.scenario import (Scenario, list_scenarios, load_scenario, scenario_from_dict,
                                 wind_from_params)
from sitl_plant.config import ConfigError
from sitl_plant.wind import ConstantWind, GaussianWind, SquareGust, WindComponent, wind_from_direction

DT_S = 0.002
HERE = (0.0, 0.0, -5.0)


def samples(model, seconds, seed=0, dt_s=DT_S):
    proc = model.start(np.random.default_rng(seed), dt_s)
    return np.array([proc.sample(k * dt_s, HERE, 5.0) for k in range(int(round(seconds / dt_s)))])


def test_constant_is_constant():
    np.testing.assert_array_equal(samples(ConstantWind((0.1, -0.2, 0.3)), 1.0),
                                  np.tile((0.1, -0.2, 0.3), (500, 1)))


def test_square_gust_is_on_from_start_to_end_only():
    gust = SquareGust(2.5, 3.0, (0.5, 0.0, -0.5))
    wind = samples(gust, 4.0)
    t = np.arange(len(wind)) * DT_S
    on = np.abs(wind[:, 0]) > 0
    assert t[on][0] == pytest.approx(2.5) and t[on][-1] == pytest.approx(2.998)
    assert on.sum() == 250
    np.testing.assert_array_equal(wind[on][0], (0.5, 0.0, -0.5))
    with pytest.raises(ConfigError, match="end_s"):
        SquareGust(3.0, 2.5, (1.0, 0.0, 0.0))


def test_white_gaussian_has_its_sigma_mean_and_hold_period():
    model = GaussianWind(sigma_ned=(0.1, 0.2, 0.0), mean_ned=(0.0, 1.0, 0.0), sample_period_s=0.1)
    wind = samples(model, 400.0)
    assert wind[:, 0].std() == pytest.approx(0.1, rel=0.05)
    assert wind[:, 1].std() == pytest.approx(0.2, rel=0.05)
    assert wind[:, 1].mean() == pytest.approx(1.0, abs=0.01)
    assert np.all(wind[:, 2] == 0.0)
    # held for 50 physics steps, then a fresh, independent draw
    blocks = wind[:, 0].reshape(-1, 50)
    assert np.all(blocks == blocks[:, :1])
    lag1 = np.corrcoef(blocks[:-1, 0], blocks[1:, 0])[0, 1]
    assert abs(lag1) < 0.05


def test_gauss_markov_has_its_sigma_and_exponential_correlation():
    model = GaussianWind(sigma_ned=(0.3, 0.3, 0.3), correlation_time_s=0.5)
    wind = samples(model, 600.0, seed=3)
    assert wind.std(axis=0) == pytest.approx([0.3] * 3, rel=0.05)
    x = wind[:, 0] - wind[:, 0].mean()
    for lag_s in (0.25, 0.5, 1.0):
        k = int(lag_s / DT_S)
        r = np.dot(x[:-k], x[k:]) / np.dot(x, x)
        assert r == pytest.approx(math.exp(-lag_s / 0.5), abs=0.04)


def test_stochastic_models_are_reproducible_from_the_seed():
    for model in (GaussianWind((0.1, 0.1, 0.1), sample_period_s=0.1),
                  GaussianWind((0.1, 0.1, 0.1), correlation_time_s=1.0),
                  DrydenTurbulence(5.0)):
        a, b, c = samples(model, 1.0, seed=9), samples(model, 1.0, seed=9), samples(model, 1.0, 10)
        np.testing.assert_array_equal(a, b)
        assert not np.array_equal(a, c)


def test_bad_gaussian_parameters_name_the_field():
    with pytest.raises(ConfigError, match=r"sigma_ned\[y\]"):
        GaussianWind((0.1, -0.1, 0.1))
    with pytest.raises(ConfigError, match="correlation_time_s"):
        GaussianWind((0.1, 0.1, 0.1), correlation_time_s=math.nan)


def test_wind_direction_is_where_it_comes_from():
    n, e, d = wind_from_direction(4.0, 0.0)  # from the north: air moves south
    assert (n, e, d) == pytest.approx((-4.0, 0.0, 0.0))
    n, e, d = wind_from_direction(4.0, 270.0)  # from the west: air moves east
    assert (n, e, d) == pytest.approx((0.0, 4.0, 0.0), abs=1e-12)


def test_wind_from_params_builds_steady_gust_and_turbulence():
    scenario = wind_from_params(3.0, 90.0, 0.5, gust_mps=2.0, gust_start_s=1.0, gust_end_s=2.0)
    assert isinstance(scenario, Scenario)
    steady, gust, turbulence = scenario.wind
    assert steady.acts_as == gust.acts_as == turbulence.acts_as == "velocity"
    assert steady.model.value_ned == pytest.approx((0.0, -3.0, 0.0), abs=1e-12)
    assert gust.model == SquareGust(1.0, 2.0, gust.model.value_ned)
    assert gust.model.value_ned == pytest.approx((0.0, -2.0, 0.0), abs=1e-12)
    assert isinstance(turbulence.model, DrydenTurbulence)
    assert turbulence.model.sigma_horizontal_mps == 0.5 and not turbulence.model.include_mean_wind
    assert wind_from_params(0.0, 0.0, 0.0).wind == ()
    as_force = wind_from_params(0.2, 0.0, acts_as="force")
    assert as_force.wind[0].acts_as == "force"
    with pytest.raises(ConfigError, match="SIM_WIND_SPD"):
        wind_from_params(-1.0, 0.0, 0.0)
    with pytest.raises(ConfigError, match="end_s"):
        wind_from_params(1.0, 0.0, 0.0, gust_mps=1.0, gust_start_s=2.0, gust_end_s=1.0)


def test_bundled_scenarios_all_load():
    names = list_scenarios()
    assert set(names) >= {"calm", "paper-constant", "paper-gust", "paper-gaussian", "breeze",
                          "dryden-light", "dryden-moderate"}
    for name in names:
        scenario = load_scenario(name)
        assert scenario.name == name and scenario.description


def test_paper_scenarios_are_what_the_paper_says():
    constant = load_scenario("paper-constant").wind[0]
    assert constant == WindComponent(ConstantWind((0.1, 0.1, -0.1)), "force")
    gust = load_scenario("paper-gust").wind[0]
    assert gust == WindComponent(SquareGust(2.5, 3.0, (0.5, 0.5, -0.5)), "force")
    gaussian = load_scenario("paper-gaussian").wind[0]
    assert gaussian.acts_as == "force" and gaussian.model.mean_ned == (0.0, 0.0, 0.0)
    breeze = load_scenario("breeze").wind[0]
    assert breeze.acts_as == "velocity"
    assert math.hypot(*breeze.model.value_ned) == pytest.approx(3.0)
    for name in ("dryden-light", "dryden-moderate"):
        (dryden,) = load_scenario(name).wind
        assert dryden.acts_as == "velocity" and dryden.model.include_mean_wind
    assert load_scenario("calm").wind == ()


def test_scenario_files_and_their_errors(tmp_path):
    path = tmp_path / "mine.toml"
    path.write_text('[[wind]]\nmodel = "constant"\nvelocity_ned_mps = [1, 2, 0]\n'
                    '[[wind]]\nmodel = "dryden"\nacts_as = "force"\nwind_speed_20ft_mps = 2.0\n')
    scenario = load_scenario(str(path))
    assert scenario.name == "mine" and len(scenario.wind) == 2
    assert scenario.wind[1].acts_as == "force"

    def error(table):
        with pytest.raises(ConfigError) as info:
            scenario_from_dict(table)
        return str(info.value)

    assert "wind[0].speed_mps: unknown field" in error(
        {"wind": [{"model": "constant", "speed_mps": 1}]})
    assert "wind[0].model: unknown wind model 'tornado'" in error({"wind": [{"model": "tornado"}]})
    assert "mixes force" in error(
        {"wind": [{"model": "gaussian", "sigma_force_ned_n": [1, 1, 1],
                   "mean_velocity_ned_mps": [0, 0, 0]}]})
    assert "wind[0].value_ned" in error({"wind": [{"model": "constant", "force_ned_n": [1, 2]}]})
    assert "wind[1].gust_mps: unknown field" in error(
        {"wind": [{"model": "constant", "force_ned_n": [0, 0, 0]},
                  {"model": "dryden", "wind_speed_20ft_mps": 1, "gust_mps": 2}]})
    assert "wind[0].acts_as" in error(
        {"wind": [{"model": "dryden", "wind_speed_20ft_mps": 1, "acts_as": "push"}]})
    assert "colour: unknown field" in error({"colour": "blue"})
    assert "give the vector" in error({"wind": [{"model": "constant"}]})
    assert "missing field(s) start_s, end_s" in error(
        {"wind": [{"model": "square-gust", "force_ned_n": [1, 0, 0]}]})
    with pytest.raises(ConfigError, match="neither a bundled scenario"):
        load_scenario("hurricane")
    path.write_text("[[wind]\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_scenario(str(path))
