"""Wire benchmark of the plant server: a scripted flight over UDP, timed, with telemetry rates.

    python -m sitl_plant.wire_bench [--speed-factor 10] [--sim-s 30] [--json FILE]

Starts ``python -m sitl_plant`` on ephemeral 127.0.0.1 ports, flies it with a raw pymavlink
client (arm, 20 Hz attitude setpoints, offboard climb to ~2 m and hover on a proportional
thrust law, then NAV_LAND and the plant's auto-disarm), and prints the wall time of the flight,
the simulated/wall ratio and each message's rate on the offboard link (per simulated second).
A benchmark, not a test: it prints figures and asserts nothing.
"""

from __future__ import annotations

import argparse
import collections
import json
import select
import socket
import subprocess
import sys
import time

from pymavlink.dialects.v20 import common as mavlink

from sitl_plant.server import parse_ready_line

LEVEL = [1.0, 0.0, 0.0, 0.0]


def _start_plant(speed: float, listen_port: int) -> tuple[subprocess.Popen, tuple[str, int]]:
    cmd = [sys.executable, "-m", "sitl_plant", "--speed-factor", str(speed),
           "--offboard-local-port", "0", "--gcs-local-port", "0",
           "--offboard-remote-port", str(listen_port), "--gcs-remote-port", str(listen_port + 1)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    _, offboard, _ = parse_ready_line(proc.stdout.readline())
    return proc, offboard


def fly(speed: float, sim_s: float) -> dict:
    """Fly the benchmark flight; return the measured figures."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.setblocking(False)
    proc, plant = _start_plant(speed, sock.getsockname()[1])
    enc = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    parser = mavlink.MAVLink(None)

    def send(msg) -> None:
        sock.sendto(msg.pack(enc), plant)
        enc.seq = (enc.seq + 1) % 256

    counts: collections.Counter = collections.Counter()
    sim = 0.0
    first_sim = None
    height = 0.0
    armed_seen = False
    phase = "wait"
    next_sp = 0.0
    landed_at = None
    wall0 = time.monotonic()
    try:
        while sim < sim_s and time.monotonic() - wall0 < sim_s / speed * 3 + 10:
            ready, _, _ = select.select([sock], [], [], 0.001)
            if ready:
                while True:
                    try:
                        data = sock.recv(65536)
                    except BlockingIOError:
                        break
                    for msg in parser.parse_buffer(data) or []:
                        kind = msg.get_type()
                        counts[kind] += 1
                        if kind == "ATTITUDE":
                            sim = msg.time_boot_ms / 1000.0
                            if first_sim is None:
                                first_sim, wall0 = sim, time.monotonic()
                        elif kind == "LOCAL_POSITION_NED":
                            height = -msg.z
                        elif kind == "HEARTBEAT":
                            armed_seen = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            if first_sim is None:
                continue
            t = sim - first_sim
            if phase == "wait" and t >= 0.5:
                send(mavlink.MAVLink_command_long_message(
                    1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))
                phase, next_sp = "stream", sim
            if phase in ("stream", "offboard") and sim >= next_sp:
                thrust = 0.3 if phase == "stream" else min(0.7, max(0.3, 0.49 + 0.15 * (2.0 - height)))
                send(mavlink.MAVLink_set_attitude_target_message(0, 1, 1, 7, LEVEL, 0, 0, 0, thrust))
                next_sp += 0.05
            if phase == "stream" and t >= 2.0:
                send(mavlink.MAVLink_command_long_message(
                    1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0))
                phase = "offboard"
            if phase == "offboard" and t >= sim_s * 0.5:
                send(mavlink.MAVLink_command_long_message(
                    1, 1, mavlink.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0))
                phase = "land"
            if phase == "land" and not armed_seen and landed_at is None:
                landed_at = t
        wall = time.monotonic() - wall0
    finally:
        proc.terminate()
        proc.wait(10)
        sock.close()
    flown = sim - (first_sim or 0.0)
    return {
        "speed_factor": speed,
        "sim_s": round(flown, 3),
        "wall_s": round(wall, 3),
        "sim_per_wall": round(flown / wall, 2) if wall > 0 else None,
        "disarmed_after_landing_at_sim_s": landed_at,
        "offboard_rates_hz_sim": {k: round(v / flown, 2) for k, v in sorted(counts.items())},
        "offboard_messages_per_wall_s": round(sum(counts.values()) / wall, 1),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m sitl_plant.wire_bench", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--speed-factor", type=float, default=10.0)
    p.add_argument("--sim-s", type=float, default=30.0, help="simulated flight length, s")
    p.add_argument("--json", default=None, metavar="FILE", help="also write the figures here")
    args = p.parse_args(argv)
    result = fly(args.speed_factor, args.sim_s)
    print(f"{result['sim_s']:.1f} s simulated in {result['wall_s']:.2f} s wall at speed "
          f"{args.speed_factor:g} ({result['sim_per_wall']}x); disarmed after landing at "
          f"{result['disarmed_after_landing_at_sim_s']} s; "
          f"{result['offboard_messages_per_wall_s']} messages per wall second on the offboard link")
    for name, rate in result["offboard_rates_hz_sim"].items():
        print(f"  {name:22s} {rate:8.2f} Hz (simulated time)")
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump(result, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
