"""A malformed mission or config file gives a clear error naming the problem, before anything
arms: checked against a live plant, which must never see an arm command."""

import asyncio
import sys
from pathlib import Path

import pytest

from companion.link.plant_process import PlantProcess
from conftest import read_truth

CASES = [
    ("mission.toml", "[[waypoints]]\npos_ned_m = [1.0, 2.0]\n", "--mission",
     "mission mission.toml: waypoints[0].pos_ned_m: expected [north, east, down]"),
    ("mission.plan", '{"fileType": "Plan", "mission": {"plannedHomePosition": [47.4, 8.5, 488],'
                     ' "items": [{"type": "SimpleItem", "command": 84, "frame": 3,'
                     ' "params": [0, 0, 0, 0, 47.4, 8.5, 5]}]}}', "--mission",
     "mission.items[0]: command 84 (NAV_VTOL_TAKEOFF) is not supported"),
    ("square.plan", (Path(__file__).parent / "data" / "plans" / "simple_square.plan").read_text(),
     "--mission", "is outside the configured geofence box"),
    ("app.toml", "[safety]\nsetpoint_timeout_s = -0.5\n", "--config",
     "config app.toml: safety.setpoint_timeout_s: must be > 0"),
    ("app.toml", "[controller.mpc]\nhorizon_steps = 'long'\n", "--config",
     "config app.toml: controller.mpc.horizon_steps"),
]


def test_bad_files_are_refused_before_arming(tmp_path):
    async def refuse(plant, i, name, body, option):
        path = tmp_path / f"case{i}" / name
        path.parent.mkdir()
        path.write_text(body)
        log = path.parent / "flight.csv"
        proc = await asyncio.create_subprocess_exec(
            sys.executable, "-m", "companion", "fly", "--connect", plant.connect_url,
            option, str(path), "--log", str(log), "--quiet",
            stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE)
        out, err = await asyncio.wait_for(proc.communicate(), 30.0)
        return proc.returncode, err.decode(), log.exists()

    async def run():
        async with PlantProcess(speed_factor=2.0, log_path=tmp_path / "plant.csv") as plant:
            # all at once: each is refused before it connects
            results = await asyncio.gather(*(refuse(plant, i, name, body, option)
                                             for i, (name, body, option, _) in enumerate(CASES)))
            await asyncio.sleep(0.3)
        return results

    results = asyncio.run(run())
    for (rc, err, log_exists), (_, _, _, message) in zip(results, CASES):
        assert rc == 2 and message in err, err
        assert not log_exists
    truth = read_truth(tmp_path / "plant.csv")
    assert truth["armed"].max() == 0                      # nothing ever armed the vehicle


@pytest.mark.parametrize("mission", ["paper", "square", "hover"])
def test_fly_help_and_bundled_missions_parse(mission):
    from companion.cli import build_options
    import argparse
    from companion.cli import add_flight_arguments
    p = argparse.ArgumentParser()
    add_flight_arguments(p)
    args = p.parse_args(["--mission", mission, "--rate-hz", "100", "--controller", "pid"])
    options = build_options(args, "udpin://127.0.0.1:14540", None)
    assert options.mission.name == mission and options.controller == "pid"
    assert options.tuning.control_dt_s == pytest.approx(0.01)
