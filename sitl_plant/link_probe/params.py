"""The ``params`` experiment: PARAM_REQUEST_LIST pace (values per s), a repeated request, 50
requests in one datagram."""

from __future__ import annotations

from typing import Sequence

from pymavlink.dialects.v20 import common as mavlink

from sitl_plant.link_probe.readouts import Figures, start_heartbeats
from sitl_plant.link_probe.vehicles import Session, Vehicle
from sitl_plant.link_probe.wire import Message, now


def collect_params(s: Session, t0: float, quiet_s: float, max_s: float) -> list[tuple[float, Message]]:
    """PARAM_VALUEs since ``t0`` until none came for ``quiet_s`` (at most ``max_s`` after t0)."""
    def quiet() -> bool:
        pv = s.off.messages("PARAM_VALUE", t0)
        last = pv[-1][0] if pv else t0
        return now() - last >= quiet_s
    s.wire.run(max(0.0, t0 + max_s - now()), until=quiet)
    return s.off.messages("PARAM_VALUE", t0)


def list_request(s: Session) -> Message:
    """A PARAM_REQUEST_LIST to the vehicle."""
    return mavlink.MAVLink_param_request_list_message(s.system_id, 1)


def index_drops(values: Sequence[tuple[float, Message]], since: float) -> list[str]:
    """``"i -> j"`` for each fall of param_index whose lower value arrived at or after ``since``
    (the index-65535 hash value aside)."""
    seq = [(t, m.param_index) for t, m in values if m.param_index != 65535]
    return [f"{a} -> {b}" for (_, a), (t, b) in zip(seq, seq[1:]) if b < a and t >= since]


def single_list(s: Session) -> Figures:
    """One PARAM_REQUEST_LIST: count, pace, hash value."""
    t0 = now()
    s.off.send(list_request(s))
    pv = collect_params(s, t0, 1.0, 8.0)
    if not pv:
        return {"single list: PARAM_VALUE count": 0}
    span = pv[-1][0] - pv[0][0]
    return {
        "single list: PARAM_VALUE count": len(pv),
        "single list: param_count field": pv[-1][1].param_count,
        "single list: _HASH_CHECK (index 65535) sent": any(m.param_index == 65535 for _, m in pv),
        "single list: time to the last value, s": round(pv[-1][0] - t0, 3),
        "single list: values/s": round(len(pv) / span, 0) if span > 0 else None,
    }


def repeated_list(s: Session, list_size: int, repeat_after_s: float = 0.3,
                  repeat_fraction: float = 0.4) -> Figures:
    """A second PARAM_REQUEST_LIST while the first is under way (``repeat_after_s`` s in, or
    earlier once ``repeat_fraction`` of a ``list_size`` list has arrived): does it restart?"""
    t0 = now()
    s.off.send(list_request(s))
    s.wire.run(repeat_after_s, until=lambda: len(s.off.messages("PARAM_VALUE", t0))
               >= repeat_fraction * list_size)
    t_repeat = now()
    s.off.send(list_request(s))
    pv = collect_params(s, t0, 1.0, 8.0)
    drops = index_drops(pv, t_repeat)
    return {
        "repeat mid-list: sent after, s": round(t_repeat - t0, 3),
        "repeat mid-list: values before the repeat": sum(1 for t, _ in pv if t < t_repeat),
        "repeat mid-list: index restarts (index before -> after)": drops or "none",
        "repeat mid-list: PARAM_VALUE count in total": len(pv),
        "repeat mid-list: time to the last value, s": round(pv[-1][0] - t0, 3) if pv else None,
    }


def fifty_requests(s: Session, window_s: float = 5.0) -> Figures:
    """50 PARAM_REQUEST_LIST frames in one datagram: how many values in ``window_s`` s."""
    blob = b"".join(s.off.frame(list_request(s)) for _ in range(50))
    t0 = now()
    s.off.raw(blob)
    s.wire.run(window_s)
    pv = s.off.messages("PARAM_VALUE", t0)
    return {
        "50 requests in one datagram: PARAM_VALUE count in 5 s": len(pv),
        "50 requests in one datagram: time to the last value, s":
            round(pv[-1][0] - t0, 3) if pv else None,
    }


def exp_params(vehicle: Vehicle) -> Figures:
    """PARAM_REQUEST_LIST: one list, a repeat 0.3 s in, 50 requests in one datagram."""
    with vehicle.fresh() as s:
        start_heartbeats(s, [s.off])
        s.wire.run(1.0)
        f = single_list(s)
        s.wire.run(0.5)
        f.update(repeated_list(s, f["single list: PARAM_VALUE count"]))
        s.wire.run(0.5)
        f.update(fifty_requests(s))
        return f
