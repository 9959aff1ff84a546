"""PX4 SITL itself, and the plant held to PX4 SITL's hover figures.

Opt-in (marker ``px4``): with ``PX4_SITL_DIR`` naming a PX4 build directory that holds
``start-px4-sih.sh`` and ``src/build/px4_sitl_default/bin/px4``, each test starts PX4 SITL (SIH
quadx, ``FRESH=1``: airframe defaults; its log in the test's tmp_path), flies it over the
offboard link (PX4 sends to UDP 14540) and always stops it. Without it they are skipped, saying
why. They check that PX4 SITL still matches its own recording (``sitl_plant/reference/``: the
attitude probe's t10/t63/t90 within ±15 % of the recorded median, overshoot within 5 points)
and measure its hover: take-off (MAV_CMD_NAV_TAKEOFF), hold, LAND.

The same take-off-and-hold check, with the same bounds, runs against the bundled plant in every
test run (not opt-in): the plant's hover thrust, its own position controller holding the
take-off altitude, must be PX4 SITL's.

Hover figures, from ATTITUDE_TARGET.thrust (the collective thrust setpoint; PX4 streams it at
10 Hz on the onboard link) and LOCAL_POSITION_NED (30 Hz) over ``HOLD_S`` of vehicle time, from
``SETTLE_S`` after the vehicle reports AUTO.LOITER (take-off done):

* median thrust within ``HOVER_THRUST_RANGE`` (0.486..0.498; m·g / (4·SIH_T_MAX) = 0.4903);
* altitude peak-to-peak within ``ALTITUDE_P2P_MAX_M``.

Why a 10 s hold and a 0.5 m bound (measured with ``PX4_SITL_DIR=... pytest -s`` on this file and
in two 15 s holds): PX4 SITL's height estimate (EKF2 on SIH's simulated baro and GPS) wanders
by 0.3 m over 10 s, and the vehicle follows it against SIH's strong drag (1 N per m/s on 1 kg),
so its thrust setpoint wanders too: in the 15 s holds, medians over 5 s windows ranged
0.481..0.496, over 10 s windows 0.487..0.495. PX4 SITL: median 0.4892, peak-to-peak 0.33 m over the 10 s
(0.28..0.33 m over 10 s from 2 s on in the 15 s holds); the plant (true state, no sensor noise): 0.4903 and 0.03 m.
0.5 m is 1.5× PX4's worst; a vehicle with a wrong hover thrust or a winding altitude integrator
drifts by more within the hold.
"""

from __future__ import annotations

import math
import os
import signal
import socket
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from server_harness import MavClient, PlantProcess, free_udp_port, free_udp_socket
from sitl_plant.step_response import figures_of, median_figures, probe_steps, reference_records

START_SCRIPT = "start-px4-sih.sh"
PX4_BINARY = Path("src") / "build" / "px4_sitl_default" / "bin" / "px4"
PX4_OFFBOARD_PORT = 14540
"""Where PX4 SITL's offboard (onboard-mode) link sends."""

TIME_TOLERANCE = 0.15
OVERSHOOT_TOLERANCE_PTS = 5.0
HOVER_THRUST_RANGE = (0.486, 0.498)
ALTITUDE_P2P_MAX_M = 0.5
SETTLE_S = 3.0
HOLD_S = 10.0
TAKEOFF_ALT_M = 2.5
"""MIS_TAKEOFF_ALT's default, on PX4 and on the plant (NAV_TAKEOFF with altitude NaN)."""
ALTITUDE_TOLERANCE_M = 0.5
"""Around MIS_TAKEOFF_ALT: PX4 SITL held 2.33..2.38 m above where it armed (its estimate), the
plant 2.50 m."""

PX4_MAIN_AUTO, PX4_SUB_LOITER = 4, 3


def _why_px4_missing() -> str | None:
    """None if PX4_SITL_DIR names a usable PX4 build, else why the px4 tests are skipped."""
    where = os.environ.get("PX4_SITL_DIR")
    if not where:
        return "PX4 SITL not available: set PX4_SITL_DIR to a PX4 build dir with " \
               f"{START_SCRIPT} and {PX4_BINARY}"
    root = Path(where)
    for need in (root / START_SCRIPT, root / PX4_BINARY):
        if not os.access(need, os.X_OK):
            return f"PX4 SITL not available: PX4_SITL_DIR={where} has no executable {need.name} " \
                   f"({need.relative_to(root)})"
    return None


