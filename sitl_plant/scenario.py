"""Scenarios: named compositions of wind models, from TOML.

A scenario file has ``name``, ``description`` and any number of ``[[wind]]`` tables, each with a
``model`` (``constant``, ``square-gust``, ``gaussian``, ``dryden``). The signal models say how they
act through the unit of their vector field: ``force_ned_n`` (a force on the centre of mass, N) or
``velocity_ned_mps`` (an air velocity acting through drag, m/s); Gaussian uses ``sigma_force_ned_n``
/ ``sigma_velocity_ned_mps`` (and optional ``mean_*``). Dryden takes ``acts_as``
(``"velocity"`` by default, or ``"force"``). Times are scenario time: seconds since the scenario
was applied to the plant. Bundled scenarios live in ``sitl_plant/scenarios/``; see
docs/wind-scenarios.md for what each one means. ``wind_scale`` (``sitl-plant --wind-scale K``)
multiplies every magnitude of a loaded scenario's wind by K (``wind_scale.py``); the wind built
from SIM_WIND_* parameters (:func:`wind_from_params`) is not scaled.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, Mapping

from sitl_plant.config import (ConfigError, check_finite, check_non_negative, dataclass_from_table,
                               from_toml)
from sitl_plant.dryden import DrydenTurbulence
from sitl_plant.wind import (ActsAs, ConstantWind, GaussianWind, SquareGust, WindComponent,
                             wind_from_direction)
from sitl_plant.wind_scale import check_wind_scale, scale_document

__all__ = ["Scenario", "ScenarioError", "list_scenarios", "load_scenario", "scenario_from_dict",
           "wind_from_params"]

ScenarioError = ConfigError


@dataclass(frozen=True)
class Scenario:
    """What the world does to the vehicle: a tuple of wind components (empty = calm)."""

    name: str
    description: str = ""
    wind: tuple[WindComponent, ...] = ()

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ConfigError(f"name: must be a non-empty string, got {self.name!r}")
        if not isinstance(self.description, str):
            raise ConfigError(f"description: must be a string, got {self.description!r}")
        object.__setattr__(self, "wind", tuple(self.wind))
        for i, c in enumerate(self.wind):
            if not isinstance(c, WindComponent):
                raise ConfigError(f"wind[{i}]: must be a WindComponent, got {c!r}")


CALM = Scenario("calm", "No wind.")

# For each signal model: the unit-suffixed vector keys, and how the vector acts.
_VECTOR_KEYS = {
    "force_ned_n": ("value_ned", "force"),
    "velocity_ned_mps": ("value_ned", "velocity"),
}
_GAUSSIAN_KEYS = {
    "sigma_force_ned_n": ("sigma_ned", "force"),
    "sigma_velocity_ned_mps": ("sigma_ned", "velocity"),
    "mean_force_ned_n": ("mean_ned", "force"),
    "mean_velocity_ned_mps": ("mean_ned", "velocity"),
}
_SIGNAL_MODELS: dict[str, tuple[type, dict[str, tuple[str, str]], set[str]]] = {
    "constant": (ConstantWind, _VECTOR_KEYS, set()),
    "square-gust": (SquareGust, _VECTOR_KEYS, {"start_s", "end_s"}),
    "gaussian": (GaussianWind, _GAUSSIAN_KEYS, {"correlation_time_s", "sample_period_s"}),
}


def _component_from_table(table: Mapping[str, Any], where: str) -> WindComponent:
    if not isinstance(table, Mapping):
        raise ConfigError(f"{where}: must be a table")
    model = table.get("model")
    if model == "dryden":
        rest = {k: v for k, v in table.items() if k not in ("model", "acts_as")}
        acts_as = table.get("acts_as", "velocity")
        try:
            return WindComponent(dataclass_from_table(DrydenTurbulence, rest, f"{where}."),
                                 acts_as)
        except ConfigError as exc:
            msg = str(exc)
            raise ConfigError(msg if msg.startswith(where) else f"{where}.{msg}") from None
    if model not in _SIGNAL_MODELS:
        known = ", ".join(sorted([*_SIGNAL_MODELS, "dryden"]))
        raise ConfigError(f"{where}.model: unknown wind model {model!r} (known: {known})")
    cls, vector_keys, scalar_keys = _SIGNAL_MODELS[model]
    kwargs: dict[str, Any] = {}
    acts_as: str | None = None
    for key, value in table.items():
        if key == "model":
            continue
        if key in vector_keys:
            field, mode = vector_keys[key]
            if acts_as is not None and mode != acts_as:
                raise ConfigError(f"{where}.{key}: mixes force (N) and velocity (m/s) fields")
            acts_as = mode
            kwargs[field] = tuple(value) if isinstance(value, list) else value
        elif key in scalar_keys:
            kwargs[key] = value
        else:
            known = ", ".join(sorted([*vector_keys, *scalar_keys, "model"]))
            raise ConfigError(f"{where}.{key}: unknown field for model {model!r} (known: {known})")
    if acts_as is None:
        raise ConfigError(f"{where}: give the vector as one of {', '.join(sorted(vector_keys))}")
    missing = [f.name for f in dataclasses.fields(cls)
               if f.default is dataclasses.MISSING and f.name not in kwargs and f.name != "value_ned"]
    if missing:
        raise ConfigError(f"{where}: missing field(s) {', '.join(missing)} for model {model!r}")
    try:
        return WindComponent(cls(**kwargs), acts_as)
    except ConfigError as exc:
        raise ConfigError(f"{where}.{exc}") from None


def scenario_from_dict(table: Mapping[str, Any], default_name: str = "custom", *,
                       wind_scale: float = 1.0) -> Scenario:
    """Scenario from a parsed TOML document, its wind times ``wind_scale`` (1: as written);
    raises ConfigError naming the bad field. The document is checked as written first, so a
    bad field is named in the scenario's own terms; then scaled (``wind_scale.scale_document``,
    which refuses a field it does not know) and built again."""
    scale = check_wind_scale(wind_scale, "wind scale")
    scenario = _scenario_from_table(table, default_name)
    if scale == 1.0:
        return scenario
    return _scenario_from_table(scale_document({"name": default_name, **table}, scale),
                                default_name)


def _scenario_from_table(table: Mapping[str, Any], default_name: str) -> Scenario:
    unknown = set(table) - {"name", "description", "wind"}
    if unknown:
        raise ConfigError(f"{sorted(unknown)[0]}: unknown field (known: description, name, wind)")
    wind = table.get("wind", [])
    if not isinstance(wind, list):
        raise ConfigError("wind: must be an array of tables ([[wind]])")
    components = tuple(_component_from_table(t, f"wind[{i}]") for i, t in enumerate(wind))
    return Scenario(name=table.get("name", default_name),
                    description=table.get("description", ""), wind=components)


def _bundled_dir():
    return resources.files("sitl_plant").joinpath("scenarios")


def list_scenarios() -> list[str]:
    """Names of the bundled scenarios, sorted."""
    return sorted(p.name[:-5] for p in _bundled_dir().iterdir() if p.name.endswith(".toml"))


def load_scenario(name_or_path: str, *, wind_scale: float = 1.0) -> Scenario:
    """A bundled scenario by name (``paper-gust``) or a TOML file by path, its wind times
    ``wind_scale`` (``sitl-plant --wind-scale``; 1: as written)."""
    check_wind_scale(wind_scale, "wind scale")
    bundled = _bundled_dir().joinpath(f"{name_or_path}.toml")
    if "/" not in name_or_path and not name_or_path.endswith(".toml") and bundled.is_file():
        text, where, default_name = bundled.read_text(), f"{name_or_path}.toml", name_or_path
    else:
        path = Path(name_or_path)
        if not path.is_file():
            raise ConfigError(f"scenario {name_or_path!r}: neither a bundled scenario "
                              f"({', '.join(list_scenarios())}) nor a file")
        text, where, default_name = path.read_text(), path.name, path.stem
    return from_toml(text, where, lambda table: scenario_from_dict(table, default_name,
                                                                   wind_scale=wind_scale))


def wind_from_params(speed_mps: float = 0.0, direction_deg: float = 0.0,
                     turbulence_mps: float = 0.0, *, gust_mps: float = 0.0,
                     gust_start_s: float = 0.0, gust_end_s: float = 0.0,
                     acts_as: ActsAs = "velocity") -> Scenario:
    """A scenario from ArduPilot-style simulator parameters (what the server builds on PARAM_SET
    of SIM_WIND_*; apply it with ``Plant.set_scenario``).

    Parameters
    ----------
    speed_mps
        SIM_WIND_SPD: steady wind speed, m/s (no altitude profile, as ArduPilot's default).
    direction_deg
        SIM_WIND_DIR: direction the wind comes FROM, degrees clockwise from north (ArduPilot).
    turbulence_mps
        SIM_WIND_TURB: turbulence standard deviation of the horizontal components, m/s. Realised
        as MIL-F-8785C Dryden turbulence (mean wind excluded, forming filters run at the steady
        speed) with σ_u = σ_v = ``turbulence_mps`` and σ_w from the MIL ratio at the current height.
    gust_mps, gust_start_s, gust_end_s
        Optional square gust of ``gust_mps`` (m/s, or N when ``acts_as="force"``) from the same
        direction, added between ``gust_start_s`` and ``gust_end_s`` (scenario time, s).
    acts_as
        ``"velocity"``: the steady wind, gust and turbulence are air velocities acting through
        drag. ``"force"``: the steady wind and gust are forces (``speed_mps`` read as newtons),
        turbulence becomes the drag force on a vehicle at rest.

    Returns a scenario named ``"params"`` with no wind when every amplitude is zero (calm).
    Raises ConfigError naming the parameter on bad values.
    """
    check_non_negative("SIM_WIND_SPD", speed_mps)
    check_finite("SIM_WIND_DIR", direction_deg)
    check_non_negative("SIM_WIND_TURB", turbulence_mps)
    check_non_negative("gust_mps", gust_mps)
    components: list[WindComponent] = []
    if speed_mps > 0:
        components.append(WindComponent(
            ConstantWind(wind_from_direction(speed_mps, direction_deg)), acts_as))
    if gust_mps > 0:
        components.append(WindComponent(
            SquareGust(gust_start_s, gust_end_s, wind_from_direction(gust_mps, direction_deg)),
            acts_as))
    if turbulence_mps > 0:
        components.append(WindComponent(DrydenTurbulence(
            wind_speed_20ft_mps=speed_mps, direction_from_deg=direction_deg,
            include_mean_wind=False, sigma_horizontal_mps=turbulence_mps), acts_as))
    description = (f"SIM_WIND_SPD={speed_mps:g} SIM_WIND_DIR={direction_deg:g} "
                   f"SIM_WIND_TURB={turbulence_mps:g} gust={gust_mps:g}@{gust_start_s:g}-"
                   f"{gust_end_s:g}s acts_as={acts_as}")
    return Scenario(name="params", description=description, wind=tuple(components))
