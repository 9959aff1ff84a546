"""Attitude step responses as PX4's probe measures them, and a replay of a recorded probe.

The probe (PX4's recorded run: ``sitl_plant/reference/``, made by ``att_step.py``) streams
SET_ATTITUDE_TARGET at 50 Hz — 1.6 s idle, a 1.6 s climb at thrust 0.62, 1.0 s at the hover
thrust, then roll steps +A, −A, 0 and pitch steps +A, −A, 0 of ``hold`` s each — and records
ATTITUDE. A step's figures count from the setpoint change: t10, t63, t90 (ms to 10, 63, 90 % of
the step) and the overshoot (% of the step).

Pure: a probe record in, figures out; ``replay`` flies a record's setpoints through a
:class:`~sitl_plant.plant.Plant` on simulated time.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

CLIMB_THRUST = 0.62
"""The probe's climb thrust, normalised."""
CLIMB_S = 1.6
HOVER_BEFORE_STEPS_S = 1.0
PROBE_HOVER_THRUST = 0.49
"""The probe's hover thrust in the recorded runs (its fourth argument)."""
REFERENCE_AMPLITUDES_DEG = (10, 25)
"""Step amplitudes of PX4 SITL's recorded probe runs (SIH quadx, PX4 a70a558, defaults)."""


@dataclass(frozen=True)
class ProbeRecord:
    """A probe run: setpoints sent and attitude received, on one time base (s)."""

    setpoints: np.ndarray
    """(n, 3): t_s, roll_deg, pitch_deg of each SET_ATTITUDE_TARGET sent."""
    attitude: np.ndarray
    """(m, 3): t_s, roll_deg, pitch_deg of each ATTITUDE received."""


@dataclass(frozen=True)
class Step:
    t_s: float
    """When the new setpoint was first sent."""
    axis: int
    """0 roll, 1 pitch."""
    start_deg: float
    target_deg: float


@dataclass(frozen=True)
class StepFigures:
    t10_ms: float
    t63_ms: float
    t90_ms: float
    overshoot_pct: float


def reference_record(amplitude_deg: int = 10) -> ProbeRecord:
    """PX4 SITL's first recorded probe run at ``amplitude_deg`` (10 or 25): the one the plant's
    replay flies."""
    return reference_records(amplitude_deg)[0]


def reference_records(amplitude_deg: int = 10) -> list[ProbeRecord]:
    """Every recorded PX4 SITL probe run at ``amplitude_deg``, the first one first."""
    if amplitude_deg not in REFERENCE_AMPLITUDES_DEG:
        raise ValueError(f"no PX4 reference at {amplitude_deg} deg "
                         f"(recorded: {REFERENCE_AMPLITUDES_DEG})")
    folder = resources.files("sitl_plant") / "reference"
    names = sorted(f.name for f in folder.iterdir()
                   if f.name.startswith(f"attitude-steps-{amplitude_deg}deg-px4-sih"))
    records = []
    for name in names:
        with resources.as_file(folder / name) as path:
            records.append(read_probe_csv(path))
    return records


def figures_of(record: ProbeRecord) -> list[StepFigures]:
    """Each step's figures in a probe run."""
    steps = probe_steps(record)
    hold = hold_of(steps)
    return [step_figures(record.attitude, step, hold) for step in steps]


def median_figures(records: list[ProbeRecord]) -> tuple[list[StepFigures], list[StepFigures],
                                                        list[StepFigures]]:
    """Per step: the median, the smallest and the largest figure over several runs of the same
    probe (runs of one vehicle differ by a sample or two of ATTITUDE)."""
    table = np.array([[[f.t10_ms, f.t63_ms, f.t90_ms, f.overshoot_pct] for f in figures_of(r)]
                      for r in records])
    def rows(values: np.ndarray) -> list[StepFigures]:
        return [StepFigures(*map(float, row)) for row in values]
    return rows(np.median(table, axis=0)), rows(table.min(axis=0)), rows(table.max(axis=0))


