"""COMMAND_LONG / COMMAND_INT: decoding, dispatch to the commander and the links, COMMAND_ACK.

* Every command is answered with COMMAND_ACK to the sender, whatever its parameters (NaN, inf,
  huge): DO_SET_MODE twice (ACCEPTED on receipt, as PX4's receiver does, then the commander's
  result); an unknown command is UNSUPPORTED; a handler that fails answers FAILED (and the
  failure is counted by the session).
* SET_MESSAGE_INTERVAL as PX4's receiver: FAILED for HEARTBEAT, for a message the plant cannot
  stream and for non-zero param3/4/7; a NaN interval means the default. GET_MESSAGE_INTERVAL
  takes the id modulo 2^16 (PX4 stores it in a uint16) and always answers.
* A result's text goes out as STATUSTEXT: INFO when accepted, CRITICAL otherwise.
* COMMAND_INT carries lat/lon as degE7 in x/y; GLOBAL_RELATIVE_ALT frames make z relative to home.
* Manual-input modes (no RC here) are TEMPORARILY_REJECTED; only PX4 custom modes are accepted.
"""

from __future__ import annotations

import math
from typing import Callable

from pymavlink.dialects.v20 import common as mavlink

from sitl_plant import streams, telemetry
from sitl_plant.modes import MANUAL_INPUT_MAIN_MODES, FlightMode, mode_from_request, requested_mode_name
from sitl_plant.params import ParamStore
from sitl_plant.session.commander import Commander
from sitl_plant.session.common import (ACK_ACCEPTED, ACK_DENIED, ACK_FAILED,
                                           ACK_TEMPORARILY_REJECTED, ACK_UNSUPPORTED, Result,
                                           Message, SessionConfig, SessionCounters)
from sitl_plant.session.common import round_param as _round
from sitl_plant.session.failures import SensorFailures
from sitl_plant.session.links import Link, Links
from sitl_plant.telemetry import Snapshot

FORCE_MAGIC = 21196  # ARM_DISARM param2 that forces arming/disarming, as PX4


