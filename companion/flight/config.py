"""The app config: link, flight, safety, geofence and the controller tuning, from one TOML file.

Tables: `[link]`, `[flight]`, `[safety]`, `[geofence]`, `[controller]` (`name`, `profile`) with
sub-tables `[controller.<table>]` handed to `companion.control.tuning.tuning_from_dict` over the profile
(`[controller.mpc] horizon_steps = 10`, ...). Every key is optional; the defaults are the bundled
`companion/configs/default.toml`. Times are in the companion's clock: vehicle seconds when flying
on the vehicle clock (the default), which is what keeps a sped-up simulation faithful.
A wrong value raises `ConfigError("<file>: table.key: what is wrong")`.
"""

from __future__ import annotations

import dataclasses
import math
import typing
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from companion.control.factory import CONTROLLER_NAMES as OUR_CONTROLLERS
from companion.control.tuning import Tuning, TuningError, load_tuning, tuning_from_dict
from companion.control.user_files import InputFileError, parse_toml, read_text

PX4_POSITION = "px4-position"
"""Not our controller: the reference streamed as position setpoints, flown by PX4's own
position controller (mc_pos_control) — the baseline on a PX4 vehicle."""
CONTROLLER_NAMES = OUR_CONTROLLERS + (PX4_POSITION,)
CLOCK_KINDS = ("vehicle", "wall")
ABORT_ACTIONS = ("hold", "land")


class ConfigError(ValueError):
    """A config value is wrong; the message names the file and `table.key`."""


@dataclass(frozen=True)
class LinkConfig:
    connect_url: str = "udpin://127.0.0.1:14540"
    """MAVSDK connection URL: udpin://HOST:PORT (PX4 SITL sends to 14540), serial:///dev/...:BAUD."""
    autopilot_timeout_s: float = 10.0
    """How long to wait for an autopilot heartbeat, wall s."""
    position_rate_hz: float = 50.0
    """LOCAL_POSITION_NED rate requested from the vehicle, Hz (vehicle time)."""
    velocity_bias_time_constant_s: float = 1.0
    """Hold the vehicle's velocity to the rate of its own position below 1/T (T in s;
    companion.control.velocity_bias); 0 = use the velocity as sent."""


@dataclass(frozen=True)
class FlightConfig:
    clock: str = "vehicle"
    """Time base of the control loop: "vehicle" (telemetry timestamps) or "wall"."""
    preflight_timeout_s: float = 15.0
    """Wait this long for healthy, landed telemetry before giving up, s."""
    offboard_warmup_s: float = 1.5
    """Setpoints streamed before OFFBOARD is requested, s (PX4 wants > 1 s)."""
    takeoff_speed_mps: float = 1.0
    """Climb speed of the reference from the ground to the mission start, m/s."""
    start_tolerance_m: float = 0.3
    """The mission starts once the vehicle is this close to the start waypoint, m ..."""
    start_settle_s: float = 1.0
    """... and has stayed that close this long, s."""
    start_timeout_s: float = 30.0
    """Abort if the mission start is not reached within this time after takeoff begins, s."""
    land_speed_mps: float = 0.5
    """Descent speed of the reference under the controller, m/s."""
    land_handover_height_m: float = 0.5
    """Height above the takeoff point at which PX4's LAND mode takes over, m."""
    landed_timeout_s: float = 60.0
    """Give up waiting for touchdown after PX4 LAND was commanded, s."""
    lockstep: bool = False
    """The vehicle waits for our steps (`sitl-plant --lockstep`): fly in lockstep with it (the
    same flight at any machine load). Only with clock = "vehicle"; never on PX4."""


@dataclass(frozen=True)
class SafetyConfig:
    setpoint_timeout_s: float = 0.5
    """Watchdog: stop streaming and command hold when no fresh controller output for this long, s."""
    telemetry_timeout_s: float = 1.0
    """Telemetry silent this long = link lost: stop streaming and report, s."""
    watchdog_period_wall_s: float = 0.01
    """How often the watchdog thread checks, wall s."""
    abort_action: str = "hold"
    """On Ctrl-C/SIGTERM or a geofence breach: "hold" (hold, then land after hold_before_land_s)
    or "land" (PX4 LAND at once)."""
    hold_before_land_s: float = 3.0
    """After an abort to hold, hover this long before PX4 LAND, s."""
    reattach_timeout_s: float = 30.0
    """After a telemetry loss, wait this long (wall s) for the vehicle to come back."""
    yielded_timeout_s: float = 120.0
    """After yielding to another client (or a failsafe), watch this long (flight clock s) for
    the vehicle to land and disarm; then end the flight, leaving it to whoever flies it."""
    limit_cycle_window_s: float = 4.0
    """An MPC whose roll/pitch bang between their bounds over this long (companion.control.
    supervisor) hands the rest of the flight to the PID baseline, s; 0 = never."""


