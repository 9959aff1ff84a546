"""`companion` command line: fly | demo | identify | plot | evaluate | bench.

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
    "identify": ("companion.cli", "identify_main",
                 "fly attitude/thrust steps, fit the attitude loop, write a vehicle TOML"),
    "plot": ("companion.evaluation.plot", "main", "plot a flight log (PNG) and print step-response figures"),
    "evaluate": ("companion.evaluation.evaluate", "main", "fly controllers x wind scenarios and compare"),
    "campaign": ("companion.evaluation.campaign", "main",
                 "fly a grid of flights on Ray or a local pool, resumably; report statistics"),
    "bench": ("companion.evaluation.bench", "main", "controller solve-time benchmark"),
    "robustness": ("companion.evaluation.robustness", "main",
                   "identify and fly vehicles slower/faster than PX4 SITL's, with extra delay"),
    "px4": ("companion.evaluation.px4_sitl", "main",
            "fly a mission on PX4 SITL, measured in PX4's estimate and on SIH's ground truth"),
}


DISTRIBUTION = "px4-mpc-companion"
"""The installed package that ships both ``companion`` and ``sitl-plant``."""


def version_text(program: str) -> str:
    """``"<program> <version>"`` of the installed distribution (``unknown`` if not installed)."""
    from importlib.metadata import PackageNotFoundError, version
    try:
        return f"{program} {version(DISTRIBUTION)}"
    except PackageNotFoundError:
        return f"{program} unknown (not installed)"


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if args and args[0] == "--version":
        print(version_text("companion"))
        return 0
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


CONTROLLER_CHOICES = ("mpc", "mpc-offset-free", "lqr", "pid", "lqr-preview", "pid-preview",
                      "px4-position")
"""``--controller`` values: companion.flight.config.CONTROLLER_NAMES, spelled out here so that
``--help`` does not import the controllers (tests/test_config.py checks they agree)."""


def add_flight_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments shared by `fly` and `demo`."""
    p.add_argument("--mission", default="paper",
                   help="mission .toml or QGroundControl .plan file, or a bundled name "
                        "(paper, square, hover); default paper")
    p.add_argument("--config", help="app config TOML (default: the bundled configs/default.toml)")
    p.add_argument("--controller", choices=CONTROLLER_CHOICES,
                   help="override controller.name (px4-position: PX4's own position controller "
                        "flies the reference from position setpoints; PX4 vehicles only)")
    p.add_argument("--horizon", type=int, metavar="N", help="override the MPC horizon (steps)")
    p.add_argument("--rate-hz", type=float, help="override the control rate, Hz (default 20)")
    p.add_argument("--clock", choices=("vehicle", "wall"), help="override flight.clock")
    p.add_argument("--abort-action", choices=("hold", "land"),
                   help="override safety.abort_action (Ctrl-C, SIGTERM, geofence)")
    p.add_argument("--log", type=Path, help="flight log CSV path")
    p.add_argument("--force", action="store_true", help="arm even if health checks fail")
    p.add_argument("--vehicle", type=Path, metavar="FILE",
                   help="vehicle TOML from `companion identify`: its [model] latency_s and "
                        "attitude_time_constant_s are set over the tuning")
    p.add_argument("--reanchor", action="store_true",
                   help="fly a .plan relative to the takeoff point, wherever that is (default: "
                        "where it was planned; refused more than 50 m from its "
                        "plannedHomePosition)")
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
    from companion.flight.mission_check import prepare_mission

    config = with_vehicle_file(load_config(args.config), getattr(args, "vehicle", None))
    config = with_overrides(config, controller=args.controller,
                            horizon_steps=args.horizon, rate_hz=args.rate_hz,
                            connect_url=connect_url, clock=args.clock,
                            abort_action=args.abort_action)
    mission = prepare_mission(load_mission(args.mission), config)
    return FlightOptions(connect_url=config.link.connect_url, mission=mission,
                         reanchor=args.reanchor,
                         controller=config.controller, tuning=config.tuning,
                         log_path=log_path, clock=config.flight.clock, force=args.force,
                         config=config, comments=comments)


def with_vehicle_file(config, path: Path | None):
    """The app config with a vehicle file's model over its tuning; ConfigError naming the field."""
    if path is None:
        return config
    import dataclasses
    from companion.control.identification import IdentificationError, with_vehicle
    from companion.flight.config import ConfigError
    try:
        return dataclasses.replace(config, tuning=with_vehicle(config.tuning, path))
    except IdentificationError as e:
        raise ConfigError(f"--vehicle: {e}") from None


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


def text_out(args: argparse.Namespace):
    """Where human-readable lines go: stdout, or stderr with ``--json`` (stdout is JSON only)."""
    return sys.stderr if getattr(args, "json", False) else sys.stdout


def report_summary(summary, args: argparse.Namespace, **paths: str) -> None:
    """The flight's summary: text lines, or with ``--json`` one ``{"summary": ...}`` line on
    stdout (``paths`` — log, plot... — go into it too)."""
    if getattr(args, "json", False):
        import dataclasses
        import json
        body = {**dataclasses.asdict(summary), **paths}
        print(json.dumps({"summary": body}, default=str), flush=True)
        return
    print_summary(summary)
    for name, path in paths.items():
        print(f"{name.replace('_file', '').replace('_', ' ')}: {path}")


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
    p.add_argument("--lockstep", action="store_true",
                   help="the vehicle is `sitl-plant --lockstep`: step it, the same flight at any "
                        "machine load (not for PX4; docs/companion.md#lockstep)")
    add_flight_arguments(p)
    args = p.parse_args(argv)
    try:
        options = build_options(args, args.connect, args.log or default_log_path())
        if args.lockstep:
            if options.clock != "vehicle":
                raise ConfigError("--lockstep: runs on the vehicle's clock, not --clock wall")
            import dataclasses
            options = dataclasses.replace(options, lockstep=True)
    except (ConfigError, MissionError) as e:
        print(f"companion fly: {e}", file=sys.stderr)
        return 2
    summary = asyncio.run(run_flight(options, ui_kind(args), f"companion fly — {options.mission.name}"))
    report_summary(summary, args)
    return 0 if summary.outcome == "landed" else 1


