"""``sitl-plant bench``: physics steps per second and real-time factor of one vehicle.

Runs the pure plant (no sockets) hovering at 5 m for a few simulated seconds per case, with and
without Dryden wind, in offboard attitude mode (what the companion flies) and in the plant's own
position hold. Prints the median of the repeats and, with ``--json FILE``, writes them.
The real-time factor is simulated seconds per wall-clock second (target ≥ 20 at 500 Hz).
Also prints the inner loop's attitude step responses (rise time, overshoot).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import statistics
import sys
import time

import numpy as np

from sitl_plant.plant import Plant
from sitl_plant.rotation import quat_from_euler
from sitl_plant.scenario import load_scenario
from sitl_plant.vehicle import load_vehicle

CASES = (
    ("attitude", "calm"),
    ("attitude", "dryden-moderate"),
    ("position", "calm"),
    ("position", "dryden-moderate"),
)


def run_case(mode: str, scenario_name: str, seconds: float, rate_hz: float, seed: int) -> float:
    """Wall-clock seconds to simulate ``seconds`` of hover in ``mode``."""
    vehicle = load_vehicle()
    plant = Plant(vehicle, load_scenario(scenario_name), seed=seed, physics_rate_hz=rate_hz)
    plant.place((0.0, 0.0, -5.0))
    if mode == "attitude":
        plant.command_attitude((1.0, 0.0, 0.0, 0.0), vehicle.hover_thrust_norm)
    else:
        plant.hold_position()
    start = time.perf_counter()
    plant.advance(seconds)
    return time.perf_counter() - start


def dryden_alone_us(seconds: float, rate_hz: float, seed: int) -> float:
    """Microseconds per physics step of the dryden-moderate wind process on its own."""
    (component,) = load_scenario("dryden-moderate").wind
    dt_s = 1.0 / rate_hz
    process = component.model.start(np.random.default_rng(seed), dt_s)
    steps = round(seconds * rate_hz)
    start = time.perf_counter()
    for k in range(steps):
        process.sample(k * dt_s, (0.0, 0.0, -5.0), 5.0)
    return (time.perf_counter() - start) / steps * 1e6


def attitude_step(axis: int, step_deg: float, rate_hz: float) -> dict:
    """Rise time to 90 % and overshoot of an attitude step from level hover (axis 0 roll, 1 pitch,
    2 yaw), read from the plant's ground truth."""
    vehicle = load_vehicle()
    plant = Plant(vehicle, load_scenario("calm"), physics_rate_hz=rate_hz)
    plant.place((0.0, 0.0, -50.0))
    plant.command_attitude((1.0, 0.0, 0.0, 0.0), vehicle.hover_thrust_norm)
    plant.advance(0.5)
    euler = [0.0, 0.0, 0.0]
    euler[axis] = math.radians(step_deg)
    plant.command_attitude(quat_from_euler(*euler), vehicle.hover_thrust_norm)
    t0 = plant.time_s
    truth = plant.advance(t0 + 3.0)
    angle = [math.degrees(t.euler_rad[axis]) for t in truth]
    t90 = next(t.t_s - t0 for t, a in zip(truth, angle) if a >= 0.9 * step_deg)
    return {"axis": ("roll", "pitch", "yaw")[axis], "step_deg": step_deg, "rise_90_s": t90,
            "overshoot_pct": 100.0 * (max(angle) - step_deg) / step_deg,
            "final_deg_at_3s": angle[-1]}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="sitl-plant bench", description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="simulated s per run (10)")
    parser.add_argument("--repeat", type=int, default=3, help="runs per case, median (3)")
    parser.add_argument("--rate-hz", type=float, default=500.0, help="physics rate (500)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", metavar="FILE", help="also write the figures as JSON")
    args = parser.parse_args(argv)
    if args.seconds <= 0 or args.repeat < 1 or args.rate_hz <= 0:
        parser.error("--seconds, --repeat and --rate-hz must be positive")

    steps = round(args.seconds * args.rate_hz)
    results = []
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"sitl-plant bench: {args.seconds:g} s simulated per run at {args.rate_hz:g} Hz, "
          f"median of {args.repeat}; 1-min load average {load:.2f} on {os.cpu_count()} CPUs")
    print(f"{'mode':<10} {'scenario':<16} {'steps/s':>10} {'x real time':>12}")
    for mode, scenario in CASES:
        walls = [run_case(mode, scenario, args.seconds, args.rate_hz, args.seed)
                 for _ in range(args.repeat)]
        wall = statistics.median(walls)
        row = {"mode": mode, "scenario": scenario, "physics_rate_hz": args.rate_hz,
               "steps": steps, "wall_s_median": wall, "steps_per_s": steps / wall,
               "real_time_factor": args.seconds / wall}
        results.append(row)
        print(f"{mode:<10} {scenario:<16} {row['steps_per_s']:>10.0f} "
              f"{row['real_time_factor']:>11.1f}x")
    wind_us = statistics.median(dryden_alone_us(args.seconds, args.rate_hz, args.seed)
                                for _ in range(args.repeat))
    print(f"dryden-moderate wind process alone: {wind_us:.2f} us per step")
    steps_response = [attitude_step(0, 10.0, args.rate_hz), attitude_step(1, 10.0, args.rate_hz),
                      attitude_step(2, 45.0, args.rate_hz)]
    print("inner loop step responses (from hover):")
    for r in steps_response:
        print(f"  {r['axis']:<5} {r['step_deg']:>4.0f} deg: 90 % in {r['rise_90_s']:.3f} s, "
              f"overshoot {r['overshoot_pct']:.1f} %, {r['final_deg_at_3s']:.2f} deg at 3 s")
    if args.json:
        doc = {"command": "sitl-plant bench " + " ".join(argv if argv is not None else
                                                          sys.argv[1:]),
               "python": platform.python_version(), "machine": platform.machine(),
               "cpus": os.cpu_count(), "load_average_1min": load,
               "results": results, "dryden_process_us_per_step": wind_us,
               "step_responses": steps_response}
        with open(args.json, "w") as f:
            json.dump(doc, f, indent=2)
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
