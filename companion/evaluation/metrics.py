"""Flight metrics: step response, tracking error, limits, timing — pure functions on arrays.

Every function takes numpy arrays (times in seconds, positions in metres, angles in radians) and
returns plain floats or frozen dataclasses; nothing here reads files, clocks or randomness.
Times need not be uniformly spaced: averages and durations weight each sample by the time it is
held (sample-and-hold, the way a logger sees a signal), so a log decimated unevenly still gives
the same answer.

Conventions
-----------
- A *step* goes from ``initial`` to ``final``; ``y`` is the response sampled at ``t_s``.
- Rise time is the 10–90 % rise time: the time between the true crossing of the 10 % level and
  the first crossing of the 90 % level after it, with linear interpolation between samples. The
  10 % crossing is searched wherever it falls, before the step too: a controller that previews
  the reference starts early, and the window passed in must reach back before the step (the
  previous segment) for it to be seen. How early is its own figure, the *lead*: the time from
  the 10 % crossing to the step (positive when the response had moved before the step,
  negative when it trailed it). A window that is past 10 % from its first sample does not
  show the crossing: rise time and lead are NaN, never the window's first sample.
- Overshoot is the largest excursion past ``final`` in the direction of the step, from the
  step (or the 10 % crossing, if earlier) up to the onset of a disturbance event if one is
  given: metres, and per cent of the step size. No excursion past ``final`` gives 0.
- A disturbance event (a gust) is measured from its onset: the peak error and the recovery
  time, until the error is back in the band for good.
- Settling time is measured from ``t_step_s``: the earliest time after which the response stays
  within a band around ``final`` until the end of the window. The band is either ``"2%"`` of the
  step size or ``"5cm"`` (±0.05 m), chosen by the caller. NaN if the response never settles
  (the last sample is outside the band).
- Steady-state error is the time-weighted mean of ``y − final`` over the final ``window_s`` of
  the window (signed; take ``abs`` for a magnitude).
- Missing answers are NaN, never an exception: a step that never reaches 90 % has NaN rise time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = [
    "BAND_5CM_M",
    "StepResponse",
    "ErrorStats",
    "TimingStats",
    "JitterStats",
    "sample_weights_s",
    "time_mean",
    "crossing_time_s",
    "rise_crossings_s",
    "rise_time_s",
    "overshoot",
    "settling_band_m",
    "settling_time_s",
    "steady_state_error",
    "step_response",
    "DisturbanceResponse",
    "disturbance_response",
    "disturbance_onsets_s",
    "error_stats",
    "tilt_rad",
    "time_true_s",
    "velocity_violation_s",
    "tilt_violation_s",
    "percentile_stats",
    "loop_rate_hz",
    "interarrival_jitter",
    "tracking_lag_s",
    "any_true",
    "AXES",
    "Segment",
    "mission_segments",
    "AxisMetrics",
    "FlightMetrics",
    "flight_metrics",
    "LoopMetrics",
    "loop_metrics",
]

BAND_5CM_M = 0.05
"""The absolute settling band, metres (``settling_band="5cm"``)."""


@dataclass(frozen=True)
class StepResponse:
    """Step-response figures of one axis. NaN where a figure does not exist."""

    step_m: float
    """final − initial, metres (signed)."""
    rise_time_s: float
    """10–90 % rise time, seconds (from the true 10 % crossing, before the step if so)."""
    lead_s: float
    """Step time minus the 10 % crossing time, seconds (> 0: moved before the step)."""
    overshoot_m: float
    """Excursion past the final value in the step's direction, metres (≥ 0)."""
    overshoot_pct: float
    """overshoot_m as per cent of |step_m|."""
    settling_time_s: float
    """Time from the step until the response stays inside the band, seconds."""
    settling_band_m: float
    """Half-width of the settling band used, metres."""
    steady_state_error_m: float
    """Mean of y − final over the final window, metres (signed)."""


@dataclass(frozen=True)
class ErrorStats:
    """Tracking-error figures: e = measured − reference."""

    rms: float
    """Time-weighted root mean square."""
    max_abs: float
    """Largest |e|."""
    mean: float
    """Time-weighted mean (signed)."""


