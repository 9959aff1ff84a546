"""`companion identify`: fly an excitation on a PX4 vehicle and fit its attitude loop.

The flight reuses the stages of every flight (`stages.StageMachine`: preflight, warm-up,
OFFBOARD, climb under the companion's controller, land, disarm; its safety rules: watchdog,
mode taken by someone else, interrupt) with a hover "mission" at ``altitude_m`` whose time is
split into a schedule (`excitation_schedule`):

    hold      the controller holds the start point (its thrust setpoints give the hover thrust)
    roll      open loop, level pitch, the hover thrust / (cos roll cos pitch): +A, -A, 0 for
              ``step_s`` each (a doublet: the vehicle drifts about g A step_s^2, < 1 m)
    pitch     the same on pitch
    thrust    level, hover thrust +d, -d, 0 for ``thrust_step_s`` each

Safety envelope, checked every control step from the mission start on: leaving a box of
``envelope_m`` around the start point (any axis) or a tilt beyond ``tilt_max_deg`` trips the
flight to hold (then PX4 LAND) like any other abort, and the excitation counts as unsafe:
nothing is written.

Recorded on the vehicle's clock (`VehicleClock`, the time base of the ATTITUDE timestamps):
every ATTITUDE sample (its own timestamp), every LOCAL_POSITION_NED sample, and every setpoint
sent (the vehicle time it went out). The fits are `companion.control.identification`'s.
"""

from __future__ import annotations

import asyncio
import csv
import datetime
import math
import os
import signal
import sys
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, TextIO

import numpy as np

from companion.control.factory import make_controller
from companion.control.interface import reference_row_count
from companion.control.identification import (AXES, R2_MIN, FopdtFit, IdentificationError,
                                              LinearFit, VehicleModel, Window, check_fit,
                                              drag_usable, fit_delayed_velocity_model,
                                              fit_fopdt, fit_velocity_model, heading_frame,
                                              hover_thrust, vehicle_model_from_fits,
                                              vehicle_toml)
from companion.control.model import GRAVITY_MPS2
from companion.control.setpoint import attitude_setpoint
from companion.control.tuning import Tuning
from companion.control.velocity_bias import VelocityBiasParams
from companion.flight.config import AppConfig
from companion.flight.actions import LinkActions
from companion.flight.mission import Mission, MissionReference, Waypoint
from companion.flight.runner import IDLE_THRUST_FRACTION, FlightAborted, FlightOptions, preflight
from companion.flight.stages import StageMachine
from companion.link.state_feed import StateFeed
from companion.link.vehicle import (LinkError, VehicleLink, attitude_message, mode_name,
                                    route_mavsdk_log)
from companion.link.watchdog import Watchdog


@dataclass(frozen=True)
class IdentifyOptions:
    connect_url: str
    config: AppConfig = field(default_factory=AppConfig)
    tuning: Tuning = field(default_factory=Tuning)
    controller: str = "mpc"
    """Holds the vehicle (takeoff, between the excitations, landing)."""
    altitude_m: float = 2.5
    """Height of the hover point above the takeoff point, m."""
    amplitude_deg: float = 6.0
    """Roll and pitch doublet amplitude, deg."""
    step_s: float = 0.7
    """Duration of each level of an attitude doublet (+A, -A, 0), s."""
    thrust_step: float = 0.04
    """Thrust doublet amplitude, normalised (0..1) thrust."""
    thrust_step_s: float = 0.5
    repeats: int = 2
    """Doublets per axis (signs alternate)."""
    settle_s: float = 2.5
    """Controller hold before the first and after every excitation, s."""
    envelope_m: float = 2.0
    """Half-size of the safety box around the start point, m."""
    tilt_max_deg: float = 35.0
    attitude_rate_hz: float = 100.0
    """ATTITUDE rate requested for the recording, Hz."""
    force_arm: bool = False
    """Arm even when health checks fail."""


# --- the schedule ---------------------------------------------------------------------------

@dataclass(frozen=True)
class Segment:
    index: int
    kind: str
    """"hold", "roll", "pitch" or "thrust"."""
    start_s: float
    """Mission time, s."""
    levels: tuple[tuple[float, float], ...] = ()
    """(duration_s, value): deg for roll/pitch, normalised thrust offset for thrust."""
    hold_s: float = 0.0

    @property
    def duration_s(self) -> float:
        return self.hold_s + sum(d for d, _ in self.levels)

    @property
    def end_s(self) -> float:
        return self.start_s + self.duration_s

    def value_at(self, t_s: float) -> float:
        """The level at mission time ``t_s`` inside the segment."""
        elapsed = t_s - self.start_s
        for duration, value in self.levels:
            if elapsed < duration:
                return value
            elapsed -= duration
        return self.levels[-1][1] if self.levels else 0.0


