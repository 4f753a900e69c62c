"""The paper reproduction: its scenarios, its measurements, and its figure."""

from __future__ import annotations

import io
import subprocess
import sys
from pathlib import Path

import numpy as np

from gcs_alloc import paper
from gcs_alloc.cli.paper import run_paper


def test_reproduction_measures_every_policy_against_the_oracle():
    reps = paper.reproduce(samples=4000, seed=1)
    s1, s2 = reps
    assert all(d.assignment == {f"D{i}": f"T{i}" for i in range(1, 5)} for d in s1.decisions.values())
    np.testing.assert_array_equal(s2.decisions["mean"].gamma0, paper.PRINTED_GAMMA0)
    oracle = s2.costs["oracle"].mean
    # No assignment fixed before the positions are known beats re-solving with them.
    assert all(est.mean >= oracle for name, est in s2.costs.items() if name != "oracle")
    # The paper's printed Γf is measurably worse than Γ0 on its own scenario.
    gap = s2.costs["paper as printed"].mean - s2.costs["mean"].mean
    assert gap > 5 * s2.costs["mean"].std_error
    # Same draws for every assignment: scenario 1's policies all agree, so their costs are equal.
    assert len({round(e.mean, 12) for k, e in s1.costs.items() if k != "oracle"}) == 1


def test_printed_matrices_with_our_rule_give_the_printed_gamma_f():
    np.testing.assert_array_equal(np.eye(4)[paper.printed_matrices_interpreted()],
                                  paper.PRINTED_GAMMA_F)


def test_paper_command_prints_matrices_and_writes_a_png(tmp_path: Path):
    out = io.StringIO()
    png = tmp_path / "fig.png"
    assert run_paper(2000, 0, png, out) == 0
    text = out.getvalue()
    for needle in ("Γ0 (mean)", "Γs", "Σs", "Γf", "paper (κ=3−L)", "oracle (clairvoyant)",
                   "paper as printed", "claims Γf costs 30% less"):
        assert needle in text
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert png.stat().st_size > 20_000


def test_policy_benchmark_smoke_run():
    bench = Path(__file__).resolve().parents[2] / "benchmarks" / "policies.py"
    proc = subprocess.run([sys.executable, str(bench), "--quick"], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "excess expected cost" in proc.stdout and "expected, julier" in proc.stdout


def test_independent_sigma_vote_matches_the_framework_at_the_papers_spread():
    import importlib.util

    path = Path(__file__).resolve().parents[2] / "benchmarks" / "paper_sigma_search.py"
    spec = importlib.util.spec_from_file_location("paper_sigma_search", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    from gcs_alloc.alloc.costs import DistanceCost
    from gcs_alloc.alloc.framework import propagate_allocation
    from gcs_alloc.alloc.policies import PAPER_SIGMA

    ours = propagate_allocation(paper.scenario_2(), DistanceCost(), PAPER_SIGMA).gamma_s
    np.testing.assert_allclose(mod.gamma_s(np.sqrt(3.0)), ours, atol=1e-12)
