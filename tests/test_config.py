"""The app config: defaults, tables, CLI overrides, and errors that name the field."""

import pytest

from companion.flight.config import ConfigError, load_config, with_overrides


def test_bundled_default_config():
    c = load_config()
    assert c.controller == "mpc"
    assert c.link.connect_url == "udpin://127.0.0.1:14540"
    assert c.safety.setpoint_timeout_s == 0.5 and c.safety.telemetry_timeout_s == 1.0
    assert c.flight.offboard_warmup_s > 1.0
    assert c.tuning.control_dt_s == pytest.approx(0.05)


def test_controller_tables_reach_the_tuning(tmp_path):
    p = tmp_path / "app.toml"
    p.write_text('[controller]\nname = "pid"\n[controller.mpc]\nhorizon_steps = 7\n'
                 '[geofence]\nnorth_m = [-3.0, 4.0]\n')
    c = load_config(p)
    assert c.controller == "pid" and c.tuning.horizon_steps == 7
    assert c.geofence.north_m == (-3.0, 4.0)
    assert c.geofence.contains((3.9, 0, -1)) and not c.geofence.contains((4.1, 0, -1))


def test_cli_overrides():
    c = with_overrides(load_config(), controller="lqr", horizon_steps=12, rate_hz=100.0,
                       connect_url="udpin://127.0.0.1:15000", clock="wall", abort_action="land")
    assert c.controller == "lqr" and c.tuning.horizon_steps == 12
    assert c.tuning.control_dt_s == pytest.approx(0.01)
    # the default 20 ms budget would let a solve run twice the 10 ms period: capped at 40 %
    assert c.tuning.time_budget_s == pytest.approx(0.004)
    assert with_overrides(load_config(), rate_hz=10.0).tuning.time_budget_s == pytest.approx(0.02)
    assert c.link.connect_url.endswith(":15000") and c.flight.clock == "wall"
    assert c.safety.abort_action == "land"
    with pytest.raises(ConfigError, match="--rate-hz"):
        with_overrides(load_config(), rate_hz=0.0)
    with pytest.raises(ConfigError, match="horizon_steps"):
        with_overrides(load_config(), horizon_steps=0)


@pytest.mark.parametrize("body, message", [
    ("[flight]\ntakeoff_speed_mps = -1.0\n", "flight.takeoff_speed_mps: must be > 0"),
    ("[flight]\noffboard_warmup_s = 0.5\n", "flight.offboard_warmup_s: must be > 1 s"),
    ("[flight]\nclock = 'sundial'\n", "flight.clock: expected one of"),
    ("[safety]\nsetpoint_timeout = 0.5\n", "safety: unknown field(s) ['setpoint_timeout']"),
    ("[safety]\nabort_action = 'rtl'\n", "safety.abort_action"),
    ("[safety]\nsetpoint_timeout_s = 'soon'\n", "safety.setpoint_timeout_s: expected a number"),
    ("[geofence]\ndown_m = [1.0, -30.0]\n", "geofence.down_m: min must be < max"),
    ("[geofence]\nnorth_m = [1.0, 30.0]\n", "geofence: the box must contain the takeoff point"),
    ("[link]\nconnect_url = 'bogus:14540'\n", "link.connect_url: unknown scheme"),
    ("[link]\nvelocity_bias_time_constant_s = -1.0\n", "link.velocity_bias_time_constant_s: must be within"),
    ("[link]\nvelocity_bias_time_constant_s = nan\n", "link.velocity_bias_time_constant_s: must be finite"),
    ("[controller]\nname = 'bangbang'\n", "controller.name: expected one of"),
    ("[controller.mpc]\nhorizon_steps = 0\n", "controller.mpc.horizon_steps"),
    ("[controller.mpc]\nhorizon = 5\n", "controller.mpc.horizon: unknown field"),
    ("[wind]\nspeed = 3\n", "unknown table(s) ['wind']"),
    ("[flight\n", "not valid TOML"),
])
def test_bad_config_names_the_field(tmp_path, body, message):
    p = tmp_path / "bad.toml"
    p.write_text(body)
    with pytest.raises(ConfigError) as e:
        load_config(p)
    assert "bad.toml" in str(e.value) and message in str(e.value)


@pytest.mark.parametrize("url, message", [
    ("udpin://localhost:14540", "use udpin://127.0.0.1:14540"),
    ("udpin://my-drone:14540", "numeric address"),
    ("udpin://127.0.0.1", "ADDRESS:PORT"),
    ("udpin://127.0.0.1:70000", "1..65535"),
])
def test_a_connect_url_mavsdk_cannot_use_is_refused_before_connecting(url, message):
    from companion.flight.config import ConfigError, load_config, with_overrides
    with pytest.raises(ConfigError, match=message):
        with_overrides(load_config(), connect_url=url)


def test_numeric_and_serial_urls_are_taken():
    from companion.flight.config import load_config, with_overrides
    for url in ("udpin://127.0.0.1:14540", "udpin://0.0.0.0:14540", "udp://:14540",
                "tcpout://192.168.1.5:5760", "serial:///dev/ttyACM0:57600"):
        assert with_overrides(load_config(), connect_url=url).link.connect_url == url


def test_the_cli_offers_every_controller_the_config_knows():
    from companion.cli import CONTROLLER_CHOICES
    from companion.flight.config import CONTROLLER_NAMES
    assert set(CONTROLLER_CHOICES) == set(CONTROLLER_NAMES)


def test_version_of_both_commands():
    import subprocess
    import sys
    for module in ("companion", "sitl_plant"):
        out = subprocess.run([sys.executable, "-m", module, "--version"], capture_output=True,
                             text=True, timeout=60)
        assert out.returncode == 0 and out.stdout.split()[1][0].isdigit(), out
