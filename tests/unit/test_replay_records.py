"""gcs_alloc.mcaplog.records: core objects -> /alloc/input and /alloc/decision -> the same bits.

Every round trip goes through the writer's JSON encoder (what lands in the file), and a re-solve of
the problem read back must equal the original decision bit for bit.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import pytest

from gcs_alloc.alloc import (
    POLICIES,
    Decision,
    PolicyConfig,
    Problem,
    Task,
    Vehicle,
    make_cost,
    solve,
)
from gcs_alloc.alloc.confidence import ConfidenceParams
from gcs_alloc.alloc.sigma import SigmaKind, SigmaParams
from gcs_alloc.errors import InputError
from gcs_alloc.geo import LocalFrame
from gcs_alloc.mcaplog import records as R
from gcs_alloc.mcaplog.schema import schema_errors
from gcs_alloc.mcaplog.topics import ALLOCATION_INPUT_SCHEMA, DECISION_SCHEMA
from gcs_alloc.mcaplog.writer import encode_json

FRAME = LocalFrame(lat_deg=47.397742, lon_deg=8.545594, alt_m=488.0)
MATRICES = ("gamma0", "gamma_s", "sigma_s", "expected_cost", "cost_std", "task_of_vehicle")
CONFIDENCE = ("pair_optimal", "cost_over")


def rcov(rng: np.random.Generator, d: int) -> np.ndarray:
    a = rng.normal(size=(d, d))
    return a @ a.T * rng.uniform(0.1, 5.0) + 0.01 * np.eye(d)


def problem(seed: int = 3, d: int = 3, m: int = 5, n: int = 4) -> Problem:
    """Awkward on purpose: non-round floats, speeds on some vehicles only, uncertain and exact
    tasks, a forbidden pair, a singular covariance (clipped by Problem.build)."""
    rng = np.random.default_rng(seed)
    vehicles = [Vehicle(id=str(i + 1), position_m=rng.normal(size=d) * 30.0,
                        covariance_m2=rcov(rng, d), speed_m_s=None if i % 2 else 7.3)
                for i in range(m)]
    u = rng.normal(size=d)
    singular = np.outer(u, u)  # rank 1: eigh gives tiny negative eigenvalues, clipped
    vehicles[0] = Vehicle(id="1", position_m=rng.normal(size=d) * 30.0, covariance_m2=singular)
    tasks = [Task(id=f"T{j}", position_m=rng.normal(size=d) * 30.0,
                  covariance_m2=None if j % 2 else rcov(rng, d)) for j in range(n)]
    return Problem.build(vehicles, tasks, [("2", "T1")])


def through_file(message: dict[str, Any]) -> Any:
    return json.loads(encode_json(message))


def input_record(p: Problem, policy: str, cfg: PolicyConfig, **kw: Any) -> dict[str, Any]:
    args: dict[str, Any] = {
        "decision_id": 7, "now_s": 123.456789, "problem": p, "cost_name": "travel_time",
        "default_speed_m_s": 4.2, "policy": policy, "policy_config": cfg, "frame": FRAME,
        "trigger": "period",
    }
    args.update(kw)
    return R.allocation_input_record(**args)


def assert_same_array(x: np.ndarray | None, y: np.ndarray | None, name: str) -> None:
    assert (x is None) == (y is None), name
    if x is not None and y is not None:
        assert x.dtype == y.dtype and x.shape == y.shape, name
        assert np.array_equal(x, y, equal_nan=True), name  # bit for bit, inf included


def assert_same_decision(a: Decision, b: Decision) -> None:
    assert a.policy == b.policy and a.vehicle_ids == b.vehicle_ids and a.task_ids == b.task_ids
    assert a.assignment == b.assignment
    for name in MATRICES:
        assert_same_array(getattr(a, name), getattr(b, name), name)
    assert a.total_expected_cost == b.total_expected_cost
    assert a.params == b.params
    assert (a.confidence is None) == (b.confidence is None)
    if a.confidence is not None and b.confidence is not None:
        for name in CONFIDENCE:
            assert_same_array(getattr(a.confidence, name), getattr(b.confidence, name), name)
        for name in ("p_plan_optimal", "samples", "seed", "cost_margin", "method", "regret",
                     "regret_se", "cost_unit"):
            assert getattr(a.confidence, name) == getattr(b.confidence, name), name
        assert_same_array(a.confidence.vehicle_regret, b.confidence.vehicle_regret, "regret")
    assert a.vehicles == b.vehicles  # every per-vehicle figure, probabilities included


@pytest.mark.parametrize("policy", POLICIES)
def test_a_resolve_of_the_logged_input_is_bit_for_bit_the_logged_decision(policy: str) -> None:
    p = problem()
    cfg = PolicyConfig(samples=300, seed=11,
                       sigma=SigmaParams(kind=SigmaKind.MERWE, alpha=0.7, beta=2.0, kappa=0.5),
                       confidence=ConfidenceParams(samples=100, seed=5, cost_margin=0.1),
                       framework=policy == "mean")
    original = solve(p, policy, cost=make_cost("travel_time", p, 4.2), config=cfg)
    assert original.confidence is not None
    assert (original.gamma_s is None) == (policy not in ("paper", "mean"))
    rec = through_file(input_record(p, policy, cfg))
    assert schema_errors(rec, ALLOCATION_INPUT_SCHEMA) == []
    p2, cost2, policy2, cfg2 = R.problem_from_record(rec)
    assert policy2 == policy and cfg2 == cfg and cost2.name == "travel_time"
    for name in ("vehicle_mean_m", "vehicle_cov_m2", "task_mean_m", "task_cov_m2",
                 "task_uncertain", "forbidden", "vehicle_sqrt_m", "task_sqrt_m"):
        assert np.array_equal(getattr(p, name), getattr(p2, name)), name
    assert np.array_equal(p.speed_m_s, p2.speed_m_s, equal_nan=True)
    assert_same_decision(solve(p2, policy2, cost=cost2, config=cfg2), original)


def test_2d_problems_and_the_distance_cost_round_trip() -> None:
    p = problem(seed=9, d=2, m=3, n=6)
    rec = through_file(input_record(p, "expected", PolicyConfig(), cost_name="distance",
                                    default_speed_m_s=None, frame=None))
    inp = R.read_allocation_input(rec)
    assert inp.frame is None and inp.cost_name == "distance" and inp.problem is not None
    assert inp.problem.dim == 2 and inp.problem.task_ids == p.task_ids
    assert_same_decision(solve(inp.problem, "expected", cost=inp.cost), solve(p, "expected"))


def test_the_input_record_carries_meta_frame_hysteresis_and_exact_floats() -> None:
    p = problem()
    meta = {1: {"sysid": 1, "compid": 1, "cov_source": "gps_raw_int_accuracy",
                "age_s": np.float64(0.1 + 0.2), "velocity_m_s": np.array([0.1, -3.0, 0.0])}}
    rec = through_file(input_record(p, "expected", PolicyConfig(), vehicle_meta=meta,
                                    previous_plan={1: "T0", 2: "gone", 3: None, 4: "T3"},
                                    min_improvement=0.05))
    assert rec["vehicles"][0]["age_s"] == 0.1 + 0.2  # 0.30000000000000004, not rounded
    assert rec["vehicles"][0]["velocity_m_s"] == [0.1, -3.0, 0.0]
    assert rec["vehicles"][0]["position_m"] == p.vehicle_mean_m[0].tolist()
    assert rec["frame"] == {"lat_deg": 47.397742, "lon_deg": 8.545594, "alt_m": 488.0}
    assert rec["forbidden"] == [["2", "T1"]]
    assert rec["tasks"][1]["covariance_m2"] is None and rec["tasks"][0]["covariance_m2"]
    inp = R.read_allocation_input(rec)
    assert inp.decision_id == 7 and inp.now_s == 123.456789 and inp.trigger == "period"
    assert inp.frame == FRAME
    # The incumbent: previous pairs of this problem's vehicles whose task is still in it.
    assert inp.incumbent == {"1": "T0", "4": "T3"} and inp.min_improvement == 0.05
    assert inp.vehicle_meta["1"]["cov_source"] == "gps_raw_int_accuracy"
    assert inp.vehicle_meta["2"] == {}


def test_input_record_refuses_what_it_cannot_log_faithfully() -> None:
    p = problem()
    with pytest.raises(InputError, match="may not override"):
        input_record(p, "expected", PolicyConfig(), vehicle_meta={"1": {"position_m": [0, 0]}})
    with pytest.raises(InputError, match="unknown vehicle"):
        input_record(p, "expected", PolicyConfig(), vehicle_meta={"99": {"sysid": 99}})
    with pytest.raises(InputError, match="not a finite number"):
        input_record(p, "expected", PolicyConfig(), vehicle_meta={"1": {"age_s": float("inf")}})
    with pytest.raises(InputError, match="policy"):
        input_record(p, "greedy-ish", PolicyConfig())
    with pytest.raises(InputError, match="cost"):
        input_record(p, "expected", PolicyConfig(), cost_name="fuel")
    with pytest.raises(InputError, match="previous_plan"):
        input_record(p, "expected", PolicyConfig(), min_improvement=0.05)
    with pytest.raises(InputError, match="default_speed_m_s"):
        input_record(p, "expected", PolicyConfig(), default_speed_m_s=None)  # vehicles lack speed


def test_an_input_with_nothing_to_solve_reads_back_without_a_problem() -> None:
    rec = through_file(input_record(None, "expected", PolicyConfig(), previous_plan={1: "T0"},
                                    min_improvement=0.1))
    assert schema_errors(rec, ALLOCATION_INPUT_SCHEMA) == []
    inp = R.read_allocation_input(rec)
    assert inp.problem is None and inp.cost is None and inp.incumbent == {}
    with pytest.raises(R.RecordError, match="no problem"):
        R.problem_from_record(rec)


def test_malformed_input_records_name_the_decision_and_the_field() -> None:
    good = through_file(input_record(problem(), "expected", PolicyConfig()))
    bad = json.loads(json.dumps(good))
    bad["vehicles"][2]["position_m"] = "north"
    with pytest.raises(R.RecordError, match=r"decision 7: \$\.vehicles\[2\]\.position_m"):
        R.read_allocation_input(bad)
    bad = json.loads(json.dumps(good))
    del bad["policy_params"]["sigma"]
    with pytest.raises(R.RecordError, match="sigma"):
        R.read_allocation_input(bad)
    bad = json.loads(json.dumps(good))
    bad["vehicles"][1]["covariance_m2"] = [[1.0, 0.0, 0.0], [0.0, -5.0, 0.0], [0.0, 0.0, 1.0]]
    with pytest.raises(R.RecordError, match="not positive semi-definite"):
        R.read_allocation_input(bad)
    with pytest.raises(R.RecordError, match="JSON object"):
        R.read_allocation_input([1, 2])


def decision_rec(d: Decision | None, **kw: Any) -> dict[str, Any]:
    args: dict[str, Any] = {
        "decision_id": 7, "now_s": 123.456789, "decision": d, "plan": {1: "T0", 3: "T2"},
        "changes": {3: ("T1", "T2")}, "kept_incumbent": False, "incumbent_cost": 10.5,
        "candidate_cost": None if d is None else d.total_expected_cost, "reason": "period",
    }
    args.update(kw)
    return R.decision_record(**args)


def test_the_decision_record_round_trips_the_core_decision_exactly() -> None:
    p = problem()
    d = solve(p, "paper", cost=make_cost("travel_time", p, 4.2))
    assert np.isinf(d.expected_cost).any()  # the forbidden pair: +inf -> null -> +inf
    rec = through_file(decision_rec(d, rows=[{"sysid": 1, "task_id": "T0", "pinned": False}],
                                    table="the table"))
    assert schema_errors(rec, DECISION_SCHEMA) == []
    logged = R.read_decision_record(rec)
    assert logged.decision is not None
    assert_same_decision(logged.decision, d)
    assert logged.plan == {"1": "T0", "3": "T2"} and logged.changes == {"3": ("T1", "T2")}
    assert logged.candidate_cost == d.total_expected_cost and logged.incumbent_cost == 10.5
    assert logged.expected_cost == d.total_expected_cost  # applied: the candidate's
    assert logged.rows == ({"sysid": 1, "task_id": "T0", "pinned": False},)
    assert logged.table == "the table" and logged.reason == "period"
    # The weakest P(optimal pair) of the free vehicles' pairs in the plan as applied.
    ti = {t: j for j, t in enumerate(d.task_ids)}
    assert d.confidence is not None and logged.decision.confidence is not None
    assert logged.p_pair_optimal_min == min(float(d.confidence.pair_optimal[0, ti["T0"]]),
                                            float(d.confidence.pair_optimal[2, ti["T2"]]))
    # P(the optimum is that plan: vehicle 1 on T0, 3 on T2, the others on none), from the draws.
    plan = np.full(len(d.vehicle_ids), -1)
    plan[0], plan[2] = ti["T0"], ti["T2"]
    assert logged.p_plan_optimal == d.confidence.plan_probability(plan)
    # Its expected regret, from the same draws, in seconds (travel time), per free vehicle.
    regret = d.confidence.plan_regret(plan)
    assert logged.expected_regret == regret.total and logged.regret_unit == "s"
    assert logged.expected_regret_se == regret.standard_error
    assert logged.vehicle_regret == dict(zip(d.vehicle_ids, regret.per_vehicle.tolist(),
                                             strict=True))
    assert logged.decision.expected_regret == d.expected_regret
    # Read back, the decision has its probabilities but not their draws.
    assert logged.decision.confidence.draw_optima is None
    assert logged.decision.confidence.draw_costs is None
    assert logged.decision.p_plan_optimal == d.p_plan_optimal
    with pytest.raises(InputError, match="not kept"):
        logged.decision.confidence.plan_probability(plan)
    with pytest.raises(InputError, match="not kept"):
        logged.decision.confidence.plan_regret(plan)


def test_the_applied_plans_probabilities_are_those_of_the_kept_incumbent() -> None:
    p = problem(seed=4, d=2, m=3, n=3)
    d = solve(p, "expected", config=PolicyConfig(confidence=ConfidenceParams(samples=64)))
    assert d.confidence is not None and d.confidence.draw_optima is not None
    own = {vid: tid for vid, tid in d.assignment.items() if tid is not None}
    assert R.applied_confidence(d, own) == (
        min(o.p_pair_optimal for o in d.vehicles if o.task_id is not None), d.p_plan_optimal)
    # Another plan (say the incumbent the hysteresis kept): its own pairs, from the same draws.
    other = dict(zip(d.vehicle_ids, reversed(d.task_ids), strict=True))
    ti = {t: j for j, t in enumerate(d.task_ids)}
    index = np.array([ti[other[v]] for v in d.vehicle_ids])
    p_min, p_plan = R.applied_confidence(d, other)
    assert p_min == min(float(d.confidence.pair_optimal[i, index[i]]) for i in range(3))
    assert p_plan == float((d.confidence.draw_optima == index).all(axis=1).mean())
    # Read back from a log the draws are gone: another plan's P(plan) is unknown, not guessed.
    logged = R.read_decision_record(through_file(decision_rec(d, plan=other)))
    assert logged.p_plan_optimal == p_plan  # computed live, when it was written
    assert logged.decision is not None
    assert R.applied_confidence(logged.decision, other) == (p_min, None)
    assert R.applied_confidence(logged.decision, own)[1] == d.p_plan_optimal
    # The regret likewise: the decision's own, another plan's from the draws, then unknown.
    mine = R.applied_regret(d, own)
    assert mine is not None and mine.total == d.expected_regret
    theirs = R.applied_regret(d, other)
    assert theirs is not None and theirs.total == d.confidence.plan_regret(index).total
    assert theirs.total == np.inf  # it holds the forbidden pair ("2", "T1"): logged as null
    assert logged.expected_regret is None and logged.vehicle_regret is None
    swap = dict(own)  # 1 and 3 trade tasks; 2, whose pair with T1 is forbidden, keeps its own
    swap["1"], swap["3"] = swap["3"], swap["1"]
    rec_swap = R.read_decision_record(through_file(decision_rec(d, plan=swap)))
    swapped = R.applied_regret(d, swap)
    assert swapped is not None and rec_swap.expected_regret == swapped.total > mine.total
    assert R.applied_regret(logged.decision, other) is None
    back = R.applied_regret(logged.decision, own)
    assert back is not None and back.total == mine.total
    assert R.applied_regret(d, {**own, d.vehicle_ids[0]: "elsewhere"}) is None
    # No probabilities estimated: none reported.
    off = solve(p, "expected", config=PolicyConfig(confidence=ConfidenceParams(samples=0)))
    assert R.applied_confidence(off, own) == (None, None)
    assert R.applied_regret(off, own) is None
    rec = R.read_decision_record(through_file(decision_rec(off)))
    assert rec.decision is not None and rec.decision.confidence is None
    assert rec.expected_regret is None and rec.vehicle_regret is None
    assert rec.p_pair_optimal_min is None and rec.p_plan_optimal is None


def test_a_decision_logged_before_the_regret_replays_identically_and_a_changed_one_does_not(
        ) -> None:
    from gcs_alloc.replay.compare import Status, replay_decision

    rng = np.random.default_rng(6)
    p = Problem.build([Vehicle(id=str(i + 1), position_m=[10.0 * i, 0.0],
                               covariance_m2=rcov(rng, 2) * 4.0, speed_m_s=3.0 + i)
                       for i in range(4)],
                      [Task(id=f"T{j}", position_m=[10.0 * j + 4.0, 5.0]) for j in range(4)])
    cfg = PolicyConfig(confidence=ConfidenceParams(samples=64, seed=3))
    d = solve(p, "expected", cost=make_cost("travel_time", p, 4.2), config=cfg)
    inp = R.read_allocation_input(through_file(input_record(p, "expected", cfg)))
    plan = {vid: tid for vid, tid in d.assignment.items() if tid is not None}
    rec = through_file(decision_rec(d, plan=plan, candidate_cost=d.total_expected_cost))
    assert rec["expected_regret"] == d.expected_regret and rec["expected_regret"] > 0.0
    got = replay_decision(inp, R.read_decision_record(rec))
    assert got.status is Status.IDENTICAL and got.max_deviation == 0.0, got.differences
    assert not any("regret" in n for n in got.notes)
    # As a log written before the regret: none of its fields. It replays, and says so.
    old = json.loads(json.dumps(rec))
    for key in ("expected_regret", "expected_regret_se", "regret_unit", "vehicle_regret"):
        del old[key]
    for key in ("expected_regret", "expected_regret_se", "regret_unit"):
        del old["core"][key]
    for v in old["core"]["vehicles"]:
        del v["regret"]
    assert schema_errors(old, DECISION_SCHEMA) == []
    logged = R.read_decision_record(old)
    assert logged.expected_regret is None and logged.decision is not None
    assert logged.decision.confidence is not None and logged.decision.confidence.regret is None
    assert [o.regret for o in logged.decision.vehicles] == [None] * 4
    got = replay_decision(inp, logged)
    assert got.status is Status.IDENTICAL, got.differences
    assert [n for n in got.notes if "regret" in n] == [
        f"expected_regret is not in the log (written before it); replayed {d.expected_regret!r}"]
    # A regret that is not the one re-derived is caught, in the core and as applied.
    changed = json.loads(json.dumps(rec))
    changed["core"]["vehicles"][1]["regret"] += 0.5
    changed["expected_regret"] *= 1.01
    got = replay_decision(inp, R.read_decision_record(changed))
    assert got.status is Status.DIFFERENT
    assert {x.field for x in got.differences} == {
        f"vehicle_regret[{d.vehicle_ids[1]!r}]", "applied.expected_regret"}
    # Logged without the applied figure while the core has one: a difference, not a note.
    dropped = json.loads(json.dumps(rec))
    dropped["expected_regret"] = None
    got = replay_decision(inp, R.read_decision_record(dropped))
    assert [x.field for x in got.differences] == ["applied.expected_regret"]


def test_decision_record_of_an_engine_decision_and_of_nothing_solved() -> None:
    from gcs_alloc.supervisor.engine import AllocationEngine, EngineConfig, TaskSpec, VehicleInput

    engine = AllocationEngine(EngineConfig(min_dwell_s=0.0),
                              [TaskSpec(id="A", name="a", enu_m=np.array([0.0, 10.0, 0.0])),
                               TaskSpec(id="B", name="b", enu_m=np.array([50.0, 10.0, 0.0]))])
    fleet = [VehicleInput(sysid=k, mean_enu_m=np.array([50.0 * (k - 1), 0.0, 0.0]),
                          cov_enu_m2=np.eye(3), covariance_source="default") for k in (1, 2)]
    ed = engine.decide(0.0, fleet, "first decision")
    rec = through_file(R.decision_record_from(3, ed))
    assert schema_errors(rec, DECISION_SCHEMA) == []
    logged = R.read_decision_record(rec)
    assert logged.plan == {"1": "A", "2": "B"} and logged.changes == {"1": (None, "A"),
                                                                       "2": (None, "B")}
    assert logged.rows[0]["covariance_source"] == "default" and "vehicle" in (logged.table or "")
    nothing = through_file(decision_rec(None, kept_incumbent=False, incumbent_cost=None))
    assert schema_errors(nothing, DECISION_SCHEMA) == []
    got = R.read_decision_record(nothing)
    assert got.decision is None and got.policy is None
    assert got.p_pair_optimal_min is None and got.p_plan_optimal is None


def test_malformed_decision_records_are_refused_with_the_field() -> None:
    d = solve(problem(), "expected")
    good = through_file(decision_rec(d))
    bad = json.loads(json.dumps(good))
    bad["core"]["assignment"]["1"] = "T99"
    with pytest.raises(R.RecordError, match="unknown task 'T99'"):
        R.read_decision_record(bad)
    bad = json.loads(json.dumps(good))
    bad["core"]["p_pair_optimal"] = bad["core"]["p_pair_optimal"][:-1]
    with pytest.raises(R.RecordError, match="core.p_pair_optimal: shape"):
        R.read_decision_record(bad)
    bad = json.loads(json.dumps(good))
    bad["core"]["p_cost_over"] = None
    with pytest.raises(R.RecordError, match="go together"):
        R.read_decision_record(bad)
    bad = json.loads(json.dumps(good))
    del bad["core"]["params"]["confidence"]
    with pytest.raises(R.RecordError, match="core.params.confidence"):
        R.read_decision_record(bad)
    framework = through_file(decision_rec(solve(problem(), "paper")))
    framework["core"]["gamma_s"] = framework["core"]["gamma_s"][:-1]
    with pytest.raises(R.RecordError, match="core.gamma_s: shape"):
        R.read_decision_record(framework)
    bad = json.loads(json.dumps(good))
    bad["changes"]["3"] = ["T1"]
    with pytest.raises(R.RecordError, match=r"\$\.changes\.3"):
        R.read_decision_record(bad)


def test_the_validator_agrees_with_stock_jsonschema() -> None:
    # schema_errors is jsonschema with a faster ``items`` for arrays of scalars (the matrices):
    # same verdict and same error paths as jsonschema's own draft 2020-12 validator.
    import jsonschema

    d = solve(problem(), "expected")
    good_in = through_file(input_record(problem(), "expected", PolicyConfig()))
    good_dec = through_file(decision_rec(d))
    bad_in = json.loads(json.dumps(good_in))
    bad_in["vehicles"][0]["covariance_m2"] = [["x"]]
    bad_dec = json.loads(json.dumps(good_dec))
    bad_dec["core"]["p_pair_optimal"][2][1] = "0.5"
    bad_dec["core"]["cost_std"][0][0] = True  # a bool is no JSON number
    for rec, schema in ((good_in, ALLOCATION_INPUT_SCHEMA), (good_dec, DECISION_SCHEMA),
                        (bad_in, ALLOCATION_INPUT_SCHEMA), (bad_dec, DECISION_SCHEMA)):
        theirs = list(jsonschema.Draft202012Validator(schema).iter_errors(rec))
        ours = schema_errors(rec, schema)
        assert len(ours) == len(theirs)
        assert sorted(e.split(":")[0] for e in ours) == sorted(
            "$" + "".join(f"[{p}]" if isinstance(p, int) else f".{p}" for p in e.absolute_path)
            for e in theirs)
    assert schema_errors(bad_dec, DECISION_SCHEMA) == [
        "$.core.cost_std[0][0]: expected number or null, got bool True",
        "$.core.p_pair_optimal[2][1]: expected number or null, got str '0.5'",
    ]


def test_the_logged_covariance_is_used_as_is_not_repaired_twice() -> None:
    # Problem.build clips the singular covariance's tiny negative eigenvalues; doing that again
    # on the clipped matrix moves its last bits (by 1e-15 with this machine's LAPACK), so the
    # reader must not rebuild it naively.
    p = problem()
    logged = p.vehicle_cov_m2[0]
    rec = through_file(input_record(p, "expected", PolicyConfig()))
    p2, *_ = R.problem_from_record(rec)
    assert np.array_equal(p2.vehicle_cov_m2[0], logged)
