"""``sitl-plant --wind-scale K``: every magnitude of the wind of every scenario the plant loads
(``--scenario`` and SIM_WIND_SCEN's) times K, nothing else; SIM_WIND_* winds unscaled; bad
scales refused (exit 2); the scale in --help and in the ground-truth sidecar."""

from __future__ import annotations

import dataclasses
import math
import socket
import struct
import time
import tomllib
from importlib import resources

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from server_harness import PlantProcess, SessionDriver, read_truth, truth_meta
from sitl_plant import scenario as scenario_mod
from sitl_plant.cli import build_parser, main as plant_main
from sitl_plant.config import ConfigError
from sitl_plant.dryden import DrydenTurbulence
from sitl_plant.plant import Plant
from sitl_plant.scenario import list_scenarios, load_scenario, scenario_from_dict
from sitl_plant.server import ServerOptions, build_session
from sitl_plant.vehicle import load_vehicle
from sitl_plant.wind_scale import (KEPT_FIELDS, MAX_WIND_SCALE, SCALED_FIELDS, WindScaleError,
                                   scale_document)

VEHICLE = load_vehicle()
INT32 = mavlink.MAV_PARAM_TYPE_INT32
REAL32 = mavlink.MAV_PARAM_TYPE_REAL32


def bundled_document(name: str) -> dict:
    """A bundled scenario's TOML, parsed as the file it is."""
    return tomllib.loads(resources.files("sitl_plant").joinpath("scenarios", f"{name}.toml")
                         .read_text())


@pytest.mark.parametrize("scenario, field, base", [
    ("breeze", "velocity_ned_mps", [0.0, 3.0, 0.0]),
    ("paper-constant", "force_ned_n", [0.1, 0.1, -0.1]),
    ("paper-gust", "force_ned_n", [0.5, 0.5, -0.5]),
    ("paper-gaussian", "sigma_force_ned_n", [0.1, 0.1, 0.1]),
    ("dryden-moderate", "wind_speed_20ft_mps", 4.5),
])
def test_the_scale_multiplies_magnitudes_only(scenario, field, base):
    doc = bundled_document(scenario)
    scaled = scale_document(doc, 1.5)
    (wind,) = scaled["wind"]
    expected = [1.5 * v for v in base] if isinstance(base, list) else 1.5 * base
    assert wind[field] == pytest.approx(expected)
    for key, value in doc["wind"][0].items():  # times, directions, models untouched
        if key != field:
            assert wind[key] == value, key
    assert scaled["name"] == f"{scenario}-x1.5"
    assert scaled["description"].endswith("Wind scaled by 1.5 (--wind-scale).")


def test_what_cannot_be_scaled_is_refused_naming_it():
    with pytest.raises(WindScaleError, match="gust_speed_mps"):
        scale_document({"wind": [{"model": "constant", "gust_speed_mps": 3}]}, 2.0)
    with pytest.raises(WindScaleError, match="colour"):
        scale_document({"colour": "blue"}, 2.0)
    for bad in (-1.0, MAX_WIND_SCALE + 0.5, math.nan, math.inf, True, "2"):
        with pytest.raises(WindScaleError, match="--wind-scale"):
            scale_document(bundled_document("breeze"), bad)
    assert scale_document(bundled_document("calm"), 3.0)["wind"] == []
    assert scale_document(bundled_document("breeze"), MAX_WIND_SCALE)["wind"][0][
        "velocity_ned_mps"] == [0.0, 30.0, 0.0]


def test_every_field_a_scenario_takes_is_either_scaled_or_kept():
    """A field the scenario parser learns must be classified here too, or this fails (so a new
    magnitude is never silently left unscaled)."""
    taken = {"model", "acts_as"}
    for _, keys, scalars in scenario_mod._SIGNAL_MODELS.values():
        taken |= set(keys) | set(scalars)
    taken |= {f.name for f in dataclasses.fields(DrydenTurbulence)}
    assert SCALED_FIELDS | KEPT_FIELDS == taken
    assert not SCALED_FIELDS & KEPT_FIELDS


def test_loaded_scenarios_carry_the_scaled_wind():
    assert load_scenario("breeze", wind_scale=2.0).wind[0].model.value_ned == (0.0, 6.0, 0.0)
    gust = load_scenario("paper-gust", wind_scale=0.5).wind[0].model
    assert (gust.start_s, gust.end_s, gust.value_ned) == (2.5, 3.0, (0.25, 0.25, -0.25))
    assert load_scenario("breeze", wind_scale=0.0).wind[0].model.value_ned == (0.0, 0.0, 0.0)
    for name in list_scenarios():                       # scale 1: exactly the scenario
        assert load_scenario(name, wind_scale=1.0) == load_scenario(name)
        assert load_scenario(name, wind_scale=2.0).name == f"{name}-x2"
    # Dryden at scale k: MIL-F-8785C's model at k times the wind, every intensity k times
    one = load_scenario("dryden-light").wind[0].model
    three = load_scenario("dryden-light", wind_scale=3.0).wind[0].model
    for height_m in (1.0, 3.0, 10.0):
        a, b = one.intensity(height_m), three.intensity(height_m)
        for key in ("sigma_u_mps", "sigma_v_mps", "sigma_w_mps", "mean_speed_mps"):
            assert getattr(b, key) == pytest.approx(3.0 * getattr(a, key), rel=1e-12), key
        assert b.length_u_m == a.length_u_m and b.length_w_m == a.length_w_m
    with pytest.raises(ConfigError, match="wind scale"):
        load_scenario("breeze", wind_scale=-1.0)


