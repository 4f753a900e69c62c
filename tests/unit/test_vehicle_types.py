"""Vehicle types: MAV_TYPE read, each firmware's mode numbers, and the mission shape, start
sequence and release mode each type is given (docs/vehicle-types-firmware.md)."""

from __future__ import annotations

import math
from typing import Any

import pytest

from gcs_alloc.errors import InputError
from gcs_alloc.mavlink_vocab import MavAutopilot, MavCmd, MavModeFlag, MavType, PlaneMode, RoverMode
from gcs_alloc.mission import EndAction, GeoPoint, MissionTemplate
from gcs_alloc.mission.planner import plan_route_mission
from gcs_alloc.mission.release import ReleaseAction, release_mode
from gcs_alloc.mission.start import flies_mission, start_steps
from gcs_alloc.mission.stored import StorageModel, storage_model_for, verify_readback
from gcs_alloc.supervisor.engine import classify_flight_mode
from gcs_alloc.vehicle_types import VehicleType, ardupilot_modes, vehicle_type_of

AP, PX4 = MavAutopilot.ARDUPILOTMEGA, MavAutopilot.PX4
A = GeoPoint(lat_deg=47.3981, lon_deg=8.5461, alt_rel_m=40.0)
B = GeoPoint(lat_deg=47.3990, lon_deg=8.5470, alt_rel_m=40.0)
START = GeoPoint(lat_deg=47.3977, lon_deg=8.5455)
RALLY = GeoPoint(lat_deg=47.3995, lon_deg=8.5440, alt_rel_m=30.0)


def plan(vehicle_type: VehicleType, autopilot: int = PX4, rally: GeoPoint | None = None,
         **template: Any) -> Any:
    return plan_route_mission(route=[("A", A), ("B", B)], start=START,
                              template=MissionTemplate(**template), autopilot=autopilot,
                              vehicle_type=vehicle_type, rally=rally)


def commands(planned: Any) -> list[str]:
    return [MavCmd(i.command).name for i in planned.items]


@pytest.mark.parametrize(("mav_type", "expected"), [
    (MavType.QUADROTOR, VehicleType.COPTER), (MavType.HEXAROTOR, VehicleType.COPTER),
    (MavType.HELICOPTER, VehicleType.COPTER), (MavType.FIXED_WING, VehicleType.PLANE),
    (MavType.GROUND_ROVER, VehicleType.ROVER), (MavType.SURFACE_BOAT, VehicleType.ROVER),
    (MavType.VTOL_QUADROTOR, VehicleType.VTOL), (MavType.VTOL_DUOROTOR, VehicleType.VTOL),
    (MavType.VTOL_RESERVED2, VehicleType.VTOL),  # 22: PX4's standard VTOL
    (MavType.GENERIC, None), (MavType.GCS, None), (MavType.SUBMARINE, None),
])
def test_mav_type_names_the_vehicle_type(mav_type: int, expected: VehicleType | None) -> None:
    assert vehicle_type_of(mav_type) == expected


def test_each_ardupilot_firmware_has_its_own_mode_numbers() -> None:
    assert ardupilot_modes(VehicleType.COPTER).auto == 3
    assert ardupilot_modes(VehicleType.PLANE).auto == PlaneMode.AUTO == 10
    assert ardupilot_modes(VehicleType.ROVER).hold == RoverMode.HOLD == 4
    assert ardupilot_modes(VehicleType.PLANE).land is None
    assert ardupilot_modes(VehicleType.VTOL).land == PlaneMode.QLAND


@pytest.mark.parametrize(("vehicle_type", "custom", "name", "manual"), [
    (VehicleType.COPTER, 10, "MODE_10", False),  # no such copter mode: unknown, never manual
    (VehicleType.PLANE, 10, "AUTO", False),
    (VehicleType.PLANE, 5, "FLY_BY_WIRE_A", True),
    (VehicleType.PLANE, 12, "LOITER", False),  # a plane's LOITER circles by itself
    (VehicleType.COPTER, 5, "LOITER", True),  # a copter's flies the sticks
    (VehicleType.ROVER, 0, "MANUAL", True),
    (VehicleType.ROVER, 4, "HOLD", False),
    (VehicleType.VTOL, 19, "QLOITER", True),
])
def test_ardupilot_modes_are_read_by_vehicle_type(vehicle_type: VehicleType, custom: int,
                                                  name: str, manual: bool) -> None:
    info = classify_flight_mode(autopilot=AP, base_mode=MavModeFlag.CUSTOM_MODE_ENABLED,
                                custom_mode=custom, vehicle_type=vehicle_type)
    assert (info.name, info.manual) == (name, manual)


