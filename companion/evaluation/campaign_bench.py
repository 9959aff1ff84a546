"""`companion campaign bench`: campaign throughput for 1, 2, 4 … workers on this machine.

For each worker count w it flies ``flights_per_worker × w`` copies of one flight (seeds 0, 1, …)
on the engine — in lockstep at full speed by default, as campaigns fly, so the plants wait for
nothing but the CPU and the throughput is CPU-bound (``--no-lockstep`` and ``--speed-factor``
bench the plant on its own clock) — and measures:

- **flights per minute**: flights ÷ wall time (worker start-up included; a local Ray
  instance's own start is not);
- **CPU cost per simulated second**: Σ CPU seconds of each flight's worker process and of its
  plant (getrusage of the worker over the flight, the plant reaped) ÷ Σ simulated seconds the
  plants ran: how much CPU one second of flight costs, at any speed factor;
- **failed** and **degraded** flights (in lockstep a lockstep timeout, the plant ran free for a
  while; without lockstep a starved control loop: docs/evaluation.md), which say where more
  workers stop being faithful;

and projects the wall time of a 1000-flight campaign from the best measured throughput and,
CPU-bound, from the CPU cost: flights × simulated seconds per flight × CPU per simulated
second ÷ cores. :func:`bench_summary` and :func:`bench_markdown` are pure; :func:`main` is the
command.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
import tempfile
import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

from companion.evaluation.campaign_engine import (EngineUnavailable, FlightTask, choose_engine,
                                                  make_engine, ray_available)
from companion.evaluation.campaign_grid import (DEFAULT_AIRFRAME, GridError, plan_campaign,
                                                with_overrides)
from companion.evaluation.campaign_inputs import (CampaignInputError, check_inputs, load_grid,
                                                  split_list)
from companion.evaluation.cases import FlightResult
from companion.evaluation.evaluate import timing_lost

__all__ = ["BenchTrial", "bench_summary", "bench_markdown", "PROJECTED_FLIGHTS", "main"]

PROJECTED_FLIGHTS = 1000


@dataclass(frozen=True)
class BenchTrial:
    """One worker count's run."""

    workers: int
    flights: int
    ok: int
    degraded: int
    wall_s: float
    cpu_s: float
    """Σ CPU seconds of the flights (worker + plant)."""
    sim_s: float
    """Σ simulated seconds of the flights."""


def _div(a: float, b: float) -> float:
    return a / b if b > 0 and math.isfinite(a) and math.isfinite(b) else math.nan


def bench_summary(trials: Sequence[BenchTrial], *, cores: int,
                  flights: int = PROJECTED_FLIGHTS, setting: Mapping[str, object] | None = None
                  ) -> dict:
    """Figures per trial, the best throughput, and the projections for ``flights`` flights on
    ``cores`` cores."""
    rows = []
    for t in trials:
        rows.append({**asdict(t),
                     "flights_per_min": 60.0 * _div(t.flights, t.wall_s),
                     "cpu_per_sim_s": _div(t.cpu_s, t.sim_s),
                     "sim_s_per_flight": _div(t.sim_s, t.flights),
                     "wall_s_per_flight": _div(t.wall_s, t.flights),
                     "sim_per_wall": _div(t.sim_s, t.wall_s)})
    finite = [r for r in rows if math.isfinite(r["flights_per_min"])]
    best = max(finite, key=lambda r: r["flights_per_min"]) if finite else None
    cpu = sum(t.cpu_s for t in trials)
    sim = sum(t.sim_s for t in trials)
    n = sum(t.flights for t in trials)
    cpu_per_sim = _div(cpu, sim)
    sim_per_flight = _div(sim, n)
    return {
        "setting": dict(setting or {}),
        "cores": cores,
        "trials": rows,
        "cpu_per_sim_s": cpu_per_sim,
        "sim_s_per_flight": sim_per_flight,
        "best_workers": best["workers"] if best else None,
        "best_flights_per_min": best["flights_per_min"] if best else math.nan,
        "projected_flights": flights,
        "projected_wall_s_measured": 60.0 * _div(flights, best["flights_per_min"])
        if best else math.nan,
        "projected_wall_s_cpu_bound": _div(flights * sim_per_flight * cpu_per_sim, cores),
    }


