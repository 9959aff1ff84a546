"""Readers for the two CSV logs a flight leaves: the plant's ground truth and the companion's log.

Both files share one shape: a plain CSV, one header row, then one row per sample; metadata
(units, scenario, seed, controller...) and events are in the ``<name>.meta.txt`` sidecar beside
each (``flight.csv`` -> ``flight.meta.txt``, ``plant.csv`` -> ``plant.meta.txt``: the plant and
the companion name it the same way), read into :attr:`LogTable.comments`; ``#`` lines before
the header, which neither writes any more, are read as comments too. Columns are read by name
into numpy arrays — text columns (``mode``, ``phase``, ``status``) as ``str`` arrays, the others as
``float`` (booleans written as 0/1 or true/false become 1.0/0.0; an empty field is NaN).

- Ground truth (written by ``sitl-plant --log``; format in docs/plant-server.md#ground-truth-log): :data:`GROUND_TRUTH_COLUMNS`.
- Companion flight log (written by ``companion fly``; format in docs/companion.md#the-flight-log): :data:`FLIGHT_LOG_COLUMNS`;
  more columns may follow at the end and are read too.

A malformed file raises :class:`LogFormatError` naming the file, the line and what is wrong. A
final row cut short *without* a trailing newline is a write interrupted by a crash or a reader
racing the writer: it is dropped and :attr:`LogTable.truncated_last_row` says so. Anything else
short, long or unparsable is an error.
"""

from __future__ import annotations

import csv
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from companion.flight.flightlog import REQUIRED_COLUMNS, meta_path

__all__ = [
    "GROUND_TRUTH_COLUMNS",
    "FLIGHT_LOG_COLUMNS",
    "TEXT_COLUMNS",
    "LogFormatError",
    "LogTable",
    "read_log",
    "read_ground_truth",
    "read_flight_log",
    "FlightTrace",
    "flight_trace",
]

GROUND_TRUTH_COLUMNS: tuple[str, ...] = (
    "t_s", "mode", "armed", "landed", "failsafe",
    "pos_n_m", "pos_e_m", "pos_d_m", "vel_n_mps", "vel_e_mps", "vel_d_mps",
    "roll_rad", "pitch_rad", "yaw_rad", "q_w", "q_x", "q_y", "q_z",
    "rate_x_radps", "rate_y_radps", "rate_z_radps",
    "wind_force_n_n", "wind_force_e_n", "wind_force_d_n",
    "wind_vel_n_mps", "wind_vel_e_mps", "wind_vel_d_mps",
    "sp_roll_rad", "sp_pitch_rad", "sp_yaw_rad", "sp_thrust_norm",
    "rotor1_n", "rotor2_n", "rotor3_n", "rotor4_n",
    "sp_rx_t_s", "sp_rx_count", "sp_rejected_count", "lockstep_timeouts",
)
"""Columns of the plant's ground-truth log, in file order (``lockstep_timeouts``: lockstep waits
that ran out of wall time so far, 0 without lockstep)."""

FLIGHT_LOG_COLUMNS: tuple[str, ...] = REQUIRED_COLUMNS
"""Columns of the companion's flight log; more may follow."""

TEXT_COLUMNS: frozenset[str] = frozenset({"mode", "phase", "status"})
"""Columns kept as text."""

_BOOL_WORDS = {"true": "1", "false": "0", "True": "1", "False": "0"}


class LogFormatError(ValueError):
    """A log file that cannot be read as the format it claims; the message says where and why."""


@dataclass(frozen=True)
class LogTable:
    """One log file read into arrays by column name (all of equal length)."""

    path: Path
    columns: tuple[str, ...]
    data: Mapping[str, np.ndarray] = field(repr=False)
    comments: tuple[str, ...] = ()
    """Comment lines without the leading ``#`` and surrounding spaces."""
    truncated_last_row: bool = False

    def __getitem__(self, name: str) -> np.ndarray:
        try:
            return self.data[name]
        except KeyError:
            raise KeyError(f"{self.path.name} has no column {name!r}; "
                           f"columns: {', '.join(self.columns)}") from None

    def __contains__(self, name: object) -> bool:
        return name in self.data

    def __len__(self) -> int:
        return len(self.data[self.columns[0]]) if self.columns else 0

    def select(self, mask: np.ndarray) -> "LogTable":
        """The rows where ``mask`` (boolean, one per row) is true."""
        m = np.asarray(mask, dtype=bool)
        if m.shape != (len(self),):
            raise ValueError(f"mask must have shape ({len(self)},), got {m.shape}")
        return LogTable(self.path, self.columns, {k: v[m] for k, v in self.data.items()},
                        self.comments, self.truncated_last_row)

    def meta(self) -> dict[str, str]:
        """``key: value`` or ``key=value`` comments as a dict (best effort, later wins)."""
        out: dict[str, str] = {}
        for line in self.comments:
            for sep in (":", "="):
                key, found, value = line.partition(sep)
                if found and key.strip() and " " not in key.strip():
                    out[key.strip()] = value.strip()
                    break
        return out


