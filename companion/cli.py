"""`companion` command line: fly | demo | plot | evaluate | bench.

`fly` and `demo` live in this package's flight app; `plot`, `evaluate` and `bench` are imported
only when asked for, so a missing or broken module says so instead of breaking the others.
"""

from __future__ import annotations

import argparse
import asyncio
import datetime
import importlib
import signal
import sys
from pathlib import Path
from typing import Sequence

SUBCOMMANDS = {
    "fly": ("companion.cli", "fly_main", "fly a mission on a PX4 vehicle (SITL, real, or the bundled plant)"),
    "demo": ("companion.demo", "main", "start the bundled plant in wind, fly the paper mission, plot it"),
    "plot": ("companion.evaluation.plot", "main", "plot a flight log (PNG) and print step-response figures"),
    "evaluate": ("companion.evaluation.evaluate", "main", "fly controllers x wind scenarios and compare"),
    "bench": ("companion.evaluation.bench", "main", "controller solve-time benchmark"),
}


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] in ("-h", "--help"):
        print("usage: companion {" + ",".join(SUBCOMMANDS) + "} ...\n")
        for name, (_, _, text) in SUBCOMMANDS.items():
            print(f"  {name:9s} {text}")
        return 0 if args else 2
    name, rest = args[0], args[1:]
    if name not in SUBCOMMANDS:
        print(f"companion: unknown command {name!r} (expected one of {', '.join(SUBCOMMANDS)})",
              file=sys.stderr)
        return 2
    module_name, func_name, _ = SUBCOMMANDS[name]
    try:
        module = importlib.import_module(module_name)
    except ImportError as e:
        print(f"companion {name}: not available ({module_name} cannot be imported: {e})",
              file=sys.stderr)
        return 2
    return int(getattr(module, func_name)(rest) or 0)


def add_flight_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments shared by `fly` and `demo`."""
    p.add_argument("--mission", default="paper",
                   help="mission .toml or QGroundControl .plan file, or a bundled name "
                        "(paper, square, hover); default paper")
    p.add_argument("--config", help="app config TOML (default: the bundled configs/default.toml)")
    p.add_argument("--controller", choices=("mpc", "mpc-offset-free", "lqr", "pid"),
                   help="override controller.name")
    p.add_argument("--horizon", type=int, metavar="N", help="override the MPC horizon (steps)")
    p.add_argument("--rate-hz", type=float, help="override the control rate, Hz (default 20)")
    p.add_argument("--clock", choices=("vehicle", "wall"), help="override flight.clock")
    p.add_argument("--abort-action", choices=("hold", "land"),
                   help="override safety.abort_action (Ctrl-C, SIGTERM, geofence)")
    p.add_argument("--log", type=Path, help="flight log CSV path")
    p.add_argument("--force", action="store_true", help="arm even if health checks fail")
    out = p.add_mutually_exclusive_group()
    out.add_argument("--quiet", action="store_true", help="no live output")
    out.add_argument("--json", action="store_true", help="one JSON status line per second")
    out.add_argument("--plain", action="store_true", help="plain status lines (no dashboard)")


def ui_kind(args: argparse.Namespace) -> str:
    return "quiet" if args.quiet else "json" if args.json else "plain" if args.plain else "dashboard"


def build_options(args: argparse.Namespace, connect_url: str | None, log_path: Path,
                  comments: tuple[tuple[str, str], ...] = ()):
    """FlightOptions from parsed arguments; raises ConfigError / MissionError before arming."""
    from companion.flight.config import load_config, with_overrides
    from companion.flight.runner import FlightOptions
    from companion.flight.mission import load_mission

    config = with_overrides(load_config(args.config), controller=args.controller,
                            horizon_steps=args.horizon, rate_hz=args.rate_hz,
                            connect_url=connect_url, clock=args.clock,
                            abort_action=args.abort_action)
    mission = load_mission(args.mission)
    return FlightOptions(connect_url=config.link.connect_url, mission=mission,
                         controller=config.controller, tuning=config.tuning,
                         log_path=log_path, clock=config.flight.clock, force=args.force,
                         config=config, comments=comments)


def default_log_path() -> Path:
    """logs/flight-YYYYmmdd-HHMMSS.csv (local time), relative to the working directory."""
    stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
    return Path("logs") / f"flight-{stamp}.csv"


async def run_flight(options, ui_name: str, title: str):
    """fly() with the chosen UI and SIGINT/SIGTERM turned into an orderly abort."""
    from companion.flight.dashboard import make_ui
    from companion.flight.runner import fly

    loop = asyncio.get_running_loop()
    interrupt = asyncio.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, interrupt.set)
    try:
        with make_ui(ui_name, title) as ui:
            return await fly(options, ui=ui, interrupt=interrupt)
    finally:
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.remove_signal_handler(sig)


def print_summary(summary, out=None) -> None:
    out = out or sys.stdout
    print(f"outcome: {summary.outcome}", file=out)
    if summary.log_path is not None and Path(summary.log_path).exists():
        print(f"flight log: {summary.log_path}", file=out)
    s = summary.stats
    if s is not None and s.steps:
        print(f"control loop: {s.steps} steps at {s.rate_hz:.1f} Hz ({s.rate_wall_hz:.1f} Hz wall),"
              f" missed deadlines {s.missed_deadlines}, solve ms p50 {s.solve_ms_p50:.2f} "
              f"p99 {s.solve_ms_p99:.2f} max {s.solve_ms_max:.2f}, state age ms p50 "
              f"{s.state_age_ms_p50:.1f} p99 {s.state_age_ms_p99:.1f}, fallbacks {s.fallbacks}, "
              f"carried states {s.carried_states}",
              file=out)
    for e in summary.events:
        if any(word in e for word in ("watchdog", "telemetry lost", "yield", "geofence",
                                      "interrupt", "refused", "failed")):
            print(f"event: {e}", file=out)


def fly_main(argv: Sequence[str]) -> int:
    from companion.flight.config import ConfigError
    from companion.flight.mission import MissionError

    p = argparse.ArgumentParser(prog="companion fly", description=(
        "Take off, fly a mission with the chosen controller in PX4 offboard mode (attitude + "
        "thrust setpoints over MAVSDK), land and disarm."))
    p.add_argument("--connect", help="MAVSDK URL (default from config: udpin://127.0.0.1:14540, "
                                     "PX4 SITL's offboard link; serial:///dev/ttyACM0:57600)")
    add_flight_arguments(p)
    args = p.parse_args(argv)
    try:
        options = build_options(args, args.connect, args.log or default_log_path())
    except (ConfigError, MissionError) as e:
        print(f"companion fly: {e}", file=sys.stderr)
        return 2
    summary = asyncio.run(run_flight(options, ui_kind(args), f"companion fly — {options.mission.name}"))
    print_summary(summary)
    return 0 if summary.outcome == "landed" else 1
