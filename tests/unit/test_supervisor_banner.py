"""What the operator's GCS shows of gcs-alloc: a STATUSTEXT on a one-line banner, often only its
first 50-byte chunk. Every text the supervisor tells must name the vehicle and what happened
within that chunk; the details may follow in the next ones."""

from __future__ import annotations

import json
import re
from dataclasses import replace

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2
from supervisor_shell import (
    ARDUPILOT,
    ENGINE,
    PX4,
    PX4_AUTO_LOITER,
    PX4_STABILIZED,
    FakeVehicle,
    Shell,
    failed_upload,
    geo_task,
    settings,
    upload_refused,
)

from gcs_alloc.alloc.confidence import ConfidenceParams
from gcs_alloc.links.statustext import STATUSTEXT_BYTES
from gcs_alloc.mission.items import MissionItem
from gcs_alloc.mission.start import StartConfig
from gcs_alloc.supervisor import actions as act
from gcs_alloc.supervisor.policy import HoldPolicy, StartPolicy, UploadPolicy
from gcs_alloc.supervisor.supervisor import HoldReason

TASKS = (geo_task("T1", -10, -25), geo_task("T2", 10, -25))
#: What happened, as the first chunk must say it (after "gcs-alloc: veh N ").
HAPPENED = re.compile(r"^gcs-alloc: veh (?P<sysid>\d+) (?P<what>-> \S+|held \((?:manual mode|"
                      r"mission changed|upload failed)\)|still held \(|back \(\w[\w ]* over\)|"
                      r"released|upload failed|not started)")


def three(autopilot: int) -> list[FakeVehicle]:
    return [FakeVehicle(1, (-10, -10, 0), autopilot=autopilot),
            FakeVehicle(2, (10, -10, 0), autopilot=autopilot),
            FakeVehicle(3, (-10, 10, 0), autopilot=autopilot)]


def first_chunk(text: str) -> str:
    return text.encode()[:STATUSTEXT_BYTES].decode(errors="ignore")


def check_banners(tells: list[act.Tell]) -> set[str]:
    """Each text's first chunk names a vehicle and what happened; returns the kinds seen."""
    kinds = set()
    for tell in tells:
        head = first_chunk(tell.text)
        m = HAPPENED.match(head)
        assert m is not None, f"first chunk {head!r} of {tell.text!r}"
        kinds.add(m["what"].split(" (")[0] if not m["what"].startswith("->") else "->")
    return kinds


def foreign_mission() -> tuple[MissionItem, ...]:
    return tuple(MissionItem(seq=k, frame=mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                             command=mavlink2.MAV_CMD_NAV_WAYPOINT, x=473977420 + 100 * k,
                             y=85463940, z=30.0, current=k == 0) for k in range(2))


def test_holds_their_ends_a_release_and_decisions_read_on_one_line():
    vehicles = three(PX4)
    v1 = vehicles[0]
    v1.upload_answer = lambda job: failed_upload(upload_refused(mavlink2.MAV_MISSION_DENIED))
    sh = Shell(settings(TASKS, fleet=frozenset({1, 2, 3}),
                        uploads=UploadPolicy(refusal_hold_s=20.0),
                        holds=HoldPolicy(manual_debounce_s=1.0, mission_check_period_s=None)),
               vehicles)
    sh.telemetry()
    sh.settle()
    assert HoldReason.UPLOAD_FAILED in sh.sup.holds[1]
    v1.upload_answer = None
    # A pilot takes vehicle 1 while its refusal holds it, and gives it back: still held.
    v1.armed, v1.custom_mode = True, PX4_STABILIZED
    sh.run(1.5, 0.5)
    v1.custom_mode = PX4_AUTO_LOITER
    sh.run(1.0, 0.5)
    sh.run(20.0, 1.0)  # the refusal's hold time runs out: back
    sh.settle()
    assert not sh.sup.holds.get(1)
    # Someone else's mission on a planned vehicle (MISSION_CURRENT.total tells), then a release.
    planned = next(s for s in (2, 3) if s in sh.sup.engine.plan)
    other = vehicles[planned - 1]
    other.mission = foreign_mission()
    sh.advance(1.0)
    sh.receive(other.mission_current(0, 2))
    sh.tick()
    sh.settle()
    assert HoldReason.MISSION_CHANGED in sh.sup.holds[planned]
    assert sh.sup.release(planned, sh.now)
    sh.collect()
    sh.settle()
    tells = sh.actions(act.Tell)
    kinds = check_banners(tells)
    assert kinds == {"->", "upload failed", "held", "still held", "back", "released"}, kinds
    texts = [t.text for t in tells]
    assert "gcs-alloc: veh 1 held (upload failed): refused: DENIED" in texts
    assert any(t.startswith("gcs-alloc: veh 1 still held (upload failed); manual mode over: ")
               for t in texts), texts
    assert any(t.startswith(f"gcs-alloc: veh {planned} held (mission changed): not ours (")
               and len(t.encode()) > STATUSTEXT_BYTES for t in texts), texts
    assert any(re.fullmatch(r"gcs-alloc: veh [13] -> T1: P\(opt\) [01]\.\d\d, "
                            r"P\(cost > \d+\.\d m\) [01]\.\d\d", t) for t in texts), texts
    assert any(re.fullmatch(r"gcs-alloc: veh \d -> (T\d|no task) \(was T\d\)"
                            r"(: P\(opt\) [01]\.\d\d.*)?", t) for t in texts), texts


