"""The real MAVSDK (mavsdk.asyncio) flies the plant server over UDP on 127.0.0.1.

Connects, reads MPC_THR_HOVER, receives every telemetry topic it needs with sane values and
health flags, arms, streams attitude setpoints, starts offboard, climbs on thrust above hover,
stops offboard, lands and is disarmed by the plant after touchdown.
"""

from __future__ import annotations

import asyncio
import math

import pytest

from server_harness import PlantProcess, free_udp_port

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import Attitude, OffboardAsync
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from mavsdk.plugins.telemetry import FlightMode, LandedState

SPEED = 2.0
HOVER = 1.0 * 9.80665 / 20.0  # bundled quadx: m g / (4 T_max)


class Latest:
    """One task per telemetry topic keeping its latest value (MAVSDK pitfall: one queue each)."""

    def __init__(self, telemetry: TelemetryAsync) -> None:
        self.values: dict[str, object] = {}
        self._tasks = [
            asyncio.create_task(self._keep(name, getattr(telemetry, f"subscribe_{name}")()))
            for name in ("position_velocity_ned", "attitude_euler", "attitude_quaternion",
                         "landed_state", "armed", "flight_mode", "health", "position", "home",
                         "battery", "gps_info", "in_air", "altitude", "odometry", "imu",
                         "raw_gps", "fixedwing_metrics", "health_all_ok")
        ]

    async def _keep(self, name, generator) -> None:
        async for value in generator:
            self.values[name] = value

    async def wait(self, condition, timeout_s: float, what: str):
        deadline = asyncio.get_running_loop().time() + timeout_s
        while asyncio.get_running_loop().time() < deadline:
            try:
                if condition(self.values):
                    return
            except KeyError:
                pass
            await asyncio.sleep(0.02)
        raise AssertionError(f"timed out waiting for {what}; latest: { {k: str(v)[:120] for k, v in self.values.items()} }")

    def cancel(self) -> None:
        for task in self._tasks:
            task.cancel()


async def _fly(listen_port: int) -> dict:
    config = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
    async with Mavsdk(config) as mavsdk:
        await mavsdk.add_any_connection(f"udpin://127.0.0.1:{listen_port}")
        system = await mavsdk.first_autopilot(10.0)
        assert system is not None, "MAVSDK did not discover the plant"
        param = ParamAsync(system)
        telemetry = TelemetryAsync(system)
        action = ActionAsync(system)
        offboard = OffboardAsync(system)
        latest = Latest(telemetry)
        try:
            hover = await param.get_param_float("MPC_THR_HOVER")
            assert hover == pytest.approx(HOVER, abs=1e-5)
            assert await param.get_param_float("COM_OF_LOSS_T") == pytest.approx(1.0)
            assert await param.get_param_int("COM_OBL_RC_ACT") == 0  # INT32, bytewise

            await latest.wait(lambda v: all(k in v for k in (
                "position_velocity_ned", "attitude_euler", "attitude_quaternion", "landed_state",
                "armed", "flight_mode", "health", "position", "home", "battery", "gps_info",
                "altitude", "odometry", "imu", "raw_gps", "fixedwing_metrics")),
                8.0, "every telemetry topic")
            await latest.wait(lambda v: v["health"].is_home_position_ok
                              and v["health"].is_global_position_ok
                              and v["health"].is_local_position_ok, 8.0, "position health")
            v = latest.values
            health = v["health"]
            assert health.is_gyrometer_calibration_ok and health.is_accelerometer_calibration_ok
            assert health.is_magnetometer_calibration_ok and health.is_armable
            pos = v["position_velocity_ned"].position
            assert abs(pos.north_m) < 1e-3 and abs(pos.east_m) < 1e-3 and abs(pos.down_m) < 1e-3
            euler = v["attitude_euler"]
            assert abs(euler.roll_deg) < 0.1 and abs(euler.pitch_deg) < 0.1
            q = v["attitude_quaternion"]
            assert math.isclose(q.w ** 2 + q.x ** 2 + q.y ** 2 + q.z ** 2, 1.0, abs_tol=1e-5)
            assert v["landed_state"] == LandedState.ON_GROUND and v["armed"] is False
            assert v["flight_mode"] == FlightMode.HOLD
            assert v["position"].latitude_deg == pytest.approx(47.397742, abs=1e-6)
            assert v["position"].absolute_altitude_m == pytest.approx(488.0, abs=0.01)
            assert v["home"].longitude_deg == pytest.approx(8.545594, abs=1e-6)
            assert 14.0 < v["battery"].voltage_v < 17.5 and v["battery"].remaining_percent > 90
            assert v["gps_info"].num_satellites >= 8
            assert v["raw_gps"].absolute_altitude_m == pytest.approx(488.0, abs=0.01)
            assert abs(v["altitude"].altitude_relative_m) < 1e-3
            assert v["altitude"].altitude_amsl_m == pytest.approx(488.0, abs=0.01)
            assert v["imu"].acceleration_frd.down_m_s2 == pytest.approx(-9.80665, abs=1e-3)
            assert abs(v["odometry"].q.w - 1.0) < 1e-6 and abs(v["odometry"].position_body.z_m) < 1e-3
            assert v["fixedwing_metrics"].throttle_percentage == pytest.approx(0.0)
            await latest.wait(lambda v: v.get("health_all_ok") is True, 5.0, "health_all_ok")

            # SET_MESSAGE_INTERVAL through MAVSDK: LOCAL_POSITION_NED from 30 to 50 Hz (sim)
            await telemetry.set_rate_position_velocity_ned(50.0)
            count = 0
            async def count_positions():
                nonlocal count
                async for _ in telemetry.subscribe_position_velocity_ned():
                    count += 1
            counter = asyncio.create_task(count_positions())
            await asyncio.sleep(1.0)
            counter.cancel()
            assert 50 * SPEED * 0.8 < count < 50 * SPEED * 1.2

            await action.arm()
            await latest.wait(lambda v: v["armed"] is True, 5.0, "armed in HEARTBEAT")
            await offboard.set_attitude(Attitude(0.0, 0.0, 0.0, 0.3))
            await asyncio.sleep(1.2 / SPEED + 0.3)  # > 1 s (sim) of setpoints before start()
            await offboard.start()
            await latest.wait(lambda v: v["flight_mode"] == FlightMode.OFFBOARD, 5.0, "OFFBOARD")
            await offboard.set_attitude(Attitude(0.0, 0.0, 0.0, 0.65))
            await latest.wait(lambda v: v["position_velocity_ned"].position.down_m < -2.0, 10.0,
                              "a climb above 2 m")
            climb = latest.values["position_velocity_ned"].velocity.down_m_s
            await latest.wait(lambda v: v["landed_state"] == LandedState.IN_AIR, 5.0, "in air")
            await offboard.set_attitude(Attitude(0.0, 0.0, 0.0, HOVER))
            await offboard.stop()
            await latest.wait(lambda v: v["flight_mode"] == FlightMode.HOLD, 5.0, "HOLD")
            await action.land()
            await latest.wait(lambda v: v["flight_mode"] == FlightMode.LAND, 5.0, "LAND")
            await latest.wait(lambda v: v["landed_state"] == LandedState.ON_GROUND, 20.0,
                              "touchdown")
            await action.disarm()  # accepted on the ground (or already done by COM_DISARM_LAND)
            await latest.wait(lambda v: v["armed"] is False, 10.0, "disarmed after landing")
            return {"climb_mps": climb}
        finally:
            latest.cancel()


