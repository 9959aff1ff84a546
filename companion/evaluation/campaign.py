"""`companion campaign`: fly a grid of flights on Ray or a local pool, resumably, and report.

    companion campaign GRID.toml [--out DIR] [--engine ray|local] [--address ADDR] [--jobs J]
    companion campaign report TABLE.csv [--out DIR] [--metric M] [--baseline CTL]
    companion campaign bench [--workers 1,2,4] [--flights-per-worker K]

A grid (a TOML file, companion.evaluation.campaign_grid, and/or lists on the command line) is
controllers × cases × wind levels × airframes × seeds; every flight is
:func:`companion.evaluation.evaluate.run_flight` in a worker of its own (its own plant on free
ports). Everything is checked before the first flight (names, files, and every airframe and
scenario started once on the plant, which refuses a parameter it does not have): bad input
exits 2 naming it. Each flight's row goes into ``OUT/flights.csv`` as it finishes
(companion.evaluation.campaign_table); a flight already in the table (same key) is not flown
again, so the same command resumes an interrupted campaign. docs/campaigns.md has the rest.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

from companion.evaluation import campaign_bench, campaign_report
from companion.evaluation.campaign_engine import (EngineUnavailable, FlightTask, choose_engine,
                                                  make_engine, ray_available)
from companion.evaluation.campaign_grid import (Grid, GridError, parse_seeds, plan_campaign,
                                                with_overrides)
from companion.evaluation.campaign_inputs import (CampaignInputError, bundled_grids,
                                                  check_inputs, float_list, keyed, load_grid,
                                                  split_list)
from companion.evaluation.campaign_table import (TableError, TableWriter, existing_rows,
                                                 flight_row, lockstep_timed_out, read_table)
from companion.evaluation.cases import CASES, CONTROLLERS, FlightSpec

__all__ = ["main", "run_main", "eta_s", "TABLE_NAME"]

TABLE_NAME = "flights.csv"
EXIT_BAD_INPUT = 2
EXIT_INTERRUPTED = 130


def eta_s(done: int, total: int, elapsed_s: float) -> float:
    """Seconds still to go at this run's pace so far (NaN before the first flight)."""
    if done <= 0 or elapsed_s <= 0:
        return math.nan
    return elapsed_s / done * max(0, total - done)


def _expected_sim_s(spec: FlightSpec) -> float:
    kind = spec.definition.kind
    return {"step": 21.0, "hover": 32.0, "waypoints": 41.0}.get(kind, 30.0)


# --- progress --------------------------------------------------------------------------------------


class _Progress:
    """A rich progress bar with ETA on a terminal; a line per flight otherwise."""

    def __init__(self, total: int, already: int, stream=None) -> None:
        self.total, self.done, self.already = total, 0, already
        self.failed = 0
        self.t0 = time.monotonic()
        self.stream = stream or sys.stdout
        self._rich = None
        if self.stream.isatty():
            from rich.console import Console
            from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TextColumn,
                                       TimeElapsedColumn, TimeRemainingColumn)
            self._rich = Progress(TextColumn("[bold]campaign"), BarColumn(),
                                  MofNCompleteColumn(), TextColumn("•"), TimeElapsedColumn(),
                                  TextColumn("• ETA"), TimeRemainingColumn(),
                                  TextColumn("{task.fields[failed]}"),
                                  console=Console(file=self.stream), transient=False)
            self._task = self._rich.add_task("flights", total=total, failed="")
            self._rich.start()

    def update(self, row: dict[str, str]) -> None:
        self.done += 1
        self.failed += row["status"] != "ok"
        rms_text = ""
        for col, name in (("hold_rms_3d_m", "hold RMS"), ("rms_3d_m", "RMS")):
            try:
                value = float(row.get(col, "nan"))
            except ValueError:
                continue
            if math.isfinite(value):
                rms_text = f"{name} {100 * value:.1f} cm"
                break
        last = (f"[{self.done}/{self.total}] {row['run_id']}: {row['outcome'][:80]}"
                + (f", {rms_text}" if row["status"] == "ok" and rms_text else "")
                + (f", lockstep timed out {row.get('lockstep_timeouts')} times (left out of "
                   f"the report's statistics)" if lockstep_timed_out(row) else "")
                + f"; {float(row['wall_s']):.1f} s wall")
        if self._rich is not None:  # the line scrolls above the bar
            self._rich.console.print(last, markup=False, highlight=False)
            self._rich.update(self._task, advance=1,
                              failed=f"• [red]{self.failed} failed" if self.failed else "")
            return
        eta = eta_s(self.done, self.total, time.monotonic() - self.t0)
        eta_text = "—" if not math.isfinite(eta) else time.strftime("%H:%M:%S", time.gmtime(eta))
        print(f"{last}; ETA {eta_text}", file=self.stream, flush=True)

    def close(self) -> None:
        if self._rich is not None:
            self._rich.stop()
            self._rich = None