PX4_MISSING = _why_px4_missing()
requires_px4 = pytest.mark.skipif(PX4_MISSING is not None, reason=PX4_MISSING or "")


def _px4_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
        return "px4" in Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace")
    except (OSError, ValueError):
        return False


def _running_px4(pidfile: Path) -> int | None:
    try:
        pid = int(pidfile.read_text().strip())
    except (OSError, ValueError):
        return None
    return pid if _px4_alive(pid) else None


def _stop_px4(pid: int, timeout_s: float = 15.0) -> None:
    """SIGTERM the PX4 this test started; SIGKILL if it has not gone within ``timeout_s``."""
    try:
        os.kill(pid, signal.SIGTERM)
    except ProcessLookupError:
        return
    deadline = time.monotonic() + timeout_s
    while _px4_alive(pid) and time.monotonic() < deadline:
        time.sleep(0.1)
    if _px4_alive(pid):
        os.kill(pid, signal.SIGKILL)


@pytest.fixture
def px4_sitl(tmp_path):
    """A fresh PX4 SITL (SIH quadx, airframe defaults), ready for take-off; stopped afterwards
    whatever happens. Yields its log file."""
    root = Path(os.environ["PX4_SITL_DIR"])
    pidfile = root / "px4.pid"
    other = _running_px4(pidfile)
    if other is not None:
        pytest.fail(f"PX4 SITL is already running (PID {other}); one instance at a time")
    log = tmp_path / "px4.log"
    pid = None
    try:
        done = subprocess.run([str(root / START_SCRIPT), str(log)], env=dict(os.environ, FRESH="1"),
                              capture_output=True, text=True, timeout=120)
        pid = _running_px4(pidfile)
        if done.returncode != 0 or pid is None:
            pytest.fail(f"PX4 SITL did not start ({done.returncode}): {done.stdout}{done.stderr}")
        yield log
    finally:
        pid = pid if pid is not None else _running_px4(pidfile)
        if pid is not None:
            _stop_px4(pid)


# --- the take-off-and-hold check, the same for PX4 SITL and the plant -------------------------

@dataclass
class HoverFlight:
    """What a take-off, hold and landing showed (vehicle time, s)."""

    thrust: list[tuple[float, float]] = field(default_factory=list)
    """ATTITUDE_TARGET: (time_boot_s, thrust) over the whole flight."""
    z: list[tuple[float, float]] = field(default_factory=list)
    """LOCAL_POSITION_NED: (time_boot_s, z NED m) over the whole flight."""
    ground_z_m: float = math.nan
    """LOCAL_POSITION_NED z when it armed (PX4's EKF origin is not the ground)."""
    hold_start_s: float = math.nan
    hold_end_s: float = math.nan
    landed: bool = False
    events: list[str] = field(default_factory=list)

    def window(self, rows: list[tuple[float, float]]) -> np.ndarray:
        a = np.array(rows)
        return a[(a[:, 0] >= self.hold_start_s) & (a[:, 0] < self.hold_end_s), 1]

    @property
    def hover_thrust(self) -> float:
        return float(np.median(self.window(self.thrust)))

    @property
    def altitude_p2p_m(self) -> float:
        z = self.window(self.z)
        return float(z.max() - z.min())

    @property
    def altitude_m(self) -> float:
        """Median height above where it armed over the hold."""
        return float(self.ground_z_m - np.median(self.window(self.z)))

    def summary(self) -> str:
        return (f"hover thrust median {self.hover_thrust:.4f} "
                f"({len(self.window(self.thrust))} ATTITUDE_TARGET), altitude "
                f"{self.altitude_m:.3f} m, peak-to-peak {self.altitude_p2p_m:.3f} m "
                f"({len(self.window(self.z))} LOCAL_POSITION_NED) over {HOLD_S:g} s")


