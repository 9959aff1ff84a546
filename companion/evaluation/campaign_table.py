"""A campaign's table: one CSV row per flight, appended (and synced) as each flight finishes.

Columns: the flight's grid keys, its outcome, every figure :func:`~companion.evaluation.evaluate.
measure` returns, its cost (wall, CPU, simulated seconds) and its log files (relative to the
table). The row of a flight is written with one ``write`` of the whole line and ``fsync``, so
an interrupt leaves whole rows; a torn last line (power loss) is cut off when the table is
opened again. The column set is fixed (:data:`COLUMNS`), so every campaign's table reads the
same way; a table with other columns is refused, not mixed.

Pure functions build and parse rows; :class:`TableWriter` is the thin file shell.
"""

from __future__ import annotations

import csv
import datetime
import io
import math
import os
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

from companion.evaluation.cases import FlightResult, FlightSpec

__all__ = ["GRID_COLUMNS", "RESULT_COLUMNS", "FIGURE_COLUMNS", "LOG_COLUMNS", "COLUMNS",
           "NUMERIC_COLUMNS", "TableError", "flight_row", "format_row", "parse_table",
           "read_table", "existing_rows", "TableWriter", "status_of", "lockstep_timed_out",
           "timing_degraded"]

GRID_COLUMNS = ("key", "run_id", "case", "scenario", "mission", "profile", "controller",
                "wind_level", "airframe", "seed", "speed_factor", "lockstep")
"""What decides the flight (``key``: companion.evaluation.campaign_grid.flight_key)."""
RESULT_COLUMNS = ("status", "outcome", "attempts", "retried", "wall_s", "cpu_s", "sim_s",
                  "host", "finished_utc")
"""``status`` ok (landed and measured) or failed; ``outcome`` the companion's (landed,
aborted: ..., error: ...); ``attempts`` flown (retries included, ``retried`` says why);
``wall_s`` wall seconds, ``cpu_s`` CPU seconds of the worker and its plants, ``sim_s``
simulated seconds the plants ran; ``host`` where it flew."""
_AXES = ("n", "e", "d")
FIGURE_COLUMNS = tuple(
    [f"{k}.{a}" for k in ("rise_time_s", "lead_s", "overshoot_m", "overshoot_pct",
                          "settling_2pct_s", "settling_5cm_s", "ss_error_m", "rms_m",
                          "hold_rms_m", "max_abs_m", "vel_violation_s", "wind_force_mean_n")
     for a in _AXES]
    + ["rms_3d_m", "hold_rms_3d_m", "max_3d_m", "hold_max_3d_m", "hold_std_3d_m",
       "ss_error_3d_m", "mission_s", "disturbance_peak_m", "disturbance_recovery_s",
       "max_tilt_deg", "max_tilt_flight_deg", "final_tilt_deg", "tilt_violation_s",
       "attitude_lag_ms", "attitude_error_rms_deg", "input_peak_deg", "input_final_deg",
       "dc_final_n", "loop_rate_hz", "solve_ms_p50", "solve_ms_p99", "solve_ms_max",
       "state_age_ms_p50", "state_age_ms_p99", "missed_deadlines", "fallbacks",
       "relaxed_steps", "loop_period_ms_p50", "loop_period_ms_max", "loop_late_share",
       "timing_degraded", "sp_interval_ms_p50", "sp_interval_ms_p99", "sp_jitter_ms",
       "sp_gap_ms_max", "sp_rejected", "failsafe", "lockstep_timeouts"])
"""Every figure :func:`companion.evaluation.evaluate.measure` returns, in a fixed order
(tests/test_campaign.py holds it against a real flight's)."""
LOG_COLUMNS = ("flight_log", "truth_log", "error_log")
"""The flight's logs, relative to the table's folder ("" when the file was not written)."""
COLUMNS = GRID_COLUMNS + RESULT_COLUMNS + FIGURE_COLUMNS + LOG_COLUMNS
NUMERIC_COLUMNS = frozenset({"wind_level", "seed", "speed_factor", "attempts", "wall_s", "cpu_s",
                             "sim_s", *FIGURE_COLUMNS})


class TableError(ValueError):
    """A table that cannot be appended to (other columns, not a campaign table)."""


def status_of(result: FlightResult) -> str:
    """``ok`` for a flight that landed and was measured, else ``failed``."""
    return "ok" if result.outcome == "landed" and result.ok else "failed"


def _row_number(row: Mapping[str, str], column: str) -> float:
    try:
        return float(row.get(column) or "nan")
    except ValueError:
        return math.nan


def lockstep_timed_out(row: Mapping[str, str]) -> bool:
    """A lockstep flight whose plant ran free for a while (``lockstep_timeouts`` > 0): not the
    flight its seed names, so the report marks it and leaves it out of the statistics."""
    return row.get("lockstep") == "1" and _row_number(row, "lockstep_timeouts") > 0


def timing_degraded(row: Mapping[str, str]) -> bool:
    """A flight without lockstep whose control loop was starved (``timing_degraded``). In
    lockstep the loop's periods are on the plant's clock, which waits: only a lockstep timeout
    (:func:`lockstep_timed_out`) says anything about its timing."""
    return row.get("lockstep") != "1" and _row_number(row, "timing_degraded") > 0


def _number(value: object) -> str:
    if isinstance(value, bool):
        return str(int(value))
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return "nan" if math.isnan(value) else f"{value:.10g}"
    return str(value)


def _relative(path: str, base_dir: Path) -> str:
    if not path or not Path(path).exists():
        return ""
    try:
        return os.path.relpath(path, base_dir)
    except ValueError:  # another drive
        return path


