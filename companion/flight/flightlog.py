"""The companion's flight log: CSV, one row per control step, flushed continuously.

Format: docs/companion.md#the-flight-log.

Layout: one header row, then rows — a plain CSV that PlotJuggler, pandas and spreadsheets read
without options. Times are written with fixed precision (µs, so hours of vehicle uptime keep
their decimals), other numbers with 6 significant digits. Text fields never contain commas
(they are replaced by `;`). Booleans are written 0/1. What is not a row goes to the sidecar
``<name>.meta.txt`` beside it (:func:`meta_path`): units and frames, controller, config, vehicle,
connect URL, then the events (safety actions, mode changes) as ``event: ...`` lines in time
order, flushed as they happen. `companion.evaluation.logs.read_flight_log` reads both back.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

REQUIRED_COLUMNS: tuple[str, ...] = (
    "t_s", "vehicle_time_s", "phase", "mode",
    "pos_n_m", "pos_e_m", "pos_d_m", "vel_n_mps", "vel_e_mps", "vel_d_mps",
    "ref_n_m", "ref_e_m", "ref_d_m", "ref_yaw_deg",
    "u_roll_rad", "u_pitch_rad", "u_dc_n",
    "sp_roll_deg", "sp_pitch_deg", "sp_yaw_deg", "sp_thrust_norm",
    "solve_ms", "iterations", "status", "fallback",
    "dist_n_mps2", "dist_e_mps2", "dist_d_mps2",
    "state_age_ms", "missed_deadline", "waypoint_index",
)
"""The columns every reader of a flight log relies on, in file order."""

FLIGHT_LOG_COLUMNS: tuple[str, ...] = REQUIRED_COLUMNS + (
    "roll_deg", "pitch_deg", "yaw_deg", "loop_period_ms", "sent",
    "vel_bias_n_mps", "vel_bias_e_mps", "vel_bias_d_mps",
)
"""The columns every reader relies on, then extra ones: measured attitude (deg), the time since
the previous control step (ms, in clock time), whether the setpoint was actually sent (0 when
streaming was stopped by a safety action) and the velocity bias removed before the controller
(NED m/s; the vel_* columns are the velocity as the vehicle sent it)."""

UNITS_COMMENT = (
    "t_s: the step's tick, companion clock time since the log opened, s (vehicle time with the vehicle clock);"
    " vehicle_time_s: vehicle boot time of the state used, s\n"
    "positions NED m relative to the vehicle's local origin, velocities NED m/s;"
    " u = (roll_rad, pitch_rad, dc_n = thrust - weight N);"
    " sp_* = attitude setpoint sent (deg, thrust_norm 0..1);"
    " dist_* = observer acceleration disturbance NED m/s^2;"
    " vel_bias_* = velocity bias removed before the controller, NED m/s;"
    " solve_ms and state_age_ms in wall ms; missed_deadline 0/1\n"
)


def meta_path(path: str | Path) -> Path:
    """The sidecar of a log: ``flight.csv`` -> ``flight.meta.txt`` (metadata and events)."""
    p = Path(path)
    return p.with_name(p.stem + ".meta.txt")


@dataclass
class FlightLogRow:
    """One control step. Missing numbers are NaN (written as empty fields)."""
    t_s: float
    vehicle_time_s: float
    phase: str
    mode: str
    pos_ned_m: tuple[float, float, float]
    vel_ned_mps: tuple[float, float, float]
    ref_ned_m: tuple[float, float, float]
    ref_yaw_deg: float
    u: tuple[float, float, float]
    sp_roll_deg: float
    sp_pitch_deg: float
    sp_yaw_deg: float
    sp_thrust_norm: float
    solve_ms: float
    iterations: int
    status: str
    fallback: bool
    dist_ned_mps2: tuple[float, float, float]
    state_age_ms: float
    missed_deadline: bool
    waypoint_index: int
    attitude_deg: tuple[float, float, float]
    loop_period_ms: float
    sent: bool
    vel_bias_ned_mps: tuple[float, float, float] = (math.nan, math.nan, math.nan)

    def fields(self) -> list[str]:
        times = [_format_time(self.t_s), _format_time(self.vehicle_time_s)]
        values: list[object] = [
            self.phase, self.mode,
            *self.pos_ned_m, *self.vel_ned_mps, *self.ref_ned_m, self.ref_yaw_deg,
            *self.u, self.sp_roll_deg, self.sp_pitch_deg, self.sp_yaw_deg, self.sp_thrust_norm,
            self.solve_ms, self.iterations, self.status, self.fallback,
            *self.dist_ned_mps2, self.state_age_ms, self.missed_deadline, self.waypoint_index,
            *self.attitude_deg, self.loop_period_ms, self.sent, *self.vel_bias_ned_mps,
        ]
        return times + [_format(v) for v in values]


def _format_time(value: float) -> str:
    """A time in seconds with fixed precision (µs), empty if not finite."""
    return f"{value:.6f}" if math.isfinite(value) else ""


def _format(value: object) -> str:
    if isinstance(value, bool):
        return "1" if value else "0"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return "" if not math.isfinite(value) else f"{value:.6g}"
    return str(value).replace(",", ";").replace("\n", " ")


class FlightLog:
    """Writes the flight log and its sidecar; every row and event is flushed so a reader (or a
    crash) sees it at once."""

    def __init__(self, path: str | Path, comments: dict[str, str]) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.meta_path = meta_path(self.path)
        self._meta: TextIO | None = self.meta_path.open("w", encoding="utf-8")
        self._meta.write("companion flight log\n")
        self._meta.write(UNITS_COMMENT)
        for key, value in comments.items():
            self._meta.write(f"{key}: {_format(value)}\n")
        self._meta.flush()
        self._file: TextIO | None = self.path.open("w", newline="")
        self._file.write(",".join(FLIGHT_LOG_COLUMNS) + "\n")
        self._file.flush()
        self.rows_written = 0

    def write(self, row: FlightLogRow) -> None:
        if self._file is None:
            return
        self._file.write(",".join(row.fields()) + "\n")
        self._file.flush()
        self.rows_written += 1

    def comment(self, text: str) -> None:
        """A line in the sidecar (e.g. ``event: ...``: safety actions, mode changes)."""
        if self._meta is None:
            return
        self._meta.write(f"{text}".replace("\n", " ") + "\n")
        self._meta.flush()

    def close(self) -> None:
        for f in (self._file, self._meta):
            if f is not None:
                f.close()
        self._file = self._meta = None

    def __enter__(self) -> "FlightLog":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
