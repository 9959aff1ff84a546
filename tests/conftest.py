"""Shared helpers for the companion's end-to-end tests: real MAVSDK, real plant server
subprocess, UDP on 127.0.0.1 with free ports.

The plant runs `SPEED` times faster than real time and the companion flies on the vehicle
clock, so every timeout and control period is the one a real-time flight would see.
"""

from __future__ import annotations

import asyncio
import socket
import threading
import time
from pathlib import Path
from typing import Any, Awaitable, Callable

import numpy as np
import pytest

SPEED = 2.0
"""Plant speed factor for the end-to-end tests."""


def fast_config(**sections: dict[str, Any]):
    """The default app config with test-friendly waits, plus per-test `section={key: value}`."""
    import tomllib
    from importlib import resources

    from companion.flight.config import config_from_dict

    doc = tomllib.loads((resources.files("companion") / "configs" / "default.toml").read_text())
    overrides: dict[str, dict[str, Any]] = {
        "flight": {"start_settle_s": 0.5},
        "safety": {"hold_before_land_s": 1.0, "reattach_timeout_s": 10.0},
        **sections,
    }
    for name, values in overrides.items():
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
                       speed: float = SPEED, seed: int = 0, plant_args: list[str] | None = None,
                       lockstep: bool = False):
    """Start a plant, fly `mission` on it with `fly`, run `side(plant, ui)` alongside
    (``lockstep``: plant and companion in lockstep; ``speed`` 0 is then full speed).

    Returns (summary, plant, side_result); the plant's ground truth is `plant.log_path`.
    """
    from companion.flight.runner import FlightOptions, fly
    from companion.flight.mission import load_mission
    from companion.link.plant_process import PlantProcess

    config = config or fast_config()
    ui = ui or RecordingUI()
    plant = PlantProcess(scenario=scenario, speed_factor=speed, seed=seed,
                         log_path=tmp_path / "plant.csv", extra_args=plant_args,
                         lockstep=lockstep)
    async with plant:
        options = FlightOptions(connect_url=plant.connect_url, mission=load_mission(mission),
                                controller=controller, tuning=config.tuning,
                                log_path=tmp_path / "flight.csv", clock="vehicle",
                                config=config, lockstep=lockstep)
        fly_task = asyncio.create_task(fly(options, ui=ui))
        side_result = None
        if side is not None:
            side_task = asyncio.create_task(side(plant, ui))
            done, _ = await asyncio.wait({fly_task, side_task},
                                         return_when=asyncio.FIRST_COMPLETED)
            if side_task not in done:       # the flight ended before the test could act
                side_task.cancel()
                await asyncio.gather(side_task, return_exceptions=True)
                summary = fly_task.result()
                raise AssertionError(f"flight ended early: {summary.outcome}; {summary.events}")
            if side_task.exception() is not None:
                fly_task.cancel()
                await asyncio.gather(fly_task, return_exceptions=True)
                raise side_task.exception()
            side_result = side_task.result()
        summary = await asyncio.wait_for(fly_task, 120.0)
    return summary, plant, side_result


def read_truth(path: Path):
    from companion.evaluation.logs import read_ground_truth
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


class GroundStation:
    """A minimal pymavlink ground station on the plant's GCS link (generated codec, no mavutil):
    listens where the plant sends its GCS link, answers from there."""

    def __init__(self, port: int) -> None:
        from pymavlink.dialects.v20 import common as mavlink

        self.mavlink = mavlink
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.05)
        self.mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        self.mav.robust_parsing = True
        self.vehicle: tuple[str, int] | None = None
        self.acks: list[tuple[int, int]] = []

    def _pump(self, duration_s: float) -> None:
        end = time.monotonic() + duration_s
        while time.monotonic() < end:
            try:
                data, addr = self.sock.recvfrom(4096)
            except socket.timeout:
                continue
            self.vehicle = addr
            for msg in self.mav.parse_buffer(data) or []:
                if msg.get_type() == "COMMAND_ACK":
                    self.acks.append((msg.command, msg.result))

    def _send(self, msg: Any) -> None:
        assert self.vehicle is not None
        self.sock.sendto(msg.pack(self.mav), self.vehicle)

    def set_mode(self, main_mode: int, sub_mode: int = 0, timeout_s: float = 3.0) -> int:
        """DO_SET_MODE (PX4 custom mode); returns the final COMMAND_ACK result."""
        m = self.mavlink
        deadline = time.monotonic() + timeout_s
        while self.vehicle is None and time.monotonic() < deadline:
            self._pump(0.05)
        self._send(m.MAVLink_heartbeat_message(m.MAV_TYPE_GCS, m.MAV_AUTOPILOT_INVALID, 0, 0,
                                               m.MAV_STATE_ACTIVE, 3))
        self._send(m.MAVLink_command_long_message(
            1, 1, m.MAV_CMD_DO_SET_MODE, 0, m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main_mode,
            sub_mode, 0, 0, 0, 0))
        self._pump(0.5)
        results = [r for c, r in self.acks if c == m.MAV_CMD_DO_SET_MODE]
        assert results, "no COMMAND_ACK for DO_SET_MODE"
        return results[-1]

    def set_param_float(self, name: str, value: float, timeout_s: float = 3.0) -> None:
        """PARAM_SET of a REAL32 parameter (sent until the vehicle is heard)."""
        m = self.mavlink
        deadline = time.monotonic() + timeout_s
        while self.vehicle is None and time.monotonic() < deadline:
            self._pump(0.05)
        self._send(m.MAVLink_param_set_message(1, 1, name.encode(), value,
                                               m.MAV_PARAM_TYPE_REAL32))
        self._pump(0.2)

    def close(self) -> None:
        self.sock.close()


PX4_MAIN_AUTO, PX4_SUB_AUTO_LAND, PX4_SUB_AUTO_LOITER = 4, 6, 3
