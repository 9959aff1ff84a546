"""`companion px4`: fly a mission on PX4 SITL and measure it in PX4's estimate and on SIH's truth.

PX4 SITL with the SIH simulator (docs/flying-px4.md says how to build and start it) sends the
simulated body's true state as HIL_STATE_QUATERNION to UDP 19410 (lat/lon/alt, attitude; no
estimator in it). This command listens there while `fly` flies the mission over the offboard
link, then measures the flight twice: on PX4's own estimate (the companion's flight log) and on
the ground truth, with the same reference (relative to where the vehicle armed). Controllers:
ours, or `px4-position` (the reference as position setpoints, flown by PX4's mc_pos_control).

Figures per axis: rise 10–90 % (from the true crossings, wherever they fall — a controller that
previews the step starts early), overshoot past the final reference, and over the final hold
(its last 2 s) the peak-to-peak and the 3-D RMS error; the 3-D RMS error over the mission.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from companion.evaluation import metrics as m
from companion.evaluation.logs import read_flight_log

TRUTH_PORT = 19410
"""Where PX4 SITL's SIH sends HIL_STATE_QUATERNION (instance 0)."""
EARTH_RADIUS_M = 6_371_000.0
HOLD_WINDOW_S = 2.0


class TruthRecorder(asyncio.DatagramProtocol):
    """HIL_STATE_QUATERNION rows (arrival s on the host's monotonic clock, lat deg, lon deg,
    alt m) as they arrive. SIH leaves time_usec at 0: the rows are put on the vehicle's time
    base afterwards (:func:`align_to`)."""

    def __init__(self) -> None:
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.rows: list[tuple[float, float, float, float]] = []

    def datagram_received(self, data: bytes, addr) -> None:
        now = time.monotonic()
        for msg in self.parser.parse_buffer(data) or []:
            if msg.get_type() == "HIL_STATE_QUATERNION":
                self.rows.append((now, msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3))


def align_to(truth_t_s: np.ndarray, truth_m: np.ndarray, t_s: np.ndarray, est_m: np.ndarray,
             guess_s: float, span_s: float = 3.0) -> float:
    """The shift (s) that puts truth times on the estimate's: the one that best overlays the
    truth's motion on PX4's estimate (least squares after removing the mean offset, which the
    estimator may carry), searched at 5 ms around ``guess_s``."""
    best, best_cost = guess_s, math.inf
    for shift in np.arange(guess_s - span_s, guess_s + span_s, 0.005):
        moved = np.column_stack([np.interp(t_s, truth_t_s + shift, truth_m[:, k])
                                 for k in range(3)])
        inside = (t_s >= truth_t_s[0] + shift) & (t_s <= truth_t_s[-1] + shift)
        if inside.sum() < 0.8 * t_s.size:
            continue
        diff = moved[inside] - est_m[inside]
        cost = float(np.mean(np.sum((diff - diff.mean(axis=0)) ** 2, axis=1)))
        if cost < best_cost:
            best, best_cost = float(shift), cost
    return best


def truth_ned_m(rows: np.ndarray, origin_t_s: float) -> tuple[np.ndarray, np.ndarray]:
    """(t_s, (n, 3) NED m) of truth rows, relative to the position at ``origin_t_s``
    (flat-earth about it: the flights span metres)."""
    t = rows[:, 0]
    i0 = int(np.clip(np.searchsorted(t, origin_t_s), 0, len(t) - 1))
    lat0, lon0, alt0 = rows[i0, 1:4]
    north = np.radians(rows[:, 1] - lat0) * EARTH_RADIUS_M
    east = np.radians(rows[:, 2] - lon0) * EARTH_RADIUS_M * math.cos(math.radians(lat0))
    return t, np.column_stack([north, east, -(rows[:, 3] - alt0)])


MIN_STEP_M = 0.2
"""Smallest reference step on an axis that gets step figures (m), as `evaluate`'s."""