def _convert_column(path: Path, name: str, values: list[str], line_numbers: list[int]
                    ) -> np.ndarray:
    if name in TEXT_COLUMNS:
        return np.array(values, dtype=str)
    cleaned = [_BOOL_WORDS.get(v, v) if v.strip() else "nan" for v in values]
    try:
        return np.array(cleaned, dtype=float)
    except ValueError:
        for value, line_no in zip(cleaned, line_numbers):
            try:
                float(value)
            except ValueError:
                raise LogFormatError(
                    f"{path}:{line_no}: column {name!r} is not a number: {value!r}") from None
        raise


def _sidecar_lines(path: Path) -> list[str]:
    """The non-empty lines of a log's ``.meta.txt`` sidecar ([] if there is none)."""
    side = meta_path(path)
    try:
        text = side.read_text(encoding="utf-8")
    except FileNotFoundError:
        return []
    except (OSError, UnicodeDecodeError) as exc:
        raise LogFormatError(f"{side}: unreadable sidecar ({exc})") from None
    return [line.strip() for line in text.splitlines() if line.strip()]


def read_log(path: str | Path, *, required: Sequence[str] = (), kind: str = "log") -> LogTable:
    """Read a CSV log (its ``.meta.txt`` sidecar and any ``#`` lines become its comments);
    every name in ``required`` must be a column.

    ``kind`` names the format in error messages ("ground-truth log", "flight log").
    Extra columns not in ``required`` are read as numbers when they all parse, else as text.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise LogFormatError(f"{p}: no such {kind}") from None
    except UnicodeDecodeError as exc:
        raise LogFormatError(f"{p}: not a text file ({exc.reason})") from None
    ends_with_newline = text.endswith("\n")
    lines = text.splitlines()

    comments: list[str] = []
    header: list[str] | None = None
    header_line = 0
    rows: list[list[str]] = []
    row_lines: list[int] = []
    truncated = False
    reader_input = []
    for number, line in enumerate(lines, start=1):
        stripped = line.strip()
        if not stripped:
            continue
        if stripped.startswith("#"):
            comments.append(stripped.lstrip("#").strip())
            continue
        reader_input.append((number, line))
    comments += _sidecar_lines(p)

    if not reader_input:
        raise LogFormatError(f"{p}: empty {kind}: no header row")
    parsed = csv.reader([line for _, line in reader_input])
    for (number, _), fields in zip(reader_input, parsed):
        if header is None:
            header = [f.strip() for f in fields]
            header_line = number
            continue
        rows.append(fields)
        row_lines.append(number)
    assert header is not None

    if len(set(header)) != len(header):
        dup = sorted({h for h in header if header.count(h) > 1})
        raise LogFormatError(f"{p}:{header_line}: duplicate column(s) {', '.join(dup)}")
    missing = [c for c in required if c not in header]
    if missing:
        raise LogFormatError(
            f"{p}:{header_line}: not a {kind}: missing column(s) {', '.join(missing)}")

    width = len(header)
    if rows and len(rows[-1]) != width and not ends_with_newline and row_lines[-1] == len(lines):
        rows.pop()
        row_lines.pop()
        truncated = True
    for fields, number in zip(rows, row_lines):
        if len(fields) != width:
            raise LogFormatError(
                f"{p}:{number}: {len(fields)} fields, the header has {width}")

    data: dict[str, np.ndarray] = {}
    for j, name in enumerate(header):
        values = [r[j] for r in rows]
        if name in required or name in TEXT_COLUMNS:
            data[name] = _convert_column(p, name, values, row_lines)
        else:
            try:
                data[name] = _convert_column(p, name, values, row_lines)
            except LogFormatError:
                data[name] = np.array(values, dtype=str)
    return LogTable(p, tuple(header), data, tuple(comments), truncated)


def read_ground_truth(path: str | Path) -> LogTable:
    """Read a plant ground-truth log; raises :class:`LogFormatError` if it is not one."""
    table = read_log(path, required=GROUND_TRUTH_COLUMNS, kind="ground-truth log")
    t = table["t_s"]
    if t.size and np.any(np.diff(t) < 0):
        bad = int(np.flatnonzero(np.diff(t) < 0)[0]) + 1
        raise LogFormatError(f"{table.path}: t_s goes backwards at data row {bad + 1}")
    return table


def read_flight_log(path: str | Path) -> LogTable:
    """Read a companion flight log; raises :class:`LogFormatError` if it is not one."""
    return read_log(path, required=FLIGHT_LOG_COLUMNS, kind="flight log")


@dataclass(frozen=True)
class FlightTrace:
    """One flight on one time base: measured state with the companion's reference held onto it.

    Built by :func:`flight_trace`. With a ground-truth log the rows are the plant's (true state,
    plant time); without one they are the companion's own rows (its estimate of the state).
    ``phase``, ``waypoint_index`` and ``ref_ned_m`` come from the flight-log row whose
    ``vehicle_time_s`` is the latest at or before each row's time (sample and hold); rows before
    the first flight-log row have ``phase == ""`` and NaN references.
    """

    source: str
    """"ground truth" or "flight log"."""
    t_s: np.ndarray
    """Vehicle time, seconds."""
    pos_ned_m: np.ndarray
    """(n, 3) position, NED, metres."""
    vel_ned_mps: np.ndarray
    """(n, 3) velocity, NED, m/s."""
    roll_rad: np.ndarray
    pitch_rad: np.ndarray
    ref_ned_m: np.ndarray
    """(n, 3) reference position the companion was tracking, NED, metres."""
    phase: np.ndarray
    """Flight phase (str) per row."""
    waypoint_index: np.ndarray
    """Mission waypoint index per row (float; NaN outside the mission)."""

    def __len__(self) -> int:
        return int(self.t_s.size)

    def select(self, mask: np.ndarray) -> "FlightTrace":
        """The rows where ``mask`` is true."""
        m = np.asarray(mask, dtype=bool)
        return FlightTrace(self.source, self.t_s[m], self.pos_ned_m[m], self.vel_ned_mps[m],
                           self.roll_rad[m], self.pitch_rad[m], self.ref_ned_m[m],
                           self.phase[m], self.waypoint_index[m])


def _stack(table: LogTable, names: Sequence[str]) -> np.ndarray:
    return np.column_stack([table[n] for n in names]) if len(table) else np.zeros((0, len(names)))


def flight_trace(flight: LogTable, truth: LogTable | None = None) -> FlightTrace:
    """Align a companion flight log with the plant's ground truth, or use the flight log alone."""
    ref_f = _stack(flight, ("ref_n_m", "ref_e_m", "ref_d_m"))
    phase_f = flight["phase"]
    wp_f = flight["waypoint_index"]
    if truth is None:
        return FlightTrace(
            "flight log", flight["vehicle_time_s"],
            _stack(flight, ("pos_n_m", "pos_e_m", "pos_d_m")),
            _stack(flight, ("vel_n_mps", "vel_e_mps", "vel_d_mps")),
            flight["u_roll_rad"], flight["u_pitch_rad"], ref_f, phase_f, wp_f)
    t = truth["t_s"]
    vt = flight["vehicle_time_s"]
    order = np.argsort(vt, kind="stable")
    idx = np.searchsorted(vt[order], t, side="right") - 1
    held = idx >= 0
    src = order[np.clip(idx, 0, None)] if len(flight) else np.zeros(t.size, dtype=int)
    held &= len(flight) > 0
    ref = np.full((t.size, 3), np.nan)
    phase = np.full(t.size, "", dtype=object)
    wp = np.full(t.size, np.nan)
    if len(flight):
        ref[held] = ref_f[src[held]]
        phase[held] = phase_f[src[held]]
        wp[held] = wp_f[src[held]]
    return FlightTrace(
        "ground truth", t,
        _stack(truth, ("pos_n_m", "pos_e_m", "pos_d_m")),
        _stack(truth, ("vel_n_mps", "vel_e_mps", "vel_d_mps")),
        truth["roll_rad"], truth["pitch_rad"], ref, phase.astype(str), wp)