def identify_main(argv: Sequence[str]) -> int:
    from companion.flight.config import ConfigError, load_config, with_overrides
    from companion.flight.identify import (IdentifyOptions, IdentifyOutputs, excitation_drift_m,
                                           refit, run_identify)

    p = argparse.ArgumentParser(prog="companion identify", description=(
        "Take off and hold under the companion's controller, fly roll and pitch doublets and "
        "thrust steps open loop in OFFBOARD (attitude setpoints at the hover thrust) inside a "
        "safety envelope, land; fit a first-order-plus-delay model of roll and pitch, the "
        "hover thrust and the horizontal drag; write a vehicle TOML for `fly --vehicle`."))
    p.add_argument("--connect", help="MAVSDK URL (default from config: udpin://127.0.0.1:14540)")
    p.add_argument("--config", help="app config TOML (default: the bundled configs/default.toml)")
    p.add_argument("--controller", choices=("mpc", "mpc-offset-free", "lqr", "pid"),
                   help="controller that holds the vehicle between excitations "
                        "(default: the config's)")
    p.add_argument("--vehicle", type=Path, metavar="FILE",
                   help="a vehicle TOML to apply to the hold controller's tuning")
    p.add_argument("--out", "-o", type=Path, default=Path("vehicle.toml"),
                   help="vehicle TOML to write (default vehicle.toml); never overwritten "
                        "without --force")
    p.add_argument("--plot", type=Path, help="PNG of measured vs fitted steps (default: --out "
                                             "with .png)")
    p.add_argument("--record", type=Path, help="also save the raw record (CSV) here")
    p.add_argument("--from-record", type=Path, metavar="CSV",
                   help="fit a saved record again instead of flying")
    p.add_argument("--force", action="store_true", help="overwrite an existing vehicle file")
    p.add_argument("--force-arm", action="store_true", help="arm even if health checks fail")
    p.add_argument("--altitude", type=float, default=2.5, help="hover height, m (default 2.5)")
    p.add_argument("--amplitude-deg", type=float, default=6.0,
                   help="roll/pitch doublet amplitude, deg (default 6)")
    p.add_argument("--step-s", type=float, default=0.7,
                   help="duration of each doublet level, s (default 0.7)")
    p.add_argument("--thrust-step", type=float, default=0.04,
                   help="thrust doublet amplitude, normalised (default 0.04; 0 = none)")
    p.add_argument("--repeats", type=int, default=2, help="doublets per axis (default 2)")
    p.add_argument("--envelope-m", type=float, default=2.0,
                   help="leaving a box of this half-size around the start point (or a tilt "
                        "beyond 35 deg) aborts to hold and land, nothing written (default 2)")
    p.add_argument("--quiet", action="store_true", help="no live output")
    args = p.parse_args(argv)
    plot = args.plot or args.out.with_suffix(".png")
    outputs = IdentifyOutputs(args.out, plot, args.record, force=args.force)
    if args.out.exists() and not args.force:
        print(f"companion identify: {args.out} exists: not overwritten (use --force)",
              file=sys.stderr)
        return 2
    if args.from_record is not None:
        return refit(args.from_record, outputs)
    checks = (("--altitude", args.altitude, 1.0, 20.0), ("--amplitude-deg", args.amplitude_deg,
              1.0, 15.0), ("--step-s", args.step_s, 0.2, 1.5),
              ("--thrust-step", args.thrust_step, 0.0, 0.15), ("--repeats", args.repeats, 1, 5),
              ("--envelope-m", args.envelope_m, 0.2, 10.0))
    for name, value, lo, hi in checks:
        if not lo <= value <= hi:
            print(f"companion identify: {name}: must be in [{lo:g}, {hi:g}], got {value:g}",
                  file=sys.stderr)
            return 2
    try:
        config = with_overrides(with_vehicle_file(load_config(args.config), args.vehicle),
                                controller=args.controller, connect_url=args.connect)
    except ConfigError as e:
        print(f"companion identify: {e}", file=sys.stderr)
        return 2
    options = IdentifyOptions(
        connect_url=config.link.connect_url, config=config, tuning=config.tuning,
        controller=config.controller, altitude_m=args.altitude,
        amplitude_deg=args.amplitude_deg, step_s=args.step_s, thrust_step=args.thrust_step,
        repeats=args.repeats, envelope_m=args.envelope_m, force_arm=args.force_arm)
    drift = excitation_drift_m(options)
    if drift > 1.0:
        print(f"companion identify: unsafe excitation: a {args.amplitude_deg:g} deg doublet of "
              f"{args.step_s:g} s drifts about {drift:.1f} m (limit 1 m): use a smaller "
              "--amplitude-deg or --step-s", file=sys.stderr)
        return 2
    return asyncio.run(run_identify(options, outputs, quiet=args.quiet))
