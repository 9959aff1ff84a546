"""The robustness benchmark's pieces that need no flight (the flights are the benchmark)."""

from __future__ import annotations

import pytest

from companion.evaluation.robustness import main, plant_args, table


def test_plant_args_scale_both_loops_and_add_the_delay():
    args = plant_args(2.0, 50.0)
    assert args == ["--param", "MC_ROLL_P=2", "--param", "MC_PITCH_P=2",
                    "--param", "MC_ROLLRATE_K=0.5", "--param", "MC_PITCHRATE_K=0.5",
                    "--latency-ms", "50"]


def test_table_names_a_refused_identification_and_the_default_flight():
    hold = {"outcome": "landed", "hold_p2p_m": [0.01, 0.02, 0.0], "at_bound": 0.25,
            "max_tilt_sp_deg": 30.0}
    text = table([{"slowdown": 4.0, "delay_ms": 100.0, "identify_error": "refused: unsafe",
                   "with_default": hold}])
    row = text.splitlines()[-1]
    assert row.startswith("| ×4 | 100 ms | refused: refused: unsafe | – | – | – |")
    assert row.endswith("| landed | 1.0 / 2.0 / 0.0 | 25 % (max 30°) |")
    ident = {"latency_s": 0.3, "attitude_time_constant_s": 0.15, "thrust_latency_s": 0.25}
    row = table([{"slowdown": 1.0, "delay_ms": 100.0, "identify_error": "", "identified": ident,
                  "with_identified": hold, "with_default": hold}]).splitlines()[-1]
    assert row.startswith("| ×1 | 100 ms | 0.300 / 0.150 / 0.250 | landed | 1.0 / 2.0 / 0.0 |")
    ident["thrust_latency_s"] = None                       # not identified
    assert "| 0.300 / 0.150 / – |" in table([{"slowdown": 1.0, "delay_ms": 0.0,
                                              "identify_error": "", "identified": ident,
                                              "with_identified": hold, "with_default": hold}])


def test_bad_arguments_are_refused_before_anything_flies(capsys):
    assert main(["--slowdown", "fast"]) == 2
    assert main(["--slowdown", "100"]) == 2
    assert "slowdown" in capsys.readouterr().err
    with pytest.raises(SystemExit) as refused:      # only the MPCs: the table is about models
        main(["--controller", "pid"])
    assert refused.value.code == 2 and "invalid choice: 'pid'" in capsys.readouterr().err


def test_the_handover_to_the_pid_is_read_from_the_log_and_shown(tmp_path):
    import numpy as np
    from companion.evaluation.logs import FLIGHT_LOG_COLUMNS, read_flight_log
    from companion.evaluation.robustness import hold_figures
    from tests.test_logs_synthetic import T_MISSION_S, write_csv, write_flight_log

    path = write_flight_log(tmp_path / "f.csv")
    rows = dict(read_flight_log(path).data)
    t = rows["vehicle_time_s"]
    rows["status"] = np.where(t >= T_MISSION_S + 6.5, "fallback: pid (limit cycle)", "optimal")
    write_csv(path, FLIGHT_LOG_COLUMNS, rows, ["companion flight log"])
    figures = hold_figures(path, 30.0)
    assert abs(figures["handover_s"] - 6.5) < 0.05 + 1e-9       # one 0.05 s log row
    assert np.isnan(hold_figures(write_flight_log(tmp_path / "g.csv"), 30.0)["handover_s"])
    row = table([{"slowdown": 2.5, "delay_ms": 0.0, "identify_error": "refused: x",
                  "with_default": {"outcome": "landed", **figures}}]).splitlines()[-1]
    assert "| landed, PID from 6.5 s |" in row
