"""An unhealthy vehicle: `companion fly` refuses to arm unless `--force`.

The plant starts with SYS_FAILURE_EN=1 and a "ground station" injects a gyro failure with
MAVSDK's failure plugin (MAV_CMD_INJECT_FAILURE on the plant's GCS link), as one would on
PX4 SITL; then `companion fly` runs as a subprocess on the offboard link.
"""

from __future__ import annotations

import asyncio
import sys

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.failure import FailureAsync, FailureType, FailureUnit
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

from companion.link.plant_process import PlantProcess
from conftest import SPEED, read_truth

SHORT_MISSION = """[mission]
name = "short hop"

[[waypoints]]
pos_ned_m = [0.0, 0.0, -1.0]
hold_s = 0.5
"""
# preflight_timeout_s also bounds the wait for a failed health check to clear (5 s by default)
FAST_CONFIG = ("[flight]\nstart_settle_s = 0.5\npreflight_timeout_s = 3.0\n"
               "[safety]\nhold_before_land_s = 0.5\n")


async def inject_from_ground_station(plant: PlantProcess, unit: FailureUnit) -> None:
    """Inject `unit` OFF as a ground station would, and wait until MAVSDK's health shows it."""
    station = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        await station.add_any_connection(f"udpin://127.0.0.1:{plant.gcs_port}")
        system = await station.first_autopilot(10.0)
        assert system is not None, "no autopilot on the GCS link"
        await FailureAsync(system).inject(unit, FailureType.OFF, 0)
        async for health in TelemetryAsync(system).subscribe_health():
            if not health.is_armable:
                break
    finally:
        station.destroy()


async def fly_with_gyro_failure(tmp_path, *fly_args: str):
    """(exit code, stdout, stderr, ground truth) of `companion fly` after a gyro failure."""
    mission = tmp_path / "short.toml"
    mission.write_text(SHORT_MISSION)
    config = tmp_path / "app.toml"
    config.write_text(FAST_CONFIG)
    async with PlantProcess(speed_factor=SPEED, log_path=tmp_path / "plant.csv",
                            extra_args=["--param", "SYS_FAILURE_EN=1"]) as plant:
        await asyncio.wait_for(inject_from_ground_station(plant, FailureUnit.SENSOR_GYRO), 15.0)
        proc = await asyncio.create_subprocess_exec(
            sys.executable, "-m", "companion", "fly", "--connect", plant.connect_url,
            "--mission", str(mission), "--config", str(config),
            "--log", str(tmp_path / "flight.csv"), "--quiet", *fly_args,
            stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE)
        try:
            out, err = await asyncio.wait_for(proc.communicate(), 90.0)
        finally:
            if proc.returncode is None:
                proc.kill()
                await proc.wait()
        await asyncio.sleep(0.2)    # the plant flushes its log when it stops
        truth_path = plant.log_path
    return proc.returncode, out.decode(), err.decode(), read_truth(truth_path)


def test_gyro_failure_refuses_to_arm_and_names_the_check(tmp_path):
    rc, out, err, truth = asyncio.run(fly_with_gyro_failure(tmp_path))
    assert rc == 1, (out, err)
    assert "refused: vehicle not healthy" in out, (out, err)
    assert "gyro (is_gyrometer_calibration_ok false)" in out
    assert "PX4 pre-arm checks (is_armable false)" in out
    assert "accelerometer" not in out                  # only what failed is named
    assert "--force" in out
    assert "Traceback" not in err
    assert truth["armed"].max() == 0                   # the vehicle never armed


def test_gyro_failure_with_force_arms_and_flies(tmp_path):
    rc, out, err, truth = asyncio.run(fly_with_gyro_failure(tmp_path, "--force"))
    assert rc == 0, (out, err)
    assert "outcome: landed" in out, (out, err)
    assert "health checks failed (gyro (is_gyrometer_calibration_ok false)" in out
    assert "arming anyway (--force)" in out
    assert truth["armed"].max() == 1
    assert -truth["pos_d_m"].min() > 0.8               # it climbed to the 1 m waypoint
    assert truth["landed"][-1] == 1 and truth["armed"][-1] == 0
