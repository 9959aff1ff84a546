"""Launch the bundled plant server (`python -m sitl_plant`) as a subprocess.

    async with PlantProcess(scenario="paper-constant", speed_factor=3.0, log_path=p) as plant:
        summary = await fly(FlightOptions(connect_url=plant.connect_url, ...))

    # the same flight at any machine load, as fast as the CPU allows:
    async with PlantProcess(scenario="dryden-light", lockstep=True, speed_factor=0.0) as plant:
        summary = await fly(FlightOptions(connect_url=plant.connect_url, lockstep=True, ...))

Everything binds to 127.0.0.1; the plant's own ports are ephemeral and the ports it sends to
(where the companion and a ground station listen) are picked free here. The companion side
imports nothing from `sitl_plant`: they meet only on the wire.
"""

from __future__ import annotations

import asyncio
import ctypes
import os
import re
import signal
import socket
import sys
import tempfile
from pathlib import Path

_READY = re.compile(r"sitl-plant ready .*offboard=(\S+):(\d+)->(\S+):(\d+) "
                    r"gcs=(\S+):(\d+)->(\S+):(\d+)")


class PlantError(RuntimeError):
    """The plant did not start (the message carries the tail of its stderr)."""

    def __init__(self, message: str, exit_code: int | None = None) -> None:
        super().__init__(message)
        self.exit_code = exit_code
        """The plant's exit code if it exited before it was ready (2: it refused an option)."""


