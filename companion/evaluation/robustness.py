"""`companion robustness`: the paper mission on vehicles slower or faster than PX4 SITL's.

A benchmark, not a test: for the bundled plant with its attitude loop scaled by PX4 parameters
(MC_ROLL_P / MC_PITCH_P = 4 / k and MC_ROLLRATE_K / MC_PITCHRATE_K = 1 / k slow both loops by
about k; k = 0.5 is twice as fast) and an extra link delay (`sitl-plant --latency-ms`), it
identifies the vehicle (`companion identify`, its holds flown by the PID baseline, which needs
no model of the attitude loop), then flies the paper mission twice (with `mpc`, or
`--controller mpc-offset-free`): with the identified model (`--vehicle`) and with the default
model left as it is. Over the last 2 s of
the final hold it reports the peak-to-peak per axis and the share of roll/pitch setpoints at
the tilt bound, and the outcome. Writes a Markdown table and JSON (``--out``).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import sys
from pathlib import Path
from typing import Sequence

import numpy as np

from companion.control.identification import load_vehicle_model, with_vehicle
from companion.control.supervisor import HANDOVER_SUFFIX
from companion.control.tuning import Tuning, load_tuning
from companion.evaluation.logs import read_flight_log
from companion.flight.config import AppConfig
from companion.flight.mission import load_mission
from companion.flight.runner import FlightOptions, fly
from companion.link.plant_process import PlantProcess

SLOWDOWNS = (0.5, 1.0, 2.5, 4.0)
DELAYS_MS = (0.0, 50.0, 100.0)
SPEED_FACTOR = 2.0
HOLD_WINDOW_S = 2.0
AT_BOUND_DEG = 0.5
"""A setpoint within this of the tilt limit counts as at its bound."""


def plant_args(slowdown: float, delay_ms: float) -> list[str]:
    p, k = 4.0 / slowdown, 1.0 / slowdown
    params = [f"MC_ROLL_P={p:g}", f"MC_PITCH_P={p:g}", f"MC_ROLLRATE_K={k:g}",
              f"MC_PITCHRATE_K={k:g}"]
    return [a for param in params for a in ("--param", param)] + ["--latency-ms", f"{delay_ms:g}"]


def hold_figures(log_path: Path, tilt_limit_deg: float) -> dict:
    """Peak-to-peak (m, per axis) and the share of roll/pitch setpoints at the bound over the
    last HOLD_WINDOW_S of the mission, and when (s after the mission's start) the supervisor
    handed a limit-cycling MPC over to the PID (NaN if it did not), from the flight log."""
    log = read_flight_log(log_path)
    t, mission = log["t_s"], log["phase"] == "mission"
    if not mission.any():
        return {"hold_p2p_m": [math.nan] * 3, "at_bound": math.nan, "max_tilt_sp_deg": math.nan,
                "handover_s": math.nan}
    w = mission & (t >= t[mission][-1] - HOLD_WINDOW_S)
    pos = np.column_stack([log["pos_n_m"], log["pos_e_m"], log["pos_d_m"]])[w]
    sp = np.abs(np.column_stack([log["sp_roll_deg"], log["sp_pitch_deg"]]))
    handed = np.flatnonzero(np.char.endswith(log["status"].astype(str), HANDOVER_SUFFIX))
    return {"hold_p2p_m": np.ptp(pos, axis=0).tolist(),
            "at_bound": float(np.mean(np.any(sp[w] >= tilt_limit_deg - AT_BOUND_DEG, axis=1))),
            "max_tilt_sp_deg": float(np.nanmax(sp[mission])),
            "handover_s": float(t[handed[0]] - t[mission][0]) if handed.size else math.nan}


async def _fly(args: list[str], tuning: Tuning, log_path: Path, controller: str) -> dict:
    async with PlantProcess(speed_factor=SPEED_FACTOR, extra_args=args) as plant:
        summary = await fly(FlightOptions(connect_url=plant.connect_url,
                                          mission=load_mission("paper"), tuning=tuning,
                                          controller=controller, log_path=log_path,
                                          config=AppConfig()))
    return {"outcome": summary.outcome, **hold_figures(log_path, tuning.tilt_abs_max_deg)}


async def _identify(args: list[str], vehicle_path: Path) -> str:
    async with PlantProcess(speed_factor=SPEED_FACTOR, extra_args=args) as plant:
        proc = await asyncio.create_subprocess_exec(
            sys.executable, "-m", "companion", "identify", "--connect", plant.connect_url,
            "--out", str(vehicle_path), "--force", "--quiet", "--controller", "pid",
            stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.STDOUT)
        out, _ = await proc.communicate()
    return "" if proc.returncode == 0 else out.decode(errors="replace").strip().splitlines()[-1]


async def one_vehicle(slowdown: float, delay_ms: float, work: Path, controller: str) -> dict:
    args = plant_args(slowdown, delay_ms)
    name = f"k{slowdown:g}-d{delay_ms:g}"
    tuning = load_tuning("default")
    row: dict = {"slowdown": slowdown, "delay_ms": delay_ms}
    vehicle = work / f"{name}.toml"
    row["identify_error"] = await _identify(args, vehicle)
    if not row["identify_error"]:
        model = load_vehicle_model(vehicle)
        row["identified"] = {"latency_s": model.latency_s,
                             "attitude_time_constant_s": model.attitude_time_constant_s,
                             "thrust_latency_s": model.thrust_latency_s}
        row["with_identified"] = await _fly(args, with_vehicle(tuning, vehicle),
                                            work / f"{name}-identified.csv", controller)
    row["with_default"] = await _fly(args, tuning, work / f"{name}-default.csv", controller)
    return row


def table(rows: list[dict]) -> str:
    def cells(f: dict | None) -> str:
        if f is None:
            return "– | – | –"
        p2p = " / ".join(f"{100 * v:.1f}" for v in f["hold_p2p_m"])
        handover = f.get("handover_s", math.nan)
        outcome = f["outcome"] + ("" if math.isnan(handover) else f", PID from {handover:.1f} s")
        return f"{outcome} | {p2p} | {100 * f['at_bound']:.0f} % (max {f['max_tilt_sp_deg']:.0f}°)"
    lines = ["| attitude loop | extra delay | identified L / tau / L_T (s) | identified model: outcome | "
             "hold p2p n/e/d (cm) | sp at bound | default model: outcome | hold p2p n/e/d (cm) "
             "| sp at bound |", "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        ident = r.get("identified")
        thrust = ident.get("thrust_latency_s") if ident else None
        fit = (f"{ident['latency_s']:.3f} / {ident['attitude_time_constant_s']:.3f} / "
               + ("–" if thrust is None else f"{thrust:.3f}") if ident
               else f"refused: {r['identify_error']}")
        lines.append(f"| ×{r['slowdown']:g} | {r['delay_ms']:g} ms | {fit} | "
                     f"{cells(r.get('with_identified'))} | {cells(r['with_default'])} |")
    return "\n".join(lines)


async def run(slowdowns: Sequence[float], delays: Sequence[float], work: Path,
              controller: str = "mpc") -> list[dict]:
    jobs = [(k, d) for k in slowdowns for d in delays]
    rows: list[dict] = []
    for i in range(0, len(jobs), 2):   # two vehicles at a time: this machine has two cores
        batch = jobs[i:i + 2]
        rows += await asyncio.gather(*(one_vehicle(k, d, work, controller) for k, d in batch))
        for r in rows[-len(batch):]:
            print(f"×{r['slowdown']:g} +{r['delay_ms']:g} ms: identified "
                  f"{(r.get('with_identified') or {}).get('outcome', r['identify_error'])}, "
                  f"default {r['with_default']['outcome']}", flush=True)
    return rows


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="companion robustness", description=__doc__.split("\n\n")[0])
    p.add_argument("--slowdown", default=",".join(f"{k:g}" for k in SLOWDOWNS),
                   help="attitude-loop slowdowns k, comma-separated (default 0.5,1,2.5,4)")
    p.add_argument("--delay-ms", default=",".join(f"{d:g}" for d in DELAYS_MS),
                   help="extra link delays, ms, comma-separated (default 0,50,100)")
    p.add_argument("--controller", default="mpc", choices=("mpc", "mpc-offset-free"),
                   help="the MPC flown with each model (default mpc)")
    p.add_argument("--out", default="robustness-output", help="folder for the table and logs")
    args = p.parse_args(argv)
    try:
        slowdowns = [float(v) for v in args.slowdown.split(",")]
        delays = [float(v) for v in args.delay_ms.split(",")]
    except ValueError:
        print("companion robustness: --slowdown and --delay-ms take numbers", file=sys.stderr)
        return 2
    if not all(0.25 <= k <= 8 for k in slowdowns) or not all(0 <= d <= 500 for d in delays):
        print("companion robustness: need 0.25 <= slowdown <= 8 and 0 <= delay <= 500 ms",
              file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = asyncio.run(run(slowdowns, delays, out, args.controller))
    (out / "robustness.json").write_text(json.dumps(rows, indent=1))
    text = table(rows)
    (out / "robustness.md").write_text(text + "\n")
    print(text)
    return 0
