"""The simulated PX4 vehicle's MAVLink session: pure, sans-I/O, on simulated time.

In the shape of aioquic's connection: datagrams and ``now`` (simulated seconds) go in, datagrams
and a timer come out; only the asyncio adapter (``server.py``) touches sockets and clocks.

    session.receive_datagram(data, link, addr, now)
    session.handle_timer(now)            # when now >= session.get_timer()
    for link, addr, data in session.datagrams_to_send(now): ...

:class:`PlantSession` (``plant_session.py``) owns the plant and the clock and wires the parts,
each of which keeps its own PX4 rules (see its module docstring):

* ``links.py``: the two links, telemetry streams, HEARTBEAT, STATUSTEXT to ground stations.
* ``offboard.py``: SET_ATTITUDE_TARGET checks and the offboard proof-of-life.
* ``commander.py``: modes, arming, offboard-loss failsafe, take-off / RTL / auto-disarm.
* ``commands.py``: COMMAND_LONG / COMMAND_INT and COMMAND_ACK.
* ``parameters.py``: the PARAM_* protocol and the wind parameters.
* ``failures.py``: MAV_CMD_INJECT_FAILURE; ``battery.py``: the simulated battery;
  ``common.py``: configuration, counters, log status, MAVLink ids.
"""

from sitl_plant.session.common import (COMPONENT_ID, Address, Datagram, LogStatus,
                                           SessionConfig, SessionCounters)
from sitl_plant.session.plant_session import PlantSession

__all__ = ["COMPONENT_ID", "Address", "Datagram", "LogStatus", "PlantSession", "SessionConfig",
           "SessionCounters"]
