"""A fixed-wing's turning radius in the allocation: the cost model the problem gets, the plan it
changes, the log's record of it, and the heading read from the telemetry."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gcs_alloc.alloc import Problem, Task, Vehicle
from gcs_alloc.alloc.costs import DistanceCost, TravelTimeCost, TurningDistanceCost, make_cost
from gcs_alloc.alloc.turning import TurningTimeCost, turning_path_length_m
from gcs_alloc.errors import InputError
from gcs_alloc.supervisor.engine import AllocationEngine, EngineConfig, TaskSpec, VehicleInput

COV = np.eye(2) * 1.0


def problem(radius: float, heading: float | None = 0.0) -> Problem:
    # A plane at the origin heading east; a copter 60 m east of it. Task A 50 m behind the
    # plane, task B 150 m ahead of it.
    return Problem.build(
        [Vehicle(id="plane", position_m=np.zeros(2), covariance_m2=COV, speed_m_s=20.0,
                 heading_rad=heading, turn_radius_m=radius),
         Vehicle(id="copter", position_m=np.array([60.0, 0.0]), covariance_m2=COV,
                 speed_m_s=10.0)],
        [Task(id="A", position_m=np.array([-50.0, 0.0])),
         Task(id="B", position_m=np.array([150.0, 0.0]))])


def test_a_problem_without_turns_keeps_the_straight_models() -> None:
    p = problem(radius=0.0)
    assert p.turn_radius_m is None and p.heading_rad is None
    assert isinstance(make_cost("distance", p), DistanceCost)
    assert isinstance(make_cost("travel_time", p), TravelTimeCost)
    no_heading = problem(radius=50.0, heading=None)  # nothing to turn from: a straight line
    assert no_heading.turn_radius_m is None


def test_a_plane_costs_its_turning_path_and_a_copter_its_straight_line() -> None:
    p = problem(radius=50.0)
    dist = make_cost("distance", p)
    time = make_cost("travel_time", p)
    assert isinstance(dist, TurningDistanceCost) and dist.name == "distance"
    assert isinstance(time, TurningTimeCost) and time.name == "travel_time"
    c = dist(p.vehicle_mean_m, p.task_mean_m)
    behind = float(turning_path_length_m(-50.0, 0.0, 0.0, 50.0))
    assert c[0, 0] == pytest.approx(behind) and behind > 250.0  # turn round: ~285 m
    assert c[0, 1] == pytest.approx(150.0)  # straight ahead
    assert c[1].tolist() == pytest.approx([110.0, 90.0])  # the copter's straight lines
    t = time(p.vehicle_mean_m, p.task_mean_m)
    assert t[0].tolist() == pytest.approx([behind / 20.0, 7.5])
    assert t[1].tolist() == pytest.approx([11.0, 9.0])


def test_turning_changes_the_plan() -> None:
    def plan(radius: float) -> dict[int, str]:
        engine = AllocationEngine(EngineConfig(min_dwell_s=0.0), [
            TaskSpec(id="A", name="A", enu_m=np.array([-50.0, 0.0, 0.0])),
            TaskSpec(id="B", name="B", enu_m=np.array([150.0, 0.0, 0.0]))])
        fleet = [VehicleInput(sysid=1, mean_enu_m=np.zeros(3), cov_enu_m2=np.eye(3),
                              covariance_source="gps", heading_rad=0.0, turn_radius_m=radius),
                 VehicleInput(sysid=2, mean_enu_m=np.array([60.0, 0.0, 0.0]),
                              cov_enu_m2=np.eye(3), covariance_source="gps")]
        return dict(engine.decide(0.0, fleet, "first").plan)

    # Straight lines: the plane to A (50 m) and the copter to B (90 m), 140 m; but the plane
    # must turn round for A (~285 m): B for the plane (150 m) and A for the copter (110 m).
    assert plan(0.0) == {1: "A", 2: "B"}
    assert plan(50.0) == {1: "B", 2: "A"}


@pytest.mark.parametrize("bad", [-1.0, math.nan, math.inf])
def test_a_bad_radius_names_the_vehicle(bad: float) -> None:
    with pytest.raises(InputError, match="'plane': turn_radius_m"):
        problem(radius=bad)


def test_the_heading_is_the_course_when_moving_else_the_nose() -> None:
    from types import SimpleNamespace

    from gcs_alloc.supervisor.eligibility import travel_heading_rad
    moving = SimpleNamespace(velocity_enu_m_s=np.array([0.0, 15.0, 0.0]), heading_deg=45.0)
    assert travel_heading_rad(moving) == pytest.approx(math.pi / 2)  # north, whatever the nose
    still = SimpleNamespace(velocity_enu_m_s=np.array([0.1, 0.0, 0.0]), heading_deg=90.0)
    assert travel_heading_rad(still) == pytest.approx(0.0)  # compass east = ENU 0
    unknown = SimpleNamespace(velocity_enu_m_s=np.zeros(3), heading_deg=None)
    assert travel_heading_rad(unknown) is None
