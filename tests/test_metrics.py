"""companion.evaluation.metrics on synthetic signals whose answers are known in closed form."""

import math

import numpy as np
import pytest

from companion.evaluation import metrics as m


def first_order(tau_s: float, t_end_s: float = 10.0, dt_s: float = 1e-3):
    t = np.arange(0.0, t_end_s, dt_s)
    return t, 1.0 - np.exp(-t / tau_s)


def second_order(zeta: float, wn: float, t_end_s: float = 15.0, dt_s: float = 1e-4):
    t = np.arange(0.0, t_end_s, dt_s)
    wd = wn * math.sqrt(1 - zeta**2)
    y = 1 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta / math.sqrt(1 - zeta**2) * np.sin(wd * t))
    return t, y


@pytest.mark.parametrize("tau", [0.1, 0.3, 1.0])
def test_first_order_rise_time_is_tau_ln9(tau):
    t, y = first_order(tau)
    assert m.rise_time_s(t, y, 0.0, 1.0) == pytest.approx(tau * math.log(9), rel=1e-4)


def test_rise_time_of_a_falling_step_and_offset_levels():
    t, y = first_order(0.5)
    down = 3.0 - 2.0 * y  # from 3 to 1
    assert m.rise_time_s(t, down, 3.0, 1.0) == pytest.approx(0.5 * math.log(9), rel=1e-4)


def test_rise_time_is_interpolated_between_coarse_samples():
    # Ramp 0 -> 1 over 1 s sampled every 0.3 s: the 10 % and 90 % crossings fall between samples.
    t = np.arange(0.0, 3.0, 0.3)
    y = np.clip(t, 0.0, 1.0)
    assert m.rise_time_s(t, y, 0.0, 1.0) == pytest.approx(0.8, abs=1e-9)


def test_rise_time_nan_when_never_reaching_90_percent():
    t, y = first_order(0.3)
    assert math.isnan(m.rise_time_s(t, 0.85 * y, 0.0, 1.0))
    assert math.isnan(m.rise_time_s(t, y, 0.0, 0.0))


@pytest.mark.parametrize("zeta", [0.2, 0.5, 0.7])
def test_second_order_overshoot_matches_formula(zeta):
    t, y = second_order(zeta, wn=4.0)
    expected = math.exp(-zeta * math.pi / math.sqrt(1 - zeta**2))
    over_m, over_pct = m.overshoot(2.0 * y + 1.0, 1.0, 3.0)  # a 2 m step from 1 m
    assert over_m == pytest.approx(2.0 * expected, rel=1e-3)
    assert over_pct == pytest.approx(100 * expected, rel=1e-3)


def test_overshoot_of_a_downward_step_and_of_none():
    t, y = second_order(0.5, wn=3.0)
    over_m, _ = m.overshoot(-y, 0.0, -1.0)
    assert over_m == pytest.approx(math.exp(-0.5 * math.pi / math.sqrt(0.75)), rel=1e-3)
    _, y1 = first_order(0.2)
    assert m.overshoot(y1, 0.0, 1.0) == (0.0, 0.0)


def test_first_order_settling_time_2pct_and_5cm():
    tau = 0.4
    t, y = first_order(tau)
    assert m.settling_time_s(t, y, 1.0, t_step_s=0.0, band_m=0.02) == pytest.approx(
        tau * math.log(50), rel=1e-4)
    r = m.step_response(t, 2.0 * y, t_step_s=0.0, initial=0.0, final=2.0, settling_band="5cm")
    # 2 e^{-t/tau} = 0.05  ->  t = tau ln 40
    assert r.settling_time_s == pytest.approx(tau * math.log(40), rel=1e-4)
    assert r.settling_band_m == 0.05


def test_settling_time_counts_from_the_step_and_needs_to_stay_in():
    tau = 0.4
    t, y = first_order(tau)
    shifted_t = t + 2.0
    assert m.settling_time_s(shifted_t, y, 1.0, t_step_s=2.0, band_m=0.02) == pytest.approx(
        tau * math.log(50), rel=1e-4)
    # Second-order underdamped: must be after the last exit from the band, beyond the
    # envelope estimate's first crossing.
    zeta, wn = 0.3, 5.0
    t2, y2 = second_order(zeta, wn)
    ts = m.settling_time_s(t2, y2, 1.0, t_step_s=0.0, band_m=0.02)
    inside_after = np.abs(y2[t2 >= ts + 1e-3] - 1.0) <= 0.02
    assert inside_after.all()
    just_before = np.abs(y2[(t2 < ts) & (t2 > ts - 0.05)] - 1.0)
    assert just_before.max() > 0.0199
    # Envelope bound: the response is inside once e^{-zeta wn t}/sqrt(1-zeta^2) <= 2 %.
    assert ts <= math.log(1 / (0.02 * math.sqrt(1 - zeta**2))) / (zeta * wn) + 1e-3