@dataclass(frozen=True)
class Figures:
    rise_s: tuple[float, float, float]
    """10-90 % rise per axis (worst step), from the true crossings; NaN without a step."""
    lead_s: tuple[float, float, float]
    """How long before the step its 10 % crossing came (worst step; negative: after it)."""
    overshoot_m: tuple[float, float, float]
    hold_p2p_m: tuple[float, float, float]
    hold_rms_3d_m: float
    mission_rms_3d_m: float


def measure(t_s: np.ndarray, pos_m: np.ndarray, log_t_s: np.ndarray, ref_m: np.ndarray,
            waypoint_index: np.ndarray, mission: np.ndarray) -> Figures:
    """Figures of one trace (relative NED positions at ``t_s``) against the flight log's
    reference (rows at ``log_t_s``: ``ref_m``, ``waypoint_index``, ``mission`` mask), held
    sample-and-hold.

    Every mission segment whose reference steps by at least :data:`MIN_STEP_M` on an axis is
    a step from the segment's start (the waypoint change, not the mission's start), measured
    over the segment before it and its own (:func:`companion.evaluation.metrics.step_response`);
    a reference that moves along a path has no step figures. The hold is the mission's last
    :data:`HOLD_WINDOW_S`.
    """
    tm, rm, wm = log_t_s[mission], ref_m[mission], waypoint_index[mission]
    segments = m.mission_segments(tm, rm, wm)
    rise, lead, over = [], [], []
    for k in range(3):
        responses = []
        for n, seg in enumerate(segments):
            if not seg.is_step or abs(seg.final_ned_m[k] - seg.initial_ned_m[k]) < MIN_STEP_M:
                continue
            window = (t_s >= segments[max(n - 1, 0)].t_start_s) & (t_s <= seg.t_end_s)
            responses.append(m.step_response(
                t_s[window], pos_m[window, k], t_step_s=seg.t_start_s,
                initial=seg.initial_ned_m[k], final=seg.final_ned_m[k]))
        rise.append(m.worst([r.rise_time_s for r in responses]))
        lead.append(m.worst([r.lead_s for r in responses]))
        over.append(m.worst([r.overshoot_m for r in responses]))
    idx = np.clip(np.searchsorted(tm, t_s, side="right") - 1, 0, len(tm) - 1)
    in_mission = (t_s >= tm[0]) & (t_s <= tm[-1])
    err = np.linalg.norm(pos_m - rm[idx], axis=1)
    hold = in_mission & (t_s >= tm[-1] - HOLD_WINDOW_S)
    return Figures(tuple(rise), tuple(lead), tuple(over), tuple(np.ptp(pos_m[hold], axis=0)),
                   float(np.sqrt(np.mean(err[hold] ** 2))),
                   float(np.sqrt(np.mean(err[in_mission] ** 2))))


async def fly_measured(connect_url: str, mission_name: str, controller: str, out_dir: Path,
                       truth_port: int, vehicle: Path | None = None, config: Any = None,
                       name: str | None = None) -> dict:
    """Fly one mission and measure it; the logs are ``<name>.csv`` (default
    ``<mission>-<controller>``) and ``<name>-truth.csv`` in ``out_dir``."""
    from companion.control.identification import with_vehicle
    from companion.control.tuning import load_tuning
    from companion.flight.config import AppConfig
    from companion.flight.mission import load_mission
    from companion.flight.runner import FlightOptions, fly

    loop = asyncio.get_running_loop()
    transport, truth = await loop.create_datagram_endpoint(
        TruthRecorder, local_addr=("127.0.0.1", truth_port))
    name = name or f"{mission_name}-{controller}"
    log_path = out_dir / f"{name}.csv"
    started_s = time.monotonic()
    try:
        summary = await fly(FlightOptions(
            connect_url=connect_url, mission=load_mission(mission_name), controller=controller,
            tuning=with_vehicle(load_tuning("default"), vehicle), log_path=log_path,
            config=config if config is not None else AppConfig()))
    finally:
        transport.close()
    result = {"mission": mission_name, "controller": controller, "outcome": summary.outcome,
              "flight_log": log_path.name}
    if not log_path.exists():          # refused or failed before the log opened
        return result
    rows = np.array(truth.rows)
    truth_path = truth_path_of(log_path)
    if len(rows) > 10:
        log = read_flight_log(log_path)
        t = log["vehicle_time_s"]
        est = np.column_stack([log["pos_n_m"], log["pos_e_m"], log["pos_d_m"]])
        rows[:, 0] -= started_s
        _, pos0 = truth_ned_m(rows, rows[0, 0])
        shift = align_to(rows[:, 0], pos0, t, est - est[0], guess_s=t[0] - log["t_s"][0])
        rows[:, 0] += shift
        np.savetxt(truth_path, rows, delimiter=",",
                   header="vehicle_time_s,lat_deg,lon_deg,alt_m", comments="", fmt="%.7f")
        result["truth_time_shift_s"] = shift
    else:                              # no truth: no stale file from an earlier flight either
        truth_path.unlink(missing_ok=True)
    result.update(measure_logs(log_path, truth_path))
    return result


