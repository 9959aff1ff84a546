"""The figures `companion px4` reports, against closed forms (no PX4 needed)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from companion.evaluation.px4_sitl import EARTH_RADIUS_M, measure, median_table, truth_ned_m


def test_rise_overshoot_hold_and_rms_of_a_synthetic_step():
    tau = 0.4
    t = np.arange(0.0, 12.0, 0.01)
    step_at = 2.0
    ref = np.zeros((t.size, 3))
    ref[t >= step_at] = [1.0, 0.0, -1.0]
    y = np.zeros((t.size, 3))
    after = t >= step_at
    y[after, 0] = 1 - np.exp(-(t[after] - step_at) / tau)
    y[after, 2] = -(1 - np.exp(-(t[after] - step_at) / tau)) - 0.02 * np.sin(2 * math.pi * t[after])
    f = measure(t, y, t, ref, (t >= step_at).astype(float), np.ones(t.size, dtype=bool))
    assert f.rise_s[0] == pytest.approx(tau * math.log(9), abs=0.01)     # 10 % -> 90 %
    assert f.lead_s[0] == pytest.approx(-tau * math.log(1 / 0.9), abs=0.01)  # 10 % after it
    assert math.isnan(f.rise_s[1])                                       # no step on east
    assert f.overshoot_m[0] == pytest.approx(0.0, abs=1e-9)
    assert f.overshoot_m[2] == pytest.approx(0.02, abs=1e-3)             # the ripple past -1
    assert f.hold_p2p_m[2] == pytest.approx(0.04, abs=1e-3)
    assert f.hold_rms_3d_m == pytest.approx(0.02 / math.sqrt(2), rel=0.02)  # the ripple


def test_the_rise_is_timed_from_the_step_not_from_the_start_of_the_mission():
    # The mission starts with a 3 s hover at 0 during which the vehicle wanders 20 cm towards
    # the step's side (past its 10 % level) and back; the step (1 m, first order) comes at 5 s.
    tau, start, step_at = 0.5, 2.0, 5.0
    t = np.arange(0.0, 12.0, 0.01)
    ref = np.zeros((t.size, 3))
    ref[t >= step_at, 0] = 1.0
    waypoint = (t >= step_at).astype(float)
    y = np.zeros((t.size, 3))
    hover = (t >= start) & (t < step_at)
    y[hover, 0] = 0.2 * np.sin(math.pi * (t[hover] - start) / (step_at - start))
    after = t >= step_at
    y[after, 0] = 1 - np.exp(-(t[after] - step_at) / tau)
    f = measure(t, y, t, ref, waypoint, t >= start)
    assert f.rise_s[0] == pytest.approx(tau * math.log(9), abs=0.01)
    assert f.lead_s[0] == pytest.approx(-tau * math.log(1 / 0.9), abs=0.01)
    assert math.isnan(f.rise_s[2])


def test_a_reference_that_moves_along_a_path_has_no_step_figures():
    t = np.arange(0.0, 10.0, 0.01)
    ref = np.zeros((t.size, 3))
    ref[:, 0] = np.clip(t - 2.0, 0.0, 4.0)          # a 1 m/s leg from 2 s to 6 s
    waypoint = (t >= 2.0).astype(float)
    f = measure(t, ref.copy(), t, ref, waypoint, np.ones(t.size, dtype=bool))
    assert all(math.isnan(v) for v in f.rise_s + f.overshoot_m)
    assert f.mission_rms_3d_m == pytest.approx(0.0, abs=1e-12)


def test_truth_positions_relative_to_where_the_vehicle_armed():
    rows = np.array([[10.0, 47.0, 8.0, 500.0], [11.0, 47.0 + 1e-5, 8.0 + 2e-5, 502.0]])
    t, ned = truth_ned_m(rows, 10.0)
    assert ned[0] == pytest.approx([0, 0, 0])
    assert ned[1, 0] == pytest.approx(math.radians(1e-5) * EARTH_RADIUS_M)
    assert ned[1, 1] == pytest.approx(math.radians(2e-5) * EARTH_RADIUS_M * math.cos(math.radians(47)))
    assert ned[1, 2] == pytest.approx(-2.0)


def test_the_median_table_takes_each_figure_over_the_flights_that_have_it():
    def flight(rise_n, rms, outcome="landed"):
        return {"mission": "paper", "controller": "mpc", "outcome": outcome,
                "estimate": {"rise_s": (rise_n, 1.0, math.nan), "lead_s": (0.1, 0.2, math.nan),
                             "overshoot_m": (0.01, 0.02, 0.03),
                             "hold_p2p_m": (0.04, 0.05, 0.06), "hold_rms_3d_m": rms}}
    text = median_table([flight(0.8, 0.05), flight(math.nan, 0.07), flight(1.2, 0.30),
                         flight(9.0, 9.0, outcome="aborted: watchdog")])
    row = text.splitlines()[2]
    # north: the median of 0.8 and 1.2, from 2 of the 3 that landed; down: none had a rise;
    # the aborted flight counts as flown, not in the figures
    assert row == ("| paper | mpc | estimate | 3/4 | 1.00 (2) / 1.00 / – | 0.10 / 0.20 / – | "
                   "1.0 / 2.0 / 3.0 | "
                   "4.0 / 5.0 / 6.0 | 7.0 |")


def test_remeasure_recomputes_the_figures_of_kept_logs(tmp_path, capsys):
    from companion.evaluation import px4_sitl
    from tests.test_logs_synthetic import T_END_S, T_STEP_S, write_flight_log

    write_flight_log(tmp_path / "paper-mpc-1.csv", tau_s=0.3)
    # the truth: the same step, slower (tau 0.5 s), as lat/lon/alt rows on vehicle time
    t = np.arange(0.0, T_END_S, 0.004)
    north = np.where(t >= T_STEP_S, 1 - np.exp(-np.clip(t - T_STEP_S, 0, None) / 0.5), 0.0)
    lat0, lon0, alt0 = 47.0, 8.0, 500.0
    rows = np.column_stack([t, lat0 + np.degrees(north / EARTH_RADIUS_M),
                            np.full(t.size, lon0), np.full(t.size, alt0)])
    np.savetxt(tmp_path / "paper-mpc-1-truth.csv", rows, delimiter=",",
               header="vehicle_time_s,lat_deg,lon_deg,alt_m", comments="", fmt="%.9f")
    stale = {"rise_s": [99.0] * 3, "lead_s": [0.0] * 3, "overshoot_m": [0.0] * 3,
             "hold_p2p_m": [0.0] * 3, "hold_rms_3d_m": 0.0, "mission_rms_3d_m": 0.0}
    (tmp_path / "px4-figures.json").write_text(json.dumps([
        {"mission": "paper", "controller": "mpc", "outcome": "landed",
         "flight_log": "paper-mpc-1.csv", "estimate": stale, "truth": stale},
        {"mission": "paper", "controller": "mpc", "outcome": "aborted: link lost"}]))
    assert px4_sitl.main(["--remeasure", str(tmp_path)]) == 1      # one flight did not land
    results = json.loads((tmp_path / "px4-figures.json").read_text())
    assert results[0]["estimate"]["rise_s"][0] == pytest.approx(0.3 * math.log(9), abs=0.02)
    assert results[0]["truth"]["rise_s"][0] == pytest.approx(0.5 * math.log(9), abs=0.02)
    assert "estimate" not in results[1]
    assert "Medians" in (tmp_path / "px4-figures.md").read_text()
    assert "| paper | mpc | truth | 1/2 |" in capsys.readouterr().out


def test_remeasure_of_a_folder_without_figures_says_so(tmp_path, capsys):
    from companion.evaluation import px4_sitl
    with pytest.raises(SystemExit) as exc:
        px4_sitl.main(["--remeasure", str(tmp_path)])
    assert exc.value.code == 2
    assert "px4-figures.json" in capsys.readouterr().err


def test_the_mean_step_response_averages_out_a_wander_that_fools_each_flight(tmp_path):
    from companion.evaluation.logs import FLIGHT_LOG_COLUMNS, read_flight_log
    from companion.evaluation.px4_sitl import mean_step_figures, measure_logs
    from tests.test_logs_synthetic import T_MISSION_S, T_STEP_S, write_csv, write_flight_log

    tau = 0.3
    paths = []
    for k, sign in enumerate((1.0, -1.0)):
        path = write_flight_log(tmp_path / f"f{k}.csv", tau_s=tau)
        rows = dict(read_flight_log(path).data)
        t = rows["vehicle_time_s"]
        # north drifts by +-15 cm through the hover before the step, back with the response
        drift = np.where(t < T_STEP_S, np.clip((t - T_MISSION_S) / (T_STEP_S - T_MISSION_S), 0, 1),
                         np.exp(-np.clip(t - T_STEP_S, 0, None) / tau))
        rows["pos_n_m"] = rows["pos_n_m"] + sign * 0.15 * drift
        paths.append(write_csv(path, FLIGHT_LOG_COLUMNS, rows, ["companion flight log"]))
    singles = [measure_logs(p, tmp_path / "none.csv")["estimate"] for p in paths]
    ideal = tau * math.log(9)
    assert singles[0]["rise_s"][0] - ideal > 0.5       # timed from the drift's 10 % crossing
    mean = mean_step_figures(paths, "estimate")
    assert mean.rise_s[0] == pytest.approx(ideal, abs=0.02)
    assert mean.rise_s[1] == pytest.approx(ideal, abs=0.02)          # east had no wander
    assert mean.lead_s[0] == pytest.approx(-tau * math.log(1 / 0.9), abs=0.02)
    assert mean_step_figures(paths, "truth") is None                  # no truth logs
