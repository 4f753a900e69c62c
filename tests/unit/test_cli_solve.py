"""``gcs-alloc solve``: the contract of ARCHITECTURE.md, and its errors."""

from __future__ import annotations

import io
import json
import subprocess
import sys
from pathlib import Path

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


def solve_text(path: str, policy: str | None = None, stdin: str | None = None) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    if stdin is not None:
        old = sys.stdin
        sys.stdin = io.StringIO(stdin)
        try:
            rc = run_solve(path, policy, out, err)
        finally:
            sys.stdin = old
    else:
        rc = run_solve(path, policy, out, err)
    return rc, out.getvalue(), err.getvalue()


def test_json_file_gives_one_decision_with_the_contract_fields(tmp_path: Path):
    f = tmp_path / "s.json"
    f.write_text(json.dumps({**SCEN2, "policy": "mean"}))
    rc, out, err = solve_text(str(f))
    assert rc == 0 and err == ""
    lines = out.splitlines()
    assert len(lines) == 1
    d = json.loads(lines[0])
    assert d["policy"] == "mean"
    assert d["assignment"] == {"D1": "T2", "D2": "T4", "D3": "T3", "D4": "T1"}
    assert {"total_expected_cost", "vehicles", "gamma0", "gamma_s", "sigma_s", "params"} <= set(d)
    assert d["vehicles"][0]["id"] == "D1" and 0 <= d["vehicles"][0]["confidence"] <= 1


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