Reference = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]
"""The flight log's (t_s, reference NED m relative to arming, waypoint_index, mission mask)."""


def flight_traces(log_path: Path, truth_path: Path
                  ) -> tuple[Reference, dict[str, tuple[np.ndarray, np.ndarray]]]:
    """A flight's reference and its traces (t_s on vehicle time, NED m relative to where the
    vehicle armed): ``estimate`` from the flight log (PX4's estimate), ``truth`` from the truth
    rows if that file exists."""
    log = read_flight_log(log_path)
    t = log["vehicle_time_s"]
    est = np.column_stack([log["pos_n_m"], log["pos_e_m"], log["pos_d_m"]])
    ref = np.column_stack([log["ref_n_m"], log["ref_e_m"], log["ref_d_m"]])
    origin = est[0]
    traces = {"estimate": (t, est - origin)}
    if truth_path.exists():
        rows = np.loadtxt(truth_path, delimiter=",", skiprows=1, ndmin=2)
        traces["truth"] = truth_ned_m(rows, t[0])
    return (t, ref - origin, log["waypoint_index"], log["phase"] == "mission"), traces


def measure_logs(log_path: Path, truth_path: Path) -> dict[str, dict]:
    """Figures of a flight from its logs, per source (:func:`flight_traces`)."""
    reference, traces = flight_traces(log_path, truth_path)
    return {source: measure(t, pos, *reference).__dict__ for source, (t, pos) in traces.items()}


def truth_path_of(log_path: Path) -> Path:
    """Where `companion px4` keeps the truth rows of the flight logged at ``log_path``."""
    return log_path.with_name(log_path.stem + "-truth.csv")


ENSEMBLE_DT_S = 0.01


def mean_step_figures(log_paths: list[Path], source: str) -> Figures | None:
    """Figures of the mean step response of flights of one mission with a single step: each
    trace's offset from its own final reference, on a grid relative to its step time, averaged
    (the estimator's and the wind's wander shrink as 1/sqrt(flights), the response does not).
    None if a flight has no such step or no trace from ``source``. Only rise, lead and
    overshoot mean anything for the mean trace."""
    offsets, spans, nominal = [], [], None
    for path in log_paths:
        (t_log, ref, wp, mission), traces = flight_traces(path, truth_path_of(path))
        steps = [sg for sg in m.mission_segments(t_log[mission], ref[mission], wp[mission])
                 if sg.is_step and max(abs(a - b) for a, b in zip(sg.final_ned_m, sg.initial_ned_m))
                 >= MIN_STEP_M]
        if len(steps) != 1 or source not in traces:
            return None
        step = steps[0]
        t, pos = traces[source]
        offsets.append((t - step.t_start_s, pos - np.array(step.final_ned_m)))
        spans.append((t_log[mission][0] - step.t_start_s, step.t_end_s - step.t_start_s))
        nominal = nominal or step
    grid = np.arange(max(s[0] for s in spans), min(s[1] for s in spans), ENSEMBLE_DT_S)
    mean = np.mean([np.column_stack([np.interp(grid, t, d[:, k]) for k in range(3)])
                    for t, d in offsets], axis=0) + np.array(nominal.final_ned_m)
    after = grid >= 0.0
    ref = np.where(after[:, None], np.array(nominal.final_ned_m), np.array(nominal.initial_ned_m))
    return measure(grid, mean, grid, ref, after.astype(float), np.ones(grid.size, dtype=bool))