def test_a_new_task_is_told_with_its_calibrated_p_opt_not_the_sigma_point_share():
    """Γs (the framework's sigma-point share, run here with framework = true) and P(opt)
    differ for these vehicles: the texts and the status file must give P(opt), the chance the
    best assignment for the true positions gives the vehicle this task."""
    vehicles = [FakeVehicle(1, (-2, -10, 0)), FakeVehicle(2, (2, -10, 0)),
                FakeVehicle(3, (-10, 10, 0))]
    engine = replace(ENGINE, policy_config=replace(ENGINE.policy_config, framework=True))
    sh = Shell(settings(TASKS, fleet=frozenset({1, 2, 3}), engine=engine), vehicles)
    sh.telemetry()
    sh.settle()
    out = sh.sup.last_decision
    assert out is not None and out.decision is not None
    d = out.decision
    assert d.confidence is not None and d.gamma_s is not None
    vi = {vid: i for i, vid in enumerate(d.vehicle_ids)}
    tj = {tid: j for j, tid in enumerate(d.task_ids)}
    texts = [t.text for t in sh.actions(act.Tell)]
    check_banners(sh.actions(act.Tell))
    status = sh.sup.status()["last_decision"]
    assert status["cost_unit"] == "m" and status["cost_margin"] == 0.2
    for sysid, tid in out.plan.items():
        assert tid is not None
        i, j = vi[str(sysid)], tj[tid]
        p_opt = float(d.confidence.pair_optimal[i, j])
        p_over = float(d.confidence.cost_over[i, j])
        assert abs(p_opt - float(d.gamma_s[i, j])) > 0.05  # the two figures tell apart
        threshold = 1.2 * float(d.expected_cost[i, j])
        [said] = [t for t in texts if t.startswith(f"gcs-alloc: veh {sysid} -> {tid}")]
        assert said == (f"gcs-alloc: veh {sysid} -> {tid}: P(opt) {p_opt:.2f}, "
                        f"P(cost > {threshold:.1f} m) {p_over:.2f}")
        assert len(first_chunk(said)) == STATUSTEXT_BYTES and f"P(opt) {p_opt:.2f}" in \
            first_chunk(said)
        row = status["vehicles"][str(sysid)]
        assert row["task"] == tid
        assert (row["p_pair_optimal"], row["p_cost_over"]) == (p_opt, p_over)
        assert row["cost_threshold"] == pytest.approx(threshold)
    pairs = [status["vehicles"][str(s)]["p_pair_optimal"] for s in out.plan]
    assert status["p_pair_optimal_min"] == min(pairs)
    # Beside P(optimal plan), the plan's expected regret in the cost's unit and each share.
    assert status["p_plan_optimal"] == d.p_plan_optimal
    assert status["expected_regret"] == d.expected_regret and d.expected_regret is not None
    assert status["expected_regret_se"] == d.confidence.regret_se
    shares = [status["vehicles"][str(s)]["regret"] for s in (1, 2, 3)]
    assert shares == [float(d.confidence.vehicle_regret[vi[str(s)]]) for s in (1, 2, 3)]
    assert sum(shares) == pytest.approx(status["expected_regret"])
    # The vehicle left without a task: P(the best assignment gives it none), no cost figures.
    [idle] = [s for s in (1, 2, 3) if s not in out.plan]
    row = status["vehicles"][str(idle)]
    i = vi[str(idle)]
    assert row["task"] is None and row["p_cost_over"] is None
    assert row["p_pair_optimal"] == pytest.approx(1.0 - float(d.confidence.pair_optimal[i].sum()))
    json.dumps(sh.sup.status(), allow_nan=False)  # the status file is strict JSON
    assert "P(opt)" in out.table() and "conf" not in out.table().split("\n")[0]
    assert "regret" in out.table().split("\n")[0]


def test_without_the_probabilities_the_text_is_the_banner_alone():
    vehicles = three(PX4)[:2]
    off = replace(ENGINE.policy_config, confidence=ConfidenceParams(samples=0))
    sh = Shell(settings(TASKS, fleet=frozenset({1, 2}),
                        engine=replace(ENGINE, policy_config=off)), vehicles)
    sh.telemetry()
    sh.settle()
    texts = sorted(t.text for t in sh.actions(act.Tell))
    assert texts == ["gcs-alloc: veh 1 -> T1", "gcs-alloc: veh 2 -> T2"], texts
    status = sh.sup.status()["last_decision"]
    assert status["p_pair_optimal_min"] is None and status["cost_margin"] is None
    assert status["p_plan_optimal"] is None and status["expected_regret"] is None
    assert status["vehicles"]["1"]["p_pair_optimal"] is None
    assert status["vehicles"]["1"]["regret"] is None
    assert "P(opt):" not in sh.sup.last_decision.table()  # no legend for figures not shown


def test_a_start_that_fails_reads_on_one_line():
    vehicles = three(ARDUPILOT)
    vehicles[1].prearm_ok = False  # its pre-arm checks never pass
    sh = Shell(settings(TASKS, fleet=frozenset({1, 2, 3}),
                        start=StartPolicy(auto=True, exchange=StartConfig(give_up_s=20.0))),
               vehicles)
    sh.telemetry()
    sh.settle()
    for start in sh.open_jobs(act.Exchange, what="mission start"):
        sh.drive(start)
    tells = sh.actions(act.Tell)
    assert "not started" in check_banners(tells)
    [said] = [t.text for t in tells if " not started: " in t.text]
    assert first_chunk(said).startswith("gcs-alloc: veh 2 not started: ")
