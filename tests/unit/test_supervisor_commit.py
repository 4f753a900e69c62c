"""The commit gate (issue 23): with a hand-advanced clock and the forecasts handed in, who waits
for a converging vehicle's fix, until when, when the wait ends, and that its verdict re-derives
from what the log keeps."""

from __future__ import annotations

import json

import numpy as np
import pytest

from gcs_alloc.alloc import Problem, Task, Vehicle, make_cost, solve
from gcs_alloc.alloc.commit import value_of_waiting
from gcs_alloc.supervisor.commit import CommitGate
from gcs_alloc.supervisor.policy import CommitPolicy

# Vehicles 1-3 settled, vehicle 4 at sigma 158 m (PX4 before it fuses GPS), vehicle 5 far east.
MEANS = [(0.0, 0.0), (20.0, 0.0), (40.0, 0.0), (10.0, 60.0), (900.0, 0.0)]
TASKS = [(-40.0, 80.0), (30.0, 90.0), (80.0, 70.0), (900.0, 60.0)]
SYSIDS = [1, 2, 3, 4, 5]
SETTLED = np.eye(2) * 0.3**2
WIDE = np.eye(2) * 158.0**2


def _problem(sigma4_m2: np.ndarray) -> Problem:
    covs = [SETTLED, SETTLED, SETTLED, sigma4_m2, SETTLED]
    return Problem.build(
        [Vehicle(id=str(s), position_m=np.array(p), covariance_m2=c)
         for s, p, c in zip(SYSIDS, MEANS, covs, strict=True)],
        [Task(id=f"T{k + 1}", position_m=np.array(t)) for k, t in enumerate(TASKS)])


def _judge(gate: CommitGate, now_s: float, cov4_now: np.ndarray, settles: bool,
           wait_cost: float = 1.0):
    problem = _problem(cov4_now)
    cost = make_cost("distance", problem)
    decision = solve(problem, "expected", cost=cost)

    def forecast(sysid: int, dt_s: float):
        if sysid == 4:
            return cov4_now, (SETTLED if settles else cov4_now)
        return SETTLED, SETTLED

    record = gate.judge(now_s=now_s, problem=problem, cost_model=cost,
                        plan=decision.task_of_vehicle, expected_cost=decision.expected_cost,
                        sysids=SYSIDS, forecast=forecast,
                        settle_text=lambda s: f"veh {s}: sigma 158 m -> 0.3 m in ~4 s",
                        wait_cost_per_s={s: wait_cost for s in SYSIDS})
    return problem, cost, decision, record


def test_the_neighbours_of_a_converging_vehicle_wait_and_the_far_one_does_not() -> None:
    gate = CommitGate(CommitPolicy())
    _, _, _, record = _judge(gate, 100.0, WIDE, settles=True)
    assert record is not None and record["waiting"], record
    waiting = set(gate.waits())
    assert 5 not in waiting and waiting <= {1, 2, 3, 4} and len(waiting) >= 2
    w = next(iter(gate.waits().values()))
    assert w.until_s == 100.0 + record["chosen_s"] and w.since_s == 100.0
    assert "sigma 158 m -> 0.3 m in ~4 s" in w.why and "worth" in w.why
    assert gate.waiting(5, 100.0) is None
    # The wait runs out: forgotten, the next decision judges again.
    assert gate.expired(100.0 + record["chosen_s"] - 0.1) == []
    assert sorted(gate.expired(100.0 + record["chosen_s"])) == sorted(waiting)
    assert gate.waits() == {}


def test_once_the_fix_has_come_every_vehicle_is_committed() -> None:
    gate = CommitGate(CommitPolicy())
    _judge(gate, 100.0, WIDE, settles=True)
    assert gate.waits()
    # Converged: nothing is revealed any more, nothing weighed, nobody waits.
    _, _, _, record = _judge(gate, 104.0, SETTLED, settles=True)
    assert record is None and gate.waits() == {}


def test_a_forecast_that_promises_nothing_commits_at_once() -> None:
    gate = CommitGate(CommitPolicy())
    _, _, _, record = _judge(gate, 100.0, WIDE, settles=False)
    assert record is None and gate.waits() == {}


