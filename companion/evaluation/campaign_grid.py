"""A campaign's grid: controllers × cases × wind levels × airframes × seeds, and its flights.

Pure: the grid file's parsed TOML (or CLI lists) in, a :class:`Grid` and a list of
:class:`~companion.evaluation.cases.FlightSpec` out, every name checked against what exists
(controllers, cases, airframes) with :class:`GridError` naming the one that does not. What needs
I/O to check (a parameter the plant does not have, a mission or scenario file) is checked by the
campaign command before any flight (companion.evaluation.campaign).

Grid file (docs/campaigns.md; an example: companion/campaigns/example.toml)::

    [grid]
    controllers = ["mpc-offset-free", "pid"]
    cases = ["breeze-hover", "dryden-moderate-hover"]    # companion evaluate's cases, or [cases.*]
    wind_levels = [0.5, 1.0, 1.5]                        # the plant's --wind-scale; default [1]
    airframes = ["default", "slow-attitude"]             # default: "default" and every [airframes.*]
    seeds = 10                                           # 0..9; or [3, 5, 8]; or {first = 100, count = 10}

    [run]
    lockstep = true                                      # the default: same flight at any load
    # speed_factor = 2.0                                 # default 0 in lockstep (full speed), else 2
    retries = 1

    [airframes.slow-attitude]                            # plant parameters over the case's own
    params = { MC_ROLL_P = 2.0, MC_PITCH_P = 2.0 }
    vehicle = "my-vehicle.toml"                          # optional sitl-plant vehicle file

    [cases.square-dryden]                                # a case of this grid's own
    scenario = "dryden-moderate"                         # plant scenario name or file
    mission = "square"                                   # bundled mission, "hover-20" or a file
    profile = "default"                                  # tuning profile or file

Relative file names are relative to the grid file.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from companion.evaluation.cases import CASES, CONTROLLERS, Case, FlightSpec, flies
from companion.flight.mission import bundled_missions

__all__ = ["GridError", "Airframe", "DEFAULT_AIRFRAME", "Grid", "grid_from_document",
           "with_overrides", "plan_campaign", "flight_identity", "flight_key", "file_refs",
           "parse_seeds", "MAX_SEEDS", "MAX_LEVEL", "DEFAULT_SPEED_FACTOR",
           "LOCKSTEP_SPEED_FACTOR"]

DEFAULT_AIRFRAME = "default"
"""The airframe that changes nothing: the case's own vehicle (the bundled quadx, with the paper
cases' raised roll/pitch gains on the paper cases)."""
MAX_LEVEL = 10.0
"""Largest wind level: the bound of the plant's ``--wind-scale`` (0..10, sitl_plant's
wind_scale.MAX_WIND_SCALE; the campaign's pre-flight check starts the plant with every level, so
a plant with another bound says so before any flight)."""
DEFAULT_SPEED_FACTOR = 2.0
"""Plant speed factor without lockstep (docs/evaluation.md: 2 is faithful on a 2-core machine)."""
LOCKSTEP_SPEED_FACTOR = 0.0
"""Plant speed factor in lockstep unless the grid says otherwise: as fast as the CPU allows."""
MAX_SEEDS = 100_000
MAX_FLIGHTS = 1_000_000
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$")
_PARAM = re.compile(r"^[A-Z][A-Z0-9_]{0,15}$")
_TOP = {"grid", "run", "airframes", "cases"}
_GRID_KEYS = {"controllers", "cases", "wind_levels", "airframes", "seeds"}
_RUN_KEYS = {"speed_factor", "retries", "lockstep"}
_AIRFRAME_KEYS = {"description", "params", "vehicle"}
_CASE_KEYS = {"description", "scenario", "mission", "profile"}
_BUNDLED_MISSIONS = (*bundled_missions(), "hover-20")


class GridError(ValueError):
    """A grid that cannot be flown; the message names the entry and where it is."""


@dataclass(frozen=True)
class Airframe:
    """A vehicle variant: plant parameters (PX4 names: SIH_* airframe, MC_*/IMU_* inner loop,
    any other plant parameter) and optionally a sitl-plant vehicle file, applied after the case's
    own parameters."""

    name: str
    params: tuple[tuple[str, float], ...] = ()
    vehicle: str = ""
    """Absolute path of a sitl-plant vehicle TOML ("" = the bundled quadx)."""
    description: str = ""

    @property
    def plant_args(self) -> tuple[str, ...]:
        """``--vehicle FILE`` and ``--param NAME=VALUE`` for the plant."""
        args: list[str] = ["--vehicle", self.vehicle] if self.vehicle else []
        for name, value in self.params:
            args += ["--param", f"{name}={value:.12g}"]
        return tuple(args)


