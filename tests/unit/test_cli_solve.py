"""``gcs-alloc solve``: the contract of ARCHITECTURE.md (matrices only with --matrices), and its
errors."""

from __future__ import annotations

import dataclasses
import io
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gcs_alloc.cli.main import main
from gcs_alloc.cli.solve import run_solve

COV = [[1.25, 0.0], [0.0, 1.25]]
SCEN2 = {
    "vehicles": [{"id": f"D{i + 1}", "position_m": p, "covariance_m2": COV}
                 for i, p in enumerate([[1, 5], [2, 2], [9, 9], [8, 4]])],
    "tasks": [{"id": f"T{j + 1}", "position_m": p}
              for j, p in enumerate([[5, 5], [2.5, 10], [10, 5], [5, 3]])],
}


#: What every decision line holds, and the (m, n) matrices that only --matrices adds.
FIELDS = {"policy", "assignment", "total_expected_cost", "p_plan_optimal", "expected_regret",
          "expected_regret_se", "regret_unit", "vehicles", "params", "vehicle_ids", "task_ids"}
VEHICLE_FIELDS = {"id", "task", "expected_cost", "cost_std", "p_pair_optimal", "p_cost_over",
                  "cost_threshold", "weight_share", "regret"}
MATRICES = {"gamma0", "gamma_s", "sigma_s", "expected_cost", "cost_std", "p_pair_optimal",
            "p_cost_over"}


def solve_text(path: str, policy: str | None = None, stdin: str | None = None,
               matrices: bool = False) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    if stdin is not None:
        old = sys.stdin
        sys.stdin = io.StringIO(stdin)
        try:
            rc = run_solve(path, policy, out, err, matrices=matrices)
        finally:
            sys.stdin = old
    else:
        rc = run_solve(path, policy, out, err, matrices=matrices)
    return rc, out.getvalue(), err.getvalue()


def test_json_file_gives_one_decision_with_the_contract_fields(tmp_path: Path):
    f = tmp_path / "s.json"
    f.write_text(json.dumps({**SCEN2, "policy": "mean"}))
    rc, out, err = solve_text(str(f))
    assert rc == 0 and err == ""
    lines = out.splitlines()
    assert len(lines) == 1
    d = json.loads(lines[0])
    assert set(d) == FIELDS  # no m x n matrix unless asked
    assert d["policy"] == "mean"
    assert d["assignment"] == {"D1": "T2", "D2": "T4", "D3": "T3", "D4": "T1"}
    assert 0 <= d["p_plan_optimal"] <= 1
    first = d["vehicles"][0]
    assert set(first) == VEHICLE_FIELDS
    assert first["id"] == "D1" and first["task"] == "T2"
    assert 0 <= first["p_pair_optimal"] <= 1 and 0 <= first["p_cost_over"] <= 1
    assert first["weight_share"] is None  # the framework did not run


def test_matrices_flag_adds_every_matrix_with_the_frameworks(tmp_path: Path):
    f = tmp_path / "s.json"
    f.write_text(json.dumps(SCEN2))
    _, plain, _ = solve_text(str(f))
    rc, out, err = solve_text(str(f), matrices=True)
    assert rc == 0 and err == ""
    d, p = json.loads(out), json.loads(plain)
    assert set(d) == FIELDS | MATRICES
    for key in MATRICES:
        assert len(d[key]) == 4 and all(len(row) == 4 for row in d[key]), key
    assert d["params"]["framework"] is True
    assert abs(sum(map(sum, d["gamma_s"])) - 4.0) < 1e-9  # Γs: one task per vehicle, on average
    assert all(v["weight_share"] is not None for v in d["vehicles"])
    # The same decision either way; --matrices only adds.
    assert d["assignment"] == p["assignment"]
    assert d["p_plan_optimal"] == p["p_plan_optimal"]
    assert d["total_expected_cost"] == p["total_expected_cost"]