def test_mavsdk_connects_arms_flies_offboard_and_lands(tmp_path):
    listen_port = free_udp_port()
    log = tmp_path / "truth.csv"
    with PlantProcess("--speed-factor", str(SPEED), offboard_remote_port=listen_port,
                      gcs_remote_port=free_udp_port(), log_path=log) as plant:
        result = asyncio.run(asyncio.wait_for(_fly(listen_port), 60.0))
        assert plant.stop() == 0
    assert result["climb_mps"] < -0.3  # climbing (NED down velocity negative)
    lines = [line for line in log.read_text().splitlines() if not line.startswith("#")]
    header = lines[0].split(",")
    rows = [dict(zip(header, line.split(","))) for line in lines[1:]]
    modes = {row["mode"] for row in rows}
    assert {"AUTO.LOITER", "OFFBOARD", "AUTO.LAND"} <= modes
    assert max(-float(row["pos_d_m"]) for row in rows) > 2.0
    assert int(rows[-1]["sp_rx_count"]) > 20 and rows[-1]["armed"] == "0"
    assert rows[-1]["landed"] == "1"


async def _arm_through_mavsdk(listen_port: int) -> tuple[bool, float]:
    """Connect, read a parameter, try to arm: (arm accepted, MPC_THR_HOVER)."""
    from mavsdk.asyncio.plugins.action import ActionError
    config = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
    async with Mavsdk(config) as mavsdk:
        await mavsdk.add_any_connection(f"udpin://127.0.0.1:{listen_port}")
        system = await mavsdk.first_autopilot(10.0)
        assert system is not None, "MAVSDK did not discover the plant"
        hover = -1.0
        try:
            hover = await asyncio.wait_for(ParamAsync(system).get_param_float("MPC_THR_HOVER"), 5.0)
        except Exception:  # a dropped request: MAVSDK times out or raises its ParamError
            pass
        try:
            await asyncio.wait_for(ActionAsync(system).arm(), 8.0)
            return True, hover
        except (ActionError, asyncio.TimeoutError):
            return False, hover


@pytest.mark.parametrize("sign_cfg", [0, 2])
def test_mavsdk_against_a_signing_plant(tmp_path, sign_cfg):
    """MAVSDK 4.1 cannot sign: it reads a signed vehicle's telemetry, and with signing required
    (MAV_SIGN_CFG 2) its commands and parameter requests are dropped."""
    key = tmp_path / "key.bin"
    key.write_bytes(bytes(range(32)))
    listen_port = free_udp_port()
    with PlantProcess("--signing-key-file", str(key), "--param", f"MAV_SIGN_CFG={sign_cfg}",
                      offboard_remote_port=listen_port, gcs_remote_port=free_udp_port()) as plant:
        armed, hover = asyncio.run(asyncio.wait_for(_arm_through_mavsdk(listen_port), 40.0))
        assert plant.stop() == 0
    if sign_cfg == 0:
        assert armed and hover == pytest.approx(HOVER, abs=1e-5)
    else:
        assert not armed and hover == -1.0
        assert " 0 unsigned" not in plant.stderr  # it did drop MAVSDK's frames