@dataclass(frozen=True)
class Grid:
    """What a campaign flies: the product of its lists, at its run settings."""

    controllers: tuple[str, ...]
    cases: tuple[str, ...]
    wind_levels: tuple[float, ...] = (1.0,)
    airframes: tuple[str, ...] = (DEFAULT_AIRFRAME,)
    seeds: tuple[int, ...] = (0,)
    speed_factor: float | None = None
    """Plant speed factor; None = the default: 0 in lockstep (as fast as the CPU allows), else
    DEFAULT_SPEED_FACTOR (docs/evaluation.md: 2 is faithful on a 2-core machine). In lockstep
    a factor K > 0 only caps the speed at K times real time."""
    retries: int = 1
    """Fly a flight that did not land, or whose timing was lost (a lockstep timeout; without
    lockstep a starved control loop), again up to this many times."""
    lockstep: bool = True
    """The plant waits for the companion's steps: the same flight at any machine load."""
    airframe_defs: Mapping[str, Airframe] = field(default_factory=dict)
    case_defs: Mapping[str, Case] = field(default_factory=dict)
    """The grid's own cases (beyond companion evaluate's CASES)."""

    @property
    def size(self) -> int:
        """Flights of the full product (before skipping same-flight preview variants)."""
        return (len(self.controllers) * len(self.cases) * len(self.wind_levels)
                * len(self.airframes) * len(self.seeds))

    @property
    def plant_speed_factor(self) -> float:
        """The speed factor the plants run at (the default resolved)."""
        if self.speed_factor is not None:
            return float(self.speed_factor)
        return LOCKSTEP_SPEED_FACTOR if self.lockstep else DEFAULT_SPEED_FACTOR

    def case(self, name: str) -> Case:
        return self.case_defs[name] if name in self.case_defs else CASES[name]

    def airframe(self, name: str) -> Airframe:
        return self.airframe_defs.get(name) or Airframe(DEFAULT_AIRFRAME, description=
                                                        "the case's own vehicle")


def _names(value: Any, where: str) -> tuple[str, ...]:
    if isinstance(value, str):
        value = [v.strip() for v in value.split(",") if v.strip()]
    if not isinstance(value, list) or not value or not all(isinstance(v, str) for v in value):
        raise GridError(f"{where}: expected a non-empty list of names, got {value!r}")
    return tuple(dict.fromkeys(value))


def _levels(value: Any, where: str) -> tuple[float, ...]:
    if not isinstance(value, list) or not value:
        raise GridError(f"{where}: expected a non-empty list of numbers, got {value!r}")
    out = []
    for v in value:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
                or not 0.0 <= v <= MAX_LEVEL:
            raise GridError(f"{where}: wind level {v!r} is not a number in [0, {MAX_LEVEL:g}]")
        out.append(float(v))
    return tuple(dict.fromkeys(out))


def parse_seeds(value: Any, where: str = "seeds") -> tuple[int, ...]:
    """``10`` (seeds 0..9), ``[3, 5]`` or ``{first = 100, count = 10}``."""
    def check(v: Any) -> int:
        if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v < 2 ** 31:
            raise GridError(f"{where}: seed {v!r} is not an integer in [0, 2^31)")
        return v
    if isinstance(value, bool):
        raise GridError(f"{where}: expected a count, a list or {{first, count}}, got {value!r}")
    if isinstance(value, int):
        if not 1 <= value <= MAX_SEEDS:
            raise GridError(f"{where}: a count of seeds must be in [1, {MAX_SEEDS}], got {value}")
        return tuple(range(value))
    if isinstance(value, Mapping):
        if set(value) - {"first", "count"} or "count" not in value:
            raise GridError(f"{where}: a table of seeds has first and count, got {dict(value)!r}")
        first = check(value.get("first", 0))
        count = value["count"]
        if isinstance(count, bool) or not isinstance(count, int) or not 1 <= count <= MAX_SEEDS:
            raise GridError(f"{where}.count: must be an integer in [1, {MAX_SEEDS}]")
        return tuple(check(s) for s in range(first, first + count))
    if isinstance(value, list) and value:
        return tuple(dict.fromkeys(check(v) for v in value))
    raise GridError(f"{where}: expected a count, a list or {{first, count}}, got {value!r}")