def excitation_schedule(o: IdentifyOptions) -> list[Segment]:
    """hold, then per repeat (roll doublet, hold, pitch doublet, hold), then thrust, hold."""
    segments: list[Segment] = []
    t = 0.0

    def add(kind: str, levels: tuple[tuple[float, float], ...] = (), hold_s: float = 0.0) -> None:
        nonlocal t
        seg = Segment(len(segments), kind, t, levels, hold_s)
        segments.append(seg)
        t = seg.end_s

    add("hold", hold_s=o.settle_s + 1.0)
    for r in range(o.repeats):
        sign = 1.0 if r % 2 == 0 else -1.0
        for axis in AXES:
            a = sign * o.amplitude_deg
            add(axis, ((o.step_s, a), (o.step_s, -a), (o.step_s, 0.0)))
            add("hold", hold_s=o.settle_s)
    if o.thrust_step > 0.0:
        d = o.thrust_step
        add("thrust", ((o.thrust_step_s, d), (o.thrust_step_s, -d), (o.thrust_step_s, 0.0)))
        add("hold", hold_s=o.settle_s)
    return segments


def excitation_drift_m(o: IdentifyOptions, hover_thrust: float = 0.5) -> float:
    """Displacement a doublet causes with an ideal attitude loop and no drag, m: g A T^2
    (velocity ramps up for T, back down for T); the thrust doublet's likewise."""
    tilt = GRAVITY_MPS2 * math.tan(math.radians(o.amplitude_deg)) * o.step_s ** 2
    lift = GRAVITY_MPS2 * o.thrust_step / hover_thrust * o.thrust_step_s ** 2
    return max(tilt, lift)


def segment_at(segments: list[Segment], t_s: float) -> Segment | None:
    for seg in segments:
        if seg.start_s <= t_s < seg.end_s:
            return seg
    return None


# --- the record -----------------------------------------------------------------------------

@dataclass
class IdentifyRecord:
    """Everything the fit needs, on the vehicle clock (s)."""
    attitude: list[tuple[float, float, float, float]] = field(default_factory=list)
    """(t, roll_deg, pitch_deg, yaw_deg), t = ATTITUDE's own timestamp."""
    position: list[tuple[float, ...]] = field(default_factory=list)
    """(t, n, e, d, vn, ve, vd), t = vehicle time of arrival."""
    setpoints: list[tuple[float, float, float, float, float, int]] = field(default_factory=list)
    """(t sent, roll_deg, pitch_deg, yaw_deg, thrust_norm, segment index or -1)."""
    segments: list[tuple[int, str, float, float]] = field(default_factory=list)
    """(index, kind, t start, t end) of every schedule segment flown to its end."""
    mpc_thr_hover: float = math.nan
    unsafe: str = ""
    """The envelope trip of the flight, if any: such a record is never fitted."""

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        def arr(rows: list, width: int) -> np.ndarray:
            a = np.array(rows, dtype=float).reshape(-1, width)
            return a[np.argsort(a[:, 0], kind="stable")]
        return arr(self.attitude, 4), arr(self.position, 7), arr(self.setpoints, 6)

    def write_csv(self, path: Path) -> None:
        with open(path, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["kind", "t_s", "v1", "v2", "v3", "v4", "v5", "v6"])
            w.writerow(["param", "nan", self.mpc_thr_hover])
            if self.unsafe:
                w.writerow(["unsafe", "nan", self.unsafe])
            for index, kind, t0, t1 in self.segments:
                w.writerow(["seg", t0, t1, index, kind])
            for row in self.attitude:
                w.writerow(["att", *row])
            for row in self.position:
                w.writerow(["pos", *row])
            for row in self.setpoints:
                w.writerow(["sp", *row])

    @classmethod
    def read_csv(cls, path: str | Path) -> "IdentifyRecord":
        rec = cls()
        with open(path, newline="") as fh:
            reader = csv.reader(fh)
            header = next(reader, None)
            if header is None or header[:2] != ["kind", "t_s"]:
                raise IdentificationError(f"record {path}: not an identification record")
            for line, row in enumerate(reader, start=2):
                try:
                    kind = row[0]
                    if kind == "param":
                        rec.mpc_thr_hover = float(row[2])
                    elif kind == "unsafe":
                        rec.unsafe = row[2]
                    elif kind == "seg":
                        rec.segments.append((int(row[3]), row[4], float(row[1]), float(row[2])))
                    elif kind == "att":
                        rec.attitude.append(tuple(float(v) for v in row[1:5]))  # type: ignore
                    elif kind == "pos":
                        rec.position.append(tuple(float(v) for v in row[1:8]))
                    elif kind == "sp":
                        values = tuple(float(v) for v in row[1:6])
                        rec.setpoints.append((*values, int(float(row[6]))))  # type: ignore
                    else:
                        raise ValueError(kind)
                except (ValueError, IndexError):
                    raise IdentificationError(f"record {path}:{line}: malformed row {row!r}") from None
        return rec


