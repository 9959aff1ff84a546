"""What a QGroundControl `.plan` file says, in the local frame of its planned home.

Parsed here: the mission items PX4 flies for a multicopter that the companion can fly too, the
geofence (polygons and circles, inclusion and exclusion) and the rally points. Positions become
NED metres relative to the plan's `plannedHomePosition` by PX4's own projection; every number is
checked (finite, in range), and an item the companion cannot fly as PX4 would is refused by its
index. `mission.py` turns the items into waypoints.

Items (MAV_CMD, params as QGC writes them):

    NAV_WAYPOINT 16      hold s, acceptance radius m, -, yaw deg, lat, lon, alt
    NAV_LOITER_TIME 19   hold s, -, -, -, lat, lon, alt   (lat/lon 0: where the vehicle is)
    NAV_RETURN_TO_LAUNCH 20
    NAV_LAND 21          -, -, -, yaw, lat, lon, -        (lat/lon 0: where the vehicle is)
    NAV_TAKEOFF 22       pitch, -, -, yaw, lat, lon, alt  (lat/lon 0: above home)
    DO_CHANGE_SPEED 178  speed type, speed m/s (<= 0: back to the plan's speed), throttle
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from companion.flight.fence import Circle, Fence, Polygon

NAV_WAYPOINT = 16
NAV_LOITER_TIME = 19
NAV_RETURN_TO_LAUNCH = 20
NAV_LAND = 21
NAV_TAKEOFF = 22
DO_CHANGE_SPEED = 178

COMMAND_NAMES = {
    16: "NAV_WAYPOINT", 17: "NAV_LOITER_UNLIM", 18: "NAV_LOITER_TURNS", 19: "NAV_LOITER_TIME",
    20: "NAV_RETURN_TO_LAUNCH", 21: "NAV_LAND", 22: "NAV_TAKEOFF", 31: "NAV_LOITER_TO_ALT",
    84: "NAV_VTOL_TAKEOFF", 85: "NAV_VTOL_LAND", 93: "NAV_DELAY", 112: "CONDITION_DELAY",
    177: "DO_JUMP", 178: "DO_CHANGE_SPEED", 179: "DO_SET_HOME", 183: "DO_SET_SERVO",
    195: "DO_SET_ROI_LOCATION", 197: "DO_SET_ROI_NONE", 201: "DO_SET_ROI",
    203: "DO_DIGICAM_CONTROL", 205: "DO_MOUNT_CONTROL", 206: "DO_SET_CAM_TRIGG_DIST",
    2000: "IMAGE_START_CAPTURE", 2500: "VIDEO_START_CAPTURE", 3000: "DO_VTOL_TRANSITION",
}
SUPPORTED = (NAV_WAYPOINT, NAV_LOITER_TIME, NAV_RETURN_TO_LAUNCH, NAV_LAND, NAV_TAKEOFF,
             DO_CHANGE_SPEED)

FRAME_GLOBAL = 0                   # altitude AMSL
FRAME_MISSION = 2                  # no position (DO_ items)
FRAME_GLOBAL_RELATIVE_ALT = 3      # altitude above home
FRAME_GLOBAL_INT = 5
FRAME_GLOBAL_RELATIVE_ALT_INT = 6
EARTH_RADIUS_M = 6371000.0         # PX4's CONSTANTS_RADIUS_OF_EARTH
MAX_ALTITUDE_M = 100_000.0


class PlanError(ValueError):
    """A `.plan` that cannot be flown as written; the message names the item or section."""


@dataclass(frozen=True)
class PlanItem:
    index: int
    """Index in the plan's mission.items."""
    command: int
    north_east_m: tuple[float, float] | None
    """Horizontal position relative to the planned home, m; None: where the vehicle is."""
    height_m: float | None
    """Height above the planned home, m (an AMSL altitude less the home's); None: not given."""
    hold_s: float = 0.0
    yaw_deg: float | None = None
    acceptance_m: float | None = None
    """The item's own acceptance radius, m; None: PX4's default."""
    speed_mps: float | None = None
    """DO_CHANGE_SPEED: the new speed, m/s; None: back to the plan's speed."""
    amsl: bool = False
    """The altitude was given AMSL (frame 0/5), not relative to home."""

    @property
    def name(self) -> str:
        return COMMAND_NAMES.get(self.command, f"command {self.command}")


@dataclass(frozen=True)
class Plan:
    home: tuple[float, float, float]
    """plannedHomePosition: lat deg, lon deg, alt m AMSL."""
    hover_speed_mps: float | None
    items: tuple[PlanItem, ...]
    fence: Fence
    rally_m: tuple[tuple[float, float, float], ...]
    """Rally points, NED m relative to the planned home."""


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
    return north * EARTH_RADIUS_M, east * EARTH_RADIUS_M