def _table(doc: Mapping[str, Any], key: str, allowed: set[str], where: str) -> Mapping[str, Any]:
    table = doc.get(key, {})
    if not isinstance(table, Mapping):
        raise GridError(f"{where}: must be a table")
    unknown = sorted(set(table) - allowed)
    if unknown:
        raise GridError(f"{where}.{unknown[0]}: unknown key (known: {', '.join(sorted(allowed))})")
    return table


def _name(name: str, what: str, where: str) -> str:
    if not _NAME.match(name):
        raise GridError(f"{where}: {what} name {name!r}: use letters, digits, '.', '_', '-' "
                        f"(it names files)")
    return name


def _file(value: Any, base_dir: Path, where: str) -> str:
    if not isinstance(value, str) or not value:
        raise GridError(f"{where}: expected a file name, got {value!r}")
    return str((base_dir / value).resolve()) if not os.path.isabs(value) else value


def _is_file_ref(value: str) -> bool:
    return "/" in value or "\\" in value or value.endswith((".toml", ".plan"))


def _airframe(name: str, table: Any, base_dir: Path, where: str) -> Airframe:
    if not isinstance(table, Mapping):
        raise GridError(f"{where}: must be a table")
    unknown = sorted(set(table) - _AIRFRAME_KEYS)
    if unknown:
        raise GridError(f"{where}.{unknown[0]}: unknown key (known: "
                        f"{', '.join(sorted(_AIRFRAME_KEYS))})")
    params = table.get("params", {})
    if not isinstance(params, Mapping):
        raise GridError(f"{where}.params: must be a table of NAME = number")
    out: list[tuple[str, float]] = []
    for pname, value in params.items():
        if not _PARAM.match(pname):
            raise GridError(f"{where}.params.{pname}: not a PX4 parameter name (upper case, "
                            f"at most 16 characters)")
        if isinstance(value, bool) or not isinstance(value, (int, float)) \
                or not math.isfinite(value):
            raise GridError(f"{where}.params.{pname}: expected a finite number, got {value!r}")
        out.append((pname, float(value)))
    vehicle = _file(table["vehicle"], base_dir, f"{where}.vehicle") if "vehicle" in table else ""
    description = table.get("description", "")
    if not isinstance(description, str):
        raise GridError(f"{where}.description: must be a string")
    return Airframe(name, tuple(out), vehicle, description)


def _case(name: str, table: Any, base_dir: Path, where: str) -> Case:
    if not isinstance(table, Mapping):
        raise GridError(f"{where}: must be a table")
    unknown = sorted(set(table) - _CASE_KEYS)
    if unknown:
        raise GridError(f"{where}.{unknown[0]}: unknown key (known: {', '.join(sorted(_CASE_KEYS))})")
    if name in CASES:
        raise GridError(f"{where}: {name!r} is one of companion evaluate's cases; give yours "
                        f"another name")
    if "scenario" not in table:
        raise GridError(f"{where}.scenario: missing (a plant scenario name or file)")
    values = {}
    for key, default in (("scenario", None), ("mission", "hover-20"), ("profile", "default")):
        v = table.get(key, default)
        if not isinstance(v, str) or not v:
            raise GridError(f"{where}.{key}: expected a name or a file, got {v!r}")
        values[key] = _file(v, base_dir, f"{where}.{key}") if _is_file_ref(v) else v
    if not _is_file_ref(values["mission"]) and values["mission"] not in _BUNDLED_MISSIONS:
        raise GridError(f"{where}.mission: unknown mission {values['mission']!r} (bundled: "
                        f"{', '.join(_BUNDLED_MISSIONS)}, or a .toml/.plan file)")
    description = table.get("description", "")
    if not isinstance(description, str):
        raise GridError(f"{where}.description: must be a string")
    return Case(name, values["scenario"], values["mission"], values["profile"], False, "custom",
                description or f"{values['scenario']} on {Path(values['mission']).stem}")


