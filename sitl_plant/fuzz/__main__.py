"""Seeded hostile-traffic fuzzer of the plant server, and a benchmark of how the plant holds up.

    python -m sitl_plant.fuzz [--datagrams 100000] [--rate-hz 2000] [--seed 0] [--signing]
                              [--json FILE]

Starts ``python -m sitl_plant`` on ephemeral 127.0.0.1 ports with a legitimate client on each
link (offboard: MAV_TYPE_ONBOARD_CONTROLLER, ground station: MAV_TYPE_GCS; both signed in
``--signing`` mode, where the plant runs with a key and MAV_SIGN_CFG=2). Before the clients'
first frame the fuzzer (its own sockets) sends 200 datagrams that hold no MAVLink message
(random bytes, broken frames, frames of unknown message ids) to both links: none may take a
link. The client then reads every parameter, measures its telemetry and HEARTBEAT for a
baseline, keeps measuring while the fuzzer sends hostile datagrams to both links at
``--rate-hz``, then reads the parameters again, stops the plant with SIGTERM and reads its exit
summary and ground-truth log. It prints the figures and the verdicts; the exit code is 0 if
every verdict holds, else 1.

Without signing the plant obeys MAVLink as PX4 does, so the fuzzer never sends what would be
obeyed by design: in-range PARAM_SETs of real names, arming, termination, mode, take-off, land,
RTL or reposition commands, SET_MESSAGE_INTERVAL of a streamed message (HEARTBEAT aside, which
PX4 refuses) and REQUEST_MESSAGE of a message the client measures (telemetry, HEARTBEAT). With
signing it also sends "obey-me" frames that would change the vehicle if obeyed, unsigned, signed
with a wrong key, or replayed / forged with the right key's old signature blocks.
"""

from __future__ import annotations

import argparse
import json
import math
import sys

from sitl_plant.fuzz.report import FuzzConfig
from sitl_plant.fuzz.run import run_fuzz
from sitl_plant.fuzz.table import format_report


def build_parser() -> argparse.ArgumentParser:
    """The command line."""
    p = argparse.ArgumentParser(prog="python -m sitl_plant.fuzz", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--datagrams", type=int, default=100_000)
    p.add_argument("--rate-hz", type=float, default=2000.0, help="fuzz datagrams per wall second")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--signing", action="store_true",
                   help="plant with a signing key and MAV_SIGN_CFG=2; adds obey-me frames")
    p.add_argument("--baseline-s", type=float, default=3.0, help="wall seconds of baseline")
    p.add_argument("--json", default=None, metavar="FILE", help="also write the report here")
    return p


def main(argv: list[str] | None = None) -> int:
    """Run one fuzz benchmark, print its table (and write its JSON); 0 if every verdict held."""
    p = build_parser()
    args = p.parse_args(argv)
    if args.datagrams < 1 or not (math.isfinite(args.rate_hz) and args.rate_hz > 0):
        p.error("--datagrams must be >= 1 and --rate-hz > 0")
    report = run_fuzz(FuzzConfig(datagrams=args.datagrams, rate_hz=args.rate_hz, seed=args.seed,
                                 signing=args.signing, baseline_s=args.baseline_s))
    print(format_report(report))
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump(report.to_dict(), f, indent=2)
    return 0 if all(report.verdicts().values()) else 1


if __name__ == "__main__":
    sys.exit(main())
