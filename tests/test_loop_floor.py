"""The bare-loop benchmark (`companion bench --loop-floor`): its tick grid and deadline count."""

import pytest

from companion.evaluation.bench import main as bench_main
from companion.evaluation.loop_floor import loop_floor


def test_work_longer_than_the_period_misses_every_tick_and_skips_the_overrun_ones():
    """15 ms of work at 100 Hz: each tick ends after the next was due (a missed deadline) and
    the grid runs the latest tick due: ticks 0, 1, 3, 4, 6, ... (two of every three) run."""
    f = loop_floor(0.6, rate_hz=100.0, work_s=0.015)
    assert f["missed_deadlines"] == f["ticks"]
    assert 34 <= f["ticks"] <= 41 and f["skipped_ticks"] == 60 - f["ticks"]


def test_work_well_inside_the_period_runs_every_tick_on_the_grid():
    f = loop_floor(0.5, rate_hz=50.0, work_s=0.0)
    assert f["ticks"] + f["skipped_ticks"] == 25
    assert f["wake_late_ms_p50"] >= 0.0 and f["wake_late_ms_max"] >= f["wake_late_ms_p99"]


def test_nonsense_is_refused():
    with pytest.raises(ValueError, match="seconds > 0"):
        loop_floor(0.0)
    with pytest.raises(SystemExit):
        bench_main(["--loop-floor", "-1"])
