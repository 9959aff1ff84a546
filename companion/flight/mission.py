"""Missions: waypoints with hold times and yaw, and the reference trajectory they define.

A mission is a list of waypoints in the local NED frame, metres, relative to the point where the
vehicle took off (its position when armed). The first waypoint is the mission *start*: the
vehicle climbs there under the controller before the mission clock starts. From then on the
reference is a pure function of mission time (`MissionReference`), so the controller can be fed
the reference over its whole horizon (reference preview) and two flights of one mission can be
compared sample by sample.

Between waypoints the reference either *steps* (the paper's experiment: `speed_mps` absent or 0)
or moves along the straight line at `speed_mps`; it then stays at the waypoint for `hold_s`.

Sources: our TOML format (see `companion/missions/*.toml`) or a QGroundControl `.plan` file
(its simple MAV_CMD_NAV_WAYPOINT items: hold time param1, yaw param4, lat/lon/alt converted to NED
relative to the plan's home).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Callable

import numpy as np

from companion.control.user_files import InputFileError, parse_json, parse_toml, read_text


class MissionError(ValueError):
    """A mission file that cannot be flown; the message names the file and the field."""


@dataclass(frozen=True)
class Waypoint:
    pos_ned_m: tuple[float, float, float]
    """Position relative to the takeoff point, NED, m (down < 0 is above it)."""
    yaw_deg: float
    """Heading to fly at this waypoint, deg (0 north, 90 east)."""
    hold_s: float
    """Time the reference stays here once it has arrived, s."""
    speed_mps: float
    """Speed of the reference on the way here, m/s; 0 = step to the waypoint at once."""


@dataclass(frozen=True)
class Mission:
    name: str
    waypoints: tuple[Waypoint, ...]
    """Non-empty; waypoints[0] is the mission start."""
    source: str
    """Where it was loaded from (file name or bundled name), for logs."""

    @property
    def start(self) -> Waypoint:
        return self.waypoints[0]


_BUNDLED = ("paper", "square", "hover")


def bundled_missions() -> list[str]:
    """Names of the missions shipped in `companion/missions/`."""
    return list(_BUNDLED)


def load_mission(path: str | Path) -> Mission:
    """Load a mission from a `.toml` or QGroundControl `.plan` file, or a bundled name
    (`paper`, `square`, `hover`). Raises `MissionError` naming the file and the problem."""
    text_path = str(path)
    if text_path in _BUNDLED:
        ref = resources.files("companion") / "missions" / f"{text_path}.toml"
        return _parse_toml(ref.read_text(), source=text_path)
    p = Path(path)
    if not p.is_file():
        raise MissionError(f"mission {text_path}: no such file (bundled missions: "
                           f"{', '.join(_BUNDLED)})")
    try:
        text = read_text(p)
    except InputFileError as e:
        raise MissionError(f"mission {p.name}: {e}") from None
    if p.suffix == ".plan":
        return _parse_plan(text, source=p.name)
    if p.suffix == ".toml":
        return _parse_toml(text, source=p.name)
    raise MissionError(f"mission {p.name}: expected a .toml or .plan file")


# --- TOML -----------------------------------------------------------------------------------

_MISSION_KEYS = {"name", "speed_mps", "yaw_deg"}
_WAYPOINT_KEYS = {"pos_ned_m", "yaw_deg", "hold_s", "speed_mps"}


def _parse_toml(text: str, source: str) -> Mission:
    try:
        doc = parse_toml(text)
    except InputFileError as e:
        raise MissionError(f"mission {source}: {e}") from None
    unknown = set(doc) - {"mission", "waypoints"}
    if unknown:
        raise MissionError(f"mission {source}: unknown table(s) {sorted(unknown)} "
                           "(expected [mission] and [[waypoints]])")
    head = doc.get("mission", {})
    if not isinstance(head, dict):
        raise MissionError(f"mission {source}: [mission] must be a table")
    unknown = set(head) - _MISSION_KEYS
    if unknown:
        raise MissionError(f"mission {source}: mission: unknown field(s) {sorted(unknown)}")
    name = head.get("name", Path(source).stem)
    if not isinstance(name, str):
        raise MissionError(f"mission {source}: mission.name: must be a string")
    default_speed = _number(head.get("speed_mps", 0.0), source, "mission.speed_mps")
    default_yaw = _number(head.get("yaw_deg", 0.0), source, "mission.yaw_deg")
    items = doc.get("waypoints")
    if not isinstance(items, list) or not items:
        raise MissionError(f"mission {source}: needs at least one [[waypoints]] entry")
    waypoints = []
    for i, item in enumerate(items):
        where = f"waypoints[{i}]"
        if not isinstance(item, dict):
            raise MissionError(f"mission {source}: {where}: must be a table")
        unknown = set(item) - _WAYPOINT_KEYS
        if unknown:
            raise MissionError(f"mission {source}: {where}: unknown field(s) {sorted(unknown)} "
                               f"(allowed: {sorted(_WAYPOINT_KEYS)})")
        if "pos_ned_m" not in item:
            raise MissionError(f"mission {source}: {where}.pos_ned_m: missing")
        pos = item["pos_ned_m"]
        if not isinstance(pos, list) or len(pos) != 3:
            raise MissionError(f"mission {source}: {where}.pos_ned_m: expected [north, east, "
                               f"down] in metres, got {pos!r}")
        pos_ned = tuple(_number(v, source, f"{where}.pos_ned_m") for v in pos)
        waypoints.append(Waypoint(
            pos_ned_m=pos_ned,  # type: ignore[arg-type]
            yaw_deg=_number(item.get("yaw_deg", default_yaw), source, f"{where}.yaw_deg"),
            hold_s=_number(item.get("hold_s", 0.0), source, f"{where}.hold_s"),
            speed_mps=_number(item.get("speed_mps", default_speed), source, f"{where}.speed_mps"),
        ))
    return _validated(Mission(name=name, waypoints=tuple(waypoints), source=source))


def _number(value: object, source: str, field: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise MissionError(f"mission {source}: {field}: expected a number, got {value!r}")
    if not math.isfinite(value):
        raise MissionError(f"mission {source}: {field}: must be finite, got {value!r}")
    return float(value)


MAX_HORIZONTAL_M = 10_000.0
"""Largest north/east distance of a waypoint from the takeoff point, m."""
MAX_HEIGHT_M = 1_000.0
"""Highest waypoint above the takeoff point, m."""
MAX_HOLD_S = 86_400.0
"""Longest hold at a waypoint (a day), s."""
SPEED_RANGE_MPS = (0.05, 50.0)
"""A ramp's speed, m/s (0 means a step)."""


