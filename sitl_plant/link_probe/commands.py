"""The ``commands`` experiment: an unknown command, NAV_TAKEOFF disarmed and below home,
DO_SET_MODE ACKs, the auto-disarm (s after ARM)."""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink

from sitl_plant.link_probe.readouts import (NAN, Figures, Height, armed, command_acks,
                                            first_text, heartbeats, mode_name, rounded,
                                            start_heartbeats, statustexts)
from sitl_plant.link_probe.vehicles import Session, Vehicle
from sitl_plant.link_probe.wire import now


ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
SET_MODE = mavlink.MAV_CMD_DO_SET_MODE
TAKEOFF = mavlink.MAV_CMD_NAV_TAKEOFF


def mode_after(s: Session, since: float, wait_s: float = 1.2) -> str | None:
    """The mode the last vehicle HEARTBEAT shows ``wait_s`` s after ``since``."""
    s.wire.run(max(0.0, since + wait_s - now()))
    hb = heartbeats([s.off], since)
    return mode_name(hb[-1][1].custom_mode) if hb else None


def wait_disarmed(s: Session, since: float, timeout_s: float) -> float | None:
    """Run until a vehicle HEARTBEAT or STATUSTEXT says disarmed (at most ``timeout_s``); the
    time it was first seen, s."""
    def seen() -> float | None:
        text = first_text(s.off, since, "disarm")
        hb = next((t for t, m in heartbeats([s.off], since) if not armed(m)), None)
        times = [t for t in (text[0] if text else None, hb) if t is not None]
        return min(times) if times else None
    s.wire.run(timeout_s, until=lambda: seen() is not None)
    return seen()


def takeoff_below_home(s: Session, height: Height, t_arm: float) -> Figures:
    """Armed NAV_TAKEOFF to 3.0 m AMSL (below home): ACK, STATUSTEXTs, mode, height, auto-disarm."""
    t0, result = command_acks(s, s.off, TAKEOFF, NAN, 0, 0, NAN, NAN, NAN, 3.0, linger_s=0.1)
    mode = mode_after(s, t0)
    texts = [f"{text} ({severity})" for t, text, severity in statustexts(s.off, t0) if t < t0 + 1.0]
    t_disarm = wait_disarmed(s, t0, 14.0)
    s.wire.run(1.2)
    heights = [h for _, h in height.series(t0)]
    return {
        "armed NAV_TAKEOFF p7=3.0 m AMSL: ACKs": result,
        "armed NAV_TAKEOFF p7=3.0 m AMSL: STATUSTEXTs within 1 s (severity)": texts,
        "armed NAV_TAKEOFF p7=3.0 m AMSL: mode after": mode,
        "armed NAV_TAKEOFF p7=3.0 m AMSL: max height until disarm, m":
            rounded(max(heights)) if heights else None,
        "height source": height.source,
        "auto-disarm after ARM, s": rounded(t_disarm - t_arm if t_disarm else None, 1),
        "auto-disarm: STATUSTEXT": (first_text(s.off, t0, "disarm") or (0, None))[1],
        "mode shown after auto-disarm": mode_after(s, t0, 0.0) if t_disarm else None,
    }


def exp_commands(vehicle: Vehicle) -> Figures:
    """Command rules on the offboard link (GCS heartbeats on both links, so STATUSTEXT flows)."""
    with vehicle.fresh() as s:
        start_heartbeats(s, [s.off, s.gcs])
        s.wire.run(1.5)
        height = Height(s)
        height.calibrate()
        f: Figures = {"unknown command 31999: ACKs": command_acks(s, s.off, 31999, linger_s=0.5)[1]}
        t0, result = command_acks(s, s.off, TAKEOFF, *([NAN] * 7), linger_s=0.1)
        f["NAV_TAKEOFF all NaN, disarmed: ACKs"] = result
        f["NAV_TAKEOFF all NaN, disarmed: mode after"] = mode_after(s, t0)
        f["DO_SET_MODE AUTO.LOITER, disarmed: ACKs"] = command_acks(
            s, s.off, SET_MODE, 1, 4, 3, linger_s=0.5)[1]
        t_arm, result = command_acks(s, s.off, ARM, 1, linger_s=0.2)
        f["ARM: ACKs"] = result
        f.update(takeoff_below_home(s, height, t_arm))
        return f