def test_a_file_is_checked_as_written_then_scaled(tmp_path):
    path = tmp_path / "mine.toml"
    path.write_text('[[wind]]\nmodel = "gaussian"\nsigma_velocity_ned_mps = [0.3, 0.3, 0.1]\n'
                    'mean_velocity_ned_mps = [1.0, 0.0, 0.0]\ncorrelation_time_s = 2.0\n'
                    '[[wind]]\nmodel = "dryden"\nwind_speed_20ft_mps = 2.0\n'
                    'sigma_horizontal_mps = 0.4\ndirection_from_deg = 90.0\n')
    gauss, dryden = load_scenario(str(path), wind_scale=2.0).wind
    assert gauss.model.sigma_ned == pytest.approx((0.6, 0.6, 0.2))
    assert gauss.model.mean_ned == pytest.approx((2.0, 0.0, 0.0))
    assert gauss.model.correlation_time_s == 2.0
    assert (dryden.model.wind_speed_20ft_mps, dryden.model.sigma_horizontal_mps,
            dryden.model.direction_from_deg) == (4.0, 0.8, 90.0)
    assert load_scenario(str(path), wind_scale=2.0).name == "mine-x2"
    # a bad field is named in the scenario's own terms, scale or not
    with pytest.raises(ConfigError, match="wind\\[0\\].speed_mps: unknown field"):
        scenario_from_dict({"wind": [{"model": "constant", "speed_mps": 1}]}, wind_scale=2.0)


def test_a_seeded_gaussian_wind_is_the_same_draws_times_the_scale():
    def forces(scale):
        plant = Plant(VEHICLE, load_scenario("paper-gaussian", wind_scale=scale), seed=3)
        return np.array([t.wind_force_ned_n for t in plant.advance(2.0)])

    one, scaled = forces(1.0), forces(2.5)
    assert np.abs(one).max() > 0.05
    np.testing.assert_allclose(scaled, 2.5 * one, rtol=1e-12, atol=1e-15)


def _int_as_float(value: int) -> float:
    return struct.unpack("<f", struct.pack("<i", value))[0]


def _set(d: SessionDriver, name: str, wire_value: float, param_type: int) -> None:
    d.deliver(mavlink.MAVLink_param_set_message(1, 1, name.encode(), wire_value, param_type))


def test_the_session_scales_sim_wind_scen_scenarios_but_not_sim_wind_values():
    session = build_session(ServerOptions(scenario="breeze", wind_scale=2.0))
    d = SessionDriver(session)
    d.gcs_heartbeat()
    d.run_until(0.1)
    _, air = session.plant.wind_now
    assert air[1] == pytest.approx(6.0)                       # --scenario: scaled
    _set(d, "SIM_WIND_SCEN", _int_as_float(session.scenario_names.index("paper-constant")),
         INT32)
    d.run_until(0.2)
    force, air = session.plant.wind_now
    np.testing.assert_allclose(force, (0.2, 0.2, -0.2))        # switched in: scaled too
    assert any(m.text == "Wind scenario: paper-constant" for m in d.messages("STATUSTEXT"))
    _set(d, "SIM_WIND_DIR", 270.0, REAL32)
    _set(d, "SIM_WIND_SPD", 3.0, REAL32)
    d.run_until(0.3)
    _, air = session.plant.wind_now
    assert air[1] == pytest.approx(3.0, abs=1e-9)             # a value, not a scenario
    # a scenario given as a boot parameter is loaded by the same (scaled) loader
    boot = build_session(ServerOptions(wind_scale=3.0, params=(("SIM_WIND_SCEN", str(
        session.scenario_names.index("breeze"))),)))
    SessionDriver(boot).run_until(0.1)
    assert boot.plant.wind_now[1][1] == pytest.approx(9.0)


@pytest.mark.parametrize("value", ["11", "-0.5", "nan", "inf"])
def test_bad_scales_exit_2_naming_the_option(value, capsys):
    assert plant_main(["--wind-scale", value, "--offboard-local-port", "0",
                       "--gcs-local-port", "0"]) == 2
    err = capsys.readouterr().err
    assert "sitl-plant: error: --wind-scale" in err and "0..10" in err


def test_a_scale_that_is_not_a_number_exits_2(capsys):
    with pytest.raises(SystemExit) as info:
        plant_main(["--wind-scale", "strong"])
    assert info.value.code == 2 and "--wind-scale" in capsys.readouterr().err


def test_help_says_what_is_scaled_and_what_is_not():
    text = " ".join(build_parser().format_help().split())
    assert "--wind-scale K" in text and "SIM_WIND_SCEN" in text
    assert "SIM_WIND_* parameters are values, not scaled" in text


def test_the_plant_records_the_scale_and_flies_the_scaled_wind(tmp_path):
    log = tmp_path / "truth.csv"
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as a, \
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as b:
        a.bind(("127.0.0.1", 0))
        b.bind(("127.0.0.1", 0))
        with PlantProcess("--scenario", "breeze", "--wind-scale", "1.5", "--log-rate-hz", "50",
                          offboard_remote_port=a.getsockname()[1],
                          gcs_remote_port=b.getsockname()[1], log_path=log) as proc:
            time.sleep(0.5)
            assert proc.stop() == 0
    meta = truth_meta(log)
    assert meta["wind_scale"] == "1.5" and meta["scenario"] == "breeze"
    truth = read_truth(log)
    assert len(truth["t_s"]) > 5
    np.testing.assert_allclose(truth["wind_vel_e_mps"], 4.5)
