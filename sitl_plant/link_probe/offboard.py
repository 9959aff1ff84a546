"""The ``offboard`` experiment: an offboard climb on SET_ATTITUDE_TARGET, then the loss of the
setpoints: failsafe, mode, descent (m/s), touchdown, disarm (times in s from the last setpoint)."""

from __future__ import annotations

import statistics
from dataclasses import dataclass
from typing import Callable, Sequence

from pymavlink.dialects.v20 import common as mavlink

from sitl_plant.link_probe.commands import ARM, SET_MODE, wait_disarmed
from sitl_plant.link_probe.intervals import set_interval
from sitl_plant.link_probe.readouts import (Figures, Height, armed, command_acks, first_text,
                                            heartbeats, mode_name, read_param, rounded,
                                            start_heartbeats)
from sitl_plant.link_probe.vehicles import Session, Vehicle
from sitl_plant.link_probe.wire import Message, now

LEVEL_Q = [1.0, 0.0, 0.0, 0.0]
SETPOINT_PERIOD_S = 0.05
"""SET_ATTITUDE_TARGET period in the offboard experiment, s (20 Hz)."""
TOUCHDOWN_M = 0.05
"""Height below which the vehicle counts as touched down, m."""


OFFBOARD_NOTE = ("SET_ATTITUDE_TARGET (type_mask 7, level) at 20 Hz, thrust = hover + 0.1·(3 m − "
                 "h) − 0.15·v_up within 0.2..0.8, h and v_up from LOCAL_POSITION_NED (the earlier "
                 "PX4 measurement held with SET_POSITION_TARGET_LOCAL_NED, which the plant does "
                 "not fly); times from the last setpoint")


class AltitudeHold:
    """SET_ATTITUDE_TARGET stream with a P-D altitude law on thrust; remembers the last send."""

    def __init__(self, s: Session, hover: float, target_m: float = 3.0) -> None:
        self.s = s
        self.hover = hover
        self.target_m = target_m
        self.sent = 0
        self.last_s: float | None = None

    def thrust(self) -> float:
        """hover + 0.1/m · height error − 0.15 s/m · climb rate, within 0.2..0.8."""
        lpn = self.s.off.messages("LOCAL_POSITION_NED", now() - 0.5)
        h, v_up = (-lpn[-1][1].z, -lpn[-1][1].vz) if lpn else (0.0, 0.0)
        return min(0.8, max(0.2, self.hover + 0.1 * (self.target_m - h) - 0.15 * v_up))

    def send(self) -> None:
        """One setpoint."""
        self.s.off.send(mavlink.MAVLink_set_attitude_target_message(
            0, self.s.system_id, 1, 7, LEVEL_Q, 0.0, 0.0, 0.0, self.thrust()))
        self.sent += 1
        self.last_s = now()


def fast_heartbeats(s: Session) -> tuple[str, Callable[[], None] | None]:
    """Ask for HEARTBEAT at 10 Hz on the offboard link (message id 65536 wraps to 0 on PX4).

    If refused, the fallback is to poll HEARTBEAT at 10 Hz with REQUEST_MESSAGE on the GCS link;
    returns (how, the poll function or None)."""
    result = set_interval(s, 65536, 100000)
    if result and result[0] == "ACCEPTED":
        return "SET_MESSAGE_INTERVAL(65536, 100000 µs) ACCEPTED", None
    how = (f"SET_MESSAGE_INTERVAL(65536, 100000 µs) {', '.join(result) or 'no ACK'}; "
           "REQUEST_MESSAGE(HEARTBEAT) polled at 10 Hz on the GCS link")
    return how, lambda: s.gcs.command(mavlink.MAV_CMD_REQUEST_MESSAGE, 0)


def sink_rate(series: Sequence[tuple[float, float]], top_m: float) -> float | None:
    """Least-squares descent rate, m/s (positive down), over samples between 0.2 m and
    ``top_m`` − 0.2 m."""
    pts = [(t, h) for t, h in series if 0.2 < h < top_m - 0.2]
    if len(pts) < 5:
        return None
    mt = statistics.fmean(t for t, _ in pts)
    mh = statistics.fmean(h for _, h in pts)
    den = sum((t - mt) ** 2 for t, _ in pts)
    return round(-sum((t - mt) * (h - mh) for t, h in pts) / den, 2) if den > 0 else None


@dataclass(frozen=True)
class LossHeartbeats:
    """The vehicle's HEARTBEATs around the loss of the setpoints (times on :func:`now`, s)."""

    mode_at_loss: int | None
    """custom_mode of the last HEARTBEAT up to the last setpoint."""
    change: tuple[float, Message] | None
    """The first HEARTBEAT after the loss with another mode."""
    disarmed: tuple[float, Message] | None
    """The first disarmed HEARTBEAT after the loss."""
    descent_modes: list[str]
    """Modes shown from the change to the disarm, sorted."""
    per_s: float | None
    """HEARTBEATs per s from the loss to the disarm (or the end), 1 decimal."""


