"""asyncio UDP adapter around :class:`~sitl_plant.session.PlantSession`.

The only place that reads a clock or touches a socket. Simulated time is
``(loop.time() - start) * speed_factor``; the session's timer is armed with ``loop.call_at``.
Two UDP endpoints as PX4 SITL: the offboard-API link and the ground-station link. Optional
seeded impairment delays, drops or duplicates datagrams in both directions (on simulated time).
The ground-truth log is written as the physics runs and flushed twice a second; the optional
``.tlog`` (``tlog.py``) gets every frame in and out as it passes.

Work per event is bounded: one event never advances the physics by more than
``MAX_STEPS_PER_EVENT`` steps. When the machine cannot keep up with ``--speed-factor`` the
simulated clock slips (runs slower than asked, counted as "clock slips") instead of piling up
steps, so memory stays flat and SIGINT/SIGTERM are served at once.

With ``--lockstep`` (docs/plant-server.md#lockstep) the session's lockstep state decides how far
time may run: the server runs every deadline up to the client's next tick in order, each at its
own time (at ``--speed-factor`` K paced by the clock, at 0 as fast as the CPU allows, in chunks
of ``MAX_STEPS_PER_EVENT``), handles datagrams at the session's current time, and when no stamp
comes within ``--lockstep-timeout-s`` of wall time it lets the session run free (counted).
"""

from __future__ import annotations

import asyncio
import functools
import math
import re
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, TextIO

import numpy as np

from sitl_plant.groundtruth_log import GroundTruthLog, meta_path
from sitl_plant.impairment import ImpairmentConfig, LinkImpairment
from sitl_plant.params import (VEHICLE_PARAMS, coerce_param_text, parameter_specs,
                               parse_param_assignment)
from sitl_plant.plant import MAX_PHYSICS_RATE_HZ, MIN_PHYSICS_RATE_HZ, Plant
from sitl_plant.scenario import list_scenarios, load_scenario, wind_from_params
from sitl_plant.session import PlantSession, SessionConfig
from sitl_plant.session.lockstep import LockstepState
from sitl_plant.session.signing import load_signing_key
from sitl_plant.streams import LINK_GCS, LINK_OFFBOARD, LINKS
from sitl_plant.telemetry import Home
from sitl_plant.tlog import TlogWriter, frames_of
from sitl_plant.vehicle import load_vehicle, vehicle_with_params
from sitl_plant.wind_scale import check_wind_scale

LOG_FLUSH_PERIOD_S = 0.5  # wall seconds
MAX_CATCH_UP_WALL_S = 0.05  # a timer this late (wall) or less still sends every missed slot
MAX_STEPS_PER_EVENT = 2000  # physics steps one event may run (~0.1 s of CPU at most)
SPEED_FACTOR_RANGE = (0.01, 1000.0)
UNLIMITED_SPEED = 0.0
"""``--speed-factor 0``: as fast as the CPU allows (lockstep only: the client paces it)."""
DEFAULT_LOG_MAX_MB = 2048.0
DEFAULT_LOCKSTEP_TIMEOUT_S = 2.0
LOCKSTEP_TIMEOUT_RANGE_S = (0.05, 3600.0)
ANNOUNCE_PERIOD_S = 0.5  # wall seconds between repeats while a lockstep plant stands still


