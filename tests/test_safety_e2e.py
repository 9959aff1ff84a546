"""Safety behaviour over the real link (real MAVSDK, real plant server, 127.0.0.1):
yield to a ground station, watchdog on a frozen loop, vehicle vanishing, geofence."""

import asyncio
import time

import numpy as np

from companion.flight.runner import FlightOptions, fly
from companion.evaluation.logs import read_flight_log
from companion.flight.mission import load_mission
from companion.link.plant_process import PlantProcess
from conftest import (PX4_MAIN_AUTO, PX4_SUB_AUTO_LAND, SPEED, GroundStation, RecordingUI,
                      UdpSniffer, fast_config, fly_on_plant, modes_after, read_truth,
                      takeoff_point)

SET_ATTITUDE_TARGET = 82


def _first(truth, mask):
    idx = np.flatnonzero(mask)
    assert idx.size, "expected condition never happened in the ground truth"
    return int(idx[0])


def test_ground_station_mode_switch_makes_the_companion_yield(tmp_path):
    async def side(plant, ui):
        await ui.when(lambda s: s.phase == "mission" and s.mission_t_s > 1.0)
        gcs = GroundStation(plant.gcs_port)
        try:
            result = await asyncio.to_thread(gcs.set_mode, PX4_MAIN_AUTO, PX4_SUB_AUTO_LAND)
        finally:
            gcs.close()
        return result

    summary, plant, ack = asyncio.run(fly_on_plant(tmp_path, mission="hover", side=side))
    assert ack == 0                                            # MAV_RESULT_ACCEPTED
    assert summary.outcome == "yielded: mode switched to AUTO.LAND by another client"
    assert any("stopped commanding, yielding" in e for e in summary.events)
    truth = read_truth(plant.log_path)
    i = _first(truth, truth["mode"] == "AUTO.LAND")
    t_switch = truth["t_s"][i]
    # The companion did not fight: LAND until touchdown, never OFFBOARD again ...
    assert modes_after(truth, t_switch)[0] == "AUTO.LAND"
    assert "OFFBOARD" not in modes_after(truth, t_switch)
    # ... and stopped sending within a heartbeat period plus margin (1 Hz vehicle time).
    late = truth["sp_rx_count"][truth["t_s"] > t_switch + 1.6]
    assert late.size and np.all(late == late[0])
    assert truth["landed"][-1] == 1 and truth["armed"][-1] == 0 and summary.landed


def test_a_vehicle_failsafe_is_reported_as_a_failsafe(tmp_path):
    # COM_OF_LOSS_T of 0 s: PX4's first 10 Hz failsafe check finds the last setpoint stale and
    # starts the offboard-loss failsafe, POSCTL without RC: the plant's HEARTBEAT says CRITICAL.
    # (At 20 ms it depended on the phase of the 50 ms setpoint grid against the 100 ms check
    # grid: a flight whose setpoints all came within 20 ms before a check never lost offboard.)
    async def side(plant, ui):
        await ui.when(lambda s: s.phase == "mission" and s.mission_t_s > 1.0)
        gcs = GroundStation(plant.gcs_port)
        try:
            await asyncio.to_thread(gcs.set_param_float, "COM_OF_LOSS_T", 0.0)
        finally:
            gcs.close()

    summary, plant, _ = asyncio.run(fly_on_plant(tmp_path, mission="hover", side=side))
    assert summary.outcome.startswith("yielded: vehicle failsafe, PX4 switched to POSCTL"), \
        summary.outcome
    assert any("vehicle failsafe" in e for e in summary.events)
    truth = read_truth(plant.log_path)
    # PX4 would leave the failsafe if setpoints came back: once the companion has seen the
    # heartbeat (1 Hz) it sends nothing more, and the vehicle stays in POSCTL until disarmed.
    onset = _first(truth, truth["failsafe"] == 1)
    t_onset = truth["t_s"][onset]
    assert modes_after(truth, t_onset)[0] == "POSCTL"
    after = (truth["t_s"] > t_onset + 1.6)
    late = truth["sp_rx_count"][after]
    assert late.size and np.all(late == late[0])
    assert not np.any(after & (truth["armed"] > 0.5) & (truth["mode"] != "POSCTL"))
    assert truth["landed"][-1] == 1 and truth["armed"][-1] == 0 and summary.landed