def test_copter_mission_is_unchanged_by_the_new_keys() -> None:
    planned = plan(VehicleType.COPTER, loiter_time_s=5.0, loiter_radius_m=70.0)
    assert commands(planned) == ["NAV_TAKEOFF", "NAV_WAYPOINT", "NAV_WAYPOINT", "NAV_LOITER_UNLIM"]
    assert [i.param1 for i in planned.items[1:3]] == [5.0, 5.0]  # held at the waypoint
    assert planned.items[0].param1 == 0.0 and planned.items[-1].param3 == 0.0


def test_plane_takes_off_with_its_pitch_and_circles_each_task_for_its_hold() -> None:
    planned = plan(VehicleType.PLANE, autopilot=AP, loiter_time_s=20.0, loiter_radius_m=70.0,
                   takeoff_pitch_deg=12.0)
    assert commands(planned) == ["NAV_WAYPOINT", "NAV_TAKEOFF", "NAV_WAYPOINT", "NAV_LOITER_TIME",
                                 "NAV_WAYPOINT", "NAV_LOITER_TIME", "NAV_LOITER_UNLIM"]
    takeoff, wp_a, loiter_a = planned.items[1:4]
    assert takeoff.param1 == 12.0
    assert wp_a.param1 == 0.0  # an aircraft cannot wait at a waypoint
    assert (loiter_a.param1, loiter_a.param3, loiter_a.param4) == (20.0, 70.0, 0.0)
    assert (loiter_a.x, loiter_a.y, loiter_a.z) == (wp_a.x, wp_a.y, wp_a.z)
    assert planned.items[-1].param3 == 70.0  # the hold circles
    # MISSION_ITEM_REACHED of the waypoint says the task is reached: it is the task's item
    assert planned.task_seqs == (("A", 2), ("B", 4))


def test_plane_without_a_hold_flies_through_its_tasks() -> None:
    assert commands(plan(VehicleType.PLANE, autopilot=AP)) == [
        "NAV_WAYPOINT", "NAV_TAKEOFF", "NAV_WAYPOINT", "NAV_WAYPOINT", "NAV_LOITER_UNLIM"]


@pytest.mark.parametrize("end_action", [EndAction.LAND, EndAction.RALLY])
@pytest.mark.parametrize("plane_end", [EndAction.RTL, EndAction.HOLD])
def test_a_plane_told_to_land_does_its_plane_end_action(end_action: EndAction,
                                                        plane_end: EndAction) -> None:
    rally = RALLY if end_action is EndAction.RALLY else None
    planned = plan(VehicleType.PLANE, autopilot=AP, rally=rally, end_action=end_action,
                   plane_end_action=plane_end)
    assert "NAV_LAND" not in commands(planned)
    assert commands(planned)[-1] == ("NAV_RETURN_TO_LAUNCH" if plane_end is EndAction.RTL
                                     else "NAV_LOITER_UNLIM")


def test_plane_end_action_cannot_be_a_landing() -> None:
    with pytest.raises(InputError, match="plane_end_action"):
        MissionTemplate(plane_end_action=EndAction.LAND)


@pytest.mark.parametrize("bad", [-1.0, 60.0, math.nan])
def test_takeoff_pitch_is_checked(bad: float) -> None:
    with pytest.raises(InputError, match="takeoff_pitch_deg"):
        MissionTemplate(takeoff_pitch_deg=bad)


def test_vtol_takes_off_and_lands_vertically_and_circles_like_a_plane() -> None:
    planned = plan(VehicleType.VTOL, end_action=EndAction.LAND, loiter_time_s=10.0)
    assert commands(planned) == ["NAV_VTOL_TAKEOFF", "NAV_WAYPOINT", "NAV_LOITER_TIME",
                                 "NAV_WAYPOINT", "NAV_LOITER_TIME", "NAV_VTOL_LAND"]
    land = planned.items[-1]
    assert (land.x, land.y, land.z) == (B.lat_degE7, B.lon_degE7, 0.0)


@pytest.mark.parametrize("end_action", list(EndAction))
def test_rover_has_no_takeoff_and_stays_on_the_ground(end_action: EndAction) -> None:
    rally = RALLY if end_action is EndAction.RALLY else None
    planned = plan(VehicleType.ROVER, autopilot=AP, rally=rally, end_action=end_action,
                   loiter_time_s=4.0)
    names = commands(planned)
    assert "NAV_TAKEOFF" not in names and "NAV_LAND" not in names
    assert names[0] == "NAV_WAYPOINT" and planned.has_home_item  # ArduPilot's home
    assert all(i.z == 0.0 for i in planned.items[1:])
    assert [planned.items[s].param1 for _, s in planned.task_seqs] == [4.0, 4.0]
    if end_action in (EndAction.HOLD, EndAction.LAND):
        assert names[-1] == "NAV_LOITER_UNLIM"
    assert planned.items[1].current  # the first real item: the first task