def table(results: list[dict]) -> str:
    lines = ["| mission | controller | source | rise n/e/d (s) | lead n/e/d (s) | overshoot n/e/d (cm) | "
             "hold p2p n/e/d (cm) | hold RMS (cm) | mission RMS (cm) |", "|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        for source in ("estimate", "truth"):
            f = r.get(source)
            if f is None:
                continue
            lines.append(f"| {r['mission']} | {r['controller']} | {source} | {_fmt(f['rise_s'])} | {_fmt(f['lead_s'])} | "
                         f"{_fmt(f['overshoot_m'], 100, 1)} | {_fmt(f['hold_p2p_m'], 100, 1)} | "
                         f"{100 * f['hold_rms_3d_m']:.1f} | {100 * f['mission_rms_3d_m']:.1f} |")
    return "\n".join(lines)


def median_table(results: list[dict]) -> str:
    """Per mission, controller and source: the median of each figure over the flights that
    landed (``landed/flown``), with the number of them that had it (a rise needs a 10 % and a
    90 % crossing)."""
    lines = ["| mission | controller | source | landed/flown | rise n/e/d (s) | lead n/e/d (s) | "
             "overshoot n/e/d (cm) | hold p2p n/e/d (cm) | hold RMS (cm) |",
             "|---|---|---|---|---|---|---|---|---|"]
    keys = dict.fromkeys((r["mission"], r["controller"]) for r in results)
    for mission, controller in keys:
        group = [r for r in results if (r["mission"], r["controller"]) == (mission, controller)]
        landed = [r for r in group if r["outcome"] == "landed"]
        for source in ("estimate", "truth"):
            figs = [r[source] for r in landed if source in r]
            if not figs:
                continue

            def med(field, scale=1.0, digits=2):
                values = np.array([f[field] for f in figs], dtype=float).reshape(len(figs), -1)
                out = []
                for column in values.T:
                    ok = column[np.isfinite(column)]
                    out.append("–" if ok.size == 0 else
                               f"{np.median(ok) * scale:.{digits}f}" + ("" if ok.size == len(figs) else f" ({ok.size})"))
                return " / ".join(out)
            lines.append(f"| {mission} | {controller} | {source} | {len(landed)}/{len(group)} | {med('rise_s')} | {med('lead_s')} | "
                         f"{med('overshoot_m', 100, 1)} | {med('hold_p2p_m', 100, 1)} | "
                         f"{med('hold_rms_3d_m', 100, 1)} |")
    return "\n".join(lines)


def mean_step_table(results: list[dict], out_dir: Path) -> str:
    """Per mission, controller and source: the rise, lead and overshoot of the mean step
    response of the flights that landed (:func:`mean_step_figures`); missions without a
    single step are left out."""
    lines = ["| mission | controller | source | flights | rise n/e/d (s) | lead n/e/d (s) | "
             "overshoot n/e/d (cm) |", "|---|---|---|---|---|---|---|"]
    for mission, controller in dict.fromkeys((r["mission"], r["controller"]) for r in results):
        logs = [out_dir / r["flight_log"] for r in results
                if (r["mission"], r["controller"]) == (mission, controller)
                and r["outcome"] == "landed" and (out_dir / r.get("flight_log", "-")).is_file()]
        for source in ("estimate", "truth"):
            f = mean_step_figures(logs, source) if logs else None
            if f is None:
                continue
            lines.append(f"| {mission} | {controller} | {source} | {len(logs)} | {_fmt(f.rise_s)} | "
                         f"{_fmt(f.lead_s)} | {_fmt(f.overshoot_m, 100, 1)} |")
    return "\n".join(lines) if len(lines) > 2 else ""


def _fmt(values, scale: float = 1.0, digits: int = 2) -> str:
    return " / ".join("–" if not math.isfinite(v) else f"{v * scale:.{digits}f}" for v in values)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="companion px4", description=__doc__.split("\n\n")[0])
    p.add_argument("--connect", default="udpin://127.0.0.1:14540")
    p.add_argument("--mission", default="paper", help="comma-separated bundled missions")
    p.add_argument("--controller", default="mpc",
                   help="comma-separated: mpc, mpc-offset-free, lqr, pid, px4-position")
    p.add_argument("--truth-port", type=int, default=TRUTH_PORT)
    p.add_argument("--vehicle", type=Path, help="vehicle TOML from `companion identify`")
    p.add_argument("--out", default="px4-output", help="folder for logs and figures")
    p.add_argument("--config", type=Path, help="app config TOML (as for `companion fly`)")
    p.add_argument("--repeat", type=int, default=1,
                   help="fly every mission and controller this many times (interleaved) and add "
                        "a table of medians")
    p.add_argument("--remeasure", type=Path, metavar="DIR",
                   help="fly nothing: measure again the flights of an earlier --out folder (its "
                        "px4-figures.json and logs) and rewrite its tables")
    args = p.parse_args(argv)
    if args.repeat < 1:
        p.error(f"--repeat: must be >= 1, got {args.repeat}")
    if args.remeasure is not None:
        try:
            results = remeasure(args.remeasure)
        except (OSError, ValueError, KeyError) as exc:
            p.error(f"--remeasure {args.remeasure}: {exc}")
        return write_tables(results, args.remeasure)
    from companion.flight.config import ConfigError, load_config
    try:
        config = load_config(args.config)
    except ConfigError as exc:
        p.error(str(exc))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results = []
    for k in range(args.repeat):
        for mission_name in args.mission.split(","):
            for controller in args.controller.split(","):
                name = f"{mission_name}-{controller}" + (f"-{k + 1}" if args.repeat > 1 else "")
                print(f"flying {mission_name} with {controller} ({name}) ...", flush=True)
                results.append(asyncio.run(fly_measured(args.connect, mission_name, controller, out,
                                                        args.truth_port, args.vehicle, config, name)))
                print(f"  {results[-1]['outcome']}", flush=True)
    return write_tables(results, out)


