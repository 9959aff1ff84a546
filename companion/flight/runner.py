"""Flying a mission in offboard mode: `await fly(FlightOptions(...))`.

The one flight loop of the project; `companion fly`, `companion demo` and `companion evaluate`
all call `fly`. It runs the stages of `stages.StageMachine`:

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

In lockstep (``FlightOptions.lockstep``, docs/companion.md#lockstep) the clock is the vehicle's
tick: a step waits for the commands it started, then the clock stamps it and waits for the next
tick's complete observation.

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

from companion.control.factory import make_controller, supervised
from companion.control.interface import reference_row_count
from companion.control.setpoint import attitude_setpoint
from companion.control.tuning import Tuning
from companion.control.velocity_bias import VelocityBiasParams
from companion.flight.config import PX4_POSITION, AppConfig
from companion.flight.flightlog import FlightLog, FlightLogRow
from companion.flight.loop_record import (FlightStatus, LoopRecord, LoopStats, log_row,
                                          tuple3)
from companion.flight.mission import Mission, MissionError, MissionReference
from companion.flight.mission_check import place_mission, prepare_mission
from companion.flight.actions import LinkActions
from companion.flight.stages import StageMachine
from companion.link.clock import Clock, TickGrid, WallClock
from companion.link.lockstep import LockstepClock
from companion.link.state_feed import StateFeed
from companion.link.vehicle import (MAVSDK_LOG, LinkError, VehicleLink, attitude_message,
                                    mode_name, position_message, route_mavsdk_log)
from companion.link.watchdog import Watchdog

IDLE_THRUST_FRACTION = 0.2
"""Warm-up setpoints on the ground: level, this fraction of hover thrust (stays on the ground)."""
LOCKSTEP_TIME_BUDGET_S = 60.0
"""In lockstep the solver's wall-time budget is lifted to this (its iteration cap remains): a
wall-time limit would make a loaded machine fly a different flight."""
COMMAND_SETTLE_WALL_S = 5.0
"""In lockstep, how long a step waits for the commands it started before stamping, wall s."""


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
    reanchor: bool = False
    """Fly a plan relative to the takeoff point instead of where it was planned (docs/missions.md)."""
    lockstep: bool = False
    """The vehicle waits for our steps (`sitl-plant --lockstep`): the flight runs on the
    lockstep clock, the same flight at any machine load (docs/companion.md#lockstep). Also set
    by the config's ``flight.lockstep``."""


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
    lockstep_timeouts: int | None = None
    """Lockstep only: the times the lockstep did not hold (the vehicle stopped waiting for a
    step, or we for the vehicle); 0 = the same flight at any machine load. None: no lockstep."""


class FlightUI(Protocol):
    def update(self, status: FlightStatus) -> None: ...
    def event(self, text: str) -> None: ...


class FlightAborted(Exception):
    pass


@dataclass(frozen=True)
class Preflight:
    """What the checks before arming found."""
    hover_thrust_norm: float
    """MPC_THR_HOVER as the vehicle reports it (or the tuning's, if it cannot be read)."""
    force_arm: bool
    """Arm past PX4's pre-arm checks: only when they failed and the user said --force."""
    origin_ned_m: np.ndarray
    """Where the vehicle stands: the mission's origin, NED, m."""
    yaw_rad: float
    mission: Mission
    """The mission as flown: speeds clamped, a plan placed at the takeoff point."""


async def preflight(link: VehicleLink, options: FlightOptions,
                    event: Callable[[str], None]) -> Preflight:
    """Telemetry complete, healthy (or ``force``), landed, disarmed, a plausible MPC_THR_HOVER.
    Raises FlightAborted saying which check refused."""
    fc = options.config.flight
    force_arm = False
    await link.wait_for_telemetry(fc.preflight_timeout_s)
    problems = link.health_problems()
    deadline = time.monotonic() + min(fc.preflight_timeout_s, 5.0)
    while problems and time.monotonic() < deadline:   # health flags arrive one by one
        await asyncio.sleep(0.05)
        problems = link.health_problems()
    if problems:
        if not options.force:
            raise FlightAborted(f"refused: vehicle not healthy ({', '.join(problems)}); "
                                "use --force to arm anyway")
        event(f"health checks failed ({', '.join(problems)}), arming anyway (--force)")
        force_arm = True
    if link.armed:
        raise FlightAborted("refused: vehicle already armed (land and disarm it first)")
    if not link.on_ground:
        raise FlightAborted(f"refused: vehicle not on the ground (landed state "
                            f"{link.landed_state.name if link.landed_state else 'unknown'})")
    try:
        hover_thrust = await link.get_param_float("MPC_THR_HOVER")
    except LinkError as e:
        hover_thrust = options.tuning.model_hover_thrust_norm
        event(f"{e}; using the tuning's hover thrust {hover_thrust:.3f}")
    if not 0.05 < hover_thrust < 0.95:
        raise FlightAborted(f"refused: MPC_THR_HOVER = {hover_thrust:g} is implausible")
    assert link.state is not None and link.attitude is not None
    return Preflight(hover_thrust, force_arm, link.state.pos_ned_m.copy(),
                     math.radians(link.attitude.yaw_deg), await _placed_mission(link, options))


GLOBAL_POSITION_WAIT_S = 3.0
"""How long preflight waits for GLOBAL_POSITION_INT to place a plan, s."""


async def _placed_mission(link: VehicleLink, options: FlightOptions) -> Mission:
    """The mission checked for this config and, for a plan, placed at the takeoff point;
    FlightAborted ("refused: ...") naming what is wrong."""
    try:
        mission = prepare_mission(options.mission, options.config)
        if mission.planned_home is None:
            return mission
        deadline = time.monotonic() + GLOBAL_POSITION_WAIT_S
        while link.global_position is None and time.monotonic() < deadline:
            await asyncio.sleep(0.05)
        if link.global_position is None:
            if options.reanchor:
                return replace(mission, notes=mission.notes + (
                    "plan re-anchored at the takeoff point (no global position to compare "
                    "with its plannedHomePosition)",))
            raise FlightAborted("refused: the vehicle reports no global position "
                                "(GLOBAL_POSITION_INT) to place the plan where it was planned; "
                                "--reanchor flies it relative to the takeoff point")
        return place_mission(mission, options.config, *link.global_position,
                             reanchor=options.reanchor)
    except MissionError as e:
        raise FlightAborted(f"refused: {e}") from None


class _Flight:
    """One flight: runs the :class:`StageMachine` on the link, one control step per tick.
    Not reusable. The stages are in stages.py, their actions on the link in actions.py, the
    checks before arming and the loop's records beside this."""

    def __init__(self, options: FlightOptions, link: VehicleLink, clock: Clock,
                 ui: FlightUI | None, interrupt: asyncio.Event | None) -> None:
        self.o = options
        self.cfg = options.config
        self.link = link
        self.clock = clock
        self.ui = ui
        self.interrupt = interrupt if interrupt is not None else asyncio.Event()
        self.tuning = options.tuning
        self.controller: Any = None
        self.handover_reported: str | None = None
        self.solver = ThreadPoolExecutor(max_workers=1, thread_name_prefix="controller")
        self.events: list[str] = []
        self.machine: StageMachine | None = None
        """Made by preflight, once the origin is known."""
        self._outcome = ""
        self.log: FlightLog | None = None
        self.t0_s = 0.0
        self.hover_thrust = math.nan
        self.force_arm = False
        self.origin = np.zeros(3)
        self.mission = options.mission
        """The mission as flown, once preflight has checked and placed it."""
        self.u_prev = np.zeros(3)
        self.disturbance = np.zeros(3)
        self.state_feed = StateFeed(
            self.tuning.mass_kg, VelocityBiasParams(self.cfg.link.velocity_bias_time_constant_s))
        self.record = LoopRecord()
        self.trip: str | None = None
        self.lockstep = isinstance(clock, LockstepClock)
        self.last_status = ""
        self.watchdog = Watchdog(
            clock.watchdog_view() if isinstance(clock, LockstepClock) else clock,
            self._watchdog_close, link.telemetry_age_s,
            setpoint_timeout_s=self.cfg.safety.setpoint_timeout_s,
            telemetry_timeout_s=self.cfg.safety.telemetry_timeout_s,
            period_wall_s=self.cfg.safety.watchdog_period_wall_s,
            on_trip=self._watchdog_tripped, wall=link.wall)
        self.loop = asyncio.get_running_loop()
        self.actions = LinkActions(link, self.watchdog, self.event, self.interrupt,
                                   self._reset_controller)

    # what the stage machine knows -------------------------------------------------------
    @property
    def stage(self) -> str:
        return self.machine.stage if self.machine is not None else "preflight"

    @property
    def phase(self) -> str:
        return self.machine.phase if self.machine is not None else "preflight"

    @property
    def outcome(self) -> str:
        return self._outcome or (self.machine.outcome if self.machine is not None else "")

    @outcome.setter
    def outcome(self, text: str) -> None:
        self._outcome = text

    @property
    def mission_completed(self) -> bool:
        return self.machine is not None and self.machine.mission_completed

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
            "clock": "lockstep" if self.lockstep else self.o.clock,
            "vehicle": f"MPC_THR_HOVER={self.hover_thrust:.4f}",
            "origin_ned_m": " ".join(f"{v:.3f}" for v in self.origin),
            **dict(self.o.comments),
        }
        self.log = FlightLog(self.o.log_path, comments)

    # the loop ---------------------------------------------------------------------------
    async def run(self) -> None:
        # Building an MPC (terminal set, solver setup) takes a while: not on the event loop.
        try:
            if self.o.controller != PX4_POSITION:
                self.controller = await self.loop.run_in_executor(
                    self.solver, make_controller, self.o.controller, self.tuning)
                self.controller = supervised(self.controller, self.o.controller, self.tuning,
                                             self.cfg.safety.limit_cycle_window_s)
        except ValueError as e:    # TuningError is a ValueError
            raise FlightAborted(f"refused: controller {self.o.controller}: {e}") from None
        await self.link.wait_for_telemetry(self.cfg.flight.preflight_timeout_s)
        self.t0_s = self.clock.now_s()
        checked = await preflight(self.link, self.o, self.event)
        self.hover_thrust, self.force_arm = checked.hover_thrust_norm, checked.force_arm
        self.origin = checked.origin_ned_m
        self.mission = checked.mission
        for note in self.mission.notes:
            self.event(f"mission: {note}")
        self.machine = StageMachine(self.mission, MissionReference(self.mission, self.origin),
                                    self.origin, self.cfg, checked.yaw_rad)
        self.open_log()
        self.watchdog.start()
        if self.interrupt.is_set():
            raise FlightAborted("interrupted: before arming")
        await self.link.arm(force=self.force_arm)   # PX4 refuses a plain arm that fails its checks
        self.event("armed")
        assert self.link.gate is not None
        self.link.gate.open()
        self.watchdog.watch()
        self.machine.start(self.now())
        grid = TickGrid(self.clock.now_s(), self.tuning.control_dt_s)
        last_wake = math.nan
        while self.machine.stage != "done":
            if self.lockstep:
                await self._settle_commands()
            await self.clock.sleep_until(grid.next_s)
            now_abs = self.clock.now_s()
            tick = grid.take(now_abs)
            period_ms = (now_abs - last_wake) * 1e3
            last_wake = now_abs
            await self.step(tick - self.t0_s, period_ms, deadline_abs_s=grid.next_s)

    async def step(self, t: float, period_ms: float, deadline_abs_s: float) -> None:
        link, machine = self.link, self.machine
        assert machine is not None
        state = link.state
        assert state is not None
        age_ms = (time.monotonic() - state.received_wall_s) * 1e3
        trip, self.trip = self.trip, None
        self.actions.execute(machine.check(self.actions.observe(t, state), trip=trip,
                                   interrupted=self.interrupt.is_set()))
        controlling = machine.controlling
        ref, yaw, wp = machine.reference(t)
        out = None
        u = np.full(3, math.nan)
        sp = None
        sent = False
        solve_ms = math.nan
        if controlling and self.o.controller == PX4_POSITION:
            target = self.origin if machine.stage in ("warmup", "engage") else ref[:3]
            sent = await link.gate.send(position_message(*map(float, target), math.degrees(yaw)))
            status = PX4_POSITION
            if sent:
                self.watchdog.feed()
            self.record.controlled(solve_ms, age_ms, period_ms)
        elif controlling:
            if machine.stage in ("warmup", "engage"):
                u = np.array([0.0, 0.0, -(1.0 - IDLE_THRUST_FRACTION) * self.tuning.weight_n])
                status = "idle"
            else:
                solve = self.loop.run_in_executor(
                    self.solver, _timed_step, self.controller,
                    self.state_feed.state(state, state.x, t, self.u_prev, self.disturbance,
                                          state.vehicle_time_s),
                    machine.horizon(t, self.tuning.ts_s, reference_row_count(self.tuning)),
                    self.u_prev)
                # The watchdog stops the stream long before this; the limit only keeps the loop
                # itself going (to hold and land) if a solve never returns.
                limit_wall_s = max(1.0, 4.0 * self.cfg.safety.setpoint_timeout_s
                                   * self.clock.wall_per_clock_s())
                try:
                    out, solve_ms = await asyncio.wait_for(asyncio.shield(solve), limit_wall_s)
                except asyncio.TimeoutError:
                    self.trip = self.trip or f"controller did not return within {limit_wall_s:.1f} s"
                    self.record.steps += 1
                    self.write_row(t, state, np.full(6, math.nan), yaw, wp, u, None, None,
                                   math.nan, age_ms, True, period_ms, False, "solve timeout")
                    return
                u = out.u
                status = out.status
                self._report_handover()
                self.record.fallbacks += int(out.fallback)
                if out.disturbance_mps2 is not None:
                    self.disturbance = out.disturbance_mps2
            sp = attitude_setpoint(u, yaw, self.tuning.mass_kg, self.hover_thrust)
            values = (sp.roll_deg, sp.pitch_deg, sp.yaw_deg, sp.thrust_norm)
            if all(math.isfinite(v) for v in values) and 0.0 <= sp.thrust_norm <= 1.0:
                sent = await link.gate.send(attitude_message(*values))
            else:
                status = f"not sent: invalid setpoint {values}"
            if sent:
                self.watchdog.feed()
                self.u_prev = np.asarray(u, dtype=float)
            self.record.controlled(solve_ms, age_ms, period_ms)
        else:
            status = machine.stage
        missed = controlling and self.clock.now_s() > deadline_abs_s
        self.record.missed += int(missed)
        self.last_status = status
        self.write_row(t, state, ref, yaw, wp, u, sp, out, solve_ms, age_ms, missed, period_ms,
                       sent, status)
        self.actions.execute(machine.advance(self.actions.observe(t, state)))

    def _report_handover(self) -> None:
        """An event the first step the supervised MPC's fallback flies."""
        handover = getattr(self.controller, "handover", None)
        if handover is not None and handover != self.handover_reported:
            self.event(handover)
        self.handover_reported = handover

    def _reset_controller(self) -> None:
        """OFFBOARD engaged: controller, disturbance estimate and state feed start anew."""
        if self.controller is not None:
            self.controller.reset()
        self.disturbance = np.zeros(3)
        self.state_feed.reset()

    # log ----------------------------------------------------------------------------------
    def write_row(self, t, state, ref, yaw, wp, u, sp, out, solve_ms, age_ms, missed, period_ms,
                  sent, status) -> None:
        row = log_row(t, state, self.phase, mode_name(self.link.flight_mode), ref, yaw, wp, u, sp,
                      out, solve_ms, age_ms, missed, period_ms, sent, status, self.link.attitude,
                      self.state_feed.velocity_bias.bias_mps)
        if self.log is not None:
            self.log.write(row)
        if self.ui is not None:
            self.ui.update(self.status(t, row, state))

    def status(self, t: float, row: FlightLogRow, state: Any) -> FlightStatus:
        m = self.machine
        mref = m.mission_ref if m is not None else None
        tail = self.record.solve_ms[-400:]
        return FlightStatus(
            t_s=t, phase=self.phase, stage=self.stage, mode=row.mode, armed=self.link.armed,
            link=("connected" if self.link.telemetry_age_s() < 0.5 else
                  f"silent {self.link.telemetry_age_s():.1f} s")
            + (f", {MAVSDK_LOG.warnings} MAVSDK warnings (last: {MAVSDK_LOG.last_warning})"
               if MAVSDK_LOG.warnings else ""),
            pos_ned_m=tuple3(state.pos_ned_m - self.origin),
            vel_ned_mps=row.vel_ned_mps,
            ref_ned_m=tuple3(np.asarray(row.ref_ned_m) - self.origin),
            sp_roll_deg=row.sp_roll_deg, sp_pitch_deg=row.sp_pitch_deg,
            sp_yaw_deg=row.sp_yaw_deg, sp_thrust_norm=row.sp_thrust_norm,
            dist_ned_mps2=row.dist_ned_mps2,
            solve_ms_p50=float(np.percentile(tail, 50)) if tail else math.nan,
            solve_ms_p99=float(np.percentile(tail, 99)) if tail else math.nan,
            rate_hz=self.record.recent_rate_hz(),
            missed_deadlines=self.record.missed, state_age_ms=row.state_age_ms,
            waypoint_index=row.waypoint_index,
            waypoint_count=len(self.mission.waypoints),
            mission_t_s=m.mission_time(t) if m is not None and m.stage == "mission" else (
                mref.duration_s if self.mission_completed and mref else 0.0),
            mission_duration_s=mref.duration_s if mref else math.nan,
            controller=self.o.controller, status=row.status,
            events=tuple(self.events[-5:]))

    async def _settle_commands(self) -> None:
        """Lockstep: the commands this step started are answered before it is stamped, so the
        vehicle handles them at this tick whatever the host's timing."""
        for task in (self.actions.offboard_task, self.actions.command_task):
            if task is not None and not task.done():
                try:
                    await asyncio.wait_for(asyncio.shield(task), COMMAND_SETTLE_WALL_S)
                except (asyncio.TimeoutError, Exception):  # its outcome is the stages' concern
                    pass

    def stats(self) -> LoopStats:
        clock = self.clock
        wall_per_clock = (clock.measured_wall_per_clock_s() if isinstance(clock, LockstepClock)
                          else clock.wall_per_clock_s())
        return self.record.stats(wall_per_clock, self.state_feed.carried)

    def lockstep_report(self) -> tuple[int, str] | None:
        """(times the lockstep did not hold, a one-line account), None without lockstep."""
        clock = self.clock
        if not isinstance(clock, LockstepClock):
            return None
        breaks = clock.vehicle_timeouts + clock.stalls + clock.free_runs + self.link.stamp_errors
        speed = 1.0 / max(clock.measured_wall_per_clock_s(), 1e-9)
        return breaks, (f"lockstep: {clock.ticks} ticks at {speed:.1f}x real time; the vehicle "
                        f"timed out waiting {clock.vehicle_timeouts} times, we stalled "
                        f"{clock.stalls}, it ran past us {clock.free_runs}, "
                        f"{self.link.stamp_errors} stamps not sent")

    @property
    def landed(self) -> bool:
        """On the ground by the landed state, or disarmed by PX4 after its LAND (PX4 SITL was
        seen disarmed with its landed state not yet ON_GROUND when the flight ended)."""
        return self.link.on_ground or (self.phase == "done" and self.link.armed is False)

    def final_outcome(self) -> str:
        if self.outcome:
            return self.outcome
        if self.mission_completed and self.landed:
            return "landed"
        return "ended"

    async def shutdown(self) -> None:
        """Always: no stream left running, watchdog stopped, log closed."""
        self.watchdog.stop()
        await self.actions.close("flight ended")
        self.solver.shutdown(wait=False)
        report = self.lockstep_report()
        if report is not None:
            self.event(report[1])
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
    lockstep = options.lockstep or cfg.flight.lockstep
    if lockstep and options.clock != "vehicle":
        return FlightSummary(outcome="refused: lockstep runs on the vehicle's clock, not "
                             f"--clock {options.clock}", landed=False, mission_completed=False,
                             log_path=options.log_path, stats=None, events=())
    if lockstep:
        options = replace(options, tuning=replace(options.tuning,
                                                  time_budget_s=LOCKSTEP_TIME_BUDGET_S))
    link = VehicleLink(options.connect_url, autopilot_timeout_s=cfg.link.autopilot_timeout_s,
                       position_rate_hz=cfg.link.position_rate_hz, lockstep=lockstep)
    flight: _Flight | None = None
    try:
        await link.open()
        clock: Clock = link.vehicle_clock if options.clock == "vehicle" else WallClock()
        if lockstep:
            await link.wait_for_lockstep(cfg.link.autopilot_timeout_s)
            assert link.lockstep_clock is not None
            clock = link.lockstep_clock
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
        landed = flight.landed
        report = flight.lockstep_report()
        return FlightSummary(
            outcome=outcome, landed=landed, mission_completed=flight.mission_completed,
            log_path=options.log_path, stats=flight.stats(), events=tuple(flight.events),
            hover_thrust_norm=flight.hover_thrust, duration_s=flight.now(),
            lockstep_timeouts=report[0] if report is not None else None)
    except LinkError as e:
        return FlightSummary(outcome=f"failed: {e}", landed=False, mission_completed=False,
                             log_path=options.log_path, stats=None, events=(str(e),))
    finally:
        await link.release_lockstep()
        await link.close()
