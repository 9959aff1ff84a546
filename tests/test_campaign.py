"""`companion campaign` end to end on the local engine: real plant server processes, real UDP
on 127.0.0.1 (free ports), real MAVSDK, the real flight loop, in lockstep at full speed (the
campaign's default).

Two controllers × one seed of a short breeze hover, then the same command with a second seed
(only the new flights fly), then the report; the same grid flown twice gives the same figures;
and input that must be refused (exit 2) before any flight.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import pytest

from companion.evaluation import campaign
from companion.evaluation.campaign_table import FIGURE_COLUMNS, read_table
from companion.evaluation.evaluate import measure
from server_harness import read_truth, truth_meta
from test_campaign_grid import short_grid


def plant_pids(marker: str) -> list[int]:
    """The plant processes whose command line holds ``marker`` (a test's own folder)."""
    found = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            cmd = Path(f"/proc/{entry}/cmdline").read_bytes().decode(errors="replace")
        except OSError:
            continue
        if "sitl_plant" in cmd and marker in cmd:
            found.append(int(entry))
    return found


@pytest.fixture(scope="module")
def flown(tmp_path_factory):
    root = tmp_path_factory.mktemp("campaign")
    grid = short_grid(root / "grid", controllers=("mpc", "pid"))
    out = root / "out"
    argv = [str(grid), "--engine", "local", "--jobs", "2", "--out", str(out)]
    first = campaign.main(argv)
    table = out / campaign.TABLE_NAME
    text_after_first = table.read_text()
    again = campaign.main(argv)                       # nothing left: flies nothing
    unchanged = table.read_text() == text_after_first
    more = campaign.main(argv + ["--seeds", "2"])     # one seed more: 2 new flights
    yield dict(root=root, grid=grid, out=out, codes=(first, again, more),
               first_text=text_after_first, unchanged=unchanged)
    assert plant_pids(str(root)) == []


def test_every_flight_is_one_row_with_its_figures_cost_and_logs(flown):
    assert flown["codes"] == (0, 0, 0)
    rows = read_table(flown["out"] / campaign.TABLE_NAME)
    assert len(rows) == 4 and len({r["key"] for r in rows}) == 4
    assert sorted((r["controller"], r["seed"]) for r in rows) == [
        (c, str(s)) for c in ("mpc", "pid") for s in range(2)]
    for r in rows:
        assert (r["status"], r["outcome"], r["case"], r["mission"]) == (
            "ok", "landed", "short", "short.toml"), r["run_id"]
        assert (r["lockstep"], r["speed_factor"], r["lockstep_timeouts"]) == ("1", "0", "0")
        assert float(r["wall_s"]) > 1.0 and float(r["cpu_s"]) > 0.5
        assert 10.0 < float(r["sim_s"]) < 60.0              # takeoff, 2 s hover, landing
        assert math.isfinite(float(r["rms_3d_m"])) and math.isfinite(float(r["max_tilt_deg"]))
        for col in ("flight_log", "truth_log"):
            assert (flown["out"] / r[col]).is_file() and not os.path.isabs(r[col])
    for r in rows:                          # lockstep: no flight starved, whatever the load
        # the breeze (3 m/s through 1 N/(m/s) of drag) pushed east with about 3 N
        assert 2.5 < float(r["wind_force_mean_n.e"]) < 3.5, r["run_id"]
        assert 0.0 < float(r["rms_3d_m"]) < 1.0, r["run_id"]
    # the table's figures are measure()'s, all of them, as measured from the kept logs
    r = rows[0]
    figures = measure(flown["out"] / r["flight_log"], flown["out"] / r["truth_log"])
    assert set(figures) == set(FIGURE_COLUMNS)
    assert float(r["rms_3d_m"]) == pytest.approx(figures["rms_3d_m"], rel=1e-8)


def test_the_same_command_resumes_and_flies_only_what_is_missing(flown):
    assert flown["unchanged"]
    text = (flown["out"] / campaign.TABLE_NAME).read_text()
    assert text.startswith(flown["first_text"])           # the first rows were kept as they were
    assert len(text.splitlines()) == 1 + 4


def test_report_tables_agree_with_the_rows_and_plots_are_written(flown):
    table = flown["out"] / campaign.TABLE_NAME
    report_dir = flown["root"] / "report"
    assert campaign.main(["report", str(table), "--out", str(report_dir),
                          "--metric", "rms_3d_m,max_tilt_deg", "--resamples", "2000"]) == 0
    md = (report_dir / "report.md").read_text()
    rows = read_table(table)
    for ctl in ("mpc", "pid"):
        values = np.array([float(r["rms_3d_m"]) for r in rows if r["controller"] == ctl])
        mean_cm = f"{100 * values.mean():#.3g}".rstrip(".")   # 3 significant digits
        assert f"| short | 1 | default | {ctl} | 2 | {mean_cm} |" in md, (ctl, mean_cm)
    ratio = (sum(float(r["rms_3d_m"]) for r in rows if r["controller"] == "mpc")
             / sum(float(r["rms_3d_m"]) for r in rows if r["controller"] == "pid"))
    assert f"| short | 1 | default | mpc | 2 | {ratio:#.3g} |" in md
    for metric in ("rms_3d_m", "max_tilt_deg"):
        png = report_dir / "figures" / f"{metric}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 5000
        assert f"](figures/{metric}.png)" in md


def test_a_table_of_another_grid_is_refused(flown, capsys):
    code = campaign.main([str(flown["grid"]), "--controller", "lqr", "--engine", "local",
                          "--out", str(flown["out"])])
    assert code == 2 and "not in this grid" in capsys.readouterr().err


def _refused(argv, capsys) -> str:
    code = campaign.main(argv)
    err = capsys.readouterr().err
    assert code == 2, err
    return err


def test_an_unknown_or_out_of_range_parameter_is_refused_before_any_flight(tmp_path, capsys):
    grid = short_grid(tmp_path, extra="""
[airframes.bogus]
params = { NO_SUCH_PARAM = 1.0 }
[airframes.wild]
params = { MC_ROLL_P = 99.0 }
""")
    err = _refused([str(grid), "--airframe", "default,bogus,wild", "--engine", "local",
                    "--out", str(tmp_path / "out")], capsys)
    assert "airframe bogus" in err and "NO_SUCH_PARAM" in err
    assert "airframe wild" in err and "MC_ROLL_P" in err
    assert not (tmp_path / "out").exists()                   # nothing flown, nothing written


def test_unknown_names_and_bad_files_are_refused_naming_them(tmp_path, capsys):
    grid = short_grid(tmp_path)
    out = ["--engine", "local", "--out", str(tmp_path / "out")]
    assert "'mcp'" in _refused([str(grid), "--controller", "mcp", *out], capsys)
    assert "'shrt'" in _refused([str(grid), "--case", "shrt", *out], capsys)
    assert "'heavy'" in _refused([str(grid), "--airframe", "heavy", *out], capsys)
    assert "11" in _refused([str(grid), "--wind-level", "11", *out], capsys)
    assert "no-such-grid.toml" in _refused([str(tmp_path / "no-such-grid.toml"), *out], capsys)
    # a scenario file of the grid's own, with a wind model the plant does not have
    (tmp_path / "wind.toml").write_text('name = "w"\n[[wind]]\nmodel = "constnt"\n'
                                        'force_ned_n = [0.1, 0.0, 0.0]\n')
    bad = short_grid(tmp_path / "b", extra=f"""
[cases.windy]
scenario = "{tmp_path / 'wind.toml'}"
mission = "hover-20"
""")
    err = _refused([str(bad), "--case", "windy", *out], capsys)
    assert "case windy" in err and "constnt" in err
    # a mission file that does not parse
    (tmp_path / "b" / "broken.toml").write_text("[mission\n")
    broken = short_grid(tmp_path / "c", extra=f"""
[cases.broken]
scenario = "calm"
mission = "{tmp_path / 'b' / 'broken.toml'}"
""")
    assert "case broken" in _refused([str(broken), "--case", "broken", *out], capsys)
    assert not (tmp_path / "out").exists()


def test_without_ray_the_default_is_local_and_ray_says_how_to_install(tmp_path, capsys,
                                                                     monkeypatch):
    import sys
    monkeypatch.setitem(sys.modules, "ray", None)           # `import ray` fails as if absent
    grid = short_grid(tmp_path)
    err = _refused([str(grid), "--engine", "ray", "--out", str(tmp_path / "o")], capsys)
    assert "pip install" in err and "[campaign]" in err
    assert campaign.main([str(grid), "--dry-run", "--out", str(tmp_path / "o")]) == 0
    out = capsys.readouterr().out
    assert "local process pool" in out and "1 to fly on local" in out


def test_dry_run_lists_the_flights_and_only_selects_them(tmp_path, capsys):
    grid = short_grid(tmp_path, controllers=("mpc", "pid"), levels=(1.0, 0.5), seeds=2)
    assert campaign.main([str(grid), "--dry-run", "--engine", "local", "--only", "*pid--seed1",
                          "--out", str(tmp_path / "o")]) == 0
    out = capsys.readouterr().out
    assert "8 flights (2 controllers × 1 cases × 2 wind levels × 1 airframes × 2 seeds)" in out
    listed = [line.strip() for line in out.splitlines() if line.startswith("  ")]
    assert listed == ["short--default--pid--seed1", "short--wind0.5--default--pid--seed1"]
    assert not (tmp_path / "o").exists()


def test_a_paper_case_takes_a_wind_level_checked_on_the_plant(tmp_path, capsys, monkeypatch):
    grid = short_grid(tmp_path)
    assert campaign.main([str(grid), "--case", "paper-gust", "--wind-level", "1,2",
                          "--dry-run", "--out", str(tmp_path / "o")]) == 0
    listed = [line.strip() for line in capsys.readouterr().out.splitlines()
              if line.startswith("  ")]
    assert listed == ["paper-gust--default--mpc--seed0", "paper-gust--wind2--default--mpc--seed0"]
    # a level the grid would take but the plant does not: the plant's own words, before any
    # flight (the pre-flight check starts it with --scenario paper-gust --wind-scale 15)
    from companion.evaluation import campaign_grid
    monkeypatch.setattr(campaign_grid, "MAX_LEVEL", 20.0)
    err = _refused([str(grid), "--case", "paper-gust,short", "--wind-level", "15",
                    "--engine", "local", "--out", str(tmp_path / "o")], capsys)
    assert "case paper-gust: scenario paper-gust at wind level 15: the plant refused it: " \
           "--wind-scale: must be a finite number within 0..10" in err
    assert "case short: scenario breeze at wind level 15" in err
    assert not (tmp_path / "o").exists()


WALL_CLOCK_COLUMNS = {"wall_s", "cpu_s", "host", "finished_utc",
                      "solve_ms_p50", "solve_ms_p99", "solve_ms_max",
                      "state_age_ms_p50", "state_age_ms_p99"}
"""What a lockstep flight measures on the wall clock: its cost, where and when it flew, and the
solver's and the state's wall-time ages (docs/plant-server.md#lockstep)."""


def test_the_same_grid_flown_twice_in_lockstep_gives_the_same_figures(tmp_path):
    """Two campaigns of the same grid (two flights at once each, so each flight shares the
    machine with the other), into two folders: every figure of every flight identical, and the
    plant's ground truth bit for bit. One of the flights is a paper case at wind level 1.5:
    its gust, switched in at the step, is 1.5 times the paper's 0.5 N."""
    grid = short_grid(tmp_path / "grid", levels=(1.5,))
    tables = []
    for run in ("a", "b"):
        out = tmp_path / run
        assert campaign.main([str(grid), "--case", "short,paper-gust", "--engine", "local",
                              "--jobs", "2", "--out", str(out)]) == 0
        tables.append({r["key"]: r for r in read_table(out / campaign.TABLE_NAME)})
    first, second = tables
    assert sorted(r["case"] for r in first.values()) == ["paper-gust", "short"]
    assert first.keys() == second.keys()
    for key, a in first.items():
        b = second[key]
        assert (a["status"], a["lockstep"], a["lockstep_timeouts"]) == ("ok", "1", "0")
        assert a["attempts"] == "1", a["retried"]
        assert math.isfinite(float(a["rms_3d_m"])) and float(a["rms_3d_m"]) > 0.0
        differ = {c for c in a if a[c] != b[c]}
        assert differ <= WALL_CLOCK_COLUMNS, (a["run_id"], {c: (a[c], b[c]) for c in
                                                             differ - WALL_CLOCK_COLUMNS})
        truth_a = (tmp_path / "a" / a["truth_log"]).read_bytes()
        assert truth_a == (tmp_path / "b" / b["truth_log"]).read_bytes(), a["run_id"]
        assert truth_meta(tmp_path / "a" / a["truth_log"])["wind_scale"] == "1.5"
    paper = next(r for r in first.values() if r["case"] == "paper-gust")
    truth = read_truth(tmp_path / "a" / paper["truth_log"])
    assert truth["wind_force_n_n"].max() == pytest.approx(0.75)
    assert truth["wind_force_d_n"].min() == pytest.approx(-0.75)
    assert float(paper["disturbance_peak_m"]) > 0.0
