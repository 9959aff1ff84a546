"""One fuzz run's configuration, and what it measured with the verdicts drawn from that."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field


@dataclass(frozen=True)
class FuzzConfig:
    """One fuzz run."""

    datagrams: int = 100_000
    """Hostile datagrams of the fuzz phase."""
    rate_hz: float = 2000.0
    """Fuzz (and link-grab) datagrams per wall second."""
    seed: int = 0
    signing: bool = False
    """Run the plant with a key and MAV_SIGN_CFG=2; the legitimate clients sign."""
    baseline_s: float = 3.0
    """Wall seconds of measurement before the fuzz."""
    settle_s: float = 0.5
    """Wall seconds between the fuzz and re-reading the parameters."""
    log_rate_hz: float = 50.0
    """Ground-truth log rate, simulated Hz."""
    start_timeout_s: float = 20.0
    """Wall seconds to wait for the plant's ready line."""
    grab_datagrams: int = 200
    """Link-grab datagrams (no MAVLink message among them) sent before the legitimate
    client's first frame."""
    grab_settle_s: float = 0.3
    """Wall seconds between the last link-grab datagram and the legitimate client's first
    frame."""


@dataclass
class FuzzReport:
    """What a fuzz run measured; :meth:`verdicts` says whether the plant held."""

    config: dict
    sent_by_kind: dict[str, int] = field(default_factory=dict)
    """Fuzz-phase datagrams sent, by kind (the link-grab ones aside)."""
    fuzz_bytes: int = 0
    send_errors: int = 0
    generate_s: float = 0.0
    """Wall seconds to generate the datagrams."""
    fuzz_wall_s: float = 0.0
    fuzz_rate_hz: float = 0.0
    """Achieved fuzz datagrams per wall second."""
    grab_by_kind: dict[str, int] = field(default_factory=dict)
    """Link-grab datagrams sent before the legitimate client's first frame, by kind."""
    fuzz_socket_datagrams: int = 0
    """Datagrams the fuzzer's own sockets received during the whole run (only the plant knows
    their ports; it must send only to the legitimate clients)."""
    fuzz_socket_messages: int = 0
    """MAVLink messages in those datagrams."""
    baseline_telemetry_hz: float = 0.0
    """Telemetry messages per wall second on the offboard link (TELEMETRY_IDS)."""
    fuzz_telemetry_hz: float = 0.0
    telemetry_ratio: float = 0.0
    baseline_gcs_telemetry_hz: float = 0.0
    fuzz_gcs_telemetry_hz: float = 0.0
    baseline_heartbeat_hz: float = 0.0
    """Offboard-link HEARTBEATs per wall second (from the intervals)."""
    fuzz_heartbeat_hz: float = 0.0
    heartbeats_baseline: list = field(default_factory=list)
    """Distinct (base_mode, custom_mode, system_status) seen before the fuzz."""
    heartbeats_after: list = field(default_factory=list)
    """Distinct (base_mode, custom_mode, system_status) seen from the fuzz to the end."""
    heartbeat_content_changed: bool = False
    armed_seen: bool = False
    mode_changed: bool = False
    legit_bad_frames: int = 0
    """Frames the legitimate clients could not decode or verify."""
    params_read: int = 0
    params_changed: list[str] = field(default_factory=list)
    params_missing_after: list[str] = field(default_factory=list)
    plant_exit_code: int | None = None
    plant_died_early: bool = False
    exit_s: float = 0.0
    """Wall seconds from SIGTERM to the plant's exit."""
    summary: str = ""
    plant_datagrams_received: int = 0
    datagrams_to_plant: int = 0
    """Datagrams sent to the plant, link-grab, fuzz and legitimate clients together; those it
    did not receive were dropped by the kernel (its socket's receive buffer was full)."""
    plant_malformed: int = 0
    clock_slips: int = 0
    late_timers: int = 0
    signing_counters: dict[str, int] = field(default_factory=dict)
    handler_errors: int = 0
    handler_error_kinds: dict[str, int] = field(default_factory=dict)
    handler_error_texts: list[str] = field(default_factory=list)
    log_rows: int = 0
    log_nonfinite_rows: int = 0
    log_nonfinite_example: str = ""

    def verdicts(self) -> dict[str, bool]:
        """Check -> held."""
        base_hb = self.baseline_heartbeat_hz
        hb_rate_ok = base_hb > 0 and abs(self.fuzz_heartbeat_hz - base_hb) <= 0.1 * base_hb
        signing = bool(self.config.get("signing"))
        out = {
            "no_crash": self.plant_exit_code == 0 and not self.plant_died_early,
            "no_nan": self.log_rows > 0 and self.log_nonfinite_rows == 0,
            "telemetry_rate_within_10pct": (self.baseline_telemetry_hz > 0 and
                                            self.fuzz_telemetry_hz
                                            >= 0.9 * self.baseline_telemetry_hz),
            "heartbeats_unchanged": hb_rate_ok and not (signing and self.heartbeat_content_changed),
            "no_parameter_changed": (self.params_read > 0 and not self.params_changed
                                     and not self.params_missing_after),
            "no_handler_errors": self.handler_errors == 0,
            "link_kept_by_first_valid_client": self.link_kept(),
        }
        if signing:
            out["no_command_obeyed"] = not self.armed_seen and not self.mode_changed
        return out

    def link_kept(self) -> bool:
        """The fuzzer's sockets heard nothing from the plant, and the legitimate clients got
        their telemetry on both links before and during the fuzz."""
        telemetry = (self.baseline_telemetry_hz, self.fuzz_telemetry_hz,
                     self.baseline_gcs_telemetry_hz, self.fuzz_gcs_telemetry_hz)
        return self.fuzz_socket_datagrams == 0 and all(hz > 0 for hz in telemetry)

    def to_dict(self) -> dict:
        """The report and its verdicts as JSON-ready data."""
        return {**dataclasses.asdict(self), "verdicts": self.verdicts()}