def test_settling_nan_when_it_ends_outside_the_band():
    t, y = first_order(5.0, t_end_s=2.0)
    assert math.isnan(m.settling_time_s(t, y, 1.0, t_step_s=0.0, band_m=0.02))
    with pytest.raises(ValueError, match="settling_band"):
        m.settling_band_m(1.0, "3%")


def test_steady_state_error_is_the_mean_over_the_final_window():
    t, y = first_order(0.1)
    offset = 0.037
    r = m.step_response(t, y + offset, t_step_s=0.0, initial=0.0, final=1.0)
    assert r.steady_state_error_m == pytest.approx(offset, abs=1e-6)
    # Windowing: a signal that is 0 until 10 s and 1 afterwards, ending at 11 s, has mean 0.5
    # over the last 2 s.
    t = np.arange(0.0, 11.0, 0.01)
    y = (t >= 10.0).astype(float)
    assert m.steady_state_error(t, y, 0.0, window_s=2.0) == pytest.approx(0.5, abs=0.01)


def test_rms_of_a_sine_and_of_a_constant():
    t = np.arange(0.0, 10.0, 1e-3)  # 10 periods of 1 Hz
    s = m.error_stats(t, 0.3 * np.sin(2 * np.pi * t))
    assert s.rms == pytest.approx(0.3 / math.sqrt(2), rel=1e-4)
    assert s.max_abs == pytest.approx(0.3, rel=1e-6)
    assert s.mean == pytest.approx(0.0, abs=1e-6)
    c = m.error_stats(t, np.full(t.size, -0.2))
    assert (c.rms, c.max_abs, c.mean) == pytest.approx((0.2, 0.2, -0.2))


def test_rms_is_time_weighted_on_uneven_samples():
    # 0 for 9 s sampled sparsely, 1 for 1 s sampled densely: time mean of e^2 = 0.1.
    t = np.concatenate((np.arange(0.0, 9.0, 1.0), np.arange(9.0, 10.0, 0.001)))
    e = (t >= 9.0).astype(float)
    assert m.error_stats(t, e).rms == pytest.approx(math.sqrt(0.1), rel=1e-3)


def test_rms_over_a_masked_window_does_not_stretch_its_last_sample_across_the_gap():
    """Two 2 s hold windows with a 3 s gap between; the first window's last sample is 0.3 m
    off (the vehicle leaving early for the next waypoint). On the full time base it is held
    for one 10 ms step; masked first, it would be held across the gap (RMS ~0.2 m)."""
    t = np.arange(0.0, 7.0, 0.01)
    e = np.full(t.size, 0.01)
    hold = (t < 2.0) | (t >= 5.0)
    last = np.flatnonzero(t < 2.0)[-1]
    e[last] = 0.3
    expected = math.sqrt((0.01 ** 2 * 399 + 0.3 ** 2) / 400)  # 400 samples of 10 ms each
    s = m.error_stats(t, e, hold)
    assert s.rms == pytest.approx(expected, rel=1e-2)
    assert s.rms < 0.02 and s.max_abs == pytest.approx(0.3)
    assert math.isnan(m.error_stats(t, e, np.zeros(t.size, bool)).rms)


def test_tilt_and_limit_violations():
    assert m.tilt_rad(np.array([0.0]), np.array([0.3]))[0] == pytest.approx(0.3)
    roll = np.radians([10.0, 20.0])
    pitch = np.radians([0.0, 20.0])
    tilt = np.degrees(m.tilt_rad(roll, pitch))
    assert tilt[0] == pytest.approx(10.0)
    assert tilt[1] == pytest.approx(math.degrees(math.acos(math.cos(roll[1]) ** 2)))
    t = np.arange(0.0, 10.0, 0.01)
    pitch = np.where((t >= 2.0) & (t < 3.5), np.radians(35.0), 0.0)
    assert m.tilt_violation_s(t, np.zeros_like(t), pitch, np.radians(30.0)) == pytest.approx(1.5, abs=0.011)
    vel = np.zeros((t.size, 3))
    vel[(t >= 1.0) & (t < 1.5), 1] = -2.5
    assert m.velocity_violation_s(t, vel, 2.0) == pytest.approx((0.0, 0.5, 0.0), abs=0.011)


