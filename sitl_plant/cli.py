"""``sitl-plant``: run the simulated PX4 vehicle (default, or ``serve``), or ``bench`` the physics.

    sitl-plant [serve] [--instance I] [--speed-factor K] [--scenario NAME|FILE] [--wind-scale K] ...
    sitl-plant bench [...]            # sitl_plant.bench (physics benchmark, step responses)
    sitl-plant probe [--port P] ...   # sitl_plant.probe (attitude steps against any PX4 vehicle)
"""

from __future__ import annotations

import argparse
import asyncio
import signal
import sys

from sitl_plant.impairment import ImpairmentConfig
from sitl_plant.telemetry import Home

DESCRIPTION = """\
A simulated PX4 quadrotor (SIH-like physics, wind) on the MAVLink wire, as PX4 SITL presents
itself: the offboard-API link sends from UDP 14580+I to 14540+I, the ground-station link from
18570+I to 14550; both answer whoever talks to them. Once bound it prints one line
"sitl-plant ready instance=.. sysid=.. offboard=HOST:P->HOST:P gcs=HOST:P->HOST:P speed=K".
SIGINT/SIGTERM end it cleanly (the log is flushed and closed).
Subcommands: "serve" (the default), "bench" (physics benchmark and the inner loop's step
responses beside PX4's: sitl-plant bench --help) and "probe" (PX4's attitude step probe against
any PX4 vehicle's offboard link: sitl-plant probe --help)."""


