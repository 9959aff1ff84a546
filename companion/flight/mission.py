"""Missions: waypoints with hold times and yaw, and the reference trajectory they define.

A mission is a list of waypoints in the local NED frame, metres, relative to the point where the
vehicle took off (its position when armed). The first waypoint is the mission *start*: the
vehicle climbs straight up to the start's height and then flies to it under the controller,
as PX4 takes off, before the mission clock starts. From then on the reference is a pure
function of mission time (`MissionReference`), so the controller can be fed the reference over
its whole horizon (reference preview) and two flights of one mission can be compared sample by
sample. A waypoint with an acceptance radius is a gate: mission time waits at the reference's
arrival there until the vehicle is within the radius (`StageMachine`), and its hold starts then,
as PX4 counts a waypoint's time inside from its arrival.

Between waypoints the reference either *steps* (the paper's experiment: `speed_mps` absent or 0)
or moves along the straight line at `speed_mps`; it then stays at the waypoint for `hold_s`.

Sources: our TOML format (see `companion/missions/*.toml`; time-based unless a waypoint gives
`acceptance_m`) or a QGroundControl `.plan` file (`qgc_plan.py`: waypoints, loiter-time, takeoff,
speed changes, land and RTL, with PX4's acceptance radii, and the plan's geofence and rally
points; `anchor_plan` places it relative to the takeoff point).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from importlib import resources
from pathlib import Path
from typing import Callable, Protocol, Sequence

import numpy as np

from companion.control.user_files import InputFileError, parse_json, parse_toml, read_text
from companion.flight.fence import Fence
from companion.flight.qgc_plan import (DO_CHANGE_SPEED, NAV_LAND, NAV_LOITER_TIME,
                                       NAV_RETURN_TO_LAUNCH, NAV_TAKEOFF, Plan, PlanError,
                                       PlanItem, ned_from_global, parse_plan)

__all__ = ["Mission", "MissionError", "MissionReference", "Waypoint", "load_mission",
           "ned_from_global"]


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
    acceptance_m: float = math.inf
    """Reached once the vehicle is this close horizontally (and within PX4_ALT_ACCEPTANCE_M
    vertically), m; inf: by time alone (the reference's arrival)."""
    kind: str = "waypoint"
    """What the plan item was: waypoint, takeoff, loiter, land (fly there to land) or rtl."""
    amsl: bool = False
    """Its altitude was given AMSL in a plan (re-referenced by `anchor_plan`)."""
    at_takeoff: bool = False
    """Horizontally at the takeoff point, wherever that is (a plan's NAV_TAKEOFF without
    latitude/longitude): not moved by `anchor_plan`."""
    item_index: int | None = None
    """The index of the plan item it came from (messages name the item)."""


@dataclass(frozen=True)
class Mission:
    name: str
    waypoints: tuple[Waypoint, ...]
    """Non-empty; waypoints[0] is the mission start."""
    source: str
    """Where it was loaded from (file name or bundled name), for logs."""
    fence: Fence = Fence()
    """The plan's geofence, horizontal, m relative to the takeoff point (empty: none)."""
    planned_home: tuple[float, float, float] | None = None
    """A plan's plannedHomePosition (lat deg, lon deg, alt m AMSL); None for TOML missions."""
    rally_ned_m: tuple[tuple[float, float, float], ...] = ()
    """A plan's rally points, NED m relative to the takeoff point."""
    transit_speed_mps: float = 0.0
    """Speed of the flight from the top of the climb to the start, m/s (0: the takeoff
    speed)."""
    notes: tuple[str, ...] = ()
    """What the loader wants the user to know (speed changes, ...)."""

    @property
    def start(self) -> Waypoint:
        return self.waypoints[0]

    def label(self, i: int) -> str:
        """How messages name waypoint ``i``: its plan item, or its index."""
        k = self.waypoints[i].item_index
        return f"waypoints[{i}]" if k is None else f"mission.items[{k}] ({self.waypoints[i].kind})"


_BUNDLED = ("paper", "paper-settled", "square", "hover")


def bundled_missions() -> list[str]:
    """Names of the missions shipped in `companion/missions/`."""
    return list(_BUNDLED)


def load_mission(path: str | Path) -> Mission:
    """Load a mission from a `.toml` or QGroundControl `.plan` file, or a bundled name
    (`paper`, `paper-settled`, `square`, `hover`). Raises `MissionError` naming the file and the problem."""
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
_WAYPOINT_KEYS = {"pos_ned_m", "yaw_deg", "hold_s", "speed_mps", "acceptance_m"}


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
            acceptance_m=_number(item.get("acceptance_m", math.inf), source,
                                 f"{where}.acceptance_m", allow_inf=True),
        ))
    return _validated(Mission(name=name, waypoints=tuple(waypoints), source=source))


