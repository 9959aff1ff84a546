"""Ctrl-C (SIGINT) or SIGTERM to a `companion fly` process mid-flight: hold, stop streaming,
land, disarm, close the log — never just vanish."""

import asyncio
import signal
import sys
import time

import pytest

from companion.evaluation.logs import read_flight_log
from companion.link.plant_process import PlantProcess
from conftest import SPEED, modes_after, read_truth


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_signal_mid_flight_holds_lands_and_closes_the_log(tmp_path, sig):
    config = tmp_path / "app.toml"
    config.write_text("[safety]\nabort_action = \"hold\"\nhold_before_land_s = 1.0\n")
    log = tmp_path / "flight.csv"

    async def run():
        async with PlantProcess(speed_factor=SPEED, log_path=tmp_path / "plant.csv") as plant:
            proc = await asyncio.create_subprocess_exec(
                sys.executable, "-m", "companion", "fly", "--connect", plant.connect_url,
                "--mission", "hover", "--config", str(config), "--log", str(log), "--quiet",
                stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE)
            try:
                deadline = time.monotonic() + 60.0
                while time.monotonic() < deadline:          # wait until it is flying the mission
                    if log.exists() and ",mission," in log.read_text():
                        break
                    await asyncio.sleep(0.1)
                else:
                    raise AssertionError("companion never reached the mission phase")
                await asyncio.sleep(0.5)
                proc.send_signal(sig)
                out, err = await asyncio.wait_for(proc.communicate(), 60.0)
            finally:
                if proc.returncode is None:
                    proc.kill()
                    await proc.wait()
            return proc.returncode, out.decode(), err.decode(), plant.log_path

    rc, out, err, truth_path = asyncio.run(run())
    assert rc == 1, (out, err)                            # not a normal landing ...
    assert "outcome: interrupted" in out, (out, err)      # ... but an orderly one
    assert "Traceback" not in err
    truth = read_truth(truth_path)
    t_off = truth["t_s"][truth["mode"] == "OFFBOARD"][0]
    assert modes_after(truth, t_off)[:3] == ["OFFBOARD", "AUTO.LOITER", "AUTO.LAND"]
    assert truth["landed"][-1] == 1 and truth["armed"][-1] == 0
    sidecar = log.with_name(log.stem + ".meta.txt").read_text()
    assert sidecar.rstrip().endswith("outcome: interrupted")   # the log was closed properly
    assert log.read_text().endswith("\n")                      # ... after a whole last row
    flight = read_flight_log(log)
    assert "hold" in set(flight["phase"]) and flight["phase"][-1] == "land"
