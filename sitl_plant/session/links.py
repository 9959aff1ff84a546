"""The session's two MAVLink links: peers, codecs, stream schedules, the outbox and STATUSTEXT.

* Telemetry streams at PX4's default rates per link (``streams.py``), built from one snapshot
  per deadline (``telemetry.py``); HEARTBEAT at 1 Hz per link: quadrotor, PX4, base_mode /
  custom_mode in PX4's encoding, system_status STANDBY / ACTIVE / CRITICAL (failsafe).
* A link sends to its configured peer until the first valid MAVLink frame arrives, then to that
  frame's sender for good (PX4 keeps the client it first heard); later senders are heard (their
  messages are handled, answers go to the peer) but not followed, and are counted.
* STATUSTEXT goes only to links on which a ground-station (MAV_TYPE_GCS) heartbeat was heard.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Iterator

from pymavlink.dialects.v20 import common as mavlink

from sitl_plant import telemetry
from sitl_plant.mavlink_codec import LinkCodec, statustext_messages
from sitl_plant.session.common import COMPONENT_ID, Address, Datagram, Message, SessionConfig
from sitl_plant.session.signing import Signing
from sitl_plant.streams import LINK_GCS, LINK_OFFBOARD, StreamSchedule
from sitl_plant.telemetry import Snapshot


@dataclass
class Link:
    """One link: its name, current peer, codec (sequence numbers) and stream schedule."""

    name: str
    peer: Address
    codec: LinkCodec
    schedule: StreamSchedule
    gcs_heard: bool = False
    peer_heard: bool = False
    """True once a valid frame fixed :attr:`peer`."""
    foreign_datagrams: int = 0
    """Datagrams with valid frames from a sender other than the peer (heard, not followed)."""

    def hear(self, addr: Address) -> None:
        """A datagram with at least one valid frame came from ``addr``."""
        if not self.peer_heard:
            self.peer, self.peer_heard = addr, True
        elif addr != self.peer:
            self.foreign_datagrams += 1


class Links:
    """The offboard-API and ground-station links and the datagrams queued on them."""

    def __init__(self, config: SessionConfig, system_id: int, start_s: float,
                 signing: Signing) -> None:
        def codec(link_id: int) -> LinkCodec:
            return LinkCodec(system_id, COMPONENT_ID, signer=signing, link_id=link_id)
        self._links = {
            LINK_OFFBOARD: Link(LINK_OFFBOARD, config.offboard_peer, codec(0),
                                StreamSchedule(LINK_OFFBOARD, start_s)),
            LINK_GCS: Link(LINK_GCS, config.gcs_peer, codec(1), StreamSchedule(LINK_GCS, start_s)),
        }
        self._outbox: list[Datagram] = []
        self._statustext_id = 0

    def __getitem__(self, name: str) -> Link:
        return self._links[name]

    def __iter__(self) -> Iterator[Link]:
        return iter(self._links.values())

    def send(self, link: Link, message: Message) -> None:
        """Encode ``message`` on ``link`` and queue it to the link's peer."""
        self._outbox.append((link.name, link.peer, link.codec.encode(message)))

    def statustext(self, severity: int, text: str) -> None:
        """Queue STATUSTEXT to every link where a ground station has said hello (as PX4)."""
        targets = [link for link in self._links.values() if link.gcs_heard]
        if not targets:
            return
        self._statustext_id = self._statustext_id % 65535 + 1
        for message in statustext_messages(severity, text, self._statustext_id):
            for link in targets:
                self.send(link, message)

    def take_outbox(self) -> list[Datagram]:
        """The queued (link, address, bytes), emptying the outbox."""
        out, self._outbox = self._outbox, []
        return out

    def next_due_s(self) -> float:
        """Earliest stream deadline over both links (sim s)."""
        return min(link.schedule.next_due_s() for link in self._links.values())

    def send_due(self, t: float, snapshot: Callable[[], Snapshot]) -> None:
        """Send the streams due at ``t``, all built from one snapshot (taken only if needed)."""
        shot = None
        for link in self._links.values():
            due = link.schedule.due(t)
            if not due:
                continue
            if shot is None:
                shot = snapshot()
            for msg_id in due:
                self.send(link, telemetry.BUILDERS[msg_id](shot))

    def send_snapshot(self, link: Link, msg_ids: list[int], shot: Snapshot) -> None:
        """Send ``msg_ids`` on ``link`` now, built from ``shot``, outside the stream schedule."""
        for msg_id in msg_ids:
            self.send(link, telemetry.BUILDERS[msg_id](shot))

    def send_all_streams(self, shot: Snapshot) -> None:
        """One of every message streamed on each link, from ``shot``; the schedules are left as
        they are (a lockstep plant standing still repeats itself this way)."""
        for link in self._links.values():
            self.send_snapshot(link, link.schedule.active(), shot)

    def on_heartbeat(self, message: Message, link: Link, now: float) -> None:
        """A ground station's heartbeat opens ``link`` to STATUSTEXT."""
        if message.type == mavlink.MAV_TYPE_GCS:
            link.gcs_heard = True
