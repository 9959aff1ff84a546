"""The flight's stage machine on its own: observations in, actions out, no MAVSDK, no clock."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from companion.flight.config import AppConfig, SafetyConfig
from companion.flight.mission import Mission, MissionReference, Waypoint
from companion.flight.stages import (Disarm, Event, Land, Observation, PauseWatchdog,
                                     ResetController, StageMachine, StartOffboard, StopStreaming,
                                     TakeInterrupt, Yield)

ORIGIN = np.array([1.0, -2.0, 0.5])
START = np.array([0.0, 0.0, -2.0])
MISSION = Mission("test", (Waypoint(tuple(START), 0.0, 1.0, 0.0),
                           Waypoint((1.0, 0.0, -2.0), 0.0, 2.0, 0.0)), "test")


def machine(config: AppConfig = AppConfig()) -> StageMachine:
    m = StageMachine(MISSION, MissionReference(MISSION, ORIGIN), ORIGIN, config)
    m.start(0.0)
    return m


def obs(t: float, pos=ORIGIN, vel=(0.0, 0.0, 0.0), mode="OFFBOARD", armed=True, on_ground=False,
        **kw) -> Observation:
    return Observation(t_s=t, pos_ned_m=np.asarray(pos, float), vel_ned_mps=np.asarray(vel, float),
                       mode=mode, armed=armed, on_ground=on_ground, in_air=not on_ground,
                       telemetry_age_s=kw.pop("telemetry_age_s", 0.01), **kw)


def kinds(actions) -> list[type]:
    return [type(a) for a in actions]


def to_climb(m: StageMachine) -> None:
    assert kinds(m.advance(obs(1.6, mode="AUTO.LOITER", on_ground=True))) == [StartOffboard]
    assert m.stage == "engage"
    actions = m.advance(obs(1.8, offboard_request="done", on_ground=True))
    assert kinds(actions) == [Event, ResetController] and m.stage == "climb"


def test_a_nominal_flight_goes_through_every_stage_in_order():
    m = machine()
    assert (m.stage, m.phase) == ("warmup", "takeoff")
    assert m.advance(obs(1.0, mode="AUTO.LOITER", on_ground=True)) == []   # still warming up
    to_climb(m)
    np.testing.assert_allclose(m.climb_from, ORIGIN)
    at_start = ORIGIN + START
    m.advance(obs(4.0, pos=at_start))
    assert m.stage == "climb"                               # settling
    events = m.advance(obs(5.0, pos=at_start))
    assert m.stage == "mission" and m.mission_t0 == 5.0
    assert "mission start reached" in events[0].text
    m.advance(obs(5.0 + m.mission_ref.duration_s - 0.05, pos=at_start))
    assert m.stage == "mission"
    m.advance(obs(5.0 + m.mission_ref.duration_s, pos=at_start))
    assert (m.stage, m.phase) == ("descend", "land") and m.mission_completed
    np.testing.assert_allclose(m.descend_from, ORIGIN + np.array([1.0, 0.0, -2.0]))
    np.testing.assert_allclose(m.descend_target(), [ORIGIN[0] + 1.0, ORIGIN[1], ORIGIN[2] - 0.5])
    low = m.descend_target()
    actions = m.advance(obs(m.stage_t0 + 3.1, pos=low))
    assert kinds(actions) == [Event, PauseWatchdog, StopStreaming, Land]
    assert actions[2] == StopStreaming(hold=True, reason="descend")
    assert actions[3] == Land(after_previous=True)
    assert m.stage == "px4-land"
    m.advance(obs(m.stage_t0 + 2.0, pos=ORIGIN, mode="AUTO.LAND", on_ground=True))
    assert (m.stage, m.phase) == ("disarm", "land")
    m.advance(obs(m.stage_t0 + 0.1, mode="AUTO.LAND", armed=False, on_ground=True))
    assert (m.stage, m.phase) == ("done", "done")
    assert m.outcome == ""


def test_engage_refused_on_the_ground_stops_streaming_and_disarms():
    m = machine()
    m.advance(obs(1.6, mode="AUTO.LOITER", on_ground=True))
    actions = m.advance(obs(1.7, mode="AUTO.LOITER", on_ground=True,
                            offboard_request="failed: denied"))
    assert kinds(actions) == [Event, PauseWatchdog, StopStreaming]
    assert (m.stage, m.phase) == ("disarm", "abort") and m.outcome == "failed: denied"


def test_engage_asks_again_then_gives_up_after_seven_seconds():
    m = machine()
    m.advance(obs(1.5, mode="AUTO.LOITER", on_ground=True))
    assert kinds(m.advance(obs(3.6, mode="AUTO.LOITER", on_ground=True,
                               offboard_request="done"))) == [StartOffboard]
    assert kinds(m.advance(obs(5.6, mode="AUTO.LOITER", on_ground=True,
                               offboard_request="done"))) == [StartOffboard]
    assert m.advance(obs(7.6, mode="AUTO.LOITER", on_ground=True, offboard_request="done")) == []
    m.advance(obs(8.6, mode="AUTO.LOITER", on_ground=True, offboard_request="done"))
    assert m.stage == "disarm"
    assert m.outcome.startswith("failed: vehicle did not report OFFBOARD within 7 s")


def test_someone_else_changing_the_mode_makes_it_yield_without_commanding():
    m = machine()
    to_climb(m)
    actions = m.check(obs(2.0, mode="POSCTL"))
    assert kinds(actions) == [Yield, Event] and actions[0].reason == "mode switched to POSCTL"
    assert (m.stage, m.phase) == ("yielded", "abort")
    assert m.outcome == "yielded: mode switched to POSCTL by another client"
    assert m.advance(obs(3.0, mode="POSCTL")) == []
    m.advance(obs(9.0, mode="AUTO.LAND", armed=False, on_ground=True))
    assert m.stage == "done"


def test_a_vehicle_failsafe_is_named_as_such():
    m = machine()
    to_climb(m)
    actions = m.check(obs(2.0, mode="POSCTL", failsafe=True))
    assert kinds(actions) == [Yield, Event] and "failsafe" in actions[1].text
    assert m.stage == "yielded"
    assert m.outcome == "yielded: vehicle failsafe, PX4 switched to POSCTL"


def test_a_vehicle_disarmed_in_the_climb_ends_the_flight_at_once():
    """PX4 disarms a vehicle that has not lifted off COM_DISARM_PRFLT after arming: the climb
    does not wait out its timeout for a vehicle that cannot fly."""
    m = machine()
    to_climb(m)
    actions = m.check(obs(2.5, armed=False, on_ground=True))
    assert kinds(actions) == [PauseWatchdog, StopStreaming, Event]
    assert actions[1] == StopStreaming(hold=False, reason="vehicle disarmed")
    assert "vehicle disarmed by PX4 during the climb (on the ground)" in actions[2].text
    assert (m.stage, m.phase) == ("done", "abort")
    assert m.outcome == "aborted: vehicle disarmed during the climb"


def test_leaving_the_geofence_aborts_to_hold_then_lands():
    m = machine()
    to_climb(m)
    assert m.check(obs(2.0, pos=ORIGIN + np.array([49.0, 0.0, -2.0]))) == []
    actions = m.check(obs(2.1, pos=ORIGIN + np.array([51.0, 0.0, -2.0])))
    assert kinds(actions) == [Event, PauseWatchdog, StopStreaming]
    assert (m.stage, m.phase) == ("hold", "hold") and m.outcome == "aborted: geofence breach"
    assert m.advance(obs(4.0, mode="AUTO.LOITER")) == []
    actions = m.advance(obs(5.2, mode="AUTO.LOITER"))
    assert kinds(actions) == [Event, Land] and actions[1].after_previous
    assert (m.stage, m.phase) == ("px4-land", "land")


def test_a_hold_that_another_client_took_over_is_observed_not_commanded():
    m = machine()
    to_climb(m)
    m.check(obs(2.0), trip="controller output stale")
    assert m.stage == "hold" and m.outcome == "aborted: controller output stale"
    actions = m.advance(obs(5.1, mode="POSCTL"))
    assert kinds(actions) == [Event] and m.stage == "yielded"


def test_telemetry_loss_waits_for_the_vehicle_then_observes_it():
    m = machine()
    to_climb(m)
    m.check(obs(2.0), trip="telemetry lost for 1.0 s")
    assert (m.stage, m.phase) == ("lost", "abort")
    assert m.advance(obs(3.0, telemetry_age_s=2.0)) == []
    m.advance(obs(4.0, telemetry_age_s=0.1, mode="AUTO.LOITER"))
    assert m.stage == "yielded" and m.outcome.endswith("; vehicle returned")


def test_telemetry_that_never_returns_ends_the_flight():
    m = machine(replace(AppConfig(), safety=SafetyConfig(reattach_timeout_s=5.0)))
    to_climb(m)
    m.check(obs(2.0), trip="telemetry lost for 1.0 s")
    m.advance(obs(3.0, telemetry_age_s=6.0))
    assert m.stage == "done" and m.outcome.endswith("; vehicle not seen again")


@pytest.mark.parametrize("action, stage", [("land", "px4-land"), ("hold", "hold")])
def test_an_interrupt_is_taken_once_and_a_second_one_leaves_the_vehicle(action, stage):
    m = machine(replace(AppConfig(), safety=SafetyConfig(abort_action=action)))
    to_climb(m)
    actions = m.check(obs(2.0), interrupted=True)
    assert actions[0] == TakeInterrupt() and StopStreaming(hold=True, reason="climb") in actions
    assert (Land() in actions) == (action == "land")
    assert m.stage == stage and m.outcome == "interrupted"
    actions = m.check(obs(2.5, mode="AUTO.LOITER"), interrupted=True)
    assert actions[0] == TakeInterrupt() and m.stage == "done"
    assert m.outcome == "interrupted; left in AUTO.LOITER"


def test_an_interrupt_while_disarming_is_left_for_later():
    m = machine()
    m.advance(obs(1.6, mode="AUTO.LOITER", on_ground=True))
    m.advance(obs(1.7, mode="AUTO.LOITER", on_ground=True, offboard_request="failed: no"))
    assert m.stage == "disarm"
    assert m.check(obs(1.8, on_ground=True), interrupted=True) == []


def test_disarm_is_asked_for_at_most_five_times():
    m = machine()
    m.advance(obs(1.6, mode="AUTO.LOITER", on_ground=True))
    m.advance(obs(1.7, on_ground=True, offboard_request="failed: no"))
    t0 = m.stage_t0
    assert m.advance(obs(t0 + 1.5, on_ground=True, command_busy=True)) == []
    asked = [kinds(m.advance(obs(t0 + 1.5 + k, on_ground=True))) for k in range(6)]
    assert asked[:5] == [[Disarm]] * 5 and asked[5] == [Event] and m.stage == "done"


def test_a_disarm_refused_during_px4_land_waits_for_px4_to_disarm():
    """PX4 SITL denied five disarms while its LAND was still on (the estimate rested at the
    takeoff height before PX4's land detector agreed): wait for PX4, up to landed_timeout_s."""
    cfg = AppConfig()
    m = machine(cfg)
    m.advance(obs(1.6, mode="AUTO.LOITER", on_ground=True))
    m.advance(obs(1.7, on_ground=True, offboard_request="failed: no"))
    t0 = m.stage_t0
    asked = [kinds(m.advance(obs(t0 + 1.5 + k, mode="AUTO.LAND"))) for k in range(8)]
    assert asked[:5] == [[Disarm]] * 5 and asked[5:] == [[]] * 3 and m.stage == "disarm"
    assert m.advance(obs(t0 + 9.0, mode="AUTO.LAND", armed=False)) == [] and m.stage == "done"
    m = machine(cfg)
    m.advance(obs(1.6, mode="AUTO.LOITER", on_ground=True))
    m.advance(obs(1.7, on_ground=True, offboard_request="failed: no"))
    t0 = m.stage_t0
    for k in range(5):
        m.advance(obs(t0 + 1.5 + k, mode="AUTO.LAND"))
    assert kinds(m.advance(obs(t0 + cfg.flight.landed_timeout_s + 0.1, mode="AUTO.LAND"))) == [Event]
    assert m.stage == "done"


def test_land_is_asked_again_while_the_vehicle_stays_in_hold():
    m = machine(replace(AppConfig(), safety=SafetyConfig(abort_action="land")))
    to_climb(m)
    m.check(obs(2.0), interrupted=True)
    t0 = m.stage_t0
    aloft = ORIGIN + np.array([0.0, 0.0, -1.0])  # 1 m above the takeoff point
    assert m.advance(obs(t0 + 2.0, pos=aloft, mode="AUTO.LOITER")) == []
    assert kinds(m.advance(obs(t0 + 3.1, pos=aloft, mode="AUTO.LOITER"))) == [Event, Land]
    assert m.advance(obs(t0 + 6.5, pos=aloft, mode="AUTO.LAND")) == []     # it is landing now
    m.advance(obs(t0 + 61.0, pos=aloft, mode="AUTO.LAND"))
    assert m.stage == "done" and m.outcome.endswith("; landing not confirmed")


# --- every stage has a way out, and interrupts count -------------------------------------------

def test_a_first_interrupt_in_an_abort_the_machine_started_carries_on():
    m = machine()
    to_climb(m)
    m.check(obs(2.0), trip="controller output stale")
    assert m.stage == "hold"
    actions = m.check(obs(2.2, mode="AUTO.LOITER"), interrupted=True)
    assert actions[0] == TakeInterrupt() and m.stage == "hold"  # not a "second" interrupt
    assert "carrying on" in actions[1].text
    actions = m.check(obs(2.4, mode="AUTO.LOITER"), interrupted=True)
    assert m.stage == "done" and "second interrupt" in actions[1].text


def test_an_interrupt_while_yielded_ends_at_once_and_says_who_has_the_vehicle():
    m = machine()
    to_climb(m)
    m.check(obs(2.0, mode="POSCTL"))
    assert m.stage == "yielded"
    actions = m.check(obs(2.5, mode="POSCTL"), interrupted=True)
    assert actions[0] == TakeInterrupt() and m.stage == "done"
    assert "second" not in actions[1].text and "vehicle in POSCTL" in actions[1].text
    assert m.outcome.endswith("; interrupted, left in POSCTL")


def test_yielded_ends_after_its_timeout_or_when_the_vehicle_goes_silent():
    cfg = replace(AppConfig(), safety=SafetyConfig(yielded_timeout_s=10.0, reattach_timeout_s=5.0))
    m = machine(cfg)
    to_climb(m)
    m.check(obs(2.0, mode="POSCTL"))
    m.advance(obs(11.0, mode="POSCTL"))
    assert m.stage == "yielded"
    m.advance(obs(12.1, mode="POSCTL"))
    assert m.stage == "done" and "not landed 10 s after yielding" in m.outcome
    m = machine(cfg)
    to_climb(m)
    m.check(obs(2.0, mode="POSCTL"))
    m.advance(obs(3.0, mode="POSCTL", telemetry_age_s=6.0))
    assert m.stage == "done" and m.outcome.endswith("; vehicle not seen again")


def test_a_link_lost_while_landing_is_said_at_once_not_after_the_landing_timeout():
    m = machine(replace(AppConfig(), safety=SafetyConfig(abort_action="land")))
    to_climb(m)
    m.check(obs(2.0), interrupted=True)
    assert m.stage == "px4-land"
    m.advance(obs(3.0, mode="AUTO.LAND", telemetry_age_s=1.5))
    assert m.stage == "lost" and m.outcome.endswith("; link lost while landing")


def test_landing_is_confirmed_by_disarm_or_by_resting_at_the_takeoff_height():
    for landed in (dict(armed=False), dict(pos=ORIGIN, vel=(0.0, 0.0, 0.05))):
        m = machine(replace(AppConfig(), safety=SafetyConfig(abort_action="land")))
        to_climb(m)
        m.check(obs(2.0), interrupted=True)
        m.advance(obs(3.0, mode="AUTO.LAND", **landed))
        assert m.stage == "disarm", landed


def test_land_is_never_sent_to_a_disarmed_vehicle():
    m = machine(replace(AppConfig(), safety=SafetyConfig(abort_action="land")))
    to_climb(m)
    m.check(obs(2.0), interrupted=True)
    t0 = m.stage_t0
    aloft = ORIGIN + np.array([0.0, 0.0, -1.0])
    actions = m.advance(obs(t0 + 3.1, pos=aloft, mode="AUTO.LOITER", armed=None))
    assert Land() in actions  # armed unknown: ask again
    m2 = machine(replace(AppConfig(), safety=SafetyConfig(abort_action="land")))
    to_climb(m2)
    m2.check(obs(2.0), interrupted=True)
    actions = m2.advance(obs(m2.stage_t0 + 3.1, pos=aloft, mode="AUTO.LOITER", armed=False))
    assert Land() not in actions