def test_percentiles_and_loop_rate():
    s = m.percentile_stats(np.arange(1.0, 101.0))
    assert (s.count, s.p50, s.max) == (100, 50.5, 100.0)
    assert s.p99 == pytest.approx(99.01)
    assert m.percentile_stats(np.array([np.nan])).count == 0
    assert m.loop_rate_hz(np.arange(0.0, 10.0, 0.05)) == pytest.approx(20.0)


def test_interarrival_jitter_from_a_last_arrival_column():
    rng = np.random.default_rng(1)
    arrivals = np.cumsum(0.05 + rng.normal(0.0, 0.004, 400))
    t = np.arange(0.0, arrivals[-1] + 0.1, 0.002)  # logger at 500 Hz
    idx = np.searchsorted(arrivals, t, side="right") - 1
    column = np.where(idx >= 0, arrivals[np.clip(idx, 0, None)], 0.0)
    j = m.interarrival_jitter(column)
    assert j.count == arrivals.size - 1
    d = np.diff(arrivals)
    assert j.mean_s == pytest.approx(d.mean(), rel=1e-9)
    assert j.std_s == pytest.approx(d.std(), rel=1e-9)
    assert j.max_s == pytest.approx(d.max())
    assert m.interarrival_jitter(np.zeros(5)).count == 0


def test_tracking_lag_finds_a_known_delay():
    t = np.arange(0.0, 10.0, 0.01)
    rng = np.random.default_rng(3)
    command = np.repeat(rng.normal(0.0, 0.3, 100), 10)  # a new level every 0.1 s
    response = np.concatenate((np.zeros(12), command[:-12]))  # 0.12 s late
    assert m.tracking_lag_s(t, command, response) == pytest.approx(0.12, abs=1e-9)
    assert m.tracking_lag_s(t, command, command) == 0.0
    assert math.isnan(m.tracking_lag_s(t[:2], command[:2], command[:2]))


def test_any_true():
    assert m.any_true(np.array([0.0, np.nan, 1.0]))
    assert not m.any_true(np.array([0.0, np.nan]))


def synthetic_mission(offset_ned_m=(0.0, 0.0, 0.0), tau_s=0.3, dt_s=0.002):
    """A hover at (0, 0, -2) for 4 s, then a step to (1, 1, -3) held 8 s; first-order response."""
    t = np.arange(0.0, 12.0, dt_s)
    start = np.array([0.0, 0.0, -2.0])
    target = np.array([1.0, 1.0, -3.0])
    after = t >= 4.0
    ref = np.where(after[:, None], target, start)
    resp = 1.0 - np.exp(-np.clip(t - 4.0, 0.0, None) / tau_s)
    pos = start + resp[:, None] * (target - start) + np.asarray(offset_ned_m)
    vel = np.gradient(pos, t, axis=0)
    wp = after.astype(float)
    return t, pos, vel, ref, wp


def test_flight_metrics_of_a_synthetic_mission():
    tau = 0.3
    t, pos, vel, ref, wp = synthetic_mission(offset_ned_m=(0.0, 0.004, 0.0), tau_s=tau)
    phase = np.full(t.size, "mission")
    phase[t < 0.5] = "takeoff"
    pitch = np.where((t > 4.0) & (t < 4.6), np.radians(33.0), np.radians(2.0))
    fm = m.flight_metrics(t, pos, vel, np.zeros(t.size), pitch, ref, phase, wp,
                          settling_band="2%")
    n, e, d = fm.axes
    assert n.steps == e.steps == d.steps == 1
    assert n.rise_time_s == pytest.approx(tau * math.log(9), rel=1e-3)
    assert d.rise_time_s == pytest.approx(tau * math.log(9), rel=1e-3)  # a downward step in D
    assert n.overshoot_m == 0.0
    assert n.settling_time_s == pytest.approx(tau * math.log(50), rel=1e-3)
    assert e.steady_state_error_m == pytest.approx(0.004, abs=1e-6)
    assert abs(n.steady_state_error_m) < 1e-6
    assert fm.steady_state_error_3d_m == pytest.approx(0.004, abs=1e-6)
    # The error after a 1 m first-order step: integral of e^{-2t/tau} = tau / 2 over 11.5 s.
    assert n.rms_m == pytest.approx(math.sqrt((tau / 2) / (t[-1] - 0.5)), rel=0.01)
    assert n.max_abs_m == pytest.approx(1.0, abs=1e-6)
    assert n.hold_rms_m < 1e-3
    assert e.hold_rms_m == pytest.approx(0.004, abs=1e-5) and e.hold_std_m < 1e-4
    assert fm.max_tilt_deg == pytest.approx(33.0, abs=1e-6)
    assert fm.max_tilt_flight_deg == pytest.approx(33.0, abs=1e-6)
    assert fm.tilt_violation_s == pytest.approx(0.6, abs=0.005)
    assert fm.velocity_violation_s[0] > 0.0  # the first-order step starts at 1/tau = 3.3 m/s


