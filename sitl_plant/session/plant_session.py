"""``PlantSession``: the sans-I/O session that wires the parts together and runs the clock.

It owns the :class:`~sitl_plant.plant.Plant` and advances it to ``now`` before every event, so
physics, stream timers, the offboard proof-of-life and loss timeouts, failsafe and auto-disarm
all run on the same simulated clock. Its own rules:

* Malformed datagrams are counted and ignored; a handler that raises is counted per kind (message
  type and exception), never fatal.
* Messages with a target are filtered on target system/component (0 = broadcast).
* A link answers the first sender of a valid frame (``links.py``). TIMESYNC requests are answered with sim time;
  MISSION_REQUEST_LIST with an empty list (no missions, fences or rally points here).
* With ``config.lockstep`` the client's stamps decide which setpoint is flown and how far time
  may run (``lockstep.py``): ``now`` is capped there, and reaching it sends the tick's
  telemetry and marker. The wall-clock parts are the server's: it calls
  :meth:`PlantSession.lockstep_timeout` and :meth:`PlantSession.lockstep_announce`.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Callable, Iterable

from pymavlink.dialects.v20 import common as mavlink

from sitl_plant.modes import FlightMode
from sitl_plant.params import ParamStore, parameter_specs
from sitl_plant.rotation import euler_from_quat
from sitl_plant.session.battery import Battery
from sitl_plant.session.commander import SUPERVISION_PERIOD_S, Commander
from sitl_plant.session.commands import CommandHandler
from sitl_plant.session.common import (COMPONENT_ID, Address, Datagram, LogStatus,
                                           Message, SessionConfig, SessionCounters, vec)
from sitl_plant.session.failures import SensorFailures
from sitl_plant.session.links import Link, Links
from sitl_plant.session.lockstep import STAMP_NAME, Lockstep, LockstepState, ms
from sitl_plant.session.offboard import AttitudeSetpoint, OffboardTracker, parse_setpoint
from sitl_plant.session.parameters import ParameterService, ScenarioLoader, WindBuilder
from sitl_plant.session.signing import Signing
from sitl_plant.streams import ATTITUDE, LOCAL_POSITION_NED
from sitl_plant.telemetry import Snapshot

if TYPE_CHECKING:
    from sitl_plant.plant import Plant
    from sitl_plant.vehicle import VehicleParams

Handler = Callable[[Message, Link, float], None]


class PlantSession:
    """One simulated PX4 vehicle on two MAVLink links (offboard API and ground station).

    The parts, each owning its state: :attr:`links` (peers, streams, outbox, STATUSTEXT),
    :attr:`offboard` (setpoints and signs of life), :attr:`commander` (mode, arming, failsafe),
    :attr:`commands` (COMMAND_*), :attr:`param_service` (PARAM_*), :attr:`failures`,
    :attr:`battery`.
    """

    def __init__(self, plant: Plant, vehicle: VehicleParams,
                 config: SessionConfig = SessionConfig(), *,
                 scenario_names: Iterable[str] = (), scenario_loader: ScenarioLoader | None = None,
                 wind_builder: WindBuilder | None = None) -> None:
        """
        plant: a :class:`sitl_plant.plant.Plant` at rest on the ground.
        vehicle: its :class:`~sitl_plant.vehicle.VehicleParams` (parameter values).
        scenario_names: bundled scenario names, indexed by SIM_WIND_SCEN.
        scenario_loader: name -> Scenario (for SIM_WIND_SCEN).
        wind_builder: ``wind_from_params``-like callable (for SIM_WIND_*).
        """
        self.plant = plant
        self.vehicle = vehicle
        self.config = config
        names = list(scenario_names)
        self.params = ParamStore(parameter_specs(vehicle, config.instance, names))
        for name, value in config.param_overrides:
            self.params.set(name, value, force=True)
        self.system_id = int(self.params.get("MAV_SYS_ID"))
        self.counters = SessionCounters()
        self.handler_errors: dict[str, tuple[int, str]] = {}
        """Handler failures by kind ("MESSAGE: ExceptionType") -> (count, first text)."""
        self._new_handler_errors: list[str] = []

        start = plant.time_s
        self._now = start
        self._next_supervision_s = start
        self._log_batches: list[tuple[list, LogStatus]] = []
        self.signing = Signing(config.signing_key)
        self.links = Links(config, self.system_id, start, self.signing)
        statustext = self.links.statustext
        self.battery = Battery(config.battery_capacity_mah, vehicle.thrust_max_n)
        self.failures = SensorFailures()
        self.offboard = OffboardTracker(plant, config, self.counters, statustext)
        self.commander = Commander(plant, self.params, config, self.counters, self.offboard,
                                   self.failures, statustext)
        self.commands = CommandHandler(self.commander, self.failures, self.links, self.params,
                                       config, self.counters, self.snapshot)
        self.param_service = ParameterService(self.params, plant, self.links, names,
                                              scenario_loader, wind_builder)
        self.lockstep: Lockstep | None = Lockstep(start) if config.lockstep else None
        """The lockstep state (``--lockstep``), None without lockstep."""
        ps = self.param_service
        #: msg id -> (filtered on target system/component, handler)
        self._handlers: dict[int, tuple[bool, Handler]] = {
            mavlink.MAVLINK_MSG_ID_HEARTBEAT: (False, self.links.on_heartbeat),
            mavlink.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET: (True, self._on_set_attitude_target),
            mavlink.MAVLINK_MSG_ID_COMMAND_LONG: (True, self.commands.on_command_long),
            mavlink.MAVLINK_MSG_ID_COMMAND_INT: (True, self.commands.on_command_int),
            mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_READ: (True, ps.on_param_request_read),
            mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_LIST: (True, ps.on_param_request_list),
            mavlink.MAVLINK_MSG_ID_PARAM_SET: (True, ps.on_param_set),
            mavlink.MAVLINK_MSG_ID_TIMESYNC: (False, self._on_timesync),
            mavlink.MAVLINK_MSG_ID_MISSION_REQUEST_LIST: (True, self._on_mission_request_list),
            mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED:
                (True, self.offboard.on_unsupported_setpoint),
            mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT:
                (True, self.offboard.on_unsupported_setpoint),
            mavlink.MAVLINK_MSG_ID_SETUP_SIGNING: (False, self._on_setup_signing),
            mavlink.MAVLINK_MSG_ID_NAMED_VALUE_INT: (False, self._on_named_value_int),
        }

        self.plant.command_motors_off()
        ps.boot({name for name, _ in config.param_overrides})

    # ------------------------------------------------------------------ the sans-I/O interface

    def receive_datagram(self, data: bytes, link: str, addr: Address, now: float) -> None:
        """Handle one UDP datagram that arrived on ``link`` from ``addr`` at sim time ``now``.

        Whatever fell due before ``now`` (a loss timeout, a stream slot) runs first, so events
        keep their simulated order even when the timer has not fired yet.
        """
        now = self._lockstep_cap(now)
        self.handle_timer(now)
        state = self.links[link]
        self.counters.datagrams_received += 1
        decoded = state.codec.decode(data)
        self.counters.malformed += decoded.malformed
        self.counters.unknown_messages += decoded.unknown
        messages = decoded.messages
        if messages and self.signing.required(int(self.params.get("MAV_SIGN_CFG"))):
            self._observe_clock(now)
            messages = [m for m in messages if self.signing.accept(m)]
        if messages:
            state.hear(addr)
        for message in messages:
            self.counters.messages_received += 1
            self._handle_message(message, state, now)
        self.commander.supervise(now)

    def handle_timer(self, now: float) -> None:
        """Run what is due up to sim time ``now``: physics, checks, telemetry.

        Deadlines that passed since the last call are run in time order, each with the state at
        its own time, so a late call (an event loop wakes with millisecond granularity, which
        at 10x is 10 ms of flight) still streams at the configured rates. A call more than
        ``config.max_catch_up_s`` late skips the missed deadlines instead (counted in
        ``counters.late_timers``), as an overloaded PX4 would, except the offboard-loss check:
        the failsafe starts on its 10 Hz check whatever the host did.

        In lockstep ``now`` is capped at the time a stamp allowed; reaching it sends the tick
        (:meth:`_lockstep_reached`).
        """
        now = self._lockstep_cap(now)
        if now - self._earliest_deadline() > self.config.max_catch_up_s:
            self.counters.late_timers += 1
            loss = self.commander.offboard_loss_deadline_s()
            if loss is not None and self._now < loss <= now:
                self._run_deadline(loss)  # the failsafe still starts on its check, not now
            self._run_deadline(now)
            return
        while True:
            t = self._earliest_deadline()
            if t > now:
                break
            self._run_deadline(t)
        self._advance(now)
        self.commander.supervise(now)
        ls = self.lockstep
        if ls is not None and ls.state is LockstepState.RUNNING and now >= ls.limit_s:
            self._lockstep_reached(now)

    def get_timer(self) -> float:
        """Sim time at which :meth:`handle_timer` must run next (in lockstep: never past the
        time a stamp allowed; inf while waiting for a stamp)."""
        timer = self._earliest_deadline()
        loss = self.commander.offboard_loss_deadline_s()
        timer = timer if loss is None else min(timer, loss)
        ls = self.lockstep
        if ls is None or not ls.engaged:
            return timer
        if ls.holding:
            return timer if timer <= self._now else math.inf
        return min(timer, ls.limit_s)

    def datagrams_to_send(self, now: float) -> list[Datagram]:
        """(link, address, bytes) to send now; empties the outbox."""
        out = self.links.take_outbox()
        self.counters.datagrams_sent += len(out)
        return out

    def pop_log_batches(self) -> list[tuple[list, LogStatus]]:
        """Ground-truth records produced since the last call, each batch with its session state."""
        batches, self._log_batches = self._log_batches, []
        return batches

    # ------------------------------------------------------------------ state queries

    @property
    def now(self) -> float:
        """Latest sim time the session has seen."""
        return self._now

    @property
    def mode(self) -> FlightMode:
        """Current flight mode."""
        return self.commander.mode

    @property
    def armed(self) -> bool:
        return self.commander.armed

    @property
    def failsafe(self) -> bool:
        """True while a failsafe (or flight termination) is in force."""
        return self.commander.failsafe

    @property
    def failed_units(self) -> set[int]:
        """FAILURE_UNIT_* currently off (MAV_CMD_INJECT_FAILURE)."""
        return self.failures.units

    @property
    def sp_rx_t_s(self) -> float:
        """Sim time of the latest accepted setpoint (NaN before the first)."""
        return self.offboard.sp_rx_t_s

    @property
    def scenario_names(self) -> list[str]:
        """Bundled scenario names, indexed by SIM_WIND_SCEN."""
        return self.param_service.scenario_names

    @property
    def base_mode(self) -> int:
        return self.commander.base_mode

    @property
    def system_status(self) -> int:
        return self.commander.system_status

    @property
    def landed_state(self) -> int:
        return self.commander.landed_state

    def offboard_signal_ok(self, now: float) -> bool:
        """True if setpoints with thrust have been arriving at >= 2 Hz for the last second."""
        return self.offboard.signal_ok(now)

    def link_peer(self, link: str) -> Address:
        """Where ``link`` currently sends."""
        return self.links[link].peer

    def log_status(self) -> LogStatus:
        """The state logged with the ground-truth records that follow."""
        commander = self.commander
        return LogStatus(commander.mode.px4_name, commander.armed, commander.failsafe,
                         self.offboard.sp_rx_t_s, self.counters.setpoints_accepted,
                         self.counters.setpoints_rejected,
                         self.lockstep.counters.timeouts if self.lockstep else 0)

    def snapshot(self) -> Snapshot:
        """Telemetry view of the vehicle now."""
        plant = self.plant
        commander = self.commander
        state = plant.state
        q = vec(state.q_ned_frd, 4)
        target_q, target_thrust = plant.attitude_target
        _, air_vel = plant.wind_now
        voltage, remaining = self.battery.voltage_and_remaining()
        return Snapshot(
            t_s=plant.time_s,
            pos_ned_m=vec(state.pos_ned_m, 3),
            vel_ned_mps=vec(state.vel_ned_mps, 3),
            acc_ned_mps2=vec(state.acc_ned_mps2, 3),
            q_ned_frd=q,
            euler_rad=euler_from_quat(q),
            rates_frd_radps=vec(state.rates_frd_radps, 3),
            air_vel_ned_mps=vec(air_vel, 3),
            target_q_ned_frd=vec(target_q, 4),
            target_thrust_norm=float(target_thrust),
            base_mode=commander.base_mode,
            custom_mode=commander.mode.custom_mode,
            system_status=commander.system_status,
            landed_state=commander.landed_state,
            battery_voltage_v=voltage,
            battery_current_a=self.battery.current_a,
            battery_consumed_mah=self.battery.consumed_mah,
            battery_remaining_pct=remaining,
            home=self.config.home,
            prearm_ok=commander.armed or commander.prearm_failure(self._now) is None,
            gravity_mps2=self.vehicle.gravity_mps2,
            unix_time_at_boot_s=self.config.unix_time_at_boot_s,
            unhealthy_sensors=self.failures.unhealthy_bits(),
            gps_fix_type=self.failures.gps_fix_type(),
        )

    # ------------------------------------------------------------------ time

    def _earliest_deadline(self) -> float:
        """The next thing due: supervision, a stream, a parameter, or the offboard-loss check
        (PX4's commander runs it on its own 10 Hz grid, whenever our timer happens to wake)."""
        t = min(self._next_supervision_s, self.links.next_due_s(), self.param_service.next_due_s())
        loss = self.commander.offboard_loss_deadline_s()
        return t if loss is None or loss <= self._now else min(t, loss)

    def _run_deadline(self, t: float) -> None:
        self._advance(t)
        if t >= self._next_supervision_s:
            self._next_supervision_s = t + SUPERVISION_PERIOD_S
        self.commander.supervise(t)
        self.links.send_due(t, self.snapshot)
        self.param_service.send_due(t)

    def _advance(self, now: float) -> None:
        if now <= self._now:
            return
        status = self.log_status()
        plant = self.plant
        if now > plant.time_s:
            t0 = plant.time_s
            records = plant.advance(now)
            if records:
                self._log_batches.append((records, status))
            self.battery.integrate(plant.state.rotor_thrust_n, self.commander.armed,
                                   plant.time_s - t0)
        self._now = now
        self._observe_clock(now)

    def _observe_clock(self, now: float) -> None:
        """Keep the signing timestamp at the wall-clock time the simulated time stands for."""
        if self.config.unix_time_at_boot_s:
            self.signing.observe_time(self.config.unix_time_at_boot_s + now)

    # ------------------------------------------------------------------ incoming messages

    def _handle_message(self, message: Message, link: Link, now: float) -> None:
        entry = self._handlers.get(message.get_msgId())
        if entry is None:
            return
        targeted, handler = entry
        try:
            if targeted and not self._targets_us(message.target_system, message.target_component):
                return
            handler(message, link, now)
        except Exception as exc:  # a bug must not stop the vehicle; counted and kept for the log
            self._record_handler_error(message, exc)

    def _record_handler_error(self, message: Message, exc: Exception) -> None:
        self.counters.handler_errors += 1
        kind = f"{message.get_type()}: {type(exc).__name__}"
        count, text = self.handler_errors.get(kind, (0, f"{kind}: {exc}"))
        if count == 0:
            self._new_handler_errors.append(text)
        self.handler_errors[kind] = (count + 1, text)

    def pop_new_handler_errors(self) -> list[str]:
        """Texts of the handler-error kinds first seen since the last call (to log each once)."""
        new, self._new_handler_errors = self._new_handler_errors, []
        return new

    def _targets_us(self, target_system: int, target_component: int) -> bool:
        ok = (target_system in (0, self.system_id)
              and target_component in (0, COMPONENT_ID))
        if not ok:
            self.counters.wrong_target += 1
        return ok

    def _on_set_attitude_target(self, message: Message, link: Link, now: float) -> None:
        lockstep = self.lockstep
        if lockstep is None or not lockstep.engaged:
            setpoint = self.offboard.on_set_attitude_target(message, now)
            if setpoint is not None:
                self.commander.on_setpoint(setpoint)
            return
        setpoint, alive, reason = parse_setpoint(message)
        if setpoint is None:
            self.offboard.reject(reason, now)
        elif lockstep.offer(setpoint, alive):
            self._fly(setpoint, alive, now)

    def _fly(self, setpoint: AttitudeSetpoint, alive: bool, now: float) -> None:
        self.offboard.accept(setpoint, alive, now)
        self.commander.on_setpoint(setpoint)

    # ------------------------------------------------------------------ lockstep

    def _on_named_value_int(self, message: Message, link: Link, now: float) -> None:
        """A lockstep stamp (name LOCKSTEP): fly the step's setpoint, let time run to its value."""
        if self.lockstep is None or message.name != STAMP_NAME:
            return
        accepted, chosen = self.lockstep.on_stamp(int(message.time_boot_ms), int(message.value),
                                                  now, link.name, self.offboard.setpoint)
        if accepted and chosen is not None:
            self._fly(chosen[0], chosen[1], now)

    def _lockstep_cap(self, now: float) -> float:
        """``now`` as far as lockstep lets time run (the session's time while it waits)."""
        ls = self.lockstep
        if ls is None or not ls.engaged:
            return now
        return min(now, ls.limit_s if ls.state is LockstepState.RUNNING else self._now)

    def _lockstep_reached(self, now: float) -> None:
        """Time has run to the lockstep limit ``now``: send the tick's position and attitude,
        then the marker, on the stamp's link; wait for the next stamp."""
        lockstep = self.lockstep
        assert lockstep is not None
        lockstep.reached()
        link = self.links[lockstep.link or "offboard"]
        self.links.send_snapshot(link, [ATTITUDE, LOCAL_POSITION_NED], self.snapshot())
        self.links.send(link, self._marker(now))

    def lockstep_timeout(self, now: float) -> None:
        """No stamp within the wall timeout: run free (the latest setpoint is flown), say so."""
        lockstep = self.lockstep
        assert lockstep is not None
        latest = lockstep.on_timeout()
        if latest is not None:
            self._fly(latest[0], latest[1], now)
        self.links.statustext(mavlink.MAV_SEVERITY_WARNING,
                              "Lockstep: no step from the client in time, running free")

    def lockstep_announce(self, now: float) -> None:
        """While time stands still: every streamed message of this instant on both links, and
        the marker, so that clients find the vehicle and see where it stands."""
        self.links.send_all_streams(self.snapshot())
        for link in self.links:
            self.links.send(link, self._marker(now))

    def _marker(self, now: float) -> Message:
        assert self.lockstep is not None
        return mavlink.MAVLink_named_value_int_message(
            ms(now) & 0xFFFFFFFF, STAMP_NAME.encode(), self.lockstep.counters.timeouts)

    def _on_mission_request_list(self, message: Message, link: Link, now: float) -> None:
        """No missions, fences or rally points here: an empty list, so ground stations move on."""
        self.links.send(link, mavlink.MAVLink_mission_count_message(
            message.get_srcSystem(), message.get_srcComponent(), 0, message.mission_type))

    def _on_setup_signing(self, message: Message, link: Link, now: float) -> None:
        """PX4 takes SETUP_SIGNING on USB links only; these are UDP (counted, ignored)."""
        self.signing.counters.setup_signing_ignored += 1

    def _on_timesync(self, message: Message, link: Link, now: float) -> None:
        if message.tc1 == 0:  # a request: answer with our time, as PX4
            self.links.send(link, mavlink.MAVLink_timesync_message(
                int(round(self.plant.time_s * 1e9)), message.ts1))