def grid_from_document(doc: Mapping[str, Any], *, base_dir: str | Path = ".",
                       source: str = "grid") -> Grid:
    """The grid a parsed grid file describes; relative file names are taken from ``base_dir``.
    Lists may be missing (then :func:`with_overrides` must give them). Raises GridError."""
    base = Path(base_dir)
    unknown = sorted(set(doc) - _TOP)
    if unknown:
        raise GridError(f"{source}: unknown table [{unknown[0]}] (known: {', '.join(sorted(_TOP))})")
    g = _table(doc, "grid", _GRID_KEYS, f"{source} [grid]")
    run = _table(doc, "run", _RUN_KEYS, f"{source} [run]")
    airframes_doc = doc.get("airframes", {})
    cases_doc = doc.get("cases", {})
    if not isinstance(airframes_doc, Mapping) or not isinstance(cases_doc, Mapping):
        raise GridError(f"{source}: [airframes.NAME] and [cases.NAME] must be tables")
    airframe_defs = {}
    for name, table in airframes_doc.items():
        where = f"{source} [airframes.{name}]"
        _name(name, "airframe", where)
        if name == DEFAULT_AIRFRAME:
            raise GridError(f"{where}: {DEFAULT_AIRFRAME!r} is the case's own vehicle; give "
                            f"yours another name")
        airframe_defs[name] = _airframe(name, table, base, where)
    case_defs = {}
    for name, table in cases_doc.items():
        where = f"{source} [cases.{name}]"
        case_defs[_name(name, "case", where)] = _case(name, table, base, where)
    kwargs: dict[str, Any] = {}
    if "controllers" in g:
        kwargs["controllers"] = _names(g["controllers"], f"{source} [grid].controllers")
    if "cases" in g:
        kwargs["cases"] = _names(g["cases"], f"{source} [grid].cases")
    elif case_defs:
        kwargs["cases"] = tuple(case_defs)
    if "wind_levels" in g:
        kwargs["wind_levels"] = _levels(g["wind_levels"], f"{source} [grid].wind_levels")
    kwargs["airframes"] = (_names(g["airframes"], f"{source} [grid].airframes")
                           if "airframes" in g else (DEFAULT_AIRFRAME, *airframe_defs))
    if "seeds" in g:
        kwargs["seeds"] = parse_seeds(g["seeds"], f"{source} [grid].seeds")
    if "speed_factor" in run:
        kwargs["speed_factor"] = run["speed_factor"]
    if "retries" in run:
        kwargs["retries"] = run["retries"]
    if "lockstep" in run:
        kwargs["lockstep"] = run["lockstep"]
    grid = Grid(controllers=kwargs.pop("controllers", ()), cases=kwargs.pop("cases", ()),
                airframe_defs=airframe_defs, case_defs=case_defs, **kwargs)
    _check_run(grid, f"{source} [run]")
    return grid


def _check_run(grid: Grid, where: str) -> None:
    if not isinstance(grid.lockstep, bool):
        raise GridError(f"{where}.lockstep: must be true or false, got {grid.lockstep!r}")
    sf = grid.speed_factor
    if sf is None:
        pass  # the default: 0 in lockstep, 2 without
    elif grid.lockstep and sf == 0 and not isinstance(sf, bool):
        pass  # lockstep at speed factor 0: as fast as the CPU allows
    elif isinstance(sf, bool) or not isinstance(sf, (int, float)) or not 0.1 <= sf <= 20.0:
        raise GridError(f"{where}.speed_factor: must be a number in [0.1, 20] (or 0 with "
                        f"lockstep: as fast as the CPU allows), got {sf!r}")
    r = grid.retries
    if isinstance(r, bool) or not isinstance(r, int) or not 0 <= r <= 5:
        raise GridError(f"{where}.retries: must be an integer in [0, 5], got {r!r}")


def with_overrides(grid: Grid, *, controllers: Sequence[str] | None = None,
                   cases: Sequence[str] | None = None,
                   wind_levels: Sequence[float] | None = None,
                   airframes: Sequence[str] | None = None, seeds: Sequence[int] | None = None,
                   speed_factor: float | None = None, retries: int | None = None,
                   lockstep: bool | None = None) -> Grid:
    """The grid with the lists and settings given on the command line in place of its own, then
    checked: every name must exist, every list be non-empty (GridError names what is wrong)."""
    changes: dict[str, Any] = {}
    if controllers:
        changes["controllers"] = tuple(dict.fromkeys(controllers))
    if cases:
        changes["cases"] = tuple(dict.fromkeys(cases))
    if wind_levels:
        changes["wind_levels"] = _levels(list(wind_levels), "--wind-level")
    if airframes:
        changes["airframes"] = tuple(dict.fromkeys(airframes))
    if seeds:
        changes["seeds"] = tuple(dict.fromkeys(seeds))
    for key, value in (("speed_factor", speed_factor), ("retries", retries),
                       ("lockstep", lockstep)):
        if value is not None:
            changes[key] = value
    out = replace(grid, **changes)
    _check_run(out, "run")
    check_names(out)
    return out