@dataclass(frozen=True)
class ServerOptions:
    """Everything ``sitl-plant serve`` takes (docs/plant-server.md#run-it)."""

    instance: int = 0
    """PX4 SITL instance i: system id i+1, ports offset by i."""
    speed_factor: float = 1.0
    """Simulated seconds per wall second (PX4_SIM_SPEED_FACTOR); 0 = as fast as the CPU allows
    (only with ``lockstep``)."""
    scenario: str = "calm"
    """Bundled scenario name or TOML file."""
    wind_scale: float = 1.0
    """Every magnitude of the wind of every scenario loaded (``scenario`` and SIM_WIND_SCEN's)
    times this, 0..10 (``wind_scale.py``); SIM_WIND_* winds are not scaled."""
    vehicle: str | None = None
    """Vehicle TOML file; None = bundled PX4 SIH quadx."""
    home: Home = Home(47.397742, 8.545594, 488.0)
    """Home position (lat deg, lon deg, alt m AMSL)."""
    seed: int = 0
    """Seed of the wind and the link impairment."""
    log_path: str | None = None
    """Ground-truth CSV path; None = no log."""
    log_rate_hz: float | None = None
    """Decimate the log to this rate (sim Hz); None = every physics step."""
    bind: str = "127.0.0.1"
    """Local address of both links."""
    offboard_local_port: int | None = None
    """Default 14580 + instance; 0 = ephemeral."""
    offboard_remote_port: int | None = None
    """Default 14540 + instance."""
    gcs_local_port: int | None = None
    """Default 18570 + instance; 0 = ephemeral."""
    gcs_remote_port: int = 14550
    """Where the ground-station link sends until a ground station talks to it."""
    params: tuple[tuple[str, str], ...] = ()
    """``--param NAME=VALUE`` assignments, as text."""
    impairment: ImpairmentConfig = field(default_factory=ImpairmentConfig)
    """Link impairment for both directions of both links."""
    physics_rate_hz: float = 500.0
    """Physics step rate, Hz (simulated)."""
    tlog_path: str | None = None
    """Telemetry log (.tlog) of every frame in and out; None = none."""
    log_max_mb: float = DEFAULT_LOG_MAX_MB
    """Each log (ground truth, tlog) stops at this size, MB."""
    signing_key_file: str | None = None
    """PX4's mavlink-signing-key.bin (or a bare 32-byte key); MAV_SIGN_CFG 1/2 requires it."""
    lockstep: bool = False
    """Simulated time advances only with the client's steps (docs/plant-server.md#lockstep)."""
    lockstep_timeout_s: float = DEFAULT_LOCKSTEP_TIMEOUT_S
    """Wall seconds to wait for a step before running free (counted as a lockstep timeout)."""

    def __post_init__(self) -> None:
        self._check_speed()
        check_wind_scale(self.wind_scale, "--wind-scale")
        if self.lockstep:
            low, high = LOCKSTEP_TIMEOUT_RANGE_S
            if not (math.isfinite(self.lockstep_timeout_s)
                    and low <= self.lockstep_timeout_s <= high):
                raise ValueError(f"--lockstep-timeout-s: must be within {low:g}..{high:g}, "
                                 f"got {self.lockstep_timeout_s!r}")
            if self.impairment.active:
                raise ValueError("--lockstep: cannot be combined with link impairment (its "
                                 "delays are in simulated time, which stands still while the "
                                 "plant waits for a step)")
        if not 0 <= self.instance <= 200:
            raise ValueError(f"--instance: must be within 0..200, got {self.instance!r}")
        if not (math.isfinite(self.physics_rate_hz)
                and MIN_PHYSICS_RATE_HZ <= self.physics_rate_hz <= MAX_PHYSICS_RATE_HZ):
            raise ValueError(f"--physics-rate-hz: must be within {MIN_PHYSICS_RATE_HZ:g}.."
                             f"{MAX_PHYSICS_RATE_HZ:g}, got {self.physics_rate_hz!r}")
        if self.log_rate_hz is not None and not (
                math.isfinite(self.log_rate_hz) and 0 < self.log_rate_hz <= self.physics_rate_hz):
            raise ValueError(f"--log-rate-hz: must be > 0 and at most the physics rate "
                             f"({self.physics_rate_hz:g}), got {self.log_rate_hz!r}")
        if not (math.isfinite(self.log_max_mb) and 0 < self.log_max_mb <= 1e6):
            raise ValueError(f"--log-max-mb: must be within (0, 1e6], got {self.log_max_mb!r}")
        if self.tlog_path is not None and self.tlog_path == self.log_path:
            raise ValueError("--tlog and --log: must be different files")

    def _check_speed(self) -> None:
        low, high = SPEED_FACTOR_RANGE
        if self.speed_factor == UNLIMITED_SPEED:
            if not self.lockstep:
                raise ValueError("--speed-factor 0 (as fast as the CPU allows) needs --lockstep: "
                                 "without it nothing would pace the simulation")
        elif not (math.isfinite(self.speed_factor) and low <= self.speed_factor <= high):
            raise ValueError(f"--speed-factor: must be 0 (with --lockstep) or within "
                             f"{low:g}..{high:g}, got {self.speed_factor!r}")

    @property
    def free_speed(self) -> float:
        """The speed factor of the clock when time runs free (1 for an unlimited lockstep)."""
        return self.speed_factor if self.speed_factor > 0 else 1.0

    @property
    def ports(self) -> dict[str, tuple[int, int]]:
        """(local, remote) port per link."""
        i = self.instance
        return {
            LINK_OFFBOARD: (_default(self.offboard_local_port, 14580 + i),
                            _default(self.offboard_remote_port, 14540 + i)),
            LINK_GCS: (_default(self.gcs_local_port, 18570 + i), self.gcs_remote_port),
        }

    @property
    def remote_host(self) -> str:
        return "127.0.0.1" if self.bind in ("0.0.0.0", "127.0.0.1", "localhost") else self.bind