def _validated(mission: Mission) -> Mission:
    """Every waypoint finite and inside the bounds above; MissionError naming the field."""
    for i, wp in enumerate(mission.waypoints):
        where = f"mission {mission.source}: waypoints[{i}]"
        values = (*wp.pos_ned_m, wp.yaw_deg, wp.hold_s, wp.speed_mps)
        if not all(math.isfinite(v) for v in values):
            raise MissionError(f"{where}: every number must be finite, got {values!r}")
        north, east, down = wp.pos_ned_m
        if max(abs(north), abs(east)) > MAX_HORIZONTAL_M:
            raise MissionError(f"{where}.pos_ned_m: ({north:g}, {east:g}) m is more than "
                               f"{MAX_HORIZONTAL_M:g} m from the takeoff point")
        if down >= 0.0:
            raise MissionError(f"{where}.pos_ned_m: down = {down:g} m is not above "
                               "the takeoff point (down must be < 0)")
        if down < -MAX_HEIGHT_M:
            raise MissionError(f"{where}.pos_ned_m: {-down:g} m above the takeoff point is "
                               f"more than {MAX_HEIGHT_M:g} m")
        if abs(wp.yaw_deg) > 3600.0:
            raise MissionError(f"{where}.yaw_deg: {wp.yaw_deg:g} deg is not a heading")
        if not 0.0 <= wp.hold_s <= MAX_HOLD_S:
            raise MissionError(f"{where}.hold_s: must be >= 0 s and <= {MAX_HOLD_S:g} s, "
                               f"got {wp.hold_s:g}")
        low, high = SPEED_RANGE_MPS
        if wp.speed_mps != 0.0 and not low <= wp.speed_mps <= high:
            raise MissionError(f"{where}.speed_mps: must be 0 (a step) or within "
                               f"{low:g}..{high:g} m/s, got {wp.speed_mps:g}")
    return mission


# --- QGroundControl .plan -------------------------------------------------------------------

