"""The campaign's pure parts: the grid file, the flights it plans and their keys, wind levels
(passed to the plant as --wind-scale: tests/test_wind_scale.py tests the scaling), lockstep by
default, the table's rows, lockstep timeouts in the report, the engine choice. No flight here
(tests/test_campaign.py flies)."""

from __future__ import annotations

import dataclasses
import math
import shutil
import subprocess
import sys
from importlib import resources
from pathlib import Path

import pytest

from companion.evaluation import campaign_grid as cg
from companion.evaluation.campaign import eta_s
from companion.evaluation.campaign_inputs import keyed, load_grid
from companion.evaluation.campaign_engine import EngineUnavailable, choose_engine
from companion.evaluation.campaign_report import render_report
from companion.evaluation.campaign_table import (COLUMNS, TableError, TableWriter,
                                                 existing_rows, flight_row, format_row,
                                                 lockstep_timed_out, parse_table)
from companion.evaluation.cases import FlightResult, FlightSpec
from companion.evaluation.evaluate import timing_lost, wind_scale_args
from sitl_plant.wind_scale import MAX_WIND_SCALE

MISSION = """[mission]
name = "short"
[[waypoints]]
pos_ned_m = [0.0, 0.0, -1.5]
hold_s = 2.0
"""


def write_grid(folder: Path, extra: str = "", mission: str = MISSION) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "short.toml").write_text(mission)
    grid = folder / "grid.toml"
    grid.write_text(f"""
[grid]
controllers = ["mpc", "pid"]
cases = ["short", "breeze-hover"]
wind_levels = [1.0, 0.5]
airframes = ["default", "stiff"]
seeds = {{first = 3, count = 2}}
[run]
speed_factor = 3.0
retries = 0
[airframes.stiff]
params = {{ MC_ROLL_P = 8, MC_PITCH_P = 8 }}
[cases.short]
scenario = "breeze"
mission = "short.toml"
{extra}""")
    return grid


def test_the_example_grid_plans_its_product_seed_by_seed():
    grid = load_grid("example")
    specs, notes = cg.plan_campaign(cg.with_overrides(grid))
    assert grid.size == len(specs) == 3 * 2 * 3 * 2 * 6 and not notes
    assert [s.seed for s in specs[:36]] == [0] * 36       # every cell's seed 0 first
    assert len({s.run_id for s in specs}) == len(specs)
    assert len({k for k, _ in keyed(specs)}) == len(specs)
    slow = [s for s in specs if s.airframe == "slow-attitude"][0]
    assert slow.plant_args == ("--param", "MC_ROLL_P=2", "--param", "MC_PITCH_P=2",
                               "--param", "MC_ROLLRATE_K=0.5", "--param", "MC_PITCHRATE_K=0.5")
    assert {s.wind_level for s in specs} == {0.5, 1.0, 1.5}


def test_grid_file_lists_and_command_line_overrides(tmp_path):
    grid = load_grid(str(write_grid(tmp_path)))
    assert grid.seeds == (3, 4) and grid.wind_levels == (1.0, 0.5)
    assert grid.case_defs["short"].mission == str(tmp_path / "short.toml")
    specs, _ = cg.plan_campaign(cg.with_overrides(grid))
    assert len(specs) == 2 * 2 * 2 * 2 * 2
    short = next(s for s in specs if s.case == "short")
    assert short.definition.scenario == "breeze" and short.case_def is not None
    narrowed = cg.with_overrides(grid, controllers=["pid"], wind_levels=[1.5],
                                 seeds=[7], airframes=["default"])
    specs, _ = cg.plan_campaign(narrowed)
    assert [(s.case, s.controller, s.wind_level, s.seed) for s in specs] == [
        ("short", "pid", 1.5, 7), ("breeze-hover", "pid", 1.5, 7)]


