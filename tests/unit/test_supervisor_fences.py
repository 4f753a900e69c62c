"""Fences respected (issue 22): a task inside a fence is refused and said so once, a leg that
would cross one is costed and flown the way round (``crossing = "around"``) or not planned
(``"forbid"``), a pass-through waypoint marks no task done, and a fenced decision replays
identically. End to end on the mock fleet: test_daemon_fences.
"""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2
from supervisor_shell import (
    ARDUPILOT,
    FRAME,
    PX4,
    FakeVehicle,
    Shell,
    geo_task,
    settings,
    waypoint_seq,
)
from test_supervisor_release import T1 as NEAR
from test_supervisor_release import flying

from gcs_alloc.daemon.settings import Fence, FencePolicy
from gcs_alloc.geofence import FenceRules, FenceSet, FenceShape, to_shapes
from gcs_alloc.mcaplog import topics
from gcs_alloc.mcaplog.records import read_allocation_input, read_decision_record
from gcs_alloc.mission.planner import EndAction, GeoPoint, MissionTemplate, plan_route_mission
from gcs_alloc.replay.compare import Status, replay_decision
from gcs_alloc.supervisor import actions as act
from gcs_alloc.supervisor.engine import EngineConfig
from gcs_alloc.supervisor.route_log import replay_route_record
from gcs_alloc.supervisor.routing import RoutePolicy

MARGIN_M = 5.0
# A wall across vehicle 1's straight way north to T1; an airport with T3 inside.
WALL_EN = [(-40.0, 80.0), (40.0, 80.0), (40.0, 120.0), (-40.0, 120.0)]
AIRPORT_EN = [(250.0, 250.0), (350.0, 250.0), (350.0, 350.0), (250.0, 350.0)]
T1 = geo_task("T1", 0, 200)
T3 = geo_task("T3", 300, 300)


def fence(name: str, vertices_en: list[tuple[float, float]]) -> Fence:
    polygon = tuple(FRAME.to_geodetic((e, n, 0.0))[:2] for e, n in vertices_en)
    return Fence(kind="exclusion", polygon=polygon, name=name, source="test")


FENCES = (fence("wall", WALL_EN), fence("airport", AIRPORT_EN))


def fleet(tasks=(T1,), vehicles=((1, (0.0, 0.0, 0.0)),), crossing: str = "around",
          **kw) -> Shell:
    kw.setdefault("fences", FENCES)
    sh = Shell(settings(tasks, fleet=frozenset(s for s, _ in vehicles),
                        fence_policy=FencePolicy(margin_m=MARGIN_M, crossing=crossing), **kw),
               [FakeVehicle(s, enu, autopilot=PX4) for s, enu in vehicles])
    sh.through_startup()
    return sh


def enu(it) -> tuple[float, float]:
    e, n, _ = FRAME.to_enu_m(it.x * 1e-7, it.y * 1e-7, FRAME.alt_m)
    return float(e), float(n)


def grown_wall() -> FenceSet:
    # A hair under the margin: the waypoints are rounded to 1e-7 degree (~1 cm).
    return FenceSet([FenceShape.from_vertices("exclusion", WALL_EN, name="wall")],
                    margin_m=MARGIN_M - 0.05)


def test_to_shapes_puts_each_vertex_and_centre_in_the_frame() -> None:
    circle = Fence(kind="inclusion", center=FRAME.to_geodetic((10.0, -20.0, 0.0))[:2],
                   radius_m=500.0, name="site")
    wall, site = to_shapes(FRAME, (FENCES[0], circle))
    assert np.allclose(wall.polygon, WALL_EN, atol=1e-6) and wall.name == "wall"
    assert site.kind == "inclusion" and site.radius_m == 500.0
    assert np.allclose(site.center, (10.0, -20.0), atol=1e-6)


def test_a_task_inside_an_exclusion_zone_is_refused_and_told_once() -> None:
    sh = fleet(tasks=(T1, T3))
    assert [e["details"] for e in sh.events("task_refused")] == [
        {"task_id": "T3", "reason": "inside exclusion zone 'airport'"}]
    told = [a.text for a in sh.actions(act.Tell) if "refused" in a.text]
    assert told == ["gcs-alloc: T3 refused: inside exclusion zone 'airport'"]
    assert sh.sup.status()["tasks_refused"] == {"T3": "inside exclusion zone 'airport'"}
    assert sh.sup.engine.plan == {1: "T1"}, "the rest is planned normally"
    sh.sup.reload([T1, T3], sh.now)
    sh.run(12.0, 0.5, 1)
    assert len(sh.events("task_refused")) == 1
    assert [a.text for a in sh.actions(act.Tell) if "refused" in a.text] == told


