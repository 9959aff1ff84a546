"""What the plant obeys by design when unsigned, and so what the fuzzer never sends unsigned.

Without signing the plant obeys MAVLink as PX4 does, so the fuzzer never sends: in-range
PARAM_SETs of real names, arming, termination, mode, take-off, land, RTL or reposition commands,
SET_MESSAGE_INTERVAL of a streamed message (HEARTBEAT aside, which PX4 refuses) and
REQUEST_MESSAGE of a message the legitimate client measures (telemetry, HEARTBEAT).
"""

from __future__ import annotations

import math
import struct
from typing import Mapping

from pymavlink.dialects.v20 import common as mavlink

from sitl_plant import streams
from sitl_plant.params import INT32, ParamSpec

PLANT_SYSID = 1
PLANT_COMPID = 1

#: Commands the plant handles (session/commands.py).
HANDLED_COMMANDS = (
    mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, mavlink.MAV_CMD_NAV_TAKEOFF,
    mavlink.MAV_CMD_NAV_LAND, mavlink.MAV_CMD_DO_REPOSITION, mavlink.MAV_CMD_DO_FLIGHTTERMINATION,
    mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, mavlink.MAV_CMD_REQUEST_MESSAGE,
    mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, mavlink.MAV_CMD_GET_HOME_POSITION,
    mavlink.MAV_CMD_INJECT_FAILURE, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
    mavlink.MAV_CMD_GET_MESSAGE_INTERVAL,
)
#: Commands that change mode or flight whatever their parameters (not sent unsigned).
MODE_COMMANDS = frozenset({
    mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_CMD_NAV_TAKEOFF, mavlink.MAV_CMD_NAV_LAND,
    mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, mavlink.MAV_CMD_DO_REPOSITION,
})
#: Streamed messages the fuzzer may ask for once (REQUEST_MESSAGE / GET_HOME_POSITION).
REQUESTABLE = frozenset({streams.HOME_POSITION, streams.SYS_STATUS, streams.BATTERY_STATUS,
                         streams.GPS_RAW_INT, streams.EXTENDED_SYS_STATE,
                         mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION})
#: What the legitimate client counts as telemetry: the offboard link's streams that no fuzz
#: frame can make the plant send (TIMESYNC answers requests, so it is left out too).
TELEMETRY_IDS = frozenset(streams.DEFAULT_RATES_HZ[streams.LINK_OFFBOARD]) - REQUESTABLE - {
    streams.HEARTBEAT, streams.TIMESYNC}
#: Messages the client measures: a REQUEST_MESSAGE of one of them is not sent unsigned.
MEASURED_IDS = TELEMETRY_IDS | {streams.HEARTBEAT}


def round_or_minus1(value: float) -> int:
    """``value`` rounded to an int, -1 if it is not finite."""
    return int(round(value)) if math.isfinite(value) else -1


def f32(value: float) -> float:
    """``value`` as the nearest float32 (what a MAVLink float field carries)."""
    return struct.unpack("<f", struct.pack("<f", value))[0]


def wire_in_range(spec: ParamSpec, wire: float) -> bool:
    """Whether a PARAM_SET float carries a value within ``spec``'s declared range (its type's
    MAVLink encoding: bytewise for INT32, float32 for REAL32)."""
    if spec.param_type == INT32:
        value = struct.unpack("<i", struct.pack("<f", wire))[0]
        low, high = spec.min_value, spec.max_value
    else:
        value = f32(wire)
        if not math.isfinite(value):
            return False
        low = None if spec.min_value is None else f32(spec.min_value)
        high = None if spec.max_value is None else f32(spec.max_value)
    return (low is None or value >= low) and (high is None or value <= high)


def obeyed_by_design(message, specs: Mapping[str, ParamSpec]) -> bool:
    """True for what an unsigned plant (like PX4) obeys or answers with telemetry.

    specs: the plant's parameter specs by name."""
    msg_id = message.get_msgId()
    if msg_id in (mavlink.MAVLINK_MSG_ID_COMMAND_LONG, mavlink.MAVLINK_MSG_ID_COMMAND_INT):
        return _command_obeyed(message.command, f32(message.param1))
    if msg_id == mavlink.MAVLINK_MSG_ID_PARAM_SET:
        spec = specs.get(message.param_id)
        return spec is not None and wire_in_range(spec, message.param_value)
    return False


def _command_obeyed(command: int, p1: float) -> bool:
    if command in MODE_COMMANDS:
        return True
    if command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
        return round_or_minus1(p1) == 1
    if command == mavlink.MAV_CMD_DO_FLIGHTTERMINATION:
        return p1 > 0.5
    if command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
        return round_or_minus1(p1) in streams.STREAMABLE - {streams.HEARTBEAT}
    if command == mavlink.MAV_CMD_REQUEST_MESSAGE:
        return round_or_minus1(p1) in MEASURED_IDS
    return False