def test_preview_variants_on_hovers_are_left_out_with_a_note():
    grid = cg.with_overrides(cg.grid_from_document({}), controllers=["pid", "pid-preview"],
                             cases=["breeze-hover", "breeze-waypoints"], seeds=[0])
    specs, notes = cg.plan_campaign(grid)
    assert [(s.case, s.controller) for s in specs] == [
        ("breeze-hover", "pid"), ("breeze-waypoints", "pid"), ("breeze-waypoints", "pid-preview")]
    assert len(notes) == 1 and "pid-preview on breeze-hover" in notes[0]


@pytest.mark.parametrize("change, named", [
    (dict(controllers=["mpc", "mpcc"]), "'mpcc'"),
    (dict(cases=["breeze-hovr"]), "'breeze-hovr'"),
    (dict(airframes=["heavy"]), "'heavy'"),
    (dict(wind_levels=[cg.MAX_LEVEL + 1]), "11"),
])
def test_unknown_names_are_refused_naming_them(change, named):
    base = cg.grid_from_document({"grid": {"controllers": ["mpc"], "cases": ["breeze-hover"],
                                           "seeds": 1}})
    with pytest.raises(cg.GridError, match=named):
        cg.with_overrides(base, **change)


@pytest.mark.parametrize("doc, named", [
    ({"grid": {"controller": ["mpc"]}}, "controller"),
    ({"grids": {}}, "grids"),
    ({"grid": {"seeds": 0}}, "seeds"),
    ({"grid": {"seeds": [1, -2]}}, "-2"),
    ({"grid": {"wind_levels": [1, 11]}}, "11"),
    ({"grid": {"wind_levels": [float("nan")]}}, "nan"),
    ({"run": {"speed_factor": 0, "lockstep": False}}, "speed_factor"),
    ({"run": {"speed_factor": 25}}, "speed_factor"),
    ({"run": {"lockstep": "yes"}}, "lockstep"),
    ({"run": {"retries": True}}, "retries"),
    ({"airframes": {"x": {"params": {"mc_roll_p": 1}}}}, "mc_roll_p"),
    ({"airframes": {"x": {"params": {"MC_ROLL_P": "4"}}}}, "MC_ROLL_P"),
    ({"airframes": {"x": {"mass": 2}}}, "mass"),
    ({"airframes": {"default": {}}}, "default"),
    ({"airframes": {"a b": {}}}, "a b"),
    ({"cases": {"c": {"mission": "square"}}}, "scenario"),
    ({"cases": {"c": {"scenario": "breeze", "mission": "squar"}}}, "squar"),
    ({"cases": {"breeze-hover": {"scenario": "breeze"}}}, "breeze-hover"),
])
def test_bad_grid_documents_are_refused_naming_the_entry(doc, named):
    with pytest.raises(cg.GridError, match=named.replace(" ", r"\ ")):
        cg.grid_from_document(doc, source="g.toml")


def test_no_list_is_refused():
    with pytest.raises(cg.GridError, match="controllers"):
        cg.with_overrides(cg.grid_from_document({"grid": {"cases": ["breeze-hover"]}}))