@pytest.mark.parametrize("end_action", [EndAction.HOLD, EndAction.RTL])
def test_a_blocked_leg_is_flown_round_the_grown_zone(end_action: EndAction) -> None:
    sh = fleet(template=MissionTemplate(end_action=end_action))
    [up] = sh.uploads(1)
    items = up.items
    assert sh.sup.engine.plan == {1: "T1"}
    seq = waypoint_seq(items, T1)
    waypoints = [it for it in items if it.command == mavlink2.MAV_CMD_NAV_WAYPOINT]
    passing = [it for it in waypoints if it.seq < seq]
    assert len(passing) == 2 and all(it.param1 == 0.0 and it.z == T1.alt_rel_m
                                     for it in passing)
    # From where the vehicle is, through every item with a place, and home for RTL.
    points = [(0.0, 0.0)] + [enu(it) for it in waypoints]
    if end_action is EndAction.RTL:
        assert items[-1].command == mavlink2.MAV_CMD_NAV_RETURN_TO_LAUNCH
        points.append((0.0, 0.0))
    wall = grown_wall()
    for a, b in itertools.pairwise(points):
        assert not wall.crosses(a, b), (a, b)
    # The decision costs the way round, not the straight line.
    [row] = sh.sup.last_decision.rows
    assert row.expected_cost > 200.0 + 20.0


def test_forbid_gives_the_task_to_the_vehicle_whose_way_is_clear() -> None:
    both = ((1, (0.0, 0.0, 0.0)), (2, (150.0, 0.0, 0.0)))
    assert fleet(vehicles=both).sup.engine.plan == {1: "T1"}, "round the wall is shorter"
    sh = fleet(vehicles=both, crossing="forbid")
    assert sh.sup.engine.plan == {2: "T1"}
    [up] = sh.uploads()
    assert up.sysid == 2
    assert [it.seq for it in up.items if it.command == mavlink2.MAV_CMD_NAV_WAYPOINT] == \
        [waypoint_seq(up.items, T1)], "a clear leg has no pass-through waypoint"


def test_a_task_no_vehicle_may_reach_is_reported() -> None:
    sh = fleet(crossing="forbid")
    assert sh.sup.engine.plan == {}
    [ev] = sh.events("route_left_out")
    assert ev["details"]["tasks"] == ["T1"]
    assert any("T1 left out: no way there keeps clear of the fences" in a.text
               for a in sh.actions(act.Tell))


def test_reaching_a_pass_through_waypoint_marks_no_task_done() -> None:
    sh = fleet()
    sh.answer(act.Upload)
    v1 = sh.vehicles[1]
    seq = waypoint_seq(v1.mission, T1)
    planned = sh.sup.missions[1].planned
    assert planned is not None and planned.start_seq < seq
    for s in range(planned.start_seq, seq):
        sh.receive(v1.item_reached(s))
        sh.settle()
    assert sh.sup.engine.done_tasks == {} and sh.events("task_item_reached") == []
    sh.receive(v1.item_reached(seq))
    sh.settle()
    assert "T1" in sh.sup.engine.done_tasks
    assert [e["details"]["seq"] for e in sh.events("task_item_reached")] == [seq]


def test_a_flying_vehicle_replanned_goes_round_from_where_it_is() -> None:
    plan = plan_route_mission(
        route=[("T1", GeoPoint(lat_deg=T1.lat_deg, lon_deg=T1.lon_deg, alt_rel_m=10.0))],
        start=GeoPoint(lat_deg=T1.lat_deg, lon_deg=T1.lon_deg), template=MissionTemplate(),
        autopilot=PX4, from_first_task=True, via={"T1": ((T1.lat_deg, T1.lon_deg + 1e-4),)})
    assert plan.resume_seq == 1 and plan.task_seq == 2 and plan.items[1].current
    sh = fleet()
    sh.answer(act.Upload)
    v1 = sh.vehicles[1]
    v1.enu_m, v1.armed = (-60.0, 60.0, 10.0), True  # west of the wall's corner, flying
    sh.sup.reload([geo_task("T1", 0.0, 210.0)], sh.now)  # moved: its mission is made again
    mark = sh.mark()
    sh.run(12.0, 0.5, 1)
    [up] = sh.uploads(1, since=mark)
    points = [(-60.0, 60.0)] + [enu(it) for it in up.items
                                if it.command == mavlink2.MAV_CMD_NAV_WAYPOINT]
    wall = grown_wall()
    assert all(not wall.crosses(a, b) for a, b in itertools.pairwise(points))
    assert sh.sup.missions[1].task_seq == sh.sup.missions[1].planned.start_seq


