"""The evaluation report from recorded flights (synthetic ground-truth and flight logs): no flying."""

import json
import math

import pytest

from companion.evaluation import evaluate, report
from companion.evaluation.evaluate import FlightResult, FlightSpec
from test_logs_synthetic import write_flight_log, write_ground_truth

# Steady-state offsets (north, east, down) each controller is given in the synthetic flights.
OFFSETS = {"mpc": (0.02, 0.02, 0.0), "mpc-offset-free": (0.002, 0.0, 0.0),
           "lqr": (0.03, 0.0, 0.0), "lqr-preview": (0.03, 0.0, 0.0), "pid": (0.0, 0.004, 0.0),
           "pid-preview": (0.0, 0.004, 0.0)}


def _result(tmp_path, case, ctl, seed, purpose="main", speed=3.0, extra=0.0):
    spec = FlightSpec(case, ctl, seed, speed, purpose)
    off = tuple(o + extra for o in OFFSETS[ctl])
    flight = write_flight_log(tmp_path / f"{spec.run_id}.flight.csv")
    truth = write_ground_truth(tmp_path / f"{spec.run_id}.truth.csv", bias_ned_m=off)
    return FlightResult(spec, "landed", 1.0, evaluate.measure(flight, truth), str(flight),
                        str(truth), {"outcome": "landed"})


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("flights")
    results = [_result(tmp, "paper-constant", ctl, 0) for ctl in evaluate.CONTROLLERS]
    results.append(_result(tmp, "paper-constant", "mpc", 0, "repeat", extra=0.001))
    results.append(_result(tmp, "paper-constant", "mpc", 0, "speed-1", speed=1.0, extra=0.02))
    return report.EvaluationRun(
        command="companion evaluate --case paper-constant", speed_factor=3.0, jobs=2, seeds=[0],
        cases=["paper-constant"], controllers=list(evaluate.CONTROLLERS), wall_s=12.0,
        results=results, commit="abc1234")


def test_measure_reads_the_truth_and_the_loop(run):
    m = run.results[0].metrics
    assert m["rise_time_s.n"] == pytest.approx(0.3 * math.log((0.9 + 0.02) / (0.1 + 0.02)),
                                               abs=0.01)
    assert m["ss_error_3d_m"] == pytest.approx(math.hypot(0.02, 0.02), abs=1e-4)
    assert m["solve_ms_p50"] == 1.5 and m["state_age_ms_p50"] == 4.0
    assert m["loop_rate_hz"] == pytest.approx(20.0)
    assert m["sp_interval_ms_p50"] == pytest.approx(50.0, abs=2.1)
    assert m["failsafe"] == 0.0 and m["sp_rejected"] == 0.0
    assert m["max_tilt_deg"] == pytest.approx(20.0, abs=0.1)


def test_claims_from_the_aggregates(run):
    agg = report.aggregate(run)
    claim = report.offset_claim(agg)
    row = claim["rows"][0]
    assert row["offset_free_below_1cm"] and row["others_keep_offset"] == {"mpc": True,
                                                                         "lqr": True}
    assert claim["met"]
    v = report.paper_verdicts(agg, "paper-constant")
    assert v["rise_met"] and v["overshoot_met"] and v["rejected"]
    checks = report.check_deltas(run)
    assert [c["check"] for c in checks] == ["repeat", "speed-1"]
    assert checks[0]["all_within"]  # 1 mm apart
    assert not checks[1]["all_within"]  # 2 cm apart: beyond the 5 mm tolerance
    assert report.dryden_ratios(agg)["rows"] == []


def test_outputs_are_written(run, tmp_path):
    paths = report.write_outputs(run, tmp_path / "docs")
    names = sorted(p.name for p in paths)
    assert names == sorted(["results.md", "results.json", "fig4a-positions.png",
                            "fig4b-inputs.png", "controllers-paper-constant.png"])
    md = (tmp_path / "docs" / "results.md").read_text()
    assert "## The paper's cases" in md and "### paper-constant" in md
    assert "Offset-free MPC against the steady offset" in md and "**met**" in md
    assert "`companion evaluate --case paper-constant --controller mpc --seed 0" in md
    assert "| speed-1 | paper-constant | mpc | 0 | 3 → 1 |" in md
    assert "figures/fig4a-positions.png" in md
    data = json.loads((tmp_path / "docs" / "results.json").read_text())
    assert data["offset_free_claim"]["met"] is True
    assert data["aggregates"]["paper-constant"]["lqr"]["ss_error_3d_m"]["median"] == \
        pytest.approx(0.03, abs=1e-4)
    assert all("/" not in f["truth_log"] for f in data["flights"])  # no machine paths
    assert len(data["flights"]) == len(evaluate.CONTROLLERS) + 2  # and the two checks


