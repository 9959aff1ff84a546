"""Bounds on everything a user or a packet can size, and SIGTERM served within a second."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest

from server_harness import PlantProcess, free_udp_port
from sitl_plant.impairment import ImpairmentConfig, LinkImpairment, MAX_IN_FLIGHT
from sitl_plant.server import ServerOptions

import numpy as np


@pytest.mark.parametrize("args, flag", [
    (["--physics-rate-hz", "1e9"], "--physics-rate-hz"),
    (["--physics-rate-hz", "nan"], "--physics-rate-hz"),
    (["--speed-factor", "1e6"], "--speed-factor"),
    (["--speed-factor", "1e-300"], "--speed-factor"),
    (["--latency-ms", "1e300"], "--latency-ms"),
    (["--jitter-ms", "inf"], "--jitter-ms"),
    (["--log-rate-hz", "1e9"], "--log-rate-hz"),
    (["--log-max-mb", "-1"], "--log-max-mb"),
])
def test_out_of_range_options_are_refused_before_anything_runs(args, flag):
    result = subprocess.run([sys.executable, "-m", "sitl_plant", "--offboard-local-port", "0",
                             "--gcs-local-port", "0", *args],
                            capture_output=True, text=True, timeout=30)
    assert result.returncode == 2
    assert flag in result.stderr and "Traceback" not in result.stderr
    assert result.stdout == ""  # never got as far as the ready line


def test_server_options_bound_the_physics_and_the_clock():
    with pytest.raises(ValueError, match="--physics-rate-hz"):
        ServerOptions(physics_rate_hz=100.0)
    with pytest.raises(ValueError, match="--tlog and --log"):
        ServerOptions(log_path="x", tlog_path="x")
    ServerOptions(physics_rate_hz=20000.0, speed_factor=1000.0)  # the largest accepted


def test_an_impaired_link_holds_a_bounded_number_of_datagrams_in_flight():
    impair = LinkImpairment(ImpairmentConfig(latency_ms=10_000.0), np.random.default_rng(0))
    n = MAX_IN_FLIGHT + 500
    delivered = sum(len(impair.arrivals(i * 1e-6)) for i in range(n))
    assert delivered == MAX_IN_FLIGHT and impair.overflowed == 500
    assert len(impair.arrivals(20.0)) == 1  # once they have arrived, room again


def _rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise AssertionError("no VmRSS")


def test_an_overloaded_plant_slips_its_clock_stays_small_and_ends_at_once_on_sigterm():
    # 20 kHz physics at 1000x asks for 2e7 steps per wall second: no machine keeps up.
    with PlantProcess("--physics-rate-hz", "20000", "--speed-factor", "1000",
                      offboard_remote_port=free_udp_port(),
                      gcs_remote_port=free_udp_port()) as proc:
        time.sleep(3.0)
        rss_mb = _rss_mb(proc.proc.pid)
        start = time.monotonic()
        code = proc.stop(timeout_s=5.0)
        took_s = time.monotonic() - start
    assert code == 0
    assert took_s < 1.0, f"SIGTERM took {took_s:.2f} s"
    assert rss_mb < 300, f"RSS {rss_mb:.0f} MB"
    summary = proc.stderr
    slips = int(summary.split("clock slips ")[1].split(";")[0].split()[0])
    sim_s, wall_s = (float(summary.split(key)[1].split()[0]) for key in ("sim ", "in wall "))
    assert slips > 0 and sim_s < 0.5 * 1000 * wall_s, summary  # fell behind, and said so