@dataclass(frozen=True)
class GeofenceConfig:
    """A box relative to the takeoff point, NED, m; leaving it aborts the flight to hold."""
    north_m: tuple[float, float] = (-50.0, 50.0)
    """(min, max) north, m."""
    east_m: tuple[float, float] = (-50.0, 50.0)
    """(min, max) east, m."""
    down_m: tuple[float, float] = (-30.0, 1.0)
    """(min, max) down, m (-30 = 30 m above the takeoff point)."""

    def contains(self, rel_ned_m: typing.Sequence[float]) -> bool:
        n, e, d = rel_ned_m
        return (self.north_m[0] <= n <= self.north_m[1] and self.east_m[0] <= e <= self.east_m[1]
                and self.down_m[0] <= d <= self.down_m[1])


@dataclass(frozen=True)
class AppConfig:
    link: LinkConfig = field(default_factory=LinkConfig)
    flight: FlightConfig = field(default_factory=FlightConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    geofence: GeofenceConfig = field(default_factory=GeofenceConfig)
    controller: str = "mpc"
    """Controller name: mpc | mpc-offset-free | lqr | pid."""
    tuning: Tuning = field(default_factory=Tuning)
    """The controller tuning (profile + [controller.*] tables)."""
    source: str = "defaults"
    """Where the config came from, for logs."""


_SECTIONS = {"link": LinkConfig, "flight": FlightConfig, "safety": SafetyConfig,
             "geofence": GeofenceConfig}


def load_config(path: str | Path | None = None) -> AppConfig:
    """Load an app config TOML (None → the bundled default). Raises `ConfigError`."""
    if path is None:
        text = (resources.files("companion") / "configs" / "default.toml").read_text()
        source = "default config"
    else:
        p = Path(path)
        if not p.is_file():
            raise ConfigError(f"config {path}: no such file")
        source = p.name
        try:
            text = read_text(p)
        except InputFileError as e:
            raise ConfigError(f"config {source}: {e}") from None
    try:
        doc = parse_toml(text)
    except InputFileError as e:
        raise ConfigError(f"config {source}: {e}") from None
    return config_from_dict(doc, source)


def config_from_dict(doc: dict[str, Any], source: str = "config") -> AppConfig:
    unknown = set(doc) - set(_SECTIONS) - {"controller"}
    if unknown:
        raise ConfigError(f"config {source}: unknown table(s) {sorted(unknown)} (expected "
                          f"{', '.join(list(_SECTIONS) + ['controller'])})")
    sections = {name: _section(cls, doc.get(name, {}), name, source)
                for name, cls in _SECTIONS.items()}
    ctl = doc.get("controller", {})
    if not isinstance(ctl, dict):
        raise ConfigError(f"config {source}: controller: must be a table")
    ctl = dict(ctl)
    name = ctl.pop("name", "mpc")
    if name not in CONTROLLER_NAMES:
        raise ConfigError(f"config {source}: controller.name: expected one of "
                          f"{', '.join(CONTROLLER_NAMES)}, got {name!r}")
    profile = ctl.pop("profile", "default")
    try:
        base = load_tuning(str(profile))
    except TuningError as e:
        raise ConfigError(f"config {source}: controller.profile: {e}") from None
    try:
        tuning = tuning_from_dict(ctl, base)
    except TuningError as e:
        raise ConfigError(f"config {source}: controller.{e}") from None
    config = AppConfig(controller=name, tuning=tuning, source=source, **sections)
    _check(config, source)
    return config


def _section(cls: type, table: Any, name: str, source: str) -> Any:
    if not isinstance(table, dict):
        raise ConfigError(f"config {source}: {name}: must be a table")
    hints = typing.get_type_hints(cls)
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = set(table) - known
    if unknown:
        raise ConfigError(f"config {source}: {name}: unknown field(s) {sorted(unknown)} "
                          f"(allowed: {sorted(known)})")
    values = {}
    for key, value in table.items():
        values[key] = _coerce(hints[key], value, f"config {source}: {name}.{key}")
    return cls(**values)


def _coerce(hint: Any, value: Any, where: str) -> Any:
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false, got {value!r}")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        if not math.isfinite(value):
            raise ConfigError(f"{where}: must be finite, got {value!r}")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        return value
    if typing.get_origin(hint) is tuple:   # tuple[float, float]: a (min, max) pair
        if not (isinstance(value, list) and len(value) == 2):
            raise ConfigError(f"{where}: expected [min, max], got {value!r}")
        lo, hi = (_coerce(float, v, where) for v in value)
        if not lo < hi:
            raise ConfigError(f"{where}: min must be < max, got {value!r}")
        return (lo, hi)
    raise TypeError(f"{where}: unsupported field type {hint}")   # a bug in this module


MAXIMA = {"s": 3600.0, "mps": 20.0, "m": 100.0, "hz": 1000.0}
"""Upper bounds by unit suffix (s, m/s, m, Hz): no flight needs more, and a huge value (1e10)
would overflow the watchdog's timers or stall the flight for ever."""
MAXIMA_BY_FIELD = {"safety.watchdog_period_wall_s": 1.0, "flight.start_tolerance_m": 10.0}
"""Tighter bounds for single fields (a watchdog that checks less than once a second is none)."""


def _check(c: AppConfig, source: str) -> None:
    def fail(field_path: str, message: str) -> ConfigError:
        return ConfigError(f"config {source}: {field_path}: {message}")

    if c.flight.clock not in CLOCK_KINDS:
        raise fail("flight.clock", f"expected one of {CLOCK_KINDS}, got {c.flight.clock!r}")
    if c.flight.lockstep and c.flight.clock != "vehicle":
        raise fail("flight.lockstep", "lockstep runs on the vehicle's clock: needs "
                   "flight.clock = \"vehicle\"")
    if c.safety.abort_action not in ABORT_ACTIONS:
        raise fail("safety.abort_action",
                   f"expected one of {ABORT_ACTIONS}, got {c.safety.abort_action!r}")
    if not c.link.connect_url.split("://", 1)[0] in ("udpin", "udpout", "udp", "tcpin",
                                                        "tcpout", "tcp", "serial"):
        raise fail("link.connect_url", f"unknown scheme in {c.link.connect_url!r} (use "
                   "udpin://HOST:PORT, tcpout://HOST:PORT or serial:///dev/PATH:BAUD)")
    problem = network_url_problem(c.link.connect_url)
    if problem:
        raise fail("link.connect_url", problem)
    positive = {
        "link.autopilot_timeout_s": c.link.autopilot_timeout_s,
        "link.position_rate_hz": c.link.position_rate_hz,
        "flight.preflight_timeout_s": c.flight.preflight_timeout_s,
        "flight.takeoff_speed_mps": c.flight.takeoff_speed_mps,
        "flight.start_tolerance_m": c.flight.start_tolerance_m,
        "flight.start_timeout_s": c.flight.start_timeout_s,
        "flight.land_speed_mps": c.flight.land_speed_mps,
        "flight.land_handover_height_m": c.flight.land_handover_height_m,
        "flight.landed_timeout_s": c.flight.landed_timeout_s,
        "safety.setpoint_timeout_s": c.safety.setpoint_timeout_s,
        "safety.telemetry_timeout_s": c.safety.telemetry_timeout_s,
        "safety.watchdog_period_wall_s": c.safety.watchdog_period_wall_s,
        "safety.reattach_timeout_s": c.safety.reattach_timeout_s,
        "safety.yielded_timeout_s": c.safety.yielded_timeout_s,
    }
    for key, value in positive.items():
        if not value > 0.0:
            raise fail(key, f"must be > 0, got {value:g}")
        high = MAXIMA.get(key.rsplit(".", 1)[1].rsplit("_", 1)[-1], math.inf)
        if key in MAXIMA_BY_FIELD:
            high = MAXIMA_BY_FIELD[key]
        if not value <= high:
            raise fail(key, f"must be at most {high:g}, got {value:g}")
    if c.flight.offboard_warmup_s <= 1.0:
        raise fail("flight.offboard_warmup_s", f"must be > 1 s (PX4 wants more than 1 s of "
                   f"setpoints before OFFBOARD), got {c.flight.offboard_warmup_s:g}")
    for key, value in {"flight.start_settle_s": c.flight.start_settle_s,
                       "link.velocity_bias_time_constant_s": c.link.velocity_bias_time_constant_s,
                       "safety.hold_before_land_s": c.safety.hold_before_land_s,
                       "safety.limit_cycle_window_s": c.safety.limit_cycle_window_s,
                       "flight.offboard_warmup_s": c.flight.offboard_warmup_s}.items():
        if not 0.0 <= value <= MAXIMA["s"]:
            raise fail(key, f"must be within 0..{MAXIMA['s']:g} s, got {value:g}")
    if not c.geofence.contains((0.0, 0.0, 0.0)):
        raise fail("geofence", "the box must contain the takeoff point (0, 0, 0)")


def network_url_problem(url: str) -> str | None:
    """What is wrong with a udp/tcp connection URL for MAVSDK, or None. MAVSDK 4.1 wants a
    numeric address (a host name such as localhost ends in a bare SOCKET_ERROR)."""
    import ipaddress
    scheme, _, rest = url.partition("://")
    if scheme == "serial":
        return None
    host, sep, port = rest.rpartition(":")
    if not sep:
        return f"{url!r}: expected {scheme}://ADDRESS:PORT, e.g. {scheme}://127.0.0.1:14540"
    try:
        if host:  # empty: every interface (the legacy udp://:PORT form)
            ipaddress.ip_address(host)
    except ValueError:
        numeric = "127.0.0.1" if host == "localhost" else "a numeric address"
        return (f"{url!r}: MAVSDK needs a numeric address, not the name {host!r} "
                f"(use {scheme}://{numeric}:{port})")
    if not port.isdigit() or not 0 < int(port) < 65536:
        return f"{url!r}: the port must be a number 1..65535, got {port!r}"
    return None


RATE_BUDGET_SHARE = 0.4
"""``--rate-hz`` caps the solver's wall-time budget at this share of the new period (the default
profile's 20 ms is 40 % of its 50 ms)."""


def with_overrides(config: AppConfig, *, controller: str | None = None,
                   horizon_steps: int | None = None, rate_hz: float | None = None,
                   connect_url: str | None = None, clock: str | None = None,
                   abort_action: str | None = None) -> AppConfig:
    """The config with the few fields the CLI can override (None = keep); ``rate_hz`` also caps
    the solver's budget at :data:`RATE_BUDGET_SHARE` of the period."""
    if controller is not None and controller not in CONTROLLER_NAMES:
        raise ConfigError(f"--controller: expected one of {', '.join(CONTROLLER_NAMES)}, "
                          f"got {controller!r}")
    tables: dict[str, dict[str, Any]] = {}
    if horizon_steps is not None:
        tables.setdefault("mpc", {})["horizon_steps"] = horizon_steps
    if rate_hz is not None:
        if not rate_hz > 0.0:
            raise ConfigError(f"--rate-hz: must be > 0, got {rate_hz:g}")
        tables.setdefault("model", {})["control_dt_s"] = 1.0 / rate_hz
        # a solve allowed to run past the period is a missed deadline, not a fallback
        budget = min(config.tuning.time_budget_s, RATE_BUDGET_SHARE / rate_hz)
        tables.setdefault("solver", {})["time_budget_s"] = budget
    try:
        tuning = tuning_from_dict(tables, config.tuning) if tables else config.tuning
    except TuningError as e:
        raise ConfigError(f"command line: {e}") from None
    link = config.link if connect_url is None else dataclasses.replace(
        config.link, connect_url=connect_url)
    flight = config.flight if clock is None else dataclasses.replace(config.flight, clock=clock)
    safety = config.safety if abort_action is None else dataclasses.replace(
        config.safety, abort_action=abort_action)
    out = dataclasses.replace(config, controller=controller or config.controller, tuning=tuning,
                              link=link, flight=flight, safety=safety)
    _check(out, "command line")
    return out