def parse_plan(doc: object) -> Plan:
    """The plan in a parsed `.plan` JSON document; PlanError naming what is wrong."""
    if not isinstance(doc, dict) or doc.get("fileType") != "Plan":
        raise PlanError("not a QGroundControl plan (fileType != 'Plan')")
    mission = doc.get("mission")
    if not isinstance(mission, dict):
        raise PlanError("missing 'mission' object")
    home = mission.get("plannedHomePosition")
    if not (isinstance(home, list) and len(home) == 3):
        raise PlanError("mission.plannedHomePosition: expected [lat_deg, lon_deg, alt_m]")
    home_lla = lat_lon_alt(home, "mission.plannedHomePosition")
    speed = mission.get("hoverSpeed")
    if speed is not None:
        speed = number(speed, "mission.hoverSpeed")
        if speed <= 0.0:
            raise PlanError(f"mission.hoverSpeed: must be > 0 m/s, got {speed:g}")
    items = mission.get("items")
    if not isinstance(items, list):
        raise PlanError("mission.items: expected a list")
    return Plan(home=home_lla, hover_speed_mps=speed,
                items=tuple(_item(item, i, home_lla) for i, item in enumerate(items)),
                fence=_fence(doc.get("geoFence"), home_lla),
                rally_m=_rally(doc.get("rallyPoints"), home_lla))


def _item(item: object, i: int, home: tuple[float, float, float]) -> PlanItem:
    where = f"mission.items[{i}]"
    if not isinstance(item, dict):
        raise PlanError(f"{where}: expected an object, got {type(item).__name__}")
    if item.get("type") != "SimpleItem":
        kind = item.get("complexItemType") or item.get("type")
        raise PlanError(f"{where}: {kind!r} items are not supported (only simple items: "
                        "survey and corridor patterns must be converted to waypoints in QGC)")
    command = item.get("command")
    if isinstance(command, bool) or not isinstance(command, int):
        raise PlanError(f"{where}.command: expected a MAV_CMD number, got {command!r}")
    if command not in SUPPORTED:
        name = COMMAND_NAMES.get(command, "unknown")
        supported = ", ".join(f"{COMMAND_NAMES[c]} {c}" for c in SUPPORTED)
        raise PlanError(f"{where}: command {command} ({name}) is not supported; the companion "
                        f"flies {supported}")
    if item.get("autoContinue") is False:
        raise PlanError(f"{where}: autoContinue false (wait for a ground station) is not "
                        "supported")
    params = item.get("params")
    if not isinstance(params, list) or len(params) != 7:
        raise PlanError(f"{where}.params: expected 7 values")
    if command == DO_CHANGE_SPEED:
        speed = params[1]
        speed = number(speed, f"{where}.params[1]") if speed is not None else -1.0
        if speed > 50.0:
            raise PlanError(f"{where}.params[1]: {speed:g} m/s is not a multicopter's speed")
        return PlanItem(i, command, None, None, speed_mps=speed if speed > 0.0 else None)
    if command == NAV_RETURN_TO_LAUNCH:
        return PlanItem(i, command, None, None)
    hold, radius, _, yaw, lat, lon, alt = params
    if command == NAV_LOITER_TIME:
        yaw = None      # its param4 is a cross-track setting, not a heading
    yaw = None if yaw is None else number(yaw, f"{where}.params[3]")
    hold_s = 0.0
    if command in (NAV_WAYPOINT, NAV_LOITER_TIME) and hold is not None:
        hold_s = number(hold, f"{where}.params[0]")
        if hold_s < 0.0:
            raise PlanError(f"{where}.params[0]: hold time must be >= 0 s, got {hold_s:g}")
    acceptance = None
    if command == NAV_WAYPOINT and radius is not None:
        radius = number(radius, f"{where}.params[1]")
        if radius < 0.0:
            raise PlanError(f"{where}.params[1]: acceptance radius must be >= 0 m")
        acceptance = radius if radius > 0.0 else None
    north_east = _position(lat, lon, where, home)
    if command == NAV_WAYPOINT and north_east is None:
        raise PlanError(f"{where}.params[4:6]: a waypoint needs a latitude and longitude")
    frame = item.get("frame")
    height = None if command == NAV_LAND else _height(frame, alt, where, home)
    return PlanItem(i, command, north_east, height, hold_s=hold_s, yaw_deg=yaw,
                    acceptance_m=acceptance, amsl=frame in (FRAME_GLOBAL, FRAME_GLOBAL_INT))


def _position(lat: object, lon: object, where: str,
              home: tuple[float, float, float]) -> tuple[float, float] | None:
    """North/east from the home of an item's lat/lon; None when both are 0 or missing (PX4:
    the vehicle's own position)."""
    if (lat is None or lat == 0) and (lon is None or lon == 0):
        return None
    if lat is None or lon is None:
        raise PlanError(f"{where}.params[4:6]: latitude/longitude: only one given")
    lat_deg, lon_deg, _ = lat_lon_alt([lat, lon, 0.0], f"{where}.params[4:6]")
    return ned_from_global(lat_deg, lon_deg, home[0], home[1])


