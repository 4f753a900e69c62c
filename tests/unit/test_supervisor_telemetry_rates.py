"""Telemetry that follows the decision, in the supervisor with the clock in the test's hands: a
contested vehicle is raised and a settled one lowered after each decision (logged as
``telemetry_rates``), with hysteresis; only a rate that changed is asked (SET_MESSAGE_INTERVAL),
never one the vehicle refused; a vehicle flying its mission keeps the position rate its arrival
check needs; off, nothing changes.

The fake vehicles send GLOBAL_POSITION_INT only: their covariance is the registry's default,
10 m 1-sigma per horizontal axis, so two vehicles about as far from two tasks are contested and a
vehicle 100 m from any other is settled.
"""

from __future__ import annotations

from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2
from supervisor_shell import (
    ARDUPILOT,
    PX4_AUTO_MISSION,
    EngineConfig,
    FakeVehicle,
    Shell,
    geo_task,
    settings,
)

from gcs_alloc.supervisor.policy import AdaptiveRatePolicy, StreamPolicy

#: Vehicles 1 and 2 about as far from T1 and T2 (contested); 3 alone by T3 (settled).
TASKS = (geo_task("T1", 1, 30), geo_task("T2", 1, -30), geo_task("T3", 100, 5),
         geo_task("T4", 300, 300))
ADAPTIVE = AdaptiveRatePolicy(enabled=True, hold_s=30.0)
LOWERED = ["GLOBAL_POSITION_INT", "GPS_RAW_INT", "GLOBAL_POSITION_INT_COV", "ODOMETRY"]
ENGINE = EngineConfig(replan_period_s=10.0, min_dwell_s=0.0, min_improvement=0.05)


def fleet(autopilot: int = mavlink2.MAV_AUTOPILOT_PX4, **kw: Any) -> list[FakeVehicle]:
    return [FakeVehicle(1, (0, 0, 0), autopilot=autopilot), FakeVehicle(2, (2, 0, 0),
            autopilot=autopilot), FakeVehicle(3, (100, 0, 0), autopilot=autopilot, **kw)]


def shell(vehicles: list[FakeVehicle], adaptive: AdaptiveRatePolicy = ADAPTIVE) -> Shell:
    sh = Shell(settings(TASKS, engine=ENGINE, streams=StreamPolicy(adaptive=adaptive)), vehicles)
    sh.through_startup()
    sh.advance(1.5)  # discovering: the first decision waits StartupPolicy.settle_s
    sh.telemetry()
    sh.settle()
    return sh


def asked_hz(sh: Shell, sysid: int, since: int) -> dict[str, float]:
    """The SET_MESSAGE_INTERVAL rates ``sysid`` was sent since ``since`` (its last per message)."""
    out = {}
    for cmd in sh.vehicles[sysid].commands[since:]:
        if cmd.command == mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL:
            name = mavlink2.mavlink_map[int(cmd.param1)].msgname
            out[name] = round(1e6 / cmd.param2, 6)
    return out


def levels(sh: Shell, since: int = 0) -> dict[int, str]:
    return {e["details"]["sysid"]: e["details"]["level"]
            for e in sh.events("telemetry_rates", since)}


def test_after_a_decision_contested_vehicles_are_raised_and_settled_ones_lowered():
    sh = Shell(settings(TASKS, engine=ENGINE, streams=StreamPolicy(adaptive=ADAPTIVE)), fleet())
    sh.telemetry()
    sh.settle()  # the startup read and the configured intervals, before any decision
    sent = {s: len(v.commands) for s, v in sh.vehicles.items()}
    mark = sh.mark()
    sh.advance(1.5)  # discovering: the first decision waits StartupPolicy.settle_s
    sh.telemetry()
    sh.settle()
    [decision] = sh.decisions(mark)
    rows = {r["sysid"]: r for r in decision["rows"]}
    assert rows[1]["p_pair_optimal"] < 0.9 and rows[3]["p_pair_optimal"] == 1.0
    assert levels(sh, mark) == {1: "high", 2: "high", 3: "low"}
    [low] = sh.events("telemetry_rates", mark)[2:]
    assert low["message"].startswith("vehicle 3: telemetry low: GLOBAL_POSITION_INT 5 -> 1 Hz")
    assert low["details"]["why"].startswith("settled: own regret 0 < 0.25 (default, σ 10.00 m)")
    # Only what changed is asked: the settled vehicle's four lowered messages; the contested
    # ones' ESTIMATOR_STATUS (1 -> 2 Hz: the rest is at or above the high rates already).
    assert sh.interval_requests(3, mark) == LOWERED
    assert asked_hz(sh, 3, sent[3]) == dict.fromkeys(LOWERED, 1.0)
    assert asked_hz(sh, 1, sent[1]) == {"ESTIMATOR_STATUS": 2.0}
    assert sh.sup.streams.rates_hz(3)["GLOBAL_POSITION_INT"] == 1.0
    # The next decision with the same figures asks nothing.
    mark = sh.mark()
    sh.run(12.0, 1.0)
    assert len(sh.decisions(mark)) >= 1
    assert sh.events("telemetry_rates", mark) == []
    assert all(sh.interval_requests(s, mark) == [] for s in (1, 2, 3))