def _hms(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "—"
    m, s = divmod(int(round(seconds)), 60)
    h, m = divmod(m, 60)
    return f"{h} h {m:02d} min" if h else f"{m} min {s:02d} s"


def bench_markdown(summary: Mapping) -> str:
    """The summary as a markdown table and the projections."""
    def f(v: float, d: int = 2) -> str:
        return f"{v:.{d}f}" if isinstance(v, (int, float)) and math.isfinite(v) else "—"
    setting = summary.get("setting", {})
    lines = ["# Campaign benchmark", ""]
    if setting:
        lines += ["Setting: " + ", ".join(f"{k} {v}" for k, v in setting.items()), ""]
    lines += ["| workers | flights | ok | degraded | wall [s] | flights/min | wall s/flight | "
              "sim s/flight | CPU s per sim s | sim s per wall s |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    for r in summary["trials"]:
        lines.append(f"| {r['workers']} | {r['flights']} | {r['ok']} | {r['degraded']} | "
                     f"{f(r['wall_s'], 1)} | {f(r['flights_per_min'])} | "
                     f"{f(r['wall_s_per_flight'], 1)} | {f(r['sim_s_per_flight'], 1)} | "
                     f"{f(r['cpu_per_sim_s'], 3)} | {f(r['sim_per_wall'])} |")
    n = summary["projected_flights"]
    lines += ["",
              f"CPU cost: {f(summary['cpu_per_sim_s'], 3)} CPU s per simulated s (all trials); "
              f"{f(summary['sim_s_per_flight'], 1)} simulated s per flight.",
              f"Best throughput: {f(summary['best_flights_per_min'])} flights/min with "
              f"{summary['best_workers']} workers.",
              f"Projected wall time of {n} such flights: "
              f"{_hms(summary['projected_wall_s_measured'])} at the best measured throughput; "
              f"{_hms(summary['projected_wall_s_cpu_bound'])} CPU-bound on "
              f"{summary['cores']} cores (flights × sim s per flight × CPU s per sim s ÷ cores)."]
    return "\n".join(lines) + "\n"


# --- the command ---------------------------------------------------------------------------------


def main(argv: Sequence[str]) -> int:
    """``companion campaign bench [--workers 1,2,4] [--flights-per-worker K] ...``."""
    p = argparse.ArgumentParser(prog="companion campaign bench",
                                description="Flights per minute for 1, 2, 4 ... workers and "
                                            "the CPU cost per simulated second, with the "
                                            "projected wall time of a 1000-flight campaign; "
                                            "writes bench.json and bench.md.")
    p.add_argument("--workers", default="1,2,4", metavar="LIST", help="default 1,2,4")
    p.add_argument("--flights-per-worker", type=int, default=2, metavar="K",
                   help="flights per worker in each trial (default 2)")
    p.add_argument("--grid", metavar="GRID", help="take cases and airframes from this grid")
    p.add_argument("--case", default="breeze-hover", help="default breeze-hover")
    p.add_argument("--controller", default="mpc", help="default mpc")
    p.add_argument("--wind-level", type=float, default=1.0)
    p.add_argument("--airframe", default=DEFAULT_AIRFRAME)
    p.add_argument("--speed-factor", type=float, default=None, metavar="S",
                   help="plant speed factor (default: 0 = as fast as the CPU allows in "
                        "lockstep, 2 without)")
    p.add_argument("--lockstep", action=argparse.BooleanOptionalAction, default=None,
                   help="fly in lockstep (default: the grid's [run].lockstep, else on: the "
                        "throughput is then CPU-bound)")
    p.add_argument("--engine", choices=("ray", "local"))
    p.add_argument("--out", type=Path, default=Path("campaign-bench"), metavar="DIR")
    p.add_argument("--logs", type=Path, metavar="DIR", help="keep the flights' logs here")
    args = p.parse_args(list(argv))
    try:
        workers = [int(w) for w in split_list([args.workers])]
    except ValueError:
        return _refuse("--workers takes integers, e.g. 1,2,4")
    if not workers or min(workers) < 1 or args.flights_per_worker < 1:
        return _refuse("--workers and --flights-per-worker must be >= 1")
    try:
        grid = with_overrides(load_grid(args.grid), controllers=[args.controller],
                              cases=[args.case], wind_levels=[args.wind_level],
                              airframes=[args.airframe], seeds=[0],
                              speed_factor=args.speed_factor, retries=0,
                              lockstep=args.lockstep)
        planned, _ = plan_campaign(grid)
        engine_name, note = choose_engine(args.engine, ray_available())
    except (GridError, EngineUnavailable) as e:
        return _refuse(str(e))
    if not planned:
        return _refuse(f"{args.controller} on {args.case}: not flown (a preview variant on a "
                       f"hover is the same flight as without)")
    template = planned[0]
    try:
        check_inputs(grid, [template])
    except CampaignInputError as e:
        return _refuse(str(e))
    if note:
        print(f"note: {note}")
    trials: list[BenchTrial] = []
    with tempfile.TemporaryDirectory(prefix="campaign-bench-") as tmp:
        log_root = args.logs or Path(tmp)
        for w in workers:
            n = w * args.flights_per_worker
            tasks = [FlightTask(f"bench-{w}-{i}", dataclasses.replace(template, seed=i),
                                str((log_root / f"workers-{w}").resolve()), 0) for i in range(n)]
            results = _bench_trial(engine_name, w, tasks)
            if results is None:
                return 130
            wall, got = results
            trials.append(BenchTrial(
                workers=w, flights=n, ok=sum(r.outcome == "landed" and r.ok for r in got),
                degraded=sum(bool(r.metrics) and bool(timing_lost(r.spec, r.metrics))
                             for r in got),
                wall_s=wall, cpu_s=sum(float(r.summary.get("cpu_s", 0.0)) for r in got),
                sim_s=sum(float(r.summary.get("sim_s", 0.0)) for r in got)))
            t = trials[-1]
            print(f"{w} worker(s): {n} flights ({t.ok} ok, {t.degraded} degraded) in "
                  f"{t.wall_s:.1f} s: {60 * n / t.wall_s:.2f} flights/min, "
                  f"{t.cpu_s / t.sim_s if t.sim_s else math.nan:.3f} CPU s per simulated s",
                  flush=True)
    setting = {"engine": engine_name, "case": args.case, "controller": args.controller,
               "wind level": f"{args.wind_level:g}", "airframe": args.airframe,
               "lockstep": "on" if grid.lockstep else "off",
               "speed factor": f"{grid.plant_speed_factor:g}"
               + (" (as fast as the CPU allows)" if grid.plant_speed_factor == 0 else ""),
               "flights per worker": args.flights_per_worker}
    summary = bench_summary(trials, cores=os.cpu_count() or 1, setting=setting)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "bench.json").write_text(json.dumps(_json_safe(summary), indent=1) + "\n")
    text = bench_markdown(summary)
    (args.out / "bench.md").write_text(text)
    print(text, end="")
    print(f"wrote {args.out / 'bench.json'}, {args.out / 'bench.md'}")
    return 0


def _json_safe(obj):
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_safe(v) for v in obj]
    return obj


def _bench_trial(engine_name: str, workers: int, tasks: Sequence[FlightTask]
                 ) -> tuple[float, list[FlightResult]] | None:
    """(wall s, results) of flying ``tasks`` on ``workers``; None if interrupted."""
    engine = make_engine(engine_name, workers)
    try:
        t0 = time.monotonic()
        got = [r for _, r in engine.results(tasks)]
        return time.monotonic() - t0, got
    except KeyboardInterrupt:
        return None
    finally:
        engine.close()


def _refuse(text: str) -> int:
    print(f"companion campaign bench: {text}", file=sys.stderr)
    return 2
