"""The campaign's pure parts: the grid file, the flights it plans and their keys, wind levels,
the table's rows, the engine choice. No flight here (tests/test_campaign.py flies)."""

from __future__ import annotations

import math
import shutil
import subprocess
import sys
import tomllib
from importlib import resources
from pathlib import Path

import pytest

from companion.evaluation import campaign_grid as cg
from companion.evaluation.campaign import eta_s
from companion.evaluation.campaign_inputs import keyed, load_grid
from companion.evaluation.campaign_engine import EngineUnavailable, choose_engine
from companion.evaluation.campaign_table import (COLUMNS, TableError, TableWriter,
                                                 existing_rows, flight_row, format_row,
                                                 parse_table)
from companion.evaluation.cases import FlightResult
from companion.evaluation.wind_levels import (ScalingError, scale_scenario, scenario_document,
                                              scenario_toml)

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
    (dict(cases=["paper-gust"], wind_levels=[1.5]), "paper-gust"),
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
    ({"run": {"speed_factor": 0}}, "speed_factor"),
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
                   dict(speed_factor=1.0), dict(lockstep=True), dict(airframe="x"),
                   dict(plant_args=("--param", "MC_ROLL_P=5")), dict(case="dryden-light-hover")):
        assert cg.flight_key(dataclasses.replace(base, **change), str) != key, change
    assert cg.flight_key(dataclasses.replace(base), str) == key


@pytest.mark.parametrize("scenario, field, base", [
    ("breeze", "velocity_ned_mps", [0.0, 3.0, 0.0]),
    ("paper-constant", "force_ned_n", [0.1, 0.1, -0.1]),
    ("paper-gust", "force_ned_n", [0.5, 0.5, -0.5]),
    ("paper-gaussian", "sigma_force_ned_n", [0.1, 0.1, 0.1]),
    ("dryden-moderate", "wind_speed_20ft_mps", 4.5),
])
def test_wind_level_scales_magnitudes_only(scenario, field, base):
    doc = scenario_document(scenario)
    scaled = scale_scenario(doc, 1.5)
    (wind,) = scaled["wind"]
    expected = [1.5 * v for v in base] if isinstance(base, list) else 1.5 * base
    assert wind[field] == pytest.approx(expected)
    for key, value in doc["wind"][0].items():  # times, directions, models untouched
        if key != field:
            assert wind[key] == value
    assert scaled["name"] == f"{scenario}-x1.5"
    assert tomllib.loads(scenario_toml(scaled)) == scaled  # the file says what was meant


def test_wind_level_refuses_what_it_cannot_scale():
    with pytest.raises(ScalingError, match="gust_speed_mps"):
        scale_scenario({"wind": [{"model": "constant", "gust_speed_mps": 3}]}, 2.0)
    with pytest.raises(ScalingError, match="wind level"):
        scale_scenario(scenario_document("breeze"), -1.0)
    assert scale_scenario(scenario_document("calm"), 3.0)["wind"] == []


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


def short_grid(folder: Path, *, controllers=("mpc",), levels=(1.0,), seeds=1, hold_s=4.0,
               speed_factor=3.0, retries=1, extra: str = "") -> Path:
    """A grid of one short hover case ("short": the breeze, a ``hold_s`` hover at 1.5 m) for
    the tests that fly (about 16 simulated s, 6 wall s a flight at speed 3). One retry, as
    campaigns have by default: a flight starved by a loaded machine is flown again."""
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
speed_factor = {speed_factor}
retries = {retries}
[cases.short]
scenario = "breeze"
mission = "short.toml"
{extra}""".replace("'", '"'))
    return grid
