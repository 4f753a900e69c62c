"""StartupGate (the startup reads, the first decision's wait) and route_in (a read-back's tasks).

A hand-advanced clock; mission items carry pymavlink's own MAV_CMD numbers.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs_alloc.mission.items import MissionItem
from gcs_alloc.supervisor.policy import StartupPolicy
from gcs_alloc.supervisor.startup import StartupGate, StartupVerdict, route_in

WAYPOINT, TAKEOFF = mavlink2.MAV_CMD_NAV_WAYPOINT, mavlink2.MAV_CMD_NAV_TAKEOFF
POLICY = StartupPolicy(read_missions_first=True, settle_s=1.0, max_wait_s=5.0)


def test_each_vehicle_is_read_once_then_ready_and_only_fleet_members_are_read():
    gate = StartupGate(POLICY, fleet={1, 2})
    assert gate.begin_read(1) is True
    assert gate.begin_read(1) is None  # being read
    assert not gate.is_ready(1)
    gate.read_done(1)
    assert gate.is_ready(1) and gate.ready == frozenset({1})
    assert gate.begin_read(1) is None  # ready: never read again
    assert gate.begin_read(3) is None and not gate.is_ready(3)  # not of the fleet


def test_with_no_read_first_a_vehicle_is_ready_at_once():
    gate = StartupGate(StartupPolicy(read_missions_first=False))
    assert gate.begin_read(4) is False
    assert gate.is_ready(4)
    assert gate.begin_read(4) is None


def test_a_configured_fleet_waits_for_every_member_ready_and_eligible_until_the_deadline():
    gate = StartupGate(POLICY, fleet={1, 2})
    assert gate.may_decide(0.0, {1}) == StartupVerdict(decide=False)  # nobody heard yet
    gate.heard(1.0)
    gate.heard(2.0)  # the first one counts
    for sysid in (1, 2):
        gate.begin_read(sysid)
    gate.read_done(1)
    # First eligible at 3.0: the deadline is max(1.0, 3.0) + 5.0.
    assert gate.may_decide(3.0, {1}) == StartupVerdict(decide=False, wake_at_s=8.0)
    gate.read_done(2)
    assert gate.may_decide(4.0, {1}) == StartupVerdict(decide=False, wake_at_s=8.0)
    assert gate.may_decide(4.5, {1, 2}) == StartupVerdict(decide=True, wake_at_s=8.0)
    assert gate.may_decide(8.0, {1}) == StartupVerdict(decide=True)  # the deadline: go


def test_discovery_settles_then_waits_for_the_reads_and_every_ready_vehicle_positioned():
    gate = StartupGate(POLICY)
    gate.heard(10.0)
    gate.begin_read(1)
    gate.begin_read(2)
    assert gate.may_decide(10.5, {1, 2}) == StartupVerdict(decide=False, wake_at_s=11.0)
    assert gate.may_decide(11.0, {1, 2}) == StartupVerdict(decide=False, wake_at_s=15.5)
    gate.read_done(1)
    gate.read_done(2)
    assert gate.may_decide(12.0, {1}) == StartupVerdict(decide=False, wake_at_s=15.5)
    assert gate.may_decide(12.0, {1, 2, 3}) == StartupVerdict(decide=True, wake_at_s=15.5)
    assert gate.may_decide(15.5, set()).decide


def waypoint(seq: int, lat_deg: float, lon_deg: float, alt_rel_m: float) -> MissionItem:
    return MissionItem(seq=seq, frame=mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT, command=WAYPOINT,
                       x=round(lat_deg * 1e7), y=round(lon_deg * 1e7), z=alt_rel_m)


PLACES = {"a": (47.0, 8.0, 10.0), "b": (47.001, 8.001, 20.0)}


def test_route_in_reads_the_tasks_of_the_waypoints_in_order_past_home_and_takeoff():
    home = waypoint(0, 47.0, 8.0, 10.0)  # at task a's place, but ArduPilot's home
    takeoff = MissionItem(seq=1, frame=mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT, command=TAKEOFF,
                          x=470000000, y=80000000, z=10.0)
    items = [home, takeoff, waypoint(2, 47.001, 8.001, 20.0), waypoint(3, 47.0000001, 8.0, 10.04)]
    assert route_in(items, PLACES, home_first=True) == ("b", "a")
    assert route_in(items, PLACES, home_first=False) == ("a", "b", "a")


def test_route_in_is_empty_for_a_waypoint_at_no_tasks_place():
    assert route_in([waypoint(0, 47.0000002, 8.0, 10.0)], PLACES, home_first=False) == ()
    assert route_in([waypoint(0, 47.0, 8.0, 10.06)], PLACES, home_first=False) == ()  # 6 cm up
    assert route_in([waypoint(0, 47.001, 8.001, 20.0), waypoint(1, 46.0, 8.0, 10.0)], PLACES,
                    home_first=False) == ()
    assert route_in([waypoint(0, 47.0, 8.0, 10.0)], {"b": PLACES["b"]}, home_first=False) == ()