@dataclass(frozen=True)
class TimingStats:
    """Distribution of a duration (e.g. solve time), in the unit it was given."""

    count: int
    p50: float
    p99: float
    max: float
    mean: float


@dataclass(frozen=True)
class JitterStats:
    """Inter-arrival times of a stream of events, seconds."""

    count: int
    """Number of intervals."""
    mean_s: float
    std_s: float
    """Jitter: standard deviation of the intervals."""
    p50_s: float
    p99_s: float
    max_s: float
    """Longest gap."""


def _as_1d(name: str, a: np.ndarray) -> np.ndarray:
    arr = np.asarray(a, dtype=float)
    if arr.ndim != 1:
        raise ValueError(f"{name} must be one-dimensional, got shape {arr.shape}")
    return arr


def _check_ty(t_s: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    t = _as_1d("t_s", t_s)
    v = _as_1d("y", y)
    if t.shape != v.shape:
        raise ValueError(f"t_s and y differ in length: {t.size} vs {v.size}")
    if t.size and np.any(np.diff(t) < 0):
        raise ValueError("t_s must be non-decreasing")
    return t, v


def sample_weights_s(t_s: np.ndarray) -> np.ndarray:
    """How long each sample is held, seconds: t[i+1] − t[i]; the last sample gets the median step.

    A single sample gets weight 1 (so means still work).
    """
    t = _as_1d("t_s", t_s)
    if t.size == 0:
        return t.copy()
    if t.size == 1:
        return np.ones(1)
    dt = np.diff(t)
    return np.append(dt, np.median(dt))


def time_mean(t_s: np.ndarray, y: np.ndarray) -> float:
    """Time-weighted mean of y (sample-and-hold). NaN for no samples."""
    t, v = _check_ty(t_s, y)
    if t.size == 0:
        return float("nan")
    w = sample_weights_s(t)
    total = float(np.sum(w))
    if total <= 0.0:
        return float(np.mean(v))
    return float(np.sum(w * v) / total)


def crossing_time_s(t_s: np.ndarray, y: np.ndarray, level: float, *, rising: bool,
                    start_index: int = 0) -> float:
    """First time at or after ``start_index`` where y reaches ``level`` (interpolated), or NaN.

    ``rising`` True looks for y ≥ level, False for y ≤ level.
    """
    t, v = _check_ty(t_s, y)
    s = v - level if rising else level - v
    idx = np.flatnonzero(s[start_index:] >= 0.0)
    if idx.size == 0:
        return float("nan")
    i = start_index + int(idx[0])
    if i == 0 or s[i - 1] >= 0.0:
        return float(t[i])
    # Linear interpolation between sample i-1 (below) and i (at or above).
    frac = -s[i - 1] / (s[i] - s[i - 1])
    return float(t[i - 1] + frac * (t[i] - t[i - 1]))


def rise_crossings_s(t_s: np.ndarray, y: np.ndarray, initial: float, final: float, *,
                     t_step_s: float | None = None, low: float = 0.1, high: float = 0.9
                     ) -> tuple[float, float]:
    """(t_low, t_high): the true crossings of the 10 % and 90 % levels of a step, or NaN.

    The low crossing is the first one after the last sample that had not yet reached it at or
    before ``t_step_s`` (default: the window's end), so a response that starts before the step
    is timed from where it really crossed; if every such sample is already past the level the
    crossing is not in the window and both are NaN.
    """
    t, v = _check_ty(t_s, y)
    nan = float("nan")
    step = final - initial
    if step == 0.0 or t.size == 0:
        return nan, nan
    rising = step > 0
    lo_level, hi_level = initial + low * step, initial + high * step
    before_low = (v < lo_level) if rising else (v > lo_level)
    horizon = t.size if t_step_s is None else int(np.searchsorted(t, t_step_s, side="right"))
    waiting = np.flatnonzero(before_low[:max(horizon, 1)])
    if waiting.size == 0:
        return nan, nan
    t_lo = crossing_time_s(t, v, lo_level, rising=rising, start_index=int(waiting[-1]))
    if np.isnan(t_lo):
        return nan, nan
    start = int(np.searchsorted(t, t_lo, side="left"))
    t_hi = crossing_time_s(t, v, hi_level, rising=rising, start_index=max(start - 1, 0))
    return t_lo, t_hi


def rise_time_s(t_s: np.ndarray, y: np.ndarray, initial: float, final: float,
                low: float = 0.1, high: float = 0.9, *, t_step_s: float | None = None) -> float:
    """10–90 % (by default) rise time of a step from ``initial`` to ``final``, seconds, or NaN
    (see :func:`rise_crossings_s`)."""
    t_lo, t_hi = rise_crossings_s(t_s, y, initial, final, t_step_s=t_step_s, low=low, high=high)
    return float(t_hi - t_lo)


def overshoot(y: np.ndarray, initial: float, final: float) -> tuple[float, float]:
    """(overshoot_m, overshoot_pct) of a step response; pct is NaN for a zero step."""
    v = _as_1d("y", y)
    step = final - initial
    if v.size == 0:
        return float("nan"), float("nan")
    direction = 1.0 if step >= 0 else -1.0
    over_m = max(0.0, float(np.max((v - final) * direction)))
    pct = 100.0 * over_m / abs(step) if step != 0.0 else float("nan")
    return over_m, pct


def settling_band_m(step_m: float, settling_band: str) -> float:
    """Half-width of the settling band: ``"2%"`` of |step_m| or ``"5cm"`` (0.05 m)."""
    if settling_band == "2%":
        return 0.02 * abs(step_m)
    if settling_band == "5cm":
        return BAND_5CM_M
    raise ValueError(f"settling_band must be '2%' or '5cm', got {settling_band!r}")


def settling_time_s(t_s: np.ndarray, y: np.ndarray, final: float, *, t_step_s: float,
                    band_m: float) -> float:
    """Seconds from ``t_step_s`` until y stays within ``final ± band_m`` to the end, or NaN.

    The instant of entry is interpolated between the last sample outside and the first inside.
    """
    t, v = _check_ty(t_s, y)
    if t.size == 0:
        return float("nan")
    outside = np.abs(v - final) > band_m
    if outside[-1]:
        return float("nan")
    out_idx = np.flatnonzero(outside)
    if out_idx.size == 0:
        return max(0.0, float(t[0] - t_step_s))
    i = int(out_idx[-1])  # last sample outside; i + 1 is inside for good
    e0 = abs(v[i] - final) - band_m
    e1 = abs(v[i + 1] - final) - band_m
    frac = e0 / (e0 - e1) if e0 != e1 else 1.0
    t_enter = t[i] + frac * (t[i + 1] - t[i])
    return max(0.0, float(t_enter - t_step_s))


def steady_state_error(t_s: np.ndarray, y: np.ndarray, final: float, *,
                       window_s: float) -> float:
    """Time-weighted mean of y − final over the last ``window_s`` seconds (signed), or NaN."""
    t, v = _check_ty(t_s, y)
    if t.size == 0:
        return float("nan")
    sel = t >= t[-1] - window_s
    return time_mean(t[sel], v[sel] - final)


def step_response(t_s: np.ndarray, y: np.ndarray, *, t_step_s: float, initial: float,
                  final: float, settling_band: str = "2%", ss_window_s: float = 1.0,
                  disturbance_onset_s: float | None = None) -> StepResponse:
    """All step-response figures of one axis (step at ``t_step_s``).

    Pass the samples of the hold before the step (so that a response that starts early is
    seen) through the end of the step's own hold, before the next step. Overshoot stops at
    ``disturbance_onset_s`` if given. ``settling_band`` is ``"2%"`` (of the step) or ``"5cm"``.
    """
    t, v = _check_ty(t_s, y)
    step = final - initial
    band = settling_band_m(step, settling_band)
    t_lo, t_hi = rise_crossings_s(t, v, initial, final, t_step_s=t_step_s)
    start = t_step_s if np.isnan(t_lo) else min(t_step_s, t_lo)
    end = math.inf if disturbance_onset_s is None else disturbance_onset_s
    over_m, over_pct = overshoot(v[(t >= start) & (t < end)], initial, final)
    after = t >= t_step_s
    return StepResponse(
        step_m=float(step),
        rise_time_s=float(t_hi - t_lo),
        lead_s=float(t_step_s - t_lo),
        overshoot_m=over_m,
        overshoot_pct=over_pct,
        settling_time_s=settling_time_s(t[after], v[after], final, t_step_s=t_step_s,
                                        band_m=band),
        settling_band_m=band,
        steady_state_error_m=steady_state_error(t[after], v[after], final,
                                                window_s=ss_window_s),
    )


@dataclass(frozen=True)
class DisturbanceResponse:
    """How a hold rode out one disturbance event (a gust), from the event's onset."""

    onset_s: float
    peak_m: float
    """Largest 3-D position error from the onset to the end of the hold, metres."""
    peak_after_s: float
    """When the peak came, seconds after the onset."""
    recovery_s: float
    """Seconds from the onset until the 3-D error is within ``band_m`` to the end of the hold
    (NaN if it never is)."""
    band_m: float


def disturbance_response(t_s: np.ndarray, error_3d_m: np.ndarray, *, onset_s: float,
                         band_m: float = BAND_5CM_M) -> DisturbanceResponse:
    """Peak and recovery of the 3-D error after a disturbance starting at ``onset_s``; pass the
    samples of the hold the event fell in (to its end)."""
    t, e = _check_ty(t_s, error_3d_m)
    sel = t >= onset_s
    nan = float("nan")
    if not sel.any():
        return DisturbanceResponse(onset_s, nan, nan, nan, band_m)
    ts, es = t[sel], np.abs(e[sel])
    k = int(np.argmax(es))
    recovery = settling_time_s(ts, es, 0.0, t_step_s=onset_s, band_m=band_m)
    return DisturbanceResponse(onset_s, float(es[k]), float(ts[k] - onset_s), recovery, band_m)


def disturbance_onsets_s(t_s: np.ndarray, force_ned_n: np.ndarray, *,
                         threshold_n: float = 1e-6) -> tuple[float, ...]:
    """Times at which a force that was zero becomes non-zero (a gust starting), seconds.

    ``force_ned_n``: the plant's ground-truth wind force, one row per sample. A wind that
    never stops (steady, turbulent, drag) has no onsets after its first sample."""
    t = _as_1d("t_s", t_s)
    f = np.asarray(force_ned_n, float).reshape(-1, 3)
    on = np.linalg.norm(f, axis=1) > threshold_n
    rising = np.flatnonzero(on[1:] & ~on[:-1]) + 1
    return tuple(float(t[i]) for i in rising)


def error_stats(t_s: np.ndarray, error: np.ndarray, mask: np.ndarray | None = None) -> ErrorStats:
    """RMS, max |e| and mean of a tracking error, time-weighted, over the samples in ``mask``
    (default all). Each sample weighs the time it is held on the full time base, so a window
    that ends before a gap is not stretched across it. NaN for no samples."""
    t, e = _check_ty(t_s, error)
    w = sample_weights_s(t)
    if mask is not None:
        m = np.asarray(mask, dtype=bool)
        if m.shape != t.shape:
            raise ValueError(f"t_s and mask differ in shape: {t.shape} vs {m.shape}")
        e, w = e[m], w[m]
    if e.size == 0:
        nan = float("nan")
        return ErrorStats(nan, nan, nan)
    total = float(np.sum(w))
    if total <= 0.0:
        w, total = np.ones(e.size), float(e.size)
    return ErrorStats(
        rms=float(np.sqrt(np.sum(w * e * e) / total)),
        max_abs=float(np.max(np.abs(e))),
        mean=float(np.sum(w * e) / total),
    )


def tilt_rad(roll_rad: np.ndarray, pitch_rad: np.ndarray) -> np.ndarray:
    """Angle between body z and vertical for a roll-pitch(-yaw) attitude, radians."""
    c = np.cos(np.asarray(roll_rad, float)) * np.cos(np.asarray(pitch_rad, float))
    return np.arccos(np.clip(c, -1.0, 1.0))


def time_true_s(t_s: np.ndarray, mask: np.ndarray) -> float:
    """Total time (sample-and-hold) during which ``mask`` is true, seconds."""
    t = _as_1d("t_s", t_s)
    m = np.asarray(mask, dtype=bool)
    if m.shape != t.shape:
        raise ValueError(f"t_s and mask differ in shape: {t.shape} vs {m.shape}")
    if t.size == 0:
        return 0.0
    return float(np.sum(sample_weights_s(t)[m])) if t.size > 1 else 0.0


def velocity_violation_s(t_s: np.ndarray, vel_mps: np.ndarray, limit_mps: float = 2.0
                         ) -> tuple[float, float, float]:
    """Seconds spent with |v| > limit on each of the three axes; ``vel_mps`` is (n, 3)."""
    v = np.asarray(vel_mps, dtype=float)
    if v.ndim != 2 or v.shape[1] != 3:
        raise ValueError(f"vel_mps must have shape (n, 3), got {v.shape}")
    return tuple(time_true_s(t_s, np.abs(v[:, k]) > limit_mps) for k in range(3))  # type: ignore[return-value]


def tilt_violation_s(t_s: np.ndarray, roll_rad: np.ndarray, pitch_rad: np.ndarray,
                     limit_rad: float) -> float:
    """Seconds with |roll| or |pitch| beyond ``limit_rad`` (the paper's per-angle bound)."""
    r = np.abs(np.asarray(roll_rad, float))
    p = np.abs(np.asarray(pitch_rad, float))
    return time_true_s(t_s, (r > limit_rad) | (p > limit_rad))


def percentile_stats(values: np.ndarray) -> TimingStats:
    """p50, p99, max and mean of a sample (NaNs ignored); NaN figures for an empty one."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        nan = float("nan")
        return TimingStats(0, nan, nan, nan, nan)
    return TimingStats(
        count=int(v.size),
        p50=float(np.percentile(v, 50)),
        p99=float(np.percentile(v, 99)),
        max=float(np.max(v)),
        mean=float(np.mean(v)),
    )


def loop_rate_hz(t_s: np.ndarray) -> float:
    """Average rate of a loop whose iterations happened at ``t_s``: (n − 1) / span, Hz."""
    t = _as_1d("t_s", t_s)
    if t.size < 2 or t[-1] <= t[0]:
        return float("nan")
    return float((t.size - 1) / (t[-1] - t[0]))


def interarrival_jitter(rx_t_s: np.ndarray) -> JitterStats:
    """Inter-arrival statistics from a "time of last arrival" column sampled by a logger.

    ``rx_t_s`` is the plant's ``sp_rx_t_s``: each row repeats the time of the last accepted
    setpoint, so only its changes are arrivals. Values ≤ 0 or NaN (nothing received yet) are
    ignored. Arrivals closer together than the logger's period collapse into one; the plant logs
    every physics step (2 ms), far below the 50 ms control period.
    """
    r = _as_1d("rx_t_s", rx_t_s)
    r = r[np.isfinite(r) & (r > 0.0)]
    if r.size:
        keep = np.concatenate(([True], np.diff(r) != 0.0))
        r = r[keep]
    d = np.diff(r)
    if d.size == 0:
        nan = float("nan")
        return JitterStats(0, nan, nan, nan, nan, nan)
    return JitterStats(
        count=int(d.size),
        mean_s=float(np.mean(d)),
        std_s=float(np.std(d)),
        p50_s=float(np.percentile(d, 50)),
        p99_s=float(np.percentile(d, 99)),
        max_s=float(np.max(d)),
    )


def tracking_lag_s(t_s: np.ndarray, command: np.ndarray, response: np.ndarray, *,
                   max_lag_s: float = 0.5) -> float:
    """Delay that best aligns a response with its command, seconds (0..max_lag_s).

    The lag minimising the mean squared difference between ``response(t)`` and
    ``command(t − lag)``, over the lags the sampling offers (uniform samples assumed, e.g. the
    plant's ground truth). Used for the inner loop: how far the true attitude trails the
    attitude setpoint (the paper assumes no lag at all). NaN for too few samples.
    """
    t, c = _check_ty(t_s, command)
    r = _as_1d("response", response)
    if t.size < 4 or r.size != t.size:
        return float("nan")
    dt = float(np.median(np.diff(t)))
    if not dt > 0:
        return float("nan")
    best, best_cost = float("nan"), float("inf")
    for k in range(0, min(int(round(max_lag_s / dt)), t.size - 2) + 1):
        diff = r[k:] - c[: c.size - k]
        cost = float(np.mean(diff * diff))
        if cost < best_cost:
            best, best_cost = k * dt, cost
    return best


def any_true(flags: np.ndarray) -> bool:
    """True if any element of a 0/1 (or NaN-padded) column is set."""
    f = np.asarray(flags, dtype=float)
    return bool(np.any(np.nan_to_num(f) != 0.0))


# --------------------------------------------------------------------------------------------
# Whole flights: a mission cut into segments (one per waypoint), figures per axis.

AXES = ("n", "e", "d")
"""Axis names of NED arrays, in column order."""

CONTROLLED_PHASES = frozenset({"takeoff", "mission", "land"})
"""Flight phases in which the companion's controller commands the vehicle."""


@dataclass(frozen=True)
class Segment:
    """Rows ``[start, stop)`` of a mission during which one waypoint was the target."""

    waypoint_index: float
    start: int
    stop: int
    t_start_s: float
    t_end_s: float
    initial_ned_m: tuple[float, float, float]
    """Target before this segment (the previous segment's), NED, metres."""
    final_ned_m: tuple[float, float, float]
    """Reference at the segment's last row, NED, metres."""
    is_step: bool
    """The reference jumped to ``final_ned_m`` at the segment's start (rather than moving)."""


_STEP_TOLERANCE_M = 1e-3


def mission_segments(t_s: np.ndarray, ref_ned_m: np.ndarray, waypoint_index: np.ndarray
                     ) -> list[Segment]:
    """Cut mission rows into segments where ``waypoint_index`` changes.

    Pass only the rows of the mission phase. The first segment starts from its own first
    reference (so it is a hold, not a step). A segment whose reference moves along a path to
    its waypoint (a ramp) is not a step: step figures are not computed on it.
    """
    t = _as_1d("t_s", t_s)
    ref = np.asarray(ref_ned_m, dtype=float)
    wp = np.nan_to_num(np.asarray(waypoint_index, dtype=float), nan=-1.0)
    if t.size == 0:
        return []
    cuts = np.flatnonzero(np.diff(wp) != 0.0) + 1
    bounds = np.concatenate(([0], cuts, [t.size]))
    segments: list[Segment] = []
    previous = tuple(float(x) for x in ref[0])
    for a, b in zip(bounds[:-1], bounds[1:]):
        final = tuple(float(x) for x in ref[b - 1])
        is_step = bool(np.max(np.abs(ref[a] - ref[b - 1])) < _STEP_TOLERANCE_M)
        segments.append(Segment(float(wp[a]), int(a), int(b), float(t[a]), float(t[b - 1]),
                                previous, final, is_step))  # type: ignore[arg-type]
        previous = final
    return segments


@dataclass(frozen=True)
class AxisMetrics:
    """Figures of one axis over a whole mission (worst step for the step figures)."""

    axis: str
    steps: int
    """Steps of at least ``min_step_m`` on this axis."""
    rise_time_s: float
    """Largest 10–90 % rise time over the steps; NaN if none, or if one never reached 90 %."""
    lead_s: float
    """Largest lead over the steps (time the 10 % crossing came before the step)."""
    overshoot_m: float
    overshoot_pct: float
    settling_time_s: float
    """Largest over the steps; NaN if one never settled."""
    steady_state_error_m: float
    """Mean error over the final window of the mission's last segment (signed)."""
    rms_m: float
    """RMS of position − reference over the mission phase."""
    max_abs_m: float
    hold_rms_m: float
    """RMS over the mission rows at least ``transient_s`` after their segment began."""
    hold_std_m: float
    """Standard deviation of the error over the same rows: the motion about a steady offset
    (near 0 for a loop that settled in steady wind, large for one that oscillates)."""


@dataclass(frozen=True)
class FlightMetrics:
    """Tracking and limit figures of one flight, from the trace they were computed on."""

    source: str
    axes: tuple[AxisMetrics, ...]
    mission_s: float
    rms_3d_m: float
    """RMS of the 3-D position error over the mission."""
    max_3d_m: float
    hold_rms_3d_m: float
    hold_max_3d_m: float
    """Largest 3-D error over the hold rows (past each segment's first ``transient_s``)."""
    hold_std_3d_m: float
    """sqrt of the summed per-axis variances of the error over the hold rows."""
    steady_state_error_3d_m: float
    """Norm of the per-axis steady-state errors."""
    max_tilt_deg: float
    """Largest tilt during the mission (the paper's peak tilt at the step)."""
    max_tilt_flight_deg: float
    """Largest tilt while the controller commanded (takeoff, mission, land)."""
    tilt_violation_s: float
    """Time with |roll| or |pitch| above the tilt limit."""
    velocity_violation_s: tuple[float, float, float]
    """Time with |v| above the velocity limit, per NED axis."""
    settling_band: str
    steps: tuple[tuple[int, str, StepResponse], ...]
    """(segment number, axis, response) of every step analysed."""
    disturbances: tuple[DisturbanceResponse, ...] = ()
    """One per disturbance onset that fell in the mission."""

    def axis(self, name: str) -> AxisMetrics:
        return self.axes[AXES.index(name)]


def _max_deg(angles_rad: np.ndarray) -> float:
    return float(np.degrees(np.max(angles_rad))) if angles_rad.size else float("nan")


def worst(values: list[float]) -> float:
    """The largest figure over the steps; NaN if there is none or one is NaN."""
    if not values or any(np.isnan(v) for v in values):
        return float("nan")
    return float(max(values))


def flight_metrics(t_s: np.ndarray, pos_ned_m: np.ndarray, vel_ned_mps: np.ndarray,
                   roll_rad: np.ndarray, pitch_rad: np.ndarray, ref_ned_m: np.ndarray,
                   phase: np.ndarray, waypoint_index: np.ndarray, *, source: str = "",
                   settling_band: str = "2%", min_step_m: float = 0.2,
                   ss_window_s: float = 1.0, transient_s: float = 3.0,
                   tilt_limit_rad: float = float(np.radians(30.0)),
                   velocity_limit_mps: float = 2.0,
                   disturbance_onsets_s: tuple[float, ...] = ()) -> FlightMetrics:
    """Figures of a whole flight from aligned arrays (e.g. a :class:`companion.evaluation.logs.FlightTrace`).

    Step figures cover every mission segment whose reference steps by at least ``min_step_m``
    on an axis (not those where it moves along a path), each measured on the segment together
    with the one before it (a response that starts before the step is timed from its true
    10 % crossing); the steady-state error is the mean over the last ``ss_window_s`` (at most
    half the segment) of the mission's final segment. ``disturbance_onsets_s`` (times of
    disturbance events, e.g. a gust's start, on the same clock) end each step's overshoot
    window and are measured from their onset. Phases are the companion's flight-log phases.
    """
    t = _as_1d("t_s", t_s)
    pos = np.asarray(pos_ned_m, float).reshape(-1, 3)
    vel = np.asarray(vel_ned_mps, float).reshape(-1, 3)
    ref = np.asarray(ref_ned_m, float).reshape(-1, 3)
    ph = np.asarray(phase).astype(str)
    wp = np.asarray(waypoint_index, float)
    roll = np.asarray(roll_rad, float)
    pitch = np.asarray(pitch_rad, float)

    mission = ph == "mission"
    tm, pm, rm, wm = t[mission], pos[mission], ref[mission], wp[mission]
    segments = mission_segments(tm, rm, wm)
    since_start = np.zeros(tm.size)
    for seg in segments:
        since_start[seg.start:seg.stop] = tm[seg.start:seg.stop] - seg.t_start_s
    hold = since_start >= transient_s

    steps: list[tuple[int, str, StepResponse]] = []
    axes: list[AxisMetrics] = []
    err = pm - rm
    onsets = sorted(float(x) for x in disturbance_onsets_s)
    for k, name in enumerate(AXES):
        responses = []
        for n, seg in enumerate(segments):
            step = seg.final_ned_m[k] - seg.initial_ned_m[k]
            if not seg.is_step or abs(step) < min_step_m:
                continue
            sl = slice(segments[n - 1].start if n > 0 else seg.start, seg.stop)
            onset = next((x for x in onsets if seg.t_start_s <= x <= seg.t_end_s), None)
            resp = step_response(tm[sl], pm[sl, k], t_step_s=seg.t_start_s,
                                 initial=seg.initial_ned_m[k], final=seg.final_ned_m[k],
                                 settling_band=settling_band, ss_window_s=ss_window_s,
                                 disturbance_onset_s=onset)
            responses.append(resp)
            steps.append((n, name, resp))
        if segments:
            last = segments[-1]
            sl = slice(last.start, last.stop)
            window = min(ss_window_s, 0.5 * (last.t_end_s - last.t_start_s))
            sse = steady_state_error(tm[sl], pm[sl, k], last.final_ned_m[k], window_s=window)
        else:
            sse = float("nan")
        stats = error_stats(tm, err[:, k])
        hold_stats = error_stats(tm, err[:, k], hold)
        axes.append(AxisMetrics(
            axis=name, steps=len(responses),
            rise_time_s=worst([r.rise_time_s for r in responses]),
            lead_s=worst([r.lead_s for r in responses]),
            overshoot_m=worst([r.overshoot_m for r in responses]),
            overshoot_pct=worst([r.overshoot_pct for r in responses]),
            settling_time_s=worst([r.settling_time_s for r in responses]),
            steady_state_error_m=sse, rms_m=stats.rms, max_abs_m=stats.max_abs,
            hold_rms_m=hold_stats.rms,
            hold_std_m=float(math.sqrt(max(hold_stats.rms**2 - hold_stats.mean**2, 0.0)))))

    norm = np.linalg.norm(err, axis=1)
    disturbances = []
    for onset in onsets:
        seg = next((s for s in segments if s.t_start_s <= onset <= s.t_end_s), None)
        if seg is not None:
            sl = slice(seg.start, seg.stop)
            disturbances.append(disturbance_response(tm[sl], norm[sl], onset_s=onset))
    controlled = np.isin(ph, list(CONTROLLED_PHASES))
    tc = t[controlled]
    tilt = tilt_rad(roll[controlled], pitch[controlled])
    return FlightMetrics(
        source=source,
        axes=tuple(axes),
        mission_s=float(tm[-1] - tm[0]) if tm.size else 0.0,
        rms_3d_m=error_stats(tm, norm).rms,
        max_3d_m=error_stats(tm, norm).max_abs,
        hold_rms_3d_m=error_stats(tm, norm, hold).rms,
        hold_max_3d_m=error_stats(tm, norm, hold).max_abs,
        hold_std_3d_m=float(math.sqrt(sum(a.hold_std_m**2 for a in axes))),
        steady_state_error_3d_m=float(np.linalg.norm([a.steady_state_error_m for a in axes])),
        max_tilt_deg=_max_deg(tilt_rad(roll[mission], pitch[mission])),
        max_tilt_flight_deg=_max_deg(tilt),
        tilt_violation_s=tilt_violation_s(tc, roll[controlled], pitch[controlled],
                                          tilt_limit_rad),
        velocity_violation_s=velocity_violation_s(tc, vel[controlled], velocity_limit_mps),
        settling_band=settling_band,
        steps=tuple(steps),
        disturbances=tuple(disturbances),
    )


@dataclass(frozen=True)
class LoopMetrics:
    """The companion's control loop, from its flight log (controlled phases only)."""

    rate_hz: float
    solve_ms: TimingStats
    state_age_ms: TimingStats
    missed_deadlines: int
    fallbacks: int
    """Steps whose controller output was a fallback (solver failure, infeasible QP...)."""


def loop_metrics(t_s: np.ndarray, phase: np.ndarray, solve_ms: np.ndarray,
                 state_age_ms: np.ndarray, missed_deadline: np.ndarray,
                 fallback: np.ndarray) -> LoopMetrics:
    """Loop rate, solve time, state age, missed deadlines and fallbacks of the controlled rows.

    ``missed_deadline`` and ``fallback`` are per-step 0/1 flags (the flight log's columns).
    """
    ph = np.asarray(phase).astype(str)
    sel = np.isin(ph, list(CONTROLLED_PHASES))
    n_missed = int(np.sum(np.nan_to_num(np.asarray(missed_deadline, float)[sel]) != 0))
    return LoopMetrics(
        rate_hz=loop_rate_hz(np.asarray(t_s, float)[sel]),
        solve_ms=percentile_stats(np.asarray(solve_ms, float)[sel]),
        state_age_ms=percentile_stats(np.asarray(state_age_ms, float)[sel]),
        missed_deadlines=n_missed,
        fallbacks=int(np.sum(np.nan_to_num(np.asarray(fallback, float)[sel]) != 0)),
    )
