"""One fuzz run over the wire: the plant process, the legitimate clients, the fuzzer's sockets.

Starts ``python -m sitl_plant`` on ephemeral 127.0.0.1 ports with a legitimate client on each
link (offboard: MAV_TYPE_ONBOARD_CONTROLLER, ground station: MAV_TYPE_GCS; both signed in
signing mode, where the plant runs with a key and MAV_SIGN_CFG=2). Before the clients' first
frame the fuzzer sends the link-grab datagrams (``link_grab.py``) to both links from its own
sockets. Then the client reads every parameter, measures its telemetry and HEARTBEAT for a
baseline, keeps measuring while the fuzzer sends the hostile datagrams (``generate.py``) at
``rate_hz``, reads the parameters again, stops the plant with SIGTERM and reads its exit
summary and ground-truth log. The fuzzer's sockets listen all along.
"""

from __future__ import annotations

import dataclasses
import math
import select
import struct
import tempfile
import time
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from sitl_plant import streams
from sitl_plant.fuzz.client import HOST, LegitClient, Phase, now_stamp
from sitl_plant.fuzz.generate import LINKS, SIGNING_KINDS, hostile_datagrams
from sitl_plant.fuzz.link_grab import GRAB_KINDS, link_grab_datagrams
from sitl_plant.fuzz.obeyed import PLANT_COMPID, PLANT_SYSID, TELEMETRY_IDS
from sitl_plant.fuzz.plant_process import PlantProcess
from sitl_plant.fuzz.readouts import check_log, parse_stderr
from sitl_plant.fuzz.report import FuzzConfig, FuzzReport
from sitl_plant.fuzz.sender import FuzzSender, FuzzSockets
from sitl_plant.fuzz.signing_attack import SigningAttack

ARM_BIT = mavlink.MAV_MODE_FLAG_SAFETY_ARMED
GRAB_SEED = 0x6AB
"""Mixed with the run's seed for the link-grab datagrams (the fuzz datagrams keep the seed)."""
OFFBOARD_LINK_ID, GCS_LINK_ID = 7, 8
"""The legitimate clients' signing link ids."""


def run_fuzz(config: FuzzConfig = FuzzConfig()) -> FuzzReport:
    """Run one fuzz benchmark (module docstring); every process, socket and file is cleaned up."""
    with tempfile.TemporaryDirectory(prefix="sitl-plant-fuzz-") as tmp:
        run = FuzzRun(config, Path(tmp))
        try:
            return run.run()
        finally:
            run.close()