def test_mission_segments_cut_at_waypoint_changes():
    t, pos, vel, ref, wp = synthetic_mission()
    segs = m.mission_segments(t, ref, wp)
    assert len(segs) == 2
    assert segs[0].initial_ned_m == segs[0].final_ned_m == (0.0, 0.0, -2.0)
    assert segs[1].initial_ned_m == (0.0, 0.0, -2.0)
    assert segs[1].final_ned_m == (1.0, 1.0, -3.0)
    assert segs[1].t_start_s == pytest.approx(4.0)


def test_loop_metrics_reads_flags_and_counts():
    t = np.arange(0.0, 10.0, 0.05)
    phase = np.full(t.size, "mission")
    phase[:10] = "preflight"
    solve = np.full(t.size, 2.0)
    solve[-1] = 9.0
    flags = np.zeros(t.size)
    flags[[50, 60, 70]] = 1
    lm = m.loop_metrics(t, phase, solve, np.full(t.size, 3.0), flags, np.zeros(t.size))
    assert lm.rate_hz == pytest.approx(20.0)
    assert lm.missed_deadlines == 3
    assert (lm.solve_ms.p50, lm.solve_ms.max) == (2.0, 9.0)
    assert m.loop_metrics(t, phase, solve, solve, flags, flags).fallbacks == 3
    flags[5] = 1  # a preflight row: not a controlled step
    assert m.loop_metrics(t, phase, solve, solve, flags, flags).missed_deadlines == 3


def test_hold_std_separates_an_offset_from_an_oscillation():
    t = np.arange(0.0, 20.0, 0.01)
    ref = np.zeros((t.size, 3))
    pos = ref.copy()
    pos[:, 0] = 0.05  # a steady 5 cm offset north
    pos[:, 1] = 0.2 * np.sin(2 * np.pi * t)  # a 20 cm oscillation east
    fm = m.flight_metrics(t, pos, np.zeros_like(pos), np.zeros(t.size), np.zeros(t.size), ref,
                          np.full(t.size, "mission"), np.zeros(t.size))
    assert fm.axis("n").hold_std_m == pytest.approx(0.0, abs=1e-9)
    assert fm.axis("n").hold_rms_m == pytest.approx(0.05)
    assert fm.axis("e").hold_std_m == pytest.approx(0.2 / math.sqrt(2), rel=1e-3)
    assert fm.hold_std_3d_m == pytest.approx(0.2 / math.sqrt(2), rel=1e-3)


def test_a_ramped_reference_is_not_a_step():
    t = np.arange(0.0, 10.0, 0.01)
    ref = np.zeros((t.size, 3))
    ref[:, 0] = np.clip(t - 2.0, 0.0, 4.0)  # 1 m/s from 2 s to 6 s
    wp = (t >= 2.0).astype(float)
    segs = m.mission_segments(t, ref, wp)
    assert [s.is_step for s in segs] == [True, False]
    fm = m.flight_metrics(t, ref, np.zeros_like(ref), np.zeros(t.size), np.zeros(t.size), ref,
                          np.full(t.size, "mission"), wp)
    assert fm.axis("n").steps == 0 and math.isnan(fm.axis("n").rise_time_s)
    assert fm.rms_3d_m == 0.0


# --- a response that moves before its step, and disturbance events (issue: preview-aware metrics)

