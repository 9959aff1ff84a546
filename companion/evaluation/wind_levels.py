"""Wind levels: a plant scenario with its wind scaled by a factor, as a scenario TOML file.

A campaign's *wind level* k multiplies every magnitude of a scenario's wind and nothing else:

- ``constant`` and ``square-gust``: the force (N) or air velocity (m/s) vector;
- ``gaussian``: the standard deviations and means;
- ``dryden``: W20 (the wind speed at 20 ft, m/s) and ``sigma_horizontal_mps`` if given. In
  MIL-F-8785C's low-altitude model the mean wind and every turbulence intensity are proportional
  to W20, so level k is the same turbulence model at k times the wind (its forming filters see
  the new mean airspeed, as the standard has it).

Times, directions, correlation times and filter settings are left as they are. A wind table
with a field this module does not know is refused (a new magnitude must not be left unscaled
without anyone noticing). The plant reads the written file with ``--scenario FILE`` and checks
it as it checks any scenario file.

The companion does not import the plant: a bundled scenario is read as the TOML file it is
(found beside the ``sitl_plant`` package without importing it), in its documented format
(docs/wind-scenarios.md).
"""

from __future__ import annotations

import importlib.util
import math
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

__all__ = ["ScalingError", "SCALED_FIELDS", "KEPT_FIELDS", "MAX_LEVEL", "scale_scenario", "scenario_toml", "scenario_path",
           "bundled_scenario_path", "scenario_document", "write_scaled_scenario"]

SCALED_FIELDS = frozenset({
    "force_ned_n", "velocity_ned_mps", "sigma_force_ned_n", "sigma_velocity_ned_mps",
    "mean_force_ned_n", "mean_velocity_ned_mps", "wind_speed_20ft_mps", "sigma_horizontal_mps"})
"""Wind-table fields multiplied by the level (vectors element-wise)."""
KEPT_FIELDS = frozenset({
    "model", "acts_as", "start_s", "end_s", "correlation_time_s", "sample_period_s",
    "direction_from_deg", "include_mean_wind", "airspeed_min_mps", "height_step_m"})
"""Wind-table fields a level leaves as they are."""
MAX_LEVEL = 10.0
"""Largest wind level accepted: ten times a scenario's wind is past every bundled case."""


class ScalingError(ValueError):
    """A scenario that cannot be scaled (an unknown field, a bad level); names the field."""


def _scaled(value: Any, level: float, where: str) -> Any:
    if isinstance(value, bool) or not isinstance(value, (int, float, list)):
        raise ScalingError(f"{where}: expected a number or a list of numbers, got {value!r}")
    if isinstance(value, list):
        return [_scaled(v, level, where) for v in value]
    return float(value) * level


def scale_scenario(doc: Mapping[str, Any], level: float) -> dict[str, Any]:
    """A scenario document (parsed TOML: name, description, [[wind]]) with its wind times
    ``level``; the name gets ``-x<level>``. Raises :class:`ScalingError` naming the field."""
    if not (isinstance(level, (int, float)) and math.isfinite(level) and 0.0 <= level <= MAX_LEVEL):
        raise ScalingError(f"wind level {level!r}: must be a number in [0, {MAX_LEVEL:g}]")
    unknown = set(doc) - {"name", "description", "wind"}
    if unknown:
        raise ScalingError(f"{sorted(unknown)[0]}: unknown scenario field")
    winds = doc.get("wind", [])
    if not isinstance(winds, list):
        raise ScalingError("wind: must be an array of tables ([[wind]])")
    out_winds = []
    for i, table in enumerate(winds):
        if not isinstance(table, Mapping):
            raise ScalingError(f"wind[{i}]: must be a table")
        new: dict[str, Any] = {}
        for key, value in table.items():
            if key in SCALED_FIELDS:
                new[key] = _scaled(value, float(level), f"wind[{i}].{key}")
            elif key in KEPT_FIELDS:
                new[key] = value
            else:
                raise ScalingError(f"wind[{i}].{key}: a field the wind level does not know how "
                                   f"to scale (scaled: {', '.join(sorted(SCALED_FIELDS))})")
        out_winds.append(new)
    name = str(doc.get("name", "custom"))
    description = str(doc.get("description", "")).strip()
    return {"name": f"{name}-x{level:g}",
            "description": f"{description} Wind scaled by {level:g} (companion campaign).".strip(),
            "wind": out_winds}


def _toml_value(value: Any, where: str) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ScalingError(f"{where}: {value!r} is not finite")
        return repr(value)
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") + '"'
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v, where) for v in value) + "]"
    raise ScalingError(f"{where}: cannot write {type(value).__name__} to TOML")


def scenario_toml(doc: Mapping[str, Any]) -> str:
    """A scenario document as TOML text (top-level keys, then one ``[[wind]]`` per table)."""
    lines = [f"{k} = {_toml_value(v, k)}" for k, v in doc.items() if k != "wind"]
    for i, table in enumerate(doc.get("wind", [])):
        lines += ["", "[[wind]]"]
        lines += [f"{k} = {_toml_value(v, f'wind[{i}].{k}')}" for k, v in table.items()]
    return "\n".join(lines) + "\n"


def bundled_scenario_path(name: str) -> Path | None:
    """The plant's bundled scenario file ``name`` (sitl_plant/scenarios/<name>.toml), found
    without importing the plant; None if there is none."""
    if not name or "/" in name or "\\" in name or name.endswith(".toml"):
        return None
    spec = importlib.util.find_spec("sitl_plant")
    if spec is None or not spec.submodule_search_locations:
        return None
    for root in spec.submodule_search_locations:
        path = Path(root) / "scenarios" / f"{name}.toml"
        if path.is_file():
            return path
    return None


def scenario_path(name_or_path: str) -> Path:
    """The file of a bundled scenario name or of a scenario TOML path; ScalingError if none."""
    path = bundled_scenario_path(name_or_path) or Path(name_or_path)
    if not path.is_file():
        raise ScalingError(f"scenario {name_or_path!r}: neither a bundled plant scenario nor "
                           f"a file")
    return path


def scenario_document(name_or_path: str) -> dict[str, Any]:
    """The parsed TOML of a bundled scenario (by name) or of a scenario file."""
    path = scenario_path(name_or_path)
    try:
        return tomllib.loads(path.read_text())
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ScalingError(f"scenario {path.name}: {exc}") from None


def write_scaled_scenario(name_or_path: str, level: float, path: str | Path) -> Path:
    """Write the scenario ``name_or_path`` scaled by ``level`` to ``path``; returns it."""
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(scenario_toml(scale_scenario(scenario_document(name_or_path), level)))
    return out
