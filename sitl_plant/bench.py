"""``sitl-plant bench``: physics steps per second and real-time factor of one vehicle.

Runs the pure plant (no sockets) hovering at 5 m for a few simulated seconds per case, with and
without Dryden wind, in offboard attitude mode (what the companion flies) and in the plant's own
position hold. Prints the median of the repeats and, with ``--json FILE``, writes them.
The real-time factor is simulated seconds per wall-clock second (target ≥ 20 at 500 Hz).
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import time

from sitl_plant.plant import Plant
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
    print(f"sitl-plant bench: {args.seconds:g} s simulated per run at {args.rate_hz:g} Hz, "
          f"median of {args.repeat}")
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
    if args.json:
        doc = {"command": "sitl-plant bench " + " ".join(argv if argv is not None else
                                                          sys.argv[1:]),
               "python": platform.python_version(), "machine": platform.machine(),
               "results": results}
        with open(args.json, "w") as f:
            json.dump(doc, f, indent=2)
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
