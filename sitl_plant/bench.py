"""``sitl-plant bench``: physics steps per second and real-time factor of one vehicle.

Runs the pure plant (no sockets) hovering at 5 m for a few simulated seconds per case, with and
without Dryden wind, in offboard attitude mode (what the companion flies) and in the plant's own
position hold. Prints the median of the repeats and, with ``--json FILE``, writes them.
The real-time factor is simulated seconds per wall-clock second (target ≥ 20 at 500 Hz).

Also prints the inner loop's attitude step responses: from level hover on the pure plant (rise
time, overshoot), and beside PX4 SITL's — PX4's recorded ±10° and ±25° probe runs
(``sitl_plant/reference/``) replayed through the plant's MAVLink session
(:func:`sitl_plant.replay.replay`), per step the plant's t10/t63/t90/overshoot, PX4's median and
min–max over its recorded runs, the medians over the steps and the RMS attitude difference from
PX4's first run. ``--step-plot FILE.png`` draws the ±10° replay against PX4's traces.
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
from sitl_plant.replay import replay
from sitl_plant.rotation import quat_from_euler
from sitl_plant.scenario import load_scenario
from sitl_plant.step_response import (REFERENCE_AMPLITUDES_DEG, ProbeRecord, StepFigures,
                                      attitude_rms_deg, figures_of, hold_of, median_figures,
                                      probe_steps, reference_records)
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


FIGURES = ("t10_ms", "t63_ms", "t90_ms", "overshoot_pct")


def _as_dict(f: StepFigures) -> dict[str, float]:
    return {name: getattr(f, name) for name in FIGURES}


def _median_over_steps(figures: list[StepFigures]) -> dict[str, float]:
    return {name: float(np.median([getattr(f, name) for f in figures])) for name in FIGURES}


def px4_step_comparison(amplitude_deg: int, rate_hz: float) -> tuple[dict, ProbeRecord]:
    """PX4's recorded probe run at ``amplitude_deg`` replayed through the plant's session: per
    step the plant's figures and PX4's median, min and max over its recorded runs; the medians
    over the steps; the RMS (roll, pitch) difference from PX4's first run over the steps. Also
    returns the plant's replayed record (for the plot)."""
    records = reference_records(amplitude_deg)
    px4_median, px4_min, px4_max = median_figures(records)
    flown = replay(records[0], physics_rate_hz=rate_hz)
    plant = figures_of(flown)
    steps = probe_steps(records[0])
    rms = attitude_rms_deg(records[0].attitude, flown.attitude, steps[0].t_s,
                           steps[-1].t_s + hold_of(steps))
    rows = [{"axis": ("roll", "pitch")[s.axis], "start_deg": s.start_deg,
             "target_deg": s.target_deg, "plant": _as_dict(p), "px4_median": _as_dict(m),
             "px4_min": _as_dict(lo), "px4_max": _as_dict(hi)}
            for s, p, m, lo, hi in zip(steps, plant, px4_median, px4_min, px4_max)]
    doc = {"amplitude_deg": amplitude_deg, "px4_runs": len(records), "physics_rate_hz": rate_hz,
           "steps": rows,
           "median_over_steps": {"plant": _median_over_steps(plant),
                                 "px4": _median_over_steps(px4_median)},
           "rms_vs_px4_run1_deg": {"roll": rms[0], "pitch": rms[1]}}
    return doc, flown


def comparison_lines(doc: dict) -> list[str]:
    """The step table of :func:`px4_step_comparison` as text."""
    def px4(row: dict, name: str) -> str:
        fmt = ".1f" if name == "overshoot_pct" else ".0f"
        return (f"{row['px4_median'][name]:{fmt}} ({row['px4_min'][name]:{fmt}}-"
                f"{row['px4_max'][name]:{fmt}})")

    def plant(p: dict) -> str:
        return (f"{p['t10_ms']:5.0f} {p['t63_ms']:5.0f} {p['t90_ms']:5.0f} "
                f"{p['overshoot_pct']:5.1f}")

    lines = [f"inner loop vs PX4 SITL, ±{doc['amplitude_deg']:g} deg steps: PX4 run 1's setpoints "
             f"replayed through the plant's session; PX4: median (min-max) of its "
             f"{doc['px4_runs']} recorded runs; times in ms, overshoot in %",
             f"  {'step':<20} | {'plant t10':>9} {'t63':>5} {'t90':>5} {'over':>5} | "
             f"{'PX4 t10':>14} {'t63':>14} {'t90':>14} {'over':>14}"]
    for row in doc["steps"]:
        step = f"{row['axis']:<5} {row['start_deg']:+4.0f} -> {row['target_deg']:+4.0f}"
        lines.append(f"  {step:<20} |     {plant(row['plant'])} | "
                     + " ".join(f"{px4(row, name):>14}" for name in FIGURES))
    p, x = doc["median_over_steps"]["plant"], doc["median_over_steps"]["px4"]
    lines.append(f"  {'median of the steps':<20} |     {plant(p)} | "
                 + " ".join(f"{x[name]:>14.{1 if name == 'overshoot_pct' else 0}f}"
                            for name in FIGURES))
    rms = doc["rms_vs_px4_run1_deg"]
    lines.append(f"  RMS attitude difference over the steps, plant vs PX4 run 1: "
                 f"roll {rms['roll']:.3f} deg, pitch {rms['pitch']:.3f} deg")
    return lines