def _default(value: int | None, fallback: int) -> int:
    return fallback if value is None else value


READY_LINE = re.compile(r"sitl-plant ready instance=\d+ sysid=(\d+) offboard=([\d.]+):(\d+)->\S+ "
                        r"gcs=([\d.]+):(\d+)->")
"""What :meth:`PlantServer.ready_line` prints, for the tools that start a plant and read it."""


def parse_ready_line(line: str) -> tuple[int, tuple[str, int], tuple[str, int]]:
    """(system id, offboard link address, GCS link address) from the plant's ready line;
    RuntimeError if ``line`` is not one."""
    m = READY_LINE.search(line)
    if not m:
        raise RuntimeError(f"not a sitl-plant ready line: {line!r}")
    return int(m.group(1)), (m.group(2), int(m.group(3))), (m.group(4), int(m.group(5)))


class SimClock:
    """Simulated time from the loop's monotonic clock: ``(loop.time() - start) * speed``."""

    def __init__(self, loop: asyncio.AbstractEventLoop, speed_factor: float) -> None:
        self._loop = loop
        self._speed = speed_factor
        self._start = loop.time()
        self._last = 0.0

    def now(self) -> float:
        """Simulated seconds since start (never goes backwards)."""
        self._last = max(self._last, (self._loop.time() - self._start) * self._speed)
        return self._last

    def loop_time_at(self, sim_s: float) -> float:
        """Loop time at which simulated time reaches ``sim_s``."""
        return self._start + sim_s / self._speed

    def advance_to(self, sim_s: float) -> float:
        """Treat ``sim_s`` as reached (a timer that fired a hair early); returns now()."""
        self._last = max(self._last, sim_s)
        return self.now()

    def slip_to(self, sim_s: float) -> None:
        """Make ``sim_s`` the time now: the clock falls behind the wall (an overloaded host)."""
        self._start = self._loop.time() - sim_s / self._speed
        self._last = sim_s


class _Endpoint(asyncio.DatagramProtocol):
    def __init__(self, server: "PlantServer", link: str) -> None:
        self._server = server
        self._link = link
        self.transport: asyncio.DatagramTransport | None = None

    def connection_made(self, transport) -> None:
        self.transport = transport

    def datagram_received(self, data: bytes, addr) -> None:
        self._server.datagram_received(self._link, data, (addr[0], addr[1]))

    def error_received(self, exc: Exception) -> None:
        # ICMP port unreachable when nobody listens yet on the remote port: PX4 keeps sending too.
        self._server.send_errors += 1