def _number(value: object, source: str, field: str, allow_inf: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise MissionError(f"mission {source}: {field}: expected a number, got {value!r}")
    if allow_inf and value == math.inf:
        return math.inf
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
        if not (wp.acceptance_m == math.inf or 0.05 <= wp.acceptance_m <= 200.0):
            raise MissionError(f"{where}.acceptance_m: must be within 0.05..200 m (PX4's "
                               f"NAV_ACC_RAD range), got {wp.acceptance_m:g}")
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

PX4_CRUISE_SPEED_MPS = 5.0
"""MPC_XY_CRUISE: a plan's speed when it gives no hoverSpeed, m/s."""
PX4_ACCEPTANCE_M = 10.0
"""NAV_ACC_RAD: a waypoint's acceptance radius when its item gives none, m."""
PX4_ALT_ACCEPTANCE_M = 0.8
"""NAV_MC_ALT_RAD: vertical acceptance of a waypoint, m."""


def _parse_plan(text: str, source: str) -> Mission:
    try:
        plan = parse_plan(parse_json(text))
        return _validated(_plan_mission(plan, source))
    except (InputFileError, PlanError) as e:
        raise MissionError(f"mission {source}: {e}") from None


def _plan_mission(plan: Plan, source: str) -> Mission:
    """The waypoints PX4 would fly for the plan's items, NED m from the planned home."""
    cruise = plan.hover_speed_mps or PX4_CRUISE_SPEED_MPS
    speed, yaw = cruise, 0.0
    waypoints: list[Waypoint] = []
    notes: list[str] = []
    last_item: PlanItem | None = None
    for item in plan.items:
        where = f"mission.items[{item.index}]"
        if last_item is not None:
            raise PlanError(f"{where}: items after {last_item.name} (items[{last_item.index}]) "
                            "are never flown; remove them")
        if item.command == DO_CHANGE_SPEED:
            speed = item.speed_mps or cruise
            notes.append(f"{where}: DO_CHANGE_SPEED: {speed:g} m/s from here on")
            continue
        if item.command == NAV_TAKEOFF and waypoints:
            raise PlanError(f"{where}: NAV_TAKEOFF must come before any waypoint")
        if item.command != NAV_TAKEOFF and not waypoints:
            if item.north_east_m is None or item.command in (NAV_LAND, NAV_RETURN_TO_LAUNCH):
                raise PlanError(f"{where}: {item.name} as the first item: the plan needs a "
                                "takeoff or a waypoint first")
        yaw = item.yaw_deg if item.yaw_deg is not None else yaw
        here = waypoints[-1].pos_ned_m if waypoints else (0.0, 0.0, 0.0)
        if item.command == NAV_RETURN_TO_LAUNCH:
            last_item = item
            north, east = nearest_return_point(plan.rally_m, here)
            waypoints.append(Waypoint((north, east, here[2]), yaw, 0.0, speed,
                                      acceptance_m=PX4_ACCEPTANCE_M, kind="rtl",
                                      item_index=item.index))
            continue
        if item.command == NAV_LAND:
            last_item = item
            north, east = item.north_east_m or here[:2]
            if math.dist((north, east), here[:2]) > 0.1:   # fly there first, then land
                waypoints.append(Waypoint((north, east, here[2]), yaw, 0.0, speed,
                                          acceptance_m=PX4_ACCEPTANCE_M, kind="land",
                                          item_index=item.index))
            continue
        north, east = item.north_east_m or (here[:2] if waypoints else (0.0, 0.0))
        assert item.height_m is not None
        kind = "takeoff" if item.command == NAV_TAKEOFF else (
            "loiter" if item.command == NAV_LOITER_TIME else "waypoint")
        waypoints.append(Waypoint(
            (north, east, -item.height_m), yaw, item.hold_s, speed if waypoints else 0.0,
            acceptance_m=item.acceptance_m or PX4_ACCEPTANCE_M, kind=kind, amsl=item.amsl,
            at_takeoff=not waypoints and item.north_east_m is None, item_index=item.index))
    if not waypoints:
        raise PlanError("no waypoint items")
    mission = Mission(name=Path(source).stem, waypoints=tuple(waypoints), source=source,
                      fence=plan.fence, planned_home=plan.home, notes=tuple(notes),
                      transit_speed_mps=cruise,
                      rally_ned_m=plan.rally_m)
    breach = fence_breach(mission)
    if breach is not None:
        raise PlanError(breach)
    return mission


def nearest_return_point(rally_ned_m: Sequence[tuple[float, float, float]],
                         here: Sequence[float]) -> tuple[float, float]:
    """PX4's RTL destination (RTL_TYPE 0): home (0, 0: where the vehicle took off) or the rally
    point nearest to ``here``, north/east m."""
    candidates = [(0.0, 0.0)] + [(n, e) for n, e, _ in rally_ned_m]
    return min(candidates, key=lambda p: math.dist(p, tuple(here[:2])))


def flight_path(mission: Mission) -> list[tuple[float, float, float]]:
    """The corners of the path flown, NED m from the takeoff point: takeoff, straight up to the
    start's height, the start, every waypoint."""
    start = mission.start.pos_ned_m
    return [(0.0, 0.0, 0.0), (0.0, 0.0, start[2])] + [wp.pos_ned_m for wp in mission.waypoints]


def fence_breach(mission: Mission) -> str | None:
    """Where the mission leaves its own geofence (the plan's polygons and circles), or None:
    every leg of :func:`flight_path` and every rally point is checked."""
    if not mission.fence.zones:
        return None
    path = flight_path(mission)
    for i, (a, b) in enumerate(zip(path, path[1:])):
        why = mission.fence.leg_breach(a[:2], b[:2])
        if why is not None:
            what = ("the climb" if i == 0 else "the move to the start" if i == 1
                    else f"the leg to {mission.label(i - 1)}")
            return (f"geofence: {what} ({b[0]:.1f}, {b[1]:.1f}) m {why} of the plan's fence "
                    "(PX4 refuses such a mission at upload)")
    for k, (n, e, _) in enumerate(mission.rally_ned_m):
        if not mission.fence.contains((n, e)):
            return f"geofence: rally point {k} ({n:.1f}, {e:.1f}) m is outside the plan's fence"
    return None


def box_breach(mission: Mission, box: "BoxLike") -> str | None:
    """Where the mission's path leaves the configured geofence box (relative to the takeoff
    point), or None. The box is convex: its corners suffice."""
    for i, point in enumerate(flight_path(mission)):
        if not box.contains(point):
            what = "the top of the climb" if i == 1 else mission.label(i - 2) if i > 1 \
                else "the takeoff point"
            n, e, d = point
            return (f"mission {mission.source}: {what} at NED ({n:.1f}, {e:.1f}, {d:.1f}) m "
                    "is outside the configured geofence box ([geofence] in the config); "
                    "refusing the mission before arming")
    return None


class BoxLike(Protocol):
    def contains(self, rel_ned_m: Sequence[float]) -> bool: ...


HOME_WARN_M = 5.0
"""The vehicle this far from a plan's plannedHomePosition: fly the plan where it was planned,
with a warning, m."""
HOME_REFUSE_M = 50.0
"""... this far: refuse it unless re-anchored (``--reanchor``), m."""


@dataclass(frozen=True)
class Anchoring:
    mission: Mission
    """Waypoints and fence relative to the takeoff point."""
    offset_m: float
    """Horizontal distance from the planned home to the takeoff point, m."""
    warning: str | None


def anchor_plan(mission: Mission, takeoff_lat_deg: float, takeoff_lon_deg: float,
                takeoff_amsl_m: float, *, reanchor: bool = False) -> Anchoring:
    """A plan's mission moved to the takeoff point, so it flies where it was planned: the
    waypoints (planned relative to plannedHomePosition) shifted by the takeoff point's offset,
    AMSL altitudes re-referenced to the takeoff altitude. With ``reanchor``, the plan is flown
    relative to the takeoff point instead (the planned home taken as where the vehicle is).
    MissionError if the vehicle is farther than HOME_REFUSE_M from the planned home and
    ``reanchor`` is off. A mission that is not a plan is returned as it is."""
    home = mission.planned_home
    if home is None:
        return Anchoring(mission, 0.0, None)
    north, east = ned_from_global(takeoff_lat_deg, takeoff_lon_deg, home[0], home[1])
    offset = math.hypot(north, east)
    if reanchor:
        note = (f"plan re-anchored: flown relative to the takeoff point, {offset:.1f} m from "
                "its plannedHomePosition") if offset > HOME_WARN_M else None
        return Anchoring(mission, offset, note)
    if offset > HOME_REFUSE_M:
        raise MissionError(
            f"mission {mission.source}: the vehicle is {offset:.0f} m from the plan's "
            f"plannedHomePosition (more than {HOME_REFUSE_M:g} m): its waypoints would be flown "
            "from here; fly it with --reanchor to fly the plan relative to the takeoff point")
    d_alt = takeoff_amsl_m - home[2]
    rally = tuple((n - north, e - east, d) for n, e, d in mission.rally_ned_m)
    moved: list[Waypoint] = []
    for wp in mission.waypoints:
        n, e, d = wp.pos_ned_m
        if not wp.at_takeoff:
            n, e = n - north, e - east
        if wp.kind == "rtl":    # home is where the vehicle took off: nearest again from here
            n, e = nearest_return_point(rally, moved[-1].pos_ned_m)
        moved.append(replace(wp, pos_ned_m=(n, e, d + (d_alt if wp.amsl else 0.0))))
    anchored = replace(mission, waypoints=tuple(moved),
                       fence=mission.fence.shifted(-north, -east), rally_ned_m=rally)
    warning = (f"the vehicle is {offset:.1f} m from the plan's plannedHomePosition: flying the "
               "plan where it was planned") if offset > HOME_WARN_M else None
    return Anchoring(_validated(anchored), offset, warning)


def clamp_speeds(mission: Mission, max_speed_mps: float) -> tuple[Mission, list[str]]:
    """The mission with every leg's speed at most ``max_speed_mps`` (the controller's limit),
    and a warning per leg that was faster."""
    warnings = []
    waypoints = []
    for i, wp in enumerate(mission.waypoints):
        if wp.speed_mps > max_speed_mps:
            warnings.append(f"{mission.label(i)}: speed {wp.speed_mps:g} m/s clamped to the "
                            f"vehicle's {max_speed_mps:g} m/s")
            wp = replace(wp, speed_mps=max_speed_mps)
        waypoints.append(wp)
    transit = min(mission.transit_speed_mps, max_speed_mps)
    return replace(mission, waypoints=tuple(waypoints), transit_speed_mps=transit), warnings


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

    def gates(self) -> list[tuple[float, int]]:
        """(mission time the reference arrives, waypoint index) of every waypoint reached by
        arrival (a finite acceptance radius), in time order."""
        return [(float(self._t_arrive[i]), i) for i, wp in enumerate(self.mission.waypoints)
                if math.isfinite(wp.acceptance_m)]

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


def path_reference(points: Sequence[np.ndarray], speeds_mps: Sequence[float],
                   t_s: float) -> np.ndarray:
    """(6,) reference along the polyline ``points`` (NED, m), leg k flown at ``speeds_mps[k]``,
    at time t_s after it set off (clamped at the end)."""
    for k, speed in enumerate(speeds_mps):
        a, b = np.asarray(points[k], float), np.asarray(points[k + 1], float)
        leg_s = float(np.linalg.norm(b - a)) / speed if speed > 0.0 else 0.0
        if t_s < leg_s or k == len(speeds_mps) - 1:
            return ramp_reference(a, b, speed, t_s)
        t_s -= leg_s
    return np.concatenate([np.asarray(points[-1], float), np.zeros(3)])


def path_duration_s(points: Sequence[np.ndarray], speeds_mps: Sequence[float]) -> float:
    """Time :func:`path_reference` takes to reach the end, s."""
    return sum(float(np.linalg.norm(np.asarray(b, float) - np.asarray(a, float))) / v
               for a, b, v in zip(points, points[1:], speeds_mps) if v > 0.0)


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
