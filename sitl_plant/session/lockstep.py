"""Lockstep with the client: simulated time advances only when the client's step has arrived.

As PX4 SITL waits for its simulator in lockstep, the plant (``sitl-plant --lockstep``) waits for
its client; docs/plant-server.md#lockstep. Both directions use NAMED_VALUE_INT named
``LOCKSTEP``:

* the client's **stamp**, sent after everything it had to say at a tick (its setpoint, the
  commands it awaited): ``time_boot_ms`` = the tick it has just stepped (the plant's time),
  ``value`` = the vehicle time, ms, at which its next step is due (:data:`RELEASE`: it stops
  stepping);
* the plant's **marker**, sent once it has run to that time, after all telemetry due up to it
  and a LOCAL_POSITION_NED and ATTITUDE of that instant: ``time_boot_ms`` = the tick reached,
  ``value`` = wall timeouts so far.

Setpoints are not flown on arrival: a stamp flies the latest setpoint that came in while the
plant waited for it and differs from the one in force. MAVSDK re-sends the setpoint in force
(or, in a race, the one before it) on its own 20 Hz wall timer, so a re-send never wins; those
that come in while the plant runs between ticks are counted and dropped. This part is pure: the
server owns the wall clock (the timeout) and the pacing.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from sitl_plant.session.offboard import AttitudeSetpoint

STAMP_NAME = "LOCKSTEP"
"""NAMED_VALUE_INT name of stamps and markers."""
RELEASE = -1
"""Stamp value: the client stops stepping; time stands still until its next stamp."""

Candidate = tuple["AttitudeSetpoint", bool]
"""A checked setpoint and whether it is a sign of life."""


class LockstepState(enum.Enum):
    WAITING = "waiting"
    """Time stands still until a stamp: before the first one, and after a release."""
    RUNNING = "running"
    """Advancing to :attr:`Lockstep.limit_s`."""
    BLOCKED = "blocked"
    """At :attr:`Lockstep.limit_s`, waiting for the stamp of that tick."""
    FREE = "free"
    """After a wall timeout: running free (setpoints flown on arrival) until a stamp."""


@dataclass
class LockstepCounters:
    """Cumulative lockstep counts (exit summary, ground truth)."""

    stamps: int = 0
    """Stamps accepted."""
    stale_stamps: int = 0
    """Stamps for another tick than the one waited for (ignored)."""
    ticks: int = 0
    """Ticks reached (markers sent after a run)."""
    timeouts: int = 0
    """Waits for a stamp that ran out of wall time: the flight is not lockstep throughout."""
    releases: int = 0
    resends_dropped: int = 0
    """Setpoints that came in while the plant ran between ticks (MAVSDK's re-sends)."""


def ms(t_s: float) -> int:
    """Simulated seconds as the integer milliseconds of ``time_boot_ms``."""
    return int(round(t_s * 1000.0))


class Lockstep:
    """The lockstep state machine: which stamp is awaited, how far time may run, which setpoint
    a stamp flies."""

    def __init__(self, start_s: float) -> None:
        self.state = LockstepState.WAITING
        self.limit_s = start_s
        """Simulated time the plant may run to (meaningful while RUNNING / BLOCKED)."""
        self.link: str | None = None
        """Link of the latest stamp: where the tick's telemetry and marker go."""
        self.stepped = False
        """A stamp has been accepted since the start."""
        self.counters = LockstepCounters()
        self._candidates: list[Candidate] = []

    @property
    def holding(self) -> bool:
        """Time stands still (waiting for a stamp)."""
        return self.state in (LockstepState.WAITING, LockstepState.BLOCKED)

    @property
    def engaged(self) -> bool:
        """Setpoints go through the stamps (not after a timeout)."""
        return self.state is not LockstepState.FREE

    @property
    def watched(self) -> bool:
        """The wall timeout must run: a tick is awaited, or a client streams setpoints before
        its first stamp (a client that does not step at all)."""
        return self.state is LockstepState.BLOCKED or (
            self.state is LockstepState.WAITING and not self.stepped and bool(self._candidates))

    def offer(self, setpoint: AttitudeSetpoint, alive: bool) -> bool:
        """A checked setpoint came in; True if it is to be flown now (running free)."""
        if self.state is LockstepState.FREE:
            return True
        if self.state is LockstepState.RUNNING:
            self.counters.resends_dropped += 1
        else:
            self._candidates.append((setpoint, alive))
        return False

    def on_stamp(self, tick_ms: int, next_ms: int, now_s: float, link: str,
                 in_force: AttitudeSetpoint | None) -> tuple[bool, Candidate | None]:
        """A stamp arrived at sim time ``now_s``; (accepted, the setpoint to fly now or None)."""
        now_ms = ms(now_s)
        state = self.state
        if state is LockstepState.FREE:
            if next_ms <= now_ms:
                self.counters.stale_stamps += 1
                return False, None
            self._run_to(next_ms, link)
            return True, None
        if state is LockstepState.RUNNING or tick_ms != now_ms or (
                next_ms != RELEASE and next_ms <= now_ms):
            self.counters.stale_stamps += 1
            return False, None
        chosen = self._choose(in_force)
        if next_ms == RELEASE:
            self.state = LockstepState.WAITING
            self.counters.releases += 1
            self.link = link
        else:
            self._run_to(next_ms, link)
        return True, chosen

    def reached(self) -> None:
        """The plant has run to :attr:`limit_s` (and sent the tick's marker)."""
        self.state = LockstepState.BLOCKED
        self.counters.ticks += 1

    def on_timeout(self) -> Candidate | None:
        """The wall timeout ran out: run free; returns the latest setpoint to fly, if any."""
        self.state = LockstepState.FREE
        self.counters.timeouts += 1
        latest = self._candidates[-1] if self._candidates else None
        self._candidates.clear()
        return latest

    def _run_to(self, next_ms: int, link: str) -> None:
        self.state = LockstepState.RUNNING
        self.limit_s = next_ms / 1000.0
        self.link = link
        self.stepped = True
        self.counters.stamps += 1

    def _choose(self, in_force: AttitudeSetpoint | None) -> Candidate | None:
        """The latest candidate that differs from ``in_force`` (else the latest: it re-confirms
        the one in force), and clear them."""
        candidates, self._candidates = self._candidates, []
        for candidate in reversed(candidates):
            if candidate[0] != in_force:
                return candidate
        return candidates[-1] if candidates else None