def test_matrices_written_row_by_row_are_the_decisions_json(tmp_path: Path):
    # Forbidden pairs make nulls in the matrices; the streamed line must be exactly what
    # json.dumps of to_json(matrices=True) gives.
    from gcs_alloc.alloc.policies import solve
    from gcs_alloc.alloc.scenario import parse_scenario

    scen = {**SCEN2, "forbidden": [["D1", "T1"], ["D3", "T2"]], "policy": "paper"}
    f = tmp_path / "s.json"
    f.write_text(json.dumps(scen))
    rc, out, err = solve_text(str(f), matrices=True)
    assert rc == 0 and err == ""
    sc = parse_scenario(scen)
    d = solve(sc.problem, sc.policy, cost=sc.cost,
              config=dataclasses.replace(sc.config, framework=True))
    assert out == json.dumps(d.to_json(matrices=True), allow_nan=False) + "\n"
    assert json.loads(out)["expected_cost"][0][0] is None


def test_output_stays_small_at_a_large_fleet(tmp_path: Path):
    m = 300
    rng = np.random.default_rng(7)
    scenario = {
        "vehicles": [{"id": f"v{i}", "position_m": p, "covariance_m2": COV}
                     for i, p in enumerate(rng.uniform(0, 500, (m, 2)).tolist())],
        "tasks": [{"id": f"t{j}", "position_m": p}
                  for j, p in enumerate(rng.uniform(0, 500, (m, 2)).tolist())],
    }
    f = tmp_path / "big.json"
    f.write_text(json.dumps(scenario))
    rc, out, _ = solve_text(str(f))
    assert rc == 0
    assert set(json.loads(out)) == FIELDS
    # Linear in m (a few hundred bytes a vehicle), where the matrices would be 7 m² numbers.
    assert len(out) < 400 * m


_LIGHT = """
import sys
from gcs_alloc.cli.main import main
rc = main(["solve", "--input", sys.argv[1]])
heavy = ("scipy", "filterpy", "numba", "matplotlib", "pymavlink", "mcap")
loaded = sorted({name.split(".")[0] for name in sys.modules} & set(heavy))
sys.stderr.write(f"{rc} {loaded}\\n")
"""


def test_a_small_solve_loads_no_heavy_library(tmp_path: Path):
    # What keeps `gcs-alloc solve` on a few vehicles fast (issue 13: <= 0.5 s of process time).
    f = tmp_path / "s.json"
    f.write_text(json.dumps(SCEN2))
    proc = subprocess.run([sys.executable, "-c", _LIGHT, str(f)], capture_output=True, text=True,
                          timeout=60)
    assert proc.stderr.strip() == "0 []"
    assert set(json.loads(proc.stdout)) == FIELDS


def test_jsonl_keeps_input_order_and_policy_flag_overrides(tmp_path: Path):
    f = tmp_path / "s.jsonl"
    one = {**SCEN2, "id": "first"}
    two = {"id": "second", "vehicles": [{"id": "a", "position_m": [0, 0], "covariance_m2": COV},
                                        {"id": "b", "position_m": [9, 0], "covariance_m2": COV},
                                        {"id": "c", "position_m": [50, 0], "covariance_m2": COV}],
           "tasks": [{"id": "x", "position_m": [10, 0]}, {"id": "y", "position_m": [1, 0]}],
           "policy": "expected"}
    f.write_text(json.dumps(one) + "\n\n" + json.dumps(two) + "\n")
    rc, out, _ = solve_text(str(f), policy="paper")
    assert rc == 0
    a, b = (json.loads(x) for x in out.splitlines())
    assert (a["id"], b["id"]) == ("first", "second")
    assert a["policy"] == b["policy"] == "paper"
    assert b["assignment"] == {"a": "y", "b": "x", "c": None}