_MAV_CMD_NAV_WAYPOINT = 16
_MAV_CMD_NAV_LAND = 21
_MAV_CMD_NAV_TAKEOFF = 22
_MAV_FRAME_GLOBAL = 0                 # altitude AMSL
_MAV_FRAME_GLOBAL_RELATIVE_ALT = 3    # altitude above home
_MAV_FRAME_GLOBAL_INT = 5
_MAV_FRAME_GLOBAL_RELATIVE_ALT_INT = 6
_EARTH_RADIUS_M = 6371000.0           # PX4's CONSTANTS_RADIUS_OF_EARTH


def ned_from_global(lat_deg: float, lon_deg: float, ref_lat_deg: float,
                    ref_lon_deg: float) -> tuple[float, float]:
    """(north_m, east_m) of a point relative to a reference, by the azimuthal equidistant
    projection PX4 uses for its local frame (`MapProjection::project`)."""
    lat, lon = math.radians(lat_deg), math.radians(lon_deg)
    lat0, lon0 = math.radians(ref_lat_deg), math.radians(ref_lon_deg)
    cos_d_lon = math.cos(lon - lon0)
    arg = math.sin(lat0) * math.sin(lat) + math.cos(lat0) * math.cos(lat) * cos_d_lon
    arg = min(max(arg, -1.0), 1.0)
    c = math.acos(arg)
    k = c / math.sin(c) if abs(c) > 1e-12 else 1.0
    north = k * (math.cos(lat0) * math.sin(lat) - math.sin(lat0) * math.cos(lat) * cos_d_lon)
    east = k * math.cos(lat) * math.sin(lon - lon0)
    return north * _EARTH_RADIUS_M, east * _EARTH_RADIUS_M


def _parse_plan(text: str, source: str) -> Mission:
    try:
        doc = parse_json(text)
    except InputFileError as e:
        raise MissionError(f"mission {source}: {e}") from None
    if not isinstance(doc, dict) or doc.get("fileType") != "Plan":
        raise MissionError(f"mission {source}: not a QGroundControl plan (fileType != 'Plan')")
    mission = doc.get("mission")
    if not isinstance(mission, dict):
        raise MissionError(f"mission {source}: missing 'mission' object")
    home = mission.get("plannedHomePosition")
    if not (isinstance(home, list) and len(home) == 3):
        raise MissionError(f"mission {source}: mission.plannedHomePosition: expected "
                           "[lat_deg, lon_deg, alt_m]")
    home_lat_lon_alt = _lat_lon_alt(home, f"mission {source}: mission.plannedHomePosition")
    speed = mission.get("hoverSpeed", 0.0)
    speed = _number(speed, source, "mission.hoverSpeed") if speed is not None else 0.0
    items = mission.get("items")
    if not isinstance(items, list):
        raise MissionError(f"mission {source}: mission.items: expected a list")
    waypoints: list[Waypoint] = []
    yaw_deg = 0.0
    for i, item in enumerate(items):
        where = f"mission {source}: mission.items[{i}]"
        if not isinstance(item, dict) or item.get("type") != "SimpleItem":
            kind = item.get("type") if isinstance(item, dict) else type(item).__name__
            raise MissionError(f"{where}: only simple items are supported, got {kind!r}")
        if item.get("command") == _MAV_CMD_NAV_LAND:
            if i + 1 < len(items):   # they would be dropped without a word
                raise MissionError(f"mission {source}: mission.items[{i + 1}:]: items after "
                                   f"NAV_LAND (items[{i}]) are never flown; remove them")
            break   # the companion lands by itself after the last waypoint
        waypoint = _plan_waypoint(item, where, home_lat_lon_alt, yaw_deg,
                                  speed if waypoints else 0.0)
        yaw_deg = waypoint.yaw_deg
        waypoints.append(waypoint)
    if not waypoints:
        raise MissionError(f"mission {source}: no waypoint items")
    name = Path(source).stem
    return _validated(Mission(name=name, waypoints=tuple(waypoints), source=source))


