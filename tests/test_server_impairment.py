"""Seeded link impairment: the pure model, and the server applying it on the wire."""

from __future__ import annotations

import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from server_harness import MavClient, PlantProcess, free_udp_port, free_udp_socket
from sitl_plant.impairment import ImpairmentConfig, LinkImpairment


def _draw(config: ImpairmentConfig, seed: int, n: int = 20000) -> list[list[float]]:
    link = LinkImpairment(config, np.random.default_rng(seed))
    return [link.arrivals(i * 0.01) for i in range(n)]


def test_loss_duplication_latency_and_jitter_follow_the_config():
    config = ImpairmentConfig(loss_pct=10.0, latency_ms=40.0, jitter_ms=5.0, duplicate_pct=5.0)
    arrivals = _draw(config, seed=1)
    lost = sum(1 for a in arrivals if not a) / len(arrivals)
    doubled = sum(1 for a in arrivals if len(a) == 2) / len(arrivals)
    assert lost == pytest.approx(0.10, abs=0.01)
    assert doubled == pytest.approx(0.05 * 0.9, abs=0.01)
    delays = np.array([t - i * 0.01 for i, a in enumerate(arrivals) for t in a])
    assert delays.min() >= 0.0
    assert np.mean(delays) == pytest.approx(0.040, abs=0.001)
    assert np.std(delays) == pytest.approx(0.005, rel=0.05)


def test_impairment_is_reproducible_from_its_seed_and_off_by_default():
    config = ImpairmentConfig(loss_pct=30.0, jitter_ms=2.0)
    assert _draw(config, 5, 500) == _draw(config, 5, 500)
    assert _draw(config, 5, 500) != _draw(config, 6, 500)
    assert not ImpairmentConfig().active
    assert _draw(ImpairmentConfig(), 0, 10) == [[i * 0.01] for i in range(10)]


def test_bad_impairment_values_are_refused_naming_the_option():
    with pytest.raises(ValueError, match="--loss-pct"):
        ImpairmentConfig(loss_pct=120.0)
    with pytest.raises(ValueError, match="--latency-ms"):
        ImpairmentConfig(latency_ms=-1.0)


def test_server_drops_and_delays_on_the_wire():
    sock = free_udp_socket()
    with PlantProcess("--loss-pct", "25", "--latency-ms", "40", "--seed", "2",
                      offboard_remote_port=sock.getsockname()[1],
                      gcs_remote_port=free_udp_port()) as proc:
        client = MavClient(sock, proc.ready.offboard_local)
        try:
            client.poll(0.2)
            got = [m for m in client.poll(1.0) if m.get_type() == "ATTITUDE"]
            assert 55 <= len(got) <= 92  # 100 Hz, a quarter lost
            gaps = np.diff(sorted(m.time_boot_ms for m in got))
            assert gaps.max() >= 20  # lost ones leave holes
            round_trips = []
            for _ in range(8):  # request and reply both cross the impaired link
                start = time.monotonic()
                client.send(mavlink.MAVLink_param_request_read_message(1, 1, b"MPC_THR_HOVER", -1))
                reply = client.wait_type("PARAM_VALUE", 0.25)
                if reply is not None:
                    round_trips.append(time.monotonic() - start)
            assert round_trips and min(round_trips) >= 0.075  # 2 x 40 ms, less timer slack
        finally:
            client.close()
