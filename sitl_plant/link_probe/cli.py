"""Link-rule probe: the same MAVLink experiments against PX4 SITL or the plant, side by side.

    python -m sitl_plant.link_probe --vehicle plant [--experiments peer,interval] [--json FILE]
    python -m sitl_plant.link_probe --vehicle px4 --px4-start 'FRESH=1 <px4-dir>/start-px4-sih.sh LOG' \\
        --px4-stop 'kill -TERM "$(cat <px4-dir>/px4.pid)"' [--json FILE]
    python -m sitl_plant.link_probe --compare px4.json plant.json      # markdown: figure | px4 | plant

Whatever claims to behave like PX4 is held against PX4: this tool runs one set of experiments on
either vehicle, each on a FRESH vehicle (a link's peer is fixed by the first datagram it hears),
and prints the figures (``--json`` writes them; ``--compare`` puts two runs in one table).

* ``--vehicle plant`` starts ``python -m sitl_plant`` per experiment on 127.0.0.1 with ephemeral
  local ports, the probe's own client sockets as its remote ports, and stops it with SIGTERM.
* ``--vehicle px4`` runs ``--px4-start`` (a shell command that returns once PX4 is ready) and
  ``--px4-stop`` around each experiment and talks to PX4 SITL's default ports: offboard link
  PX4 14580 -> 14540, GCS link 18570 -> 14550, SIH ground truth (HIL_STATE_QUATERNION) -> 19410.

Experiments (wall time on the host's monotonic clock: this measures a real link):

* ``peer``: who gets the telemetry after a junk datagram / a valid frame / a later sender.
* ``interval``: SET/GET_MESSAGE_INTERVAL results and the stream rates they give.
* ``params``: PARAM_REQUEST_LIST pace, a repeated request, 50 requests in one datagram.
* ``commands``: unknown command, NAV_TAKEOFF disarmed and below home, DO_SET_MODE ACKs,
  auto-disarm.
* ``offboard``: offboard climb on SET_ATTITUDE_TARGET, then loss of setpoints: failsafe, mode,
  descent, touchdown, disarm.

Only for simulated vehicles: it arms and flies the vehicle. Binds only 127.0.0.1.
"""

from __future__ import annotations

import argparse
import json
import shlex
import subprocess
import sys
from typing import Sequence

from sitl_plant.link_probe.compare import compare_markdown, format_table
from sitl_plant.link_probe.experiments import EXPERIMENTS, run_probe
from sitl_plant.link_probe.readouts import Figures
from sitl_plant.link_probe.vehicles import PlantVehicle, Px4Vehicle, Vehicle


def _experiments(text: str) -> list[str]:
    names = [n.strip() for n in text.split(",") if n.strip()]
    bad = [n for n in names if n not in EXPERIMENTS]
    if bad or not names:
        raise argparse.ArgumentTypeError(f"experiments are {','.join(EXPERIMENTS)}; got {text!r}")
    return names


def build_parser() -> argparse.ArgumentParser:
    """The command line."""
    p = argparse.ArgumentParser(prog="python -m sitl_plant.link_probe",
                                description=__doc__.split("\n\n")[0],
                                epilog="\n\n".join(__doc__.split("\n\n")[1:]),
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--vehicle", choices=("plant", "px4"))
    p.add_argument("--experiments", type=_experiments, default=list(EXPERIMENTS),
                   metavar="LIST", help=f"comma-separated, default {','.join(EXPERIMENTS)}")
    p.add_argument("--json", metavar="FILE", help="write all figures here")
    p.add_argument("--px4-start", metavar="CMD",
                   help="shell command that starts a fresh PX4 SITL and returns once it is ready")
    p.add_argument("--px4-stop", metavar="CMD", help="shell command that stops it")
    p.add_argument("--plant-arg", action="append", default=[], metavar="ARG",
                   help="extra argument for python -m sitl_plant (repeatable)")
    p.add_argument("--compare", nargs=2, metavar=("A.json", "B.json"),
                   help="print a markdown table figure | A | B of two --json files and exit")
    return p


def _vehicle(args: argparse.Namespace, parser: argparse.ArgumentParser) -> Vehicle:
    if args.vehicle == "plant":
        return PlantVehicle(args.plant_arg)
    if args.vehicle == "px4":
        if not (args.px4_start and args.px4_stop):
            parser.error("--vehicle px4 needs --px4-start CMD and --px4-stop CMD")
        return Px4Vehicle(args.px4_start, args.px4_stop)
    parser.error("give --vehicle plant|px4 or --compare A.json B.json")
    raise AssertionError


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point: run the probe, or compare two runs."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.compare:
        docs = []
        for path in args.compare:
            with open(path, encoding="utf-8") as fh:
                docs.append(json.load(fh))
        print(compare_markdown(*docs))
        return 0
    vehicle = _vehicle(args, parser)
    print(f"link probe against {vehicle.name}: {', '.join(args.experiments)}"
          + (f" (start: {shlex.quote(args.px4_start)})" if args.vehicle == "px4" else ""),
          flush=True)

    def report(name: str, figures: Figures) -> None:
        print(format_table(vehicle.name, name, figures), flush=True)
    try:
        result = run_probe(vehicle, args.experiments, report)
    except (RuntimeError, OSError, subprocess.TimeoutExpired) as exc:
        print(f"link_probe: {exc}", file=sys.stderr)
        return 1
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(result, fh, indent=2, allow_nan=False, default=str)
    return 0
