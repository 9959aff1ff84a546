"""The flight log writer read back with the evaluation's reader."""

import math

from companion.flight.flightlog import FLIGHT_LOG_COLUMNS, FlightLog, FlightLogRow
from companion.evaluation.logs import FLIGHT_LOG_COLUMNS as READER_COLUMNS, read_flight_log


def _row(t, phase="mission", status="optimal"):
    return FlightLogRow(
        t_s=t, vehicle_time_s=10.0 + t, phase=phase, mode="OFFBOARD",
        pos_ned_m=(1.0, 2.0, -3.0), vel_ned_mps=(0.1, 0.2, -0.3), ref_ned_m=(1.0, 1.0, -3.0),
        ref_yaw_deg=0.0, u=(0.01, -0.02, 0.5), sp_roll_deg=0.6, sp_pitch_deg=-1.1,
        sp_yaw_deg=0.0, sp_thrust_norm=0.51, solve_ms=1.25, iterations=12, status=status,
        fallback=False, dist_ned_mps2=(math.nan,) * 3, state_age_ms=3.0, missed_deadline=True,
        waypoint_index=1, attitude_deg=(0.5, -1.0, 0.1), loop_period_ms=50.0, sent=True)


def test_columns_start_with_the_ones_the_reader_requires():
    assert FLIGHT_LOG_COLUMNS[:len(READER_COLUMNS)] == READER_COLUMNS


def test_rows_are_flushed_and_read_back(tmp_path):
    path = tmp_path / "f.csv"
    log = FlightLog(path, {"controller": "mpc", "connect_url": "udpin://127.0.0.1:14540"})
    log.write(_row(0.0))
    log.comment("event: t=0.05s watchdog, with a comma")
    log.write(_row(0.05, status="fallback: time, limit"))
    # readable before close: every row is flushed
    table = read_flight_log(path)
    assert len(table) == 2
    log.close()
    table = read_flight_log(path)
    assert table["vehicle_time_s"].tolist() == [10.0, 10.05]
    assert table["status"].tolist() == ["optimal", "fallback: time; limit"]
    assert table["missed_deadline"].tolist() == [1.0, 1.0]
    assert math.isnan(table["dist_n_mps2"][0])
    # a plain CSV (PlotJuggler, pandas: no options): the header first, no comment lines
    lines = path.read_text().splitlines()
    assert lines[0] == ",".join(FLIGHT_LOG_COLUMNS)
    assert not any(line.startswith("#") for line in lines)
    assert "controller: mpc" in table.comments
    assert "event: t=0.05s watchdog, with a comma" in table.comments
    assert table.meta()["controller"] == "mpc"


def test_times_keep_their_decimals_after_hours_of_uptime(tmp_path):
    path = tmp_path / "f.csv"
    log = FlightLog(path, {})
    row = _row(0.0)
    row.vehicle_time_s = 10800.05  # three hours after boot
    log.write(row)
    log.close()
    assert read_flight_log(path)["vehicle_time_s"][0] == 10800.05