def read_probe_csv(path: str | Path) -> ProbeRecord:
    """A probe CSV (``t_s,kind,roll_deg,pitch_deg``, kind ``sp`` or ``att``); ValueError naming
    the line if it is malformed."""
    rows: dict[str, list[tuple[float, float, float]]] = {"sp": [], "att": []}
    with open(path, newline="") as fh:
        reader = csv.reader(fh)
        header = next(reader, None)
        if header != ["t_s", "kind", "roll_deg", "pitch_deg"]:
            raise ValueError(f"{path}: not a probe CSV (header {header!r})")
        for line, row in enumerate(reader, start=2):
            try:
                t, kind, roll, pitch = row
                values = (float(t), float(roll), float(pitch))
            except ValueError:
                raise ValueError(f"{path}:{line}: malformed row {row!r}") from None
            if kind not in rows or not all(math.isfinite(v) for v in values):
                raise ValueError(f"{path}:{line}: malformed row {row!r}")
            rows[kind].append(values)
    if not rows["sp"] or not rows["att"]:
        raise ValueError(f"{path}: needs both setpoint and attitude rows")
    return ProbeRecord(np.array(rows["sp"]), np.array(rows["att"]))


def probe_steps(record: ProbeRecord) -> list[Step]:
    """The steps of a probe run: every change of the roll or pitch setpoint."""
    sp = record.setpoints
    steps = []
    for i in range(1, len(sp)):
        for axis in (0, 1):
            if sp[i, 1 + axis] != sp[i - 1, 1 + axis]:
                steps.append(Step(float(sp[i, 0]), axis, float(sp[i - 1, 1 + axis]),
                                  float(sp[i, 1 + axis])))
    return steps


def step_figures(attitude: np.ndarray, step: Step, hold_s: float) -> StepFigures:
    """t10/t63/t90 and overshoot of one step in an attitude trace ((m, 3): t_s, roll, pitch in
    deg), over ``[step.t_s, step.t_s + hold_s)``; NaN times where the trace never gets there."""
    window = (attitude[:, 0] >= step.t_s) & (attitude[:, 0] < step.t_s + hold_s)
    t = attitude[window, 0] - step.t_s
    fraction = (attitude[window, 1 + step.axis] - step.start_deg) / (step.target_deg - step.start_deg)

    def first_ms(level: float) -> float:
        reached = fraction >= level
        return float(t[np.argmax(reached)] * 1e3) if reached.any() else math.nan

    overshoot = max(0.0, (float(fraction.max()) - 1.0) * 100.0) if fraction.size else math.nan
    return StepFigures(first_ms(0.1), first_ms(0.63), first_ms(0.9), overshoot)


def hold_of(steps: list[Step]) -> float:
    """The probe's hold per step (s): the median spacing of the steps."""
    return float(np.median(np.diff([s.t_s for s in steps])))


def thrust_at(t_s: float, first_step_s: float, hover_thrust: float = PROBE_HOVER_THRUST) -> float:
    """The probe's thrust setpoint at ``t_s`` (its recorded CSV has no thrust column)."""
    if t_s < first_step_s - HOVER_BEFORE_STEPS_S - CLIMB_S:
        return 0.0
    if t_s < first_step_s - HOVER_BEFORE_STEPS_S:
        return CLIMB_THRUST
    return hover_thrust


def attitude_rms_deg(reference: np.ndarray, trace: np.ndarray, t0_s: float,
                     t1_s: float) -> tuple[float, float]:
    """RMS (roll, pitch) difference (deg) of ``trace`` against ``reference`` over [t0, t1), at the
    reference's sample times (the trace interpolated linearly)."""
    ref = reference[(reference[:, 0] >= t0_s) & (reference[:, 0] < t1_s)]
    return tuple(float(np.sqrt(np.mean((np.interp(ref[:, 0], trace[:, 0], trace[:, k])
                                        - ref[:, k]) ** 2))) for k in (1, 2))  # type: ignore[return-value]