def build_session(options: ServerOptions, *, unix_time_at_boot_s: float = 0.0) -> PlantSession:
    """The plant and its session as ``options`` describe them (raises ValueError on bad options).

    ``--param`` assignments of the vehicle's own parameters (SIH_* airframe, MC_* / IMU_* inner
    loop) make the vehicle before the plant is built; the others set the session's table."""
    assignments = [parse_param_assignment(f"{name}={text}") for name, text in options.params]
    names = list_scenarios()
    vehicle = load_vehicle(options.vehicle)
    specs = {spec.name: spec for spec in parameter_specs(vehicle, options.instance, names)}
    for name, _ in assignments:
        if name not in specs:
            raise ValueError(f"--param {name}: no such parameter")
    vehicle = vehicle_with_params(vehicle, {
        name: coerce_param_text(specs[name], text) for name, text in assignments
        if name in VEHICLE_PARAMS})
    scenario = load_scenario(options.scenario, wind_scale=options.wind_scale)
    plant = Plant(vehicle, scenario, seed=options.seed, physics_rate_hz=options.physics_rate_hz)
    ports = options.ports
    host = options.remote_host
    overrides = []
    for name, text in assignments:
        spec = specs[name]
        if name in VEHICLE_PARAMS:
            continue
        if spec.read_only and name != "MAV_SYS_ID":
            raise ValueError(f"--param {name}: fixed by the airframe; set it in a --vehicle file")
        overrides.append((name, coerce_param_text(spec, text)))
    config = SessionConfig(
        instance=options.instance, home=options.home,
        offboard_peer=(host, ports[LINK_OFFBOARD][1]), gcs_peer=(host, ports[LINK_GCS][1]),
        unix_time_at_boot_s=unix_time_at_boot_s, param_overrides=tuple(overrides),
        max_catch_up_s=max(0.25, MAX_CATCH_UP_WALL_S * options.free_speed),
        signing_key=load_signing_key(options.signing_key_file) if options.signing_key_file else None,
        lockstep=options.lockstep)
    # SIM_WIND_SCEN's scenarios are scaled as --scenario's; SIM_WIND_* winds are values: unscaled
    return PlantSession(plant, vehicle, config, scenario_names=names,
                        scenario_loader=functools.partial(load_scenario,
                                                          wind_scale=options.wind_scale),
                        wind_builder=wind_from_params)


