"""Task -> mission items: template, ArduPilot home item, exactly one current item."""

from __future__ import annotations

import math
from typing import Any

import pytest

from gcs_alloc.errors import InputError
from gcs_alloc.mission import (
    EndAction,
    GeoPoint,
    MavAutopilot,
    MavCmd,
    MavFrame,
    MavMissionType,
    MissionTemplate,
    plan_task_mission,
)

TASK = GeoPoint(lat_deg=47.3981234, lon_deg=8.5461234, alt_rel_m=25.0)
START = GeoPoint(lat_deg=47.3977, lon_deg=8.5455, alt_rel_m=0.0)


RALLY = GeoPoint(lat_deg=47.3990001, lon_deg=8.5440001, alt_rel_m=15.0)


def plan(autopilot: int = MavAutopilot.PX4, **template: Any) -> Any:
    rally = RALLY if template.get("end_action") is EndAction.RALLY else None
    return plan_task_mission(
        task=TASK, start=START, template=MissionTemplate(**template), autopilot=autopilot,
        rally=rally)


def test_px4_mission_is_takeoff_task_hold_with_template_values() -> None:
    planned = plan(takeoff_alt_rel_m=12.0, acceptance_radius_m=3.0, loiter_time_s=7.0)
    items = planned.items
    assert [i.command for i in items] == [
        MavCmd.NAV_TAKEOFF,
        MavCmd.NAV_WAYPOINT,
        MavCmd.NAV_LOITER_UNLIM,
    ]
    assert [i.seq for i in items] == [0, 1, 2]
    assert not planned.has_home_item
    takeoff, task, hold = items
    assert (takeoff.x, takeoff.y, takeoff.z) == (473_977_000, 85_455_000, 12.0)
    assert planned.task_seq == 1 and task is items[planned.task_seq]
    assert (task.x, task.y, task.z) == (473_981_234, 85_461_234, 25.0)
    assert (task.param1, task.param2) == (7.0, 3.0)  # hold time s, acceptance radius m
    assert (hold.x, hold.y, hold.z) == (task.x, task.y, task.z)
    assert all(i.frame == MavFrame.GLOBAL_RELATIVE_ALT_INT for i in items)
    assert all(i.mission_type == MavMissionType.MISSION and i.autocontinue for i in items)


@pytest.mark.parametrize(
    "autopilot", [MavAutopilot.PX4, MavAutopilot.GENERIC, MavAutopilot.ARDUPILOTMEGA]
)
@pytest.mark.parametrize("end_action", list(EndAction))
def test_exactly_one_item_is_current_and_it_is_the_first_real_one(
    autopilot: int, end_action: EndAction
) -> None:
    planned = plan(autopilot, end_action=end_action)
    current = [i.seq for i in planned.items if i.current]
    assert current == [1 if planned.has_home_item else 0]
    assert [i.seq for i in planned.items] == list(range(len(planned.items)))


def test_ardupilot_gets_a_home_item_at_seq_0() -> None:
    home = GeoPoint(lat_deg=47.39, lon_deg=8.54)
    planned = plan_task_mission(
        task=TASK,
        start=START,
        template=MissionTemplate(),
        autopilot=MavAutopilot.ARDUPILOTMEGA,
        home=home,
        home_alt_amsl_m=488.0,
    )
    first = planned.items[0]
    assert planned.has_home_item
    assert (first.command, first.frame) == (MavCmd.NAV_WAYPOINT, MavFrame.GLOBAL_INT)
    assert (first.x, first.y, first.z, first.current) == (473_900_000, 85_400_000, 488.0, False)
    assert planned.items[1].command == MavCmd.NAV_TAKEOFF
    assert planned.task_seq == 2 and planned.items[2].x == 473_981_234


def test_home_defaults_to_the_start_position() -> None:
    first = plan(MavAutopilot.ARDUPILOTMEGA).items[0]
    assert (first.x, first.y) == (START.lat_degE7, START.lon_degE7)


