"""``sitl-plant bench``: its step-response table beside PX4 SITL's, the JSON it writes and the
step plot."""

from __future__ import annotations

import json
import math

import pytest

from sitl_plant import bench
from sitl_plant.step_response import median_figures, reference_records


@pytest.fixture(scope="module")
def comparison_10():
    return bench.px4_step_comparison(10, 500.0)


def test_the_table_has_every_step_with_px4s_median_inside_its_spread(comparison_10):
    doc, flown = comparison_10
    assert [(r["axis"], r["target_deg"]) for r in doc["steps"]] == [
        ("roll", 10), ("roll", -10), ("roll", 0), ("pitch", 10), ("pitch", -10), ("pitch", 0)]
    assert doc["px4_runs"] == len(reference_records(10)) == 6
    median, _, _ = median_figures(reference_records(10))
    for row, px4 in zip(doc["steps"], median):
        for name in bench.FIGURES:
            assert row["px4_min"][name] <= row["px4_median"][name] <= row["px4_max"][name]
            assert row["px4_median"][name] == getattr(px4, name)
            assert math.isfinite(row["plant"][name])
    assert len(flown.attitude) > 500


def test_the_plants_figures_in_the_table_are_px4s(comparison_10):
    """What the bench prints agrees with the replay test's criterion (±15 %, 5 points)."""
    doc, _ = comparison_10
    for row in doc["steps"]:
        for name in ("t10_ms", "t63_ms", "t90_ms"):
            assert row["plant"][name] == pytest.approx(row["px4_median"][name], rel=0.15)
        assert abs(row["plant"]["overshoot_pct"] - row["px4_median"]["overshoot_pct"]) <= 5.0
    medians = doc["median_over_steps"]
    assert medians["plant"]["t63_ms"] == pytest.approx(medians["px4"]["t63_ms"], rel=0.05)
    assert max(doc["rms_vs_px4_run1_deg"].values()) < 1.0


def test_the_text_table_has_a_line_per_step_the_medians_and_the_rms(comparison_10):
    doc, _ = comparison_10
    lines = bench.comparison_lines(doc)
    assert "±10 deg" in lines[0] and "6 recorded runs" in lines[0]
    assert len(lines) == 2 + 6 + 2
    assert lines[-2].lstrip().startswith("median of the steps")
    assert "RMS attitude difference" in lines[-1]


def test_bench_writes_its_figures_and_the_step_plot(tmp_path, capsys):
    out, png = tmp_path / "bench.json", tmp_path / "steps.png"
    assert bench.main(["--seconds", "0.4", "--repeat", "1", "--json", str(out),
                       "--step-plot", str(png)]) == 0
    printed = capsys.readouterr().out
    assert "inner loop vs PX4 SITL, ±10 deg" in printed and "±25 deg" in printed
    doc = json.loads(out.read_text())
    assert [(r["mode"], r["scenario"]) for r in doc["results"]] == list(bench.CASES)
    assert all(r["real_time_factor"] > 0 for r in doc["results"])
    assert [c["amplitude_deg"] for c in doc["px4_step_comparison"]] == [10, 25]
    assert len(doc["step_responses"]) == 3
    data = png.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000