class PlantServer:
    """Runs a :class:`PlantSession` on two UDP endpoints with a simulated clock."""

    def __init__(self, options: ServerOptions, session: PlantSession, *,
                 err: TextIO = sys.stderr) -> None:
        self.options = options
        self.session = session
        self.send_errors = 0
        self._loop: asyncio.AbstractEventLoop | None = None
        self._clock: SimClock | None = None
        self._endpoints: dict[str, _Endpoint] = {}
        self._timer: asyncio.TimerHandle | None = None
        self._timer_sim_s = math.inf
        self._flush_handle: asyncio.TimerHandle | None = None
        self._log_file: TextIO | None = None
        self._meta_file: TextIO | None = None
        self._log: GroundTruthLog | None = None
        self._lockstep_watch: asyncio.TimerHandle | None = None
        self._ls_last_state: LockstepState | None = None
        self._lockstep_run: asyncio.Handle | None = None
        self._announce_handle: asyncio.TimerHandle | None = None
        self._impair_in: dict[str, LinkImpairment] = {}
        self._impair_out: dict[str, LinkImpairment] = {}
        self.local_addresses: dict[str, tuple[str, int]] = {}
        self.wall_start_s = 0.0
        self.clock_slips = 0
        self._tlog: TlogWriter | None = None
        self._log_max_bytes = int(options.log_max_mb * 1e6)
        self._err = err

    # --- life cycle -------------------------------------------------------------------------------

    async def start(self) -> None:
        """Bind both links, open the log and start the clock."""
        loop = asyncio.get_running_loop()
        self._loop = loop
        ports = self.options.ports
        for link in LINKS:
            endpoint = _Endpoint(self, link)
            transport, _ = await loop.create_datagram_endpoint(
                lambda endpoint=endpoint: endpoint, local_addr=(self.options.bind, ports[link][0]))
            self._endpoints[link] = endpoint
            sockname = transport.get_extra_info("sockname")
            self.local_addresses[link] = (sockname[0], sockname[1])
        impairment = self.options.impairment
        if impairment.active:
            seeds = np.random.SeedSequence([self.options.seed, 0x1A4E]).spawn(4)
            for i, link in enumerate(LINKS):
                self._impair_in[link] = LinkImpairment(impairment, np.random.default_rng(seeds[2 * i]))
                self._impair_out[link] = LinkImpairment(impairment, np.random.default_rng(seeds[2 * i + 1]))
        if self.options.log_path:
            self._open_log(self.options.log_path)
        if self.options.tlog_path:
            self._tlog = TlogWriter(Path(self.options.tlog_path).open("wb"), self._log_max_bytes)
        self._clock = SimClock(loop, self.options.free_speed)
        self.wall_start_s = loop.time()
        self._on_timer()
        self._flush_handle = loop.call_later(LOG_FLUSH_PERIOD_S, self._periodic_flush)
        if self.session.lockstep is not None:
            self._announce()

    def ready_line(self) -> str:
        """The one line printed on stdout once the sockets are bound (``sitl-plant ready ...``)."""
        def pair(link: str) -> str:
            host, port = self.local_addresses[link]
            return f"{host}:{port}->{self.session.link_peer(link)[0]}:{self.session.link_peer(link)[1]}"
        lockstep = (f" lockstep=on timeout={self.options.lockstep_timeout_s:g}s"
                    if self.options.lockstep else "")
        return (f"sitl-plant ready instance={self.options.instance} sysid={self.session.system_id} "
                f"offboard={pair(LINK_OFFBOARD)} gcs={pair(LINK_GCS)} "
                f"speed={float(self.options.speed_factor)}{lockstep}")

    def close(self) -> None:
        """Stop timers, write what the physics produced, close the log and the sockets."""
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None
        if self._flush_handle is not None:
            self._flush_handle.cancel()
            self._flush_handle = None
        for handle in (self._lockstep_watch, self._lockstep_run, self._announce_handle):
            if handle is not None:
                handle.cancel()
        self._lockstep_watch = self._lockstep_run = self._announce_handle = None
        if self._clock is not None:
            now = self._event_time()
            self.session.handle_timer(now)
            self._tlog_out(now, self.session.datagrams_to_send(now))
        self._write_log()
        if self._log_file is not None:
            self._log_file.flush()
            self._log_file.close()
            self._log_file = None
        if self._meta_file is not None:
            self._meta_file.writelines(f"{line}\n" for line in self.closing_meta())
            self._meta_file.close()
            self._meta_file = None
        if self._tlog is not None:
            self._tlog.close()
            self._tlog = None
        for endpoint in self._endpoints.values():
            if endpoint.transport is not None:
                endpoint.transport.close()

    @property
    def sim_time_s(self) -> float:
        if self._clock is None:
            return 0.0
        return self.session.now if self._lockstep_paced() else self._clock.now()

    def closing_meta(self) -> list[str]:
        """The sidecar's last lines, written on exit: where the log ends, lockstep counts."""
        lines = [f"end_t_s: {self.session.now:.6f}"]
        ls = self.session.lockstep
        if ls is not None:
            c = ls.counters
            lines.append(f"lockstep_result: {'held' if c.timeouts == 0 else 'timed out'}; "
                         f"ticks={c.ticks} timeouts={c.timeouts} stale_stamps={c.stale_stamps} "
                         f"resends_dropped={c.resends_dropped} releases={c.releases}")
        return lines

    # --- events -----------------------------------------------------------------------------------

    def datagram_received(self, link: str, data: bytes, addr: tuple[str, int]) -> None:
        if self._clock is None:
            return
        now = self._event_time()
        self._through(self._impair_in.get(link), now, self._deliver, link, data, addr)

    def _deliver(self, link: str, data: bytes, addr: tuple[str, int]) -> None:
        now = self._event_time()
        if self._tlog is not None:
            self._tlog_write(now, frames_of(data))
        self.session.receive_datagram(data, link, addr, now)
        self._after_session(now)

    def _on_timer(self) -> None:
        self._timer = None
        if self._lockstep_paced():
            self._lockstep_on_timer()
            return
        if math.isfinite(self._timer_sim_s):
            self._clock.advance_to(self._timer_sim_s)
        now = self._event_time()
        self._timer_sim_s = math.inf
        self.session.handle_timer(now)
        self._after_session(now)

    def _event_time(self) -> float:
        """Sim time of the event being handled: the clock's, unless reaching it would take more
        than MAX_STEPS_PER_EVENT physics steps; then the clock slips back to what can be run.
        In lockstep: the session's own time (time moves only through the deadlines)."""
        if self._lockstep_paced():
            return self.session.now
        now = self._clock.now()
        limit = self.session.now + MAX_STEPS_PER_EVENT / self.options.physics_rate_hz
        if now <= limit:
            return now
        self._clock.slip_to(limit)
        self.clock_slips += 1
        return limit

    def _after_session(self, now: float) -> None:
        self._send(now)
        self._write_log()
        for text in self.session.pop_new_handler_errors():
            print(f"sitl-plant: handler error (each kind is reported once): {text}",
                  file=self._err, flush=True)
        if self.session.lockstep is not None:
            self._lockstep_after_event()
        self._arm_timer()

    def _arm_timer(self) -> None:
        when = self.session.get_timer()
        ls = self.session.lockstep
        if ls is not None and ls.engaged and (ls.state is not LockstepState.RUNNING
                                              or self.options.speed_factor == 0):
            self._cancel_timer()   # the session caps `when` at the limit; unlimited: chunks
            return
        if self._timer is not None:
            if when >= self._timer_sim_s:
                return
            self._timer.cancel()
        self._timer_sim_s = when
        self._timer = self._loop.call_at(self._clock.loop_time_at(when), self._on_timer)

    def _cancel_timer(self) -> None:
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None
        self._timer_sim_s = math.inf

    # --- lockstep ---------------------------------------------------------------------------------

    def _lockstep_paced(self) -> bool:
        """True while the lockstep, not the clock, decides simulated time."""
        ls = self.session.lockstep
        return ls is not None and ls.engaged

    def _lockstep_after_event(self) -> None:
        """After any event: start the run a stamp allowed, keep the wall timeout in step."""
        ls = self.session.lockstep
        started = ls.state is LockstepState.RUNNING and self._ls_last_state is not ls.state
        self._ls_last_state = ls.state
        if ls.state is LockstepState.RUNNING:
            if self.options.speed_factor == 0:
                if self._lockstep_run is None:
                    self._lockstep_run = self._loop.call_soon(self._lockstep_run_chunk)
            elif started and self._clock.now() > ls.limit_s:
                # The client took longer than a tick: resume at the speed factor from here
                # instead of racing to catch up with the wall.
                self._clock.slip_to(self.session.now)
        if ls.watched:
            if self._lockstep_watch is None:
                self._lockstep_watch = self._loop.call_later(
                    self.options.lockstep_timeout_s, self._lockstep_timed_out)
        elif self._lockstep_watch is not None:
            self._lockstep_watch.cancel()
            self._lockstep_watch = None
        if ls.state is LockstepState.WAITING and self._announce_handle is None:
            self._announce_handle = self._loop.call_later(ANNOUNCE_PERIOD_S, self._announce)

    def _run_deadlines(self, target: float, max_steps: int) -> bool:
        """Run the session's deadlines up to ``target`` (sim s) one by one, each at its own
        time (lockstep never skips one), sending after each; stop once ``max_steps`` physics
        steps are done. True if every deadline up to ``target`` has run."""
        session = self.session
        stop_at = session.now + max_steps / self.options.physics_rate_hz
        while (t := session.get_timer()) <= target:
            if t > stop_at:
                return False
            t = max(t, session.now)
            session.handle_timer(t)
            self._send(t)
        return True

    def _lockstep_run_chunk(self) -> None:
        """Unlimited speed: run toward the lockstep limit (the session sends the tick when it
        gets there), at most MAX_STEPS_PER_EVENT physics steps per call (SIGTERM is served
        between calls)."""
        self._lockstep_run = None
        ls = self.session.lockstep
        if ls.state is LockstepState.RUNNING:
            self._run_deadlines(ls.limit_s, MAX_STEPS_PER_EVENT)
        self._after_session(self.session.now)

    def _lockstep_on_timer(self) -> None:
        """A paced timer (speed factor > 0), or the start: run the deadlines the clock has
        reached (standing still: those due at the current instant)."""
        ls = self.session.lockstep
        if math.isfinite(self._timer_sim_s):
            self._clock.advance_to(self._timer_sim_s)
        self._timer_sim_s = math.inf
        if ls.state is not LockstepState.RUNNING:
            self._run_deadlines(self.session.now, MAX_STEPS_PER_EVENT)
        elif not self._run_deadlines(min(self._clock.now(), ls.limit_s), MAX_STEPS_PER_EVENT):
            self.clock_slips += 1
            self._clock.slip_to(self.session.now)
        self._after_session(self.session.now)

    def _lockstep_timed_out(self) -> None:
        self._lockstep_watch = None
        ls = self.session.lockstep
        if not ls.watched:
            return
        now = self.session.now
        self.session.lockstep_timeout(now)
        self._clock.slip_to(now)
        print(f"sitl-plant: lockstep: no step within {self.options.lockstep_timeout_s:g} s "
              f"(wall) at t={now:.3f} s: running free at speed {self.options.free_speed:g} "
              "until the next stamp", file=self._err, flush=True)
        self._after_session(now)

    def _announce(self) -> None:
        """While a lockstep plant stands still: repeat this instant's telemetry and marker."""
        self._announce_handle = None
        ls = self.session.lockstep
        if ls.state is not LockstepState.WAITING:
            return
        self.session.lockstep_announce(self.session.now)
        self._after_session(self.session.now)

    def _send(self, now: float) -> None:
        out = self.session.datagrams_to_send(now)
        self._tlog_out(now, out)
        for link, addr, data in out:
            self._through(self._impair_out.get(link), now, self._sendto, link, data, addr)

    def _tlog_out(self, now: float, out: list) -> None:
        if self._tlog is not None and out:
            self._tlog_write(now, [data for _, _, data in out])  # one frame per datagram

    def _tlog_write(self, now: float, frames: list[bytes]) -> None:
        tlog = self._tlog
        was_full = tlog.full
        tlog.write_frames(self.session.config.unix_time_at_boot_s + now, frames)
        if tlog.full and not was_full:
            print(f"sitl-plant: --tlog {self.options.tlog_path}: reached --log-max-mb "
                  f"{self.options.log_max_mb:g}; no more frames are logged", file=self._err,
                  flush=True)

    def _through(self, impair: LinkImpairment | None, now: float,
                 handle: Callable[[str, bytes, tuple[str, int]], None],
                 link: str, data: bytes, addr: tuple[str, int]) -> None:
        """``handle`` the datagram once per copy the impairment lets through, at its arrival
        time (sim s; at once without impairment)."""
        if impair is None:
            handle(link, data, addr)
            return
        for arrival in impair.arrivals(now):
            if arrival <= now:
                handle(link, data, addr)
            else:
                self._loop.call_at(self._clock.loop_time_at(arrival), handle, link, data, addr)

    def _sendto(self, link: str, data: bytes, addr: tuple[str, int]) -> None:
        transport = self._endpoints[link].transport
        if transport is None or transport.is_closing():
            return
        try:
            transport.sendto(data, addr)
        except OSError:
            self.send_errors += 1

    # --- log --------------------------------------------------------------------------------------

    def _open_log(self, path: str) -> None:
        o = self.options
        self._log_file = Path(path).open("w", encoding="utf-8", newline="")
        self._meta_file = meta_path(path).open("w", encoding="utf-8")
        meta = [
            ("format", "sitl-plant ground truth (docs/plant-server.md#ground-truth-log)"),
            ("scenario", o.scenario),
            ("wind_scale", f"{o.wind_scale:g}"),
            ("seed", str(o.seed)),
            ("vehicle", o.vehicle or "quadx (bundled)"),
            ("instance", str(o.instance)),
            ("speed_factor", f"{o.speed_factor:g}"),
            ("physics_rate_hz", f"{o.physics_rate_hz:g}"),
            ("home", f"{o.home.lat_deg:.7f},{o.home.lon_deg:.7f},{o.home.alt_m:.2f}"),
            ("frames", "NED earth (origin = home), FRD body"),
            ("lockstep", f"on, timeout {o.lockstep_timeout_s:g} s wall" if o.lockstep else "off"),
        ]
        self._log = GroundTruthLog(self._log_file, meta=meta, meta_out=self._meta_file,
                                   physics_dt_s=1.0 / o.physics_rate_hz, log_rate_hz=o.log_rate_hz)
        self._meta_file.flush()   # whole at once: a plant killed before its first flush keeps it

    def _write_log(self) -> None:
        batches = self.session.pop_log_batches()
        if self._log is None:
            return
        for records, status in batches:
            self._log.write_batch(records, status)

    def _periodic_flush(self) -> None:
        if self._meta_file is not None:
            self._meta_file.flush()
        if self._log_file is not None:
            self._log_file.flush()
            if self._log_file.tell() > self._log_max_bytes:
                print(f"sitl-plant: --log {self.options.log_path}: reached --log-max-mb "
                      f"{self.options.log_max_mb:g}; the ground-truth log ends here",
                      file=self._err, flush=True)
                self._log_file.close()
                self._log_file = None
                self._log = None
        self._flush_handle = self._loop.call_later(LOG_FLUSH_PERIOD_S, self._periodic_flush)