def test_keys_are_stable_across_processes_and_places_and_follow_content(tmp_path):
    grid_a = write_grid(tmp_path / "a")
    keys_a = [k for k, _ in keyed(cg.plan_campaign(cg.with_overrides(load_grid(str(grid_a))))[0])]
    # the same grid in another folder (files moved with it): the same keys
    shutil.copytree(tmp_path / "a", tmp_path / "b")
    keys_b = [k for k, _ in keyed(cg.plan_campaign(cg.with_overrides(
        load_grid(str(tmp_path / "b" / "grid.toml"))))[0])]
    assert keys_a == keys_b
    # in a fresh interpreter (another hash seed): the same keys
    code = ("import sys; from companion.evaluation.campaign_inputs import keyed, load_grid; "
            "from companion.evaluation.campaign_grid import plan_campaign, with_overrides; "
            "print(' '.join(k for k, _ in keyed(plan_campaign(with_overrides("
            "load_grid(sys.argv[1])))[0])))")
    out = subprocess.run([sys.executable, "-c", code, str(grid_a)], capture_output=True,
                         text=True, check=True, env={"PYTHONHASHSEED": "123",
                                                     "PATH": "/usr/bin:/bin"})
    assert out.stdout.split() == keys_a
    # an edited mission file: the flights of that case get new keys, the others keep theirs
    (tmp_path / "b" / "short.toml").write_text(MISSION.replace("hold_s = 2.0", "hold_s = 3.0"))
    specs_c = cg.plan_campaign(cg.with_overrides(load_grid(str(tmp_path / "b" / "grid.toml"))))[0]
    for (ka, kc), spec in zip(zip(keys_a, [k for k, _ in keyed(specs_c)]), specs_c):
        assert (ka == kc) == (spec.case != "short"), spec.run_id


def test_every_field_that_decides_a_flight_changes_its_key():
    base = cg.plan_campaign(cg.with_overrides(cg.grid_from_document(
        {"grid": {"controllers": ["mpc"], "cases": ["breeze-hover"], "seeds": 1}})))[0][0]
    import dataclasses
    key = cg.flight_key(base, str)
    for change in (dict(seed=1), dict(controller="pid"), dict(wind_level=1.5),
                   dict(speed_factor=1.0), dict(lockstep=not base.lockstep), dict(airframe="x"),
                   dict(plant_args=("--param", "MC_ROLL_P=5")), dict(case="dryden-light-hover")):
        assert cg.flight_key(dataclasses.replace(base, **change), str) != key, change
    assert cg.flight_key(dataclasses.replace(base), str) == key


def test_wind_levels_go_to_the_plant_as_its_wind_scale_paper_cases_too():
    assert cg.MAX_LEVEL == MAX_WIND_SCALE                 # the grid's bound is the plant's
    grid = cg.with_overrides(cg.grid_from_document({}), controllers=["mpc"],
                             cases=["paper-gust", "breeze-hover"], wind_levels=[1.0, 1.5],
                             seeds=[0])
    specs, _ = cg.plan_campaign(grid)
    assert [(s.case, s.wind_level) for s in specs] == [
        ("paper-gust", 1.0), ("paper-gust", 1.5), ("breeze-hover", 1.0), ("breeze-hover", 1.5)]
    assert [wind_scale_args(s) for s in specs] == [
        [], ["--wind-scale", "1.5"], [], ["--wind-scale", "1.5"]]
    assert wind_scale_args(dataclasses.replace(specs[0], wind_level=0.1 + 0.2)) == [
        "--wind-scale", "0.3"]


def test_campaigns_fly_in_lockstep_at_full_speed_unless_told_otherwise():
    lists = {"controllers": ["mpc"], "cases": ["breeze-hover"], "seeds": 1}
    default = cg.with_overrides(cg.grid_from_document({"grid": lists}))
    assert default.lockstep and default.plant_speed_factor == 0.0
    (spec,), _ = cg.plan_campaign(default)
    assert spec.lockstep and spec.speed_factor == 0.0
    # off in the file or on the command line: the plant's own clock, at 2 unless given
    off = cg.grid_from_document({"grid": lists, "run": {"lockstep": False}})
    assert not off.lockstep and off.plant_speed_factor == 2.0
    assert cg.with_overrides(default, lockstep=False).plant_speed_factor == 2.0
    assert cg.with_overrides(default, lockstep=False, speed_factor=3.0).plant_speed_factor == 3.0
    # in lockstep a speed factor caps the speed; 0 without lockstep is refused
    capped = cg.grid_from_document({"grid": lists, "run": {"speed_factor": 2.5}})
    assert capped.lockstep and capped.plant_speed_factor == 2.5
    with pytest.raises(cg.GridError, match="speed_factor"):
        cg.with_overrides(off, speed_factor=0.0)
    # the example grid flies the default
    assert load_grid("example").lockstep and load_grid("example").plant_speed_factor == 0.0


