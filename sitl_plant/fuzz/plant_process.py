"""The plant under fuzz as a child process: ``python -m sitl_plant`` on ephemeral 127.0.0.1
ports, its ready line read, stopped with SIGTERM, its stderr kept in a file."""

from __future__ import annotations

import os
import select
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

from sitl_plant.server import parse_ready_line

@dataclass(frozen=True)
class PlantLinks:
    """Where the started plant listens."""

    sysid: int
    offboard: tuple[str, int]
    gcs: tuple[str, int]


@dataclass(frozen=True)
class PlantExit:
    """How the plant ended."""

    died_early: bool
    """It had exited before it was told to."""
    exit_s: float
    """Wall seconds from SIGTERM to its exit."""
    returncode: int | None


class PlantProcess:
    """One ``python -m sitl_plant`` child; its stderr goes to ``stderr_path``."""

    def __init__(self, stderr_path: Path) -> None:
        self.stderr_path = stderr_path
        self.proc: subprocess.Popen | None = None

    def start(self, args: Sequence[str], timeout_s: float) -> PlantLinks:
        """Start ``python -m sitl_plant *args`` and wait up to ``timeout_s`` for its ready
        line; raise RuntimeError (the child killed) if it does not come."""
        cmd = [sys.executable, "-m", "sitl_plant", *args]
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        with self.stderr_path.open("w") as err:
            self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=err, text=True,
                                         env=env)
        ready, _, _ = select.select([self.proc.stdout], [], [], timeout_s)
        line = self.proc.stdout.readline() if ready else ""
        try:
            sysid, offboard, gcs = parse_ready_line(line)
        except RuntimeError:
            self.close()
            raise RuntimeError(f"plant did not start: {line!r}\n{self.stderr_path.read_text()}")
        return PlantLinks(sysid, offboard, gcs)

    def alive(self) -> bool:
        """The child is running."""
        return self.proc is not None and self.proc.poll() is None

    def stop(self, timeout_s: float = 10.0) -> PlantExit:
        """SIGTERM the child and wait ``timeout_s`` for it (then kill it)."""
        proc = self.proc
        died_early = proc.poll() is not None
        t0 = time.monotonic()
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        return PlantExit(died_early, time.monotonic() - t0, proc.returncode)

    def stderr_text(self) -> str:
        """What the child wrote to stderr."""
        return self.stderr_path.read_text(errors="replace")

    def close(self) -> None:
        """Kill the child if it still runs; close its stdout."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        if self.proc is not None and self.proc.stdout is not None:
            self.proc.stdout.close()
