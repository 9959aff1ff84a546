"""Shared helpers for the companion's end-to-end tests: real MAVSDK, real plant server
subprocess, UDP on 127.0.0.1 with free ports.

The plant runs `SPEED` times faster than real time and the companion flies on the vehicle
clock, so every timeout and control period is the one a real-time flight would see.
"""

from __future__ import annotations

import asyncio
import dataclasses
import socket
import threading
import time
from pathlib import Path
from typing import Any, Awaitable, Callable

import numpy as np
import pytest

SPEED = 4.0
"""Plant speed factor for the end-to-end tests."""


def fast_config(**sections: dict[str, Any]):
    """The default app config with test-friendly waits, plus per-test `section={key: value}`."""
    from companion.config import config_from_dict

    doc: dict[str, dict[str, Any]] = {
        "link": {"autopilot_timeout_s": 10.0},
        "flight": {"start_settle_s": 0.5},
        "safety": {"hold_before_land_s": 1.0, "reattach_timeout_s": 10.0},
    }
    for name, values in sections.items():
        doc.setdefault(name, {}).update(values)
    return config_from_dict(doc, "test config")


class RecordingUI:
    """A FlightUI that keeps what it was shown; `when(predicate)` waits for a status."""

    def __init__(self) -> None:
        self.statuses: list[Any] = []
        self.events: list[str] = []
        self.hook: Callable[[Any], None] | None = None

    def update(self, status: Any) -> None:
        self.statuses.append(status)
        if self.hook is not None:
            self.hook(status)

    def event(self, text: str) -> None:
        self.events.append(text)

    @property
    def last(self) -> Any:
        return self.statuses[-1] if self.statuses else None

    async def when(self, predicate: Callable[[Any], bool], timeout_s: float = 60.0) -> Any:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.last is not None and predicate(self.last):
                return self.last
            await asyncio.sleep(0.01)
        raise AssertionError(f"UI never showed the expected status; last: {self.last}")


async def fly_on_plant(tmp_path: Path, *, scenario: str = "calm", mission: str = "paper",
                       controller: str = "mpc", config=None, ui: RecordingUI | None = None,
                       side: Callable[[Any, RecordingUI], Awaitable[Any]] | None = None,
                       speed: float = SPEED, seed: int = 0, plant_args: list[str] | None = None):
    """Start a plant, fly `mission` on it with `fly`, run `side(plant, ui)` alongside.

    Returns (summary, plant, side_result); the plant's ground truth is `plant.log_path`.
    """
    from companion.flight import FlightOptions, fly
    from companion.mission import load_mission
    from companion.plant_process import PlantProcess

    config = config or fast_config()
    ui = ui or RecordingUI()
    plant = PlantProcess(scenario=scenario, speed_factor=speed, seed=seed,
                         log_path=tmp_path / "plant.csv", extra_args=plant_args)
    async with plant:
        options = FlightOptions(connect_url=plant.connect_url, mission=load_mission(mission),
                                controller=controller, tuning=config.tuning,
                                log_path=tmp_path / "flight.csv", clock="vehicle",
                                config=config)
        fly_task = asyncio.create_task(fly(options, ui=ui))
        side_result = None
        if side is not None:
            side_task = asyncio.create_task(side(plant, ui))
            done, _ = await asyncio.wait({fly_task, side_task},
                                         return_when=asyncio.FIRST_EXCEPTION)
            if side_task in done and side_task.exception() is not None:
                fly_task.cancel()
                await asyncio.gather(fly_task, return_exceptions=True)
                raise side_task.exception()
            side_result = await side_task
        summary = await asyncio.wait_for(fly_task, 120.0)
    return summary, plant, side_result


def read_truth(path: Path):
    from companion.logs import read_ground_truth
    return read_ground_truth(path)


def takeoff_point(truth) -> np.ndarray:
    """True position where the vehicle was armed (the companion's mission origin)."""
    i = int(np.argmax(truth["armed"] > 0.5))
    return np.array([truth["pos_n_m"][i], truth["pos_e_m"][i], truth["pos_d_m"][i]])


def modes_after(truth, t_s: float) -> list[str]:
    """Distinct modes, in order, from plant time t_s on."""
    out: list[str] = []
    for t, mode in zip(truth["t_s"], truth["mode"]):
        if t >= t_s and (not out or out[-1] != mode):
            out.append(str(mode))
    return out


class UdpSniffer:
    """Binds 127.0.0.1:port and records (host time, MAVLink msgid) of what arrives."""

    def __init__(self, port: int) -> None:
        from pymavlink.dialects.v20 import common as mavlink

        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.05)
        self.mav = mavlink.MAVLink(None)
        self.mav.robust_parsing = True
        self.received: list[tuple[float, int]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data = self.sock.recv(4096)
            except socket.timeout:
                continue
            except OSError:
                return
            for msg in self.mav.parse_buffer(data) or []:
                self.received.append((time.monotonic(), msg.get_msgId()))

    def count(self, msgid: int, after_s: float = -np.inf) -> int:
        return sum(1 for t, m in self.received if m == msgid and t >= after_s)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)
        self.sock.close()


@pytest.fixture
def flight_dir(tmp_path: Path) -> Path:
    return tmp_path
