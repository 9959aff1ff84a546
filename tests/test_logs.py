"""companion.evaluation.logs: the ground-truth and flight-log readers, their errors, and aligning a flight with ground truth."""

import math

import numpy as np
import pytest

from companion.evaluation import logs
from companion.evaluation.metrics import flight_metrics
from test_logs_synthetic import (T_STEP_S, TARGET_NED_M, write_flight_log,
                                 write_ground_truth)


def test_reads_ground_truth_columns_by_name(tmp_path):
    table = logs.read_ground_truth(write_ground_truth(tmp_path / "truth.csv"))
    assert table.columns == logs.GROUND_TRUTH_COLUMNS
    assert table["t_s"].dtype == float
    assert table["mode"].dtype.kind == "U"
    assert set(np.unique(table["mode"])) == {"OFFBOARD", "AUTO.LOITER"}
    assert table["pos_n_m"][-1] == pytest.approx(TARGET_NED_M[0], abs=1e-6)
    assert len(table) == table["t_s"].size
    assert table.meta()["scenario"] == "paper-constant"
    assert "sitl-plant ground truth" in table.comments


def test_reads_flight_log_text_and_empty_fields(tmp_path):
    table = logs.read_flight_log(write_flight_log(tmp_path / "flight.csv"))
    assert table["status"][0] == "optimal"
    assert np.isnan(table["dist_n_mps2"]).all()
    assert set(np.unique(table["phase"])) == {"preflight", "takeoff", "mission", "land", "done"}
    assert table.meta()["controller"] == "mpc"
    assert not table.truncated_last_row


def test_truncated_final_row_is_dropped_and_reported(tmp_path):
    full = logs.read_flight_log(write_flight_log(tmp_path / "a.csv"))
    cut = logs.read_flight_log(write_flight_log(tmp_path / "b.csv", truncate_last_row=True))
    assert cut.truncated_last_row
    assert len(cut) == len(full) - 1


def test_extra_columns_at_the_end_are_read(tmp_path):
    path = write_flight_log(tmp_path / "f.csv")
    lines = path.read_text().splitlines()
    header_at = next(i for i, line in enumerate(lines) if not line.startswith("#"))
    lines[header_at] += ",extra_num,extra_text"
    for i in range(header_at + 1, len(lines)):
        lines[i] += f",{i},x{i}"
    path.write_text("\n".join(lines) + "\n")
    table = logs.read_flight_log(path)
    assert table["extra_num"].dtype == float
    assert table["extra_text"][0] == f"x{header_at + 1}"


@pytest.mark.parametrize("damage, message", [
    (lambda L, h: L.__setitem__(h, L[h].replace("pos_e_m,", "")), "missing column.*pos_e_m"),
    (lambda L, h: L.__setitem__(h + 3, L[h + 3] + ",1"), r":\d+: \d+ fields, the header has"),
    (lambda L, h: L.__setitem__(h + 2, L[h + 2].replace(",", ",oops,", 1).rsplit(",", 1)[0]),
     r"column 'vehicle_time_s' is not a number: 'oops'"),
    (lambda L, h: L.__setitem__(h, L[h] + ",t_s"), "duplicate column"),
    (lambda L, h: L.__delitem__(slice(h, None)), "no header row"),
])
def test_malformed_flight_log_gives_a_clear_error(tmp_path, damage, message):
    path = write_flight_log(tmp_path / "f.csv")
    lines = path.read_text().splitlines()
    header_at = next(i for i, line in enumerate(lines) if not line.startswith("#"))
    damage(lines, header_at)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(logs.LogFormatError, match=message):
        logs.read_flight_log(path)


def test_a_flight_log_is_not_a_ground_truth_log(tmp_path):
    with pytest.raises(logs.LogFormatError, match="not a ground-truth log: missing column"):
        logs.read_ground_truth(write_flight_log(tmp_path / "f.csv"))
    with pytest.raises(logs.LogFormatError, match="no such"):
        logs.read_flight_log(tmp_path / "absent.csv")


def test_time_going_backwards_in_ground_truth_is_an_error(tmp_path):
    path = write_ground_truth(tmp_path / "t.csv", rate_hz=20.0)
    lines = path.read_text().splitlines()
    header_at = next(i for i, line in enumerate(lines) if not line.startswith("#"))
    lines[header_at + 5], lines[header_at + 6] = lines[header_at + 6], lines[header_at + 5]
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(logs.LogFormatError, match="t_s goes backwards"):
        logs.read_ground_truth(path)


def test_trace_holds_the_reference_onto_ground_truth_time(tmp_path):
    flight = logs.read_flight_log(write_flight_log(tmp_path / "f.csv"))
    truth = logs.read_ground_truth(write_ground_truth(tmp_path / "t.csv"))
    trace = logs.flight_trace(flight, truth)
    assert trace.source == "ground truth"
    assert len(trace) == len(truth)
    after = trace.t_s >= T_STEP_S + 0.05
    assert np.allclose(trace.ref_ned_m[after & (trace.phase == "mission")], TARGET_NED_M)
    # Between two flight-log rows (20 Hz) the truth rows (250 Hz) keep the earlier phase.
    i = int(np.searchsorted(trace.t_s, 4.0 - 0.01))
    assert trace.phase[i] == "takeoff" and trace.phase[i + 5] == "mission"


def test_metrics_from_truth_see_what_the_companion_does_not(tmp_path):
    # The companion believes it is on target; the plant's truth is 3 cm east of it.
    flight = logs.read_flight_log(write_flight_log(tmp_path / "f.csv"))
    truth = logs.read_ground_truth(write_ground_truth(tmp_path / "t.csv", bias_ned_m=(0, 0.03, 0)))
    for trace, expected in ((logs.flight_trace(flight), 0.0),
                            (logs.flight_trace(flight, truth), 0.03)):
        fm = flight_metrics(trace.t_s, trace.pos_ned_m, trace.vel_ned_mps, trace.roll_rad,
                            trace.pitch_rad, trace.ref_ned_m, trace.phase, trace.waypoint_index)
        assert fm.axis("e").steady_state_error_m == pytest.approx(expected, abs=1e-6)
        assert fm.axis("n").rise_time_s == pytest.approx(0.3 * math.log(9), rel=0.02)
