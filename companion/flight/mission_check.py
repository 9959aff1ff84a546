"""A mission made ready for one vehicle and config, before arming: its speeds clamped to what
the controller can follow, the configured geofence box checked, and a plan placed where the
vehicle took off (`mission.anchor_plan`). MissionError names what is wrong; warnings go into the
mission's ``notes``, which the flight reports as events."""

from __future__ import annotations

from dataclasses import replace

from companion.flight.config import AppConfig
from companion.flight.mission import (Mission, MissionError, anchor_plan, box_breach,
                                      clamp_speeds, fence_breach)

SPEED_MARGIN = 0.8
"""A leg's speed is at most this share of the controller's velocity bound
(``tuning.vel_abs_max_mps``): the rest is left for rejecting wind and errors."""


def max_mission_speed_mps(config: AppConfig) -> float:
    return SPEED_MARGIN * config.tuning.vel_abs_max_mps


def prepare_mission(mission: Mission, config: AppConfig) -> Mission:
    """The mission with its speeds clamped (a warning per leg) and checked against the
    config's geofence box; MissionError on a breach. Run by the CLI before connecting (a clear
    error, rc 2) and again by the flight's preflight for any caller (idempotent)."""
    mission, warnings = clamp_speeds(mission, max_mission_speed_mps(config))
    breach = box_breach(mission, config.geofence)
    if breach is not None:
        raise MissionError(breach)
    return replace(mission, notes=mission.notes + tuple(warnings))


def place_mission(mission: Mission, config: AppConfig, takeoff_lat_deg: float,
                  takeoff_lon_deg: float, takeoff_amsl_m: float, *,
                  reanchor: bool = False) -> Mission:
    """At preflight, with the vehicle's position known: a plan moved to the takeoff point
    (see `anchor_plan`) and checked again against the box and its own fence (the climb now
    starts where the vehicle stands); MissionError if the vehicle is too far from the planned
    home or the moved mission leaves either."""
    anchored = anchor_plan(mission, takeoff_lat_deg, takeoff_lon_deg, takeoff_amsl_m,
                           reanchor=reanchor)
    placed = anchored.mission
    breach = box_breach(placed, config.geofence) or fence_breach(placed)
    if breach is not None:
        raise MissionError(f"{breach} (after placing the plan at the takeoff point, "
                           f"{anchored.offset_m:.1f} m from its plannedHomePosition)")
    if anchored.warning is not None:
        placed = replace(placed, notes=placed.notes + (anchored.warning,))
    return placed