class FuzzRun:
    """One fuzz run in the temporary directory ``tmp``."""

    def __init__(self, config: FuzzConfig, tmp: Path) -> None:
        self.config = config
        self.tmp = tmp
        self.report = FuzzReport(config=dataclasses.asdict(config))
        self.plant = PlantProcess(tmp / "plant.stderr")
        self.sysid = PLANT_SYSID
        self.offboard = LegitClient(streams.LINK_OFFBOARD, 245,
                                    mavlink.MAV_COMP_ID_ONBOARD_COMPUTER,
                                    mavlink.MAV_TYPE_ONBOARD_CONTROLLER)
        self.gcs = LegitClient(streams.LINK_GCS, 255, mavlink.MAV_COMP_ID_MISSIONPLANNER,
                               mavlink.MAV_TYPE_GCS)
        self.clients = (self.offboard, self.gcs)
        self.fuzz_socks = FuzzSockets(LINKS)
        self.key = np.random.default_rng([config.seed, 0x5167]).bytes(32)
        self.phases: dict[tuple[str, str], Phase] = {}
        self.phase = "start"
        self.params: dict[int, tuple[str, bytes]] = {}
        self.param_count: int | None = None
        self.collect_params = False
        self.next_heartbeat = 0.0
        self.log_path = tmp / "groundtruth.csv"

    def close(self) -> None:
        """Kill the plant if it still runs; close every socket."""
        self.plant.close()
        for client in self.clients:
            client.sock.close()
        self.fuzz_socks.close()

    # --- the run ------------------------------------------------------------------------------

    def run(self) -> FuzzReport:
        """Link grab, baseline, fuzz, settle, re-read, stop; the report."""
        cfg, report = self.config, self.report
        first_stamp = now_stamp()
        attack = (SigningAttack(self.key, OFFBOARD_LINK_ID, 245,
                                mavlink.MAV_COMP_ID_ONBOARD_COMPUTER, first_stamp)
                  if cfg.signing else None)
        datagrams, grab = self.generate(attack)
        self.start_plant()
        grab_sender = self.grab_links(grab)
        if cfg.signing:
            self.offboard.sign(self.key, OFFBOARD_LINK_ID, max(first_stamp, now_stamp()))
            self.gcs.sign(self.key, GCS_LINK_ID, now_stamp())
        before = self.read_params()
        report.params_read = len(before)
        self.begin("baseline")
        self.pump(time.monotonic() + cfg.baseline_s)
        self.begin("fuzz")
        sender = FuzzSender(datagrams, cfg.rate_hz, self.fuzz_socks.socks, self.remotes())
        self.pump(math.inf, sender)
        self.begin("settle")
        self.pump(time.monotonic() + cfg.settle_s)
        self.begin("reread")
        after = self.read_params()
        self.begin("end")
        self._figures(sender, grab_sender, before, after)
        self.stop_plant()
        check_log(self.log_path, report)
        return report

    def generate(self, attack: SigningAttack | None) -> tuple[list, list]:
        """The fuzz-phase and the link-grab datagrams, (kind, link, bytes) each; timed."""
        cfg = self.config
        t0 = time.monotonic()
        datagrams = list(hostile_datagrams(np.random.default_rng(cfg.seed), cfg.datagrams,
                                           signing=attack))
        grab = list(link_grab_datagrams(np.random.default_rng([cfg.seed, GRAB_SEED]),
                                        cfg.grab_datagrams))
        self.report.generate_s = time.monotonic() - t0
        return datagrams, grab

    def remotes(self) -> dict[str, tuple[str, int]]:
        """The plant's address per link."""
        return {c.link: c.remote for c in self.clients}

    def grab_links(self, datagrams: list[tuple[str, str, bytes]]) -> FuzzSender:
        """Send the link-grab datagrams from the fuzzer's sockets before any legitimate frame
        (paced at ``rate_hz``), then listen ``grab_settle_s`` more."""
        sender = FuzzSender(datagrams, self.config.rate_hz, self.fuzz_socks.socks,
                            self.remotes())
        while not sender.done and self.plant.alive():
            sender.send_due(time.monotonic())
            self.listen(sender.next_time)
        self.listen(time.monotonic() + self.config.grab_settle_s)
        return sender

    def listen(self, until: float) -> None:
        """Count what the fuzzer's sockets receive until ``until`` (host monotonic, s)."""
        while True:
            wait = until - time.monotonic()
            ready, _, _ = select.select(self.fuzz_socks.all(), [], [], max(0.0, wait))
            if ready:
                self.fuzz_socks.drain()
            if wait <= 0:
                return

    def _figures(self, sender: FuzzSender, grab: FuzzSender, before: dict, after: dict) -> None:
        r = self.report
        r.sent_by_kind = {k: sender.by_kind[k] for k in SIGNING_KINDS if k in sender.by_kind}
        r.grab_by_kind = {k: grab.by_kind[k] for k in GRAB_KINDS if k in grab.by_kind}
        r.send_errors, r.fuzz_bytes = sender.errors + grab.errors, sender.bytes
        fuzz = self.phases[("fuzz", streams.LINK_OFFBOARD)]
        r.fuzz_wall_s = fuzz.end - fuzz.start
        r.fuzz_rate_hz = sender.sent / r.fuzz_wall_s if r.fuzz_wall_s > 0 else 0.0
        base = self.phases[("baseline", streams.LINK_OFFBOARD)]
        r.baseline_telemetry_hz, r.fuzz_telemetry_hz = base.telemetry_hz(), fuzz.telemetry_hz()
        r.telemetry_ratio = (r.fuzz_telemetry_hz / r.baseline_telemetry_hz
                             if r.baseline_telemetry_hz else 0.0)
        r.baseline_gcs_telemetry_hz = self.phases[("baseline", streams.LINK_GCS)].telemetry_hz()
        r.fuzz_gcs_telemetry_hz = self.phases[("fuzz", streams.LINK_GCS)].telemetry_hz()
        r.baseline_heartbeat_hz, r.fuzz_heartbeat_hz = base.heartbeat_hz(), fuzz.heartbeat_hz()
        later = set()
        for phase in ("fuzz", "settle", "reread"):
            later |= self.phases[(phase, streams.LINK_OFFBOARD)].states
        r.heartbeats_baseline = sorted(base.states)
        r.heartbeats_after = sorted(later)
        r.heartbeat_content_changed = bool(later - base.states)
        r.armed_seen = any(state[0] & ARM_BIT for state in later | base.states)
        r.mode_changed = bool({s[1] for s in later} - {s[1] for s in base.states})
        r.legit_bad_frames = sum(c.bad_frames for c in self.clients)
        r.datagrams_to_plant = sender.sent + grab.sent + sum(c.sent for c in self.clients)
        r.params_changed = sorted(n for n in before if n in after and after[n] != before[n])
        r.params_missing_after = sorted(set(before) - set(after))

    # --- plant --------------------------------------------------------------------------------

    def start_plant(self) -> None:
        """Start the plant with its links' remote ports on the legitimate clients."""
        cfg = self.config
        args = ["--bind", HOST, "--offboard-local-port", "0", "--gcs-local-port", "0",
                "--offboard-remote-port", str(self.offboard.sock.getsockname()[1]),
                "--gcs-remote-port", str(self.gcs.sock.getsockname()[1]),
                "--log", str(self.log_path), "--log-rate-hz", f"{cfg.log_rate_hz:g}"]
        if cfg.signing:
            key_file = self.tmp / "mavlink-signing-key.bin"
            key_file.write_bytes(self.key + struct.pack("<Q", 0))
            args += ["--signing-key-file", str(key_file), "--param", "MAV_SIGN_CFG=2"]
        links = self.plant.start(args, cfg.start_timeout_s)
        self.sysid = links.sysid
        self.offboard.remote, self.gcs.remote = links.offboard, links.gcs

    def stop_plant(self) -> None:
        """SIGTERM the plant; its exit, summary and what the fuzzer's sockets heard."""
        report = self.report
        end = self.plant.stop()
        report.plant_died_early, report.exit_s = end.died_early, end.exit_s
        report.plant_exit_code = end.returncode
        parse_stderr(self.plant.stderr_text(), report)
        self.fuzz_socks.drain()
        report.fuzz_socket_datagrams = self.fuzz_socks.datagrams
        report.fuzz_socket_messages = self.fuzz_socks.messages

    # --- legitimate clients -------------------------------------------------------------------

    def phase_of(self, client: LegitClient) -> Phase:
        """What ``client`` sees in the current phase."""
        key = (self.phase, client.link)
        if key not in self.phases:
            self.phases[key] = Phase(start=time.monotonic())
        return self.phases[key]

    def begin(self, phase: str) -> None:
        """End the current phase and begin ``phase`` for every client."""
        now = time.monotonic()
        for client in self.clients:
            self.phase_of(client).end = now
        self.phase = phase
        for client in self.clients:
            self.phases[(phase, client.link)] = Phase(start=now)

    def account(self, client: LegitClient, messages: list) -> None:
        """Count the plant's telemetry and HEARTBEATs; collect PARAM_VALUEs when reading."""
        phase = self.phase_of(client)
        now = time.monotonic()
        for msg in messages:
            msg_id = msg.get_msgId()
            if msg.get_srcSystem() != self.sysid:
                continue
            if msg_id in TELEMETRY_IDS:
                phase.telemetry += 1
            elif msg_id == streams.HEARTBEAT:
                phase.heartbeat_times.append(now)
                phase.states.add((msg.base_mode, msg.custom_mode, msg.system_status))
            elif (msg_id == mavlink.MAVLINK_MSG_ID_PARAM_VALUE and self.collect_params
                  and client is self.offboard):
                self.param_count = msg.param_count
                self.params[msg.param_index] = (msg.param_id,
                                                struct.pack("<f", msg.param_value))

    def pump(self, until: float, fuzz: FuzzSender | None = None) -> None:
        """Serve the clients (and send the fuzz) until ``until`` (wall) or the fuzz is sent."""
        socks = [c.sock for c in self.clients] + self.fuzz_socks.all()
        next_check = 0.0
        while True:
            now = time.monotonic()
            if fuzz is not None:
                fuzz.send_due(now)
                if fuzz.done:
                    return
            elif now >= until:
                return
            if now >= self.next_heartbeat:
                for client in self.clients:
                    client.heartbeat()
                self.next_heartbeat = now + 1.0
            if now >= next_check:
                if not self.plant.alive():
                    return
                next_check = now + 0.5
            wake = min(until, self.next_heartbeat, fuzz.next_time if fuzz else math.inf)
            ready, _, _ = select.select(socks, [], [], max(0.0, wake - time.monotonic()))
            for client in self.clients:
                if client.sock in ready:
                    self.account(client, client.receive())
            if any(sock in ready for sock in self.fuzz_socks.all()):
                self.fuzz_socks.drain()

    def read_params(self, timeout_s: float = 10.0) -> dict[str, bytes]:
        """Every parameter (name -> float bits) by PARAM_REQUEST_LIST, missing ones by index."""
        self.params, self.param_count, self.collect_params = {}, None, True
        self.offboard.send(mavlink.MAVLink_param_request_list_message(self.sysid, PLANT_COMPID))
        deadline = time.monotonic() + timeout_s
        retry = time.monotonic() + 1.0
        while time.monotonic() < deadline and self.plant.alive():
            if self.param_count is not None and len(self.params) >= self.param_count:
                break
            self.pump(min(deadline, time.monotonic() + 0.05))
            if time.monotonic() >= retry:
                self._request_missing()
                retry = time.monotonic() + 1.0
        self.collect_params = False
        return {name: bits for name, bits in self.params.values()}

    def _request_missing(self) -> None:
        if self.param_count is None:
            self.offboard.send(mavlink.MAVLink_param_request_list_message(self.sysid,
                                                                          PLANT_COMPID))
            return
        for index in sorted(set(range(self.param_count)) - set(self.params)):
            self.offboard.send(mavlink.MAVLink_param_request_read_message(
                self.sysid, PLANT_COMPID, b"", index))
