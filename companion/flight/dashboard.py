"""What a flight shows while it flies: a rich live dashboard, plain lines, or JSON lines.

All three implement `companion.flight.runner.FlightUI` (`update(status)`, `event(text)`); `update` only
stores the latest `FlightStatus`, so the control loop never waits for the terminal.

- `Dashboard`: rich Live panel (position vs reference, velocity, setpoints, wind estimate,
  solve time p50/p99, loop rate, missed deadlines, link, mode, mission progress, events).
- `PlainUI`: events as they happen and a one-line status every few seconds (no TTY).
- `JsonUI`: one JSON object per wall second on stdout (`--json`), events as `{"event": ...}`.
"""

from __future__ import annotations

import json
import math
import sys
import time
from contextlib import nullcontext
from dataclasses import asdict
from typing import Any, Self, TextIO

from rich.console import Console, Group
from rich.live import Live
from rich.panel import Panel
from rich.table import Table
from rich.text import Text

from companion.flight.loop_record import FlightStatus


def _f(value: float, fmt: str = "+.2f") -> str:
    return "—" if value is None or not math.isfinite(value) else format(value, fmt)


def render(status: FlightStatus | None, events: list[str], title: str) -> Any:
    """The dashboard as a rich renderable (pure: easy to snapshot in a test)."""
    if status is None:
        return Panel(Text("connecting…"), title=title)
    s = status
    axes = Table(box=None, pad_edge=False)
    axes.add_column("")
    for name in ("north", "east", "down"):
        axes.add_column(name, justify="right")
    axes.add_row("position m", *(_f(v) for v in s.pos_ned_m))
    axes.add_row("reference m", *(_f(v) for v in s.ref_ned_m))
    axes.add_row("error m", *(_f(p - r) for p, r in zip(s.pos_ned_m, s.ref_ned_m)))
    axes.add_row("velocity m/s", *(_f(v) for v in s.vel_ned_mps))
    axes.add_row("wind est. m/s²", *(_f(v) for v in s.dist_ned_mps2))

    sp = Table(box=None, pad_edge=False)
    for name in ("roll °", "pitch °", "yaw °", "thrust"):
        sp.add_column(name, justify="right")
    sp.add_row(_f(s.sp_roll_deg, "+.1f"), _f(s.sp_pitch_deg, "+.1f"), _f(s.sp_yaw_deg, "+.0f"),
               _f(s.sp_thrust_norm, ".3f"))

    info = Table(box=None, pad_edge=False, show_header=False)
    info.add_column(style="bold")
    info.add_column()
    progress = (f"waypoint {s.waypoint_index + 1}/{s.waypoint_count}, "
                f"{_f(s.mission_t_s, '.1f')}/{_f(s.mission_duration_s, '.1f')} s")
    info.add_row("phase", f"{s.phase} ({s.stage})")
    info.add_row("mode", f"{s.mode}  {'ARMED' if s.armed else 'disarmed'}")
    info.add_row("link", s.link)
    info.add_row("mission", progress)
    info.add_row("controller", f"{s.controller}: {s.status}")
    info.add_row("solve ms", f"p50 {_f(s.solve_ms_p50, '.2f')}  p99 {_f(s.solve_ms_p99, '.2f')}")
    info.add_row("loop", f"{_f(s.rate_hz, '.1f')} Hz, missed {s.missed_deadlines}, "
                         f"state age {_f(s.state_age_ms, '.1f')} ms")
    info.add_row("time", f"{s.t_s:.1f} s")
    body = Group(axes, Text(""), Text("setpoint", style="bold"), sp, Text(""), info,
                 Text(""), Text("\n".join(events[-5:]) or "no events", style="dim"))
    return Panel(body, title=title)


class Dashboard:
    """Rich Live dashboard; a context manager."""

    def __init__(self, title: str = "companion", console: Console | None = None,
                 refresh_hz: float = 8.0) -> None:
        self.title = title
        self.console = console or Console(stderr=False)
        self.status: FlightStatus | None = None
        self.events: list[str] = []
        self._live = Live(console=self.console, refresh_per_second=refresh_hz,
                          get_renderable=lambda: render(self.status, self.events, self.title),
                          transient=False)

    def update(self, status: FlightStatus) -> None:
        self.status = status

    def event(self, text: str) -> None:
        self.events.append(text)

    def __enter__(self) -> "Dashboard":
        self._live.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._live.stop()


class _LineUI:
    """Writes a line per event and a status line at most every `every_s` wall seconds."""

    def __init__(self, out: TextIO | None, every_s: float) -> None:
        self.out = out or sys.stdout
        self.every_s = every_s
        self._last_status_wall_s = -math.inf

    def _status_line(self, s: FlightStatus) -> str:
        raise NotImplementedError

    def _event_line(self, text: str) -> str:
        raise NotImplementedError

    def update(self, s: FlightStatus) -> None:
        now_wall_s = time.monotonic()
        if now_wall_s - self._last_status_wall_s < self.every_s:
            return
        self._last_status_wall_s = now_wall_s
        print(self._status_line(s), file=self.out, flush=True)

    def event(self, text: str) -> None:
        print(self._event_line(text), file=self.out, flush=True)

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        pass


class PlainUI(_LineUI):
    """Line output for logs and pipes: each event, and a status line every `every_s` wall s."""

    def __init__(self, out: TextIO | None = None, every_s: float = 2.0) -> None:
        super().__init__(out, every_s)

    def _status_line(self, s: FlightStatus) -> str:
        err = [p - r for p, r in zip(s.pos_ned_m, s.ref_ned_m)]
        return (f"t={s.t_s:6.1f}s {s.phase:8s} {s.mode:12s} pos NED "
                f"{' '.join(_f(v) for v in s.pos_ned_m)} m, error {' '.join(_f(v) for v in err)} m,"
                f" solve p50 {_f(s.solve_ms_p50, '.2f')} ms, {_f(s.rate_hz, '.1f')} Hz, "
                f"missed {s.missed_deadlines}")

    def _event_line(self, text: str) -> str:
        return text


class JsonUI(_LineUI):
    """One JSON line per wall second (`--json`), events as `{"event": ...}`."""

    def __init__(self, out: TextIO | None = None, every_s: float = 1.0) -> None:
        super().__init__(out, every_s)

    def _status_line(self, s: FlightStatus) -> str:
        d = asdict(s)
        d.pop("events")
        return json.dumps(_finite(d))

    def _event_line(self, text: str) -> str:
        return json.dumps({"event": text})


def _finite(value: Any) -> Any:
    """JSON has no NaN: None instead."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    return value


def make_ui(kind: str, title: str = "companion") -> Any:
    """"dashboard" (falls back to plain lines without a terminal), "plain", "json", "quiet" (a
    context giving None: the flight then builds no status at all, ~0.4 ms of a 100 Hz step)."""
    if kind == "json":
        return JsonUI()
    if kind == "quiet":
        return nullcontext(None)
    if kind == "dashboard" and Console().is_terminal:
        return Dashboard(title)
    return PlainUI()
