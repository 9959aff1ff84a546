"""The plant under hostile traffic (``sitl_plant.fuzz``): short seeded runs over the wire, and the
datagram generator itself."""

from __future__ import annotations

import collections

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from sitl_plant.fuzz import (KINDS, MAX_DATAGRAM, MAX_RANDOM_LEN, SIGNING_KINDS, FuzzConfig,
                             SigningAttack, _Generator, default_param_specs, format_report,
                             hostile_datagrams, run_fuzz)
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
    failed = [name for name, ok in report.verdicts().items() if not ok]
    assert not failed, format_report(report)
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
    gen = _Generator(np.random.default_rng(0), specs, None)
    codec = LinkCodec(1, 1)
    decoded = 0
    for _, _, data in hostile_datagrams(np.random.default_rng(2), 3000, params=specs):
        for message in codec.decode(data).messages:
            decoded += 1
            assert not gen.obeyed_by_design(message), message
    assert decoded > 1000