def loss_heartbeats(s: Session, t_last: float, t_end: float) -> LossHeartbeats:
    """The HEARTBEATs on both links after the last setpoint at ``t_last`` until ``t_end``."""
    hb = heartbeats([s.off, s.gcs], t_last - 2.0)
    mode_at_loss = next((m.custom_mode for t, m in reversed(hb) if t <= t_last), None)
    after = [(t, m) for t, m in hb if t > t_last]
    change = next(((t, m) for t, m in after if m.custom_mode != mode_at_loss), None)
    disarm_hb = next(((t, m) for t, m in after if not armed(m)), None)
    descent = [mode_name(m.custom_mode) for t, m in after
               if change and t >= change[0] and (disarm_hb is None or t < disarm_hb[0])]
    until = disarm_hb[0] if disarm_hb else t_end
    count = len([1 for t, _ in after if t < until])
    span = until - t_last
    return LossHeartbeats(mode_at_loss, change, disarm_hb, sorted(set(descent)),
                          round(count / span, 1) if span > 0 else None)


def loss_figures(s: Session, height: Height, t_last: float, t_end: float) -> Figures:
    """What happened after the last setpoint (times relative to it, s)."""
    hb = loss_heartbeats(s, t_last, t_end)
    change, disarm_hb = hb.change, hb.disarmed
    failsafe = first_text(s.off, t_last, "failsafe")
    disarm_text = first_text(s.off, t_last, "disarm")
    series = height.series(t_last)
    h_loss = series[0][1] if series else None
    lpn = s.off.messages("LOCAL_POSITION_NED", t_last - 0.2)
    touchdown = next((t for t, h in series if h < TOUCHDOWN_M), None)
    landed = next((t for t, m in s.off.messages("EXTENDED_SYS_STATE", t_last)
                   if m.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND), None)

    def rel(t: float | None) -> float | None:
        return None if t is None else round(t - t_last, 2)
    return {
        "height at the last setpoint, m": rounded(h_loss),
        "LOCAL_POSITION_NED -z at the last setpoint, m": rounded(-lpn[0][1].z if lpn else None),
        "mode at the last setpoint": (mode_name(hb.mode_at_loss) if hb.mode_at_loss is not None
                                      else None),
        "vehicle HEARTBEAT/s after the loss (mode-time resolution = 1/rate)": hb.per_s,
        "STATUSTEXT 'Failsafe' at, s": rel(failsafe[0]) if failsafe else None,
        "STATUSTEXT 'Failsafe' text": failsafe[1] if failsafe else None,
        "first HEARTBEAT with a new mode at, s": rel(change[0]) if change else None,
        "new mode, base_mode, system_status": ([mode_name(change[1].custom_mode),
                                                change[1].base_mode, change[1].system_status]
                                               if change else None),
        "modes shown during the descent": hb.descent_modes or None,
        "sink rate, m/s": sink_rate(series, h_loss or 0.0),
        "touchdown (height < 0.05 m) at, s": rel(touchdown),
        "EXTENDED_SYS_STATE ON_GROUND at, s": rel(landed),
        "STATUSTEXT 'Disarmed' at, s": rel(disarm_text[0]) if disarm_text else None,
        "STATUSTEXT 'Disarmed' text": disarm_text[1] if disarm_text else None,
        "first disarmed HEARTBEAT at, s": rel(disarm_hb[0]) if disarm_hb else None,
        "mode shown after disarm": mode_name(disarm_hb[1].custom_mode) if disarm_hb else None,
    }


def exp_offboard(vehicle: Vehicle, climb_hold_s: float = 5.0, max_wait_s: float = 40.0) -> Figures:
    """Arm, attitude setpoints 2 s, OFFBOARD, climb/hold to ~3 m, stop the setpoints; watch."""
    with vehicle.fresh() as s:
        start_heartbeats(s, [s.off, s.gcs])
        s.wire.run(1.5)
        height = Height(s)
        height.calibrate()
        hover = read_param(s, s.off, "MPC_THR_HOVER")
        how, poll = fast_heartbeats(s)
        f: Figures = {"method": OFFBOARD_NOTE, "MPC_THR_HOVER": rounded(hover, 3),
                      "HEARTBEAT at 10 Hz by": how, "height source": height.source}
        hold = AltitudeHold(s, hover if hover is not None else 0.5)
        f["ARM: ACKs"] = command_acks(s, s.off, ARM, 1, linger_s=0.1)[1]
        stream = s.wire.every(SETPOINT_PERIOD_S, hold.send)
        s.wire.run(2.0)
        f["DO_SET_MODE OFFBOARD: ACKs"] = command_acks(s, s.off, SET_MODE, 1, 6, 0, linger_s=0.3)[1]
        poll_task = s.wire.every(0.1, poll) if poll else None
        s.wire.run(climb_hold_s)
        s.wire.cancel(stream)
        t_last = hold.last_s
        t_disarm = wait_disarmed(s, t_last, max_wait_s)
        s.wire.run(1.5 if t_disarm else 0.0)
        if poll_task:
            s.wire.cancel(poll_task)
        f["setpoints sent"] = hold.sent
        f.update(loss_figures(s, height, t_last, now()))
        return f
