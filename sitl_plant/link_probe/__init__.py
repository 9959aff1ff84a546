"""Link-rule probe: the same MAVLink experiments against PX4 SITL or the plant, side by side
(``python -m sitl_plant.link_probe --help``).

The modules, bottom up: ``wire`` (the probe's UDP endpoints and their one-thread loop),
``vehicles`` (the plant or PX4 SITL, fresh per experiment), ``readouts`` (what the experiments
read from the messages), one module per experiment family (``peer``, ``intervals``, ``params``,
``commands``, ``offboard``), ``experiments`` (running them by name), ``compare`` (tables) and
``cli`` (the command line).
"""

from sitl_plant.link_probe.cli import build_parser, main
from sitl_plant.link_probe.compare import compare_markdown, format_table, format_value
from sitl_plant.link_probe.experiments import EXPERIMENTS, RUNNERS, run_experiment, run_probe
from sitl_plant.link_probe.readouts import Figures
from sitl_plant.link_probe.vehicles import (PlantVehicle, Px4Vehicle, Session, Vehicle,
                                            parse_ready_line)
from sitl_plant.link_probe.wire import Endpoint, Wire

__all__ = [
    "EXPERIMENTS", "Endpoint", "Figures", "PlantVehicle", "Px4Vehicle", "RUNNERS", "Session",
    "Vehicle", "Wire", "build_parser", "compare_markdown", "format_table", "format_value",
    "main", "parse_ready_line", "run_experiment", "run_probe",
]