# --- run -------------------------------------------------------------------------------------------


def _run_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="companion campaign",
        description="Fly a grid of flights — controllers × cases × wind levels × airframes × "
                    "seeds — each with its own plant, on Ray (local or a cluster) or a local "
                    "process pool; stream one row per flight into OUT/flights.csv; resume "
                    "where an interrupted run stopped. Also: 'companion campaign report "
                    "TABLE' (statistics, plots) and 'companion campaign bench' (throughput). "
                    "See docs/campaigns.md.")
    p.add_argument("grid", nargs="?", metavar="GRID",
                   help=f"grid TOML file, or a bundled grid ({', '.join(bundled_grids())}); "
                        f"optional when the lists are given below")
    p.add_argument("--controller", action="append", metavar="LIST",
                   help=f"controllers, comma-separated (of {', '.join(CONTROLLERS)})")
    p.add_argument("--case", action="append", metavar="LIST",
                   help=f"cases (companion evaluate's: {', '.join(CASES)}; or the grid's own)")
    p.add_argument("--wind-level", action="append", metavar="LIST",
                   help="wind levels: scales on the scenario's wind, e.g. 0.5,1,1.5")
    p.add_argument("--airframe", action="append", metavar="LIST",
                   help="airframes (default, or the grid's [airframes.NAME])")
    p.add_argument("--seeds", metavar="K", type=int, help="seeds N .. N+K-1")
    p.add_argument("--seed", metavar="N", type=int, default=0,
                   help="first seed (default 0): seeds N .. N+K-1, K from --seeds or the grid")
    p.add_argument("--speed-factor", type=float, metavar="S",
                   help="plant speed factor (default: 0 = as fast as the CPU allows in "
                        "lockstep, 2 without; in lockstep S > 0 caps the speed at S x real time)")
    p.add_argument("--retries", type=int, metavar="R",
                   help="fly a flight that did not land, or whose timing was lost (a lockstep "
                        "timeout; without lockstep a starved loop), again, up to R times "
                        "(default: the grid's, else 1)")
    p.add_argument("--lockstep", action=argparse.BooleanOptionalAction, default=None,
                   help="the plant waits for the companion's steps: the same flight at any "
                        "machine load (default: the grid's [run].lockstep, else on); "
                        "--no-lockstep runs the plant on its clock at --speed-factor")
    p.add_argument("--out", type=Path, metavar="DIR",
                   help="folder of the table, logs and report (default campaign-<grid name>)")
    p.add_argument("--engine", choices=("ray", "local"),
                   help="ray (default when installed) or local (a process pool)")
    p.add_argument("--address", metavar="ADDR",
                   help="Ray cluster address (what `ray start --head` prints); default: a "
                        "local Ray instance")
    p.add_argument("--jobs", type=int, metavar="J",
                   help="flights at once (default 2 here; on a cluster: its CPUs)")
    p.add_argument("--only", metavar="GLOB",
                   help="fly only the flights whose run id matches (fnmatch), e.g. '*seed3*'")
    p.add_argument("--retry-failed", action="store_true",
                   help="fly the flights the table records as failed again")
    p.add_argument("--dry-run", action="store_true",
                   help="check the grid and print what would be flown; fly nothing")
    p.add_argument("--report", action="store_true",
                   help="write OUT/report.md and OUT/figures/ when the flights are done")
    return p