def _records(sh: Shell, topic: str) -> list[dict]:
    return [json.loads(json.dumps(a.message)) for a in sh.log
            if isinstance(a, act.Record) and a.topic.name == topic]


@pytest.mark.parametrize("crossing", ["around", "forbid"])
def test_a_fenced_decision_replays_identically(crossing: str) -> None:
    both = ((1, (0.0, 0.0, 0.0)), (2, (150.0, 0.0, 0.0)))
    sh = fleet(tasks=(T1, geo_task("T2", 120, 30)), vehicles=both, crossing=crossing)
    inputs = _records(sh, topics.ALLOCATION_INPUT.name)
    decisions = _records(sh, topics.DECISION.name)
    assert inputs and inputs[0]["fences"]["crossing"] == crossing
    assert inputs[0]["fences"]["shapes"][0]["name"] == "wall"
    for raw_in, raw_dec in zip(inputs, decisions, strict=True):
        inp = read_allocation_input(raw_in)
        assert isinstance(inp.fences, FenceRules)
        got = replay_decision(inp, read_decision_record(raw_dec))
        assert got.status is Status.IDENTICAL, got.differences
    # Without its fences the same input decides otherwise (the replay does use them).
    if crossing == "around":
        bare = dict(inputs[0])
        del bare["fences"]
        got = replay_decision(read_allocation_input(bare), read_decision_record(decisions[0]))
        assert got.status is not Status.IDENTICAL


def test_fenced_routes_go_round_and_replay_bit_for_bit() -> None:
    routes = EngineConfig(replan_period_s=5.0, min_dwell_s=0.0, min_improvement=0.05,
                          routes=RoutePolicy(enabled=True))
    tasks = (T1, geo_task("T2", 0, 40), geo_task("T4", 60, 200))
    sh = fleet(tasks=tasks, engine=routes)
    assert set(sh.sup.engine.routes[1]) == {"T1", "T2", "T4"}
    [up] = sh.uploads(1)
    points = [(0.0, 0.0)] + [enu(it) for it in up.items
                             if it.command == mavlink2.MAV_CMD_NAV_WAYPOINT]
    wall = grown_wall()
    assert all(not wall.crosses(a, b) for a, b in itertools.pairwise(points))
    [rec] = _records(sh, topics.ROUTES.name)
    assert rec["fences"]["crossing"] == "around"
    assert replay_route_record(rec) == []
    changed = dict(rec)
    del changed["fences"]
    assert replay_route_record(changed) != [], "the legs' detours are in the logged costs"


def test_fences_changed_on_reload_send_a_flying_vehicle_round_the_new_zone() -> None:
    """A no-fly zone drawn while a vehicle flies straight through where it now is: told, and
    its mission is made again round the zone from where the vehicle is; every decision, before
    and after, replays with the fences it was made with."""
    sh = fleet(tasks=(T1,))
    sh.sup.reload([T1], sh.now, fences=())  # no fence at all: the straight way
    sh.run(12.0, 0.5, 1)
    sh.answer(act.Upload)
    v1 = sh.vehicles[1]
    straight = [it for it in v1.mission if it.command == mavlink2.MAV_CMD_NAV_WAYPOINT]
    assert len(straight) == 1, "no fence: no pass-through waypoint"
    assert sh.sup.status()["tasks_refused"] == {}
    v1.enu_m, v1.armed = (0.0, 30.0, 10.0), True  # flying north, the wall ahead
    mark = sh.mark()
    sh.sup.reload([T1], sh.now, fences=(FENCES[0],))
    sh.run(12.0, 0.5, 1)
    cleared, ev = sh.events("fences_changed")
    assert (cleared["details"], ev["details"]) == ({"fences": []}, {"fences": ["wall"]})
    assert "gcs-alloc: fences changed (0 -> 1): re-planning" in [
        a.text for a in sh.actions(act.Tell)]
    [up] = sh.uploads(1, since=mark)
    points = [(0.0, 30.0)] + [enu(it) for it in up.items
                              if it.command == mavlink2.MAV_CMD_NAV_WAYPOINT]
    assert len(points) > 2, "round the wall by pass-through waypoints"
    wall = grown_wall()
    assert all(not wall.crosses(a, b) for a, b in itertools.pairwise(points)), points
    inputs = _records(sh, topics.ALLOCATION_INPUT.name)
    assert "fences" not in inputs[0] or inputs[0]["fences"]["shapes"][0]["name"] == "wall"
    assert inputs[-1]["fences"]["shapes"][0]["name"] == "wall"
    for raw_in, raw_dec in zip(inputs, _records(sh, topics.DECISION.name), strict=True):
        got = replay_decision(read_allocation_input(raw_in), read_decision_record(raw_dec))
        assert got.status is Status.IDENTICAL, got.differences