def test_the_confidence_draws_are_the_scenarios_own(tmp_path: Path):
    # params.confidence sets the probabilities' draws as the daemon's [policy.confidence] does:
    # another seed gives other figures, and the line says which draws made them.
    from gcs_alloc.alloc.confidence import ConfidenceParams
    from gcs_alloc.alloc.policies import PolicyConfig, solve
    from gcs_alloc.alloc.scenario import parse_scenario

    figures = {}
    for seed in (0, 5):
        conf = {"seed": seed, "samples": 64, "sampling": "independent"}
        f = tmp_path / f"s{seed}.json"
        f.write_text(json.dumps({**SCEN2, "params": {"confidence": conf}}))
        rc, out, err = solve_text(str(f))
        assert rc == 0 and err == ""
        d = json.loads(out)
        assert d["params"]["confidence"] == {"samples": 64, "seed": seed, "cost_margin": 0.2}
        figures[seed] = [v["p_pair_optimal"] for v in d["vehicles"]]
        sc = parse_scenario(SCEN2)
        ref = solve(sc.problem, sc.policy, config=PolicyConfig(
            confidence=ConfidenceParams(seed=seed, samples=64, sampling="independent")))
        assert figures[seed] == [v.p_pair_optimal for v in ref.vehicles]
    assert figures[0] != figures[5]


def test_stdin_accepts_json_lines_and_a_single_object():
    rc, out, _ = solve_text("-", stdin=json.dumps(SCEN2) + "\n" + json.dumps(SCEN2) + "\n")
    assert rc == 0 and len(out.splitlines()) == 2
    rc, out, _ = solve_text("-", stdin=json.dumps(SCEN2, indent=2))
    assert rc == 0 and len(out.splitlines()) == 1
    assert json.loads(out)["policy"] == "expected"  # the default policy


@pytest.mark.parametrize("mutate, message", [
    (lambda s: s["vehicles"][1].update(covariance_m2=[[1, 2], [2, 1]]),
     "line 2: vehicle 'D2': covariance_m2 is not positive semi-definite"),
    (lambda s: s["vehicles"][0].pop("position_m"), "line 2: vehicles\\[0\\]: missing required key 'position_m'"),
    (lambda s: s["tasks"][2].update(position_m=[1, "x"]), "line 2: tasks\\[2\\].position_m: expected a list"),
    (lambda s: s.update(policy="best"), "line 2: policy: unknown policy 'best'"),
    (lambda s: s["vehicles"][2].update(id="D1"), "line 2: duplicate vehicle id 'D1'"),
    (lambda s: s.update(colour="red"), "line 2: scenario: unknown key"),
    (lambda s: s.update(params={"samples": 0}), "line 2: params.samples"),
    (lambda s: s.update(params={"confidence": {"sampling": "sobol"}}),
     "line 2: params.confidence.sampling: expected one of latin-hypercube, independent"),
    (lambda s: s.update(params={"confidence": {"samples": -4}}),
     "line 2: params.confidence.samples: expected an integer >= 0"),
])
def test_bad_scenario_is_exit_2_with_one_line_naming_line_and_field(tmp_path: Path, mutate, message):
    bad = json.loads(json.dumps(SCEN2))
    mutate(bad)
    f = tmp_path / "s.jsonl"
    f.write_text(json.dumps(SCEN2) + "\n" + json.dumps(bad) + "\n")
    rc, out, err = solve_text(str(f))
    assert rc == 2
    assert len(out.splitlines()) == 1  # the good first line was still decided
    assert err.count("\n") == 1
    import re
    assert re.search(message, err), err


def test_unreadable_inputs_are_exit_2(tmp_path: Path):
    rc, _, err = solve_text(str(tmp_path / "missing.json"))
    assert rc == 2 and "no such file" in err
    f = tmp_path / "s.json"
    f.write_text("{not json")
    rc, _, err = solve_text(str(f))
    assert rc == 2 and "not valid JSON" in err
    g = tmp_path / "s.txt"
    g.write_text("{}")
    rc, _, err = solve_text(str(g))
    assert rc == 2 and ".json or .jsonl" in err


