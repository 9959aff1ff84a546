"""Seeded link impairment: loss, latency, jitter and duplication of UDP datagrams.

Pure: for each datagram it returns the simulated times at which copies arrive (none if lost),
from an injected ``numpy.random.Generator``, so a run is reproducible from its seed. Times are
simulated seconds, so a 10x run sees the same link as a real-time run. The server applies it to
both directions of both links, each with its own generator.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass

import numpy as np


MAX_DELAY_MS = 10_000.0
"""Largest latency or jitter (simulated ms): a link slower than this is a lost link."""
MAX_IN_FLIGHT = 10_000
"""Datagrams one direction of one link may hold in flight; more are dropped (counted)."""


@dataclass(frozen=True)
class ImpairmentConfig:
    """What the link does to each datagram."""

    loss_pct: float = 0.0
    """Probability that a datagram is lost, percent (0..100)."""
    latency_ms: float = 0.0
    """Added one-way delay, simulated ms."""
    jitter_ms: float = 0.0
    """Standard deviation of a normal delay variation added to the latency, ms (delay >= 0;
    datagrams may be reordered, as on UDP)."""
    duplicate_pct: float = 0.0
    """Probability that a datagram arrives twice, percent (0..100)."""

    def __post_init__(self) -> None:
        for name in ("loss_pct", "duplicate_pct"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0.0 <= value <= 100.0):
                raise ValueError(f"--{name.replace('_', '-')}: must be within [0, 100], got {value!r}")
        for name in ("latency_ms", "jitter_ms"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0.0 <= value <= MAX_DELAY_MS):
                raise ValueError(f"--{name.replace('_', '-')}: must be within "
                                 f"[0, {MAX_DELAY_MS:g}], got {value!r}")

    @property
    def active(self) -> bool:
        """False when the link is perfect (the server then skips the impairment entirely)."""
        return any((self.loss_pct, self.latency_ms, self.jitter_ms, self.duplicate_pct))


class LinkImpairment:
    """One direction of one link."""

    def __init__(self, config: ImpairmentConfig, rng: np.random.Generator) -> None:
        self.config = config
        self._rng = rng
        self.lost = 0
        self.duplicated = 0
        self.overflowed = 0
        """Copies dropped because MAX_IN_FLIGHT were already in flight."""
        self._in_flight: list[float] = []  # heap of the arrival times still ahead

    def arrivals(self, now_s: float) -> list[float]:
        """Arrival times (sim s) of the copies of a datagram sent at ``now_s``; [] if lost."""
        cfg = self.config
        rng = self._rng
        if cfg.loss_pct and rng.random() * 100.0 < cfg.loss_pct:
            self.lost += 1
            return []
        copies = 1
        if cfg.duplicate_pct and rng.random() * 100.0 < cfg.duplicate_pct:
            copies = 2
            self.duplicated += 1
        in_flight = self._in_flight
        while in_flight and in_flight[0] <= now_s:
            heapq.heappop(in_flight)
        times = []
        for _ in range(copies):
            delay_ms = cfg.latency_ms
            if cfg.jitter_ms:
                delay_ms += cfg.jitter_ms * rng.standard_normal()
            arrival = now_s + max(0.0, delay_ms) * 1e-3
            if arrival > now_s:
                if len(in_flight) >= MAX_IN_FLIGHT:
                    self.overflowed += 1
                    continue
                heapq.heappush(in_flight, arrival)
            times.append(arrival)
        return times
