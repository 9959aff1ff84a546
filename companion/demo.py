"""`companion demo`: the bundled plant in wind, the paper's mission, a live dashboard, a plot.

Starts `sitl_plant` as a subprocess on free 127.0.0.1 ports (`companion.link.plant_process`), flies
the mission with `companion.flight.runner.fly` exactly as `companion fly` would, lands, then writes the
flight plot (`companion.evaluation.plot.plot_flight`, with the plant's ground truth) and says where
everything is.
Works without a terminal (plain status lines instead of the dashboard).
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import json
import sys
from pathlib import Path
from typing import Sequence

from companion.cli import (add_flight_arguments, build_options, report_summary, run_flight, text_out,
                           ui_kind)


def main(argv: Sequence[str] | None = None) -> int:
    from companion.flight.config import ConfigError
    from companion.flight.mission import MissionError

    p = argparse.ArgumentParser(prog="companion demo", description=__doc__.splitlines()[0])
    p.add_argument("--scenario", default="paper-constant",
                   help="plant wind scenario (calm, paper-constant, paper-gust, paper-gaussian, "
                        "breeze, dryden-light, dryden-moderate, or a TOML file); "
                        "default paper-constant")
    p.add_argument("--speed-factor", type=float, default=1.0,
                   help="run the plant this many times faster than real time (the companion "
                        "follows the vehicle clock, so the flight is the same)")
    p.add_argument("--seed", type=int, default=0, help="plant random seed")
    p.add_argument("--out", type=Path, default=Path("demo-output"),
                   help="directory for the logs and the plot (default demo-output)")
    add_flight_arguments(p)
    args = p.parse_args(list(sys.argv[1:] if argv is None else argv))
    args.out.mkdir(parents=True, exist_ok=True)
    log_path = args.log or args.out / "flight.csv"
    truth_path = args.out / "plant.csv"
    try:
        options = build_options(args, None, log_path, comments=(
            ("scenario", args.scenario), ("seed", str(args.seed)),
            ("speed_factor", f"{args.speed_factor:g}"), ("ground_truth", truth_path.name)))
    except (ConfigError, MissionError) as e:
        print(f"companion demo: {e}", file=sys.stderr)
        return 2
    summary = asyncio.run(_demo(args, options, truth_path))
    if isinstance(summary, int):
        return summary
    summary_path = args.out / "summary.json"
    summary_path.write_text(json.dumps(dataclasses.asdict(summary), indent=2, default=str) + "\n")
    png = args.out / "flight.png"
    paths = {"summary_file": str(summary_path)}
    try:
        from companion.evaluation.plot import plot_flight
        plot_flight(log_path, png, truth_path=truth_path)
        paths["plot"] = str(png)
    except ImportError as e:
        print(f"plot skipped: companion.evaluation.plot unavailable ({e})", file=text_out(args))
    paths["plant_ground_truth"] = str(truth_path)
    report_summary(summary, args, **paths)
    return 0 if summary.outcome == "landed" else 1


async def _demo(args: argparse.Namespace, options, truth_path: Path):
    from companion.link.plant_process import PlantError, PlantProcess

    try:
        async with PlantProcess(scenario=args.scenario, speed_factor=args.speed_factor,
                                seed=args.seed, log_path=truth_path) as plant:
            print(f"plant: scenario {args.scenario}, speed x{args.speed_factor:g}, "
                  f"vehicle at {plant.connect_url}", file=text_out(args), flush=True)
            options = dataclasses.replace(
                options, connect_url=plant.connect_url,
                config=dataclasses.replace(options.config, link=dataclasses.replace(
                    options.config.link, connect_url=plant.connect_url)))
            return await run_flight(options, ui_kind(args),
                                    f"companion demo — {options.mission.name} in {args.scenario}")
    except PlantError as e:
        print(f"companion demo: {e}", file=sys.stderr)
        return 2 if e.exit_code == 2 else 1  # 2: the plant refused an option (--scenario ...)
