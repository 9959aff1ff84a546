"""The "obey-me" datagrams of signing mode: frames that would change the vehicle if obeyed,
unsigned, signed with a wrong key, or replayed / forged with the right key's old signatures."""

from __future__ import annotations

import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from sitl_plant import streams
from sitl_plant.fuzz.draws import Draws
from sitl_plant.fuzz.obeyed import PLANT_SYSID
from sitl_plant.params import encode_wire_value

FORCE_MAGIC = 21196
"""ARM_DISARM param2 that forces arming past the checks."""
OBEY_ME_WAYS = ("unsigned", "wrong-key", "replay", "stale-stream", "forged-future",
                "forged-random", "flag-no-block")
_TICKS_PER_S = 100_000  # signing timestamps count 10 µs


@dataclass(frozen=True)
class SigningAttack:
    """What the fuzzer knows to forge and replay signed frames (signing mode).

    A recorder of the legitimate client's traffic holds frames signed with the right key and
    timestamps older than what the plant has seen on that stream; the fuzzer builds such frames
    (it never signs with a fresh timestamp of the right key)."""

    key: bytes
    """The plant's 32-byte secret key."""
    link_id: int
    """The legitimate offboard client's signing link id."""
    system: int
    component: int
    first_stamp: int
    """The legitimate client's first signing timestamp (10 µs since 2015); recorded frames are
    older."""


def obey_me_message(d: Draws):
    """A message that would change the vehicle (or starve telemetry) if obeyed."""
    target = system, component = PLANT_SYSID, d.pick((1, 0))
    what = int(d.rng.integers(9))
    if what == 0:
        return d.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, [1, FORCE_MAGIC], target=target)
    if what == 1:
        return d.command(mavlink.MAV_CMD_DO_FLIGHTTERMINATION, [1], target=target)
    if what == 2:
        main, sub = d.pick(((4, 3), (4, 6), (6, 0)))  # AUTO.LOITER, AUTO.LAND, OFFBOARD
        return d.command(mavlink.MAV_CMD_DO_SET_MODE,
                         [mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub], target=target)
    if what == 3:
        return d.command(mavlink.MAV_CMD_NAV_TAKEOFF,
                         [0, 0, 0, math.nan, math.nan, math.nan, 498.0], target=target)
    if what == 4:
        return d.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                         [float(streams.ATTITUDE), -1.0], target=target)
    if what == 5:
        return d.command(d.pick((mavlink.MAV_CMD_NAV_LAND, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH)),
                         [], target=target)
    name, value = d.pick((("MPC_THR_HOVER", 0.3), ("COM_OF_LOSS_T", 5.0), ("MAV_SIGN_CFG", 0),
                          ("SIM_WIND_SPD", 12.0), ("COM_OBL_RC_ACT", 6)))
    spec = d.specs[name]
    return mavlink.MAVLink_param_set_message(system, component, name.encode(),
                                             encode_wire_value(spec.param_type, value),
                                             spec.param_type)


def obey_me(d: Draws, attack: SigningAttack) -> bytes:
    """One obey-me frame, in one of OBEY_ME_WAYS of getting past (or failing) the signature."""
    message = obey_me_message(d)
    legit = (attack.system, attack.component)
    source = legit if d.chance(0.5) else None
    how = d.pick(OBEY_ME_WAYS)
    if how == "unsigned":
        return d.pack(message, source=source)
    if how == "wrong-key":
        return signed(d, message, d.rng.bytes(32), int(d.rng.integers(256)),
                      attack.first_stamp + int(d.rng.integers(0, 10**9)), source)
    recorded = attack.first_stamp - int(d.rng.integers(1, 600 * _TICKS_PER_S))
    if how == "replay":  # the legitimate stream, a timestamp it has already passed
        return signed(d, message, attack.key, attack.link_id, recorded, legit)
    if how == "stale-stream":  # a new stream more than a minute old
        link_id = (attack.link_id + int(d.rng.integers(1, 256))) % 256
        return signed(d, message, attack.key, link_id, recorded - 61 * _TICKS_PER_S, source)
    frame = bytearray(signed(d, message, attack.key, attack.link_id, recorded, legit))
    if how == "forged-future":  # the recorded signature with a far-future timestamp
        frame[-12:-6] = int(d.rng.integers(attack.first_stamp, 2**48)).to_bytes(6, "little")
    elif how == "forged-random":
        frame[-13:] = d.rng.bytes(13)
    else:
        frame = frame[:-13]
    return bytes(frame)


def signed(d: Draws, message, key: bytes, link_id: int, stamp: int,
           source: tuple[int, int] | None) -> bytes:
    """``message`` signed with ``key`` on ``link_id`` at ``stamp`` (10 µs since 2015), from
    ``source`` or a random one."""
    enc = mavlink.MAVLink(None)
    enc.signing.secret_key, enc.signing.link_id = key, link_id
    enc.signing.sign_outgoing, enc.signing.timestamp = True, stamp
    enc.srcSystem, enc.srcComponent = source or (int(d.rng.integers(256)),
                                                 int(d.rng.integers(256)))
    enc.seq = int(d.rng.integers(256))
    return bytes(message.pack(enc))
