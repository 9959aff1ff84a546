"""What a campaign reads, checked before any flight: the grid file, the grid's own missions,
tuning, scenarios at every wind level and airframes — each airframe, and each scenario at each
wind level (``--scenario S --wind-scale K``), started once on the plant, which refuses a
parameter it does not have, a value outside PX4's range, a scenario it cannot read or a wind
scale it cannot apply, in its own words — and the flights' stable keys (user files by content).
The shell around companion.evaluation.campaign_grid's pure grid. The companion never reads the
plant's scenario files: the plant scales its own wind.
"""

from __future__ import annotations

import asyncio
import dataclasses
import hashlib
import inspect
from collections.abc import Sequence
from importlib import resources
from pathlib import Path

from companion.evaluation.campaign_grid import (DEFAULT_AIRFRAME, Grid, GridError, file_refs,
                                                flight_key, grid_from_document)
from companion.evaluation.cases import FlightSpec

__all__ = ["CampaignInputError", "bundled_grids", "load_grid", "split_list", "float_list",
           "lockstep_supported", "check_inputs", "file_digest", "keyed"]


class CampaignInputError(ValueError):
    """Input refused before any flight (exit 2); the message names what is wrong."""


def bundled_grids() -> list[str]:
    """Names of the grid files shipped in companion/campaigns."""
    folder = resources.files("companion") / "campaigns"
    try:
        return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml"))
    except (FileNotFoundError, NotADirectoryError):
        return []


def load_grid(path_or_name: str | None) -> Grid:
    """The grid of a file (or a bundled grid's name), or an empty one to fill from the command
    line; GridError naming the problem."""
    from companion.control.user_files import InputFileError, parse_toml, read_text

    if path_or_name is None:
        return grid_from_document({}, source="command line")
    if path_or_name in bundled_grids() and not Path(path_or_name).exists():
        ref = resources.files("companion") / "campaigns" / f"{path_or_name}.toml"
        text, base, source = ref.read_text(), Path(str(ref)).parent, f"{path_or_name}.toml"
    else:
        p = Path(path_or_name)
        try:
            text = read_text(p)
        except InputFileError as e:
            raise GridError(f"grid {p.name}: {e} (bundled grids: "
                            f"{', '.join(bundled_grids()) or 'none'})") from None
        base, source = p.resolve().parent, p.name
    try:
        doc = parse_toml(text)
    except InputFileError as e:
        raise GridError(f"grid {source}: {e}") from None
    return grid_from_document(doc, base_dir=base, source=source)


def split_list(values: Sequence[str] | None) -> list[str]:
    """Names from repeated and comma-separated options: ``["a,b", "c"]`` → a, b, c."""
    return [v.strip() for text in values or () for v in text.split(",") if v.strip()]


def float_list(values: Sequence[str] | None, what: str) -> list[float]:
    """Numbers from repeated and comma-separated options; GridError naming a bad one."""
    out = []
    for v in split_list(values):
        try:
            out.append(float(v))
        except ValueError:
            raise GridError(f"{what}: {v!r} is not a number") from None
    return out


def lockstep_supported() -> bool:
    """Whether this build's PlantProcess and FlightOptions take ``lockstep``."""
    from companion.flight.runner import FlightOptions
    from companion.link.plant_process import PlantProcess

    return ("lockstep" in inspect.signature(PlantProcess.__init__).parameters
            and "lockstep" in {f.name for f in dataclasses.fields(FlightOptions)})


def _plant_refusal(exc: Exception) -> str:
    """The plant's own words from a failed start (its ``error:`` line), else the message."""
    text = str(exc)
    for line in reversed(text.splitlines()):
        if "error:" in line:
            return line.split("error:", 1)[1].strip()
    return text.strip().splitlines()[-1] if text.strip() else type(exc).__name__


async def _plant_checks(checks: Sequence[tuple[str, str, tuple[str, ...]]],
                        concurrency: int) -> list[str]:
    """Start the plant once per (label, scenario, args) and stop it; the refusals, labelled."""
    from companion.link.plant_process import PlantError, PlantProcess

    gate = asyncio.Semaphore(max(1, concurrency))

    async def one(label: str, scenario: str, args: tuple[str, ...]) -> str | None:
        async with gate:
            try:
                async with PlantProcess(scenario=scenario, extra_args=list(args),
                                        start_timeout_s=30.0):
                    return None
            except (PlantError, OSError) as e:
                return f"{label}: the plant refused it: {_plant_refusal(e)}"

    found = await asyncio.gather(*(one(*c) for c in checks))
    return [f for f in found if f]


def check_inputs(grid: Grid, specs: Sequence[FlightSpec], *, concurrency: int = 4) -> None:
    """Everything a flight will read, checked before any flies: the grid's own cases' missions
    and tuning, every scenario at every wind level (the plant started once with ``--scenario``
    and ``--wind-scale``: a paper case's scenario too, which its flights switch in at the step
    with SIM_WIND_SCEN through the same scaled loader), every airframe (its parameters and
    vehicle file, started once on the plant), lockstep support. Raises CampaignInputError
    naming the first problem."""
    from companion.control.tuning import TuningError, load_tuning
    from companion.evaluation.cases import case_mission
    from companion.evaluation.evaluate import wind_scale_args
    from companion.flight.mission import MissionError

    if grid.lockstep and not lockstep_supported():
        raise CampaignInputError("lockstep: this build's plant process has no lockstep mode "
                                 "yet (fly with --no-lockstep, or lockstep = false in [run])")
    for name, case in grid.case_defs.items():
        if name not in grid.cases:
            continue
        try:
            case_mission(case.mission)
        except (MissionError, OSError, ValueError) as e:
            raise CampaignInputError(f"case {name}: mission: {e}") from None
        try:
            load_tuning(case.profile)
        except (TuningError, OSError, ValueError) as e:
            raise CampaignInputError(f"case {name}: profile: {e}") from None
    checks: list[tuple[str, str, tuple[str, ...]]] = []
    seen: set[tuple[str, float]] = set()
    for spec in sorted(specs, key=lambda s: (s.definition.scenario, s.wind_level, s.case)):
        scenario, level = spec.definition.scenario, float(spec.wind_level)
        if (scenario, level) in seen:
            continue
        seen.add((scenario, level))
        if level == 1.0 and spec.case not in grid.case_defs:
            continue  # a bundled case's own scenario as the plant ships it
        checks.append((f"case {spec.case}: scenario {Path(scenario).name} at wind level "
                       f"{level:g}", scenario, tuple(wind_scale_args(spec))))
    for name in grid.airframes:
        if name == DEFAULT_AIRFRAME:
            continue
        af = grid.airframe(name)
        if af.vehicle and not Path(af.vehicle).is_file():
            raise CampaignInputError(f"airframe {name}: vehicle file "
                                     f"{Path(af.vehicle).name}: no such file")
        checks.append((f"airframe {name}", "calm", af.plant_args))
    problems = asyncio.run(_plant_checks(checks, concurrency)) if checks else []
    if problems:
        raise CampaignInputError(problems[0] if len(problems) == 1 else
                                 f"{len(problems)} problems:\n  " + "\n  ".join(problems))


def file_digest(path: str) -> str:
    """SHA-256 (first 16 hex digits) of a file's content; of its name if unreadable."""
    try:
        return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]
    except OSError:
        return "missing:" + Path(path).name


def keyed(specs: Sequence[FlightSpec]) -> list[tuple[str, FlightSpec]]:
    """(stable key, spec) of every flight (user files by content)."""
    digests = {p: file_digest(p) for p in file_refs(specs)}
    return [(flight_key(s, digests.__getitem__), s) for s in specs]