class _Vehicle:
    """A PX4 vehicle on the far end of ``client`` (raw MAVLink, the generated codec): its
    heartbeat state and the streams the check needs, recorded as they arrive."""

    def __init__(self, client: MavClient, flight: HoverFlight) -> None:
        self.client = client
        self.flight = flight
        self.sysid: int | None = None
        self.armed = False
        self.custom_mode = 0
        self.landed_state = mavlink.MAV_LANDED_STATE_UNDEFINED
        self.z_m = math.nan
        self.time_s = 0.0
        self.acks: list[tuple[int, int]] = []
        self._next_heartbeat = 0.0

    def pump(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while True:
            now = time.monotonic()
            if now >= self._next_heartbeat and self.client.remote is not None:
                self.client.heartbeat()   # a companion on the link, as MAVSDK is
                self._next_heartbeat = now + 1.0
            for msg in self.client.poll_once(max(0.0, min(0.05, end - now))):
                self._take(msg)
            if time.monotonic() >= end:
                return

    def _take(self, msg) -> None:
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            if msg.autopilot == mavlink.MAV_AUTOPILOT_PX4 and msg.get_srcComponent() == 1:
                self.sysid = msg.get_srcSystem()
                armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
                if (armed, msg.custom_mode) != (self.armed, self.custom_mode):
                    self.flight.events.append(f"{self.time_s:.2f} s: armed {armed}, mode "
                                              f"{msg.custom_mode >> 16 & 0xFF}."
                                              f"{msg.custom_mode >> 24 & 0xFF}")
                self.armed, self.custom_mode = armed, msg.custom_mode
            return
        if self.sysid is None or msg.get_srcSystem() != self.sysid:
            return
        if kind == "ATTITUDE_TARGET":
            self.time_s = max(self.time_s, msg.time_boot_ms / 1e3)
            self.flight.thrust.append((msg.time_boot_ms / 1e3, msg.thrust))
        elif kind == "LOCAL_POSITION_NED":
            self.time_s = max(self.time_s, msg.time_boot_ms / 1e3)
            self.flight.z.append((msg.time_boot_ms / 1e3, msg.z))
            self.z_m = msg.z
        elif kind == "EXTENDED_SYS_STATE":
            if msg.landed_state != self.landed_state:
                self.flight.events.append(f"{self.time_s:.2f} s: landed_state {msg.landed_state}")
            self.landed_state = msg.landed_state
        elif kind == "COMMAND_ACK":
            self.acks.append((msg.command, msg.result))
        elif kind == "STATUSTEXT":
            self.flight.events.append(f"{self.time_s:.2f} s: {msg.text}")

    def until(self, what: str, predicate, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while not predicate():
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out waiting for {what}; vehicle said: "
                                     f"{self.flight.events[-8:]}")
            self.pump(0.05)

    def command(self, command: int, *params: float, timeout_s: float = 3.0) -> int:
        """COMMAND_LONG; the result of its COMMAND_ACK."""
        mark = len(self.acks)
        assert self.sysid is not None
        self.client.command_long(command, *params, target_system=self.sysid)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.pump(0.05)
            for cmd, result in self.acks[mark:]:
                if cmd == command and result != mavlink.MAV_RESULT_IN_PROGRESS:
                    return result
        raise AssertionError(f"no COMMAND_ACK for command {command}")

    def in_auto(self, sub_mode: int) -> bool:
        return (self.custom_mode >> 16) & 0xFF == PX4_MAIN_AUTO and \
            (self.custom_mode >> 24) & 0xFF == sub_mode


def fly_hover(client: MavClient, *, ready_timeout_s: float = 30.0) -> HoverFlight:
    """Arm, take off to MIS_TAKEOFF_ALT (MAV_CMD_NAV_TAKEOFF, altitude NaN), wait for AUTO.LOITER,
    let it settle ``SETTLE_S``, hold ``HOLD_S`` (vehicle time), then LAND and wait until it is
    disarmed on the ground."""
    flight = HoverFlight()
    v = _Vehicle(client, flight)
    v.until("the vehicle's heartbeat", lambda: v.sysid is not None, ready_timeout_s)
    v.client.command_long(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                          mavlink.MAVLINK_MSG_ID_ATTITUDE_TARGET, 0, target_system=v.sysid)
    deadline = time.monotonic() + ready_timeout_s
    while (result := v.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)) \
            != mavlink.MAV_RESULT_ACCEPTED:
        assert time.monotonic() < deadline, f"arming refused ({result}): {flight.events[-5:]}"
        v.pump(1.0)
    v.until("a position", lambda: math.isfinite(v.z_m), 5.0)
    flight.ground_z_m = v.z_m
    nan = math.nan
    result = v.command(mavlink.MAV_CMD_NAV_TAKEOFF, -1, 0, 0, nan, nan, nan, nan)
    assert result == mavlink.MAV_RESULT_ACCEPTED, f"take-off refused ({result})"
    on_ground = (mavlink.MAV_LANDED_STATE_ON_GROUND, mavlink.MAV_LANDED_STATE_UNDEFINED)
    v.until("lift-off", lambda: v.landed_state not in on_ground, 15.0)
    # take-off done: in the air, the take-off setpoint gone (landed_state IN_AIR), holding
    v.until("take-off done (AUTO.LOITER, in the air)",
            lambda: v.landed_state == mavlink.MAV_LANDED_STATE_IN_AIR
            and v.in_auto(PX4_SUB_LOITER) and flight.ground_z_m - v.z_m > 1.5, 30.0)
    flight.hold_start_s = v.time_s + SETTLE_S
    flight.hold_end_s = flight.hold_start_s + HOLD_S
    v.until("the end of the hold", lambda: v.time_s >= flight.hold_end_s, SETTLE_S + HOLD_S + 10)
    assert v.in_auto(PX4_SUB_LOITER), f"left the hold: {flight.events[-5:]}"
    result = v.command(mavlink.MAV_CMD_NAV_LAND)
    assert result == mavlink.MAV_RESULT_ACCEPTED, f"LAND refused ({result})"
    v.until("landed and disarmed", lambda: not v.armed, 40.0)
    flight.landed = True
    return flight