async def serve(options: ServerOptions, *, stop: asyncio.Event | None = None,
                out: TextIO = sys.stdout) -> int:
    """Run the plant until ``stop`` is set (SIGINT/SIGTERM in the CLI); print the ready line."""
    session = build_session(options, unix_time_at_boot_s=time.time())
    server = PlantServer(options, session)
    stop = stop or asyncio.Event()
    sidecar = str(meta_path(options.log_path)) if options.log_path else None
    for flag, path in (("--log", options.log_path), ("--log", sidecar),
                       ("--tlog", options.tlog_path)):
        if path:
            try:
                Path(path).open("a", encoding="utf-8").close()
            except OSError as exc:
                raise ValueError(f"{flag} {path}: cannot write ({exc.strerror or exc})") from None
    try:
        await server.start()
    except OSError as exc:
        server.close()
        raise ValueError(f"cannot bind {options.bind} (ports {options.ports}): "
                         f"{exc.strerror or exc}") from None
    print(server.ready_line(), file=out, flush=True)
    try:
        await stop.wait()
    finally:
        loop = asyncio.get_running_loop()
        wall = loop.time() - server.wall_start_s
        sim = server.sim_time_s
        server.close()
        print(exit_summary(server, sim, wall), file=sys.stderr, flush=True)
    return 0