def early_first_order(tau_s: float, lead_s: float, t_step_s: float = 4.0, dt_s: float = 1e-3):
    """A 0 -> 1 step at t_step_s whose first-order response starts lead_s before it."""
    t = np.arange(0.0, 12.0, dt_s)
    y = 1.0 - np.exp(-np.clip(t - (t_step_s - lead_s), 0.0, None) / tau_s)
    return t, y


@pytest.mark.parametrize("lead", [0.0, 0.3, 0.8])
def test_rise_time_and_lead_of_a_response_that_starts_before_the_step(lead):
    tau = 0.4
    t, y = early_first_order(tau, lead)
    r = m.step_response(t, y, t_step_s=4.0, initial=0.0, final=1.0)
    assert r.rise_time_s == pytest.approx(tau * math.log(9), rel=1e-3)
    # the 10 % level is reached tau*ln(10/9) after the response starts
    assert r.lead_s == pytest.approx(lead - tau * math.log(10 / 9), abs=2e-3)


def test_a_window_already_past_ten_percent_gives_nan_not_its_first_sample():
    t, y = early_first_order(0.4, 0.8)
    after = t >= 4.0  # the old clamp: only samples from the step on, already at 78 %
    r = m.step_response(t[after], y[after], t_step_s=4.0, initial=0.0, final=1.0)
    assert math.isnan(r.rise_time_s) and math.isnan(r.lead_s)


def test_overshoot_stops_at_the_disturbance_onset():
    zeta, wn = 0.5, 4.0
    t, y = second_order(zeta, wn)
    bumped = y + np.where(t >= 6.0, 0.5 * np.exp(-(t - 6.0)), 0.0)  # a gust's push after 6 s
    expected = math.exp(-zeta * math.pi / math.sqrt(1 - zeta**2))
    r = m.step_response(t, bumped, t_step_s=0.0, initial=0.0, final=1.0, disturbance_onset_s=6.0)
    assert r.overshoot_m == pytest.approx(expected, rel=1e-3)
    r_all = m.step_response(t, bumped, t_step_s=0.0, initial=0.0, final=1.0)
    assert r_all.overshoot_m == pytest.approx(0.5, abs=0.01)  # what the old metric reported


def test_disturbance_peak_and_recovery_from_the_onset():
    t = np.arange(0.0, 10.0, 1e-3)
    onset, a, tau, band = 3.0, 0.2, 0.5, 0.05
    rise = 0.3  # the error ramps up for 0.3 s after the onset, then decays
    e = np.where(t < onset, 0.0, np.where(t < onset + rise, a * (t - onset) / rise,
                                         a * np.exp(-(t - onset - rise) / tau)))
    d = m.disturbance_response(t, e, onset_s=onset, band_m=band)
    assert d.peak_m == pytest.approx(a, rel=1e-3)
    assert d.peak_after_s == pytest.approx(rise, abs=2e-3)
    assert d.recovery_s == pytest.approx(rise + tau * math.log(a / band), abs=2e-3)


def test_flight_metrics_times_a_previewed_step_and_its_gust_from_the_onset():
    tau, lead = 0.3, 0.6
    t = np.arange(0.0, 12.0, 0.002)
    start, target = np.array([0.0, 0.0, -2.0]), np.array([1.0, 0.0, -2.0])
    ref = np.where((t >= 4.0)[:, None], target, start)
    resp = 1.0 - np.exp(-np.clip(t - (4.0 - lead), 0.0, None) / tau)
    gust = np.where(t >= 7.0, 0.1 * np.exp(-(t - 7.0) / 0.5), 0.0)  # a push north at 7 s
    pos = start + resp[:, None] * (target - start) + gust[:, None] * np.array([1.0, 0.0, 0.0])
    wp = (t >= 4.0).astype(float)
    fm = m.flight_metrics(t, pos, np.gradient(pos, t, axis=0), np.zeros(t.size),
                          np.zeros(t.size), ref, np.full(t.size, "mission"), wp,
                          disturbance_onsets_s=(7.0,))
    n = fm.axis("n")
    assert n.rise_time_s == pytest.approx(tau * math.log(9), rel=2e-3)
    assert n.lead_s == pytest.approx(lead - tau * math.log(10 / 9), abs=3e-3)
    assert n.overshoot_m < 1e-3  # the gust's push is not step overshoot
    (d,) = fm.disturbances
    assert d.onset_s == 7.0 and d.peak_m == pytest.approx(0.1, abs=2e-3)