def test_timing_lost_is_a_lockstep_timeout_in_lockstep_and_a_starved_loop_without():
    spec = FlightSpec("breeze-hover", "mpc", 0, 0.0, lockstep=True)
    free = dataclasses.replace(spec, lockstep=False, speed_factor=2.0)
    starved = {"timing_degraded": 1.0, "loop_period_ms_max": 450.0, "loop_late_share": 0.09,
               "lockstep_timeouts": 0.0}
    assert timing_lost(spec, starved) == ""               # lockstep: the loop's clock waits
    assert "timing degraded" in timing_lost(free, starved) and "450 ms" in timing_lost(
        free, starved)
    assert "lockstep timed out 2 times" in timing_lost(spec, starved | {"lockstep_timeouts": 2})
    assert timing_lost(free, {"timing_degraded": 0.0, "lockstep_timeouts": 0.0}) == ""


def _rows_with_a_timeout():
    """Two controllers on seeds 0..3 in lockstep; mpc's seed 3 timed out with a wild figure."""
    rows = []
    for ctl, base in (("mpc", 0.01), ("pid", 0.02)):
        for seed in range(4):
            rows.append({"key": f"{ctl}{seed}", "run_id": f"short--{ctl}--seed{seed}",
                         "case": "short", "wind_level": "1", "airframe": "default",
                         "controller": ctl, "seed": str(seed), "lockstep": "1",
                         "status": "ok", "outcome": "landed", "timing_degraded": "1",
                         "lockstep_timeouts": "0", "rms_3d_m": str(base * (1 + 0.1 * seed)),
                         "flight_log": f"logs/{ctl}{seed}.flight.csv",
                         "truth_log": f"logs/{ctl}{seed}.truth.csv"})
    rows[3] |= {"lockstep_timeouts": "2", "rms_3d_m": "5.0"}
    return rows


def test_a_lockstep_timeout_is_marked_and_left_out_of_the_statistics():
    rows = _rows_with_a_timeout()
    assert [lockstep_timed_out(r) for r in rows] == [False] * 3 + [True] + [False] * 4
    assert not lockstep_timed_out(rows[3] | {"lockstep": "0"})   # no lockstep: no such thing
    md = render_report(rows, metrics=["rms_3d_m"], resamples=500)
    assert "8 flights, 8 landed and measured, 0 failed, 1 with lockstep timeouts (left out " \
           "of the statistics)." in md
    assert "degraded" not in md                           # lockstep rows: no starved-loop case
    assert "## Lockstep timeouts" in md and "| short--mpc--seed3 | 2 | logs/mpc3.flight.csv" in md
    mean_cm = 100 * (0.01 + 0.011 + 0.012) / 3            # seed 3's 5 m left out
    assert f"| short | 1 | default | mpc | 3 (+1 timed out) | {mean_cm:#.3g} |" in md
    assert "| short | 1 | default | pid | 4 |" in md
    # paired on the seeds both flew and kept: 0..2
    assert "| short | 1 | default | mpc | 3 |" in md
    # without lockstep the same rows are degraded flights, counted and kept (as before)
    free = [r | {"lockstep": "0"} for r in rows]
    md = render_report(free, metrics=["rms_3d_m"], resamples=500)
    assert "0 failed, 8 with degraded timing." in md and "Lockstep timeouts" not in md
    assert "| short | 1 | default | mpc | 4 |" in md


def _result(spec, outcome="landed", metrics=None, **summary):
    return FlightResult(spec, outcome, 12.5, metrics if metrics is not None else
                        {"hold_rms_3d_m": 0.0123456789, "rms_3d_m": float("nan")}, "", "",
                        {"attempts": 1, "retried": [], "cpu_s": 3.5, "sim_s": 30.0,
                         "host": "h", **summary})


