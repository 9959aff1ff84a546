"""The stage machine of one flight: stages, the transitions between them, and the safety rules.

Pure: it sees the vehicle only through an :class:`Observation` per control step and answers with
:class:`Action` values for the runner (``runner.py``) to carry out on the link. No MAVSDK, no
clock, no I/O, so every transition can be tested by handing it observations.

    preflight → warmup → engage → climb → mission → descend → px4-land → disarm → done
                  (abort)  hold → px4-land | yielded ;  lost → yielded | done
                           px4-land → lost (link lost) ;  yielded → done (landed, silent, timeout)

``phase`` is the coarse label the log and the UI show: takeoff, mission, land, hold, abort, done.
Times are flight-clock seconds; positions NED, m.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.flight.config import AppConfig
from companion.flight.mission import (PX4_ALT_ACCEPTANCE_M, Mission, MissionReference,
                                      path_duration_s, path_reference, ramp_reference,
                                      stage_means)

CONTROLLING_STAGES = ("warmup", "engage", "climb", "mission", "descend")
"""Stages in which the companion streams setpoints."""
OFFBOARD_STAGES = ("climb", "mission", "descend")
"""Stages flown in OFFBOARD: a mode change by someone else, or the geofence, ends them."""
OFFBOARD_CONFIRM_S = 7.0
"""How long engage waits for the vehicle to report OFFBOARD, s."""
STILL_START_MAX_M = 1.0
"""A vehicle that has stopped short of the start (a steady offset in wind) starts the mission
only if it is this close, m."""


@dataclass(frozen=True)
class Observation:
    """What the vehicle looks like at one control step."""

    t_s: float
    pos_ned_m: np.ndarray
    vel_ned_mps: np.ndarray
    mode: str
    """PX4 mode name as the link reports it ("OFFBOARD", "AUTO.LOITER", "AUTO.LAND", "NONE")."""
    armed: bool | None
    on_ground: bool
    in_air: bool
    telemetry_age_s: float
    offboard_request: str = "none"
    """The last OFFBOARD request: "none", "pending", "done" or "failed: <why>"."""
    command_busy: bool = False
    """A link command (land, disarm, closing the stream) is still under way."""
    failsafe: bool = False
    """The vehicle reports a failsafe: HEARTBEAT system status CRITICAL or EMERGENCY while armed
    (PX4 sets CRITICAL while `vehicle_status.failsafe`)."""


# Actions the runner carries out, in order ----------------------------------------------------

@dataclass(frozen=True)
class Event:
    text: str


@dataclass(frozen=True)
class StartOffboard:
    """Ask for OFFBOARD (the setpoint stream is already running)."""


@dataclass(frozen=True)
class StopStreaming:
    """Close the setpoint gate; with ``hold``, also end MAVSDK's re-sending (PX4 goes to HOLD)."""
    hold: bool
    reason: str


@dataclass(frozen=True)
class Yield:
    """Someone else flies the vehicle: stop sending at once, change no mode, pause the watchdog."""
    reason: str


@dataclass(frozen=True)
class PauseWatchdog:
    pass


@dataclass(frozen=True)
class Land:
    """Command PX4 LAND; with ``after_previous``, once the command under way has finished."""
    after_previous: bool = False


@dataclass(frozen=True)
class Disarm:
    pass


@dataclass(frozen=True)
class ResetController:
    """OFFBOARD is engaged: the controller, the disturbance estimate and the state feed start anew."""


@dataclass(frozen=True)
class TakeInterrupt:
    """The interrupt request has been acted on: clear it."""


Action = Event | StartOffboard | StopStreaming | Yield | PauseWatchdog | Land | Disarm | \
    ResetController | TakeInterrupt