def test_a_stalled_control_loop_marks_the_flight_degraded(tmp_path):
    flight = write_flight_log(tmp_path / "f.csv")
    truth = write_ground_truth(tmp_path / "t.csv")
    lines = flight.read_text().splitlines()
    header_at = next(i for i, line in enumerate(lines) if not line.startswith("#"))
    lines[header_at] += ",loop_period_ms"
    for i in range(header_at + 1, len(lines)):
        lines[i] += ",50.0"
    healthy = tmp_path / "healthy.csv"
    healthy.write_text("\n".join(lines) + "\n")
    m = evaluate.measure(healthy, truth)
    assert (m["loop_period_ms_p50"], m["loop_period_ms_max"], m["timing_degraded"]) == (
        50.0, 50.0, 0.0)
    stalled_row = header_at + 1 + 200  # a mission row (t = 10 s)
    lines[stalled_row] = lines[stalled_row].rsplit(",", 1)[0] + ",250.0"
    stalled = tmp_path / "stalled.csv"
    stalled.write_text("\n".join(lines) + "\n")
    m = evaluate.measure(stalled, truth)
    assert m["loop_period_ms_max"] == 250.0 and m["timing_degraded"] == 1.0


def test_a_loop_late_in_many_steps_is_degraded_though_no_single_step_stalls(tmp_path):
    """Sustained starvation: 10 % of the periods at 90 ms (1.8x the 50 ms median), none near
    4x; 2 % of them is still healthy."""
    flight = write_flight_log(tmp_path / "f.csv")
    truth = write_ground_truth(tmp_path / "t.csv")
    lines = flight.read_text().splitlines()
    header_at = next(i for i, line in enumerate(lines) if not line.startswith("#"))
    lines[header_at] += ",loop_period_ms"
    rows = range(header_at + 1, len(lines))

    def measured(every: int) -> dict:
        out = list(lines)
        for k, i in enumerate(rows):
            out[i] += ",90.0" if k % every == 0 else ",50.0"
        path = tmp_path / f"late_{every}.csv"
        path.write_text("\n".join(out) + "\n")
        return evaluate.measure(path, truth)

    sustained, occasional = measured(10), measured(50)
    assert sustained["loop_period_ms_max"] == 90.0 and sustained["timing_degraded"] == 1.0
    assert sustained["loop_late_share"] == pytest.approx(0.1, abs=0.02)
    assert occasional["timing_degraded"] == 0.0


def test_several_seeds_show_mean_and_spread(tmp_path):
    results = [_result(tmp_path, "paper-constant", ctl, seed, extra=0.01 * seed)
               for ctl in ("mpc", "mpc-offset-free") for seed in (0, 1)]
    run = report.EvaluationRun(
        command="companion evaluate --seeds 2", speed_factor=2.0, jobs=2, seeds=[0, 1],
        cases=["paper-constant"], controllers=["mpc", "mpc-offset-free"], wall_s=1.0,
        results=results)
    agg = report.aggregate(run)
    ss = agg["paper-constant"]["mpc-offset-free"]["ss_error_m.n"]
    assert ss.n == 2 and ss.mean == pytest.approx(0.007, abs=1e-4)
    assert ss.std == pytest.approx(0.005, abs=1e-4)
    md = report.render_markdown(run)
    assert "seeds 0–1 (2)" in md and " ± " in md
    assert "--seed 0 --seeds 2" in md


@pytest.mark.parametrize("argv, message", [
    (["--case", "nope"], "unknown case 'nope'"),
    (["--controller", "mpc,foo"], "unknown controller 'foo'"),
])
def test_unknown_names_are_refused_before_flying(argv, message, capsys):
    with pytest.raises(SystemExit) as exc:
        evaluate.main(argv + ["--out", "unused"])
    assert message in str(exc.value)


def test_the_plan_flies_every_case_controller_and_seed_then_the_checks():
    specs = evaluate.plan_flights(["paper-gust", "breeze-hover", "dryden-light-waypoints"],
                                  ["mpc", "mpc-offset-free"], [3, 4], 2.0, ["repeat", "speed-1"])
    main = [s for s in specs if s.purpose == "main"]
    assert len(main) == 3 * 2 * 2
    checks = [(s.purpose, s.case, s.controller, s.seed, s.speed_factor) for s in specs
              if s.purpose != "main"]
    assert checks == [("repeat", "paper-gust", "mpc-offset-free", 3, 2.0),
                      ("repeat", "breeze-hover", "mpc-offset-free", 3, 2.0),
                      ("speed-1", "paper-gust", "mpc-offset-free", 3, 1.0),
                      ("speed-1", "breeze-hover", "mpc-offset-free", 3, 1.0)]
    assert specs[-1].command() == ("companion evaluate --case breeze-hover --controller "
                                   "mpc-offset-free --seed 3 --speed-factor 1")
