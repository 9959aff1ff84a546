"""A recorded probe run replayed through the plant's MAVLink session, on simulated time.

The probe's own messages — SET_MESSAGE_INTERVAL(ATTITUDE, 100 Hz), then OFFBOARD and ARM at the
probe's times, and every SET_ATTITUDE_TARGET at the time it was sent — go into a
:class:`~sitl_plant.session.PlantSession` as datagrams on the offboard link; the ATTITUDE
messages it sends back are stamped with the simulated time they leave. So the replay sees the
plant as the wire does (setpoint handling, offboard rules, the attitude stream and its timing),
exactly and faster than real time, and its trace compares with the recorded PX4 one sample for
sample.
"""

from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from sitl_plant.probe import PROBE_COMPONENT_ID, PROBE_SYSTEM_ID
from sitl_plant.rotation import quat_from_euler
from sitl_plant.server import ServerOptions, build_session
from sitl_plant.step_response import ProbeRecord, probe_steps, thrust_at
from sitl_plant.streams import LINK_OFFBOARD

MODE_AFTER_FIRST_SETPOINT_S = 1.2
ARM_AFTER_FIRST_SETPOINT_S = 1.6
"""When the probe asks for OFFBOARD and arms, after its first setpoint (att_step's schedule)."""


class _SansIoClient:
    """The probe's side of the offboard link, handing datagrams to the session directly."""

    def __init__(self, session) -> None:
        self.session = session
        self.peer = session.link_peer(LINK_OFFBOARD)
        self.mav = mavlink.MAVLink(None, srcSystem=PROBE_SYSTEM_ID, srcComponent=PROBE_COMPONENT_ID)
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.attitude: list[tuple[float, float, float]] = []

    def send(self, message, now: float) -> None:
        self.run_until(now)
        self.session.receive_datagram(message.pack(self.mav), LINK_OFFBOARD, self.peer, now)
        self._collect(now)

    def command(self, now: float, command: int, *params: float) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.send(mavlink.MAVLink_command_long_message(self.session.system_id, 1, command, 0,
                                                       *p), now)

    def run_until(self, t_s: float) -> None:
        session = self.session
        while (timer := session.get_timer()) <= t_s:
            session.handle_timer(timer)
            self._collect(timer)

    def _collect(self, now: float) -> None:
        for link, _, data in self.session.datagrams_to_send(now):
            if link != LINK_OFFBOARD:
                continue
            for msg in self.parser.parse_buffer(data) or []:
                if msg.get_type() == "ATTITUDE":
                    self.attitude.append((now, math.degrees(msg.roll), math.degrees(msg.pitch)))


def replay(record: ProbeRecord, *, params: tuple[tuple[str, str], ...] = (),
           vehicle: str | None = None, physics_rate_hz: float = 500.0,
           hover_thrust: float | None = None) -> ProbeRecord:
    """Fly ``record``'s setpoints through a fresh plant session (``params``: ``--param``
    assignments, e.g. ``(("MC_ROLL_P", "2.0"),)``); the result has the record's setpoints and
    the plant's attitude, on the record's time base."""
    session = build_session(ServerOptions(params=params, vehicle=vehicle,
                                          physics_rate_hz=physics_rate_hz))
    client = _SansIoClient(session)
    sp = record.setpoints
    t0 = float(sp[0, 0])
    first_step = probe_steps(record)[0].t_s
    boot_s = 1.0  # the session's clock starts at 0; let it boot and send its first heartbeat
    client.run_until(boot_s)
    client.command(boot_s, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE,
                   10000)
    commands = [(t0 + MODE_AFTER_FIRST_SETPOINT_S, (mavlink.MAV_CMD_DO_SET_MODE, 1, 6)),
                (t0 + ARM_AFTER_FIRST_SETPOINT_S, (mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1))]
    for t, roll_deg, pitch_deg in sp:
        while commands and commands[0][0] <= t:
            when, args = commands.pop(0)
            client.command(when - t0 + boot_s, *args)
        thrust = thrust_at(t, first_step) if hover_thrust is None else \
            thrust_at(t, first_step, hover_thrust)
        q = quat_from_euler(math.radians(roll_deg), math.radians(pitch_deg), 0.0)
        client.send(mavlink.MAVLink_set_attitude_target_message(
            0, session.system_id, 1, 7, q, 0.0, 0.0, 0.0, thrust), t - t0 + boot_s)
    client.run_until(float(sp[-1, 0]) - t0 + boot_s + 0.5)
    attitude = np.array(client.attitude)
    attitude[:, 0] += t0 - boot_s
    return ProbeRecord(sp.copy(), attitude)