def _grid_from_args(args: argparse.Namespace) -> Grid:
    grid = load_grid(args.grid)
    count = args.seeds if args.seeds is not None else (len(grid.seeds) if args.seed else None)
    seeds = (parse_seeds({"first": args.seed, "count": count}, "--seeds")
             if count is not None else None)
    return with_overrides(grid, controllers=split_list(args.controller), cases=split_list(args.case),
                          wind_levels=float_list(args.wind_level, "--wind-level"),
                          airframes=split_list(args.airframe), seeds=seeds,
                          speed_factor=args.speed_factor, retries=args.retries,
                          lockstep=args.lockstep)


def _default_out(args: argparse.Namespace) -> Path:
    stem = Path(args.grid).stem if args.grid else "cli"
    return Path(f"campaign-{stem}")


def _say(text: str) -> None:
    print(text, flush=True)


def _refuse(text: str) -> int:
    print(f"companion campaign: {text}", file=sys.stderr)
    return EXIT_BAD_INPUT


def run_main(argv: Sequence[str]) -> int:
    """Fly a campaign (see the module docstring); exit 0 when every flight of the table landed
    and was measured, 1 when some failed, 2 bad input, 130 interrupted (SIGINT, or SIGTERM as
    a cluster's scheduler sends it: both taken even where the shell started us with SIGINT
    ignored, as it does a background job)."""
    previous = {sig: signal.signal(sig, _interrupt) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        return _run(argv)
    except KeyboardInterrupt:
        print("\ncompanion campaign: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def _interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt


def _run(argv: Sequence[str]) -> int:
    import fnmatch

    parser = _run_parser()
    args = parser.parse_args(list(argv))
    if args.jobs is not None and args.jobs < 1:
        return _refuse("--jobs must be >= 1")
    if args.address and args.engine == "local":
        return _refuse("--address is a Ray cluster's: use it with --engine ray")
    try:
        grid = _grid_from_args(args)
        specs, notes = plan_campaign(grid)
        engine_name, engine_note = choose_engine(args.engine, ray_available())
    except GridError as e:
        return _refuse(str(e))
    except EngineUnavailable as e:
        return _refuse(str(e))
    jobs = args.jobs or (None if args.address else 2)
    try:
        check_inputs(grid, specs, concurrency=jobs or 4)
    except CampaignInputError as e:
        return _refuse(str(e))
    out = args.out or _default_out(args)
    plan = keyed(specs)
    planned_keys = {k for k, _ in plan}
    try:
        rows = existing_rows(out / TABLE_NAME)
    except TableError as e:
        return _refuse(str(e))
    stray = [r for r in rows if r.get("key") not in planned_keys]
    if stray:
        return _refuse(f"{out / TABLE_NAME} holds {len(stray)} flight(s) that are not in this "
                       f"grid (e.g. {stray[0].get('run_id')}): a table holds one campaign; use "
                       f"another --out")
    if args.retry_failed:
        rows = [r for r in rows if r.get("status") == "ok"]
    have = {r["key"] for r in rows}
    todo = [(k, s) for k, s in plan if k not in have
            and (not args.only or fnmatch.fnmatch(s.run_id, args.only))]
    for n in notes:
        _say(f"note: {n}")
    if engine_note:
        _say(f"note: {engine_note}")
    _say(f"companion campaign: {len(plan)} flights ({len(grid.controllers)} controllers × "
         f"{len(grid.cases)} cases × {len(grid.wind_levels)} wind levels × "
         f"{len(grid.airframes)} airframes × {len(grid.seeds)} seeds"
         f"{', preview variants on hovers left out' if notes else ''}); {len(have)} already "
         f"in {out / TABLE_NAME}; {len(todo)} to fly on {engine_name}"
         f"{f' at {args.address}' if args.address else ''}"
         f"{f' with {jobs} at a time' if jobs else ''}, {_timing_text(grid)}")
    if args.dry_run:
        for _, s in todo:
            _say(f"  {s.run_id}")
        return 0
    try:
        table = TableWriter(out / TABLE_NAME)
        if args.retry_failed and len(table.rows) > len(rows):
            table.rewrite(rows)
    except (TableError, OSError) as e:
        return _refuse(str(e))
    _write_meta(out, argv, grid, engine_name, jobs, args.address)
    try:
        failed = _fly(todo, out, grid.retries, engine_name, jobs, args.address, table)
    except EngineUnavailable as e:
        return _refuse(str(e))
    if failed is None:
        return EXIT_INTERRUPTED
    final = read_table(out / TABLE_NAME)
    bad = sum(r.get("status") != "ok" for r in final)
    _say(f"table {out / TABLE_NAME}: {len(final)} of the grid's {len(plan)} flights, "
         f"{bad} failed" + (" (--retry-failed flies them again)" if bad else ""))
    if args.report:
        from companion.evaluation.campaign_report import write_report
        for path in write_report(final, out, table_name=TABLE_NAME):
            _say(f"wrote {path}")
    return 1 if bad else 0


def _timing_text(grid: Grid) -> str:
    """How the plants keep time: 'lockstep at full speed', 'lockstep, at most 2x real time',
    'speed factor 2 (no lockstep)'."""
    sf = grid.plant_speed_factor
    if grid.lockstep:
        return "lockstep at full speed" if sf == 0 else f"lockstep, at most {sf:g}x real time"
    return f"speed factor {sf:g} (no lockstep)"


def _write_meta(out: Path, argv: Sequence[str], grid: Grid, engine: str,
                jobs: int | None, address: str | None) -> None:
    """OUT/campaign.json: the command (no paths of this machine), the grid, the engine."""
    words = [Path(w).name if os.path.isabs(w) else w for w in argv]
    meta = {"command": " ".join(["companion campaign", *words]), "engine": engine,
            "jobs": jobs, "cluster": bool(address), "controllers": grid.controllers,
            "cases": grid.cases, "wind_levels": grid.wind_levels, "airframes": grid.airframes,
            "seeds": {"first": min(grid.seeds), "last": max(grid.seeds),
                      "count": len(grid.seeds)},
            "speed_factor": grid.plant_speed_factor, "retries": grid.retries,
            "lockstep": grid.lockstep,
            "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    (out / "campaign.json").write_text(json.dumps(meta, indent=1) + "\n")


def _fly(todo: Sequence[tuple[str, FlightSpec]], out: Path, retries: int, engine_name: str,
         jobs: int | None, address: str | None, table: TableWriter) -> int | None:
    """Fly ``todo`` and append each row as it finishes; the number failed, or None when
    interrupted (the table then holds every flight that finished)."""
    if not todo:
        return 0
    log_dir = out / "logs"
    tasks = [FlightTask(k, s, str(log_dir.resolve()), retries) for k, s in
             sorted(todo, key=lambda ks: -_expected_sim_s(ks[1]))]
    try:
        engine = make_engine(engine_name, jobs, address)
    except EngineUnavailable:
        raise
    except Exception as e:  # Ray could not start or reach the cluster
        raise EngineUnavailable(f"the {engine_name} engine did not start: "
                                f"{type(e).__name__}: {e}") from None
    progress = _Progress(len(tasks), len(table.rows))
    failed = 0
    try:
        for task, result in engine.results(tasks):
            row = flight_row(task.key, result, out)
            table.append(row)
            failed += row["status"] != "ok"
            progress.update(row)
    except KeyboardInterrupt:
        progress.close()
        engine.close()
        print(f"\ncompanion campaign: interrupted; {progress.done} of {len(tasks)} flights "
              f"finished and are in {out / TABLE_NAME}. Run the same command to fly the rest.",
              file=sys.stderr)
        return None
    finally:
        progress.close()
        engine.close()
    _say(f"{len(tasks) - failed}/{len(tasks)} flights landed and measured in "
         f"{time.monotonic() - progress.t0:.0f} s")
    return failed


# --- entry -----------------------------------------------------------------------------------------


SUBCOMMANDS: dict[str, Callable[[Sequence[str]], int]] = {
    "report": campaign_report.main, "bench": campaign_bench.main}


def main(argv: Sequence[str] | None = None) -> int:
    """``companion campaign [report|bench] ...``."""
    args = list(sys.argv[1:] if argv is None else argv)
    if args and args[0] in SUBCOMMANDS:
        return SUBCOMMANDS[args[0]](args[1:])
    return run_main(args)
