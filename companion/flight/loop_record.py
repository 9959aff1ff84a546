"""What the flight loop records: per-step timings summarised as :class:`LoopStats`, the
flight-log row of a step, and the :class:`FlightStatus` a UI shows."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from companion.flight.flightlog import FlightLogRow

NAN3 = (math.nan, math.nan, math.nan)


@dataclass(frozen=True)
class LoopStats:
    steps: int
    rate_hz: float
    """Control steps per second of the flight's clock."""
    rate_wall_hz: float
    """Control steps per wall second."""
    missed_deadlines: int
    solve_ms_p50: float
    solve_ms_p99: float
    solve_ms_max: float
    state_age_ms_p50: float
    state_age_ms_p99: float
    period_ms_p50: float
    period_ms_p99: float
    """Time between consecutive control steps, ms of the flight's clock."""
    fallbacks: int
    carried_states: int = 0
    """Steps with no new state sample since the last one: the last state was carried over."""


@dataclass(frozen=True)
class FlightStatus:
    """What a UI shows, refreshed every control step."""
    t_s: float
    phase: str
    stage: str
    mode: str
    armed: bool | None
    link: str
    pos_ned_m: tuple[float, float, float]
    vel_ned_mps: tuple[float, float, float]
    ref_ned_m: tuple[float, float, float]
    sp_roll_deg: float
    sp_pitch_deg: float
    sp_yaw_deg: float
    sp_thrust_norm: float
    dist_ned_mps2: tuple[float, float, float]
    solve_ms_p50: float
    solve_ms_p99: float
    rate_hz: float
    missed_deadlines: int
    state_age_ms: float
    waypoint_index: int
    waypoint_count: int
    mission_t_s: float
    mission_duration_s: float
    controller: str
    status: str
    events: tuple[str, ...]


@dataclass
class LoopRecord:
    """Timings of the control steps, ms of the flight's clock (solve times in wall ms)."""

    solve_ms: list[float] = field(default_factory=list)
    state_age_ms: list[float] = field(default_factory=list)
    periods_ms: list[float] = field(default_factory=list)
    steps: int = 0
    missed: int = 0
    fallbacks: int = 0

    def controlled(self, solve_ms: float, age_ms: float, period_ms: float) -> None:
        """One step that computed (or tried to compute) a setpoint."""
        self.steps += 1
        if math.isfinite(solve_ms):
            self.solve_ms.append(solve_ms)
        self.state_age_ms.append(age_ms)
        if math.isfinite(period_ms):
            self.periods_ms.append(period_ms)

    def recent_rate_hz(self, steps: int = 100) -> float:
        return 1e3 / _percentile(self.periods_ms[-steps:], 50) if self.periods_ms else math.nan

    def stats(self, wall_per_clock_s: float, carried_states: int) -> LoopStats:
        rate_hz = 1e3 / _percentile(self.periods_ms, 50) if self.periods_ms else math.nan
        return LoopStats(
            steps=self.steps, rate_hz=rate_hz, rate_wall_hz=rate_hz / wall_per_clock_s,
            missed_deadlines=self.missed,
            solve_ms_p50=_percentile(self.solve_ms, 50), solve_ms_p99=_percentile(self.solve_ms, 99),
            solve_ms_max=max(self.solve_ms) if self.solve_ms else math.nan,
            state_age_ms_p50=_percentile(self.state_age_ms, 50),
            state_age_ms_p99=_percentile(self.state_age_ms, 99),
            period_ms_p50=_percentile(self.periods_ms, 50),
            period_ms_p99=_percentile(self.periods_ms, 99),
            fallbacks=self.fallbacks, carried_states=carried_states)


def log_row(t: float, state: Any, phase: str, mode: str, ref: np.ndarray, yaw: float, wp: int,
            u: np.ndarray, sp: Any, out: Any, solve_ms: float, age_ms: float, missed: bool,
            period_ms: float, sent: bool, status: str, attitude: Any,
            vel_bias_mps: np.ndarray) -> FlightLogRow:
    """The flight-log row of one control step (flight time ``t``, s; yaw in rad; the velocity
    bias removed before the controller, NED m/s)."""
    dist = out.disturbance_mps2 if out is not None and out.disturbance_mps2 is not None \
        else np.full(3, math.nan)
    return FlightLogRow(
        t_s=t, vehicle_time_s=state.vehicle_time_s, phase=phase, mode=mode,
        pos_ned_m=tuple3(state.pos_ned_m), vel_ned_mps=tuple3(state.vel_ned_mps),
        ref_ned_m=tuple3(ref[:3]), ref_yaw_deg=math.degrees(yaw),
        u=tuple3(u),
        sp_roll_deg=sp.roll_deg if sp else math.nan,
        sp_pitch_deg=sp.pitch_deg if sp else math.nan,
        sp_yaw_deg=sp.yaw_deg if sp else math.nan,
        sp_thrust_norm=sp.thrust_norm if sp else math.nan,
        solve_ms=solve_ms, iterations=out.iterations if out is not None else 0,
        status=status, fallback=bool(out.fallback) if out is not None else False,
        dist_ned_mps2=tuple3(dist), state_age_ms=age_ms, missed_deadline=bool(missed),
        waypoint_index=wp,
        attitude_deg=(attitude.roll_deg, attitude.pitch_deg, attitude.yaw_deg) if attitude else NAN3,
        loop_period_ms=period_ms, sent=sent, vel_bias_ned_mps=tuple3(vel_bias_mps))


def _percentile(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else math.nan


def tuple3(a: Any) -> tuple[float, float, float]:
    """Three Python floats from an array-like."""
    return (float(a[0]), float(a[1]), float(a[2]))