def _height(frame: object, alt: object, where: str, home: tuple[float, float, float]) -> float:
    if alt is None:
        raise PlanError(f"{where}.params[6]: altitude missing")
    alt = number(alt, f"{where}.params[6]")
    if abs(alt) > MAX_ALTITUDE_M:
        raise PlanError(f"{where}.params[6]: {alt:g} m is not an altitude")
    if frame in (FRAME_GLOBAL_RELATIVE_ALT, FRAME_GLOBAL_RELATIVE_ALT_INT):
        return alt
    if frame in (FRAME_GLOBAL, FRAME_GLOBAL_INT):
        return alt - home[2]
    raise PlanError(f"{where}.frame: {frame} is not supported (relative altitude 3 or AMSL 0; "
                    "terrain frames need terrain data the companion does not have)")


def _fence(section: object, home: tuple[float, float, float]) -> Fence:
    if section is None:
        return Fence()
    if not isinstance(section, dict):
        raise PlanError("geoFence: expected an object")
    zones: list[Polygon | Circle] = []
    polygons, circles = section.get("polygons", []), section.get("circles", [])
    if not isinstance(polygons, list) or not isinstance(circles, list):
        raise PlanError("geoFence: polygons and circles must be lists")
    for i, poly in enumerate(polygons):
        where = f"geoFence.polygons[{i}]"
        if not isinstance(poly, dict) or not isinstance(poly.get("polygon"), list):
            raise PlanError(f"{where}: expected {{'polygon': [[lat, lon], ...], 'inclusion': "
                            "bool}")
        vertices = []
        for k, vertex in enumerate(poly["polygon"]):
            if not (isinstance(vertex, list) and len(vertex) == 2):
                raise PlanError(f"{where}.polygon[{k}]: expected [lat, lon]")
            lat, lon, _ = lat_lon_alt([*vertex, 0.0], f"{where}.polygon[{k}]")
            vertices.append(ned_from_global(lat, lon, home[0], home[1]))
        if len(vertices) < 3:
            raise PlanError(f"{where}: a polygon needs at least 3 vertices, got {len(vertices)}")
        zones.append(Polygon(tuple(vertices), _inclusion(poly, where)))
    for i, circ in enumerate(circles):
        where = f"geoFence.circles[{i}]"
        body = circ.get("circle") if isinstance(circ, dict) else None
        if not (isinstance(body, dict) and isinstance(body.get("center"), list)
                and len(body["center"]) == 2):
            raise PlanError(f"{where}: expected {{'circle': {{'center': [lat, lon], 'radius': m}},"
                            " 'inclusion': bool}")
        lat, lon, _ = lat_lon_alt([*body["center"], 0.0], f"{where}.circle.center")
        radius = number(body.get("radius"), f"{where}.circle.radius")
        if radius <= 0.0:
            raise PlanError(f"{where}.circle.radius: must be > 0 m, got {radius:g}")
        zones.append(Circle(ned_from_global(lat, lon, home[0], home[1]), radius,
                            _inclusion(circ, where)))
    return Fence(tuple(zones))


def _inclusion(zone: dict, where: str) -> bool:
    inclusion = zone.get("inclusion", True)
    if not isinstance(inclusion, bool):
        raise PlanError(f"{where}.inclusion: expected true or false, got {inclusion!r}")
    return inclusion


def _rally(section: object, home: tuple[float, float, float]
           ) -> tuple[tuple[float, float, float], ...]:
    if section is None:
        return ()
    points = section.get("points") if isinstance(section, dict) else None
    if not isinstance(points, list):
        raise PlanError("rallyPoints.points: expected a list of [lat, lon, alt]")
    out = []
    for i, point in enumerate(points):
        if not (isinstance(point, list) and len(point) == 3):
            raise PlanError(f"rallyPoints.points[{i}]: expected [lat, lon, alt]")
        lat, lon, alt = lat_lon_alt(point, f"rallyPoints.points[{i}]")
        north, east = ned_from_global(lat, lon, home[0], home[1])
        out.append((north, east, -alt))   # QGC writes rally altitudes relative to home
    return tuple(out)


def number(value: object, where: str) -> float:
    """A finite number from a plan; PlanError otherwise (never silently 0)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise PlanError(f"{where}: expected a finite number, got {value!r}")
    return float(value)


def lat_lon_alt(values: list, where: str) -> tuple[float, float, float]:
    """(lat deg, lon deg, alt m), finite and in range; PlanError otherwise."""
    lat, lon, alt = (number(v, where) for v in values)
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
        raise PlanError(f"{where}: latitude {lat:g} / longitude {lon:g} out of range")
    if abs(alt) > MAX_ALTITUDE_M:
        raise PlanError(f"{where}: altitude {alt:g} m is not an altitude")
    return lat, lon, alt
