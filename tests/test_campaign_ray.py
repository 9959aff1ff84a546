"""`companion campaign --engine ray` on a local Ray instance: real plants, real MAVSDK, each
flight a Ray task; the wind level reaches the plant (as its --wind-scale); Ray is shut down and
no plant is left."""

from __future__ import annotations

import pytest
import ray

from companion.evaluation import campaign
from companion.evaluation.campaign_table import read_table
from server_harness import truth_meta
from test_campaign import plant_pids
from test_campaign_grid import short_grid


def test_flights_on_local_ray_stream_into_the_table(tmp_path, capsys):
    assert not ray.is_initialized()
    grid = short_grid(tmp_path / "grid", levels=(1.0, 1.5))
    out = tmp_path / "out"
    try:
        code = campaign.main([str(grid), "--engine", "ray", "--jobs", "2", "--out", str(out)])
    finally:
        if ray.is_initialized():   # the engine shuts its own Ray down; never leave one behind
            ray.shutdown()
            pytest.fail("the Ray engine left Ray running")
    printed = capsys.readouterr().out
    assert code == 0, printed
    assert "2 to fly on ray with 2 at a time" in printed
    rows = {r["wind_level"]: r for r in read_table(out / campaign.TABLE_NAME)}
    assert set(rows) == {"1", "1.5"}
    for r in rows.values():
        assert r["status"] == "ok" and r["host"] and float(r["cpu_s"]) > 0.5
        assert (out / r["truth_log"]).is_file()
    # the scale reached the plant: 1.5 times the breeze's push on its ground truth, on the same
    # seed (measured, not taken from the plant's word), and the plant says what it was given
    ratio = float(rows["1.5"]["wind_force_mean_n.e"]) / float(rows["1"]["wind_force_mean_n.e"])
    assert ratio == pytest.approx(1.5, rel=0.1)
    assert 2.5 < float(rows["1"]["wind_force_mean_n.e"]) < 3.5
    assert truth_meta(out / rows["1.5"]["truth_log"])["wind_scale"] == "1.5"
    assert truth_meta(out / rows["1"]["truth_log"])["wind_scale"] == "1"
    assert not list((out / "logs").glob("*.scenario.toml"))   # no scenario file written
    assert plant_pids(str(tmp_path)) == []