def test_waiting_costs_more_than_it_saves_commits_everyone() -> None:
    gate = CommitGate(CommitPolicy())
    _, _, _, record = _judge(gate, 100.0, WIDE, settles=True, wait_cost=1e6)
    assert record is not None and record["waiting"] == {} and gate.waits() == {}
    assert all(not e["verdict"]["wait"] for e in record["weighed"])


def test_no_vehicle_waits_longer_than_max_wait_s() -> None:
    gate = CommitGate(CommitPolicy(max_wait_s=6.0, horizons_s=(2.0, 5.0, 10.0)))
    now = 100.0
    _, _, _, record = _judge(gate, now, WIDE, settles=True)
    assert record["chosen_s"] <= 6.0 and [e["verdict"]["horizon_s"] for e in
                                           record["weighed"]] == [2.0, 5.0]
    first = set(gate.waits())
    # Still converging 5 s later: a vehicle that waited 5 s may wait 1 s more, no longer: the
    # 2 s and 5 s waits are weighed without it.
    now += 5.0
    _, _, _, record = _judge(gate, now, WIDE, settles=True)
    for e in record["weighed"]:
        assert not any(e["may_wait"][i] for i in range(5) if SYSIDS[i] in first)
    assert not (set(gate.waits()) & first), "5 s waited of 6: committed"
    now += 2.0
    _judge(gate, now, WIDE, settles=True)
    assert not (set(gate.waits()) & first), "still converging: never waits again"


def test_off_means_committed_at_once() -> None:
    gate = CommitGate(CommitPolicy(enabled=False))
    _, _, _, record = _judge(gate, 100.0, WIDE, settles=True)
    assert record is None and gate.waits() == {}


def test_the_record_re_derives_bit_for_bit() -> None:
    gate = CommitGate(CommitPolicy())
    problem, cost, decision, record = _judge(gate, 100.0, WIDE, settles=True)
    for entry in record["weighed"]:
        got = value_of_waiting(problem, cost, decision.task_of_vehicle, decision.expected_cost,
                               np.asarray(entry["reveal"]),
                               horizon_s=entry["verdict"]["horizon_s"],
                               wait_cost_per_s=np.asarray(record["wait_cost_per_s"]),
                               samples=record["samples"], seed=record["seed"],
                               contested_share=record["contested_share"],
                               may_wait=np.asarray(entry["may_wait"]))
        assert got.to_json() == entry["verdict"]


def test_the_policy_refuses_what_is_not_a_policy() -> None:
    from gcs_alloc.errors import InputError

    with pytest.raises(InputError, match="horizons_s"):
        CommitPolicy(horizons_s=())
    with pytest.raises(InputError, match="contested_share"):
        CommitPolicy(contested_share=0.0)
    with pytest.raises(InputError, match="max_wait_s"):
        CommitPolicy(max_wait_s=-1.0)
    assert CommitPolicy(horizons_s=(10, 2)).horizons_s == (2.0, 10.0)


# --- in the supervisor: uploads held back, told, logged, replayed ----------------------------------

