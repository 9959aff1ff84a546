"""`sitl-plant probe`: PX4's attitude step probe, over MAVLink, against any PX4 vehicle.

The same procedure recorded PX4 SITL's reference (``sitl_plant/reference/``): connect to the
vehicle's offboard link, ask for ATTITUDE at 100 Hz, stream SET_ATTITUDE_TARGET at 50 Hz
(type_mask 7: attitude + thrust), OFFBOARD, arm, climb 1.6 s at thrust 0.62, hover 1.0 s, then
roll +A, −A, 0 and pitch +A, −A, 0, each held ``hold`` s at the hover thrust, then LAND. Prints
t10/t63/t90 and overshoot per step beside PX4's recorded figures, and writes the probe CSV.

Only for a vehicle on a test stand or in simulation: it tilts the vehicle ±A with no position
control. Real time, on the host's monotonic clock (this is a measurement of a real link).
"""

from __future__ import annotations

import argparse
import math
import socket
import sys
import time
from typing import Sequence

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from sitl_plant.rotation import quat_from_euler
from sitl_plant.step_response import (CLIMB_S, CLIMB_THRUST, HOVER_BEFORE_STEPS_S,
                                      PROBE_HOVER_THRUST, ProbeRecord, hold_of, probe_steps,
                                      reference_record, step_figures)

SETPOINT_PERIOD_S = 0.02
PROBE_SYSTEM_ID, PROBE_COMPONENT_ID = 245, 191


class _Link:
    """A blocking MAVLink 2 endpoint on a bound UDP socket (``udpin``): it answers whoever sent
    the first heartbeat."""

    def __init__(self, port: int, timeout_s: float) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.mav = mavlink.MAVLink(None, srcSystem=PROBE_SYSTEM_ID, srcComponent=PROBE_COMPONENT_ID)
        self.peer: tuple[str, int] | None = None
        self.system_id = 0
        deadline = time.monotonic() + timeout_s
        while self.peer is None:
            if time.monotonic() > deadline:
                raise TimeoutError(f"no HEARTBEAT on UDP {port} within {timeout_s:g} s")
            for msg, addr in self.receive(0.2):
                if msg.get_type() == "HEARTBEAT" and msg.autopilot == mavlink.MAV_AUTOPILOT_PX4:
                    self.peer, self.system_id = addr, msg.get_srcSystem()

    def receive(self, timeout_s: float) -> list:
        self.sock.settimeout(max(timeout_s, 1e-4))
        try:
            data, addr = self.sock.recvfrom(65535)
        except (socket.timeout, BlockingIOError):
            return []
        try:
            messages = self.mav.parse_buffer(data) or []
        except mavlink.MAVError:
            return []
        return [(m, addr) for m in messages]

    def send(self, message) -> None:
        assert self.peer is not None
        self.sock.sendto(message.pack(self.mav), self.peer)

    def command(self, command: int, *params: float) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.send(mavlink.MAVLink_command_long_message(self.system_id, 1, command, 0, *p))

    def close(self) -> None:
        self.sock.close()


def run_probe(port: int, amplitude_deg: float = 10.0, hold_s: float = 0.8,
              hover_thrust: float = PROBE_HOVER_THRUST, timeout_s: float = 20.0) -> ProbeRecord:
    """Fly the probe against the vehicle whose offboard link sends to UDP ``port``."""
    link = _Link(port, timeout_s)
    sp_rows: list[tuple[float, float, float]] = []
    att_rows: list[tuple[float, float, float]] = []

    def hold(roll_deg: float, pitch_deg: float, thrust: float, seconds: float) -> None:
        end = time.monotonic() + seconds
        next_sp = 0.0
        while (now := time.monotonic()) < end:
            if now >= next_sp:
                q = quat_from_euler(math.radians(roll_deg), math.radians(pitch_deg), 0.0)
                link.send(mavlink.MAVLink_set_attitude_target_message(
                    0, link.system_id, 1, 7, q, 0.0, 0.0, 0.0, thrust))
                sp_rows.append((now, roll_deg, pitch_deg))
                next_sp = now + SETPOINT_PERIOD_S
            for msg, _ in link.receive(min(0.005, max(next_sp - time.monotonic(), 0.0))):
                if msg.get_type() == "ATTITUDE" and msg.get_srcSystem() == link.system_id:
                    att_rows.append((time.monotonic(), math.degrees(msg.roll),
                                     math.degrees(msg.pitch)))

    try:
        link.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE, 10000)
        hold(0, 0, 0.0, 1.2)
        link.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 6)
        hold(0, 0, 0.0, 0.4)
        link.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        hold(0, 0, CLIMB_THRUST, CLIMB_S)
        hold(0, 0, hover_thrust, HOVER_BEFORE_STEPS_S)
        for axis in (0, 1):
            for target in (amplitude_deg, -amplitude_deg, 0.0):
                hold(target if axis == 0 else 0.0, target if axis == 1 else 0.0, hover_thrust,
                     hold_s)
        hold(0, 0, 0.3, 1.0)
        link.command(mavlink.MAV_CMD_NAV_LAND)
    finally:
        link.close()
    return ProbeRecord(np.array(sp_rows), np.array(att_rows))


