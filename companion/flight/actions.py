"""The stage machine's actions carried out on the link, and what it observes of them.

One `LinkActions` per flight (the mission runner's and the identification's): commands run as
tasks so the control loop never waits for an acknowledgement; a LAND "after the previous"
waits for the command under way (closing the stream) to finish first.
"""

from __future__ import annotations

import asyncio
from typing import Any, Callable

from companion.flight.stages import (Action, Disarm, Event, Land, Observation, PauseWatchdog,
                                     ResetController, StartOffboard, StopStreaming, TakeInterrupt,
                                     Yield)
from companion.link.vehicle import LinkError, VehicleLink, mode_name
from companion.link.watchdog import Watchdog


class LinkActions:
    """Carries out :mod:`~companion.flight.stages` actions on ``link``."""

    def __init__(self, link: VehicleLink, watchdog: Watchdog, event: Callable[[str], None],
                 interrupt: asyncio.Event, on_reset: Callable[[], None]) -> None:
        self.link = link
        self.watchdog = watchdog
        self.event = event
        self.interrupt = interrupt
        self.on_reset = on_reset
        self.loop = asyncio.get_running_loop()
        self.offboard_task: asyncio.Task | None = None
        self.command_task: asyncio.Task | None = None

    @property
    def offboard_request(self) -> str:
        """The last OFFBOARD request as the stage machine sees it (Observation.offboard_request)."""
        task = self.offboard_task
        if task is None:
            return "none"
        if not task.done():
            return "pending"
        if task.cancelled():
            return "failed: cancelled"
        return "done" if task.exception() is None else f"failed: {task.exception()}"

    @property
    def command_busy(self) -> bool:
        return self.command_task is not None and not self.command_task.done()

    def observe(self, t_s: float, state: Any) -> Observation:
        """What the stage machine sees at flight time ``t_s`` of the vehicle in ``state``."""
        link = self.link
        return Observation(
            t_s=t_s, pos_ned_m=state.pos_ned_m, vel_ned_mps=state.vel_ned_mps,
            mode=mode_name(link.flight_mode), armed=link.armed, on_ground=bool(link.on_ground),
            in_air=bool(link.in_air), telemetry_age_s=link.telemetry_age_s(),
            offboard_request=self.offboard_request, command_busy=self.command_busy,
            failsafe=link.failsafe)

    def execute(self, actions: list[Action]) -> None:
        link = self.link
        for action in actions:
            match action:
                case Event(text=text):
                    self.event(text)
                case StartOffboard():
                    self.offboard_task = asyncio.ensure_future(link.start_offboard())
                case StopStreaming(hold=hold, reason=reason):
                    self.stop_streaming(hold=hold, reason=reason)
                case Yield(reason=reason):
                    assert link.gate is not None
                    link.gate.close(reason, stop_offboard=False)
                    link.stop_resending_without_mode_change()
                    self.watchdog.pause()
                case PauseWatchdog():
                    self.watchdog.pause()
                case Land(after_previous=after):
                    self.start_command(self._after(self.command_task, link.land()) if after
                                       else link.land())
                case Disarm():
                    self.start_command(link.disarm())
                case ResetController():
                    self.on_reset()
                case TakeInterrupt():
                    self.interrupt.clear()

    def stop_streaming(self, *, hold: bool, reason: str) -> None:
        """Close the gate and end MAVSDK's re-sending (requests HOLD) without blocking the loop."""
        gate = self.link.gate
        assert gate is not None
        gate_was_open = gate.is_open
        self.start_command(self.loop.run_in_executor(
            None, lambda: gate.close(reason, stop_offboard=hold)))
        if gate_was_open:
            self.event("stopped streaming setpoints" + (" (HOLD requested)" if hold else ""))

    def start_command(self, aw: Any) -> None:
        async def run() -> None:
            try:
                await aw
            except LinkError as e:
                self.event(str(e))
        self.command_task = asyncio.ensure_future(run())

    async def _after(self, previous: asyncio.Task | None, aw: Any) -> None:
        if previous is not None:
            try:
                await previous
            except Exception:
                pass
        await aw

    async def close(self, reason: str, timeout_s: float = 3.0) -> None:
        """At the end of a flight: no stream left running, the last command given its time."""
        gate = self.link.gate
        if gate is not None and gate.is_open:
            await self.loop.run_in_executor(None, lambda: gate.close(reason, stop_offboard=True))
        if self.command_busy:
            try:
                await asyncio.wait_for(asyncio.shield(self.command_task), timeout_s)  # type: ignore[arg-type]
            except (asyncio.TimeoutError, Exception):
                pass