def test_rover_tasks_need_no_altitude() -> None:
    low = GeoPoint(lat_deg=A.lat_deg, lon_deg=A.lon_deg, alt_rel_m=0.0)
    planned = plan_route_mission(route=[("A", low)], start=START, template=MissionTemplate(),
                                 autopilot=AP, vehicle_type=VehicleType.ROVER)
    assert commands(planned) == ["NAV_WAYPOINT", "NAV_WAYPOINT", "NAV_LOITER_UNLIM"]
    with pytest.raises(InputError, match="alt_rel_m"):
        plan_route_mission(route=[("A", low)], start=START, template=MissionTemplate(),
                           autopilot=AP, vehicle_type=VehicleType.PLANE)


@pytest.mark.parametrize("vehicle_type", list(VehicleType))
@pytest.mark.parametrize("end_action", list(EndAction))
def test_every_shape_is_one_ardupilot_accepts(vehicle_type: VehicleType,
                                             end_action: EndAction) -> None:
    """No NaN where AP_Mission::sanity_check_params refuses one (only param4 of the commands
    below may be NaN), and the type's firmware stores it by its own rules."""
    rally = RALLY if end_action is EndAction.RALLY else None
    planned = plan(vehicle_type, autopilot=AP, rally=rally, end_action=end_action,
                   loiter_time_s=8.0, loiter_radius_m=60.0)
    nan_ok_in_param4 = {MavCmd.NAV_WAYPOINT, MavCmd.NAV_LOITER_UNLIM, MavCmd.NAV_LAND,
                        MavCmd.NAV_TAKEOFF, MavCmd.NAV_VTOL_TAKEOFF, MavCmd.NAV_VTOL_LAND}
    for item in planned.items:
        params = (item.param1, item.param2, item.param3, item.param4)
        for k, p in enumerate(params):
            assert not math.isnan(p) or (k == 3 and item.command in nan_ok_in_param4), item
    mav_type = {VehicleType.COPTER: MavType.QUADROTOR, VehicleType.PLANE: MavType.FIXED_WING,
                VehicleType.VTOL: MavType.VTOL_QUADROTOR,
                VehicleType.ROVER: MavType.GROUND_ROVER}[vehicle_type]
    model = storage_model_for(AP, mav_type)
    assert model is (StorageModel.ARDUPLANE if vehicle_type in (VehicleType.PLANE,
                                                                 VehicleType.VTOL)
                     else StorageModel.ARDUPILOT)


def test_every_ardupilot_firmware_starts_in_its_own_guided() -> None:
    for vehicle_type, guided in ((VehicleType.COPTER, 4), (VehicleType.PLANE, 15),
                                 (VehicleType.ROVER, RoverMode.GUIDED)):
        steps = start_steps(autopilot=AP, armed=False, custom_mode=0, task_seq=2,
                            vehicle_type=vehicle_type)
        assert [s.name for s in steps] == ["set mode GUIDED", "arm", "start mission"]
        assert steps[0].params == (MavModeFlag.CUSTOM_MODE_ENABLED, guided)


@pytest.mark.parametrize(("vehicle_type", "auto"), [
    (VehicleType.COPTER, 3), (VehicleType.PLANE, 10), (VehicleType.ROVER, 10),
    (VehicleType.VTOL, 10)])
def test_flying_its_mission_is_auto_by_the_firmware_number(vehicle_type: VehicleType,
                                                           auto: int) -> None:
    assert flies_mission(autopilot=AP, armed=True, custom_mode=auto, vehicle_type=vehicle_type)
    other = 3 if auto == 10 else 10
    assert not flies_mission(autopilot=AP, armed=True, custom_mode=other,
                             vehicle_type=vehicle_type)
    steps = start_steps(autopilot=AP, armed=True, custom_mode=auto, task_seq=4,
                        vehicle_type=vehicle_type)
    assert [s.name for s in steps] == ["set current item 4"]


