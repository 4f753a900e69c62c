"""Batteries in the supervisor (issue 21, "the chance of coming home"): a vehicle is not given a
task it could not fly and come home from with its reserve; a flying vehicle that can do no task
is sent home (RTL) and told; the pair is recorded as forbidden in the allocation input, so replay
sees the same problem. Hand-advanced clock, fake vehicles (their SYS_STATUS says the charge)."""

from __future__ import annotations

from supervisor_shell import (
    ARDUPILOT,
    COPTER_AUTO,
    FakeVehicle,
    Shell,
    geo_task,
    settings,
)

from gcs_alloc.mcaplog import topics
from gcs_alloc.supervisor import actions as act
from gcs_alloc.supervisor.policy import EnergyPolicy, StartPolicy

COPTER_RTL = 6
FAR = geo_task("FAR", 0, 600)  # 1.2 km there and back: ~32 % of a battery by the prior
NEAR = geo_task("NEAR", 20, 0)


def fleet(batteries: dict[int, int], tasks=(FAR,), vehicles: list[FakeVehicle] | None = None,
          **kw) -> Shell:
    vs = vehicles or [FakeVehicle(1, (0, 0, 0), autopilot=ARDUPILOT, battery_pct=batteries[1]),
                      FakeVehicle(2, (0, -40, 0), autopilot=ARDUPILOT, battery_pct=batteries[2])]
    sh = Shell(settings(tasks, fleet=frozenset({1, 2}), **kw), vs)
    for v in vs:
        sh.receive(v.heartbeat())
        sh.receive(v.sys_status())
    sh.through_startup()
    return sh


def allocation_inputs(sh: Shell) -> list[dict]:
    return [dict(a.message) for a in sh.log if isinstance(a, act.Record)
            and a.topic.name == topics.ALLOCATION_INPUT.name]


def test_a_vehicle_that_could_not_come_home_is_not_given_the_task_another_is():
    sh = fleet({1: 45, 2: 100})  # vehicle 1 is nearer, but 45 % is not enough for FAR and back
    assert sh.sup.engine.plan == {2: "FAR"}
    [inp] = allocation_inputs(sh)
    assert ["1", "FAR"] in [list(p) for p in inp["forbidden"]]
    energy = sh.sup.status()["energy"]
    assert energy["1"]["tasks_ruled_out"] == 1 and energy["1"]["remaining_pct"] == 45.0
    assert energy["2"]["task"] == "FAR" and energy["2"]["p_return_with_reserve"] > 0.99
    assert 0 < energy["2"]["end_pct"] < 100
    [ev] = sh.events("energy")
    assert ev["details"]["forbidden"] == [[1, "FAR"]]


def test_with_energy_off_batteries_decide_nothing():
    sh = fleet({1: 45, 2: 100}, energy=EnergyPolicy(enabled=False))
    assert sh.sup.engine.plan == {1: "FAR"}
    assert sh.sup.status()["energy"] == {}


def test_a_flying_vehicle_that_can_do_no_task_is_sent_home_and_told():
    sh = fleet({1: 100, 2: 100}, tasks=(NEAR,), start=StartPolicy(auto=True))
    sh.answer(act.Upload)
    for start in sh.open_jobs(act.Exchange, what="mission start"):
        sh.drive(start)
    v1 = sh.vehicles[1]
    assert sh.sup.engine.plan == {1: "NEAR"} and v1.custom_mode == COPTER_AUTO
    v1.enu_m = (10, 0, 10)  # airborne, on its way
    v1.battery_pct = 21  # and its battery nearly at the 20 % reserve
    mark = sh.mark()
    sh.receive(v1.sys_status())
    sh.advance(6.0)  # the next periodic decision
    sh.telemetry()
    sh.tick()
    assert 1 not in sh.sup.engine.plan
    [home] = sh.events("sent_home", mark)
    assert home["details"]["sysid"] == 1 and home["details"]["remaining_pct"] == 21.0
    assert any(t.text.startswith("gcs-alloc: veh 1 sent home: battery 21 %")
               for t in sh.actions(act.Tell, mark))
    [job] = sh.open_jobs(act.Exchange, sysid=1, what="release")
    sh.drive(job)
    assert v1.custom_mode == COPTER_RTL
    assert sh.sup.status()["sent_home"] == [1]
    # Vehicle 2 (full) is not sent anywhere: it has NEAR to do once vehicle 1 is released.
    sh.telemetry()
    sh.settle()
    assert sh.sup.engine.plan.get(2) == "NEAR" and len(sh.events("sent_home", mark)) == 1


def test_battery_status_is_the_charge_once_a_vehicle_sends_it() -> None:
    """SYS_STATUS says 100 % (stale, or another estimate); the battery's own BATTERY_STATUS says
    45 %: that is the charge the plan uses (vehicle 1 cannot fly FAR and back on it)."""
    from pymavlink.dialects.v20 import ardupilotmega as mavlink2
    from supervisor_shell import wire

    sh = fleet({1: 100, 2: 100})
    msg = wire(mavlink2.MAVLink_battery_status_message(
        0, 0, 0, 32767, [12600] + [65535] * 9, 2912, 153, 69, 45, 0, 1, [0, 0, 0, 0], 0, 0), 1)
    sh.receive(msg)
    sh.receive(sh.vehicles[1].sys_status())  # 100 % again: not believed over BATTERY_STATUS
    sh.sup.engine.request_replan("test")
    sh.advance(1.0)
    sh.telemetry()
    sh.tick()
    energy = sh.sup.status()["energy"]
    assert energy["1"]["remaining_pct"] == 45.0 and energy["1"]["tasks_ruled_out"] == 1
    assert energy["1"]["battery_source"] == "BATTERY_STATUS"
    assert energy["1"]["consumed_mah"] == 153.0 and energy["1"]["current_a"] == 29.12
    assert energy["2"]["battery_source"] == "SYS_STATUS"


