"""``gcs-alloc paper``: the paper's scenarios reproduced and measured, with a figure."""

from __future__ import annotations

from pathlib import Path
from typing import TextIO

import numpy as np

from gcs_alloc import paper
from gcs_alloc.alloc.evaluate import ORACLE
from gcs_alloc.alloc.policies import FRAMEWORK_SIGMA, PAPER_SIGMA


def _matrix(name: str, a: np.ndarray, out: TextIO) -> None:
    out.write(f"  {name} =\n")
    out.writelines("    [" + "  ".join(f"{x:6.3f}" for x in row) + "]\n" for row in a)


def _pairs(ids: tuple[str, ...], tids: tuple[str, ...], a: np.ndarray) -> str:
    return ", ".join(f"{v}→{tids[j] if j >= 0 else '-'}" for v, j in zip(ids, a.tolist()))


def _sigma_label(sigma: dict[str, object]) -> str:
    kappa = "3-L" if sigma["kappa"] is None else sigma["kappa"]
    if sigma["kind"] == "julier":
        return f"julier kappa={kappa}"
    return f"merwe alpha={sigma['alpha']} beta={sigma['beta']} kappa={kappa}"


def run_paper(samples: int, seed: int, figure: Path | None, out: TextIO) -> int:
    reports = paper.reproduce(samples=samples, seed=seed)
    out.write(f"Reproducing Sun & Escamilla: {samples} Monte Carlo samples of the true positions "
              f"(seed {seed}).\nThe framework is run twice: with the paper's own sigma points "
              f"({_sigma_label(PAPER_SIGMA.to_dict())}) and with our default "
              f"({_sigma_label(FRAMEWORK_SIGMA.to_dict())}).\n")
    for rep in reports:
        prob = rep.problem
        out.write(f"\n== {rep.name} ==\n")
        _matrix("Γ0 (mean)", rep.decisions["mean"].gamma0, out)
        for key, label in ((paper.PAPER_AS_PUBLISHED, "paper's sigma points"),
                           ("paper", "default sigma points")):
            d = rep.decisions[key]
            assert d.gamma_s is not None and d.sigma_s is not None  # the paper policy runs it
            out.write(f"  -- framework, {label} ({_sigma_label(d.params['sigma'])}):\n")
            _matrix("Γs", d.gamma_s, out)
            _matrix("Σs", d.sigma_s, out)
            _matrix("Γf", np.eye(prob.n)[d.task_of_vehicle], out)
        out.write("  assignments:\n")
        out.writelines(f"    {name:<14} {_pairs(prob.vehicle_ids, prob.task_ids, dec.task_of_vehicle)}\n"
                       for name, dec in rep.decisions.items())
        base = rep.costs["mean"].mean
        out.write("  expected overall cost (Monte Carlo, common samples):\n")
        out.write(f"    {'assignment':<22} {'E[C] m':>9} {'± s.e.':>8} {'vs Γ0':>8}\n")
        for name, est in rep.costs.items():
            label = "oracle (clairvoyant)" if name == ORACLE else name
            out.write(f"    {label:<22} {est.mean:9.4f} {est.std_error:8.4f} "
                      f"{100 * (est.mean - base) / base:+7.2f}%\n")
    rep2 = reports[1]
    interp = paper.printed_matrices_interpreted()
    out.write("\nThe paper's printed Γs and Σs, interpreted with our rule for Γs ≤ 0, give "
              f"{_pairs(rep2.problem.vehicle_ids, rep2.problem.task_ids, interp)} "
              f"({'equal to' if np.array_equal(np.eye(4)[interp], paper.PRINTED_GAMMA_F) else 'unlike'}"
              " the paper's printed Γf).\n")
    printed = rep2.costs["paper as printed"].mean
    g0 = rep2.costs["mean"].mean
    def rel(key: str) -> str:
        return f"{100 * (rep2.costs[key].mean - g0) / g0:+.1f}%"

    out.write(f"The paper claims Γf costs 30% less than Γ0. Measured on scenario 2: the paper's "
              f"printed Γf {100 * (printed - g0) / g0:+.1f}% vs Γ0; our Γf with the paper's sigma "
              f"points {rel(paper.PAPER_AS_PUBLISHED)}, with the default ones {rel('paper')}; "
              f"minimum expected cost {rel('expected')}; even the clairvoyant oracle, which knows "
              f"the true positions, only reaches {rel(ORACLE)}.\n")
    if figure is not None:
        from gcs_alloc.report.figure import draw_scenarios

        panels = []
        for rep in reports:
            panels.append((rep.name, rep.problem, {
                "Γ0 (mean)": rep.decisions["mean"].task_of_vehicle,
                "Γf (paper, κ=3−L)": rep.decisions[paper.PAPER_AS_PUBLISHED].task_of_vehicle,
                "expected (default)": rep.decisions["expected"].task_of_vehicle,
            }))
        path = draw_scenarios(panels, figure)
        out.write(f"figure: {path}\n")
    return 0