def remeasure(out_dir: Path) -> list[dict]:
    """The flights listed in ``out_dir/px4-figures.json``, measured again from their logs."""
    results = json.loads((out_dir / "px4-figures.json").read_text())
    for r in results:
        for source in ("estimate", "truth"):
            r.pop(source, None)
        if "flight_log" in r and (out_dir / r["flight_log"]).exists():
            log_path = out_dir / r["flight_log"]
            r.update(measure_logs(log_path, truth_path_of(log_path)))
    return results


def write_tables(results: list[dict], out_dir: Path) -> int:
    """Write px4-figures.json and .md (with medians when a flight was repeated), print the
    tables; exit status 0 if every flight landed."""
    (out_dir / "px4-figures.json").write_text(json.dumps(results, indent=1))
    text = table(results)
    if len(results) > len({(r["mission"], r["controller"]) for r in results}):
        text += "\n\nMedians over the flights that landed (in brackets: how many had the figure, if not all):\n\n" \
            + median_table(results)
        mean = mean_step_table(results, out_dir)
        if mean:
            text += "\n\nThe mean step response of the flights that landed (each flight's offset from " \
                "its reference, aligned at its step and averaged):\n\n" + mean
    (out_dir / "px4-figures.md").write_text(text + "\n")
    print(text)
    return 0 if all(r["outcome"] == "landed" for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