def test_console_script_exit_status_and_no_traceback(tmp_path: Path):
    f = tmp_path / "s.json"
    f.write_text(json.dumps({"vehicles": [], "tasks": []}))
    exe = Path(sys.executable).with_name("gcs-alloc")
    proc = subprocess.run([str(exe), "solve", "--input", str(f)], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.strip() == f"gcs-alloc solve: {f}: vehicles: the fleet is empty"
    assert "Traceback" not in proc.stderr


def test_main_dispatches_solve(tmp_path: Path, capsys):
    f = tmp_path / "s.json"
    f.write_text(json.dumps(SCEN2))
    assert main(["solve", "--input", str(f), "--policy", "monte-carlo"]) == 0
    assert json.loads(capsys.readouterr().out)["policy"] == "monte-carlo"
    assert main(["solve", "--input", str(f), "--matrices"]) == 0
    assert MATRICES <= set(json.loads(capsys.readouterr().out))


ROUTE = {"id": "r1", "cost": {"type": "travel_time", "default_speed_m_s": 5.0},
         "vehicles": [{"id": "a", "position_m": [0, 0], "covariance_m2": COV},
                      {"id": "b", "position_m": [100, 0], "covariance_m2": COV,
                       "home_m": [100, 0], "speed_m_s": 10.0}],
         "tasks": [{"id": "t1", "position_m": [10, 10], "service_s": 5.0},
                   {"id": "t2", "position_m": [20, 30]},
                   {"id": "t3", "position_m": [90, 20], "covariance_m2": COV},
                   {"id": "far", "position_m": [5000, 5000], "prize": 30.0}],
         "routes": {"solver": "exact"}}


@pytest.mark.parametrize("solver", ["exact", "pyvrp", "ortools"])
def test_a_route_scenario_prints_every_vehicles_route_and_what_was_left_out(tmp_path: Path,
                                                                             solver: str):
    f = tmp_path / "r.json"
    f.write_text(json.dumps({**ROUTE, "routes": {"solver": solver, "budget_s": 0.1}}))
    rc, out, err = solve_text(str(f))
    assert rc == 0, err
    rec = json.loads(out)
    assert rec["id"] == "r1" and rec["solver"] == solver and rec["unit"] == "s"
    assert rec["routes"] == {"a": ["t1", "t2"], "b": ["t3"]} and rec["left_out"] == ["far"]
    assert rec["prizes_left"] == 30.0
    assert rec["total_cost"] == pytest.approx(sum(rec["route_costs"].values()))
    assert rec["makespan"] == pytest.approx(max(rec["route_costs"].values()))


@pytest.mark.parametrize("solver", ["exact", "pyvrp", "ortools"])
def test_a_makespan_scenario_is_planned_by_every_solver(tmp_path: Path, solver: str):
    """PyVRP too (by bisection on a cap on every route): each gives the exact makespan here."""
    f = tmp_path / "r.json"
    f.write_text(json.dumps({**ROUTE, "routes": {"solver": solver, "objective": "makespan",
                                                 "budget_s": 0.2}}))
    rc, out, err = solve_text(str(f))
    assert rc == 0, err
    rec = json.loads(out)
    f.write_text(json.dumps({**ROUTE, "routes": {"solver": "exact", "objective": "makespan"}}))
    best = json.loads(solve_text(str(f))[1])
    assert rec["objective"] == "makespan" and rec["solver"] == solver
    assert rec["makespan"] == pytest.approx(max(rec["route_costs"].values()))
    assert rec["makespan"] + rec["prizes_left"] == pytest.approx(
        best["makespan"] + best["prizes_left"], rel=1e-3)


@pytest.mark.parametrize(("change", "message"), [
    ({"routes": {"solver": "best"}}, "routes.solver: expected one of"),
    ({"routes": {"objective": "fastest"}}, "routes.objective: expected one of"),
    ({"routes": {"budget_s": 0}}, "routes.budget_s: expected a number > 0"),
    ({"tasks": [{"id": "t1", "position_m": [1, 1], "service_s": "long"}]},
     "tasks[0].service_s: expected a number"),
    ({"vehicles": [{"id": "a", "position_m": [0, 0], "covariance_m2": COV, "home": [0, 0]}]},
     "vehicles[0]: unknown key(s) ['home']"),
])
def test_a_bad_route_scenario_is_one_line_naming_the_field(tmp_path: Path, change, message):
    f = tmp_path / "r.json"
    f.write_text(json.dumps({**ROUTE, **change}))
    rc, out, err = solve_text(str(f))
    assert rc == 2 and out == ""
    assert err.count("\n") == 1 and message in err, err


ENERGY = {"id": "e1", "cost": {"type": "distance", "default_speed_m_s": 5.0},
          "vehicles": [{"id": "full", "position_m": [0, 0], "covariance_m2": COV,
                        "home_m": [0, 0], "energy": {"remaining_pct": 95}},
                       {"id": "low", "position_m": [0, 10], "covariance_m2": COV,
                        "home_m": [0, 10], "energy": {"remaining_pct": 30}}],
          "tasks": [{"id": f"t{k}", "position_m": p, "prize": 2000}
                    for k, p in enumerate([[400, 0], [400, 400], [0, 400], [-400, 400],
                                           [-400, 0], [20, 20]])],
          "routes": {"solver": "exact"}}


@pytest.mark.parametrize("solver", ["exact", "pyvrp", "ortools"])
def test_every_route_comes_home_with_its_reserve_with_probability_one_minus_epsilon(
        tmp_path: Path, solver: str):
    f = tmp_path / "e.json"
    f.write_text(json.dumps({**ENERGY, "routes": {"solver": solver, "budget_s": 0.2}}))
    rc, out, err = solve_text(str(f))
    assert rc == 0, err
    rec = json.loads(out)
    energy = rec["energy"]
    assert set(energy) == {"full", "low"}
    for vid, e in energy.items():
        assert e["p_return_with_reserve"] >= 0.99, (vid, e)
        assert e["end_pct"] == pytest.approx(
            ENERGY["vehicles"][0 if vid == "full" else 1]["energy"]["remaining_pct"]
            - e["used_pct"])
    assert rec["left_out"]  # not everything fits in one battery
    # The low vehicle (30 %, reserve 20 %) may only hop: its limit is short, its route within it.
    assert energy["low"]["limit"] < 400 and rec["route_costs"]["low"] <= energy["low"]["limit"]
    assert rec["route_costs"]["full"] <= energy["full"]["limit"]


def test_a_vehicles_history_changes_its_limit_and_bad_energy_is_named(tmp_path: Path):
    f = tmp_path / "e.json"
    hungry = {**ENERGY["vehicles"][0], "energy": {"remaining_pct": 95, "history": [
        [100.0, 20.0, 10.0]] * 10}}  # 10 % every 100 m: four times what the prior says
    f.write_text(json.dumps({**ENERGY, "vehicles": [hungry, ENERGY["vehicles"][1]]}))
    rc, out, _ = solve_text(str(f))
    f.write_text(json.dumps(ENERGY))
    rc0, out0, _ = solve_text(str(f))
    assert rc == rc0 == 0
    assert json.loads(out)["energy"]["full"]["limit"] < \
        json.loads(out0)["energy"]["full"]["limit"] / 2
    for change, message in (
            ({"home_m": None}, "needs vehicles[0].home_m"),
            ({"energy": {"remaining_pct": 120}}, "remaining_pct: expected a number in [0, 100]"),
            ({"energy": {"remaining_pct": 50, "history": [[1, 2]]}}, "history[0]: expected"),
            ({"energy": {"remaining_pct": 50, "prior": {"per_m_pct": -1}}}, "prior: EnergyPrior")):
        v = {k: val for k, val in {**ENERGY["vehicles"][0], **change}.items() if val is not None}
        f.write_text(json.dumps({**ENERGY, "vehicles": [v]}))
        rc, out, err = solve_text(str(f))
        assert rc == 2 and message in err, err
