"""Several plant instances side by side: system ids, ports, home."""

from __future__ import annotations

import pytest

from server_harness import MavClient, PlantProcess, free_udp_port, free_udp_socket
from sitl_plant.server import ServerOptions


def test_default_ports_follow_px4_sitl_per_instance():
    assert ServerOptions(instance=0).ports == {"offboard": (14580, 14540), "gcs": (18570, 14550)}
    assert ServerOptions(instance=3).ports == {"offboard": (14583, 14543), "gcs": (18573, 14550)}
    with pytest.raises(ValueError, match="--speed-factor"):
        ServerOptions(speed_factor=0.0)


def test_two_instances_side_by_side_with_their_own_ids_and_home():
    socks = [free_udp_socket(), free_udp_socket()]
    with PlantProcess("--instance", "1", offboard_remote_port=socks[0].getsockname()[1],
                      gcs_remote_port=free_udp_port()) as one, \
         PlantProcess("--instance", "2", "--home", "52.0,4.5,10", "--scenario", "breeze",
                      offboard_remote_port=socks[1].getsockname()[1],
                      gcs_remote_port=free_udp_port()) as two:
        assert (one.ready.sysid, two.ready.sysid) == (2, 3)
        clients = [MavClient(socks[0], one.ready.offboard_local),
                   MavClient(socks[1], two.ready.offboard_local)]
        try:
            hb = [c.wait_type("HEARTBEAT", 3.0) for c in clients]
            assert [h.get_srcSystem() for h in hb] == [2, 3]
            pos = clients[1].wait_type("GLOBAL_POSITION_INT", 3.0)
            assert (pos.lat, pos.lon, pos.alt) == (520000000, 45000000, 10000)
            # a command for instance 2's system id reaches only instance 2
            clients[0].command_long(400, 1, target_system=3)
            assert clients[0].wait_ack(400, 0.5) is None
            clients[1].command_long(400, 1, target_system=3)
            assert clients[1].wait_ack(400, 2.0).result == 0
        finally:
            for c in clients:
                c.close()