def end_with_parent() -> None:
    """In a child process (before exec, or as a worker's initializer; Linux): SIGTERM it when
    its parent dies, so a crashed or killed companion never leaves a simulated vehicle or a
    flight behind. Elsewhere a no-op."""
    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGTERM))  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def free_udp_port(host: str = "127.0.0.1") -> int:
    """A UDP port on `host` that is free right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


class PlantProcess:
    """The plant server as a child process; an async context manager.

    Attributes once started: `connect_url` (`udpin://127.0.0.1:P` for MAVSDK), `offboard_port`
    (P), `plant_offboard_port` (the plant's own offboard socket), `gcs_port` (where the plant
    sends its ground-station link: listen there), `plant_gcs_port`, `log_path`, `ready_line`.
    """

    def __init__(self, *, scenario: str = "calm", speed_factor: float = 1.0, seed: int = 0,
                 log_path: str | Path | None = None, extra_args: list[str] | None = None,
                 offboard_port: int | None = None, gcs_port: int | None = None,
                 plant_offboard_port: int = 0, plant_gcs_port: int = 0,
                 start_timeout_s: float = 20.0, lockstep: bool = False,
                 lockstep_timeout_s: float | None = None) -> None:
        """``speed_factor``: simulated s per wall s; 0 = as fast as the CPU allows (only with
        ``lockstep``). ``lockstep``: ``--lockstep``, the plant waits for the companion's steps
        (fly with ``FlightOptions(lockstep=True)``); ``lockstep_timeout_s``: its wall timeout
        (None: the plant's default, 2 s)."""
        if speed_factor == 0 and not lockstep:
            raise ValueError("speed_factor 0 (as fast as the CPU allows) needs lockstep=True")
        self.scenario = scenario
        self.speed_factor = speed_factor
        self.lockstep = lockstep
        self.lockstep_timeout_s = lockstep_timeout_s
        self.seed = seed
        self.log_path = Path(log_path) if log_path is not None else None
        self.extra_args = list(extra_args or [])
        self.offboard_port = offboard_port if offboard_port is not None else free_udp_port()
        self.gcs_port = gcs_port if gcs_port is not None else free_udp_port()
        self.plant_offboard_port = plant_offboard_port
        self.plant_gcs_port = plant_gcs_port
        self.start_timeout_s = start_timeout_s
        self.ready_line = ""
        self._proc: asyncio.subprocess.Process | None = None
        self._stderr_file = None
        self._drain: asyncio.Task | None = None

    @property
    def connect_url(self) -> str:
        return f"udpin://127.0.0.1:{self.offboard_port}"

    @property
    def pid(self) -> int | None:
        return self._proc.pid if self._proc is not None else None

    @property
    def running(self) -> bool:
        return self._proc is not None and self._proc.returncode is None

    def command(self) -> list[str]:
        cmd = [sys.executable, "-m", "sitl_plant", "--bind", "127.0.0.1",
               "--scenario", self.scenario, "--speed-factor", f"{self.speed_factor:g}",
               "--seed", str(self.seed),
               "--offboard-local-port", str(self.plant_offboard_port),
               "--offboard-remote-port", str(self.offboard_port),
               "--gcs-local-port", str(self.plant_gcs_port),
               "--gcs-remote-port", str(self.gcs_port)]
        if self.log_path is not None:
            cmd += ["--log", str(self.log_path)]
        if self.lockstep:
            cmd += ["--lockstep"]
            if self.lockstep_timeout_s is not None:
                cmd += ["--lockstep-timeout-s", f"{self.lockstep_timeout_s:g}"]
        return cmd + self.extra_args

    async def start(self) -> "PlantProcess":
        if self.log_path is not None:
            self.log_path.parent.mkdir(parents=True, exist_ok=True)
        self._stderr_file = tempfile.TemporaryFile()
        self._proc = await asyncio.create_subprocess_exec(
            *self.command(), stdin=asyncio.subprocess.DEVNULL, stdout=asyncio.subprocess.PIPE,
            stderr=self._stderr_file, env={**os.environ, "PYTHONUNBUFFERED": "1"},
            preexec_fn=end_with_parent if sys.platform == "linux" else None)
        try:
            line = await asyncio.wait_for(self._read_ready(), self.start_timeout_s)
        except (asyncio.TimeoutError, PlantError) as e:
            tail = self._stderr_tail()
            await self.stop()
            raise PlantError(f"sitl_plant did not become ready ({e or 'timeout'}): {tail}",
                             getattr(e, "exit_code", None)) from None
        m = _READY.search(line)
        assert m is not None
        self.ready_line = line
        self.plant_offboard_port = int(m.group(2))
        self.plant_gcs_port = int(m.group(6))
        # Keep reading stdout so the child never blocks on a full pipe.
        self._drain = asyncio.create_task(self._drain_stdout())
        return self

    async def _read_ready(self) -> str:
        assert self._proc is not None and self._proc.stdout is not None
        while True:
            raw = await self._proc.stdout.readline()
            if not raw:
                code = await self._proc.wait()
                raise PlantError(f"exited with code {code}", code)
            line = raw.decode(errors="replace").strip()
            if _READY.search(line):
                return line

    async def _drain_stdout(self) -> None:
        assert self._proc is not None and self._proc.stdout is not None
        while await self._proc.stdout.read(4096):
            pass

    def _stderr_tail(self, chars: int = 2000) -> str:
        if self._stderr_file is None:
            return ""
        self._stderr_file.seek(0)
        return self._stderr_file.read().decode(errors="replace")[-chars:]

    async def wait(self) -> int:
        """Until the plant process ends; its exit code (negative: the signal that ended it)."""
        assert self._proc is not None, "start() first"
        return await self._proc.wait()

    def kill(self) -> None:
        """SIGKILL at once (a vehicle that vanishes mid-flight)."""
        if self.running:
            assert self._proc is not None
            self._proc.kill()

    async def stop(self, timeout_s: float = 5.0) -> int | None:
        """SIGTERM, then SIGKILL after `timeout_s`; returns the exit code."""
        if self._proc is None:
            return None
        if self._proc.returncode is None:
            self._proc.send_signal(signal.SIGTERM)
            try:
                await asyncio.wait_for(self._proc.wait(), timeout_s)
            except asyncio.TimeoutError:
                self._proc.kill()
                await self._proc.wait()
        if self._drain is not None:
            self._drain.cancel()
            try:
                await self._drain
            except (asyncio.CancelledError, Exception):
                pass
            self._drain = None
        if self._stderr_file is not None:
            self._stderr_file.close()
            self._stderr_file = None
        return self._proc.returncode

    async def __aenter__(self) -> "PlantProcess":
        return await self.start()

    async def __aexit__(self, *exc: object) -> None:
        await self.stop()