def write_probe_csv(record: ProbeRecord, path: str) -> None:
    rows = [(t, "sp", r, p) for t, r, p in record.setpoints]
    rows += [(t, "att", r, p) for t, r, p in record.attitude]
    with open(path, "w") as fh:
        fh.write("t_s,kind,roll_deg,pitch_deg\n")
        for t, kind, r, p in sorted(rows, key=lambda row: row[0]):
            fh.write(f"{t:.4f},{kind},{r:.3f},{p:.3f}\n")


def figures_table(record: ProbeRecord, reference: ProbeRecord | None = None) -> str:
    """One line per step: this record's figures, and the reference's beside them."""
    steps = probe_steps(record)
    hold = hold_of(steps)
    ref_steps = probe_steps(reference) if reference is not None else []
    lines = [f"{'step':<22} {'t10':>6} {'t63':>6} {'t90':>6} {'over':>5}"
             + ("   | PX4: t10    t63    t90  over" if reference is not None else "")]
    for i, step in enumerate(steps):
        f = step_figures(record.attitude, step, hold)
        line = (f"{'roll' if step.axis == 0 else 'pitch':<5} {step.start_deg:+5.0f} -> "
                f"{step.target_deg:+4.0f} deg  {f.t10_ms:6.0f} {f.t63_ms:6.0f} {f.t90_ms:6.0f} "
                f"{f.overshoot_pct:4.0f}%")
        if i < len(ref_steps):
            r = step_figures(reference.attitude, ref_steps[i], hold_of(ref_steps))  # type: ignore[union-attr]
            line += (f"   |     {r.t10_ms:6.0f} {r.t63_ms:6.0f} {r.t90_ms:6.0f} "
                     f"{r.overshoot_pct:4.0f}%")
        lines.append(line)
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="sitl-plant probe", description=__doc__.split("\n\n")[0])
    p.add_argument("--port", type=int, default=14540,
                   help="UDP port the vehicle's offboard link sends to (PX4 SITL: 14540)")
    p.add_argument("--amplitude-deg", type=float, default=10.0)
    p.add_argument("--hold-s", type=float, default=0.8)
    p.add_argument("--hover-thrust", type=float, default=PROBE_HOVER_THRUST)
    p.add_argument("--out", help="write the probe CSV here")
    args = p.parse_args(argv)
    if not (0 < args.amplitude_deg <= 30 and 0.3 <= args.hold_s <= 5
            and 0.1 <= args.hover_thrust <= 0.9 and 0 < args.port < 65536):
        print("sitl-plant probe: need 0 < amplitude <= 30 deg, 0.3 <= hold <= 5 s, "
              "0.1 <= hover thrust <= 0.9 and a UDP port", file=sys.stderr)
        return 2
    try:
        record = run_probe(args.port, args.amplitude_deg, args.hold_s, args.hover_thrust)
    except (OSError, TimeoutError) as exc:
        print(f"sitl-plant probe: {exc}", file=sys.stderr)
        return 1
    if args.out:
        write_probe_csv(record, args.out)
    amplitude = 25 if args.amplitude_deg >= 17.5 else 10
    print(f"ATTITUDE samples {len(record.attitude)}, median interval "
          f"{np.median(np.diff(record.attitude[:, 0])) * 1e3:.1f} ms")
    print(figures_table(record, reference_record(amplitude)))
    return 0