def _fleet_with_a_converging_vehicle():
    """The issue's scene on fake PX4 vehicles: vehicle 4 reports sigma 158 m
    (GLOBAL_POSITION_INT_COV) and its forecast (the registry's, stubbed) says 0.3 m soon."""
    from pymavlink.dialects.v20 import ardupilotmega as mavlink2
    from supervisor_shell import FRAME, PX4, FakeVehicle, Shell, geo_task, settings, wire

    from gcs_alloc.supervisor.policy import StartPolicy

    tasks = [geo_task(f"T{k + 1}", e, n) for k, (e, n) in enumerate(TASKS)]
    vehicles = [FakeVehicle(s, (e, n, 0.0), autopilot=PX4)
                for s, (e, n) in zip(SYSIDS, MEANS, strict=True)]
    # A second of waiting priced at a fifth of a second's flying (1 m at 5 m/s).
    sh = Shell(settings(tasks, fleet=frozenset(SYSIDS), start=StartPolicy(auto=False),
                        commit=CommitPolicy(wait_cost_s_per_s=0.2)), vehicles)
    state = {"sigma": 158.0}

    def cov_message() -> object:
        lat, lon, alt = FRAME.to_geodetic((*MEANS[3], 0.0))
        cov = [0.0] * 36
        for k in (0, 7):
            cov[k] = state["sigma"] ** 2
        cov[14], cov[21], cov[28], cov[35] = 1.0, 0.1, 0.1, 0.1
        return wire(mavlink2.MAVLink_global_position_int_cov_message(
            int(sh.now * 1e6), 1, round(lat * 1e7), round(lon * 1e7), round(alt * 1000), 0,
            0.0, 0.0, 0.0, cov), 4)

    real = sh.sup.registry.forecast

    def forecast(key, now_s, dt_s):
        f = real(key, now_s, dt_s)
        if key.sysid != 4 or f is None or dt_s == 0.0 or state["sigma"] < 1.0:
            return f
        import dataclasses

        return dataclasses.replace(f, cov_enu_m2=np.diag([0.09, 0.09, 0.1]))

    sh.sup.registry.forecast = forecast  # the forecaster's own figures are its tests'
    original = sh.telemetry

    def telemetry(*sysids, **kw):
        original(*sysids, **kw)
        if not sysids or 4 in sysids:
            sh.receive(cov_message())

    sh.telemetry = telemetry
    return sh, state


def test_the_contested_vehicles_get_no_mission_until_the_fix_comes_and_the_log_replays() -> None:
    from gcs_alloc.mcaplog import topics
    from gcs_alloc.mcaplog.records import read_allocation_input, read_decision_record
    from gcs_alloc.replay.compare import Status, replay_decision
    from gcs_alloc.supervisor import actions as act

    sh, state = _fleet_with_a_converging_vehicle()
    sh.through_startup()
    waits = sh.sup.commit.waits()
    assert waits and 5 not in waits, sh.sup.status()["commit_waits"]
    uploaded = {u.sysid for u in sh.uploads()}
    assert uploaded and not (uploaded & set(waits)), "the waiting vehicles are not uploaded"
    assert 5 in uploaded, "the uncontested vehicle is committed at once"
    [ev, *_] = sh.events("commit_wait")
    assert "waiting" in ev["message"]
    told = [a.text for a in sh.actions(act.Tell) if "waiting" in a.text]
    assert told and all(t.startswith("gcs-alloc: veh ") for t in told)
    assert set(sh.sup.status()["commit_waits"]) == {str(s) for s in waits}
    # The fix comes: the next decision commits everyone.
    state["sigma"] = 0.3
    mark = sh.mark()
    sh.run(25.0, 0.5)
    assert sh.sup.commit.waits() == {}
    tasked = {s for s in waits if sh.sup.engine.plan.get(s) is not None}
    assert tasked and tasked <= {u.sysid for u in sh.uploads(since=mark)}
    # Every decision replays, the verdicts re-derived from the log.
    records = [json_of(a) for a in sh.log if isinstance(a, act.Record)]
    inputs = [r for t, r in records if t == topics.ALLOCATION_INPUT.name]
    decisions = [r for t, r in records if t == topics.DECISION.name]
    assert any("commit" in d for d in decisions)
    for raw_in, raw_dec in zip(inputs, decisions, strict=True):
        got = replay_decision(read_allocation_input(raw_in), read_decision_record(raw_dec))
        assert got.status is Status.IDENTICAL, got.differences
    # A verdict changed in the log is caught.
    dec = next(d for d in decisions if "commit" in d)
    inp = inputs[decisions.index(dec)]
    bad = json.loads(json.dumps(dec))
    bad["commit"]["weighed"][0]["verdict"]["value"] += 1.0
    got = replay_decision(read_allocation_input(inp), read_decision_record(bad))
    assert got.status is Status.DIFFERENT
    assert any(d.field.startswith("commit.weighed") for d in got.differences)


def json_of(a):
    return a.topic.name, json.loads(json.dumps(a.message))
