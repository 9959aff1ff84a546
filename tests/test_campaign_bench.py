"""`companion campaign bench`: the pure summary on constructed trials, and a tiny real run (1 and
2 workers, one short flight per worker, local engine) in lockstep at full speed, as campaigns
fly by default."""

from __future__ import annotations

import json
import math

import pytest

from companion.evaluation import campaign
from companion.evaluation.campaign_bench import BenchTrial, bench_markdown, bench_summary
from server_harness import truth_meta
from test_campaign import plant_pids
from test_campaign_grid import short_grid


def test_summary_figures_and_projections_on_constructed_trials():
    trials = [BenchTrial(1, 2, 2, 0, wall_s=60.0, cpu_s=20.0, sim_s=64.0),
              BenchTrial(2, 4, 4, 1, wall_s=80.0, cpu_s=44.0, sim_s=128.0)]
    s = bench_summary(trials, cores=2, flights=1000)
    one, two = s["trials"]
    assert one["flights_per_min"] == pytest.approx(2.0) and two["flights_per_min"] == 3.0
    assert one["cpu_per_sim_s"] == pytest.approx(20 / 64) and two["sim_per_wall"] == 1.6
    assert s["best_workers"] == 2
    assert s["cpu_per_sim_s"] == pytest.approx(64 / 192)          # all trials: Σcpu / Σsim
    assert s["sim_s_per_flight"] == pytest.approx(32.0)
    assert s["projected_wall_s_measured"] == pytest.approx(1000 / 3.0 * 60)
    assert s["projected_wall_s_cpu_bound"] == pytest.approx(1000 * 32 * (64 / 192) / 2)
    md = bench_markdown(s)
    assert "| 2 | 4 | 4 | 1 | 80.0 | 3.00 |" in md and "5 h 33 min" in md
    empty = bench_summary([], cores=2)
    assert empty["best_workers"] is None and math.isnan(empty["cpu_per_sim_s"])


def test_tiny_bench_measures_throughput_and_cpu_cost(tmp_path, capsys):
    grid = short_grid(tmp_path / "grid")
    out = tmp_path / "bench"
    logs = tmp_path / "logs"
    code = campaign.main(["bench", "--grid", str(grid), "--case", "short", "--workers", "1,2",
                          "--flights-per-worker", "1", "--engine", "local", "--out", str(out),
                          "--logs", str(logs)])
    printed = capsys.readouterr().out
    assert code == 0, printed
    data = json.loads((out / "bench.json").read_text())
    assert data["setting"]["lockstep"] == "on"
    assert data["setting"]["speed factor"].startswith("0 (as fast as the CPU allows)")
    assert [t["workers"] for t in data["trials"]] == [1, 2]
    assert [t["flights"] for t in data["trials"]] == [1, 2]
    # every plant ran in lockstep at full speed and never ran free: the plants waited for
    # nothing but the companions' steps, so the throughput is the CPU's
    metas = [truth_meta(p) for p in sorted(logs.rglob("*.truth.csv"))]
    assert len(metas) == 3
    for meta in metas:
        assert meta["lockstep"].startswith("on") and meta["speed_factor"] == "0"
        assert meta["lockstep_result"].startswith("held"), meta["lockstep_result"]
    for t in data["trials"]:
        # in lockstep a loaded machine slows a flight down but does not change it: every
        # flight lands, none timed out
        assert t["ok"] == t["flights"] and t["degraded"] == 0
        assert 10.0 < t["sim_s_per_flight"] < 40.0
        # one flight needs a CPU for a fraction of each simulated second (plant physics at
        # 500 Hz, the 20 Hz loop, MAVSDK): well above nothing, below 2 CPUs
        assert 0.02 < t["cpu_per_sim_s"] < 2.0
        assert t["flights_per_min"] == pytest.approx(60 * t["flights"] / t["wall_s"])
    best = max(data["trials"], key=lambda t: t["flights_per_min"])
    assert data["projected_wall_s_measured"] == pytest.approx(1000 * 60 / best["flights_per_min"])
    assert (out / "bench.md").read_text().startswith("# Campaign benchmark")
    assert "flights/min" in printed and "Projected wall time of 1000" in printed
    assert plant_pids(str(tmp_path)) == []