def exit_summary(server: PlantServer, sim_s: float, wall_s: float) -> str:
    """The one-line summary printed on stderr when the plant stops."""
    session = server.session
    c = session.counters
    foreign = sum(link.foreign_datagrams for link in session.links)
    parts = [
        f"sitl-plant stopped: sim {sim_s:.2f} s in wall {wall_s:.2f} s",
        f"received {c.datagrams_received} datagrams ({c.malformed} malformed, "
        f"{c.unknown_messages} frames of unknown messages, {c.wrong_target} for other targets, "
        f"{foreign} from senders other than the link's client)",
        f"sent {c.datagrams_sent}",
        f"setpoints {c.setpoints_accepted} accepted, {c.setpoints_rejected} rejected",
        f"failsafes {c.failsafes}", f"late timers {c.late_timers}",
        f"clock slips {server.clock_slips}",
    ]
    ls = session.lockstep
    if ls is not None:
        lc = ls.counters
        parts.append(f"lockstep {ls.state.value}: {lc.ticks} ticks, {lc.timeouts} timeouts, "
                     f"{lc.stale_stamps} stale stamps, {lc.resends_dropped} re-sent setpoints "
                     f"dropped, {lc.releases} releases")
    sc = session.signing.counters
    if session.signing.key is not None:
        parts.append(f"signing: {sc.unsigned_dropped} unsigned and {sc.bad_signature} wrongly "
                     f"signed frames dropped, {sc.replayed} replays refused, "
                     f"{sc.unsigned_allowed} let through unsigned (RADIO_STATUS, ADSB_VEHICLE, "
                     f"COLLISION), {sc.setup_signing_ignored} SETUP_SIGNING ignored")
    if c.handler_errors:
        kinds = ", ".join(f"{kind} x{count}" for kind, (count, _) in session.handler_errors.items())
        parts.append(f"{c.handler_errors} handler errors ({kinds})")
    return "; ".join(parts)