@pytest.mark.parametrize(("vehicle_type", "action", "name"), [
    (VehicleType.COPTER, ReleaseAction.HOLD, "BRAKE"),
    (VehicleType.PLANE, ReleaseAction.HOLD, "LOITER"),
    (VehicleType.PLANE, ReleaseAction.LAND, "RTL"),  # cannot land where it is
    (VehicleType.VTOL, ReleaseAction.LAND, "QLAND"),
    (VehicleType.ROVER, ReleaseAction.HOLD, "HOLD"),
    (VehicleType.ROVER, ReleaseAction.LAND, "HOLD"),
    (VehicleType.ROVER, ReleaseAction.RTL, "RTL"),
])
def test_ardupilot_release_modes_by_type(vehicle_type: VehicleType, action: ReleaseAction,
                                         name: str) -> None:
    target = release_mode(AP, action, vehicle_type)
    assert target is not None and target.name == name
    assert ardupilot_modes(vehicle_type).names[target.custom_mode] == name


def test_px4_rover_holds_when_told_to_land() -> None:
    target = release_mode(PX4, ReleaseAction.LAND, VehicleType.ROVER)
    assert target is not None and target.name == "AUTO.LOITER"
    plane = release_mode(PX4, ReleaseAction.LAND, VehicleType.PLANE)
    assert plane is not None and plane.name == "AUTO.LAND"


def test_plane_storage_verifies_its_own_shape() -> None:
    """What ArduPlane reads back of a plane mission (hold time dropped from the waypoint, the
    loiter radius of NAV_LOITER_TIME kept as a direction only) verifies as ours."""
    from gcs_alloc.mission.stored import stored_mission
    planned = plan(VehicleType.PLANE, autopilot=AP, loiter_time_s=20.0, loiter_radius_m=70.0)
    back = stored_mission(planned.items, StorageModel.ARDUPLANE)
    assert back[3].param3 == 1.0  # NAV_LOITER_TIME: only the direction (clockwise) survives
    assert verify_readback(planned.items, back, model=StorageModel.ARDUPLANE) == []


def test_px4_fixed_wing_missions_end_with_a_landing_pattern_at_home() -> None:
    """PX4 refuses a fixed-wing mission without a landing (MIS_TKO_LAND_REQ 2): after the
    hold, or as the return, it lands at home along a glide no steeper than FW_LND_ANG."""
    from gcs_alloc.geo import LocalFrame

    def _offset_m(origin: GeoPoint, to: GeoPoint) -> tuple[float, float]:
        east, north, _ = LocalFrame(lat_deg=origin.lat_deg, lon_deg=origin.lon_deg,
                                    alt_m=0.0).to_enu_m(to.lat_deg, to.lon_deg, 0.0)
        return float(east), float(north)
    hold = plan(VehicleType.PLANE, takeoff_pitch_deg=12.0)
    assert commands(hold) == ["NAV_TAKEOFF", "NAV_WAYPOINT", "NAV_WAYPOINT", "NAV_LOITER_UNLIM",
                              "DO_LAND_START", "NAV_WAYPOINT", "NAV_LAND"]
    assert hold.items[0].param1 == 0.0  # PX4 keeps no takeoff pitch: not sent
    land_start, approach, land = hold.items[-3:]
    assert land_start.frame == 2  # MISSION: PX4 refuses DO_LAND_START in a global frame
    assert (land.x, land.y, land.z) == (START.lat_degE7, START.lon_degE7, 0.0)
    east, north = _offset_m(START, GeoPoint(lat_deg=approach.lat_deg, lon_deg=approach.lon_deg))
    to_b = _offset_m(START, B)
    glide = math.degrees(math.atan2(approach.z, math.hypot(east, north)))
    assert 3.9 < glide < 4.1 and approach.z == B.alt_rel_m
    assert east * to_b[1] - north * to_b[0] == pytest.approx(0.0, abs=1.0)  # on home -> B
    assert east * to_b[0] + north * to_b[1] > 0
    rtl = plan(VehicleType.PLANE, end_action=EndAction.RTL)
    assert commands(rtl)[-4:] == ["NAV_WAYPOINT", "DO_LAND_START", "NAV_WAYPOINT", "NAV_LAND"]
    assert "NAV_RETURN_TO_LAUNCH" not in commands(rtl)
    vtol = plan(VehicleType.VTOL)
    assert commands(vtol)[-2:] == ["NAV_LOITER_UNLIM", "NAV_VTOL_LAND"]
    ardu = plan(VehicleType.PLANE, autopilot=AP)  # ArduPlane refuses to arm with DO_LAND_START
    assert "DO_LAND_START" not in commands(ardu) and commands(ardu)[-1] == "NAV_LOITER_UNLIM"
    assert ardu.items[1].param1 == 15.0  # its takeoff pitch (seq 0 is home)
