"""The plant under hostile traffic (``sitl_plant.fuzz``): short seeded runs over the wire, and the
datagram generators themselves."""

from __future__ import annotations

import collections
import dataclasses

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from sitl_plant.fuzz import (GRAB_KINDS, KINDS, MAX_DATAGRAM, MAX_RANDOM_LEN, SIGNING_KINDS,
                             UNKNOWN_12, DatagramGenerator, FuzzConfig, FuzzReport,
                             SigningAttack, default_param_specs, format_report,
                             hostile_datagrams, link_grab_datagrams, run_fuzz)
from sitl_plant.fuzz.link_grab import holds_no_message
from sitl_plant.mavlink_codec import LinkCodec

ATTACK = SigningAttack(bytes(range(32)), 7, 245, mavlink.MAV_COMP_ID_ONBOARD_COMPUTER,
                       10**14)


@pytest.fixture(scope="module")
def specs():
    return default_param_specs()


@pytest.mark.parametrize("signing", [False, True], ids=["unsigned", "signed"])
def test_the_plant_holds_under_a_short_fuzz(signing):
    report = run_fuzz(FuzzConfig(datagrams=3000, rate_hz=1500.0, seed=1, signing=signing,
                                 baseline_s=2.0, settle_s=0.3))
    assert sum(report.sent_by_kind.values()) == 3000
    assert set(report.sent_by_kind) == set(SIGNING_KINDS if signing else KINDS)
    assert sum(report.grab_by_kind.values()) == 200
    assert set(report.grab_by_kind) == set(GRAB_KINDS)
    failed = [name for name, ok in report.verdicts().items() if not ok]
    assert not failed, format_report(report)
    assert report.fuzz_socket_datagrams == 0
    if signing:
        assert report.signing_counters["unsigned_dropped"] > 0
        assert report.signing_counters["replayed"] > 0
        assert report.signing_counters["bad_signature"] > 0


@pytest.mark.parametrize("signing", [None, ATTACK], ids=["unsigned", "signed"])
def test_hostile_datagrams_are_seeded_bounded_and_cover_every_kind(specs, signing):
    def draw(seed):
        return list(hostile_datagrams(np.random.default_rng(seed), 700, params=specs,
                                      signing=signing))
    first = draw(5)
    assert first == draw(5)
    assert first != draw(6)
    kinds = collections.Counter(kind for kind, _, _ in first)
    assert set(kinds) == set(SIGNING_KINDS if signing else KINDS)
    assert {link for _, link, _ in first} == {"offboard", "gcs"}
    assert all(1 <= len(data) <= MAX_DATAGRAM for _, _, data in first)
    assert all(len(data) <= MAX_RANDOM_LEN for kind, _, data in first if kind == "random-bytes")


def test_without_signing_nothing_the_plant_obeys_by_design_is_sent(specs):
    """Decode every frame as the plant does: no arm, termination, mode change, in-range set."""
    gen = DatagramGenerator(np.random.default_rng(0), specs, None)
    codec = LinkCodec(1, 1)
    decoded = 0
    for _, _, data in hostile_datagrams(np.random.default_rng(2), 3000, params=specs):
        for message in codec.decode(data).messages:
            decoded += 1
            assert not gen.obeyed_by_design(message), message
    assert decoded > 1000


def test_link_grab_datagrams_are_seeded_and_hold_no_message():
    """pymavlink hands the unknown-id frames over as messages; the plant's codec must not."""
    def draw(seed):
        return list(link_grab_datagrams(np.random.default_rng(seed), 300))
    first = draw(3)
    assert first == draw(3)
    assert first != draw(4)
    assert first[:2] == [("unknown-message", "offboard", UNKNOWN_12),
                         ("unknown-message", "gcs", UNKNOWN_12)]
    assert set(collections.Counter(kind for kind, _, _ in first)) == set(GRAB_KINDS)
    assert {link for _, link, _ in first} == {"offboard", "gcs"}
    assert all(1 <= len(data) <= MAX_DATAGRAM and holds_no_message(data)
               for _, _, data in first)
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    assert isinstance(parser.parse_buffer(UNKNOWN_12)[0], mavlink.MAVLink_unknown)
    codec = LinkCodec(1, 1)
    decoded = [codec.decode(data) for _, _, data in first]
    assert not any(d.messages for d in decoded)
    assert sum(d.unknown for d in decoded) > 0  # CRC-valid frames of unknown ids among them


def test_a_link_that_followed_the_fuzzer_fails_the_link_verdict():
    held = FuzzReport(config={}, baseline_telemetry_hz=300.0, fuzz_telemetry_hz=300.0,
                      baseline_gcs_telemetry_hz=30.0, fuzz_gcs_telemetry_hz=30.0)
    assert held.verdicts()["link_kept_by_first_valid_client"]
    grabbed = dataclasses.replace(held, fuzz_socket_datagrams=1)
    assert not grabbed.verdicts()["link_kept_by_first_valid_client"]
    starved = dataclasses.replace(held, baseline_gcs_telemetry_hz=0.0)
    assert not starved.verdicts()["link_kept_by_first_valid_client"]
