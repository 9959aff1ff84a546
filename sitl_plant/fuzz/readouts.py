"""The plant's own account of a fuzz run, read into the report: its exit summary and handler
errors (stderr) and its ground-truth log."""

from __future__ import annotations

import csv
import math
import re
from pathlib import Path

from sitl_plant.fuzz.report import FuzzReport

_SUMMARY = {
    "received": re.compile(r"received (\d+) datagrams \((\d+) malformed"),
    "slips": re.compile(r"clock slips (\d+)"),
    "late": re.compile(r"late timers (\d+)"),
    "signing": re.compile(r"signing: (\d+) unsigned and (\d+) wrongly signed frames dropped, "
                          r"(\d+) replays refused, (\d+) let through unsigned .*?, "
                          r"(\d+) SETUP_SIGNING ignored"),
    "errors": re.compile(r"(\d+) handler errors \((.*)\)\s*$"),
}
_SIGNING_COUNTERS = ("unsigned_dropped", "bad_signature", "replayed", "unsigned_allowed",
                     "setup_signing_ignored")


def parse_stderr(text: str, report: FuzzReport) -> None:
    """Fill the report from the plant's stderr: the exit summary and handler-error lines."""
    report.handler_error_texts = [line.split(": ", 2)[-1] for line in text.splitlines()
                                  if line.startswith("sitl-plant: handler error")]
    lines = [line for line in text.splitlines() if line.startswith("sitl-plant stopped:")]
    if not lines:
        return
    summary = report.summary = lines[-1]
    if m := _SUMMARY["received"].search(summary):
        report.plant_datagrams_received, report.plant_malformed = int(m[1]), int(m[2])
    if m := _SUMMARY["slips"].search(summary):
        report.clock_slips = int(m[1])
    if m := _SUMMARY["late"].search(summary):
        report.late_timers = int(m[1])
    if m := _SUMMARY["signing"].search(summary):
        report.signing_counters = dict(zip(_SIGNING_COUNTERS, map(int, m.groups())))
    if m := _SUMMARY["errors"].search(summary):
        report.handler_errors = int(m[1])
        report.handler_error_kinds = {kind.strip(): int(count) for kind, count in
                                      re.findall(r"([^,]+?) x(\d+)", m[2])}


def check_log(path: Path, report: FuzzReport) -> None:
    """Count the ground-truth rows and those with a non-finite number (``sp_rx_t_s`` is NaN by
    design until the first setpoint is accepted)."""
    if not path.exists():
        return
    with path.open(newline="", encoding="utf-8") as f:
        rows = csv.reader(f)   # a plain CSV: the metadata is in the .meta.txt sidecar
        header = next(rows, None)
        if header is None:
            return
        rx_t, rx_n = header.index("sp_rx_t_s"), header.index("sp_rx_count")
        numeric = [i for i, name in enumerate(header) if name != "mode"]
        for row in rows:
            if len(row) != len(header):
                continue  # a cut-off last line (only if the plant died)
            report.log_rows += 1
            bad = [header[i] for i in numeric if not _finite(row[i])
                   and not (i == rx_t and row[i] == "nan" and row[rx_n] == "0")]
            if bad:
                report.log_nonfinite_rows += 1
                if not report.log_nonfinite_example:
                    report.log_nonfinite_example = f"t_s={row[0]}: {', '.join(bad)}"


def _finite(text: str) -> bool:
    try:
        return math.isfinite(float(text))
    except ValueError:
        return False
