"""The vehicles the probe runs on, each started fresh per experiment: the plant as a child
process on ephemeral ports, or PX4 SITL by the user's shell commands on its default ports."""

from __future__ import annotations

import contextlib
import select
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from typing import Iterator, Sequence

from sitl_plant.link_probe.wire import HOST, Endpoint, Wire, now
from sitl_plant.server import parse_ready_line

PX4_OFFBOARD_PORT, PX4_OFFBOARD_CLIENT_PORT = 14580, 14540
PX4_GCS_PORT, PX4_GCS_CLIENT_PORT = 18570, 14550
PX4_TRUTH_PORT = 19410
"""PX4 SIH sends its ground truth (HIL_STATE_QUATERNION, 25 Hz) to this UDP port."""


@dataclass
class Session:
    """One fresh vehicle as an experiment sees it.

    ``off`` and ``gcs`` are bound on the ports the vehicle's offboard and GCS links send to by
    default; ``truth`` (PX4 SIH only) receives the simulator's ground truth.
    """

    vehicle: str
    wire: Wire
    off: Endpoint
    gcs: Endpoint
    off_addr: tuple[str, int]
    gcs_addr: tuple[str, int]
    system_id: int = 1
    truth: Endpoint | None = None
    notes: list[str] = field(default_factory=list)

    def endpoint(self, name: str, link: str) -> Endpoint:
        """A new endpoint on an ephemeral port talking to the vehicle's ``offboard``/``gcs`` link."""
        dest = self.off_addr if link == "offboard" else self.gcs_addr
        return self.wire.add(Endpoint(name, dest, 0, self.system_id))


class PlantVehicle:
    """``python -m sitl_plant`` on 127.0.0.1, started fresh for each experiment."""

    name = "plant"

    def __init__(self, extra_args: Sequence[str] = (), start_timeout_s: float = 20.0) -> None:
        self.extra_args = list(extra_args)
        self.start_timeout_s = start_timeout_s

    @contextlib.contextmanager
    def fresh(self) -> Iterator[Session]:
        """Start a plant whose links send to two new probe sockets; SIGTERM it afterwards."""
        wire = Wire()
        proc = None
        try:
            off = wire.add(Endpoint("default offboard", None))
            gcs = wire.add(Endpoint("default gcs", None))
            cmd = [sys.executable, "-m", "sitl_plant", "--bind", HOST,
                   "--offboard-local-port", "0", "--gcs-local-port", "0",
                   "--offboard-remote-port", str(off.port), "--gcs-remote-port", str(gcs.port),
                   *self.extra_args]
            proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                    stderr=subprocess.PIPE, text=True)
            sysid, off.dest, gcs.dest = parse_ready_line(self._ready_line(proc))
            off.target_system = gcs.target_system = sysid
            yield Session(self.name, wire, off, gcs, off.dest, gcs.dest, sysid)
        finally:
            if proc is not None:
                terminate(proc)
            wire.close()

    def _ready_line(self, proc: subprocess.Popen) -> str:
        ready, _, _ = select.select([proc.stdout], [], [], self.start_timeout_s)
        line = proc.stdout.readline() if ready else ""
        if "sitl-plant ready" not in line:
            terminate(proc)
            raise RuntimeError(f"sitl_plant did not start: {line!r} {proc.stderr.read()[-2000:]}")
        return line


def terminate(proc: subprocess.Popen, timeout_s: float = 10.0) -> None:
    """SIGTERM ``proc``, wait for it (kill if it hangs) and collect its pipes."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    try:
        proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()


class Px4Vehicle:
    """PX4 SITL started and stopped by the user's shell commands, on its default ports."""

    name = "px4"

    def __init__(self, start_cmd: str, stop_cmd: str, start_timeout_s: float = 120.0,
                 truth_port: int = PX4_TRUTH_PORT) -> None:
        self.start_cmd = start_cmd
        self.stop_cmd = stop_cmd
        self.start_timeout_s = start_timeout_s
        self.truth_port = truth_port

    @contextlib.contextmanager
    def fresh(self) -> Iterator[Session]:
        """Bind PX4's client ports, run the start command, yield; run the stop command after."""
        wire = Wire()
        started = False
        try:
            off = wire.add(Endpoint("default offboard", (HOST, PX4_OFFBOARD_PORT),
                                    PX4_OFFBOARD_CLIENT_PORT))
            gcs = wire.add(Endpoint("default gcs", (HOST, PX4_GCS_PORT), PX4_GCS_CLIENT_PORT))
            truth = self._truth_endpoint(wire)
            started = True
            self._start()
            for e in wire.endpoints:
                e.drop_received()
            yield Session(self.name, wire, off, gcs, off.dest, gcs.dest, 1, truth)
        finally:
            if started:
                self._stop(wire)
            wire.close()

    def _truth_endpoint(self, wire: Wire) -> Endpoint | None:
        if not self.truth_port:
            return None
        try:
            return wire.add(Endpoint("truth", None, self.truth_port))
        except OSError:
            return None

    def _start(self) -> None:
        for attempt in range(2):
            r = subprocess.run(self.start_cmd, shell=True, capture_output=True, text=True,
                               timeout=self.start_timeout_s)
            if r.returncode == 0:
                return
            if attempt == 0:
                time.sleep(3.0)  # a previous PX4 may still be shutting down
        raise RuntimeError(f"--px4-start failed ({r.returncode}): {r.stdout.strip()} "
                           f"{r.stderr.strip()}")

    def _stop(self, wire: Wire, quiet_s: float = 1.0, timeout_s: float = 30.0) -> None:
        """Run the stop command, then wait until the vehicle has been silent for ``quiet_s``."""
        subprocess.run(self.stop_cmd, shell=True, capture_output=True, timeout=60)
        end = now() + timeout_s
        while now() < end:
            wire.run(0.2)
            last = max((e.last_rx_s or 0.0) for e in wire.endpoints)
            if now() - last >= quiet_s:
                break
        time.sleep(0.5)


Vehicle = PlantVehicle | Px4Vehicle