def _plan_waypoint(item: dict, where: str, home: tuple[float, float, float],
                   yaw_deg: float, speed_mps: float) -> Waypoint:
    """A NAV_WAYPOINT or NAV_TAKEOFF item as a waypoint, NED m from `home` (lat_deg, lon_deg,
    alt_m AMSL); a null yaw keeps `yaw_deg`, the previous heading."""
    home_lat, home_lon, home_alt = home
    command, frame, params = item.get("command"), item.get("frame"), item.get("params")
    if command not in (_MAV_CMD_NAV_WAYPOINT, _MAV_CMD_NAV_TAKEOFF):
        raise MissionError(f"{where}: command {command} is not supported (only "
                           "MAV_CMD_NAV_WAYPOINT 16, NAV_TAKEOFF 22 and NAV_LAND 21)")
    if not isinstance(params, list) or len(params) != 7:
        raise MissionError(f"{where}.params: expected 7 values")
    hold_s, _, _, yaw, lat, lon, alt = params
    if command == _MAV_CMD_NAV_TAKEOFF:
        hold_s = 0.0   # NAV_TAKEOFF's param1 is a pitch, not a hold time
    if alt is None:
        raise MissionError(f"{where}.params[6]: altitude missing")
    alt = _plan_number(alt, f"{where}.params[6]")
    hold_s = 0.0 if hold_s is None else _plan_number(hold_s, f"{where}.params[0]")
    if yaw is not None:
        yaw = _plan_number(yaw, f"{where}.params[3]")
    if frame in (_MAV_FRAME_GLOBAL_RELATIVE_ALT, _MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
        down = -float(alt)
    elif frame in (_MAV_FRAME_GLOBAL, _MAV_FRAME_GLOBAL_INT):
        down = -(float(alt) - home_alt)
    else:
        raise MissionError(f"{where}.frame: {frame} is not supported (use relative "
                           "altitude 3 or AMSL 0)")
    if command == _MAV_CMD_NAV_TAKEOFF and not (isinstance(lat, (int, float))
                                                and isinstance(lon, (int, float))
                                                and (lat != 0 or lon != 0)):
        lat, lon = home_lat, home_lon
    if lat is None or lon is None:
        raise MissionError(f"{where}.params[4:6]: latitude/longitude missing")
    lat, lon, _ = _lat_lon_alt([lat, lon, 0.0], f"{where}.params[4:6]")
    north, east = ned_from_global(lat, lon, home_lat, home_lon)
    if yaw is not None:
        yaw_deg = yaw
    return Waypoint(pos_ned_m=(north, east, down), yaw_deg=yaw_deg, hold_s=hold_s,
                    speed_mps=speed_mps)


def _plan_number(value: object, where: str) -> float:
    """A finite number from a plan; MissionError otherwise (never silently 0)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise MissionError(f"{where}: expected a finite number, got {value!r}")
    return float(value)


def _lat_lon_alt(values: list, where: str) -> tuple[float, float, float]:
    """(lat deg, lon deg, alt m), finite and in range; MissionError otherwise."""
    lat, lon, alt = (_plan_number(v, where) for v in values)
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
        raise MissionError(f"{where}: latitude {lat:g} / longitude {lon:g} out of range")
    if abs(alt) > 100_000.0:
        raise MissionError(f"{where}: altitude {alt:g} m is not an altitude")
    return lat, lon, alt


# --- reference trajectory -------------------------------------------------------------------

@dataclass(frozen=True)
class ReferenceSample:
    x_ref: np.ndarray
    """(6,) reference state (pos_ned_m, vel_ned_mps)."""
    yaw_rad: float
    waypoint_index: int
    """Index of the waypoint the reference is heading to or holding at."""


TIME_RESOLUTION_S = 1e-9
"""Resolution of mission time (s)."""


def _on_time_grid(t_s: float) -> float:
    return round(t_s / TIME_RESOLUTION_S) * TIME_RESOLUTION_S


class MissionReference:
    """The mission's reference as a pure function of mission time t_s (0 = at the start
    waypoint), with positions offset by `origin_ned_m` (the takeoff point in the vehicle's local
    frame)."""

    def __init__(self, mission: Mission, origin_ned_m: np.ndarray | tuple[float, float, float]):
        self.mission = mission
        self.origin_ned_m = np.asarray(origin_ned_m, dtype=float)
        # Per segment (one per waypoint, same index): start, arrival and end times (s), from and
        # to positions
        t_start, t_arrive, t_end, a, b = [], [], [], [], []
        t = 0.0
        prev = np.asarray(mission.start.pos_ned_m, dtype=float)
        for wp in mission.waypoints:
            to = np.asarray(wp.pos_ned_m, dtype=float)
            transit = float(np.linalg.norm(to - prev)) / wp.speed_mps if wp.speed_mps > 0.0 else 0.0
            t_start.append(t)
            t_arrive.append(_on_time_grid(t + transit))
            t_end.append(_on_time_grid(t + transit + wp.hold_s))
            a.append(prev)
            b.append(to)
            t, prev = t_end[-1], to
        self._t_start, self._t_arrive, self._t_end = map(np.array, (t_start, t_arrive, t_end))
        self._from, self._to = np.array(a), np.array(b)
        self.duration_s = t

    def _segment(self, t_s: np.ndarray) -> np.ndarray:
        """Index of the segment each (grid-rounded) time falls in; the last one past the end."""
        return np.minimum(np.searchsorted(self._t_end, t_s, side="right"), len(self._t_end) - 1)

    def states(self, t_s: np.ndarray) -> np.ndarray:
        """(len, 6) reference states at mission times ``t_s`` (s, clamped to [0, duration])."""
        t = np.maximum(np.round(np.asarray(t_s, dtype=float) / TIME_RESOLUTION_S), 0.0) \
            * TIME_RESOLUTION_S
        i = self._segment(t)
        t0, t1, a, b = self._t_start[i], self._t_arrive[i], self._from[i], self._to[i]
        moving = ((t < t1) & (t1 > t0))[:, None]
        transit = np.where(t1 > t0, t1 - t0, 1.0)[:, None]
        frac = np.clip((t - t0)[:, None] / transit, 0.0, 1.0)
        pos = np.where(moving, a + frac * (b - a), b) + self.origin_ned_m
        vel = np.where(moving, (b - a) / transit, 0.0)
        return np.hstack([pos, vel])

    def sample(self, t_s: float) -> ReferenceSample:
        """Reference at mission time `t_s` (clamped to [0, duration]).

        Times are compared at `TIME_RESOLUTION_S`: a reference sampled on a tick grid changes
        at a segment boundary on the same tick whatever the rounding of the sum k * ts_s."""
        x_ref = self.states(np.array([t_s]))[0]
        i = int(self._segment(np.array([_on_time_grid(t_s)]))[0])
        return ReferenceSample(x_ref, math.radians(self.mission.waypoints[i].yaw_deg), i)

    def finished(self, t_s: float) -> bool:
        """True once mission time ``t_s`` has reached the end (compared as :meth:`sample` does)."""
        return _on_time_grid(t_s) >= self.duration_s

    def horizon(self, t_s: float, ts_s: float, steps: int) -> np.ndarray:
        """(steps, 6) reference preview: row 0 the reference at ``t_s``, row k the reference
        averaged over the k-th stage, ``t_s + k ts_s ± ts_s / 2`` (see :func:`stage_means`)."""
        return stage_means(self.states, t_s, ts_s, steps)


STAGE_SAMPLES = 4
"""Samples per stage for :func:`stage_means` (the midpoints of its quarters)."""


def stage_means(states: Callable[[np.ndarray], np.ndarray], t_s: float, ts_s: float,
                steps: int) -> np.ndarray:
    """(steps, 6) rows: ``states(t_s)``, then for k >= 1 the mean of ``states`` over the stage
    ``t_s + k ts_s ± ts_s / 2`` (exact for a piecewise-linear reference away from its kinks).

    Point samples alias when the control period is shorter than the stage: a step in the
    reference falls on a row on one control period and between two rows on the next, and the
    MPC's first move alternated with it (7.6°, 0.9°, 10.9°, 6.5°, ... at 20 Hz with 0.1 s stages,
    while OSQP took 45 instead of 25 iterations; docs/control.md). Averaged, the step moves
    through the rows a quarter stage at a time."""
    offsets = (np.arange(STAGE_SAMPLES) + 0.5) / STAGE_SAMPLES - 0.5
    times = t_s + ts_s * (np.arange(1, steps)[:, None] + offsets[None, :])
    now = states(np.array([t_s]))
    means = states(times.ravel()).reshape(steps - 1, STAGE_SAMPLES, now.shape[1]).mean(axis=1)
    return np.vstack([now, means])


def ramp_reference(from_ned_m: np.ndarray, to_ned_m: np.ndarray, speed_mps: float,
                   t_s: float) -> np.ndarray:
    """(6,) reference moving from `from_ned_m` to `to_ned_m` at `speed_mps`, at time t_s after
    it set off (clamped at the target). Used for the climb to the start and the descent."""
    a, b = np.asarray(from_ned_m, float), np.asarray(to_ned_m, float)
    dist = float(np.linalg.norm(b - a))
    if dist < 1e-9 or speed_mps <= 0.0:
        return np.concatenate([b, np.zeros(3)])
    travel = dist / speed_mps
    if t_s >= travel:
        return np.concatenate([b, np.zeros(3)])
    t = max(t_s, 0.0)
    direction = (b - a) / dist
    return np.concatenate([a + direction * speed_mps * t, direction * speed_mps])