def check_names(grid: Grid) -> None:
    """Every list given and every name known. Raises GridError naming the first that is not."""
    for what, values in (("controllers", grid.controllers), ("cases", grid.cases),
                         ("wind_levels", grid.wind_levels), ("airframes", grid.airframes),
                         ("seeds", grid.seeds)):
        if not values:
            option = "seeds K" if what == "seeds" else what.rstrip("s").replace("_", "-")
            raise GridError(f"no {what}: give [grid].{what} in the grid file or "
                            f"--{option} on the command line")
    for c in grid.controllers:
        if c not in CONTROLLERS:
            raise GridError(f"unknown controller {c!r} (choose from {', '.join(CONTROLLERS)})")
    known_cases = [*CASES, *grid.case_defs]
    for c in grid.cases:
        if c not in known_cases:
            raise GridError(f"unknown case {c!r} (companion evaluate's: {', '.join(CASES)}; "
                            f"the grid's own [cases.NAME]: "
                            f"{', '.join(grid.case_defs) or 'none'})")
    for a in grid.airframes:
        if a != DEFAULT_AIRFRAME and a not in grid.airframe_defs:
            raise GridError(f"unknown airframe {a!r} (defined: "
                            f"{', '.join([DEFAULT_AIRFRAME, *grid.airframe_defs])})")
    if grid.size > MAX_FLIGHTS:
        raise GridError(f"{grid.size} flights: more than {MAX_FLIGHTS}")


def plan_campaign(grid: Grid) -> tuple[list[FlightSpec], list[str]]:
    """The flights of a checked grid, seed by seed (an interrupted campaign has the first seeds
    of every cell, not every seed of the first cells), and notes on the flights left out: a
    ``-preview`` controller on a hover is the same flight as without (companion evaluate's
    rule)."""
    specs: list[FlightSpec] = []
    skipped: set[tuple[str, str]] = set()
    for seed in grid.seeds:
        for case_name in grid.cases:
            case = grid.case(case_name)
            for level in grid.wind_levels:
                for airframe_name in grid.airframes:
                    airframe = grid.airframe(airframe_name)
                    for controller in grid.controllers:
                        if not flies(case, controller):
                            skipped.add((controller, case_name))
                            continue
                        specs.append(FlightSpec(
                            case=case_name, controller=controller, seed=seed,
                            speed_factor=grid.plant_speed_factor, wind_level=level,
                            airframe=airframe_name,
                            plant_args=airframe.plant_args if airframe_name != DEFAULT_AIRFRAME
                            else (), lockstep=grid.lockstep,
                            case_def=grid.case_defs.get(case_name)))
    notes = [f"{ctl} on {case}: not flown, the same flight as {ctl.removesuffix('-preview')} "
             f"on a hover" for ctl, case in sorted(skipped)]
    return specs, notes


def file_refs(specs: Iterable[FlightSpec]) -> set[str]:
    """The files the flights read (user scenario, mission, tuning and vehicle files)."""
    out: set[str] = set()
    for s in specs:
        case = s.definition
        out.update(v for v in (case.scenario, case.mission, case.profile) if os.path.isabs(v))
        out.update(a for a in s.plant_args if os.path.isabs(a))
    return out


def flight_identity(spec: FlightSpec, digest: Callable[[str], str]) -> dict[str, Any]:
    """Everything that decides a flight, with each user file replaced by ``digest(path)`` (its
    content, so a moved grid keeps its keys and an edited file does not)."""
    def ref(value: str) -> str:
        return f"file:{digest(value)}" if os.path.isabs(value) else value
    case = spec.definition
    return {"case": case.name, "scenario": ref(case.scenario), "mission": ref(case.mission),
            "profile": ref(case.profile), "paper": case.paper,
            "case_params": list(case.plant_params), "controller": spec.controller,
            "seed": spec.seed, "speed_factor": float(spec.speed_factor),
            "wind_level": float(spec.wind_level), "airframe": spec.airframe,
            "plant_args": [ref(a) for a in spec.plant_args], "lockstep": spec.lockstep,
            "purpose": spec.purpose}


def flight_key(spec: FlightSpec, digest: Callable[[str], str]) -> str:
    """A stable key of a flight: 16 hex digits of the SHA-256 of :func:`flight_identity`."""
    text = json.dumps(flight_identity(spec, digest), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]
