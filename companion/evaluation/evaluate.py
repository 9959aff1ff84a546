"""`companion evaluate`: fly the paper's cases and harder wind over the real link, and report.

Every flight is a real one: the bundled plant server as a subprocess (`PlantProcess`), MAVLink on
127.0.0.1, MAVSDK, and `companion.flight.runner.fly` — the same coroutine `companion fly` uses. Metrics
are measured on the **plant's ground-truth log**, with the companion's reference (from its flight
log) held onto the plant's time base. Flights run in parallel worker processes (`--jobs`), each
with its own plant and ports, the plant running `--speed-factor` times faster than real time while
the companion's loop runs on the vehicle's clock (so a sped-up flight is the same flight).

Output (in `--out`, default `docs/`): `results.md` (tables), `results.json` (every flight and the
aggregates) and `figures/*.png`. See docs/evaluation.md for the cases, the definitions and the
faithfulness/tolerance argument.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import math
import os
import struct
import sys
import tempfile
import time
import traceback
from collections.abc import Coroutine, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, replace
from multiprocessing import get_context
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from companion.flight.config import AppConfig, SafetyConfig
from companion.evaluation.cases import (CASES, CONTROLLERS, HOVER_S, Case, FlightResult,
                                       FlightSpec, case_mission, flies)

if TYPE_CHECKING:
    from companion.link.plant_process import PlantProcess

__all__ = [
    "Case",
    "CASES",
    "CONTROLLERS",
    "DEFAULT_SPEED_FACTOR",
    "DEFAULT_JOBS",
    "FlightSpec",
    "FlightResult",
    "plan_flights",
    "run_flight",
    "run_flights",
    "wind_scale_args",
    "timing_lost",
    "simulated_s",
    "measure",
    "main",
]

DEFAULT_SPEED_FACTOR = 2.0
"""Plant speed factor of the default run (see docs/evaluation.md for why it is faithful)."""
LOCKSTEP_SPEEDUP = 5.0
"""Simulated s per wall s of a flight in lockstep at full speed, roughly (for scheduling)."""
FLIGHT_CONFIG = AppConfig(safety=replace(SafetyConfig(), reattach_timeout_s=5.0))
"""The app config of an evaluation flight: the defaults, but a vehicle that vanished (its plant
died: each flight has its own, which does not come back) is given up after 5 s, not 30."""
DEFAULT_JOBS = 2
"""Flights in parallel by default (this project's reference machine has 2 cores)."""
TRUTH_LOG_RATE_HZ = 100.0
"""Rows per second of simulated time in the plant's ground-truth log."""
DEGRADED_PERIOD_RATIO = 4.0
"""A flight whose longest control period (vehicle time) exceeds this many median periods —
three control steps lost in a row — was starved of CPU: at speed factor S every wall-time
stall weighs S times more. It is flown again (``--retries``) and flagged in the report."""
DEGRADED_LATE_SHARE = 0.05
"""So was a flight in which more than this share of the control periods ran over 1.5 median
periods: a sustained starvation (seen: 9 % of the periods at 150-370 ms for a 100 ms loop, the
telemetry 80 ms old, the hold RMS 51 cm where the same flight otherwise holds 2 cm) that no
single period shows."""


# --------------------------------------------------------------------------------------------
# Measuring one flight


def measure(flight_log: str | Path, truth_log: str | Path, *, tilt_limit_deg: float = 30.0,
            velocity_limit_mps: float = 2.0) -> dict[str, float]:
    """Flat figures of one flight, measured on the plant's ground truth (and the loop's log).

    Keys (``.<n|e|d>`` = per NED axis):

    - step and tracking: rise_time_s (from the true 10 % crossing), lead_s (how long before
      the step that crossing came), overshoot_m and overshoot_pct (up to a disturbance onset),
      settling_2pct_s,
      settling_5cm_s, ss_error_m, rms_m, hold_rms_m, max_abs_m (per axis); rms_3d_m,
      hold_rms_3d_m, max_3d_m, hold_max_3d_m, hold_std_3d_m, ss_error_3d_m, mission_s;
      disturbance_peak_m and disturbance_recovery_s (3-D error from the onset of a gust — a
      ground-truth wind force that starts from zero — to back within 5 cm; NaN without one);
    - limits and attitude: max_tilt_deg (mission), max_tilt_flight_deg (takeoff to landing),
      final_tilt_deg (last second), tilt_violation_s, vel_violation_s (per axis);
      attitude_lag_ms and attitude_error_rms_deg (true attitude against the setpoint the plant
      tracks, mission); wind_force_mean_n (per axis, last second); the controller's inputs
      input_peak_deg and input_final_deg (larger of |roll|, |pitch|: peak in the mission, mean
      over its last second) and dc_final_n;
    - loop: loop_rate_hz, solve_ms_p50/p99/max, state_age_ms_p50/p99, missed_deadlines,
      fallbacks, relaxed_steps, loop_period_ms_p50/max (vehicle ms between control steps),
      loop_late_share (of the periods over 1.5 median periods), timing_degraded (0/1, see
      DEGRADED_PERIOD_RATIO and DEGRADED_LATE_SHARE);
    - link: sp_interval_ms_p50/p99, sp_jitter_ms (std of the inter-arrival time),
      sp_gap_ms_max, sp_rejected, failsafe (0/1), lockstep_timeouts (lockstep waits of the
      plant that ran out of wall time, from its ground truth: > 0 means the plant ran free for
      a while and the flight is not the lockstep flight; 0 without lockstep).
    """
    from companion.evaluation.logs import flight_trace, read_flight_log, read_ground_truth
    from companion.evaluation.metrics import disturbance_onsets_s

    flight = read_flight_log(flight_log)
    truth = read_ground_truth(truth_log)
    trace = flight_trace(flight, truth)
    out: dict[str, float] = {}
    onsets = disturbance_onsets_s(truth["t_s"], np.column_stack(
        [truth[f"wind_force_{axis}_n"] for axis in "ned"]))
    out.update(_tracking_figures(trace, tilt_limit_deg, velocity_limit_mps, onsets))
    out.update(_attitude_figures(trace, truth))
    out.update(_input_figures(flight))
    out.update(_loop_figures(flight))
    out.update(_link_figures(truth))
    return {k: float(v) for k, v in out.items()}


def _tracking_figures(trace, tilt_limit_deg: float, velocity_limit_mps: float,
                      onsets: tuple[float, ...]) -> dict[str, float]:
    from companion.evaluation.metrics import AXES
    from companion.evaluation.plot import trace_metrics

    out: dict[str, float] = {}
    for band, key in (("2%", "settling_2pct_s"), ("5cm", "settling_5cm_s")):
        fm = trace_metrics(trace, settling_band=band, tilt_limit_deg=tilt_limit_deg,
                           velocity_limit_mps=velocity_limit_mps, disturbance_onsets_s=onsets)
        for a in fm.axes:
            out[f"{key}.{a.axis}"] = a.settling_time_s
    nan = float("nan")
    first = fm.disturbances[0] if fm.disturbances else None
    out["disturbance_peak_m"] = first.peak_m if first else nan
    out["disturbance_recovery_s"] = first.recovery_s if first else nan
    for a in fm.axes:
        out[f"rise_time_s.{a.axis}"] = a.rise_time_s
        out[f"lead_s.{a.axis}"] = a.lead_s
        out[f"overshoot_m.{a.axis}"] = a.overshoot_m
        out[f"overshoot_pct.{a.axis}"] = a.overshoot_pct
        out[f"ss_error_m.{a.axis}"] = a.steady_state_error_m
        out[f"rms_m.{a.axis}"] = a.rms_m
        out[f"hold_rms_m.{a.axis}"] = a.hold_rms_m
        out[f"max_abs_m.{a.axis}"] = a.max_abs_m
    out.update(rms_3d_m=fm.rms_3d_m, hold_rms_3d_m=fm.hold_rms_3d_m, max_3d_m=fm.max_3d_m,
               hold_max_3d_m=fm.hold_max_3d_m, hold_std_3d_m=fm.hold_std_3d_m,
               ss_error_3d_m=fm.steady_state_error_3d_m, max_tilt_deg=fm.max_tilt_deg,
               max_tilt_flight_deg=fm.max_tilt_flight_deg,
               tilt_violation_s=fm.tilt_violation_s, mission_s=fm.mission_s)
    for axis, v in zip(AXES, fm.velocity_violation_s):
        out[f"vel_violation_s.{axis}"] = v
    return out


def _attitude_figures(trace, truth) -> dict[str, float]:
    from companion.evaluation import metrics as m

    nan = float("nan")
    out: dict[str, float] = {}
    mission = trace.phase == "mission"
    final = mission_final_truth_rows(trace, truth)
    # Attitude held at the end (the paper: a non-zero attitude remains in steady wind).
    out["final_tilt_deg"] = float(np.degrees(np.mean(m.tilt_rad(
        trace.roll_rad[final], trace.pitch_rad[final])))) if final.any() else nan
    # The inner loop: how far the true attitude trails the setpoint the plant tracks (the
    # paper assumes an ideal attitude loop).
    lags, errs = [], []
    for sp_col, att_col in (("sp_roll_rad", "roll_rad"), ("sp_pitch_rad", "pitch_rad")):
        sp, att = truth[sp_col][mission], truth[att_col][mission]
        lags.append(m.tracking_lag_s(truth["t_s"][mission], sp, att))
        errs.append(float(np.mean((att - sp) ** 2)) if sp.size else nan)
    out["attitude_lag_ms"] = 1e3 * float(np.mean(lags))
    out["attitude_error_rms_deg"] = float(np.degrees(np.sqrt(np.mean(errs))))
    # The force the plant applied over the final second (force-acting winds; 0 for air velocity).
    for axis in m.AXES:
        col = truth[f"wind_force_{axis}_n"]
        out[f"wind_force_mean_n.{axis}"] = float(np.mean(col[final])) if final.any() else nan
    return out


def _input_figures(flight, window_s: float = 1.0) -> dict[str, float]:
    """The controller's own inputs over the mission, as the paper's Fig. 4 B shows them."""
    nan = float("nan")
    mission = flight["phase"] == "mission"
    if not mission.any():
        return dict(input_peak_deg=nan, input_final_deg=nan, dc_final_n=nan)
    t = flight["vehicle_time_s"]
    tilt_in = np.degrees(np.maximum(np.abs(flight["u_roll_rad"]), np.abs(flight["u_pitch_rad"])))
    final = mission & (t >= t[mission][-1] - window_s)
    return dict(input_peak_deg=float(np.nanmax(tilt_in[mission])),
                input_final_deg=float(np.nanmean(tilt_in[final])),
                dc_final_n=float(np.nanmean(flight["u_dc_n"][final])))


def _loop_figures(flight) -> dict[str, float]:
    from companion.evaluation import metrics as m

    out: dict[str, float] = {}
    controlled = np.isin(flight["phase"], list(m.CONTROLLED_PHASES))
    period = flight["loop_period_ms"][controlled] if "loop_period_ms" in flight else np.zeros(0)
    period = period[np.isfinite(period)]
    if period.size:
        p50 = float(np.median(period))
        out["loop_period_ms_p50"] = p50
        out["loop_period_ms_max"] = float(np.max(period))
        out["loop_late_share"] = float(np.mean(period > 1.5 * p50))
    else:
        out["loop_period_ms_p50"] = out["loop_period_ms_max"] = out["loop_late_share"] = float("nan")
    out["timing_degraded"] = float(
        out["loop_period_ms_max"] > DEGRADED_PERIOD_RATIO * out["loop_period_ms_p50"]
        or out["loop_late_share"] > DEGRADED_LATE_SHARE)
    loop = m.loop_metrics(flight["vehicle_time_s"], flight["phase"], flight["solve_ms"],
                          flight["state_age_ms"], flight["missed_deadline"], flight["fallback"])
    status = flight["status"][controlled].astype(str)
    out["relaxed_steps"] = float(np.sum(np.char.startswith(status, "relaxed")))
    out.update(loop_rate_hz=loop.rate_hz, solve_ms_p50=loop.solve_ms.p50,
               solve_ms_p99=loop.solve_ms.p99, solve_ms_max=loop.solve_ms.max,
               state_age_ms_p50=loop.state_age_ms.p50, state_age_ms_p99=loop.state_age_ms.p99,
               missed_deadlines=float(loop.missed_deadlines), fallbacks=float(loop.fallbacks))
    return out


def _link_figures(truth) -> dict[str, float]:
    from companion.evaluation import metrics as m

    offboard = truth["mode"] == "OFFBOARD"
    jitter = m.interarrival_jitter(truth["sp_rx_t_s"][offboard])
    return dict(sp_interval_ms_p50=1e3 * jitter.p50_s, sp_interval_ms_p99=1e3 * jitter.p99_s,
                sp_jitter_ms=1e3 * jitter.std_s, sp_gap_ms_max=1e3 * jitter.max_s,
                sp_rejected=float(truth["sp_rejected_count"][-1]) if len(truth) else 0.0,
                failsafe=float(m.any_true(truth["failsafe"])),
                lockstep_timeouts=float(truth["lockstep_timeouts"][-1])
                if "lockstep_timeouts" in truth and len(truth) else 0.0)


def timing_lost(spec: FlightSpec, figures: Mapping[str, float]) -> str:
    """Why a measured flight's timing cannot be trusted, or "" if it can. In lockstep: a
    lockstep timeout (the plant ran free for a while, so the flight is not the one its seed
    names; the control loop's periods, on the vehicle's clock, are exact otherwise). Without
    lockstep: a starved control loop (``timing_degraded``: DEGRADED_PERIOD_RATIO,
    DEGRADED_LATE_SHARE)."""
    nan = float("nan")
    if spec.lockstep:
        n = figures.get("lockstep_timeouts", 0.0)
        return f"lockstep timed out {n:.0f} times (the plant ran free)" if n > 0 else ""
    if not figures.get("timing_degraded", 0.0):
        return ""
    return (f"timing degraded (longest control period "
            f"{figures.get('loop_period_ms_max', nan):.0f} ms, "
            f"{100 * figures.get('loop_late_share', nan):.0f} % of the periods over 1.5x the "
            f"median)")


def mission_final_truth_rows(trace, truth, window_s: float = 1.0) -> np.ndarray:
    """Mask of the ground-truth rows in the last ``window_s`` of the mission."""
    mission = trace.phase == "mission"
    if not mission.any():
        return np.zeros(len(truth), dtype=bool)
    end = trace.t_s[mission][-1]
    return mission & (trace.t_s >= end - window_s)


# --------------------------------------------------------------------------------------------
# Flying


PLANT_SCENARIOS = ("breeze", "calm", "dryden-light", "dryden-moderate", "paper-constant",
                   "paper-gaussian", "paper-gust")
"""The plant's bundled scenarios in sorted order: SIM_WIND_SCEN indexes them (the plant docs).
The plant confirms the name it applied in a STATUSTEXT, which :class:`WindAtStep` checks."""


class GroundStation(asyncio.DatagramProtocol):
    """A minimal MAVLink ground station on the plant's GCS link: heartbeats, PARAM_SET, and the
    STATUSTEXTs the plant sends back (pymavlink's generated codec; no ``mavutil``)."""

    def __init__(self) -> None:
        from pymavlink.dialects.v20 import common as mavlink
        self._mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        self._mavlink = mavlink
        self.transport: asyncio.DatagramTransport | None = None
        self.peer: tuple[str, int] | None = None
        self.statustexts: list[str] = []

    @classmethod
    async def open(cls, listen_port: int, plant_port: int) -> "GroundStation":
        loop = asyncio.get_running_loop()
        _, gcs = await loop.create_datagram_endpoint(cls, local_addr=("127.0.0.1", listen_port))
        gcs.peer = ("127.0.0.1", plant_port)
        gcs.heartbeat()
        return gcs

    def connection_made(self, transport) -> None:  # type: ignore[override]
        self.transport = transport

    def datagram_received(self, data: bytes, addr) -> None:  # type: ignore[override]
        try:
            messages = self._mav.parse_buffer(data) or []
        except Exception:  # a datagram we cannot parse is not our business here
            return
        for msg in messages:
            if msg.get_type() == "STATUSTEXT":
                self.statustexts.append(msg.text)

    def _send(self, msg) -> None:
        if self.transport is not None and self.peer is not None:
            self.transport.sendto(msg.pack(self._mav), self.peer)

    def heartbeat(self) -> None:
        m = self._mavlink
        self._send(m.MAVLink_heartbeat_message(m.MAV_TYPE_GCS, m.MAV_AUTOPILOT_INVALID, 0, 0,
                                               m.MAV_STATE_ACTIVE, 3))

    def set_int_param(self, name: str, value: int, target_system: int = 1) -> None:
        """PARAM_SET of an INT32 parameter, encoded byte-wise as PX4 expects."""
        m = self._mavlink
        wire = struct.unpack("<f", struct.pack("<i", int(value)))[0]
        self._send(m.MAVLink_param_set_message(target_system, 1, name.encode(), wire,
                                               m.MAV_PARAM_TYPE_INT32))

    def close(self) -> None:
        if self.transport is not None:
            self.transport.close()


class WindAtStep:
    """A FlightUI that applies the case's wind when the mission reaches ``waypoint_index`` —
    the paper's t = 0 — so scenario times (the gust's 2.5–3.0 s) count from the step."""

    def __init__(self, gcs: GroundStation, scenario: str, waypoint_index: int = 1) -> None:
        self.gcs = gcs
        self.scenario = scenario
        self.waypoint_index = waypoint_index
        self.applied_at_s: float | None = None

    def update(self, status) -> None:
        if (self.applied_at_s is None and status.phase == "mission"
                and status.waypoint_index >= self.waypoint_index):
            self.gcs.set_int_param("SIM_WIND_SCEN", PLANT_SCENARIOS.index(self.scenario))
            self.applied_at_s = status.t_s

    def event(self, text: str) -> None:
        pass

    def confirmed(self) -> bool:
        return any(t.endswith(f"scenario: {self.scenario}") for t in self.gcs.statustexts)


def wind_scale_args(spec: FlightSpec) -> list[str]:
    """The plant's ``--wind-scale K`` for ``spec``'s wind level ([] at level 1). The plant
    scales the wind of every scenario it loads, the ``--scenario`` one and the one a paper case
    switches in at the step with SIM_WIND_SCEN (docs/plant-server.md)."""
    level = float(spec.wind_level)
    return [] if level == 1.0 else ["--wind-scale", f"{level:.12g}"]


def _lockstep_kwargs(spec: FlightSpec) -> dict:
    """``lockstep=True`` for PlantProcess and FlightOptions when the spec asks for it (and
    nothing otherwise, so a build without lockstep flies every other spec as before)."""
    return {"lockstep": True} if spec.lockstep else {}


async def _fly(spec: FlightSpec, flight_log: Path, truth_log: Path) -> dict:
    """Fly one flight over the full link; returns the companion's FlightSummary as a dict.

    Paper cases start the plant calm and apply their wind at the step (see :class:`WindAtStep`);
    the other cases fly in their wind from the plant's start. The plant gets the case's own
    parameters, then the airframe's (``spec.plant_args``), and ``--wind-scale`` with
    ``spec.wind_level`` (it scales the scenario either way).
    """
    from companion.flight import runner as flight_mod
    from companion.link.plant_process import PlantProcess
    from companion.control.tuning import load_tuning

    case = spec.definition
    tuning = load_tuning(case.profile)
    at_step = case.paper
    scenario = "calm" if at_step else case.scenario
    async with PlantProcess(scenario=scenario,
                            speed_factor=spec.speed_factor, seed=spec.seed, log_path=truth_log,
                            extra_args=["--log-rate-hz", f"{TRUTH_LOG_RATE_HZ:g}",
                                        *wind_scale_args(spec),
                                        *(a for p in case.plant_params for a in ("--param", p)),
                                        *spec.plant_args],
                            **_lockstep_kwargs(spec)) as plant:
        gcs = await GroundStation.open(plant.gcs_port, plant.plant_gcs_port)
        ui = WindAtStep(gcs, case.scenario) if at_step else None
        try:
            options = flight_mod.FlightOptions(
                connect_url=plant.connect_url, mission=case_mission(case.mission),
                controller=spec.controller, tuning=tuning, log_path=flight_log,
                clock="vehicle", config=FLIGHT_CONFIG,
                comments=(("scenario", case.scenario), ("seed", str(spec.seed)),
                                           ("case", case.name),
                                           ("wind_level", f"{spec.wind_level:g}"),
                                           ("airframe", spec.airframe or "case")),
                **_lockstep_kwargs(spec))
            summary = await _fly_while_the_plant_runs(flight_mod.fly(options, ui=ui), plant)
            await asyncio.sleep(0.05)
        finally:
            gcs.close()
    result = _summary_dict(summary)
    if ui is not None:
        result["wind_applied_at_s"] = ui.applied_at_s
        if ui.applied_at_s is not None and not ui.confirmed():
            raise RuntimeError(f"the plant did not confirm wind scenario {case.scenario} "
                               f"(STATUSTEXT seen: {gcs.statustexts[-3:]})")
    return result


async def _fly_while_the_plant_runs(flight: Coroutine[Any, Any, Any], plant: PlantProcess) -> Any:
    """Await ``flight``; a plant process that ends first ends it at once (the companion would
    otherwise wait out its reattach timeout for a vehicle that cannot come back)."""
    from companion.link.plant_process import PlantError

    flying = asyncio.ensure_future(flight)
    exited = asyncio.ensure_future(plant.wait())
    try:
        await asyncio.wait({flying, exited}, return_when=asyncio.FIRST_COMPLETED)
        if flying.done():
            return flying.result()
        flying.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await flying
        raise PlantError(f"the plant process ended mid-flight (exit code {exited.result()})",
                         exited.result())
    finally:
        exited.cancel()
        flying.cancel()


def _summary_dict(summary: object) -> dict:
    try:
        d = asdict(summary)  # type: ignore[arg-type]
    except TypeError:
        d = {k: v for k, v in vars(summary).items() if not k.startswith("_")}
    return json.loads(json.dumps(d, default=str))


def _fly_and_measure(spec: FlightSpec, flight_log: Path, truth_log: Path
                     ) -> tuple[str, dict, dict[str, float]]:
    summary = asyncio.run(_fly(spec, flight_log, truth_log))
    outcome = str(summary.get("outcome", "?"))
    return outcome, summary, measure(flight_log, truth_log)


def _cpu_s() -> float:
    """CPU seconds (user + system) of this process and of its children it has waited for (the
    plant: PlantProcess waits for it; MAVSDK runs in-process)."""
    import resource
    own = resource.getrusage(resource.RUSAGE_SELF)
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def simulated_s(truth_log: str | Path) -> float:
    """Simulated seconds a plant ran: the ``t_s`` of its ground-truth log's last row (NaN if
    there is no such row). Reads only the file's tail."""
    try:
        with open(truth_log, "rb") as f:
            f.seek(0, os.SEEK_END)
            f.seek(max(0, f.tell() - 65536))
            lines = f.read().decode(errors="replace").splitlines()
    except OSError:
        return float("nan")
    for line in reversed(lines):
        head = line.split(",", 1)[0].strip()
        try:
            return float(head)
        except ValueError:
            continue
    return float("nan")


def run_flight(spec: FlightSpec, log_dir: str | Path, *, retries: int = 1) -> FlightResult:
    """Fly one flight and measure it (in this process). Never raises: errors become outcomes.

    A flight that does not end ``landed``, or whose timing was lost (:func:`timing_lost`: in
    lockstep a lockstep timeout; without it a control period longer than
    DEGRADED_PERIOD_RATIO median periods, or more than DEGRADED_LATE_SHARE of them over 1.5
    median periods), is flown again, up to ``retries`` times,
    with the same seed; the outcomes of the failed attempts stay in ``summary["retried"]`` and the
    report lists them. (An unattended benchmark on a shared machine must survive one bad
    moment; it must not hide a controller that cannot fly — a second failure is reported.)

    ``summary`` also gets ``cpu_s`` (CPU seconds of this process and the plants it ran, over
    every attempt: meaningful when this process flies one flight at a time, as a worker does),
    ``sim_s`` (simulated seconds the plants ran, every attempt), ``attempts``, ``host``, and
    ``error_log`` (a file with the traceback, when an attempt raised).
    """
    import socket

    log_dir = Path(log_dir)
    log_dir.mkdir(parents=True, exist_ok=True)
    flight_log = log_dir / f"{spec.run_id}.flight.csv"
    truth_log = log_dir / f"{spec.run_id}.truth.csv"
    error_log = log_dir / f"{spec.run_id}.error.txt"
    error_log.unlink(missing_ok=True)
    t0 = time.monotonic()
    started_wall = time.time() - 1.0  # file times may be coarser than the clock
    cpu0 = _cpu_s()
    sim_s = 0.0
    failures: list[str] = []
    for attempt in range(retries + 1):
        try:
            outcome, summary, figures = _fly_and_measure(spec, flight_log, truth_log)
        except Exception as exc:  # the evaluation goes on; the report shows the failure
            outcome = "error: " + traceback.format_exception_only(type(exc), exc)[-1].strip()
            summary, figures = {}, {}
            with open(error_log, "a") as f:
                f.write(f"attempt {attempt + 1}: {spec.run_id}\n{traceback.format_exc()}\n")
        fresh = truth_log.exists() and truth_log.stat().st_mtime >= started_wall
        sim = simulated_s(truth_log) if fresh else float("nan")  # not a stale file's
        sim_s += sim if math.isfinite(sim) else 0.0
        lost = timing_lost(spec, figures) if outcome == "landed" else ""
        if (outcome == "landed" and not lost) or attempt == retries:
            break
        failures.append(outcome if outcome != "landed" else f"landed, {lost}")
    summary["retried"] = failures
    summary.update(attempts=attempt + 1, cpu_s=_cpu_s() - cpu0, sim_s=sim_s,
                   host=socket.gethostname(),
                   error_log=str(error_log) if error_log.exists() else "")
    return FlightResult(spec, outcome, time.monotonic() - t0, figures, str(flight_log),
                        str(truth_log), summary)


def run_flights(specs: Sequence[FlightSpec], log_dir: str | Path, *, jobs: int,
                retries: int = 1, progress=None) -> list[FlightResult]:
    """Fly ``specs`` with up to ``jobs`` in parallel (one worker process each, the longest
    flights first); returns the results in the order of ``specs``."""
    results: dict[int, FlightResult] = {}
    order = sorted(range(len(specs)), key=lambda i: -_expected_wall_s(specs[i]))
    if jobs <= 1:
        for i in order:
            results[i] = run_flight(specs[i], log_dir, retries=retries)
            if progress:
                progress(len(results), len(specs), results[i])
    else:
        from companion.link.plant_process import end_with_parent

        # a worker (and so its plant) ends with us: a killed evaluation leaves no flight behind
        with ProcessPoolExecutor(max_workers=jobs, mp_context=get_context("spawn"),
                                 initializer=end_with_parent) as pool:
            futures = {pool.submit(run_flight, specs[i], str(log_dir), retries=retries): i
                       for i in order}
            for fut in as_completed(futures):
                i = futures[fut]
                try:
                    results[i] = fut.result()
                except Exception as exc:  # a worker that died
                    results[i] = FlightResult(specs[i], f"error: worker failed: {exc}", 0.0)
                if progress:
                    progress(len(results), len(specs), results[i])
    return [results[i] for i in range(len(specs))]


def plan_flights(cases: Sequence[str], controllers: Sequence[str], seeds: Sequence[int],
                 speed_factor: float, checks: Sequence[str], *,
                 lockstep: bool = False) -> list[FlightSpec]:
    """The flights of an evaluation: every case × controller × seed, then the checks.

    Checks fly one controller — offset-free MPC if selected (the most sensitive to timing: its
    observer integrates every delay), else the first — at the first seed again, on the first
    case of each of the first two kinds selected (the paper's step, then a hover): ``repeat``
    at the same speed factor (reproducibility), ``speed-1`` in real time (faithfulness of the
    speed factor). With ``lockstep`` every flight is a lockstep flight (speed factor 0: as fast
    as the CPU allows), and the checks must come out identical.
    """
    specs = [FlightSpec(c, ctl, s, speed_factor, lockstep=lockstep) for c in cases
             for ctl in controllers for s in seeds if flies(CASES[c], ctl)]
    firsts: dict[str, str] = {}
    for c in cases:
        firsts.setdefault(CASES[c].kind, c)
    check_cases = list(firsts.values())[:2]
    checked = "mpc-offset-free" if "mpc-offset-free" in controllers else controllers[0]
    for check in checks:
        if check not in ("repeat", "speed-1"):
            raise ValueError(f"unknown check {check!r}")
        for case in check_cases:
            if check == "repeat":
                specs.append(FlightSpec(case, checked, seeds[0], speed_factor, "repeat",
                                        lockstep=lockstep))
            elif speed_factor != 1.0:
                specs.append(FlightSpec(case, checked, seeds[0], 1.0, "speed-1",
                                        lockstep=lockstep))
    return specs


def _expected_wall_s(spec: FlightSpec) -> float:
    """Rough wall time of a flight (for scheduling the longest first)."""
    sim_s = {"step": 21.0, "hover": 12.0 + HOVER_S, "waypoints": 41.0}.get(
        spec.definition.kind, 30.0)
    return sim_s / (spec.speed_factor or LOCKSTEP_SPEEDUP)


def _split_list(values: Sequence[str] | None, allowed: Sequence[str], what: str) -> list[str]:
    if not values:
        return list(allowed)
    out: list[str] = []
    for v in values:
        for name in v.split(","):
            name = name.strip()
            if name and name not in allowed:
                raise SystemExit(f"companion evaluate: unknown {what} {name!r} "
                                 f"(choose from {', '.join(allowed)})")
            if name and name not in out:
                out.append(name)
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """``companion evaluate [--case C] [--controller K] [--seeds N] [--jobs J] ...``."""
    parser = argparse.ArgumentParser(
        prog="companion evaluate",
        description="Fly the paper's wind cases and harder wind over the real link (bundled "
                    "plant, MAVLink, MAVSDK), measure on the plant's ground truth, and write "
                    "results.md, results.json and figures.")
    parser.add_argument("--case", action="append", metavar="NAME",
                        help=f"case(s), comma-separated or repeated (default all: "
                             f"{', '.join(CASES)})")
    parser.add_argument("--controller", action="append", metavar="NAME",
                        help=f"controller(s) (default all: {', '.join(CONTROLLERS)})")
    parser.add_argument("--seeds", type=int, default=1, metavar="K",
                        help="fly each case with K seeds (Monte Carlo: mean ± spread); "
                             "default 1")
    parser.add_argument("--seed", type=int, default=0, metavar="N",
                        help="first seed (default 0): seeds N .. N+K-1")
    parser.add_argument("--jobs", type=int, default=DEFAULT_JOBS, metavar="J",
                        help=f"flights in parallel, each with its own plant and ports "
                             f"(default {DEFAULT_JOBS})")
    parser.add_argument("--lockstep", action=argparse.BooleanOptionalAction, default=True,
                        help="the plant waits for the companion's steps: the same flight at "
                             "any machine load, as fast as the CPU allows (default on); "
                             "--no-lockstep runs each plant on its own clock at --speed-factor")
    parser.add_argument("--speed-factor", type=float, default=None,
                        metavar="S", help=f"plant speed factor (default 0 in lockstep: as "
                                          f"fast as the CPU allows, a cap if > 0; "
                                          f"{DEFAULT_SPEED_FACTOR:g} without)")
    parser.add_argument("--checks", default="repeat,speed-1", metavar="LIST",
                        help="comma-separated: repeat (fly again, same seed), speed-1 (fly "
                             "again at speed factor 1), or none (default repeat,speed-1)")
    parser.add_argument("--out", type=Path, default=Path("docs"), metavar="DIR",
                        help="where results.md, results.json and figures/ go (default docs)")
    parser.add_argument("--retries", type=int, default=1, metavar="R",
                        help="fly a flight that did not land, or whose control loop was "
                             "starved (degraded timing), again, up to R times (default 1; the "
                             "report lists every retry)")
    parser.add_argument("--logs", type=Path, default=None, metavar="DIR",
                        help="keep every flight's logs here (default: a temporary folder)")
    args = parser.parse_args(argv)
    cases = _split_list(args.case, list(CASES), "case")
    controllers = _split_list(args.controller, CONTROLLERS, "controller")
    if args.speed_factor is None:
        args.speed_factor = 0.0 if args.lockstep else DEFAULT_SPEED_FACTOR
    if args.seeds < 1 or args.jobs < 1 or not math.isfinite(args.speed_factor) \
            or args.speed_factor < 0 or (args.speed_factor == 0 and not args.lockstep):
        parser.error("--seeds and --jobs must be >= 1 and --speed-factor > 0 (or 0 with "
                     "--lockstep: as fast as the CPU allows)")
    checks = [] if args.checks.strip() in ("", "none") else [
        c.strip() for c in args.checks.split(",") if c.strip()]
    for c in checks:
        if c not in ("repeat", "speed-1"):
            parser.error(f"--checks: unknown check {c!r} (repeat, speed-1 or none)")
    seeds = list(range(args.seed, args.seed + args.seeds))
    specs = plan_flights(cases, controllers, seeds, args.speed_factor, checks,
                         lockstep=args.lockstep)
    words = list(argv if argv is not None else sys.argv[1:])
    # Record the command without this machine's paths.
    command = " ".join(["companion evaluate"] + [
        "DIR" if os.path.isabs(w) else w for w in words])

    def progress(done: int, total: int, r: FlightResult) -> None:
        rms = r.metrics.get("hold_rms_3d_m", float("nan"))
        print(f"[{done}/{total}] {r.spec.run_id}: {r.outcome}; hold RMS "
              f"{100 * rms:.1f} cm; {r.wall_s:.1f} s wall", flush=True)

    t0 = time.monotonic()
    load_start = os.getloadavg()[0]
    print(f"companion evaluate: {len(specs)} flights, {args.jobs} in parallel, "
          f"{'lockstep, ' if args.lockstep else ''}speed factor {args.speed_factor:g}",
          flush=True)
    # no scratch folder when the logs are kept: a killed run would leave it behind
    scratch = (contextlib.nullcontext(args.logs) if args.logs is not None
               else tempfile.TemporaryDirectory(prefix="companion-evaluate-"))
    with scratch as log_dir:
        log_dir = Path(log_dir)
        results = run_flights(specs, log_dir, jobs=args.jobs, retries=args.retries,
                              progress=progress)
        wall_s = time.monotonic() - t0
        from companion.evaluation.report import EvaluationRun, write_outputs
        run = EvaluationRun(command=command, speed_factor=args.speed_factor, jobs=args.jobs,
                            lockstep=args.lockstep,
                            seeds=seeds, cases=cases, controllers=controllers,
                            wall_s=wall_s, results=results,
                            load_average=(load_start, os.getloadavg()[0]))
        written = write_outputs(run, args.out)
    for path in written:
        print(f"wrote {path}")
    failed = [r for r in results if not r.ok]
    print(f"{len(results) - len(failed)}/{len(results)} flights measured in {wall_s:.0f} s")
    return 0 if not failed else 1
