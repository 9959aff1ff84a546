"""Geofence zones of a mission: polygons and circles, inclusion or exclusion, in the local frame.

A point is inside the fence when it is inside every inclusion zone and outside every exclusion
zone, as PX4's navigator checks it (`Geofence::isInsidePolygonOrCircle`); an empty fence admits
everything. Positions are horizontal (north, east) in metres, relative to the same point as the
mission's waypoints.

Beyond PX4 (which checks the waypoints only) a *leg* between two waypoints is checked too: a
straight segment can cut through an exclusion zone whose corners all lie outside it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

Point = tuple[float, float]
"""(north_m, east_m)."""


@dataclass(frozen=True)
class Polygon:
    vertices: tuple[Point, ...]
    """At least 3, in order (either direction), m."""
    inclusion: bool

    def contains(self, p: Point) -> bool:
        """Even-odd rule (PNPOLY), as PX4's `Geofence::insidePolygon`."""
        n, e = p
        inside = False
        verts = self.vertices
        for (n1, e1), (n2, e2) in zip(verts, verts[1:] + verts[:1]):
            if (e1 > e) != (e2 > e) and n < (n2 - n1) * (e - e1) / (e2 - e1) + n1:
                inside = not inside
        return inside

    def crosses(self, a: Point, b: Point) -> bool:
        """True if segment a-b crosses one of the polygon's edges."""
        verts = self.vertices
        return any(_segments_cross(a, b, c, d) for c, d in zip(verts, verts[1:] + verts[:1]))


@dataclass(frozen=True)
class Circle:
    center: Point
    radius_m: float
    inclusion: bool

    def contains(self, p: Point) -> bool:
        return math.dist(p, self.center) <= self.radius_m

    def distance_to_segment(self, a: Point, b: Point) -> float:
        """Distance from the centre to the nearest point of segment a-b, m."""
        (an, ae), (bn, be), (cn, ce) = a, b, self.center
        dn, de = bn - an, be - ae
        length2 = dn * dn + de * de
        s = 0.0 if length2 == 0.0 else min(max(((cn - an) * dn + (ce - ae) * de) / length2, 0.0),
                                           1.0)
        return math.hypot(an + s * dn - cn, ae + s * de - ce)


Zone = Polygon | Circle


@dataclass(frozen=True)
class Fence:
    zones: tuple[Zone, ...] = ()

    def contains(self, p: Point) -> bool:
        """Inside every inclusion zone and outside every exclusion zone."""
        return all(z.contains(p) == z.inclusion for z in self.zones)

    def leg_breach(self, a: Point, b: Point) -> str | None:
        """Why the straight leg a-b leaves the fence, or None if it stays inside."""
        for i, zone in enumerate(self.zones):
            kind = ("inclusion " if zone.inclusion else "exclusion ") + type(zone).__name__.lower()
            if zone.contains(a) != zone.inclusion or zone.contains(b) != zone.inclusion:
                return f"outside {kind} {i}" if zone.inclusion else f"inside {kind} {i}"
            if isinstance(zone, Polygon) and zone.crosses(a, b):
                return f"crosses the edge of {kind} {i}"
            if isinstance(zone, Circle) and not zone.inclusion \
                    and zone.distance_to_segment(a, b) <= zone.radius_m:
                return f"passes through {kind} {i}"
        return None

    def shifted(self, d_north_m: float, d_east_m: float) -> "Fence":
        """The same zones with every point moved by (d_north_m, d_east_m)."""
        def move(p: Point) -> Point:
            return p[0] + d_north_m, p[1] + d_east_m
        zones: list[Zone] = []
        for z in self.zones:
            if isinstance(z, Polygon):
                zones.append(Polygon(tuple(move(v) for v in z.vertices), z.inclusion))
            else:
                zones.append(Circle(move(z.center), z.radius_m, z.inclusion))
        return Fence(tuple(zones))


def _orientation(p: Point, q: Point, r: Point) -> float:
    return (q[0] - p[0]) * (r[1] - p[1]) - (q[1] - p[1]) * (r[0] - p[0])


def _segments_cross(a: Point, b: Point, c: Point, d: Point) -> bool:
    """Proper or touching intersection of segments a-b and c-d."""
    o1, o2 = _orientation(a, b, c), _orientation(a, b, d)
    o3, o4 = _orientation(c, d, a), _orientation(c, d, b)
    if (o1 > 0) != (o2 > 0) and (o3 > 0) != (o4 > 0) and o1 * o2 < 0 and o3 * o4 < 0:
        return True

    def on_segment(p: Point, q: Point, r: Point) -> bool:
        return (min(p[0], q[0]) <= r[0] <= max(p[0], q[0])
                and min(p[1], q[1]) <= r[1] <= max(p[1], q[1]))
    return any(o == 0 and on_segment(p, q, r) for o, p, q, r in
               ((o1, a, b, c), (o2, a, b, d), (o3, c, d, a), (o4, c, d, b)))