class CommandHandler:
    """Turns COMMAND_LONG / COMMAND_INT (already addressed to us) into actions and ACKs."""

    def __init__(self, commander: Commander, failures: SensorFailures, links: Links,
                 params: ParamStore, config: SessionConfig, counters: SessionCounters,
                 snapshot: Callable[[], Snapshot]) -> None:
        self._commander = commander
        self._failures = failures
        self._links = links
        self._params = params
        self._config = config
        self._counters = counters
        self._snapshot = snapshot

    def on_command_long(self, message: Message, link: Link, now: float) -> None:
        """COMMAND_LONG: params 1-7 as sent, altitudes AMSL."""
        params = (message.param1, message.param2, message.param3, message.param4,
                  message.param5, message.param6, message.param7)
        self._command(message, message.command, params, link, now, relative_alt=False)

    def on_command_int(self, message: Message, link: Link, now: float) -> None:
        """COMMAND_INT: x/y in degE7 become degrees; the frame says whether z is relative."""
        relative = message.frame in (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                                     mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
        params = (message.param1, message.param2, message.param3, message.param4,
                  message.x * 1e-7, message.y * 1e-7, message.z)
        self._command(message, message.command, params, link, now, relative_alt=relative)

    def _command(self, message: Message, command: int, p: tuple, link: Link, now: float, *,
                 relative_alt: bool) -> None:
        self._counters.commands += 1
        sender = (message.get_srcSystem(), message.get_srcComponent())
        try:
            result, text = self._dispatch(command, p, link, sender, now, relative_alt)
        except Exception:
            self._ack(link, sender, command, ACK_FAILED)
            raise
        self._ack(link, sender, command, result)
        if text:
            severity = (mavlink.MAV_SEVERITY_INFO if result == ACK_ACCEPTED
                        else mavlink.MAV_SEVERITY_CRITICAL)
            self._links.statustext(severity, text)

    def _dispatch(self, command: int, p: tuple, link: Link, sender: tuple[int, int], now: float,
                  relative_alt: bool) -> Result:
        """Carry out one command; its (MAV_RESULT, STATUSTEXT or None)."""
        commander = self._commander
        if command == mavlink.MAV_CMD_DO_SET_MODE:
            # PX4's receiver acks on receipt; the commander then acks with the result.
            self._ack(link, sender, command, ACK_ACCEPTED)
            result, text = self._do_set_mode(p, now)
        elif command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            forced = _round(p[1]) == FORCE_MAGIC
            if _round(p[0]) == 1:
                result, text = commander.arm(now, forced)
            else:
                result, text = commander.disarm(now, forced)
        elif command == mavlink.MAV_CMD_NAV_TAKEOFF:
            result, text = commander.takeoff(p[6], relative_alt, now)
        elif command == mavlink.MAV_CMD_NAV_LAND:
            result, text = commander.request_mode(FlightMode.AUTO_LAND, now)
        elif command == mavlink.MAV_CMD_DO_REPOSITION:
            result, text = commander.reposition(p[4], p[5], p[6], relative_alt, now)
        elif command == mavlink.MAV_CMD_DO_FLIGHTTERMINATION:
            result, text = commander.terminate(now) if p[0] > 0.5 else (ACK_ACCEPTED, None)
        elif command == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            result, text = commander.request_mode(FlightMode.AUTO_RTL, now)
        elif command == mavlink.MAV_CMD_REQUEST_MESSAGE:
            result, text = self._request_message(_round(p[0]), link), None
        elif command == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            result, text = self._request_message(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, link), None
        elif command == mavlink.MAV_CMD_GET_HOME_POSITION:
            result, text = self._request_message(streams.HOME_POSITION, link), None
        elif command == mavlink.MAV_CMD_INJECT_FAILURE:
            result, text = self._failures.inject(
                _round(p[0]), _round(p[1]), _round(p[2]),
                enabled=int(self._params.get("SYS_FAILURE_EN")) == 1)
        elif command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            result, text = self._set_message_interval(p, link, now), None
        elif command == mavlink.MAV_CMD_GET_MESSAGE_INTERVAL:
            if math.isfinite(p[0]):
                self._send_message_interval(_round(p[0]) & 0xFFFF, link)
            else:  # as PX4 SITL answers a NaN id (measured): id 0, interval 0
                self._links.send(link, mavlink.MAVLink_message_interval_message(0, 0))
            result, text = ACK_ACCEPTED, None
        else:
            result, text = ACK_UNSUPPORTED, None
        return result, text

    @staticmethod
    def _set_message_interval(p: tuple, link: Link, now: float) -> int:
        msg_id = _round(p[0])
        unsupported_params = any(math.isfinite(v) and _round(v) != 0 for v in (p[2], p[3], p[6]))
        if msg_id == streams.HEARTBEAT or unsupported_params:
            return ACK_FAILED
        interval_us = p[1] if math.isfinite(p[1]) else 0.0
        return ACK_ACCEPTED if link.schedule.set_interval(msg_id, interval_us, now) else ACK_FAILED

    def _ack(self, link: Link, sender: tuple[int, int], command: int, result: int) -> None:
        self._links.send(link, mavlink.MAVLink_command_ack_message(command, result, 0, 0, *sender))

    def _do_set_mode(self, p: tuple, now: float) -> Result:
        base_mode, main_mode, sub_mode = _round(p[0]), _round(p[1]), _round(p[2])
        if not base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return ACK_DENIED, "Mode change denied: only PX4 custom modes are supported"
        mode = mode_from_request(main_mode, sub_mode)
        name = requested_mode_name(main_mode, sub_mode)
        if main_mode in MANUAL_INPUT_MAIN_MODES:
            return ACK_TEMPORARILY_REJECTED, f"Switching to {name} is currently not possible: no RC"
        if mode is None:
            return ACK_DENIED, f"Switching to {name} is not supported by this plant"
        return self._commander.request_mode(mode, now)

    def _request_message(self, msg_id: int, link: Link) -> int:
        if msg_id == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            self._links.send(link, self._autopilot_version())
        elif msg_id in telemetry.BUILDERS:
            self._links.send(link, telemetry.BUILDERS[msg_id](self._snapshot()))
        else:
            return ACK_DENIED
        return ACK_ACCEPTED

    def _send_message_interval(self, msg_id: int, link: Link) -> None:
        """MESSAGE_INTERVAL for ``msg_id`` (0..65535) on ``link``: µs, 0 if not streamed (PX4)."""
        interval = link.schedule.interval_s(msg_id)
        interval_us = 0 if interval is None else int(round(interval * 1e6))
        self._links.send(link, mavlink.MAVLink_message_interval_message(msg_id, interval_us))

    def _autopilot_version(self) -> Message:
        capabilities = (mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                        | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                        | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
                        | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                        | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2)
        flight_sw = (1 << 24) | (15 << 16) | (0 << 8) | 0  # reported as PX4 1.15.0 (dev)
        uid = 0x53494D504C414E00 | (self._config.instance & 0xFF)  # "SIMPLAN" + instance
        return mavlink.MAVLink_autopilot_version_message(
            capabilities, flight_sw, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, uid, [0] * 18)