class RecordingLink(VehicleLink):
    """A VehicleLink that also keeps every attitude and position sample."""

    def __init__(self, *args: Any, attitude_rate_hz: float = 100.0, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.record = IdentifyRecord()
        self.recording = False
        self.attitude_rate_hz = attitude_rate_hz

    async def open(self) -> "RecordingLink":
        await super().open()
        assert self.telemetry is not None
        try:
            await self.telemetry.set_rate_attitude_euler(self.attitude_rate_hz)
        except Exception:
            pass   # the vehicle's default rate then
        return self

    def _on_euler(self, e: Any) -> None:
        super()._on_euler(e)
        if self.recording and e.timestamp_us > 0:
            self.record.attitude.append((e.timestamp_us * 1e-6, e.roll_deg, e.pitch_deg,
                                         e.yaw_deg))

    def _on_position(self, pv: Any) -> None:
        super()._on_position(pv)
        s = self.state
        if self.recording and s is not None and math.isfinite(s.vehicle_time_s):
            self.record.position.append((s.vehicle_time_s, *map(float, s.pos_ned_m),
                                         *map(float, s.vel_ned_mps)))


# --- the flight -----------------------------------------------------------------------------

@dataclass(frozen=True)
class IdentifyFlight:
    outcome: str
    """"landed", or why not ("aborted: ...", "refused: ...", "failed: ...", "interrupted")."""
    landed: bool
    completed: bool
    """Every segment of the schedule was flown."""
    unsafe: str
    """The envelope trip, if any ("" = none)."""
    record: IdentifyRecord
    schedule: tuple[Segment, ...]
    events: tuple[str, ...]
    hover_thrust_param: float = math.nan


class _Identify:
    """One identification flight on the link: the stage machine, one control step per tick."""

    def __init__(self, o: IdentifyOptions, link: RecordingLink,
                 say: Callable[[str], None], interrupt: asyncio.Event) -> None:
        self.o = o
        self.cfg = o.config
        self.link = link
        self.clock = link.vehicle_clock
        self.say = say
        self.interrupt = interrupt
        self.tuning = o.tuning
        self.schedule = excitation_schedule(o)
        self.solver = ThreadPoolExecutor(max_workers=1, thread_name_prefix="controller")
        self.controller: Any = None
        self.machine: StageMachine | None = None
        self.events: list[str] = []
        self.t0 = 0.0
        self.origin = np.zeros(3)
        self.yaw_rad = 0.0
        self.hover_param = math.nan
        self.hover_est = math.nan
        self.hold_thrust: list[float] = []
        self.u_prev = np.zeros(3)
        self.state_feed = StateFeed(
            self.tuning.mass_kg, VelocityBiasParams(self.cfg.link.velocity_bias_time_constant_s))
        self.trip: str | None = None
        self.unsafe = ""
        self.outcome = ""
        self.current: Segment | None = None
        self.current_t0 = math.nan
        self.done_segments = 0
        self.last_print = -math.inf
        self.loop = asyncio.get_running_loop()
        s = self.cfg.safety
        self.watchdog = Watchdog(
            self.clock, lambda reason: link.gate.close(reason, stop_offboard=True),  # type: ignore
            link.telemetry_age_s, setpoint_timeout_s=s.setpoint_timeout_s,
            telemetry_timeout_s=s.telemetry_timeout_s, period_wall_s=s.watchdog_period_wall_s,
            on_trip=lambda r: self.loop.call_soon_threadsafe(self._on_trip, r), wall=link.wall)
        self.actions = LinkActions(link, self.watchdog, self.event, interrupt,
                                   self._reset_controller)

    def _on_trip(self, reason: str) -> None:
        self.trip = self.trip or reason

    def now(self) -> float:
        return self.clock.now_s() - self.t0

    def event(self, text: str) -> None:
        stamped = f"t={self.now():.2f}s {text}"
        self.events.append(stamped)
        self.say(stamped)

    async def run(self) -> None:
        try:
            self.controller = await self.loop.run_in_executor(
                self.solver, make_controller, self.o.controller, self.tuning)
        except ValueError as e:
            raise FlightAborted(f"refused: controller {self.o.controller}: {e}") from None
        await self.link.wait_for_telemetry(self.cfg.flight.preflight_timeout_s)
        self.t0 = self.clock.now_s()
        flight_options = FlightOptions(
            connect_url=self.o.connect_url, mission=_hover_mission(self.o, 0.0, 1.0),
            controller=self.o.controller, tuning=self.tuning, force=self.o.force_arm,
            config=self.cfg)
        checked = await preflight(self.link, flight_options, self.event)
        self.hover_param = self.hover_est = checked.hover_thrust_norm
        self.link.record.mpc_thr_hover = checked.hover_thrust_norm
        self.origin, self.yaw_rad = checked.origin_ned_m, checked.yaw_rad
        duration = self.schedule[-1].end_s
        mission = _hover_mission(self.o, math.degrees(self.yaw_rad), duration)
        self.machine = StageMachine(mission, MissionReference(mission, self.origin), self.origin,
                                    self.cfg, self.yaw_rad)
        self.watchdog.start()
        if self.interrupt.is_set():
            raise FlightAborted("interrupted: before arming")
        self.link.recording = True
        await self.link.arm(force=checked.force_arm)
        self.event("armed")
        assert self.link.gate is not None
        self.link.gate.open()
        self.watchdog.watch()
        self.machine.start(self.now())
        dt = self.tuning.control_dt_s
        anchor, k = self.clock.now_s(), 0
        while self.machine.stage != "done":
            await self.clock.sleep_until(anchor + k * dt)
            now_abs = self.clock.now_s()
            if now_abs < anchor + (k - 2) * dt:
                anchor, k = now_abs, 0
            k = max(k, math.floor((now_abs - anchor) / dt))
            tick = anchor + k * dt
            k += 1
            await self.step(tick - self.t0)

    # one control step ----------------------------------------------------------------------
    def envelope(self, state: Any) -> str | None:
        """Why the vehicle is outside the safety envelope, or None."""
        m = self.machine
        assert m is not None
        att = self.link.attitude
        if m.stage in ("climb", "mission", "descend") and att is not None:
            tilt = max(abs(att.roll_deg), abs(att.pitch_deg))
            if tilt > self.o.tilt_max_deg:
                return f"envelope: tilt {tilt:.1f} deg beyond {self.o.tilt_max_deg:g} deg"
        if m.stage == "mission":
            rel = np.asarray(state.pos_ned_m) - m.start_ned_m
            if np.max(np.abs(rel)) > self.o.envelope_m:
                return (f"envelope: left the {self.o.envelope_m:g} m box around the start at "
                        f"{rel.round(2).tolist()} m (NED)")
        return None

    async def step(self, t: float) -> None:
        link, m = self.link, self.machine
        assert m is not None and link.gate is not None
        state = link.state
        assert state is not None
        trip, self.trip = self.trip, None
        if trip is None and m.controlling:
            trip = self.envelope(state)
            if trip is not None:
                self.unsafe = link.record.unsafe = trip
        self.actions.execute(m.check(self.actions.observe(t, state), trip=trip,
                             interrupted=self.interrupt.is_set()))
        seg = None
        if m.stage == "mission":
            seg = segment_at(self.schedule, t - m.mission_t0)
        self.track_segment(seg)
        if m.controlling:
            excite = seg is not None and seg.kind != "hold"
            if m.stage in ("warmup", "engage"):
                u = np.array([0.0, 0.0, -(1.0 - IDLE_THRUST_FRACTION) * self.tuning.weight_n])
                values = _setpoint_values(u, m.reference(t)[1], self.tuning, self.hover_param)
            elif excite:
                assert seg is not None
                values, u = self.excitation(seg, t - m.mission_t0)
            else:
                u = await self.control(t, state)
                if u is None:
                    return
                values = _setpoint_values(u, m.reference(t)[1], self.tuning, self.hover_param)
                if seg is not None and seg.kind == "hold" and t - m.mission_t0 - seg.start_s > 1.0 \
                        and abs(state.vel_ned_mps[2]) < 0.15:
                    self.hold_thrust.append(values[3])
            if all(math.isfinite(v) for v in values) and 0.0 <= values[3] <= 1.0:
                before = self.clock.now_s()
                sent = await link.gate.send(attitude_message(*values))
                if sent:
                    t_sent = 0.5 * (before + self.clock.now_s())
                    link.record.setpoints.append((t_sent, *values,
                                                  seg.index if excite and seg else -1))
                    self.watchdog.feed()
                    self.u_prev = np.asarray(u, dtype=float)
        self.status(t, seg)
        self.actions.execute(m.advance(self.actions.observe(t, state)))

    def track_segment(self, seg: Segment | None) -> None:
        """Note when each schedule segment starts and ends (vehicle time)."""
        if seg is self.current:
            return
        now = self.clock.now_s()
        m = self.machine
        assert m is not None
        # a segment counts only if it was flown to its end (not cut short by an abort)
        if self.current is not None and m.stage in ("mission", "descend") and not self.unsafe:
            self.link.record.segments.append((self.current.index, self.current.kind,
                                              self.current_t0, now))
            self.done_segments = self.current.index + 1
            if self.current.kind == "hold" and self.hold_thrust:
                # the excitation's thrust: the controller's latest hover thrust
                self.hover_est = float(np.median(self.hold_thrust[-40:]))
        if seg is not None and seg.kind != "hold":
            self.event(f"excitation {seg.index}: {seg.kind} "
                       + ", ".join(f"{v:+g}" for _, v in seg.levels)
                       + (" deg" if seg.kind != "thrust" else " thrust")
                       + f" (hover thrust {self.hover_est:.3f})")
        self.current, self.current_t0 = seg, now

    def excitation(self, seg: Segment, mission_t: float) -> tuple[tuple[float, ...], np.ndarray]:
        """The open-loop setpoint (roll, pitch, yaw deg, thrust) and its model input."""
        value = seg.value_at(mission_t)
        roll = value if seg.kind == "roll" else 0.0
        pitch = value if seg.kind == "pitch" else 0.0
        r, p = math.radians(roll), math.radians(pitch)
        thrust = self.hover_est / (math.cos(r) * math.cos(p))
        if seg.kind == "thrust":
            thrust = self.hover_est + value
        # the same tilt in the model's zero-heading frame (for the controller's u_prev)
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        dc = (thrust * math.cos(r) * math.cos(p) / self.hover_est - 1.0) * self.tuning.weight_n
        u = np.array([r * c - p * s, p * c + r * s, dc])
        return (roll, pitch, math.degrees(self.yaw_rad), thrust), u

    async def control(self, t: float, state: Any) -> np.ndarray | None:
        m = self.machine
        assert m is not None
        solve = self.loop.run_in_executor(
            self.solver, self.controller.step,
            self.state_feed.state(state, state.x, t, self.u_prev, np.zeros(3),
                                  state.vehicle_time_s),
            m.horizon(t, self.tuning.ts_s, reference_row_count(self.tuning)), self.u_prev)
        limit = max(1.0, 4.0 * self.cfg.safety.setpoint_timeout_s * self.clock.wall_per_clock_s())
        try:
            out = await asyncio.wait_for(asyncio.shield(solve), limit)
        except asyncio.TimeoutError:
            self.trip = self.trip or f"controller did not return within {limit:.1f} s"
            return None
        return out.u

    def status(self, t: float, seg: Segment | None) -> None:
        if t - self.last_print < 1.0:
            return
        self.last_print = t
        m = self.machine
        assert m is not None and self.link.state is not None
        rel = self.link.state.pos_ned_m - self.origin
        att = self.link.attitude
        self.say(f"t={t:6.2f}s {m.stage:9s} {mode_name(self.link.flight_mode):12s} "
                 f"{(seg.kind if seg else '-'):7s} pos NED {rel[0]:+6.2f} {rel[1]:+6.2f} "
                 f"{rel[2]:+6.2f} m  att {att.roll_deg if att else math.nan:+6.1f} "
                 f"{att.pitch_deg if att else math.nan:+6.1f} deg")

    def _reset_controller(self) -> None:
        self.controller.reset()
        self.state_feed.reset()

    async def shutdown(self) -> None:
        self.link.recording = False
        self.watchdog.stop()
        await self.actions.close("identification ended")
        self.solver.shutdown(wait=False)

    def final_outcome(self) -> str:
        m = self.machine
        if self.outcome:
            return self.outcome
        if m is not None and m.outcome:
            return m.outcome
        if m is not None and m.mission_completed and self.link.on_ground:
            return "landed"
        return "ended"


def _hover_mission(o: IdentifyOptions, yaw_deg: float, duration_s: float) -> Mission:
    return Mission("identify", (Waypoint((0.0, 0.0, -o.altitude_m), yaw_deg, duration_s, 0.0),),
                   "identify")


def _setpoint_values(u: np.ndarray, yaw_rad: float, tuning: Tuning,
                     hover: float) -> tuple[float, float, float, float]:
    sp = attitude_setpoint(u, yaw_rad, tuning.mass_kg, hover)
    return (sp.roll_deg, sp.pitch_deg, sp.yaw_deg, sp.thrust_norm)


async def fly_identification(o: IdentifyOptions, *, say: Callable[[str], None] = print,
                             interrupt: asyncio.Event | None = None) -> IdentifyFlight:
    """Connect, take off, fly the excitation schedule, land, disarm. Never raises for flight
    problems: the outcome is in the result."""
    interrupt = interrupt if interrupt is not None else asyncio.Event()
    route_mavsdk_log(None)   # MAVSDK's warnings counted, its DEBUG chatter off stderr
    link = RecordingLink(o.connect_url, autopilot_timeout_s=o.config.link.autopilot_timeout_s,
                         position_rate_hz=o.config.link.position_rate_hz,
                         attitude_rate_hz=o.attitude_rate_hz)
    schedule = tuple(excitation_schedule(o))
    flight: _Identify | None = None
    try:
        await link.open()
        flight = _Identify(o, link, say, interrupt)
        link.on_event(lambda text: flight.event(text) if flight is not None else None)
        try:
            await flight.run()
        except FlightAborted as e:
            flight.outcome = str(e)
            flight.event(str(e))
        except LinkError as e:
            flight.outcome = flight.outcome or f"failed: {e}"
            flight.event(str(e))
        finally:
            await flight.shutdown()
        m = flight.machine
        completed = flight.done_segments >= len(schedule)
        return IdentifyFlight(
            outcome=flight.final_outcome(), landed=bool(link.on_ground),
            completed=completed and m is not None and m.mission_completed,
            unsafe=flight.unsafe, record=link.record, schedule=schedule,
            events=tuple(flight.events), hover_thrust_param=flight.hover_param)
    except LinkError as e:
        return IdentifyFlight(outcome=f"failed: {e}", landed=False, completed=False, unsafe="",
                              record=link.record, schedule=schedule, events=(str(e),))
    finally:
        await link.close()


# --- the analysis ---------------------------------------------------------------------------

@dataclass(frozen=True)
class AxisData:
    """One attitude axis: its fit and the windows it was fitted on (for the plot)."""
    fit: FopdtFit
    windows: tuple[Window, ...]
    setpoints: tuple[np.ndarray, np.ndarray]
    """(t, value) of every setpoint sent on this axis."""
    step_times: tuple[float, ...]
    """Start of each excitation (vehicle time)."""


@dataclass(frozen=True)
class Identification:
    axes: dict[str, AxisData]
    hover_thrust_norm: float
    hover_from_steps: float
    vertical: LinearFit | None
    thrust_latency_s: float
    """The thrust steps' delay (s) at their best fit (NaN if none)."""
    drag: LinearFit | None
    mpc_thr_hover: float

    @property
    def thrust_latency_usable(self) -> bool:
        """The thrust steps fitted well enough for their delay to go into the vehicle file."""
        v = self.vertical
        return v is not None and v.gain > 0.0 and math.isfinite(v.r2) and v.r2 >= R2_MIN

    @property
    def latency_s(self) -> float:
        return float(np.mean([a.fit.delay_s for a in self.axes.values()]))

    @property
    def time_constant_s(self) -> float:
        return float(np.mean([a.fit.time_constant_s for a in self.axes.values()]))

    def vehicle_model(self) -> VehicleModel:
        """The vehicle file's content; IdentificationError (naming the axis) for a bad fit."""
        info: dict[str, Any] = {
            "hover_thrust_norm": round(self.hover_thrust_norm, 4),
            "hover_thrust_from_steps_norm": round(self.hover_from_steps, 4),
            "mpc_thr_hover": round(self.mpc_thr_hover, 4),
            "drag_per_s": round(self.drag.k_per_s, 4) if self.drag is not None
            and drag_usable(self.drag) else math.nan,
        }
        return vehicle_model_from_fits(
            {k: a.fit for k, a in self.axes.items()}, info,
            thrust_latency_s=self.thrust_latency_s if self.thrust_latency_usable else None)


def analyse(record: IdentifyRecord, *, pre_s: float = 0.3, post_s: float = 0.1) -> Identification:
    """Fit the record of an identification flight (IdentificationError if it cannot be)."""
    if record.unsafe:
        raise IdentificationError(f"unsafe excitation ({record.unsafe}): not fitted")
    att, pos, sp = record.arrays()
    if att.shape[0] < 20 or sp.shape[0] < 20:
        raise IdentificationError("record: too few attitude samples or setpoints to fit")
    segments = [s for s in record.segments]
    axes: dict[str, AxisData] = {}
    for col, axis in ((1, "roll"), (2, "pitch")):
        windows = []
        starts = []
        for _, kind, t0, t1 in segments:
            if kind != axis:
                continue
            w = (att[:, 0] >= t0 - pre_s) & (att[:, 0] <= t1 + post_s)
            windows.append(Window(att[w, 0], att[w, col]))
            starts.append(t0)
        if not windows:
            raise IdentificationError(f"{axis}: no {axis} excitation was flown")
        fit = fit_fopdt(windows, sp[:, 0], sp[:, col])
        axes[axis] = AxisData(fit, tuple(windows), (sp[:, 0], sp[:, col]), tuple(starts))

    # hover thrust: the controller's setpoints in the holds (after their first second)
    holds = [(t0 + 1.0, t1) for _, kind, t0, t1 in segments if kind == "hold"]
    ctl = sp[sp[:, 5] < 0]
    in_hold = np.zeros(ctl.shape[0], dtype=bool)
    for t0, t1 in holds:
        in_hold |= (ctl[:, 0] >= t0) & (ctl[:, 0] < t1)
    vd = np.interp(ctl[:, 0], pos[:, 0], pos[:, 6]) if pos.shape[0] else np.zeros(ctl.shape[0])
    hover = hover_thrust(ctl[in_hold, 4], vd[in_hold])

    # vertical: thrust doublets, v_up' = gain * thrust(t - L_T) - k v_up + bias
    vertical, thrust_latency, hover_steps = None, math.nan, math.nan
    v_windows = []
    for _, kind, t0, t1 in segments:
        if kind != "thrust":
            continue
        w = (pos[:, 0] >= t0) & (pos[:, 0] <= t1 + 0.3)
        v_windows.append((pos[w, 0], -pos[w, 6]))
    if v_windows:
        try:
            thrust_latency, vertical = fit_delayed_velocity_model(sp[:, 0], sp[:, 4], v_windows)
            if vertical.gain > 0 and vertical.biases:
                hover_steps = float(-np.mean(vertical.biases) / vertical.gain)
        except IdentificationError:
            vertical = None

    # horizontal drag: the attitude doublets, measured tilt -> acceleration in the heading frame
    drag = None
    h_windows = []
    for _, kind, t0, t1 in segments:
        if kind not in AXES:
            continue
        w = (pos[:, 0] >= t0) & (pos[:, 0] <= t1)
        t = pos[w, 0]
        if t.size < 5:
            continue
        roll = np.radians(np.interp(t, att[:, 0], att[:, 1]))
        pitch = np.radians(np.interp(t, att[:, 0], att[:, 2]))
        yaw = np.radians(np.interp(t, att[:, 0], np.unwrap(att[:, 3], period=360.0)))
        fwd, right = heading_frame(pos[w, 4], pos[w, 5], yaw)
        if kind == "roll":
            h_windows.append((t, GRAVITY_MPS2 * np.tan(roll) / np.cos(pitch), right))
        else:
            h_windows.append((t, -GRAVITY_MPS2 * np.tan(pitch), fwd))
    if h_windows:
        try:
            drag = fit_velocity_model(h_windows)
        except IdentificationError:
            drag = None
    return Identification(axes, hover, hover_steps, vertical, thrust_latency, drag,
                          record.mpc_thr_hover)


def report_lines(ident: Identification) -> list[str]:
    lines = []
    for axis, a in ident.axes.items():
        f = a.fit
        lines.append(f"{axis:5s}: latency L {f.delay_s:.3f} s, time constant tau "
                     f"{f.time_constant_s:.3f} s, gain {f.gain:.3f}, t63 {f.t63_s * 1e3:.0f} ms, "
                     f"R² {f.r2:.3f} ({f.samples} samples, rms {f.rms:.2f} deg)")
    lines.append(f"model: latency_s {ident.latency_s:.4f}, attitude_time_constant_s "
                 f"{ident.time_constant_s:.4f} (mean of the axes)")
    lines.append(f"hover thrust: {ident.hover_thrust_norm:.4f} (median while holding; "
                 f"MPC_THR_HOVER {ident.mpc_thr_hover:.4f})")
    if ident.vertical is not None:
        v = ident.vertical
        verdict = "" if ident.thrust_latency_usable else " (delay not used: poor fit)"
        lines.append(f"thrust steps: delay {ident.thrust_latency_s:.3f} s, thrust at zero vertical"
                     f" acceleration {ident.hover_from_steps:.4f}, {v.gain:.2f} m/s² per unit"
                     f" thrust, R² {v.r2:.3f}{verdict}")
    if ident.drag is not None:
        d = ident.drag
        verdict = "" if drag_usable(d) else " (not used: poor fit or too little speed)"
        lines.append(f"horizontal drag: {d.k_per_s:.3f} 1/s (tilt gain {d.gain:.2f}, R² "
                     f"{d.r2:.3f}, speeds over {d.speed_range_mps:.2f} m/s){verdict}")
    return lines


def plot_identification(ident: Identification, png: Path, title: str = "companion identify"
                        ) -> None:
    """Measured vs fitted attitude per excitation (PNG)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    columns = max(len(a.windows) for a in ident.axes.values())
    fig = Figure(figsize=(4.2 * columns, 3.2 * len(ident.axes)), layout="constrained")
    FigureCanvasAgg(fig)
    axes_grid = fig.subplots(len(ident.axes), columns, squeeze=False)
    for row, (axis, a) in enumerate(ident.axes.items()):
        t_sp, u_sp = a.setpoints
        for col in range(columns):
            ax = axes_grid[row][col]
            if col >= len(a.windows):
                ax.set_visible(False)
                continue
            w = a.windows[col]
            t0 = a.step_times[col]
            fine = np.linspace(w.t_s[0], w.t_s[-1], 600)
            sel = (t_sp >= w.t_s[0] - 1.0) & (t_sp <= w.t_s[-1])
            ax.step(t_sp[sel] - t0, u_sp[sel], where="post", color="0.6", label="setpoint")
            ax.plot(w.t_s - t0, w.y, ".", ms=3, color="C0", label="measured (ATTITUDE)")
            ax.plot(fine - t0, a.fit.predict(fine, t_sp, u_sp, col), color="C3",
                    label=f"FOPDT L {a.fit.delay_s * 1e3:.0f} ms, tau "
                          f"{a.fit.time_constant_s * 1e3:.0f} ms")
            ax.set_xlim(w.t_s[0] - t0, w.t_s[-1] - t0)
            ax.set_xlabel("s since the excitation began")
            ax.set_ylabel(f"{axis}, deg")
            ax.set_title(f"{axis} doublet {col + 1}: R² {a.fit.r2:.3f}", fontsize=9)
            ax.grid(alpha=0.3)
            if col == 0:
                ax.legend(fontsize=7, loc="best")
    fig.suptitle(title, fontsize=10)
    fig.savefig(png, dpi=110)


# --- the command ----------------------------------------------------------------------------

def exclusive_write(path: Path, text: str, *, force: bool) -> None:
    """Write ``text`` to ``path``; an existing file only with ``force``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    if force:
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(text)
        os.replace(tmp, path)
        return
    with open(path, "x") as fh:   # FileExistsError if it appeared meanwhile
        fh.write(text)


@dataclass(frozen=True)
class IdentifyOutputs:
    vehicle_path: Path
    plot_path: Path | None
    record_path: Path | None
    force: bool = False


def finish(ident: Identification, outputs: IdentifyOutputs, header: list[str],
           out: TextIO) -> int:
    """Check the fit, print it, write the vehicle file and the plot; the exit code."""
    for line in report_lines(ident):
        print(line, file=out)
    try:
        for axis, a in ident.axes.items():
            check_fit(axis, a.fit)
        model = ident.vehicle_model()
    except IdentificationError as e:
        print(f"companion identify: refused: {e}", file=sys.stderr)
        return 2
    try:
        exclusive_write(outputs.vehicle_path, vehicle_toml(model, header), force=outputs.force)
    except FileExistsError:
        print(f"companion identify: {outputs.vehicle_path} exists: not overwritten (use "
              "--force)", file=sys.stderr)
        return 2
    print(f"vehicle file: {outputs.vehicle_path} (companion fly --vehicle "
          f"{outputs.vehicle_path})", file=out)
    if outputs.plot_path is not None:
        try:
            plot_identification(ident, outputs.plot_path, outputs.vehicle_path.name)
            print(f"plot: {outputs.plot_path}", file=out)
        except Exception as e:   # a broken plot must not lose the identification
            print(f"plot not written: {e}", file=sys.stderr)
    return 0


async def run_identify(o: IdentifyOptions, outputs: IdentifyOutputs, *, quiet: bool = False,
                       out: TextIO | None = None) -> int:
    """The whole command: fly, fit, write. 0 written, 1 flight failed, 2 refused."""
    out = out or sys.stdout
    say = (lambda text: None) if quiet else (lambda text: print(text, file=out, flush=True))
    loop = asyncio.get_running_loop()
    interrupt = asyncio.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, interrupt.set)
    try:
        flight = await fly_identification(o, say=say, interrupt=interrupt)
    finally:
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.remove_signal_handler(sig)
    print(f"outcome: {flight.outcome}", file=out)
    if outputs.record_path is not None and flight.record.attitude:
        flight.record.write_csv(outputs.record_path)
        print(f"record: {outputs.record_path}", file=out)
    if flight.unsafe:
        print(f"companion identify: refused: unsafe excitation ({flight.unsafe}): nothing "
              "written", file=sys.stderr)
        return 2
    if not flight.completed:
        print(f"companion identify: the excitation was not completed ({flight.outcome}): "
              "nothing written", file=sys.stderr)
        return 1
    try:
        ident = await loop.run_in_executor(None, analyse, flight.record)
    except IdentificationError as e:
        print(f"companion identify: refused: {e}", file=sys.stderr)
        return 2
    stamp = datetime.datetime.now().astimezone().isoformat(timespec="seconds")
    header = [f"Vehicle model identified by `companion identify` on {stamp}",
              f"from {o.connect_url} ({flight.outcome}); excitation: roll/pitch doublets "
              f"±{o.amplitude_deg:g} deg x {o.step_s:g} s, thrust ±{o.thrust_step:g} x "
              f"{o.thrust_step_s:g} s, {o.repeats} per axis."]
    rc = finish(ident, outputs, header, out)
    if rc == 0 and not flight.landed:
        print("companion identify: warning: landing not confirmed", file=sys.stderr)
    return rc


def refit(record_path: Path, outputs: IdentifyOutputs, out: TextIO | None = None) -> int:
    """Fit a saved record again (no flight)."""
    out = out or sys.stdout
    try:
        ident = analyse(IdentifyRecord.read_csv(record_path))
    except (IdentificationError, OSError) as e:
        print(f"companion identify: refused: {e}", file=sys.stderr)
        return 2
    return finish(ident, outputs, [f"Vehicle model refitted by `companion identify` from the "
                                   f"record {record_path.name}"], out)