@pytest.mark.parametrize("autopilot", [ARDUPILOT, PX4], ids=["ardupilot", "px4"])
def test_a_new_zone_round_the_task_being_flown_refuses_it_and_releases_the_vehicle(autopilot):
    sh = flying(autopilot)
    assert sh.sup.claims.claimant("T1") == 1
    mark = sh.mark()
    tower = fence("tower", [(-30.0, -40.0), (10.0, -40.0), (10.0, -15.0), (-30.0, -15.0)])
    sh.sup.reload([NEAR], sh.now, fences=(tower,))
    sh.telemetry()
    sh.tick()
    assert sh.sup.status()["tasks_refused"] == {"T1": "inside exclusion zone 'tower'"}
    assert any("T1 refused: inside exclusion zone 'tower'" in a.text
               for a in sh.actions(act.Tell, mark))
    [job] = sh.open_jobs(act.Exchange, sysid=1, what="release")
    sh.drive(job)
    [released] = sh.events("vehicle_released", mark)
    assert released["details"]["tasks"] == ["T1"]
    assert sh.sup.engine.plan == {} and sh.sup.claims.all() == {}


def test_rally_ends_at_the_rally_point_nearest_by_the_way_round() -> None:
    """``end_action = "rally"``: after its task the vehicle lands at the rally point nearest it
    by the way that keeps clear of the fences: the one east (150 m, clear), not the one south
    (140 m straight, but behind the wall: ~165 m round it)."""
    from gcs_alloc.daemon.settings import RallyPoint

    def rally(e: float, n: float) -> RallyPoint:
        lat, lon, _ = FRAME.to_geodetic((e, n, 0.0))
        return RallyPoint(lat_deg=lat, lon_deg=lon, alt_rel_m=12.0)

    south, east = rally(0.0, 60.0), rally(150.0, 200.0)
    template = MissionTemplate(end_action=EndAction.RALLY)
    sh = fleet(template=template, rally=(south, east))
    [up] = sh.uploads(1)
    *_, to, land = up.items
    assert land.command == mavlink2.MAV_CMD_NAV_LAND and to.command == mavlink2.MAV_CMD_NAV_WAYPOINT
    assert enu(land) == pytest.approx((150.0, 200.0), abs=0.05) and enu(to) == enu(land)
    assert to.z == 12.0 and land.z == 0.0
    plain = fleet(template=template, rally=(south, east), fences=())
    [up] = plain.uploads(1)
    assert enu(up.items[-1]) == pytest.approx((0.0, 60.0), abs=0.05), "no fence: the straight"


def test_with_routes_a_task_no_way_reaches_is_said_to_be_the_fences_doing() -> None:
    """A required task the routes leave out because no leg to it may be flown (``forbid``, the
    wall across every way) is told as the fences' doing, not as a battery's."""
    routes = EngineConfig(replan_period_s=5.0, min_dwell_s=0.0, min_improvement=0.05,
                          routes=RoutePolicy(enabled=True))
    sh = fleet(crossing="forbid", engine=routes)
    [ev] = sh.events("route_left_out")
    assert "no vehicle's way to T1 keeps clear of the fences" in ev["message"], ev
    assert "come home with its reserve" not in ev["message"]