def test_rows_round_trip_and_a_torn_line_is_cut(tmp_path):
    spec = cg.plan_campaign(cg.with_overrides(load_grid(str(write_grid(tmp_path)))))[0][0]
    row = flight_row("k1", _result(spec), tmp_path)
    assert row["mission"] == "short.toml"          # a user file by name, not this machine's path
    assert row["status"] == "ok" and row["hold_rms_3d_m"] == "0.01234567890"[:12]
    assert row["rms_3d_m"] == "nan" and row["ss_error_3d_m"] == "nan"
    failed = flight_row("k2", _result(spec, "error: boom, \"quoted\"\nline", {}), tmp_path)
    assert failed["status"] == "failed"
    path = tmp_path / "t.csv"
    writer = TableWriter(path)
    writer.append(row)
    writer.append(failed)
    text = path.read_text()
    header, rows, good = parse_table(text)
    assert header == list(COLUMNS) and good == len(text)
    assert [r["key"] for r in rows] == ["k1", "k2"]
    assert rows[1]["outcome"] == 'error: boom, "quoted" line'  # one row, one line
    # a torn last row (cut mid-line) is left out, and cut off when the table is opened again
    path.write_text(text + format_row(row | {"key": "k3"})[:40])
    assert [r["key"] for r in existing_rows(path)] == ["k1", "k2"]
    again = TableWriter(path)
    assert path.read_text() == text and len(again.rows) == 2
    # other columns: refused, not mixed
    path.write_text("a,b\n1,2\n")
    with pytest.raises(TableError, match="other columns"):
        TableWriter(path)


def test_eta_and_engine_choice():
    assert math.isnan(eta_s(0, 10, 5.0))
    assert eta_s(2, 10, 60.0) == pytest.approx(240.0)
    assert choose_engine(None, True) == ("ray", "")
    engine, note = choose_engine(None, False)
    assert engine == "local" and "not installed" in note
    assert choose_engine("local", True) == ("local", "")
    with pytest.raises(EngineUnavailable, match="pip install"):
        choose_engine("ray", False)


def test_bundled_example_is_shipped_as_package_data():
    assert (resources.files("companion") / "campaigns" / "example.toml").is_file()


def short_grid(folder: Path, *, controllers=("mpc",), levels=(1.0,), seeds=1, hold_s=2.0,
               speed_factor=None, lockstep=None, retries=1, extra: str = "") -> Path:
    """A grid of one short hover case ("short": the breeze, a ``hold_s`` hover at 1.5 m) for
    the tests that fly (about 12 simulated s), at the campaign's default run settings (lockstep
    at full speed) unless ``speed_factor`` or ``lockstep`` say otherwise. One retry, as
    campaigns have by default."""
    run = "".join(f"{k} = {v}\n" for k, v in (
        ("speed_factor", speed_factor), ("lockstep", None if lockstep is None
                                         else str(lockstep).lower())) if v is not None)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "short.toml").write_text(MISSION.replace("hold_s = 2.0", f"hold_s = {hold_s}"))
    grid = folder / "grid.toml"
    grid.write_text(f"""
[grid]
controllers = {list(controllers)!r}
cases = ["short"]
wind_levels = {list(levels)!r}
seeds = {seeds}
[run]
{run}retries = {retries}
[cases.short]
scenario = "breeze"
mission = "short.toml"
{extra}""".replace("'", '"'))
    return grid


def test_first_seed_alone_shifts_the_grids_seeds():
    from companion.evaluation import campaign
    parse = campaign._run_parser().parse_args
    assert campaign._grid_from_args(parse(["example", "--seed", "100"])).seeds == tuple(range(100, 106))
    assert campaign._grid_from_args(parse(["example", "--seed", "7", "--seeds", "2"])).seeds == (7, 8)
    assert campaign._grid_from_args(parse(["example"])).seeds == tuple(range(6))