def step_plot(flown: ProbeRecord, records: list[ProbeRecord], path: str) -> None:
    """PNG of the plant's replayed roll and pitch against PX4's recorded traces (run 1 bold, the
    other runs thin, each on its own first step's time) and the setpoints."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    first = records[0]
    steps = probe_steps(first)
    t0 = steps[0].t_s
    t_end = steps[-1].t_s + hold_of(steps) - t0
    amplitude = max(abs(s.target_deg) for s in steps)
    fig = Figure(figsize=(9.0, 5.6), constrained_layout=True)
    FigureCanvasAgg(fig)
    axes = fig.subplots(2, 1, sharex=True)
    for k, (ax, name) in enumerate(zip(axes, ("roll", "pitch")), start=1):
        sp = first.setpoints
        ax.step(sp[:, 0] - t0, sp[:, k], where="post", color="0.2", lw=1.0, ls="--",
                label="setpoint")
        for i, run in enumerate(records[1:], start=2):
            run_t0 = probe_steps(run)[0].t_s
            ax.plot(run.attitude[:, 0] - run_t0, run.attitude[:, k], color="tab:orange",
                    lw=0.6, alpha=0.45, label="PX4 SITL, runs 2-%d" % len(records) if i == 2
                    else None)
        ax.plot(first.attitude[:, 0] - t0, first.attitude[:, k], color="tab:orange", lw=1.8,
                label="PX4 SITL, run 1")
        ax.plot(flown.attitude[:, 0] - t0, flown.attitude[:, k], color="tab:blue", lw=1.2,
                label="plant (run 1's setpoints replayed)")
        ax.set_ylabel(f"{name} [deg]")
        ax.set_xlim(-0.3, t_end)
        ax.set_ylim(-1.25 * amplitude, 1.25 * amplitude)
        ax.grid(True, lw=0.4, alpha=0.5)
    axes[0].legend(loc="lower right", fontsize=8, ncol=2)
    axes[-1].set_xlabel("time from the first step [s]")
    fig.suptitle(f"Attitude steps ±{amplitude:g}°: the plant's inner loop against PX4 SITL "
                 f"(SIH quadx, default parameters)", fontsize=10)
    fig.savefig(path, dpi=110)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="sitl-plant bench", description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="simulated s per run (10)")
    parser.add_argument("--repeat", type=int, default=3, help="runs per case, median (3)")
    parser.add_argument("--rate-hz", type=float, default=500.0, help="physics rate (500)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", metavar="FILE", help="also write the figures as JSON")
    parser.add_argument("--step-plot", metavar="FILE.png",
                        help="draw the plant's ±10 deg replay against PX4's traces (PNG)")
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
    comparisons = []
    flown_10 = None
    for amplitude in REFERENCE_AMPLITUDES_DEG:
        doc, flown = px4_step_comparison(amplitude, args.rate_hz)
        comparisons.append(doc)
        if amplitude == 10:
            flown_10 = flown
        print("\n".join(comparison_lines(doc)))
    if args.step_plot:
        assert flown_10 is not None
        step_plot(flown_10, reference_records(10), args.step_plot)
        print(f"wrote {args.step_plot}")
    if args.json:
        doc = {"command": "sitl-plant bench " + " ".join(argv if argv is not None else
                                                          sys.argv[1:]),
               "python": platform.python_version(), "machine": platform.machine(),
               "cpus": os.cpu_count(), "load_average_1min": load,
               "results": results, "dryden_process_us_per_step": wind_us,
               "step_responses": steps_response, "px4_step_comparison": comparisons}
        with open(args.json, "w") as f:
            json.dump(doc, f, indent=2)
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
