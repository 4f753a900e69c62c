"""Calibration of the confidence figures when the vehicles' errors are correlated.

A shared GNSS error moves the whole fleet together: each vehicle's error is a common part (σ
log-uniform 0.1-0.6 × the 20 m spacing, the same draw for every vehicle) plus its own (0.05-0.5 ×).
The problem carries the joint covariance (``Problem.build(joint_covariance_m2=...)``), which the
confidence draws use. The truth is this script's own: 1,000 joint draws by a Cholesky factor,
each draw's optimum by SciPy's ``linear_sum_assignment``. Not among benchmarks/calibration.py's
families, which draw vehicles independently.

    python benchmarks/calibration_correlated.py            # 40 scenarios, seed 2026
    python benchmarks/calibration_correlated.py --scenarios 10

Prints ECE (10 bins), Brier / base and the oracle floor / base for the pair and plan events.
"""

from __future__ import annotations

import argparse

import numpy as np
from scipy.optimize import linear_sum_assignment

from gcs_alloc.alloc import Problem, Task, Vehicle, solve

SPACING_M = 20.0
TRUTH_DRAWS = 1_000


def _report(name: str, p_list: list[float], q_list: list[float]) -> str:
    p, q = np.array(p_list), np.array(q_list)
    bins = np.minimum((p * 10).astype(int), 9)
    ece = sum(abs(p[bins == b].mean() - q[bins == b].mean()) * (bins == b).sum()
              for b in range(10) if (bins == b).any()) / len(p)
    brier = float(np.mean((p - q) ** 2 + q * (1 - q)))
    base = float(q.mean() * (1 - q.mean()))
    floor = float(np.mean(q * (1 - q)))
    return (f"| {name} | {len(p)} | {ece:.3f} | {brier / base:.2f} | {floor / base:.2f} | "
            f"{p.mean():.3f} | {q.mean():.3f} |")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", type=int, default=40)
    ap.add_argument("--seed", type=int, default=2026)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    ps: list[float] = []
    qs: list[float] = []
    pp: list[float] = []
    qp: list[float] = []
    for _ in range(args.scenarios):
        m, d = int(rng.integers(3, 13)), 2
        side = SPACING_M * np.sqrt(m)
        vpos = rng.uniform(0, side, (m, d))
        tpos = rng.uniform(0, side, (m, d))
        common = float(np.exp(rng.uniform(np.log(0.1 * SPACING_M), np.log(0.6 * SPACING_M))))
        own = np.exp(rng.uniform(np.log(0.05 * SPACING_M), np.log(0.5 * SPACING_M), m))
        joint = (np.kron(np.ones((m, m)), np.eye(d) * common**2)
                 + np.kron(np.diag(own**2), np.eye(d)))
        vehicles = [Vehicle(id=f"v{i}", position_m=vpos[i],
                            covariance_m2=joint[i * d:(i + 1) * d, i * d:(i + 1) * d])
                    for i in range(m)]
        tasks = [Task(id=f"t{j}", position_m=tpos[j]) for j in range(m)]
        decision = solve(Problem.build(vehicles, tasks, joint_covariance_m2=joint))
        plan = decision.task_of_vehicle
        chol = np.linalg.cholesky(joint)
        hits = np.zeros(m)
        plan_hits = 0
        for _ in range(TRUTH_DRAWS):
            x = vpos + (chol @ rng.standard_normal(m * d)).reshape(m, d)
            rows, cols = linear_sum_assignment(np.linalg.norm(x[:, None] - tpos[None], axis=-1))
            opt = np.full(m, -1)
            opt[rows] = cols
            hits += opt == plan
            plan_hits += int((opt == plan).all())
        ps += [float(o.p_pair_optimal or 0.0) for o in decision.vehicles]
        qs += list(hits / TRUTH_DRAWS)
        pp.append(float(decision.p_plan_optimal or 0.0))
        qp.append(plan_hits / TRUTH_DRAWS)
    print(f"correlated vehicles: {args.scenarios} scenarios, truth {TRUTH_DRAWS} joint draws each")
    print("| event | events | ECE | Brier/base | floor/base | mean p | mean q |")
    print("|---|---|---|---|---|---|---|")
    print(_report("pair", ps, qs))
    print(_report("plan", pp, qp))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