class StageMachine:
    """One flight's stages. ``start()`` when armed, then per control step ``check`` (safety) and
    ``advance`` (transitions); both return the actions to carry out."""

    def __init__(self, mission: Mission, mission_ref: MissionReference, origin_ned_m: np.ndarray,
                 config: AppConfig, yaw_at_arming_rad: float = 0.0) -> None:
        self.mission = mission
        self.mission_ref = mission_ref
        self.origin = np.asarray(origin_ned_m, dtype=float)
        self.yaw_at_arming_rad = yaw_at_arming_rad
        self.flight_cfg = config.flight
        self.safety_cfg = config.safety
        self.geofence = config.geofence
        self.stage = "preflight"
        self.phase = "preflight"
        self.stage_t0 = 0.0
        self.outcome = ""
        self.mission_completed = False
        self.offboard_confirmed = False
        self.mission_t0 = 0.0
        self.mission_paused_s = 0.0
        """Mission time lost waiting at gates for the vehicle to arrive, s."""
        self._gates = mission_ref.gates()
        self._next_gate = 0
        self._gate_wait_since: float | None = None
        self.climb_from = self.origin.copy()
        self.descend_from = self.origin.copy()
        self.settled_since: float | None = None
        self._climb_offsets: list[tuple[float, np.ndarray]] = []
        """(t, position - start) over the last start_settle_s of the climb."""
        self.offboard_attempts = 1
        self.land_attempts = 0
        self.disarm_attempts = 0
        self.interrupts = 0
        """Interrupt requests taken (the first of an abort the machine did not start carries
        on with it; the next leaves the vehicle as it is)."""
        self._actions: list[Action] = []

    # ------------------------------------------------------------------------------------------
    @property
    def controlling(self) -> bool:
        return self.stage in CONTROLLING_STAGES

    @property
    def start_ned_m(self) -> np.ndarray:
        return self.origin + np.asarray(self.mission.start.pos_ned_m)

    def descend_target(self) -> np.ndarray:
        """Where the descent hands over to PX4 LAND: above the last point, NED, m."""
        return np.array([self.descend_from[0], self.descend_from[1],
                         self.origin[2] - self.flight_cfg.land_handover_height_m])

    def climb_path(self) -> tuple[list[np.ndarray], list[float]]:
        """The climb as PX4 takes off: straight up to the start's height, then across to the
        start; (corners NED m, speed per leg m/s)."""
        fc = self.flight_cfg
        start = self.start_ned_m
        top = np.array([self.climb_from[0], self.climb_from[1], start[2]])
        across = self.mission.transit_speed_mps or fc.takeoff_speed_mps
        return [self.climb_from, top, start], [fc.takeoff_speed_mps, across]

    def mission_time(self, t_s: float) -> float:
        """Mission time at flight time ``t_s``: less the time waited at gates, and held at the
        next gate until the vehicle has arrived there, s."""
        mt = t_s - self.mission_t0 - self.mission_paused_s
        if self._next_gate < len(self._gates):
            mt = min(mt, self._gates[self._next_gate][0])
        return mt

    def reference(self, t_s: float) -> tuple[np.ndarray, float, int]:
        """The stage's reference at flight time ``t_s``: (6,) NED position and velocity, yaw
        (rad) and waypoint index; NaN where the companion does not fly the vehicle."""
        mission, fc = self.mission, self.flight_cfg
        if self.stage in ("warmup", "engage"):
            return np.concatenate([self.origin, np.zeros(3)]), self.yaw_at_arming_rad, 0
        if self.stage == "climb":
            return path_reference(*self.climb_path(), t_s - self.stage_t0), \
                math.radians(mission.start.yaw_deg), 0
        if self.stage == "mission":
            s = self.mission_ref.sample(self.mission_time(t_s))
            return s.x_ref, s.yaw_rad, s.waypoint_index
        last = len(mission.waypoints) - 1
        end_yaw = math.radians(mission.waypoints[-1].yaw_deg)
        if self.stage == "descend":
            return ramp_reference(self.descend_from, self.descend_target(), fc.land_speed_mps,
                                  t_s - self.stage_t0), end_yaw, last
        return np.full(6, math.nan), end_yaw, last

    def horizon(self, t_s: float, ts_s: float, rows: int) -> np.ndarray:
        """(rows, 6) reference states at ``t_s + k ts_s``: the controller's preview."""
        if self.stage == "mission":
            mt = self.mission_time(t_s)
            waiting = (self._next_gate < len(self._gates)
                       and t_s - self.mission_t0 - self.mission_paused_s >= mt)
            if not waiting:
                return self.mission_ref.horizon(mt, ts_s, rows)
            # the reference waits at the gate for the vehicle: so does its preview
            return stage_means(lambda times: self.mission_ref.states(np.minimum(times, mt)),
                               mt, ts_s, rows)
        return np.stack([self.reference(t_s + k * ts_s)[0] for k in range(rows)])

    def set_stage(self, stage: str, phase: str | None, t_s: float) -> None:
        self.stage = stage
        if phase is not None:
            self.phase = phase
        self.stage_t0 = t_s

    def start(self, t_s: float) -> None:
        """The vehicle is armed and the gate open: warm the stream up."""
        self.set_stage("warmup", "takeoff", t_s)

    def _emit(self, *actions: Action) -> None:
        self._actions.extend(actions)

    def _flush(self) -> list[Action]:
        actions, self._actions = self._actions, []
        return actions

    # safety -----------------------------------------------------------------------------------
    def check(self, obs: Observation, *, trip: str | None = None,
              interrupted: bool = False) -> list[Action]:
        """Safety rules, before the step: a watchdog ``trip``, an interrupt request, a mode change
        by someone else, the geofence."""
        t = obs.t_s
        if trip is not None:
            self._emit(Event(trip))
            if self.controlling:
                self.outcome = f"aborted: {trip}"
                if trip.startswith("telemetry lost"):
                    self.set_stage("lost", "abort", t)
                else:
                    self._enter_hold(t)
        elif interrupted and self.stage not in ("hold", "px4-land", "disarm", "yielded", "lost",
                                                "done"):
            self.outcome = "interrupted"
            self.interrupts += 1
            self._emit(TakeInterrupt(),
                       Event(f"interrupt: {self.safety_cfg.abort_action}, stop streaming"))
            self._abort_to(self.safety_cfg.abort_action, obs)
        elif interrupted and self.stage in ("hold", "px4-land") and self.interrupts == 0:
            self.interrupts += 1   # the abort was started by something else: go on with it
            self._emit(TakeInterrupt(), Event(f"interrupt: already aborting ({self.stage}), "
                                              "carrying on; interrupt again to leave the "
                                              "vehicle as it is"))
        elif interrupted and self.stage in ("hold", "px4-land"):
            self.outcome = (self.outcome or "interrupted") + "; left in " + obs.mode
            self._emit(TakeInterrupt(), Event("second interrupt: leaving the vehicle as it is"))
            self.set_stage("done", None, t)
        elif interrupted and self.stage in ("yielded", "lost"):
            # Not commanding it anyway: end at once, saying who has the vehicle.
            self.interrupts += 1
            self.outcome = (self.outcome or "interrupted") + f"; interrupted, left in {obs.mode}"
            self._emit(TakeInterrupt(), Event(f"interrupt: not commanding the vehicle "
                                              f"({self.stage}); ending, vehicle in {obs.mode}"))
            self.set_stage("done", None, t)
        elif self.stage in OFFBOARD_STAGES and self.offboard_confirmed and obs.mode != "OFFBOARD":
            if obs.failsafe:
                self._emit(Yield(f"vehicle failsafe: {obs.mode}"),
                           Event(f"vehicle failsafe: PX4 switched to {obs.mode} (system status "
                                 "critical): stopped commanding, yielding to PX4"))
                self.outcome = f"yielded: vehicle failsafe, PX4 switched to {obs.mode}"
            else:
                self._emit(Yield(f"mode switched to {obs.mode}"),
                           Event(f"mode switched to {obs.mode} by someone else: stopped "
                                 "commanding, yielding"))
                self.outcome = f"yielded: mode switched to {obs.mode} by another client"
            self.set_stage("yielded", "abort", t)
        elif self.stage in ("climb", "mission") and obs.armed is False:
            # PX4 disarms by itself a vehicle still on the ground COM_DISARM_PRFLT after arming
            # (a climb that never lifted off), and on a kill switch or a failure
            self._emit(PauseWatchdog(), StopStreaming(hold=False, reason="vehicle disarmed"),
                       Event(f"vehicle disarmed by PX4 during the {self.stage} "
                             f"({'on the ground' if obs.on_ground else 'in the air'}): "
                             "stopped streaming"))
            self.outcome = f"aborted: vehicle disarmed during the {self.stage}"
            self.set_stage("done", "abort", t)
        elif self.stage in OFFBOARD_STAGES:
            rel = np.asarray(obs.pos_ned_m) - self.origin
            fence = "box" if not self.geofence.contains(rel) else \
                "plan's fence" if not self.mission.fence.contains((rel[0], rel[1])) else None
            if fence is not None:
                self._emit(Event(f"geofence: left the {fence} at NED {rel.round(2).tolist()} m "
                                 "(relative to takeoff)"))
                self.outcome = "aborted: geofence breach"
                self._abort_to("hold", obs)
        return self._flush()

    def _abort_to(self, action: str, obs: Observation) -> None:
        """Stop streaming now; then hold (and land later) or land at once."""
        if self.stage in ("preflight", "warmup", "engage") and obs.on_ground:
            self._emit(PauseWatchdog(), StopStreaming(hold=True, reason=self.stage))
            self.set_stage("disarm", "abort", obs.t_s)
        elif action == "land":
            self._emit(PauseWatchdog(), StopStreaming(hold=True, reason=self.stage), Land())
            self.set_stage("px4-land", "land", obs.t_s)
        else:
            self._enter_hold(obs.t_s)

    def _enter_hold(self, t_s: float) -> None:
        self._emit(PauseWatchdog(), StopStreaming(hold=True, reason=self.stage))
        self.set_stage("hold", "hold", t_s)

    # transitions ------------------------------------------------------------------------------
    def advance(self, obs: Observation) -> list[Action]:
        """The transitions out of the current stage, after the step."""
        handler = _TRANSITIONS.get(self.stage)
        if handler is not None:
            handler(self, obs, obs.t_s - self.stage_t0)
        return self._flush()

    def _from_warmup(self, obs: Observation, stage_t: float) -> None:
        if stage_t >= self.flight_cfg.offboard_warmup_s:
            self._emit(StartOffboard())
            self.set_stage("engage", None, obs.t_s)

    def _from_engage(self, obs: Observation, stage_t: float) -> None:
        request = obs.offboard_request
        if request.startswith("failed"):
            why = request.partition(": ")[2]
            self._emit(Event(f"OFFBOARD refused: {why}"))
            self.outcome = f"failed: {why}"
            self._abort_to("land", obs)
        elif obs.mode == "OFFBOARD":
            self.offboard_confirmed = True
            self._emit(Event("OFFBOARD engaged"), ResetController())
            self.climb_from = np.asarray(obs.pos_ned_m, dtype=float).copy()
            self.set_stage("climb", None, obs.t_s)
        elif stage_t > OFFBOARD_CONFIRM_S:
            answer = "request acknowledged" if request == "done" else "no answer yet"
            self.outcome = (f"failed: vehicle did not report OFFBOARD within "
                            f"{OFFBOARD_CONFIRM_S:g} s ({answer})")
            self._emit(Event(self.outcome))
            self._abort_to("land", obs)
        elif request == "done" and stage_t > 2.0 * self.offboard_attempts \
                and self.offboard_attempts < 3:
            # PX4 acks DO_SET_MODE twice (ACCEPTED, then the real result) and MAVSDK returns
            # on the first: a refusal shows only as no OFFBOARD in the heartbeat. Ask again.
            self.offboard_attempts += 1
            self._emit(StartOffboard())

    def _from_climb(self, obs: Observation, stage_t: float) -> None:
        fc = self.flight_cfg
        t = obs.t_s
        # The mission starts once the vehicle is at the start and settled there, or, for a
        # controller with a steady-state offset (no integral action, in wind), once the
        # climb reference has arrived and the vehicle has stopped moving.
        start = self.start_ned_m
        offset = float(np.linalg.norm(np.asarray(obs.pos_ned_m) - start))
        climb_s = path_duration_s(*self.climb_path())
        still = (stage_t > climb_s and float(np.linalg.norm(obs.vel_ned_mps)) < 0.15
                 and offset < STILL_START_MAX_M)
        # In turbulence no sample may stay within the tolerance for a whole second: the
        # vehicle is there once its position averaged over the settle time is.
        self._climb_offsets.append((t, np.asarray(obs.pos_ned_m) - start))
        while self._climb_offsets[0][0] < t - fc.start_settle_s:
            self._climb_offsets.pop(0)
        window = t - self._climb_offsets[0][0] >= fc.start_settle_s - 1e-9
        mean_offset = float(np.linalg.norm(np.mean([o for _, o in self._climb_offsets], axis=0)))
        on_average = stage_t > climb_s and window and mean_offset < fc.start_tolerance_m
        if offset < fc.start_tolerance_m or still or on_average:
            self.settled_since = self.settled_since if self.settled_since is not None else t
            if t - self.settled_since >= fc.start_settle_s or on_average:
                self.mission_t0 = t
                note = "" if offset < fc.start_tolerance_m else \
                    f" ({offset:.2f} m from it; {mean_offset:.2f} m on average over " \
                    f"{fc.start_settle_s:g} s)"
                self._emit(Event(f"mission start reached: {self.mission.name}{note}"))
                self.set_stage("mission", "mission", t)
        else:
            self.settled_since = None
        if self.stage == "climb" and stage_t > climb_s + fc.start_timeout_s:
            self.outcome = "aborted: mission start not reached"
            self._emit(Event(f"{self.outcome} within {fc.start_timeout_s:g} s of the climb's "
                             f"{climb_s:.1f} s"))
            self._enter_hold(t)

    def _arrived(self, obs: Observation, index: int) -> bool:
        """Within waypoint ``index``'s acceptance radius and PX4's vertical acceptance."""
        wp = self.mission.waypoints[index]
        offset = np.asarray(obs.pos_ned_m) - self.origin - np.asarray(wp.pos_ned_m)
        return (math.hypot(offset[0], offset[1]) <= wp.acceptance_m
                and abs(offset[2]) <= PX4_ALT_ACCEPTANCE_M)

    def _pass_gates(self, obs: Observation) -> None:
        """Open the gates the reference has reached once the vehicle is there; time waited
        at a gate is taken out of mission time."""
        t = obs.t_s
        raw = t - self.mission_t0 - self.mission_paused_s
        while self._next_gate < len(self._gates) and raw >= self._gates[self._next_gate][0]:
            gate_t, index = self._gates[self._next_gate]
            if not self._arrived(obs, index):
                if self._gate_wait_since is None:
                    self._gate_wait_since = t
                    self._emit(Event(f"waiting for the vehicle at {self.mission.label(index)}"))
                elif t - self._gate_wait_since > self.flight_cfg.start_timeout_s:
                    self.outcome = f"aborted: {self.mission.label(index)} not reached"
                    self._emit(Event(f"{self.outcome} within "
                                     f"{self.flight_cfg.start_timeout_s:g} s"))
                    self._enter_hold(t)
                return
            if self._gate_wait_since is not None:
                self._emit(Event(f"{self.mission.label(index)} reached after waiting "
                                 f"{t - self._gate_wait_since:.1f} s"))
                self.mission_paused_s += raw - gate_t
                raw = gate_t
                self._gate_wait_since = None
            self._next_gate += 1

    def _from_mission(self, obs: Observation, stage_t: float) -> None:
        self._pass_gates(obs)
        if self.stage == "mission" and self._next_gate == len(self._gates) \
                and self.mission_ref.finished(self.mission_time(obs.t_s)):
            self.mission_completed = True
            self._emit(Event("mission complete, descending"))
            self.descend_from = self.mission_ref.sample(self.mission_ref.duration_s).x_ref[:3]
            self.set_stage("descend", "land", obs.t_s)

    def _from_descend(self, obs: Observation, stage_t: float) -> None:
        fc = self.flight_cfg
        travel = np.linalg.norm(self.descend_target() - self.descend_from) / fc.land_speed_mps
        height = self.origin[2] - obs.pos_ned_m[2]
        if stage_t >= travel and (height <= fc.land_handover_height_m + 0.15
                                  or stage_t >= travel + 3.0):
            self._emit(Event(f"handing over to PX4 LAND at {height:.2f} m"), PauseWatchdog(),
                       StopStreaming(hold=True, reason=self.stage), Land(after_previous=True))
            self.set_stage("px4-land", None, obs.t_s)

    def _from_hold(self, obs: Observation, stage_t: float) -> None:
        if stage_t >= self.safety_cfg.hold_before_land_s and obs.in_air:
            if obs.mode in ("AUTO.LOITER", "OFFBOARD"):
                self._emit(Event("hold time over: PX4 LAND"), Land(after_previous=True))
                self.set_stage("px4-land", "land", obs.t_s)
            else:   # someone else flies it now
                self._emit(Event(f"vehicle in {obs.mode}: not commanding, observing until landed"))
                self.set_stage("yielded", "abort", obs.t_s)
        elif obs.on_ground and stage_t > 0.5:
            self.set_stage("disarm", None, obs.t_s)

    def _landed(self, obs: Observation) -> bool:
        """Landed by any sign the link gives: the landed state, PX4 having disarmed, or resting
        at the takeoff height."""
        height = self.origin[2] - float(obs.pos_ned_m[2])
        resting = height < 0.15 and float(np.linalg.norm(obs.vel_ned_mps)) < 0.2
        return obs.on_ground or obs.armed is False or resting

    def _from_px4_land(self, obs: Observation, stage_t: float) -> None:
        retry_due = stage_t > 3.0 * (self.land_attempts + 1)
        if obs.telemetry_age_s > self.safety_cfg.telemetry_timeout_s:
            self.outcome = (self.outcome or "landing") + "; link lost while landing"
            self._emit(Event(f"telemetry lost while landing ({obs.telemetry_age_s:.1f} s "
                             "silent): waiting for the vehicle"))
            self.set_stage("lost", "abort", obs.t_s)
        elif self._landed(obs):
            self.set_stage("disarm", "land" if self.phase == "land" else self.phase, obs.t_s)
        elif (retry_due and obs.mode in ("AUTO.LOITER", "OFFBOARD") and obs.armed is not False
              and self.land_attempts < 5 and not obs.command_busy):
            self.land_attempts += 1      # LAND was refused or lost: ask again
            self._emit(Event(f"vehicle still in {obs.mode}: PX4 LAND again"), Land())
        elif stage_t > self.flight_cfg.landed_timeout_s:
            self.outcome = (self.outcome or "aborted") + "; landing not confirmed"
            self._emit(Event("landing not confirmed in time"))
            self.set_stage("done", None, obs.t_s)

    def _from_yielded(self, obs: Observation, stage_t: float) -> None:
        if obs.on_ground and obs.armed is False:
            self.set_stage("done", "done", obs.t_s)
        elif obs.telemetry_age_s > self.safety_cfg.reattach_timeout_s:
            self.outcome = (self.outcome or "yielded") + "; vehicle not seen again"
            self._emit(Event("vehicle silent while yielded: ending"))
            self.set_stage("done", "abort", obs.t_s)
        elif stage_t > self.safety_cfg.yielded_timeout_s:
            self.outcome = (self.outcome or "yielded") + (
                f"; not landed {self.safety_cfg.yielded_timeout_s:g} s after yielding "
                f"(left in {obs.mode} to whoever flies it)")
            self._emit(Event("yielded for too long: ending, the vehicle is someone else's"))
            self.set_stage("done", "abort", obs.t_s)

    def _from_lost(self, obs: Observation, stage_t: float) -> None:
        if obs.telemetry_age_s < 0.5:
            self._emit(Event(f"link: vehicle back ({obs.mode}, "
                             f"{'in air' if obs.in_air else 'on the ground'}); observing"))
            self.outcome += "; vehicle returned"
            self.set_stage("yielded", "abort", obs.t_s)
        elif obs.telemetry_age_s > self.safety_cfg.reattach_timeout_s:
            self._emit(Event("vehicle did not come back"))
            self.outcome += "; vehicle not seen again"
            self.set_stage("done", "abort", obs.t_s)

    def _from_disarm(self, obs: Observation, stage_t: float) -> None:
        # PX4 disarms by itself after landing (COM_DISARM_LAND); ask only if it does not.
        if obs.armed is False:
            self.set_stage("done", "done", obs.t_s)
        elif stage_t > 1.0 + self.disarm_attempts and not obs.command_busy:
            if self.disarm_attempts >= 5 and obs.mode == "AUTO.LAND" \
                    and stage_t <= self.flight_cfg.landed_timeout_s:
                pass  # PX4 refuses while its land detector disagrees; LAND disarms by itself
            elif self.disarm_attempts >= 5:
                self._emit(Event("disarm not confirmed"))
                self.set_stage("done", None, obs.t_s)
            else:
                self.disarm_attempts += 1
                self._emit(Disarm())


_TRANSITIONS = {
    "warmup": StageMachine._from_warmup,
    "engage": StageMachine._from_engage,
    "climb": StageMachine._from_climb,
    "mission": StageMachine._from_mission,
    "descend": StageMachine._from_descend,
    "hold": StageMachine._from_hold,
    "px4-land": StageMachine._from_px4_land,
    "yielded": StageMachine._from_yielded,
    "lost": StageMachine._from_lost,
    "disarm": StageMachine._from_disarm,
}