def test_a_px4_vehicle_is_given_more_time_beyond_its_legs_than_an_ardupilot() -> None:
    """PX4's RTL climbs to 60 m and lands slowly (px4_extra_s 100 s), ArduCopter's to 15 m
    (ardupilot_extra_s 40 s): at the same place and charge, the PX4 vehicle's chance of coming
    home from the same task is lower."""
    from supervisor_shell import PX4

    sh = fleet({}, vehicles=[FakeVehicle(1, (0, 0, 0), autopilot=ARDUPILOT, battery_pct=60),
                             FakeVehicle(2, (0, 0, 0), autopilot=PX4, battery_pct=60)])
    assert sh.sup.batteries.extra_s(1) == 40.0 and sh.sup.batteries.extra_s(2) == 100.0
    energy = sh.sup.status()["energy"]
    assert energy["2"]["best_p_return_with_reserve"] < energy["1"]["best_p_return_with_reserve"]


def test_a_vehicles_own_prior_and_reserve_are_its_own() -> None:
    """``[energy.vehicle]``: vehicle 2's own reserve (60 %) and hover cost rule FAR out for it
    alone; vehicle 1, beside it at the same charge, keeps the fleet's prior and may fly it."""
    from dataclasses import replace

    from gcs_alloc.energy import EnergyPrior

    own = replace(EnergyPrior(), reserve_pct=60.0, per_s_pct=0.2)
    sh = fleet({1: 90, 2: 90}, energy=EnergyPolicy(vehicle_priors={2: own}))
    energy = sh.sup.status()["energy"]
    assert energy["1"]["reserve_pct"] == 20.0 and energy["2"]["reserve_pct"] == 60.0
    assert energy["2"]["per_s_pct"] == 0.2
    assert energy["1"]["per_s_pct"] == EnergyPrior().per_s_pct
    assert [tuple(p) for p in allocation_inputs(sh)[-1]["forbidden"]] == [("2", "FAR")]


def test_each_visit_and_its_service_cost_time_and_spread() -> None:
    """The seconds a task's visit adds (slowing down at it: ardupilot_visit_s) and its service
    are paid for: the same route with 60 s of service leaves less at landing, and the visits'
    spread widens the stated uncertainty by exactly its share."""
    import numpy as np
    import pytest

    from gcs_alloc.energy import EnergyPrior
    from gcs_alloc.supervisor.energy import EnergyBook, Flier

    book = EnergyBook(EnergyPrior())
    book.battery(1, remaining_pct=40.0, now_s=0.0)
    at = {"sysid": 1, "mean_enu_m": np.zeros(2), "cov_enu_m2": np.zeros((2, 2)),
          "speed_m_s": 5.0, "extra_s": 40.0}
    base = book.route_figures(Flier(**at), 500.0, extra_s=0.0, visits=3)
    visiting = Flier(**at, visit_s=3.0, visit_sd_s=1.5)
    visited = book.route_figures(visiting, 500.0, extra_s=0.0, visits=3)
    served = book.route_figures(visiting, 500.0, extra_s=0.0, visits=3, service_s=60.0)
    per_s = EnergyPrior().per_s_pct
    assert base["end_pct"] - visited["end_pct"] == pytest.approx(3 * 3.0 * per_s)
    assert visited["end_pct"] - served["end_pct"] == pytest.approx(60.0 * per_s)
    sure = book.route_figures(Flier(**at, visit_s=3.0), 500.0, extra_s=0.0, visits=3)
    assert visited["end_sd_pct"] ** 2 - sure["end_sd_pct"] ** 2 == pytest.approx(
        3 * 1.5**2 * per_s**2)
    assert served["p_return_with_reserve"] < visited["p_return_with_reserve"] \
        < base["p_return_with_reserve"]


def test_a_single_tasks_service_counts_against_the_battery() -> None:
    """Without routes too: a task held for 10 minutes is out of reach where the same task
    without service is not (the prior's 0.1 %/s: 60 % more)."""
    from dataclasses import replace

    held = replace(FAR, service_s=600.0)
    sh = fleet({1: 100, 2: 100}, tasks=(held,))
    free = fleet({1: 100, 2: 100}, tasks=(FAR,))
    assert allocation_inputs(free)[-1]["forbidden"] == []
    assert {tuple(p) for p in allocation_inputs(sh)[-1]["forbidden"]} == {("1", "FAR"),
                                                                          ("2", "FAR")}


def test_a_single_tasks_way_round_a_fence_counts_against_the_battery() -> None:
    """Without routes: 90 % takes a vehicle to FAR and back in a straight line, not round a
    wall 800 m wide across the way (there and back, ~1.5 km more)."""
    from test_supervisor_fences import fence

    from gcs_alloc.daemon.settings import FencePolicy

    wall = fence("wall", [(-400.0, 250.0), (400.0, 250.0), (400.0, 300.0), (-400.0, 300.0)])
    free = fleet({1: 90, 2: 90}, tasks=(FAR,))
    walled = fleet({1: 90, 2: 90}, tasks=(FAR,), fences=(wall,),
                   fence_policy=FencePolicy(margin_m=5.0))
    assert allocation_inputs(free)[-1]["forbidden"] == [] and free.sup.engine.plan
    assert {tuple(p) for p in allocation_inputs(walled)[-1]["forbidden"]} == {
        ("1", "FAR"), ("2", "FAR")}
    assert walled.sup.engine.plan == {}
