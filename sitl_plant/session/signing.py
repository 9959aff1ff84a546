"""MAVLink 2 message signing as PX4 implements it (``mavlink_sign_control.cpp``, MAV_SIGN_CFG).

* The key is PX4's key file: 32 bytes of secret key, then the 8-byte little-endian timestamp
  (10 µs units since 2015-01-01) to start from; a key of 32 bytes alone starts from 0. A key of
  all zeros with timestamp 0 is no key (PX4 then accepts everything).
* MAV_SIGN_CFG: 0 signing optional (every frame accepted), 1 required except on USB links,
  2 always required. This plant's links are UDP, so 1 and 2 both require it.
* Required means: a frame is accepted if its signature is right and its timestamp is new for
  its stream (link id, system, component), else dropped, except RADIO_STATUS, ADSB_VEHICLE and
  COLLISION, which PX4 always lets through unsigned. The check is the MAVLink C library's: the
  signature first (so a forged frame cannot move a stream's timestamp), then a known stream's
  timestamp must grow, and a new stream's may be at most one minute behind ours; at most 16
  streams. The local timestamp follows the newest accepted one.
* With a key every frame the plant sends is signed (PX4 signs whenever it has a key), with the
  link's id and a timestamp that grows by one per frame and never lags the wall clock (UNIX time
  of boot plus simulated time), so a receiver's one-minute rule for new streams holds.
* SETUP_SIGNING is honoured by PX4 only on USB links, so never here: it is counted and ignored.
"""

from __future__ import annotations

import hashlib
import struct
from dataclasses import dataclass, field
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink

KEY_LEN = 32
KEY_FILE_LEN = KEY_LEN + 8
MAX_STREAMS = 16
NEW_STREAM_WINDOW = 60 * 100_000  # one minute, in 10 µs
UNSIGNED_ALLOWED = frozenset({mavlink.MAVLINK_MSG_ID_RADIO_STATUS,
                              mavlink.MAVLINK_MSG_ID_ADSB_VEHICLE,
                              mavlink.MAVLINK_MSG_ID_COLLISION})
SIGN_OPTIONAL = 0
EPOCH_2015_S = 1_420_070_400  # the signing timestamp's origin, 2015-01-01 UTC
_SIGNATURE_LEN = mavlink.MAVLINK_SIGNATURE_BLOCK_LEN  # link id, 6-byte timestamp, 6-byte signature


@dataclass(frozen=True)
class SigningKey:
    """A MAVLink 2 signing key and the timestamp (10 µs since 2015-01-01) to start from."""

    secret: bytes
    timestamp: int = 0

    def __post_init__(self) -> None:
        if len(self.secret) != KEY_LEN:
            raise ValueError(f"signing key: must be {KEY_LEN} bytes, got {len(self.secret)}")

    @property
    def valid(self) -> bool:
        """False for the all-zero key with timestamp 0 (PX4: no key, accept everything)."""
        return self.timestamp != 0 or any(self.secret)


def load_signing_key(path: str) -> SigningKey:
    """Read PX4's key file (40 bytes: key, little-endian uint64 timestamp) or a bare 32-byte
    key; raises ValueError naming the file."""
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise ValueError(f"--signing-key-file {path}: cannot read ({exc.strerror or exc})") from None
    if len(data) == KEY_FILE_LEN:
        return SigningKey(data[:KEY_LEN], struct.unpack("<Q", data[KEY_LEN:])[0])
    if len(data) == KEY_LEN:
        return SigningKey(data)
    raise ValueError(f"--signing-key-file {path}: must hold {KEY_LEN} bytes of key, optionally "
                     f"followed by an 8-byte timestamp (PX4's {KEY_FILE_LEN}-byte "
                     f"mavlink-signing-key.bin), got {len(data)} bytes")


def signature_of(secret: bytes, frame: bytes) -> bytes:
    """The 6-byte signature of a signed MAVLink 2 frame (everything before the signature)."""
    return hashlib.sha256(secret + frame[:-6]).digest()[:6]


@dataclass
class SigningCounters:
    """What signing dropped or let through, for the exit summary and the tests."""

    unsigned_dropped: int = 0
    bad_signature: int = 0
    replayed: int = 0
    """Right signature, but a timestamp the stream already used (or too old for a new one)."""
    unsigned_allowed: int = 0
    setup_signing_ignored: int = 0


@dataclass
class Signing:
    """Checks incoming frames against the key; stamps outgoing ones."""

    key: SigningKey | None
    counters: SigningCounters = field(default_factory=SigningCounters)
    timestamp: int = 0
    """Local timestamp, 10 µs units: the newest of the key's and every accepted frame's."""
    _streams: dict[tuple[int, int, int], int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.key is not None:
            self.timestamp = self.key.timestamp

    def required(self, sign_cfg: int) -> bool:
        """True when incoming frames must be signed (a valid key and MAV_SIGN_CFG 1 or 2)."""
        return self.key is not None and self.key.valid and sign_cfg != SIGN_OPTIONAL

    def accept(self, message: mavlink.MAVLink_message) -> bool:
        """Whether a frame passes when signing is required; counts what it drops."""
        raw = bytes(message.get_msgbuf())
        signed = raw[0] == mavlink.PROTOCOL_MARKER_V2 and raw[2] & mavlink.MAVLINK_IFLAG_SIGNED
        if signed and self._signature_ok(raw, message.get_srcSystem(), message.get_srcComponent()):
            return True
        if message.get_msgId() in UNSIGNED_ALLOWED:
            self.counters.unsigned_allowed += 1
            return True
        if not signed:
            self.counters.unsigned_dropped += 1
        return False

    def observe_time(self, unix_time_s: float) -> None:
        """Keep the local timestamp at least at the wall-clock time (when it is known)."""
        if unix_time_s > EPOCH_2015_S:
            self.timestamp = max(self.timestamp, int((unix_time_s - EPOCH_2015_S) * 100_000))

    def _signature_ok(self, raw: bytes, system: int, component: int) -> bool:
        if len(raw) < _SIGNATURE_LEN + 12 or signature_of(self.key.secret, raw) != raw[-6:]:
            self.counters.bad_signature += 1
            return False
        link_id = raw[-_SIGNATURE_LEN]
        stamp = int.from_bytes(raw[-12:-6], "little")
        stream = (link_id, system, component)
        last = self._streams.get(stream)
        if last is None:
            if stamp + NEW_STREAM_WINDOW < self.timestamp or len(self._streams) >= MAX_STREAMS:
                self.counters.replayed += 1
                return False
        elif stamp <= last:
            self.counters.replayed += 1
            return False
        self._streams[stream] = stamp
        self.timestamp = max(self.timestamp, stamp)
        return True

    def stamp_outgoing(self, encoder: mavlink.MAVLink, link_id: int) -> None:
        """Make ``encoder`` sign what it packs from now on (no-op without a valid key)."""
        if self.key is None or not self.key.valid:
            return
        encoder.signing.secret_key = self.key.secret
        encoder.signing.link_id = link_id
        encoder.signing.sign_outgoing = True
        encoder.signing.timestamp = max(encoder.signing.timestamp, self.timestamp)
