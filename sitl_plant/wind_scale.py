"""Wind scale: a scenario document with every magnitude of its wind multiplied by K.

``sitl-plant --wind-scale K`` scales the wind of every scenario the plant loads — the
``--scenario`` one and any bundled scenario switched in later by SIM_WIND_SCEN — and nothing
else:

- ``constant`` and ``square-gust``: the force (N) or air velocity (m/s) vector;
- ``gaussian``: the standard deviations and the means;
- ``dryden``: W20 (the wind speed at 20 ft, m/s) and ``sigma_horizontal_mps`` if given. In
  MIL-F-8785C's low-altitude model the mean wind and every turbulence intensity are proportional
  to W20, so scale K is the same turbulence model at K times the wind (its forming filters see
  the new mean airspeed, as the standard has it).

Times, directions, correlation times and filter settings are kept. A wind table with a field
this module does not know is refused (a new magnitude must never be left unscaled without
anyone noticing). Winds set through SIM_WIND_* parameters are values, not scenarios: they are
not scaled.

Pure: a parsed TOML document in, a new one out (``scenario.load_scenario`` parses the result as
it parses any scenario file).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from sitl_plant.config import ConfigError

__all__ = ["WindScaleError", "SCALED_FIELDS", "KEPT_FIELDS", "MAX_WIND_SCALE",
           "check_wind_scale", "scale_document"]

SCALED_FIELDS = frozenset({
    "force_ned_n", "velocity_ned_mps", "sigma_force_ned_n", "sigma_velocity_ned_mps",
    "mean_force_ned_n", "mean_velocity_ned_mps", "wind_speed_20ft_mps", "sigma_horizontal_mps"})
"""Wind-table fields multiplied by the scale (vectors element-wise)."""
KEPT_FIELDS = frozenset({
    "model", "acts_as", "start_s", "end_s", "correlation_time_s", "sample_period_s",
    "direction_from_deg", "include_mean_wind", "airspeed_min_mps", "height_step_m"})
"""Wind-table fields the scale leaves as they are."""
MAX_WIND_SCALE = 10.0
"""Largest scale accepted: ten times a scenario's wind is past every bundled case."""


class WindScaleError(ConfigError):
    """A scale out of range, or a scenario that cannot be scaled; names the field."""


def check_wind_scale(scale: Any, where: str = "--wind-scale") -> float:
    """``scale`` as a float if it is a finite number in [0, MAX_WIND_SCALE], else
    WindScaleError."""
    if isinstance(scale, bool) or not isinstance(scale, (int, float)) \
            or not math.isfinite(scale) or not 0.0 <= scale <= MAX_WIND_SCALE:
        raise WindScaleError(f"{where}: must be a finite number within 0..{MAX_WIND_SCALE:g}, "
                             f"got {scale!r}")
    return float(scale)


def _scaled(value: Any, scale: float, where: str) -> Any:
    if isinstance(value, bool) or not isinstance(value, (int, float, list)):
        raise WindScaleError(f"{where}: expected a number or a list of numbers, got {value!r}")
    if isinstance(value, list):
        return [_scaled(v, scale, where) for v in value]
    return float(value) * scale


def scale_document(doc: Mapping[str, Any], scale: float) -> dict[str, Any]:
    """A scenario document (parsed TOML: name, description, [[wind]]) with its wind times
    ``scale``; the name gets ``-x<scale>`` and the description says so. Raises
    :class:`WindScaleError` naming the field it does not know or the bad scale."""
    scale = check_wind_scale(scale)
    unknown = set(doc) - {"name", "description", "wind"}
    if unknown:
        raise WindScaleError(f"{sorted(unknown)[0]}: unknown scenario field")
    winds = doc.get("wind", [])
    if not isinstance(winds, list):
        raise WindScaleError("wind: must be an array of tables ([[wind]])")
    out_winds = []
    for i, table in enumerate(winds):
        if not isinstance(table, Mapping):
            raise WindScaleError(f"wind[{i}]: must be a table")
        new: dict[str, Any] = {}
        for key, value in table.items():
            if key in SCALED_FIELDS:
                new[key] = _scaled(value, scale, f"wind[{i}].{key}")
            elif key in KEPT_FIELDS:
                new[key] = value
            else:
                raise WindScaleError(f"wind[{i}].{key}: a field --wind-scale does not know how "
                                     f"to scale (scaled: {', '.join(sorted(SCALED_FIELDS))})")
        out_winds.append(new)
    out: dict[str, Any] = {"wind": out_winds}
    if "name" in doc:
        out["name"] = f"{doc['name']}-x{scale:g}"
    description = str(doc.get("description", "")).strip()
    out["description"] = f"{description} Wind scaled by {scale:g} (--wind-scale).".strip()
    return out
