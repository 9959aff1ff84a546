"""The link probe against the plant: the figures that the plant claims to share with PX4 SITL.

PX4's side was measured with the same experiments (``python -m sitl_plant.link_probe --vehicle
px4 ...``); where the plant deliberately differs (junk does not capture a link) the test holds
the plant to its own rule. The four quick experiments run side by side, each on its own plant
process and ephemeral ports, to keep the wall time down.
"""

from __future__ import annotations

import json
from concurrent.futures import ThreadPoolExecutor

import pytest

from sitl_plant import link_probe

QUICK = ("peer", "interval", "params", "commands")


@pytest.fixture(scope="module")
def figures() -> dict[str, dict]:
    vehicle = link_probe.PlantVehicle()
    with ThreadPoolExecutor(len(QUICK)) as pool:
        runs = {name: pool.submit(link_probe.run_experiment, vehicle, name) for name in QUICK}
        return {name: run.result() for name, run in runs.items()}


def test_junk_does_not_capture_the_link_the_first_valid_sender_does(figures):
    f = figures["peer"]
    offboard, gcs = f["before anything is sent: msgs/s to the default port (offboard, gcs)"]
    assert offboard > 200 and gcs > 20, "both links send to their default port until told"
    assert f["junk from A, then B's heartbeats: msgs/s to A (offboard, gcs)"] == [0.0, 0.0]
    offboard, gcs = f["junk from A, then B's heartbeats: msgs/s to B (offboard, gcs)"]
    assert offboard > 200 and gcs > 20
    assert f["junk from A, then B's heartbeats: msgs/s to the default port (offboard, gcs)"] == [0.0, 0.0]


def test_the_first_client_keeps_the_link_as_on_px4(figures):
    f = figures["peer"]
    assert min(f["B first, C later, both sending: msgs/s to B (offboard, gcs)"]) > 20
    assert f["B first, C later, both sending: msgs/s to C (offboard, gcs)"] == [0.0, 0.0]
    assert min(f["after B stops, C still sending: msgs/s to B (offboard, gcs)"]) > 20
    assert f["after B stops, C still sending: msgs/s to C (offboard, gcs)"] == [0.0, 0.0]


def test_message_interval_rules_as_px4(figures):
    f = figures["interval"]
    assert f["SET_MESSAGE_INTERVAL(HEARTBEAT, -1 µs) ACK"] == ["FAILED"]
    assert f["SET_MESSAGE_INTERVAL(HEARTBEAT, 1000 µs) ACK"] == ["FAILED"]
    assert f["SET_MESSAGE_INTERVAL(70000, 100000 µs) ACK"] == ["FAILED"]
    assert f["SET_MESSAGE_INTERVAL(LOCAL_POSITION_NED, 1000 µs) ACK"] == ["ACCEPTED"]
    assert f["LOCAL_POSITION_NED/s at 1000 µs"] > 100  # PX4: 124/s (its estimator's rate)
    assert 27 <= f["LOCAL_POSITION_NED/s by default"] <= 32  # PX4: 29.7/s
    assert f["GET_MESSAGE_INTERVAL(0) -> [message_id, interval_us]"] == [0, 1_000_000]
    assert f["GET_MESSAGE_INTERVAL(32) -> [message_id, interval_us]"] == [32, 33333]
    assert f["GET_MESSAGE_INTERVAL(70000) -> [message_id, interval_us]"] == [4464, 0]
    assert f["GET_MESSAGE_INTERVAL(99999) -> [message_id, interval_us]"] == [34463, 0]


def test_a_datagram_of_list_requests_is_one_list_at_px4s_pace(figures):
    f = figures["params"]
    n = f["single list: PARAM_VALUE count"]
    assert n == f["single list: param_count field"] > 0
    assert 500 <= f["single list: values/s"] <= 2500  # PX4 SITL: 1030-1100/s
    assert f["50 requests in one datagram: PARAM_VALUE count in 5 s"] == n


def test_command_rules_as_px4(figures):
    f = figures["commands"]
    assert f["unknown command 31999: ACKs"] == ["UNSUPPORTED"]
    assert f["NAV_TAKEOFF all NaN, disarmed: ACKs"] == ["ACCEPTED"]
    assert f["NAV_TAKEOFF all NaN, disarmed: mode after"] == "AUTO.TAKEOFF"
    assert f["DO_SET_MODE AUTO.LOITER, disarmed: ACKs"] == ["ACCEPTED", "ACCEPTED"]
    assert f["ARM: ACKs"] == ["ACCEPTED"]


def test_takeoff_below_home_stays_on_the_ground_until_auto_disarm(figures):
    f = figures["commands"]
    assert f["armed NAV_TAKEOFF p7=3.0 m AMSL: ACKs"] == ["ACCEPTED"]
    assert ("Already higher than takeoff altitude (CRITICAL)"
            in f["armed NAV_TAKEOFF p7=3.0 m AMSL: STATUSTEXTs within 1 s (severity)"])
    assert f["armed NAV_TAKEOFF p7=3.0 m AMSL: mode after"] == "AUTO.TAKEOFF"
    assert f["armed NAV_TAKEOFF p7=3.0 m AMSL: max height until disarm, m"] < 0.1
    assert 9.0 <= f["auto-disarm after ARM, s"] <= 12.0  # COM_DISARM_PRFLT = 10 s
    assert f["auto-disarm: STATUSTEXT"] == "Disarmed by auto preflight disarming"


def test_compare_prints_one_markdown_table_per_experiment(tmp_path, capsys):
    px4 = {"vehicle": "px4", "experiments": {"peer": {"to A": [406.0, 367.0], "x|y": None}}}
    plant = {"vehicle": "plant", "experiments": {"peer": {"to A": [0.0, 0.0], "extra": True}}}
    paths = []
    for doc in (px4, plant):
        path = tmp_path / f"{doc['vehicle']}.json"
        path.write_text(json.dumps(doc))
        paths.append(str(path))
    assert link_probe.main(["--compare", *paths]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[:4] == ["### peer", "", "| figure | px4 | plant |", "|---|---|---|"]
    assert "| to A | 406.0, 367.0 | 0.0, 0.0 |" in out
    assert "| x\\|y | – | – |" in out
    assert "| extra | – | yes |" in out


def test_ready_line_parsing():
    line = ("sitl-plant ready instance=0 sysid=1 offboard=127.0.0.1:40001->127.0.0.1:40002 "
            "gcs=127.0.0.1:40003->127.0.0.1:40004 speed=1.0")
    assert link_probe.parse_ready_line(line) == (1, ("127.0.0.1", 40001), ("127.0.0.1", 40003))
    with pytest.raises(RuntimeError):
        link_probe.parse_ready_line("nope")