def _home(text: str) -> Home:
    parts = text.split(",")
    if len(parts) != 3:
        raise argparse.ArgumentTypeError(f"expected LAT,LON,ALT, got {text!r}")
    try:
        lat, lon, alt = (float(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected three numbers LAT,LON,ALT, got {text!r}") from None
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0) or alt != alt:
        raise argparse.ArgumentTypeError(f"LAT within ±90, LON within ±180, ALT a number: {text!r}")
    return Home(lat, lon, alt)


def _port(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a port number: {text!r}") from None
    if not 0 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"port must be within 0..65535, got {value}")
    return value


def _param(text: str) -> tuple[str, str]:
    from sitl_plant.params import parse_param_assignment
    try:
        return parse_param_assignment(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="sitl-plant", description=DESCRIPTION,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--instance", type=int, default=0, metavar="I",
                   help="PX4 SITL instance: system id I+1, ports offset by I (default 0)")
    p.add_argument("--speed-factor", type=float, default=1.0, metavar="K",
                   help="simulated seconds per wall second, like PX4_SIM_SPEED_FACTOR (default 1); "
                        "0 = as fast as the CPU allows, with --lockstep only")
    p.add_argument("--lockstep", action="store_true",
                   help="simulated time advances only when the client's step for the tick has "
                        "arrived (NAMED_VALUE_INT LOCKSTEP stamps; docs/plant-server.md#lockstep); "
                        "the same flight at any machine load")
    p.add_argument("--lockstep-timeout-s", type=float, default=None, metavar="S",
                   help="with --lockstep: wall seconds to wait for a step before running free "
                        "(counted and logged as a lockstep timeout; default 2)")
    p.add_argument("--scenario", default="calm", metavar="NAME|FILE",
                   help="wind scenario: a bundled name (calm, breeze, paper-constant, paper-gust, "
                        "paper-gaussian, dryden-light, dryden-moderate) or a TOML file (default calm)")
    p.add_argument("--wind-scale", type=float, default=1.0, metavar="K",
                   help="multiply every magnitude of the wind of every scenario loaded (--scenario "
                        "and any bundled one SIM_WIND_SCEN switches in) by K, 0..10: force and "
                        "air-velocity vectors, Gaussian sigmas and means, Dryden W20 and "
                        "sigma_horizontal_mps; times, directions and filter settings kept. Winds "
                        "set through SIM_WIND_* parameters are values, not scaled (default 1; "
                        "recorded in the --log sidecar)")
    p.add_argument("--vehicle", default=None, metavar="FILE",
                   help="vehicle TOML file (default: bundled PX4 SIH quadx)")
    p.add_argument("--home", type=_home, default=Home(47.397742, 8.545594, 488.0),
                   metavar="LAT,LON,ALT",
                   help="home position, deg, deg, m AMSL (default PX4 SITL's 47.397742,8.545594,488)")
    p.add_argument("--seed", type=int, default=0, metavar="N",
                   help="seed of the wind and of the link impairment (default 0)")
    p.add_argument("--log", default=None, metavar="FILE.csv",
                   help="write the ground-truth CSV log here (format: docs/plant-server.md)")
    p.add_argument("--log-rate-hz", type=float, default=None, metavar="HZ",
                   help="decimate the log to this simulated rate (default: every physics step)")
    p.add_argument("--bind", default="127.0.0.1", metavar="ADDR",
                   help="local address of both links (default 127.0.0.1)")
    p.add_argument("--offboard-local-port", type=_port, default=None, metavar="P",
                   help="offboard link local port (default 14580+I; 0 = ephemeral)")
    p.add_argument("--offboard-remote-port", type=_port, default=None, metavar="P",
                   help="offboard link sends here until a client talks (default 14540+I)")
    p.add_argument("--gcs-local-port", type=_port, default=None, metavar="P",
                   help="ground-station link local port (default 18570+I; 0 = ephemeral)")
    p.add_argument("--gcs-remote-port", type=_port, default=14550, metavar="P",
                   help="ground-station link sends here until a client talks (default 14550)")
    p.add_argument("--param", type=_param, action="append", default=[], metavar="NAME=VALUE",
                   help="set a parameter at start, e.g. COM_OBL_RC_ACT=4 or SIM_WIND_SPD=3 "
                        "(repeatable)")
    p.add_argument("--loss-pct", type=float, default=0.0, metavar="PCT",
                   help="link impairment: datagram loss, percent, both directions (default 0)")
    p.add_argument("--latency-ms", type=float, default=0.0, metavar="MS",
                   help="link impairment: added one-way latency, simulated ms (default 0)")
    p.add_argument("--jitter-ms", type=float, default=0.0, metavar="MS",
                   help="link impairment: latency standard deviation, ms (default 0)")
    p.add_argument("--duplicate-pct", type=float, default=0.0, metavar="PCT",
                   help="link impairment: datagram duplication, percent (default 0)")
    p.add_argument("--physics-rate-hz", type=float, default=500.0, metavar="HZ",
                   help="physics step rate, simulated Hz, 250..20000 (default 500)")
    p.add_argument("--tlog", default=None, metavar="FILE.tlog",
                   help="telemetry log of every MAVLink frame in and out (QGC, MAVExplorer, "
                        "pymavlink read it)")
    p.add_argument("--signing-key-file", default=None, metavar="FILE",
                   help="MAVLink 2 signing key: PX4's mavlink-signing-key.bin (32-byte key + "
                        "8-byte timestamp) or a bare 32-byte key; with --param MAV_SIGN_CFG=1 "
                        "(or 2) unsigned frames are dropped")
    p.add_argument("--log-max-mb", type=float, default=2048.0, metavar="MB",
                   help="each log (--log, --tlog) stops at this size (default 2048)")
    return p


def _options(args: argparse.Namespace):
    from sitl_plant.server import DEFAULT_LOCKSTEP_TIMEOUT_S, ServerOptions
    if args.lockstep_timeout_s is not None and not args.lockstep:
        raise ValueError("--lockstep-timeout-s: only with --lockstep")
    timeout = (DEFAULT_LOCKSTEP_TIMEOUT_S if args.lockstep_timeout_s is None
               else args.lockstep_timeout_s)
    return ServerOptions(
        instance=args.instance, speed_factor=args.speed_factor, scenario=args.scenario,
        wind_scale=args.wind_scale,
        vehicle=args.vehicle, home=args.home, seed=args.seed, log_path=args.log,
        log_rate_hz=args.log_rate_hz, bind=args.bind,
        offboard_local_port=args.offboard_local_port,
        offboard_remote_port=args.offboard_remote_port,
        gcs_local_port=args.gcs_local_port, gcs_remote_port=args.gcs_remote_port,
        params=tuple(args.param),
        impairment=ImpairmentConfig(loss_pct=args.loss_pct, latency_ms=args.latency_ms,
                                    jitter_ms=args.jitter_ms, duplicate_pct=args.duplicate_pct),
        physics_rate_hz=args.physics_rate_hz, tlog_path=args.tlog, log_max_mb=args.log_max_mb,
        signing_key_file=args.signing_key_file, lockstep=args.lockstep,
        lockstep_timeout_s=timeout)


async def _serve_until_signal(options) -> int:
    from sitl_plant.server import serve
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    return await serve(options, stop=stop)


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``sitl-plant`` console script."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "--version":
        from importlib.metadata import PackageNotFoundError, version
        try:
            print(f"sitl-plant {version('px4-mpc-companion')}")
        except PackageNotFoundError:
            print("sitl-plant unknown (not installed)")
        return 0
    if argv and argv[0] == "bench":
        from sitl_plant.bench import main as bench_main
        return bench_main(argv[1:])
    if argv and argv[0] == "probe":
        from sitl_plant.probe import main as probe_main
        return probe_main(argv[1:])
    if argv and argv[0] == "serve":
        argv = argv[1:]
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        options = _options(args)
        return asyncio.run(_serve_until_signal(options))
    except ValueError as exc:  # bad option, config, scenario, vehicle, parameter, or bind error
        print(f"sitl-plant: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
