"""Parameter protocol of the PX4 session: names, indices, types, INT32 bytewise, wind params."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from server_harness import SessionDriver, make_session
from sitl_plant.params import ParamError, ParamSpec, ParamStore, decode_wire_value, encode_wire_value

REAL32 = mavlink.MAV_PARAM_TYPE_REAL32
INT32 = mavlink.MAV_PARAM_TYPE_INT32


def _int_as_float(value: int) -> float:
    return struct.unpack("<f", struct.pack("<i", value))[0]


def _read(d: SessionDriver, name: str = "", index: int = -1, target_system: int = 1) -> list:
    mark = len(d.sent)
    d.deliver(mavlink.MAVLink_param_request_read_message(
        target_system, 1, name.encode(), index))
    return [m for _, _, m in d.sent[mark:] if m.get_type() == "PARAM_VALUE"]


def _set(d: SessionDriver, name: str, wire_value: float, param_type: int) -> list:
    mark = len(d.sent)
    d.deliver(mavlink.MAVLink_param_set_message(1, 1, name.encode(), wire_value, param_type))
    return [(lk, m) for _, lk, m in d.sent[mark:] if m.get_type() == "PARAM_VALUE"]


def test_read_by_name_gives_px4_values_and_types():
    d = SessionDriver(make_session())
    (hover,) = _read(d, "MPC_THR_HOVER")
    assert hover.param_type == REAL32
    assert hover.param_value == pytest.approx(1.0 * 9.80665 / 20.0, abs=1e-6)
    (loss,) = _read(d, "COM_OF_LOSS_T")
    assert loss.param_value == pytest.approx(1.0)
    (action,) = _read(d, "COM_OBL_RC_ACT")
    assert action.param_type == INT32 and action.param_value == _int_as_float(0)
    (sysid,) = _read(d, "MAV_SYS_ID")
    assert struct.unpack("<i", struct.pack("<f", sysid.param_value))[0] == 1  # bytewise, not 1.0


def test_unknown_name_gets_no_reply_and_index_reads_work():
    d = SessionDriver(make_session())
    assert _read(d, "NO_SUCH_PARAM") == []
    (first,) = _read(d, index=0)
    (again,) = _read(d, first.param_id)
    assert first.param_index == again.param_index == 0 and first.param_id == again.param_id
    assert _read(d, index=first.param_count) == []
    assert _read(d, "MPC_THR_HOVER", target_system=7) == []  # another vehicle's


def test_request_list_sends_every_parameter_once_in_index_order():
    d = SessionDriver(make_session())
    d.deliver(mavlink.MAVLink_param_request_list_message(1, 1))
    d.run_until(d.now + 1.0)
    values = d.messages("PARAM_VALUE")
    count = values[0].param_count
    assert [v.param_index for v in values] == list(range(count))
    names = [v.param_id for v in values]
    assert names == sorted(names) and len(set(names)) == count
    assert {"MPC_THR_HOVER", "COM_OF_LOSS_T", "COM_OBL_RC_ACT", "COM_RC_IN_MODE", "MAV_SYS_ID",
            "SIH_MASS", "SIM_WIND_SPD", "SIM_WIND_DIR", "SIM_WIND_TURB", "SIM_WIND_SCEN"} <= set(names)


def test_int32_set_is_bytewise_and_announced_on_every_link():
    d = SessionDriver(make_session())
    replies = _set(d, "COM_OBL_RC_ACT", _int_as_float(4), INT32)
    assert {lk for lk, _ in replies} == {"offboard", "gcs"}
    assert all(m.param_value == _int_as_float(4) for _, m in replies)
    assert d.session.params.get("COM_OBL_RC_ACT") == 4


def test_out_of_range_and_read_only_sets_are_refused_with_the_old_value():
    d = SessionDriver(make_session())
    d.gcs_heartbeat()
    replies = _set(d, "COM_OBL_RC_ACT", _int_as_float(9), INT32)
    assert [m.param_value for _, m in replies] == [_int_as_float(0)]
    replies = _set(d, "SIH_MASS", 3.0, REAL32)
    assert [m.param_value for _, m in replies] == [pytest.approx(1.0)]
    replies = _set(d, "COM_OF_LOSS_T", math.nan, REAL32)
    assert [m.param_value for _, m in replies] == [pytest.approx(1.0)]
    texts = [m.text for m in d.messages("STATUSTEXT", link="gcs")]
    assert sum("Parameter rejected" in t for t in texts) == 3


def test_sim_wind_spd_changes_the_wind_at_once():
    d = SessionDriver(make_session())
    d.run_until(0.5)
    _set(d, "SIM_WIND_DIR", 90.0, REAL32)  # from the east
    _set(d, "SIM_WIND_SPD", 4.0, REAL32)
    d.run_until(0.52)
    _, air = d.session.plant.wind_now
    assert air[1] == pytest.approx(-4.0, abs=1e-9) and abs(air[0]) < 1e-9  # air moves west
    _set(d, "SIM_WIND_ACTS", _int_as_float(1), INT32)  # now a force of 4 N
    d.run_until(0.54)
    force, air = d.session.plant.wind_now
    assert force[1] == pytest.approx(-4.0, abs=1e-9) and abs(air[1]) < 1e-9


def test_scenario_parameter_loads_a_bundled_scenario():
    d = SessionDriver(make_session())
    names = d.session.scenario_names
    index = names.index("breeze")
    _set(d, "SIM_WIND_SCEN", _int_as_float(index), INT32)
    d.run_until(0.1)
    _, air = d.session.plant.wind_now
    assert math.hypot(air[0], air[1]) == pytest.approx(3.0, rel=1e-6)


def test_param_store_rules():
    store = ParamStore([ParamSpec("B_INT", INT32, 2, "an int", 0, 5),
                        ParamSpec("A_REAL", REAL32, 0.5, "a real", 0.0, 1.0)])
    assert store.names == ["A_REAL", "B_INT"] and store.index_of("B_INT") == 1
    with pytest.raises(ParamError, match="B_INT"):
        store.set("B_INT", 2.5)
    with pytest.raises(ParamError, match="above the maximum"):
        store.set("A_REAL", 1.5)
    for value in (0, 1, -1, 123456, -(2**31), 2**31 - 1):
        assert decode_wire_value(INT32, encode_wire_value(INT32, value)) == value


def test_wind_params_given_at_start_set_the_wind():
    d = SessionDriver(make_session("SIM_WIND_SPD=2", "SIM_WIND_DIR=180"))
    d.run_until(0.1)
    _, air = d.session.plant.wind_now
    assert air[0] == pytest.approx(2.0, abs=1e-9)  # from the south: air moves north


def test_gust_params_use_simulated_time():
    d = SessionDriver(make_session())
    d.run_until(1.0)
    for name, value in (("SIM_WIND_ACTS", _int_as_float(1)), ("SIM_GUST_START", 2.0),
                        ("SIM_GUST_END", 2.5), ("SIM_GUST_SPD", 0.5)):
        _set(d, name, value, INT32 if name == "SIM_WIND_ACTS" else REAL32)
    d.run_until(1.9)
    assert np.allclose(d.session.plant.wind_now[0], 0.0)
    d.run_until(2.2)
    assert d.session.plant.wind_now[0][0] == pytest.approx(-0.5)  # from the north, 0.5 N
    d.run_until(2.7)
    assert np.allclose(d.session.plant.wind_now[0], 0.0)


def test_mc_gains_are_px4_parameters_and_change_the_inner_loop_live():
    d = SessionDriver(make_session())
    d.gcs_heartbeat()
    (roll_p,) = _read(d, "MC_ROLL_P")
    assert roll_p.param_type == REAL32 and roll_p.param_value == pytest.approx(4.0)
    (rate_d,) = _read(d, "MC_ROLLRATE_D")
    assert rate_d.param_value == pytest.approx(0.003)
    replies = _set(d, "MC_ROLL_P", 6.5, REAL32)
    assert {lk for lk, _ in replies} == {"offboard", "gcs"}
    assert d.session.plant.vehicle.attitude_control.mc_roll_p == pytest.approx(6.5)
    # PX4's range: MC_ROLLRATE_P within [0.01, 0.5]; refused, the plant keeps its gain
    replies = _set(d, "MC_ROLLRATE_P", 0.9, REAL32)
    assert [m.param_value for _, m in replies] == [pytest.approx(0.15)]
    assert d.session.plant.vehicle.attitude_control.mc_rollrate_p == pytest.approx(0.15)
    text = "".join(m.text for m in d.messages("STATUSTEXT", link="gcs"))  # 50-char chunks
    assert "Parameter rejected: MC_ROLLRATE_P" in text and "above the maximum 0.5" in text
    # the bottom of PX4's range arrives as float32 and is taken
    _set(d, "MC_ROLLRATE_P", 0.01, REAL32)
    assert d.session.plant.vehicle.attitude_control.mc_rollrate_p == pytest.approx(0.01)


def test_airframe_and_gains_given_at_start_make_the_vehicle():
    from sitl_plant.server import ServerOptions, build_session
    session = build_session(ServerOptions(params=(("SIH_MASS", "1.5"), ("MC_PITCH_P", "3.0"),
                                                  ("SIH_IXX", "0.03"))))
    vehicle = session.plant.vehicle
    assert (vehicle.mass_kg, vehicle.inertia_kgm2[0]) == (1.5, 0.03)
    assert vehicle.attitude_control.mc_pitch_p == 3.0
    assert session.params.get("SIH_MASS") == 1.5
    assert session.params.get("MPC_THR_HOVER") == pytest.approx(1.5 * 9.80665 / 20.0, abs=1e-6)
    with pytest.raises(ValueError, match=r"MC_ROLLRATE_K: 9.0 is outside PX4's range"):
        build_session(ServerOptions(params=(("MC_ROLLRATE_K", "9"),)))
    with pytest.raises(ValueError, match="SIH_MASS: must be > 0"):
        build_session(ServerOptions(params=(("SIH_MASS", "0"),)))


def test_an_inner_loop_gain_without_a_px4_maximum_is_still_bounded():
    d = SessionDriver(make_session())
    before = d.session.params.get("MC_ROLLRATE_I")
    replies = _set(d, "MC_ROLLRATE_I", 1e38, REAL32)
    assert all(m.param_value == pytest.approx(before) for _, m in replies)
    assert d.session.params.get("MC_ROLLRATE_I") == pytest.approx(before)
    _set(d, "MC_ROLLRATE_I", 50.0, REAL32)  # large, but within the plant's cap: taken
    assert d.session.params.get("MC_ROLLRATE_I") == pytest.approx(50.0)
