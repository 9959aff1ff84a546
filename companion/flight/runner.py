"""Flying a mission in offboard mode: `await fly(FlightOptions(...))`.

The one flight loop of the project; `companion fly`, `companion demo` and `companion evaluate`
all call `fly`. The sequence:

    preflight   telemetry complete, healthy (or `force`), landed, disarmed; read MPC_THR_HOVER
    takeoff     arm; stream idle setpoints for `offboard_warmup_s` (> 1 s) BEFORE asking for
                OFFBOARD; once the vehicle reports OFFBOARD, climb to the mission start under the
                controller (reference ramps up at `takeoff_speed_mps`)
    mission     the reference of `MissionReference` over the controller's horizon (preview)
    land        descend under the controller to `land_handover_height_m`, then stop streaming and
                hand over to PX4 LAND; disarm once landed
    done

One control step, every `tuning.control_dt_s` of the flight's clock: take the freshest state,
build the reference horizon, run `controller.step` in a dedicated single-thread executor (so a
solve never blocks telemetry or the UI, and never queues behind MAVSDK calls in the default pool),
send the setpoint at once, feed the watchdog, write a log row.

Safety, checked every step: the watchdog thread (stale controller output, lost telemetry), the
flight mode (someone else left OFFBOARD: stop at once, command nothing, report), the geofence and
an interrupt request (SIGINT/SIGTERM: hold or land per config, disarm when landed, close the log).
"""

from __future__ import annotations

import asyncio
import math
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Protocol

import numpy as np

from companion.link.clock import Clock, WallClock
from companion.flight.config import AppConfig
from companion.flight.flightlog import FlightLog, FlightLogRow
from companion.flight.mission import Mission, MissionReference, ramp_reference
from companion.link.state_feed import StateFeed
from companion.control.tuning import Tuning
from companion.link.vehicle import (MAVSDK_LOG, FlightMode, LinkError, VehicleLink,
                               attitude_message, mode_name, route_mavsdk_log)
from companion.link.watchdog import Watchdog

NAN3 = (math.nan, math.nan, math.nan)
IDLE_THRUST_FRACTION = 0.2
"""Warm-up setpoints on the ground: level, this fraction of hover thrust (stays on the ground)."""


@dataclass(frozen=True)
class FlightOptions:
    connect_url: str
    """MAVSDK connection URL (udpin://127.0.0.1:14540 for PX4 SITL)."""
    mission: Mission
    controller: str = "mpc"
    """mpc | mpc-offset-free | lqr | pid."""
    tuning: Tuning = field(default_factory=Tuning)
    log_path: Path | None = None
    """Flight log CSV (docs/companion.md#the-flight-log); None = no log. MAVSDK warnings go next
    to it (.mavsdk.txt)."""
    clock: str = "vehicle"
    """"vehicle" (loop on the vehicle's telemetry time) or "wall"."""
    force: bool = False
    """Arm even when health checks fail."""
    config: AppConfig = field(default_factory=AppConfig)
    """Link, flight, safety and geofence settings (its controller/tuning fields are not used)."""
    comments: tuple[tuple[str, str], ...] = ()
    """Extra `# key: value` lines for the log header (scenario, seed, ...)."""


@dataclass(frozen=True)
class LoopStats:
    steps: int
    rate_hz: float
    """Control steps per second of the flight's clock."""
    rate_wall_hz: float
    """Control steps per wall second."""
    missed_deadlines: int
    solve_ms_p50: float
    solve_ms_p99: float
    solve_ms_max: float
    state_age_ms_p50: float
    state_age_ms_p99: float
    period_ms_p50: float
    period_ms_p99: float
    """Time between consecutive control steps, ms of the flight's clock."""
    fallbacks: int
    carried_states: int = 0
    """Steps with no new state sample since the last one: the last state was carried over."""


@dataclass(frozen=True)
class FlightSummary:
    outcome: str
    """"landed", "aborted: ...", "yielded: ...", "interrupted: ...", "refused: ...", "failed: ..."."""
    landed: bool
    """The vehicle was on the ground (and disarmed if it could be) when fly returned."""
    mission_completed: bool
    log_path: Path | None
    stats: LoopStats | None
    events: tuple[str, ...]
    """Time-stamped safety events: watchdog trips, yields, link loss, geofence, interrupts."""
    hover_thrust_norm: float = math.nan
    duration_s: float = math.nan
    """Flight clock seconds from arming to the end."""