def test_a_vehicle_raised_when_contested_and_lowered_only_hold_s_after():
    sh = shell(fleet())
    assert levels(sh)[3] == "low"
    # Vehicle 4 turns up as near T3 as vehicle 3: both contested, vehicle 3 raised at once.
    sh.vehicles[4] = FakeVehicle(4, (100, 10, 0))
    mark = sh.mark()
    sh.run(3.0, 1.0)
    assert levels(sh, mark) == {3: "high", 4: "high"}
    raised_at = sh.now
    assert sh.interval_requests(3, mark) == ["GLOBAL_POSITION_INT", "GPS_RAW_INT",
                                             "GLOBAL_POSITION_INT_COV", "ODOMETRY",
                                             "ESTIMATOR_STATUS"]
    # Vehicle 4 falls silent: vehicle 3 is settled again, but stays high for hold_s.
    mark = sh.mark()
    sh.run(25.0, 1.0, 1, 2, 3)
    assert sh.sup.engine.plan.get(4) is None and sh.decisions(mark)
    assert 3 not in levels(sh, mark)
    sh.run(12.0, 1.0, 1, 2, 3)
    [down] = sh.events("telemetry_rates", mark)
    assert down["details"]["level"] == "low" and down["details"]["sysid"] == 3
    assert down["monotonic_s"] - raised_at >= 30.0
    # The silent vehicle, outside the decisions, keeps its level for when it is back.
    assert sh.sup.rates is not None
    assert sh.sup.rates.levels() == {1: "high", 2: "high", 3: "low", 4: "high"}


def test_refused_messages_are_never_asked_again_when_the_rates_change():
    refused = ("GLOBAL_POSITION_INT_COV", "ODOMETRY", "ESTIMATOR_STATUS")
    ids = {getattr(mavlink2, f"MAVLINK_MSG_ID_{n}") for n in refused}

    def arducopter(cmd: Any) -> int:
        if cmd.command == mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL and int(cmd.param1) in ids:
            return mavlink2.MAV_RESULT_DENIED
        return mavlink2.MAV_RESULT_ACCEPTED

    vehicles = fleet(ARDUPILOT)
    for v in vehicles:
        v.command_answer = arducopter
    sh = Shell(settings(TASKS, engine=ENGINE, streams=StreamPolicy(adaptive=ADAPTIVE)), vehicles)
    sh.telemetry()
    sh.settle()
    assert sh.sup.intervals_refused[3] == dict.fromkeys(refused, "DENIED")
    mark = sh.mark()
    sh.advance(1.5)
    sh.telemetry()
    sh.settle()
    assert levels(sh, mark) == {3: "low"}  # 1 and 2: high changes nothing they accept
    assert sh.interval_requests(3, mark) == ["GLOBAL_POSITION_INT", "GPS_RAW_INT"]
    assert sh.interval_requests(1, mark) == [] == sh.interval_requests(2, mark)
    assert sh.events("interval_refused", mark) == []


def test_a_vehicle_flying_its_mission_keeps_the_position_rate_of_its_arrival_check():
    sh = shell(fleet(armed=True, custom_mode=PX4_AUTO_MISSION))
    [low] = [e for e in sh.events("telemetry_rates") if e["details"]["sysid"] == 3]
    # 5 m/s (the fleet's default cruise speed) over a 4 m acceptance circle: 1.25 Hz.
    assert low["details"]["rates_hz"]["GLOBAL_POSITION_INT"] == 1.25
    assert "flying its mission: position at least 1.25 Hz" in low["details"]["why"]
    assert sh.sup.streams.rates_hz(3)["GLOBAL_POSITION_INT"] == 1.25
    # MISSION_CURRENT and SYS_STATUS, what the mission watch and the start read, are untouched.
    assert sh.sup.streams.rates_hz(3)["MISSION_CURRENT"] == 1.0
    assert sh.sup.streams.rates_hz(3)["SYS_STATUS"] == 1.0


@pytest.mark.parametrize("adaptive", [AdaptiveRatePolicy(enabled=False),
                                      AdaptiveRatePolicy(enabled=False, hold_s=0.0)])
def test_off_no_rate_changes_and_nothing_asked_after_the_first_request(adaptive):
    sh = shell(fleet(), adaptive)
    assert sh.sup.rates is None and sh.events("telemetry_rates") == []
    mark = sh.mark()
    sh.run(12.0, 1.0)
    assert all(sh.interval_requests(s, mark) == [] for s in (1, 2, 3))
