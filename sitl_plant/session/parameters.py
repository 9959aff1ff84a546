"""PARAM_REQUEST_READ / PARAM_REQUEST_LIST / PARAM_SET, and what a changed parameter does.

* Parameters have PX4 names and types; INT32 values travel bytewise in PARAM_VALUE's float
  (``params.py``). Unknown names are not answered, as PX4.
* PARAM_REQUEST_LIST is paced as PX4 paces it (20 values per batch, about 1100 values/s per
  link), so a datagram of thousands of requests costs one list. Repeats while a list is under
  way are ignored (PX4 restarts the list from index 0 instead, so a client that keeps asking
  never gets the end of it).
* A PARAM_SET is answered with PARAM_VALUE on every link (PX4 announces a change everywhere);
  a refused one with a WARNING STATUSTEXT and the unchanged value to the sender only.
* MC_* / IMU_* inner-loop gains take effect at the next inner-loop tick, as in PX4; SIH_*
  airframe values are fixed once the plant runs (``--param`` sets them at start).
* SIM_WIND_* / SIM_GUST_* rebuild the wind at once (SIM_WIND_SCEN then reads -1); SIM_WIND_SCEN
  loads a bundled scenario by index, its times counting from that moment.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Callable, Sequence

from pymavlink.dialects.v20 import common as mavlink

from sitl_plant.params import (INNER_LOOP_PARAMS, WIND_PARAMS, ParamError, ParamStore,
                               decode_wire_value)
from sitl_plant.vehicle import vehicle_with_params
from sitl_plant.session.common import Message
from sitl_plant.session.links import Link, Links

if TYPE_CHECKING:
    from sitl_plant.plant import Plant
    from sitl_plant.scenario import Scenario

PARAM_BATCH = 20
"""PARAM_VALUEs per batch of a list: PX4's MavlinkParametersManager sends up to 20 per call on
UDP; on PX4 SITL a list ran at 1030-1100 values/s, so one batch every 18 ms."""
PARAM_BATCH_PERIOD_S = 0.018


@dataclass
class _ListProgress:
    link: Link
    index: int
    next_due_s: float


ScenarioLoader = Callable[[str], "Scenario"]
"""Bundled scenario name -> Scenario (``scenario.load_scenario``)."""
WindBuilder = Callable[..., "Scenario"]
"""``scenario.wind_from_params``-like: SIM_WIND_* values -> Scenario."""


class ParameterService:
    """The parameter protocol over a :class:`~sitl_plant.params.ParamStore`, and the wind it sets."""

    def __init__(self, params: ParamStore, plant: Plant, links: Links, scenario_names: Sequence[str],
                 scenario_loader: ScenarioLoader | None,
                 wind_builder: WindBuilder | None) -> None:
        self._params = params
        self._plant = plant
        self._links = links
        self.scenario_names = list(scenario_names)
        """Bundled scenario names, indexed by SIM_WIND_SCEN."""
        self._scenario_loader = scenario_loader
        self._wind_builder = wind_builder
        self._lists: dict[str, _ListProgress] = {}  # link name -> list under way

    def boot(self, overridden: set[str]) -> None:
        """Apply the wind that the boot values (``--param`` overrides) ask for."""
        if overridden & WIND_PARAMS:
            self._apply_wind_params()
        elif self._params.get("SIM_WIND_SCEN") >= 0:
            self._apply_scenario_param()

    def on_param_request_read(self, message: Message, link: Link, now: float) -> None:
        """One parameter by index (>= 0) or name."""
        params = self._params
        if message.param_index >= 0:
            name = params.name_at(message.param_index)
        else:
            name = message.param_id if message.param_id in params else None
        if name is not None:  # PX4 does not answer unknown names
            self._links.send(link, self.param_value(name))

    def on_param_request_list(self, message: Message, link: Link, now: float) -> None:
        """Every parameter, in index (name) order, paced (:meth:`send_due`); a request while a
        list is under way on this link changes nothing."""
        if link.name not in self._lists:
            self._lists[link.name] = _ListProgress(link, 0, now)
            self.send_due(now)

    def next_due_s(self) -> float:
        """Sim time at which the next batch of a parameter list is due (inf if none)."""
        return min((p.next_due_s for p in self._lists.values()), default=math.inf)

    def send_due(self, now: float) -> None:
        """Send the batches of the parameter lists that are due at ``now``."""
        names = self._params.names
        for key, progress in list(self._lists.items()):
            if progress.next_due_s > now:
                continue
            end = min(progress.index + PARAM_BATCH, len(names))
            for name in names[progress.index:end]:
                self._links.send(progress.link, self.param_value(name))
            progress.index, progress.next_due_s = end, now + PARAM_BATCH_PERIOD_S
            if end >= len(names):
                del self._lists[key]

    def on_param_set(self, message: Message, link: Link, now: float) -> None:
        """Write one parameter (unknown names are ignored) and announce the result."""
        name = message.param_id
        params = self._params
        if name not in params:
            return
        spec = params.spec(name)
        try:
            value = decode_wire_value(spec.param_type, message.param_value)
            previous = params.get(name)
            params.set(name, value)
            self._on_param_changed(name, previous)
        except ParamError as exc:
            self._links.statustext(mavlink.MAV_SEVERITY_WARNING, f"Parameter rejected: {exc}")
            self._links.send(link, self.param_value(name))
            return
        for each in self._links:  # PX4 announces a change on every link
            self._links.send(each, self.param_value(name))

    def param_value(self, name: str) -> Message:
        """PARAM_VALUE for ``name`` (wire-encoded value, count and index)."""
        params = self._params
        spec = params.spec(name)
        return mavlink.MAVLink_param_value_message(
            name.encode("ascii"), params.wire_value(name), spec.param_type, len(params),
            params.index_of(name))

    def _on_param_changed(self, name: str, previous: float | int) -> None:
        if name in INNER_LOOP_PARAMS:
            try:
                vehicle = vehicle_with_params(self._plant.vehicle, {name: self._params.get(name)})
            except ValueError as exc:
                self._params.set(name, previous, force=True)
                raise ParamError(str(exc)) from None
            self._plant.set_attitude_params(vehicle.attitude_control)
        elif name in WIND_PARAMS:
            try:
                self._apply_wind_params()
            except ValueError as exc:
                self._params.set(name, previous, force=True)
                raise ParamError(f"{name}: {exc}") from None
        elif name == "SIM_WIND_SCEN":
            self._apply_scenario_param()

    def _apply_wind_params(self) -> None:
        """Rebuild the wind from SIM_WIND_* / SIM_GUST_* and give it to the plant at once."""
        if self._wind_builder is None:
            return
        get = self._params.get
        scenario = self._wind_builder(
            get("SIM_WIND_SPD"), get("SIM_WIND_DIR"), get("SIM_WIND_TURB"),
            gust_mps=get("SIM_GUST_SPD"), gust_start_s=get("SIM_GUST_START"),
            gust_end_s=get("SIM_GUST_END"),
            acts_as="force" if get("SIM_WIND_ACTS") == 1 else "velocity")
        self._plant.set_scenario(scenario, time_origin_s=0.0)  # gust times are sim time
        self._params.set("SIM_WIND_SCEN", -1, force=True)
        self._links.statustext(mavlink.MAV_SEVERITY_INFO, f"Wind: {scenario.description}")

    def _apply_scenario_param(self) -> None:
        index = int(self._params.get("SIM_WIND_SCEN"))
        names = self.scenario_names
        if index < 0 or self._scenario_loader is None or index >= len(names):
            return
        name = names[index]
        self._plant.set_scenario(self._scenario_loader(name))
        self._links.statustext(mavlink.MAV_SEVERITY_INFO, f"Wind scenario: {name}")