@dataclass(frozen=True)
class FlightStatus:
    """What a UI shows, refreshed every control step."""
    t_s: float
    phase: str
    stage: str
    mode: str
    armed: bool | None
    link: str
    pos_ned_m: tuple[float, float, float]
    vel_ned_mps: tuple[float, float, float]
    ref_ned_m: tuple[float, float, float]
    sp_roll_deg: float
    sp_pitch_deg: float
    sp_yaw_deg: float
    sp_thrust_norm: float
    dist_ned_mps2: tuple[float, float, float]
    solve_ms_p50: float
    solve_ms_p99: float
    rate_hz: float
    missed_deadlines: int
    state_age_ms: float
    waypoint_index: int
    waypoint_count: int
    mission_t_s: float
    mission_duration_s: float
    controller: str
    status: str
    events: tuple[str, ...]


class FlightUI(Protocol):
    def update(self, status: FlightStatus) -> None: ...
    def event(self, text: str) -> None: ...


class FlightAborted(Exception):
    pass


def _percentile(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else math.nan


def _tuple3(a: Any) -> tuple[float, float, float]:
    return (float(a[0]), float(a[1]), float(a[2]))


class _Flight:
    """One flight; `run()` drives the state machine. Not reusable."""

    def __init__(self, options: FlightOptions, link: VehicleLink, clock: Clock,
                 ui: FlightUI | None, interrupt: asyncio.Event | None) -> None:
        from companion.control.factory import make_controller
        from companion.control.setpoint import attitude_setpoint

        self.o = options
        self.cfg = options.config
        self.link = link
        self.clock = clock
        self.ui = ui
        self.interrupt = interrupt if interrupt is not None else asyncio.Event()
        self.tuning = options.tuning
        self.make_controller = make_controller
        self.controller: Any = None
        self.attitude_setpoint = attitude_setpoint
        self.solver = ThreadPoolExecutor(max_workers=1, thread_name_prefix="controller")
        self.events: list[str] = []
        self.phase = "preflight"
        self.stage = "preflight"
        self.log: FlightLog | None = None
        self.t0_s = 0.0
        self.hover_thrust = math.nan
        self.force_arm = False
        """Arm past PX4's pre-arm checks: only when they failed and the user said --force."""
        self.origin = np.zeros(3)
        self.mission_ref: MissionReference | None = None
        self.u_prev = np.zeros(3)
        self.disturbance = np.zeros(3)
        self.state_feed = StateFeed(self.tuning.mass_kg)
        self.solve_ms: list[float] = []
        self.state_age_ms: list[float] = []
        self.periods_ms: list[float] = []
        self.missed = 0
        self.fallbacks = 0
        self.steps = 0
        self.wall_start_s = 0.0
        self.mission_completed = False
        self.outcome = ""
        self.trip: str | None = None
        self.stage_t0 = 0.0
        self.climb_from = np.zeros(3)
        self.descend_from = np.zeros(3)
        self.settled_since: float | None = None
        self.mission_t0 = 0.0
        self.offboard_task: asyncio.Task | None = None
        self.command_task: asyncio.Task | None = None
        self.offboard_confirmed = False
        self.last_status = ""
        self.yaw_rad = 0.0
        self.disarm_attempts = 0
        self.offboard_attempts = 1
        self.land_attempts = 0
        self.watchdog = Watchdog(
            clock, self._watchdog_close, link.telemetry_age_s,
            setpoint_timeout_s=self.cfg.safety.setpoint_timeout_s,
            telemetry_timeout_s=self.cfg.safety.telemetry_timeout_s,
            period_wall_s=self.cfg.safety.watchdog_period_wall_s,
            on_trip=self._watchdog_tripped, wall=link.wall)
        self.loop = asyncio.get_running_loop()

    # events -----------------------------------------------------------------------------
    def now(self) -> float:
        return self.clock.now_s() - self.t0_s

    def event(self, text: str) -> None:
        stamped = f"t={self.now():.2f}s {text}"
        self.events.append(stamped)
        if self.log is not None:
            self.log.comment(f"event: {stamped}")
        if self.ui is not None:
            self.ui.event(stamped)

    def _watchdog_close(self, reason: str) -> None:
        assert self.link.gate is not None
        self.link.gate.close(reason, stop_offboard=True)

    def _watchdog_tripped(self, reason: str) -> None:   # on the watchdog thread
        self.loop.call_soon_threadsafe(self._on_trip, reason)

    def _on_trip(self, reason: str) -> None:
        if self.trip is None:
            self.trip = reason

    # preflight --------------------------------------------------------------------------
    async def preflight(self) -> None:
        link, fc = self.link, self.cfg.flight
        await link.wait_for_telemetry(fc.preflight_timeout_s)
        problems = link.health_problems()
        deadline = time.monotonic() + min(fc.preflight_timeout_s, 5.0)
        while problems and time.monotonic() < deadline:   # health flags arrive one by one
            await asyncio.sleep(0.05)
            problems = link.health_problems()
        if problems:
            if not self.o.force:
                raise FlightAborted(f"refused: vehicle not healthy ({', '.join(problems)}); "
                                    "use --force to arm anyway")
            self.event(f"health checks failed ({', '.join(problems)}), arming anyway (--force)")
            self.force_arm = True
        if link.armed:
            raise FlightAborted("refused: vehicle already armed (land and disarm it first)")
        if not link.on_ground:
            raise FlightAborted(f"refused: vehicle not on the ground (landed state "
                                f"{link.landed_state.name if link.landed_state else 'unknown'})")
        try:
            self.hover_thrust = await link.get_param_float("MPC_THR_HOVER")
        except LinkError as e:
            self.hover_thrust = self.tuning.model_hover_thrust_norm
            self.event(f"{e}; using the tuning's hover thrust {self.hover_thrust:.3f}")
        if not 0.05 < self.hover_thrust < 0.95:
            raise FlightAborted(f"refused: MPC_THR_HOVER = {self.hover_thrust:g} is implausible")
        assert link.state is not None and link.attitude is not None
        self.origin = link.state.pos_ned_m.copy()
        self.yaw_rad = math.radians(link.attitude.yaw_deg)
        self.mission_ref = MissionReference(self.o.mission, self.origin)

    def open_log(self) -> None:
        if self.o.log_path is None:
            return
        t = self.tuning
        comments = {
            "controller": self.o.controller,
            "tuning": (f"horizon_steps={t.horizon_steps} ts_s={t.ts_s} "
                       f"control_dt_s={t.control_dt_s} mass_kg={t.mass_kg} "
                       f"terminal_set={t.terminal_set}"),
            "config": self.cfg.source,
            "connect_url": self.o.connect_url,
            "mission": f"{self.o.mission.name} ({self.o.mission.source})",
            "clock": self.o.clock,
            "vehicle": f"MPC_THR_HOVER={self.hover_thrust:.4f}",
            "origin_ned_m": " ".join(f"{v:.3f}" for v in self.origin),
            **dict(self.o.comments),
        }
        self.log = FlightLog(self.o.log_path, comments)

    # the loop ---------------------------------------------------------------------------
    async def run(self) -> None:
        # Building an MPC (terminal set, solver setup) takes a while: not on the event loop.
        try:
            self.controller = await self.loop.run_in_executor(
                self.solver, self.make_controller, self.o.controller, self.tuning)
        except ValueError as e:    # TuningError is a ValueError
            raise FlightAborted(f"refused: controller {self.o.controller}: {e}") from None
        await self.link.wait_for_telemetry(self.cfg.flight.preflight_timeout_s)
        self.t0_s = self.clock.now_s()
        await self.preflight()
        self.open_log()
        self.watchdog.start()
        self.wall_start_s = time.monotonic()
        if self.interrupt.is_set():
            raise FlightAborted("interrupted: before arming")
        await self.link.arm(force=self.force_arm)   # PX4 refuses a plain arm that fails its checks
        self.event("armed")
        assert self.link.gate is not None
        self.link.gate.open()
        self.watchdog.watch()
        self.set_stage("warmup", "takeoff")
        dt = self.tuning.control_dt_s
        # Ticks on a grid (anchor + k dt), so that the reference is sampled at the same mission
        # times whatever the wake-up jitter: a step runs for the latest tick due, skipping those
        # missed; the grid restarts only if the clock jumps back.
        anchor, k = self.clock.now_s(), 0
        last_wake = math.nan
        while self.stage != "done":
            await self.clock.sleep_until(anchor + k * dt)
            now_abs = self.clock.now_s()
            if now_abs < anchor + (k - 2) * dt:
                anchor, k = now_abs, 0
            k = max(k, math.floor((now_abs - anchor) / dt))
            tick = anchor + k * dt
            k += 1
            period_ms = (now_abs - last_wake) * 1e3
            last_wake = now_abs
            await self.step(tick - self.t0_s, period_ms, deadline_abs_s=anchor + k * dt)

    def set_stage(self, stage: str, phase: str | None = None) -> None:
        self.stage = stage
        if phase is not None:
            self.phase = phase
        self.stage_t0 = self.now()

    async def step(self, t: float, period_ms: float, deadline_abs_s: float) -> None:
        link = self.link
        state = link.state
        assert state is not None
        wall_now = time.monotonic()
        age_ms = (wall_now - state.received_wall_s) * 1e3
        self.check_safety(t, state)
        controlling = self.stage in ("warmup", "engage", "climb", "mission", "descend")
        ref, yaw, wp = self.reference(t, state)
        out = None
        u = np.full(3, math.nan)
        sp = None
        sent = False
        solve_ms = math.nan
        if controlling:
            if self.stage in ("warmup", "engage"):
                u = np.array([0.0, 0.0, -(1.0 - IDLE_THRUST_FRACTION) * self.tuning.weight_n])
                status = "idle"
            else:
                horizon = self.horizon(t, state)
                solve = self.loop.run_in_executor(
                    self.solver, _timed_step, self.controller,
                    self.state_feed.state(state, state.x, t, self.u_prev, self.disturbance),
                    horizon, self.u_prev)
                # The watchdog stops the stream long before this; the limit only keeps the loop
                # itself going (to hold and land) if a solve never returns.
                limit_wall_s = max(1.0, 4.0 * self.cfg.safety.setpoint_timeout_s
                                   * self.clock.wall_per_clock_s())
                try:
                    out, solve_ms = await asyncio.wait_for(asyncio.shield(solve), limit_wall_s)
                except asyncio.TimeoutError:
                    self.trip = self.trip or f"controller did not return within {limit_wall_s:.1f} s"
                    self.steps += 1
                    self.write_row(t, state, np.full(6, math.nan), yaw, wp, u, None, None,
                                   math.nan, age_ms, True, period_ms, False, "solve timeout")
                    return
                u = out.u
                status = out.status
                self.fallbacks += int(out.fallback)
                if out.disturbance_mps2 is not None:
                    self.disturbance = out.disturbance_mps2
            sp = self.attitude_setpoint(u, yaw, self.tuning.mass_kg, self.hover_thrust)
            values = (sp.roll_deg, sp.pitch_deg, sp.yaw_deg, sp.thrust_norm)
            if all(math.isfinite(v) for v in values) and 0.0 <= sp.thrust_norm <= 1.0:
                sent = await link.gate.send(attitude_message(*values))
            else:
                status = f"not sent: invalid setpoint {values}"
            if sent:
                self.watchdog.feed()
                self.u_prev = np.asarray(u, dtype=float)
            self.steps += 1
            if math.isfinite(solve_ms):
                self.solve_ms.append(solve_ms)
            self.state_age_ms.append(age_ms)
            if math.isfinite(period_ms):
                self.periods_ms.append(period_ms)
        else:
            status = self.stage
        missed = controlling and self.clock.now_s() > deadline_abs_s
        self.missed += int(missed)
        self.last_status = status
        self.write_row(t, state, ref, yaw, wp, u, sp, out, solve_ms, age_ms, missed, period_ms,
                       sent, status)
        await self.advance(t, state)

    # reference ----------------------------------------------------------------------------
    def reference(self, t: float, state: Any) -> tuple[np.ndarray, float, int]:
        """(6,) reference, yaw (rad) and waypoint index at flight time t."""
        start = self.origin + np.asarray(self.o.mission.start.pos_ned_m)
        start_yaw = math.radians(self.o.mission.start.yaw_deg)
        assert self.mission_ref is not None
        if self.stage in ("warmup", "engage"):
            return np.concatenate([self.origin, np.zeros(3)]), self.yaw_rad, 0
        if self.stage == "climb":
            return ramp_reference(self.climb_from, start, self.cfg.flight.takeoff_speed_mps,
                                  t - self.stage_t0), start_yaw, 0
        if self.stage == "mission":
            s = self.mission_ref.sample(t - self.mission_t0)
            return s.x_ref, s.yaw_rad, s.waypoint_index
        last = len(self.o.mission.waypoints) - 1
        end_yaw = math.radians(self.o.mission.waypoints[-1].yaw_deg)
        if self.stage == "descend":
            return ramp_reference(self.descend_from, self.descend_target(),
                                  self.cfg.flight.land_speed_mps, t - self.stage_t0), end_yaw, last
        return np.full(6, math.nan), end_yaw, last

    def descend_target(self) -> np.ndarray:
        return np.array([self.descend_from[0], self.descend_from[1],
                         self.origin[2] - self.cfg.flight.land_handover_height_m])

    def horizon(self, t: float, state: Any) -> np.ndarray:
        """(N+1, 6) reference states at t + k ts_s: the controller's preview."""
        ts, n = self.tuning.ts_s, self.tuning.horizon_steps + 1
        if self.stage == "mission":
            assert self.mission_ref is not None
            return self.mission_ref.horizon(t - self.mission_t0, ts, n)
        return np.stack([self.reference(t + k * ts, state)[0] for k in range(n)])

    # safety -------------------------------------------------------------------------------
    def check_safety(self, t: float, state: Any) -> None:
        offboard_stages = ("climb", "mission", "descend")
        if self.trip is not None:
            reason, self.trip = self.trip, None
            self.event(reason)
            if self.stage in ("warmup", "engage", "climb", "mission", "descend"):
                if reason.startswith("telemetry lost"):
                    self.outcome = f"aborted: {reason}"
                    self.set_stage("lost", "abort")
                else:
                    self.outcome = f"aborted: {reason}"
                    self.enter_hold()
            return
        if self.interrupt.is_set() and self.stage not in ("hold", "px4-land", "disarm",
                                                          "yielded", "lost", "done"):
            self.interrupt.clear()
            self.outcome = "interrupted"
            self.event(f"interrupt: {self.cfg.safety.abort_action}, stop streaming")
            self.abort_to(self.cfg.safety.abort_action)
            return
        if self.interrupt.is_set() and self.stage in ("hold", "px4-land", "yielded", "lost"):
            self.interrupt.clear()
            self.event("second interrupt: leaving the vehicle as it is")
            self.outcome = (self.outcome or "interrupted") + "; left in " + mode_name(
                self.link.flight_mode)
            self.set_stage("done")
            return
        if self.stage in offboard_stages and self.offboard_confirmed and \
                self.link.flight_mode != FlightMode.OFFBOARD:
            mode = mode_name(self.link.flight_mode)
            self.link.gate.close(f"mode switched to {mode}", stop_offboard=False)
            self.link.stop_resending_without_mode_change()
            self.watchdog.pause()
            self.event(f"mode switched to {mode} by someone else: stopped commanding, yielding")
            self.outcome = f"yielded: mode switched to {mode} by another client"
            self.set_stage("yielded", "abort")
            return
        if self.stage in offboard_stages:
            rel = state.pos_ned_m - self.origin
            if not self.cfg.geofence.contains(rel):
                self.event(f"geofence: left the box at NED {rel.round(2).tolist()} m "
                           "(relative to takeoff)")
                self.outcome = "aborted: geofence breach"
                self.abort_to("hold")

    def abort_to(self, action: str) -> None:
        """Stop streaming now; then hold (and land later) or land at once."""
        self.watchdog.pause()
        if self.stage in ("preflight", "warmup", "engage") and self.link.on_ground:
            self.stop_streaming(hold=True)
            self.set_stage("disarm", "abort")
            return
        if action == "land":
            self.stop_streaming(hold=True)
            self.start_command(self.link.land())
            self.set_stage("px4-land", "land")
        else:
            self.enter_hold()

    def enter_hold(self) -> None:
        self.watchdog.pause()
        self.stop_streaming(hold=True)
        self.set_stage("hold", "hold")

    def stop_streaming(self, *, hold: bool) -> None:
        """Close the gate and end MAVSDK's re-sending (requests HOLD) without blocking the loop."""
        gate = self.link.gate
        assert gate is not None
        gate_was_open = gate.is_open
        self.start_command(self.loop.run_in_executor(
            None, lambda: gate.close(self.stage, stop_offboard=hold)))
        if gate_was_open:
            self.event("stopped streaming setpoints" + (" (HOLD requested)" if hold else ""))

    def start_command(self, aw: Any) -> None:
        async def run() -> None:
            try:
                await aw
            except LinkError as e:
                self.event(str(e))
        self.command_task = asyncio.ensure_future(run())

    # transitions --------------------------------------------------------------------------
    async def advance(self, t: float, state: Any) -> None:
        """The transitions out of the current stage at clock time `t`, s."""
        handler = self._STAGE_TRANSITIONS.get(self.stage)
        if handler is not None:
            handler(self, t, t - self.stage_t0, state)

    def _from_warmup(self, t: float, stage_t: float, state: Any) -> None:
        if stage_t >= self.cfg.flight.offboard_warmup_s:
            self.offboard_task = asyncio.ensure_future(self.link.start_offboard())
            self.set_stage("engage")

    def _from_engage(self, t: float, stage_t: float, state: Any) -> None:
        link = self.link
        task = self.offboard_task
        if task is not None and task.done() and task.exception() is not None:
            self.event(f"OFFBOARD refused: {task.exception()}")
            self.outcome = f"failed: {task.exception()}"
            self.abort_to("land")
        elif link.flight_mode == FlightMode.OFFBOARD:
            self.offboard_confirmed = True
            self.event("OFFBOARD engaged")
            self.controller.reset()
            self.disturbance = np.zeros(3)
            self.state_feed.reset()
            self.climb_from = state.pos_ned_m.copy()
            self.set_stage("climb")
        elif stage_t > 7.0:
            answer = ("no answer yet" if task is None or not task.done()
                      else "request acknowledged")
            self.outcome = f"failed: vehicle did not report OFFBOARD within 7 s ({answer})"
            self.event(self.outcome)
            self.abort_to("land")
        elif task is not None and task.done() and stage_t > 2.0 * self.offboard_attempts \
                and self.offboard_attempts < 3:
            # PX4 acks DO_SET_MODE twice (ACCEPTED, then the real result) and MAVSDK returns
            # on the first: a refusal shows only as no OFFBOARD in the heartbeat. Ask again.
            self.offboard_attempts += 1
            self.offboard_task = asyncio.ensure_future(link.start_offboard())

    def _from_climb(self, t: float, stage_t: float, state: Any) -> None:
        fc = self.cfg.flight
        # The mission starts once the vehicle is at the start and settled there, or, for a
        # controller with a steady-state offset (no integral action, in wind), once the
        # climb reference has arrived and the vehicle has stopped moving.
        start = self.origin + np.asarray(self.o.mission.start.pos_ned_m)
        offset = float(np.linalg.norm(state.pos_ned_m - start))
        climb_s = float(np.linalg.norm(start - self.climb_from)) / fc.takeoff_speed_mps
        still = stage_t > climb_s and float(np.linalg.norm(state.vel_ned_mps)) < 0.15
        if offset < fc.start_tolerance_m or still:
            self.settled_since = self.settled_since if self.settled_since is not None else t
            if t - self.settled_since >= fc.start_settle_s:
                self.mission_t0 = t
                note = "" if offset < fc.start_tolerance_m else \
                    f" (settled {offset:.2f} m from it)"
                self.event(f"mission start reached: {self.o.mission.name}{note}")
                self.set_stage("mission", "mission")
        else:
            self.settled_since = None
        if self.stage == "climb" and stage_t > fc.start_timeout_s:
            self.outcome = "aborted: mission start not reached"
            self.event(f"{self.outcome} within {fc.start_timeout_s:g} s")
            self.enter_hold()

    def _from_mission(self, t: float, stage_t: float, state: Any) -> None:
        assert self.mission_ref is not None
        if self.mission_ref.finished(t - self.mission_t0):
            self.mission_completed = True
            self.event("mission complete, descending")
            self.descend_from = self.mission_ref.sample(self.mission_ref.duration_s).x_ref[:3]
            self.set_stage("descend", "land")

    def _from_descend(self, t: float, stage_t: float, state: Any) -> None:
        link = self.link
        fc = self.cfg.flight
        target = self.descend_target()
        travel = np.linalg.norm(target - self.descend_from) / fc.land_speed_mps
        height = self.origin[2] - state.pos_ned_m[2]
        if stage_t >= travel and (height <= fc.land_handover_height_m + 0.15
                                  or stage_t >= travel + 3.0):
            self.event(f"handing over to PX4 LAND at {height:.2f} m")
            self.watchdog.pause()
            self.stop_streaming(hold=True)
            self.start_command(self._after(self.command_task, link.land()))
            self.set_stage("px4-land")

    def _from_hold(self, t: float, stage_t: float, state: Any) -> None:
        link = self.link
        if stage_t >= self.cfg.safety.hold_before_land_s and link.in_air:
            if link.flight_mode in (FlightMode.HOLD, FlightMode.OFFBOARD):
                self.event("hold time over: PX4 LAND")
                self.start_command(self._after(self.command_task, link.land()))
                self.set_stage("px4-land", "land")
            else:   # someone else flies it now
                self.event(f"vehicle in {mode_name(link.flight_mode)}: not commanding, "
                           "observing until landed")
                self.set_stage("yielded", "abort")
        elif link.on_ground and stage_t > 0.5:
            self.set_stage("disarm")

    def _from_px4_land(self, t: float, stage_t: float, state: Any) -> None:
        link = self.link
        fc = self.cfg.flight
        retry_due = stage_t > 3.0 * (self.land_attempts + 1)
        if link.on_ground:
            self.set_stage("disarm", "land" if self.phase == "land" else self.phase)
        elif (retry_due and link.flight_mode not in (FlightMode.LAND, None)
              and link.flight_mode in (FlightMode.HOLD, FlightMode.OFFBOARD)
              and self.land_attempts < 5
              and (self.command_task is None or self.command_task.done())):
            self.land_attempts += 1      # LAND was refused or lost: ask again
            self.event(f"vehicle still in {mode_name(link.flight_mode)}: PX4 LAND again")
            self.start_command(link.land())
        elif stage_t > fc.landed_timeout_s:
            self.outcome = (self.outcome or "aborted") + "; landing not confirmed"
            self.event("landing not confirmed in time")
            self.set_stage("done")

    def _from_yielded(self, t: float, stage_t: float, state: Any) -> None:
        link = self.link
        if link.on_ground and link.armed is False:
            self.set_stage("done", "done")

    def _from_lost(self, t: float, stage_t: float, state: Any) -> None:
        link = self.link
        if link.telemetry_age_s() < 0.5:
            self.event(f"link: vehicle back ({mode_name(link.flight_mode)}, "
                       f"{'in air' if link.in_air else 'on the ground'}); observing")
            self.outcome += "; vehicle returned"
            self.set_stage("yielded", "abort")
        elif link.telemetry_age_s() > self.cfg.safety.reattach_timeout_s:
            self.event("vehicle did not come back")
            self.outcome += "; vehicle not seen again"
            self.set_stage("done", "abort")

    def _from_disarm(self, t: float, stage_t: float, state: Any) -> None:
        link = self.link
        # PX4 disarms by itself after landing (COM_DISARM_LAND); ask only if it does not.
        if link.armed is False:
            self.set_stage("done", "done")
        elif stage_t > 1.0 + self.disarm_attempts and (
                self.command_task is None or self.command_task.done()):
            if self.disarm_attempts >= 5:
                self.event("disarm not confirmed")
                self.set_stage("done")
            else:
                self.disarm_attempts += 1
                self.start_command(link.disarm())

    _STAGE_TRANSITIONS: dict[str, Callable[["_Flight", float, float, Any], None]] = {
        "warmup": _from_warmup,
        "engage": _from_engage,
        "climb": _from_climb,
        "mission": _from_mission,
        "descend": _from_descend,
        "hold": _from_hold,
        "px4-land": _from_px4_land,
        "yielded": _from_yielded,
        "lost": _from_lost,
        "disarm": _from_disarm,
    }

    async def _after(self, previous: asyncio.Task | None, aw: Any) -> None:
        if previous is not None:
            try:
                await previous
            except Exception:
                pass
        await aw

    # log ----------------------------------------------------------------------------------
    def write_row(self, t, state, ref, yaw, wp, u, sp, out, solve_ms, age_ms, missed, period_ms,
                  sent, status) -> None:
        att = self.link.attitude
        dist = out.disturbance_mps2 if out is not None and out.disturbance_mps2 is not None \
            else np.full(3, math.nan)
        row = FlightLogRow(
            t_s=t, vehicle_time_s=state.vehicle_time_s, phase=self.phase,
            mode=mode_name(self.link.flight_mode),
            pos_ned_m=_tuple3(state.pos_ned_m), vel_ned_mps=_tuple3(state.vel_ned_mps),
            ref_ned_m=_tuple3(ref[:3]), ref_yaw_deg=math.degrees(yaw),
            u=_tuple3(u),
            sp_roll_deg=sp.roll_deg if sp else math.nan,
            sp_pitch_deg=sp.pitch_deg if sp else math.nan,
            sp_yaw_deg=sp.yaw_deg if sp else math.nan,
            sp_thrust_norm=sp.thrust_norm if sp else math.nan,
            solve_ms=solve_ms, iterations=out.iterations if out is not None else 0,
            status=status, fallback=bool(out.fallback) if out is not None else False,
            dist_ned_mps2=_tuple3(dist), state_age_ms=age_ms, missed_deadline=bool(missed),
            waypoint_index=wp,
            attitude_deg=(att.roll_deg, att.pitch_deg, att.yaw_deg) if att else NAN3,
            loop_period_ms=period_ms, sent=sent)
        if self.log is not None:
            self.log.write(row)
        if self.ui is not None:
            self.ui.update(self.status(t, row, state))

    def status(self, t: float, row: FlightLogRow, state: Any) -> FlightStatus:
        mref = self.mission_ref
        tail = self.solve_ms[-400:]
        return FlightStatus(
            t_s=t, phase=self.phase, stage=self.stage, mode=row.mode, armed=self.link.armed,
            link=("connected" if self.link.telemetry_age_s() < 0.5 else
                  f"silent {self.link.telemetry_age_s():.1f} s")
            + (f", {MAVSDK_LOG.warnings} MAVSDK warnings (last: {MAVSDK_LOG.last_warning})"
               if MAVSDK_LOG.warnings else ""),
            pos_ned_m=_tuple3(state.pos_ned_m - self.origin),
            vel_ned_mps=row.vel_ned_mps,
            ref_ned_m=_tuple3(np.asarray(row.ref_ned_m) - self.origin),
            sp_roll_deg=row.sp_roll_deg, sp_pitch_deg=row.sp_pitch_deg,
            sp_yaw_deg=row.sp_yaw_deg, sp_thrust_norm=row.sp_thrust_norm,
            dist_ned_mps2=row.dist_ned_mps2,
            solve_ms_p50=_percentile(tail, 50), solve_ms_p99=_percentile(tail, 99),
            rate_hz=1e3 / _percentile(self.periods_ms[-100:], 50) if self.periods_ms else math.nan,
            missed_deadlines=self.missed, state_age_ms=row.state_age_ms,
            waypoint_index=row.waypoint_index,
            waypoint_count=len(self.o.mission.waypoints),
            mission_t_s=(t - self.mission_t0) if self.stage == "mission" else (
                mref.duration_s if self.mission_completed and mref else 0.0),
            mission_duration_s=mref.duration_s if mref else math.nan,
            controller=self.o.controller, status=row.status,
            events=tuple(self.events[-5:]))

    def stats(self) -> LoopStats:
        return LoopStats(
            steps=self.steps,
            rate_hz=1e3 / _percentile(self.periods_ms, 50) if self.periods_ms else math.nan,
            rate_wall_hz=(1e3 / _percentile(self.periods_ms, 50)) / self.clock.wall_per_clock_s()
            if self.periods_ms else math.nan,
            missed_deadlines=self.missed,
            solve_ms_p50=_percentile(self.solve_ms, 50), solve_ms_p99=_percentile(self.solve_ms, 99),
            solve_ms_max=max(self.solve_ms) if self.solve_ms else math.nan,
            state_age_ms_p50=_percentile(self.state_age_ms, 50),
            state_age_ms_p99=_percentile(self.state_age_ms, 99),
            period_ms_p50=_percentile(self.periods_ms, 50),
            period_ms_p99=_percentile(self.periods_ms, 99),
            fallbacks=self.fallbacks, carried_states=self.state_feed.carried)

    def final_outcome(self) -> str:
        if self.outcome:
            return self.outcome
        if self.mission_completed and self.link.on_ground:
            return "landed"
        return "ended"

    async def shutdown(self) -> None:
        """Always: no stream left running, watchdog stopped, log closed."""
        self.watchdog.stop()
        gate = self.link.gate
        if gate is not None and gate.is_open:
            await self.loop.run_in_executor(
                None, lambda: gate.close("flight ended", stop_offboard=True))
        if self.command_task is not None and not self.command_task.done():
            try:
                await asyncio.wait_for(asyncio.shield(self.command_task), 3.0)
            except (asyncio.TimeoutError, Exception):
                pass
        self.solver.shutdown(wait=False)
        if self.log is not None:
            self.log.comment(f"outcome: {self.final_outcome()}")
            self.log.close()


def _timed_step(controller: Any, x: np.ndarray, reference: np.ndarray,
                u_prev: np.ndarray) -> tuple[Any, float]:
    """controller.step with its wall time in ms (runs on the controller thread)."""
    t0 = time.perf_counter()
    out = controller.step(x, reference, u_prev)
    return out, (time.perf_counter() - t0) * 1e3


async def fly(options: FlightOptions, *, ui: FlightUI | None = None,
              interrupt: asyncio.Event | None = None) -> FlightSummary:
    """Connect, take off, fly `options.mission`, land, disarm. Never raises for flight
    problems: the outcome is in the summary. Set `interrupt` to abort (SIGINT/SIGTERM)."""
    if options.log_path is not None:
        options = replace(options, log_path=Path(options.log_path))
        options.log_path.parent.mkdir(parents=True, exist_ok=True)
        route_mavsdk_log(options.log_path.with_suffix(".mavsdk.txt"))
    else:
        route_mavsdk_log(None)
    cfg = options.config
    link = VehicleLink(options.connect_url, autopilot_timeout_s=cfg.link.autopilot_timeout_s,
                       position_rate_hz=cfg.link.position_rate_hz)
    flight: _Flight | None = None
    try:
        await link.open()
        clock: Clock = link.vehicle_clock if options.clock == "vehicle" else WallClock()
        flight = _Flight(options, link, clock, ui, interrupt)
        link.on_event(lambda text: flight.event(text) if flight is not None else None)
        try:
            await flight.run()
        except FlightAborted as e:
            flight.outcome = str(e)
            flight.event(str(e))
        except LinkError as e:
            flight.outcome = flight.outcome or f"failed: {e}"
            flight.event(str(e))
        except asyncio.CancelledError:
            flight.outcome = "cancelled"
            raise
        finally:
            await flight.shutdown()
        outcome = flight.final_outcome()
        landed = bool(link.on_ground)
        return FlightSummary(
            outcome=outcome, landed=landed, mission_completed=flight.mission_completed,
            log_path=options.log_path, stats=flight.stats(), events=tuple(flight.events),
            hover_thrust_norm=flight.hover_thrust, duration_s=flight.now())
    except LinkError as e:
        return FlightSummary(outcome=f"failed: {e}", landed=False, mission_completed=False,
                             log_path=options.log_path, stats=None, events=(str(e),))
    finally:
        await link.close()
