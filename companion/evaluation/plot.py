"""`companion plot LOG`: a flight in the style of the paper's Fig. 4, and its step-response figures.

The figure has two columns like the paper's Fig. 4: (A) positions north, east and up with the
reference; (B) the controller's inputs roll, pitch and Δc (thrust minus weight). Time is vehicle
time from the start of the mission (the paper's t = 0); the mission phase is shaded. With
``--truth`` the positions drawn and measured are the plant's ground truth (what really
happened); the companion's own estimate is drawn thin beside it.

Only matplotlib's object API with the Agg canvas is used: no display, no pyplot global state.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from companion.evaluation.logs import (FlightTrace, LogFormatError, LogTable, flight_trace,
                            read_flight_log, read_ground_truth)
from companion.evaluation.metrics import AXES, FlightMetrics, flight_metrics

__all__ = [
    "POSITION_PANELS",
    "INPUT_PANELS",
    "analyse",
    "trace_metrics",
    "mission_start_s",
    "flight_figure",
    "plot_flight",
    "save_figure",
    "metrics_table",
    "step_start_s",
    "cases_figure",
    "controllers_figure",
    "main",
]

POSITION_PANELS = ("north [m]", "east [m]", "up [m]")
"""Y labels of the position panels (column A)."""
INPUT_PANELS = ("roll φ [deg]", "pitch θ [deg]", "Δc [N]")
"""Y labels of the input panels (column B)."""

_UP = np.array([1.0, 1.0, -1.0])  # NED -> north, east, up


def trace_metrics(trace: FlightTrace, *, settling_band: str = "2%",
                  tilt_limit_deg: float = 30.0, velocity_limit_mps: float = 2.0,
                  disturbance_onsets_s: tuple[float, ...] = ()) -> FlightMetrics:
    """:func:`companion.evaluation.metrics.flight_metrics` of a trace."""
    return flight_metrics(trace.t_s, trace.pos_ned_m, trace.vel_ned_mps, trace.roll_rad,
                          trace.pitch_rad, trace.ref_ned_m, trace.phase, trace.waypoint_index,
                          source=trace.source, settling_band=settling_band,
                          tilt_limit_rad=math.radians(tilt_limit_deg),
                          velocity_limit_mps=velocity_limit_mps,
                          disturbance_onsets_s=disturbance_onsets_s)


def analyse(flight: LogTable, truth: LogTable | None = None, *, settling_band: str = "2%",
            tilt_limit_deg: float = 30.0, velocity_limit_mps: float = 2.0) -> FlightMetrics:
    """Metrics of a flight, measured on the ground truth when given, else on the flight log."""
    return trace_metrics(flight_trace(flight, truth), settling_band=settling_band,
                         tilt_limit_deg=tilt_limit_deg, velocity_limit_mps=velocity_limit_mps)


def mission_start_s(flight: LogTable) -> float:
    """Vehicle time of the first mission row (t = 0 of the plots); the first row if none."""
    t = flight["vehicle_time_s"]
    if t.size == 0:
        return 0.0
    mission = np.flatnonzero(flight["phase"] == "mission")
    return float(t[mission[0]] if mission.size else t[0])


def _phase_span(flight: LogTable, name: str, t0: float) -> tuple[float, float] | None:
    idx = np.flatnonzero(flight["phase"] == name)
    if idx.size == 0:
        return None
    t = flight["vehicle_time_s"]
    return float(t[idx[0]] - t0), float(t[idx[-1]] - t0)


def _airborne_window(flight: LogTable, t0: float) -> tuple[float, float]:
    t = flight["vehicle_time_s"] - t0
    flying = np.isin(flight["phase"], ["takeoff", "mission", "land"])
    if not flying.any():
        return (float(t[0]), float(t[-1])) if t.size else (0.0, 1.0)
    return float(t[flying][0]), float(t[flying][-1])


def flight_figure(flight: LogTable, truth: LogTable | None = None, *, title: str | None = None
                  ) -> Figure:
    """The Fig. 4-style figure of one flight (3 × 2 panels), not yet saved."""
    fig = Figure(figsize=(11.0, 7.5), layout="constrained")
    axes = fig.subplots(3, 2, sharex=True)
    t0 = mission_start_s(flight)
    tf = flight["vehicle_time_s"] - t0
    ref = np.column_stack([flight[f"ref_{a}_m"] for a in AXES]) * _UP
    est = np.column_stack([flight[f"pos_{a}_m"] for a in AXES]) * _UP
    mission = _phase_span(flight, "mission", t0)
    for k, label in enumerate(POSITION_PANELS):
        ax = axes[k, 0]
        if truth is not None:
            tt = truth["t_s"] - t0
            true_pos = truth[f"pos_{AXES[k]}_m"] * _UP[k]
            ax.plot(tt, true_pos, color="C0", lw=1.4, label="position (plant truth)")
            ax.plot(tf, est[:, k], color="C0", lw=0.7, ls=":", label="companion estimate")
        else:
            ax.plot(tf, est[:, k], color="C0", lw=1.4, label="position")
        ax.plot(tf, ref[:, k], color="k", lw=1.0, ls="--", label="reference")
        ax.set_ylabel(label)
    inputs = (np.degrees(flight["u_roll_rad"]), np.degrees(flight["u_pitch_rad"]),
              flight["u_dc_n"])
    for k, (label, values) in enumerate(zip(INPUT_PANELS, inputs)):
        axes[k, 1].plot(tf, values, color=f"C{k + 1}", lw=1.2)
        axes[k, 1].set_ylabel(label)
    lo, hi = _airborne_window(flight, t0)
    for ax in axes.flat:
        ax.grid(True, lw=0.4, alpha=0.5)
        if mission is not None:
            ax.axvspan(*mission, color="0.9", zorder=0)
        ax.set_xlim(lo, hi)
    axes[0, 0].set_title("A. position")
    axes[0, 1].set_title("B. inputs from the controller")
    axes[0, 0].legend(loc="best", fontsize=8)
    for ax in axes[-1]:
        ax.set_xlabel("time from mission start [s] (mission shaded)")
    fig.suptitle(title if title is not None else _default_title(flight, truth))
    return fig


def _default_title(flight: LogTable, truth: LogTable | None) -> str:
    meta = flight.meta()
    parts = [flight.path.name, f"controller {meta.get('controller', '?')}"]
    if truth is not None:
        scenario = truth.meta().get("scenario")
        if scenario:
            parts.append(f"wind {scenario}")
    return " · ".join(parts)


def save_figure(fig: Figure, png_path: str | Path, *, dpi: int = 110) -> Path:
    """Write a figure as PNG through the Agg canvas; creates the folder."""
    path = Path(png_path)
    path.parent.mkdir(parents=True, exist_ok=True)
    FigureCanvasAgg(fig)  # attach an Agg canvas: no display, no pyplot
    fig.savefig(path, dpi=dpi)
    return path


def plot_flight(log_path: str | Path, png_path: str | Path, *,
                truth_path: str | Path | None = None) -> Path:
    """Plot a companion flight log (with the plant's ground truth if given) to ``png_path``.

    Raises :class:`companion.evaluation.logs.LogFormatError` on a malformed log. Returns the PNG path.
    """
    flight = read_flight_log(log_path)
    truth = read_ground_truth(truth_path) if truth_path is not None else None
    return save_figure(flight_figure(flight, truth), png_path)


def step_start_s(flight: LogTable) -> float:
    """Vehicle time at which the mission's second waypoint became the target (the paper's
    t = 0: the step); the mission start if the mission has one waypoint."""
    t = flight["vehicle_time_s"]
    mission = np.flatnonzero(flight["phase"] == "mission")
    if mission.size == 0:
        return mission_start_s(flight)
    wp = flight["waypoint_index"][mission]
    later = np.flatnonzero(wp != wp[0])
    return float(t[mission[later[0]]] if later.size else t[mission[0]])


def _origin_s(flight: LogTable, origin: str) -> float:
    if origin == "mission":
        return mission_start_s(flight)
    if origin == "step":
        return step_start_s(flight)
    raise ValueError(f"origin must be 'mission' or 'step', got {origin!r}")


_ORIGIN_LABEL = {"mission": "time from mission start [s]",
                 "step": "time from the step [s] (the paper's t = 0)"}


def _view(flight: LogTable, t: np.ndarray, origin: str) -> tuple[float, np.ndarray]:
    """(t0, mask) of the rows to draw: from 0.5 s before the mission to its end; no rows if
    the flight never reached its mission (an aborted climb is not drawn as a mission)."""
    t0 = _origin_s(flight, origin)
    tf = flight["vehicle_time_s"]
    mission = flight["phase"] == "mission"
    if not mission.any():
        return t0, np.zeros(np.shape(t), dtype=bool)
    first, last = float(tf[mission][0]), float(tf[mission][-1])
    return t0, (t >= first - 0.5) & (t <= last)


def _mission_view(flight: LogTable, truth: LogTable | None, origin: str = "mission"):
    """(t from the origin, position N/E/up, reference N/E/up) over the mission."""
    trace = flight_trace(flight, truth)
    t0, view = _view(flight, trace.t_s, origin)
    return (trace.t_s - t0)[view], (trace.pos_ned_m * _UP)[view], (trace.ref_ned_m * _UP)[view]


WIND_PANEL = "wind force [N]"
"""Y label of the disturbance row of the position figure (from the plant's truth)."""


def cases_figure(columns: Sequence[tuple[str, LogTable, LogTable | None]], what: str, *,
                 origin: str = "step") -> Figure:
    """One column per flight (e.g. the paper's three wind cases), Fig. 4 style.

    ``what`` is ``"positions"`` (Fig. 4 A: north, east, up with the reference, and the wind
    force the plant applied, from its ground truth) or ``"inputs"`` (Fig. 4 B: roll, pitch, Δc
    from the controller). Time from ``origin``: ``"step"`` (the paper's t = 0) or
    ``"mission"``.
    """
    if what not in ("positions", "inputs"):
        raise ValueError(f"what must be 'positions' or 'inputs', got {what!r}")
    with_wind = what == "positions" and all(truth is not None for _, _, truth in columns)
    rows = 4 if with_wind else 3
    ncol = max(len(columns), 1)
    fig = Figure(figsize=(4.0 * ncol, 2.3 * rows + 0.5), layout="constrained")
    axes = fig.subplots(rows, ncol, sharex="col", squeeze=False)
    for j, (title, flight, truth) in enumerate(columns):
        if what == "positions":
            t, pos, ref = _mission_view(flight, truth, origin)
            for k in range(3):
                axes[k, j].plot(t, pos[:, k], color="C0", lw=1.3, label="position")
                axes[k, j].plot(t, ref[:, k], color="k", lw=0.9, ls="--", label="reference")
            if with_wind:
                assert truth is not None
                t0, view = _view(flight, truth["t_s"], origin)
                for k, (axis, sign) in enumerate(zip(("north", "east", "up"), _UP)):
                    name = f"wind_force_{AXES[k]}_n"
                    axes[3, j].plot(truth["t_s"][view] - t0, sign * truth[name][view],
                                    color=f"C{k + 4}", lw=1.0, label=axis)
        else:
            tf = flight["vehicle_time_s"]
            t0, view = _view(flight, tf, origin)
            values = (np.degrees(flight["u_roll_rad"]), np.degrees(flight["u_pitch_rad"]),
                      flight["u_dc_n"])
            for k in range(3):
                axes[k, j].plot(tf[view] - t0, values[k][view], color=f"C{k + 1}", lw=1.2)
        axes[0, j].set_title(title)
        axes[-1, j].set_xlabel(_ORIGIN_LABEL[origin])
        for ax in axes[:, j]:
            ax.grid(True, lw=0.4, alpha=0.5)
    labels = POSITION_PANELS + ((WIND_PANEL,) if with_wind else ()) if what == "positions" \
        else INPUT_PANELS
    for k, label in enumerate(labels):
        axes[k, 0].set_ylabel(label)
    if what == "positions" and columns:
        axes[0, 0].legend(loc="best", fontsize=8)
        if with_wind:
            axes[3, 0].legend(loc="best", fontsize=8)
    fig.suptitle("A. position (plant truth) and wind per case" if what == "positions"
                 else "B. inputs from the controller per wind case")
    return fig


def controllers_figure(runs: Sequence[tuple[str, LogTable, LogTable | None]], *,
                       quantity: str, title: str, origin: str = "mission") -> Figure:
    """Several controllers on one case, overlaid: ``quantity`` ``"position"`` (with the
    reference) or ``"error"`` (position − reference, north/east/up, cm). Time from
    ``origin`` (``"mission"`` start or the ``"step"``)."""
    if quantity not in ("position", "error"):
        raise ValueError(f"quantity must be 'position' or 'error', got {quantity!r}")
    fig = Figure(figsize=(10.0, 7.5), layout="constrained")
    axes = fig.subplots(3, 1, sharex=True)
    for i, (label, flight, truth) in enumerate(runs):
        t, pos, ref = _mission_view(flight, truth, origin)
        for k in range(3):
            if quantity == "position":
                axes[k].plot(t, pos[:, k], color=f"C{i}", lw=1.1, label=label)
                if i == 0:
                    axes[k].plot(t, ref[:, k], color="k", lw=0.9, ls="--", label="reference")
            else:
                axes[k].plot(t, 100.0 * (pos[:, k] - ref[:, k]), color=f"C{i}", lw=0.9,
                             label=label)
    names = POSITION_PANELS if quantity == "position" else (
        "north error [cm]", "east error [cm]", "up error [cm]")
    for ax, name in zip(axes, names):
        ax.set_ylabel(name)
        ax.grid(True, lw=0.4, alpha=0.5)
    axes[0].legend(loc="best", fontsize=8, ncol=min(len(runs) + 1, 5))
    axes[-1].set_xlabel(_ORIGIN_LABEL[origin])
    fig.suptitle(title)
    return fig


def _fmt(value: float, unit: str = "", digits: int = 3) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "—"
    return f"{value:.{digits}f}{unit}"


def metrics_table(fm: FlightMetrics) -> str:
    """Per-axis step-response and error figures as an aligned text table."""
    head = ("axis", "rise 10-90% [s]", "overshoot [m]", f"settle {fm.settling_band} [s]",
            "ss error [m]", "RMS [m]", "max [m]")
    rows = [head]
    for a in fm.axes:
        rows.append((a.axis, _fmt(a.rise_time_s, digits=2), _fmt(a.overshoot_m),
                     _fmt(a.settling_time_s, digits=2), _fmt(a.steady_state_error_m, digits=4),
                     _fmt(a.rms_m), _fmt(a.max_abs_m)))
    widths = [max(len(r[i]) for r in rows) for i in range(len(head))]
    lines = ["  ".join(c.rjust(w) for c, w in zip(r, widths)) for r in rows]
    lines.append(f"measured on: {fm.source}; mission {fm.mission_s:.1f} s; "
                 f"3-D RMS {_fmt(fm.rms_3d_m)} m; max tilt {_fmt(fm.max_tilt_deg, digits=1)} deg")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """``companion plot LOG [-o PNG] [--truth TRUTH.csv] [--settling-band 2%|5cm]``."""
    parser = argparse.ArgumentParser(
        prog="companion plot",
        description="Plot a flight log in the style of the paper's Fig. 4 and print its "
                    "rise time, overshoot, settling time, steady-state and RMS error per axis.")
    parser.add_argument("log", type=Path, help="companion flight log (CSV)")
    parser.add_argument("-o", "--output", type=Path, default=None,
                        help="PNG to write (default: the log's name with .png)")
    parser.add_argument("--truth", type=Path, default=None,
                        help="the plant's ground-truth log: measure on it instead of the "
                             "companion's estimate")
    parser.add_argument("--settling-band", choices=("2%", "5cm"), default="2%",
                        help="settling band: 2%% of the step, or ±5 cm (default 2%%)")
    args = parser.parse_args(argv)
    png = args.output if args.output is not None else args.log.with_suffix(".png")
    try:
        flight = read_flight_log(args.log)
        truth = read_ground_truth(args.truth) if args.truth is not None else None
    except LogFormatError as exc:
        print(f"companion plot: {exc}", file=sys.stderr)
        return 2
    save_figure(flight_figure(flight, truth), png)
    print(metrics_table(analyse(flight, truth, settling_band=args.settling_band)))
    print(f"wrote {png}")
    return 0