def check_hover(flight: HoverFlight) -> None:
    low, high = HOVER_THRUST_RANGE
    assert low <= flight.hover_thrust <= high, flight.summary()
    assert flight.altitude_p2p_m <= ALTITUDE_P2P_MAX_M, flight.summary()
    assert flight.altitude_m == pytest.approx(TAKEOFF_ALT_M, abs=ALTITUDE_TOLERANCE_M), \
        flight.summary()
    assert flight.landed


# --- PX4 SITL (opt-in) -------------------------------------------------------------------------

@pytest.mark.px4
@requires_px4
@pytest.mark.usefixtures("px4_sitl")
def test_px4_sitl_still_matches_its_recorded_attitude_steps():
    from sitl_plant.probe import figures_table, run_probe
    record = run_probe(PX4_OFFBOARD_PORT, 10.0)
    reference = reference_records(10)
    px4, _lo, _hi = median_figures(reference)
    measured = figures_of(record)
    print("\n" + figures_table(record, reference[0]))
    assert len(measured) == len(px4) == 6
    off = []
    for step, m, x in zip(probe_steps(record), measured, px4):
        for name in ("t10_ms", "t63_ms", "t90_ms"):
            a, b = getattr(m, name), getattr(x, name)
            if not abs(a - b) <= TIME_TOLERANCE * b:
                off.append(f"step {step.axis}->{step.target_deg:+.0f}: {name} {a:.0f} vs {b:.0f}")
        if not abs(m.overshoot_pct - x.overshoot_pct) <= OVERSHOOT_TOLERANCE_PTS:
            off.append(f"step {step.axis}->{step.target_deg:+.0f}: overshoot "
                       f"{m.overshoot_pct:.1f} vs {x.overshoot_pct:.1f}")
    assert off == []


@pytest.mark.px4
@requires_px4
@pytest.mark.usefixtures("px4_sitl")
def test_px4_sitl_hovers_at_its_hover_thrust_and_holds_altitude():
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    client = MavClient(sock, system_id=245, component_id=191,
                       mav_type=mavlink.MAV_TYPE_ONBOARD_CONTROLLER)
    try:
        sock.bind(("127.0.0.1", PX4_OFFBOARD_PORT))
        flight = fly_hover(client, ready_timeout_s=30.0)
    finally:
        client.close()
    print("\nPX4 SITL: " + flight.summary())
    check_hover(flight)


# --- the plant, held to PX4's figures (every run) -----------------------------------------------

def test_the_plant_hovers_at_px4s_hover_thrust_and_holds_altitude():
    """The same check against the bundled plant: its position controller holding the take-off
    altitude flies PX4 SITL's hover thrust (run at four times real time; the check is on
    vehicle time)."""
    sock = free_udp_socket()
    client = MavClient(sock, system_id=245, component_id=191,
                       mav_type=mavlink.MAV_TYPE_ONBOARD_CONTROLLER)
    try:
        with PlantProcess("--speed-factor", "4", offboard_remote_port=client.port,
                          gcs_remote_port=free_udp_port()):
            flight = fly_hover(client, ready_timeout_s=20.0)
    finally:
        client.close()
    print("\nplant: " + flight.summary())
    check_hover(flight)