def test_frozen_control_loop_trips_the_watchdog_and_the_plant_holds(tmp_path):
    ui = RecordingUI()
    frozen = {}

    def freeze(status):     # a UI that hangs the event loop (and so the control loop) once
        if status.phase == "mission" and status.mission_t_s > 1.0 and not frozen:
            frozen["wall"] = time.monotonic()
            time.sleep(2.0)                                    # = 4 s of vehicle time

    ui.hook = freeze
    summary, plant, _ = asyncio.run(fly_on_plant(tmp_path, mission="hover", ui=ui))
    assert frozen
    assert summary.outcome.startswith("aborted: watchdog: no fresh controller output")
    truth = read_truth(plant.log_path)
    flight = read_flight_log(summary.log_path)
    offboard = _first(truth, truth["mode"] == "OFFBOARD")
    i = offboard + _first(truth, truth["mode"][offboard:] == "AUTO.LOITER")
    t_hold = truth["t_s"][i]
    sent = (flight["sent"] == 1) & (flight["vehicle_time_s"] < t_hold)
    t_fresh = flight["vehicle_time_s"][sent][-1]          # the last fresh controller output
    # While the loop was frozen MAVSDK kept re-sending that setpoint on its own (stale) ...
    during = (truth["t_s"] > t_fresh + 0.1) & (truth["t_s"] < t_hold)
    assert np.any(np.diff(truth["sp_rx_count"][during]) > 0)
    # ... until the watchdog (0.5 s) stopped it: not PX4's offboard-loss failsafe (1 s).
    assert 0.45 < t_hold - t_fresh < 0.95, (t_hold, t_fresh)
    assert truth["failsafe"][i] == 0
    # No stale setpoint after the stop, the vehicle held its position, then landed.
    after = truth["t_s"] >= t_hold
    assert np.all(truth["sp_rx_count"][after] == truth["sp_rx_count"][i])
    hold = after & (truth["t_s"] < t_hold + 3.0)
    assert np.ptp(truth["pos_d_m"][hold]) < 0.3
    assert modes_after(truth, t_hold)[:2] == ["AUTO.LOITER", "AUTO.LAND"]
    assert truth["landed"][-1] == 1 and truth["armed"][-1] == 0


def test_vehicle_vanishing_stops_the_stream_and_the_companion_reattaches(tmp_path):
    async def run():
        config = fast_config(safety={"reattach_timeout_s": 20.0})
        ui = RecordingUI()
        plant = PlantProcess(speed_factor=SPEED, log_path=tmp_path / "plant.csv")
        await plant.start()
        second = None
        try:
            options = FlightOptions(connect_url=plant.connect_url, mission=load_mission("hover"),
                                    log_path=tmp_path / "flight.csv", config=config,
                                    tuning=config.tuning)
            flight = asyncio.create_task(fly(options, ui=ui))
            await ui.when(lambda s: s.phase == "mission" and s.mission_t_s > 1.0)
            killed = time.monotonic()
            plant.kill()
            await plant.stop()
            # Listen where the companion's setpoints go (the dead plant's port).
            sniffer = UdpSniffer(plant.plant_offboard_port)
            try:
                await ui.when(lambda s: any("telemetry lost" in e for e in ui.events), 10.0)
                reported = time.monotonic()
                detected_after_s = reported - killed
                await asyncio.sleep(1.0)
                before = sniffer.count(SET_ATTITUDE_TARGET)
                after = sniffer.count(SET_ATTITUDE_TARGET, after_s=reported + 0.05)
            finally:
                sniffer.close()
            # The vehicle comes back on the same ports (a restarted simulator).
            second = PlantProcess(speed_factor=SPEED, log_path=tmp_path / "plant2.csv",
                                  offboard_port=plant.offboard_port,
                                  plant_offboard_port=plant.plant_offboard_port)
            await second.start()
            summary = await asyncio.wait_for(flight, 60.0)
            return summary, before, after, ui, detected_after_s
        finally:
            await plant.stop()
            if second is not None:
                await second.stop()

    summary, before, after, ui, detected_after_s = asyncio.run(run())
    # reported telemetry_timeout_s (1 s of vehicle time: 1 / SPEED wall s) after the vehicle
    # went silent, not after MAVSDK's ~2-3 s timeouts; 0.1 s for the control step and polling
    assert detected_after_s <= 1.0 / SPEED + 0.1, detected_after_s
    assert before > 0          # MAVSDK kept re-sending to the dead vehicle until we stopped it
    assert after == 0          # ... and nothing after the loss was reported
    assert summary.outcome.startswith("aborted: telemetry lost")
    assert summary.outcome.endswith("vehicle returned")
    assert any("link: vehicle back" in e for e in summary.events)
    assert summary.landed      # the restarted vehicle is on the ground


def test_leaving_the_geofence_aborts_to_hold(tmp_path):
    # Every waypoint is inside the box (a mission that is not is refused before arming); the
    # breeze from the west pushes the plain MPC 0.1-0.2 m east of its reference, out of it.
    config = fast_config(geofence={"east_m": [-50.0, 0.05]})
    summary, plant, _ = asyncio.run(fly_on_plant(tmp_path, mission="hover", config=config,
                                                 scenario="breeze"))
    assert summary.outcome == "aborted: geofence breach", summary.events
    truth = read_truth(plant.log_path)
    offboard = _first(truth, truth["mode"] == "OFFBOARD")
    t_off = truth["t_s"][offboard]
    assert modes_after(truth, t_off)[:3] == ["OFFBOARD", "AUTO.LOITER", "AUTO.LAND"]
    breach = _first(truth, (truth["pos_e_m"] - takeoff_point(truth)[1] > 0.05)
                    & (truth["mode"] == "OFFBOARD"))
    left = _first(truth, (truth["t_s"] > t_off) & (truth["mode"] == "AUTO.LOITER"))
    assert 0.0 < truth["t_s"][left] - truth["t_s"][breach] < 0.5   # held within a few steps
    assert truth["landed"][-1] == 1 and truth["armed"][-1] == 0
