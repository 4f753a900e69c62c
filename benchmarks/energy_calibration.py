"""Is ``p_return_with_reserve`` a calibrated probability? Scored against Monte Carlo truth.

Each scenario draws a vehicle's true consumption (per metre, per second) from the prior, flies a
history of 0-30 legs whose reported use (true model + Brownian disturbance) updates its
``EnergyModel``, then plans a route from its uncertain position (σ 2-15 m; the legs' expected
costs and spread from ``gcs_alloc.routes.leg_costs``) over 1-6 tasks and home. The route's length
is scaled so that the predicted margin spans "surely fine" to "surely not". The truth: the
vehicle's true start drawn from its covariance, the true route distance and time, the true
consumption with its disturbance; the event: it lands with at least the reserve.

Reports ECE (10 equal-width bins), the rms error and Brier score against the base rate, per
family (no history / some history; small and large position uncertainty) and pooled.

    python benchmarks/energy_calibration.py [--scenarios 6000] [--seed 0]

Prints figures; asserts nothing.
"""

from __future__ import annotations

import argparse
import itertools

import numpy as np

from gcs_alloc.energy import EnergyPrior, route_energy
from gcs_alloc.routes import RouteTask, RouteVehicle, leg_costs, route_cost


def scenario(rng: np.random.Generator, prior: EnergyPrior, history: tuple[int, int],
             sigma_m: tuple[float, float]) -> tuple[float, bool]:
    truth = np.maximum(rng.multivariate_normal(prior.model().mean, prior.model().cov), 1e-5)
    q = prior.process_pct2_per_s
    speed = float(rng.uniform(4.0, 8.0))
    model = prior.model()
    for _ in range(int(rng.integers(*history))):
        d = float(rng.uniform(20, 200))
        t = d / speed + float(rng.uniform(0, 20))
        used = float(truth @ [d, t] + rng.normal(0, np.sqrt(q * t)))
        model = model.updated(d, t, used)
    sigma = float(rng.uniform(*sigma_m))
    n = int(rng.integers(1, 7))
    scale = float(rng.uniform(50, 400))
    start = rng.uniform(-1, 1, 2) * scale
    tasks = [rng.uniform(-1, 1, 2) * scale for _ in range(n)]
    home = np.zeros(2)
    vehicle = RouteVehicle(id="v", position_m=start, covariance_m2=np.eye(2) * sigma**2,
                           speed_m_s=speed, home_m=home)
    service = [float(rng.uniform(0, 30)) for _ in range(n)]
    legs = leg_costs([vehicle], [RouteTask(id=f"t{j}", position_m=p, service_s=0.0)
                                 for j, p in enumerate(tasks)])
    order = list(range(n))
    distance = route_cost(legs, 0, order)
    var = float(legs.first_std[0, 0] ** 2)
    extra = sum(service) + 20.0  # takeoff and landing
    remaining = float(rng.uniform(30, 100))
    reserve = prior.reserve_pct
    predicted = route_energy(model, remaining_pct=remaining, distance_m=distance,
                             distance_var_m2=var, speed_m_s=speed, extra_s=extra,
                             reserve_pct=reserve)
    # Truth: the true start, the true route, the true consumption.
    true_start = start + rng.normal(0, sigma, 2)
    points = [true_start, *tasks, home]
    true_d = float(sum(np.linalg.norm(b - a) for a, b in itertools.pairwise(points)))
    true_t = true_d / speed + extra
    used = float(truth @ [true_d, true_t] + rng.normal(0, np.sqrt(q * true_t)))
    return predicted.p_return_with_reserve, remaining - used >= reserve


def score(p: np.ndarray, y: np.ndarray) -> dict[str, float]:
    bins = np.minimum((p * 10).astype(int), 9)
    ece = sum(abs(p[bins == b].mean() - y[bins == b].mean()) * (bins == b).mean()
              for b in range(10) if (bins == b).any())
    base = y.mean()
    brier = float(np.mean((p - y) ** 2))
    return {"n": len(p), "ece": float(ece), "brier": brier,
            "brier_base": float(base * (1 - base)), "rate": float(base)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenarios", type=int, default=6000)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    prior = EnergyPrior()
    families = {"no history, σ 2-5 m": ((0, 1), (2.0, 5.0)),
                "history 5-30 legs, σ 2-5 m": ((5, 31), (2.0, 5.0)),
                "no history, σ 5-15 m": ((0, 1), (5.0, 15.0)),
                "history 5-30 legs, σ 5-15 m": ((5, 31), (5.0, 15.0))}
    rng = np.random.default_rng(args.seed)
    per = args.scenarios // len(families)
    pooled_p, pooled_y = [], []
    print("| family | scenarios | P(return) ECE | Brier | Brier of the base rate | rate |")
    print("|---|---|---|---|---|---|")
    for name, (history, sigma) in families.items():
        ps, ys = zip(*(scenario(rng, prior, history, sigma) for _ in range(per)), strict=True)
        p, y = np.array(ps), np.array(ys, dtype=float)
        pooled_p.append(p)
        pooled_y.append(y)
        s = score(p, y)
        print(f"| {name} | {s['n']} | {s['ece']:.4f} | {s['brier']:.4f} | "
              f"{s['brier_base']:.4f} | {s['rate']:.3f} |")
    s = score(np.concatenate(pooled_p), np.concatenate(pooled_y))
    print(f"| pooled | {s['n']} | {s['ece']:.4f} | {s['brier']:.4f} | {s['brier_base']:.4f} | "
          f"{s['rate']:.3f} |")


if __name__ == "__main__":
    main()
