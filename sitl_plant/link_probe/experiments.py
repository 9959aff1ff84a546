"""The experiments by name, and running one or a list of them on fresh vehicles."""

from __future__ import annotations

from typing import Any, Callable, Iterable

from sitl_plant.link_probe.commands import exp_commands
from sitl_plant.link_probe.intervals import exp_interval
from sitl_plant.link_probe.offboard import exp_offboard
from sitl_plant.link_probe.params import exp_params
from sitl_plant.link_probe.peer import exp_peer
from sitl_plant.link_probe.readouts import Figures
from sitl_plant.link_probe.vehicles import Vehicle
from sitl_plant.link_probe.wire import now

EXPERIMENTS = ("peer", "interval", "params", "commands", "offboard")

RUNNERS: dict[str, Callable[[Vehicle], Figures]] = {
    "peer": exp_peer, "interval": exp_interval, "params": exp_params,
    "commands": exp_commands, "offboard": exp_offboard,
}


def run_experiment(vehicle: Vehicle, name: str) -> Figures:
    """One experiment (``peer``, ``interval``, ``params``, ``commands``, ``offboard``) on fresh
    vehicle(s); its figures, plus its wall time in s."""
    t0 = now()
    figures = RUNNERS[name](vehicle)
    figures["wall time of the experiment, s"] = round(now() - t0, 1)
    return figures


def run_probe(vehicle: Vehicle, experiments: Iterable[str] = EXPERIMENTS,
              report: Callable[[str, Figures], None] | None = None) -> dict[str, Any]:
    """Run ``experiments`` in order; ``{"vehicle": name, "experiments": {name: figures}}``."""
    out: dict[str, Any] = {"vehicle": vehicle.name, "experiments": {}}
    for name in experiments:
        out["experiments"][name] = run_experiment(vehicle, name)
        if report:
            report(name, out["experiments"][name])
    return out