def flight_row(key: str, result: FlightResult, base_dir: Path,
               finished: datetime.datetime | None = None) -> dict[str, str]:
    """The table row of a finished flight (every value as its CSV text); log paths relative to
    ``base_dir`` (the table's folder)."""
    spec: FlightSpec = result.spec
    case = spec.definition
    s = result.summary or {}
    when = finished or datetime.datetime.now(datetime.timezone.utc)
    row = {"key": key, "run_id": spec.run_id, "case": spec.case, "scenario": case.scenario,
           "mission": case.mission, "profile": case.profile, "controller": spec.controller,
           "wind_level": _number(float(spec.wind_level)), "airframe": spec.airframe,
           "seed": str(spec.seed), "speed_factor": _number(float(spec.speed_factor)),
           "lockstep": str(int(spec.lockstep)),
           "status": status_of(result), "outcome": result.outcome,
           "attempts": str(s.get("attempts", 1)), "retried": " | ".join(s.get("retried", [])),
           "wall_s": _number(float(result.wall_s)),
           "cpu_s": _number(float(s.get("cpu_s", math.nan))),
           "sim_s": _number(float(s.get("sim_s", math.nan))), "host": str(s.get("host", "")),
           "finished_utc": when.strftime("%Y-%m-%dT%H:%M:%SZ"),
           "flight_log": _relative(result.flight_log, base_dir),
           "truth_log": _relative(result.truth_log, base_dir),
           "error_log": _relative(str(s.get("error_log", "")), base_dir)}
    for col in ("scenario", "mission", "profile"):  # user files by name, not this machine's path
        if os.path.isabs(row[col]):
            row[col] = Path(row[col]).name
    for col in FIGURE_COLUMNS:
        row[col] = _number(float(result.metrics[col])) if col in result.metrics else "nan"
    return row


def format_row(row: Mapping[str, str], columns: Sequence[str] = COLUMNS) -> str:
    """One CSV line (with its newline) of ``row`` in ``columns`` order: line breaks inside a
    value become spaces, so every row is one line of the file."""
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerow(
        [" ".join(str(row.get(c, "")).splitlines()) for c in columns])
    return buf.getvalue()


def parse_table(text: str) -> tuple[list[str], list[dict[str, str]], int]:
    """(header, rows, length of the whole rows in characters) of a table's text. A last line
    without its newline, or with the wrong number of fields, is torn and left out."""
    if not text:
        return [], [], 0
    lines = text.splitlines(keepends=True)
    header = next(csv.reader([lines[0]]))
    rows: list[dict[str, str]] = []
    good = len(lines[0]) if lines[0].endswith("\n") else 0
    for line in lines[1:]:
        fields = next(csv.reader([line]), [])
        if not line.endswith("\n") or len(fields) != len(header):
            break
        rows.append(dict(zip(header, fields)))
        good += len(line)
    return header, rows, good


def read_table(path: str | Path) -> list[dict[str, str]]:
    """The whole rows of a campaign table; TableError if it is not one."""
    p = Path(path)
    try:
        text = p.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise TableError(f"{p}: cannot read it ({exc})") from None
    header, rows, _ = parse_table(text)
    missing = [c for c in GRID_COLUMNS + ("status", "outcome") if c not in header]
    if missing:
        raise TableError(f"{p.name}: not a campaign table (no column {missing[0]!r})")
    return rows


def existing_rows(path: str | Path, columns: Sequence[str] = COLUMNS) -> list[dict[str, str]]:
    """The whole rows of the table at ``path`` ([] if there is none); TableError if it has
    other columns than ``columns``. Changes nothing."""
    p = Path(path)
    if not p.exists() or p.stat().st_size == 0:
        return []
    try:
        text = p.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise TableError(f"{p}: cannot read it ({exc})") from None
    header, rows, _ = parse_table(text)
    if tuple(header) != tuple(columns):
        extra = sorted(set(header) ^ set(columns))
        raise TableError(f"{p.name} has other columns than this version writes "
                         f"(e.g. {(extra or header)[:1]}): use another --out")
    return rows


class TableWriter:
    """Append rows to a campaign table: creates it with its header, or opens an existing one
    (same columns, torn last line cut off)."""

    def __init__(self, path: str | Path, columns: Sequence[str] = COLUMNS) -> None:
        self.path = Path(path)
        self.columns = tuple(columns)
        self.rows: list[dict[str, str]] = []
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if self.path.exists() and self.path.stat().st_size > 0:
            self.rows = existing_rows(self.path, self.columns)
            text = self.path.read_text()
            _, _, good = parse_table(text)
            if good < len(text):
                with open(self.path, "r+b") as f:
                    f.truncate(len(text[:good].encode()))
        else:
            self._write(format_row(dict(zip(self.columns, self.columns)), self.columns))

    def _write(self, line: str) -> None:
        fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        try:
            os.write(fd, line.encode())
            os.fsync(fd)
        finally:
            os.close(fd)

    def append(self, row: Mapping[str, str]) -> None:
        """Write one row (a whole line, synced)."""
        self._write(format_row(row, self.columns))
        self.rows.append(dict(row))

    def rewrite(self, keep: Iterable[Mapping[str, str]]) -> None:
        """Replace the table by its header and ``keep`` (atomically: a new file renamed over)."""
        rows = [dict(r) for r in keep]
        tmp = self.path.with_suffix(self.path.suffix + ".tmp")
        tmp.write_text(format_row(dict(zip(self.columns, self.columns)), self.columns)
                       + "".join(format_row(r, self.columns) for r in rows))
        os.replace(tmp, self.path)
        self.rows = rows