def test_end_actions() -> None:
    rtl = plan(end_action=EndAction.RTL).items[-1]
    assert (rtl.command, rtl.frame) == (MavCmd.NAV_RETURN_TO_LAUNCH, MavFrame.MISSION)
    land = plan(end_action=EndAction.LAND).items[-1]
    assert land.command == MavCmd.NAV_LAND and (land.x, land.y, land.z) == (
        473_981_234,
        85_461_234,
        0.0,
    )


def test_rally_flies_to_the_rally_point_and_lands_there() -> None:
    from gcs_alloc.mission.planner import plan_route_mission

    rally = RALLY
    template = MissionTemplate(end_action=EndAction.RALLY)
    planned = plan_route_mission(route=[("T", TASK)], start=START, template=template,
                                 autopilot=MavAutopilot.PX4, rally=rally,
                                 home_via=[(47.3985, 8.5450)])
    *_, via, to, land = planned.items
    assert [i.command for i in (via, to, land)] == [MavCmd.NAV_WAYPOINT, MavCmd.NAV_WAYPOINT,
                                                    MavCmd.NAV_LAND]
    assert (via.x, via.y, via.z) == (473_985_000, 85_450_000, 15.0), "the way round first"
    assert (to.x, to.y, to.z, to.param1) == (473_990_001, 85_440_001, 15.0, 0.0)
    assert (land.x, land.y, land.z) == (473_990_001, 85_440_001, 0.0)
    assert planned.task_seqs == (("T", 1),), "neither is a task"
    low = plan_route_mission(route=[("T", TASK)], start=START, template=template,
                             autopilot=MavAutopilot.PX4,
                             rally=GeoPoint(lat_deg=47.399, lon_deg=8.544, alt_rel_m=0.0))
    assert low.items[-2].z == TASK.alt_rel_m, "a rally point on the ground: flown at the task's"
    with pytest.raises(InputError, match="rally point goes with end_action rally"):
        plan_route_mission(route=[("T", TASK)], start=START, template=template,
                           autopilot=MavAutopilot.PX4)
    with pytest.raises(InputError, match="rally point goes with end_action rally"):
        plan_route_mission(route=[("T", TASK)], start=START, template=MissionTemplate(),
                           autopilot=MavAutopilot.PX4, rally=rally)


def test_takeoff_can_be_left_out() -> None:
    planned = plan(include_takeoff=False)
    assert [i.command for i in planned.items] == [MavCmd.NAV_WAYPOINT, MavCmd.NAV_LOITER_UNLIM]
    assert planned.task_seq == 0 and planned.items[0].current


def test_yaw_is_left_to_the_vehicle() -> None:
    takeoff, task, _ = plan().items
    assert math.isnan(takeoff.param4) and math.isnan(task.param4)


@pytest.mark.parametrize(
    ("build", "message"),
    [
        (lambda: GeoPoint(lat_deg=91.0, lon_deg=0.0), "lat_deg"),
        (lambda: GeoPoint(lat_deg=0.0, lon_deg=-181.0), "lon_deg"),
        (lambda: GeoPoint(lat_deg=math.nan, lon_deg=0.0), "lat_deg"),
        (lambda: GeoPoint(lat_deg=0.0, lon_deg=0.0, alt_rel_m=math.inf), "alt_rel_m"),
        (lambda: MissionTemplate(takeoff_alt_rel_m=0.0), "takeoff_alt_rel_m"),
        (lambda: MissionTemplate(acceptance_radius_m=-1.0), "acceptance_radius_m"),
        (lambda: MissionTemplate(loiter_time_s=-0.5), "loiter_time_s"),
        (lambda: MissionTemplate(end_action="rtl"), "end_action"),  # type: ignore[arg-type]
        (
            lambda: plan_task_mission(
                task=GeoPoint(lat_deg=1.0, lon_deg=1.0, alt_rel_m=0.0),
                start=START,
                template=MissionTemplate(),
                autopilot=12,
            ),
            "alt_rel_m",
        ),
    ],
)
def test_bad_input_names_the_field(build: Any, message: str) -> None:
    with pytest.raises(InputError, match=message):
        build()
