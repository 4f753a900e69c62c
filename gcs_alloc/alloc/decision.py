"""The Decision: what a policy chose, and how sure the sigma points are of it.

A Decision is the one record every consumer reads (the CLI's JSON line, the MCAP log, replay), so
it carries the whole story: the assignment, Γ0, Γs and Σs, per-vehicle expected cost and its
standard deviation, the sigma-point weight behind each pair, and the parameters that produced it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from gcs_alloc.alloc.allocators import IntArray
from gcs_alloc.alloc.problem import FloatArray


@dataclass(frozen=True, slots=True, kw_only=True)
class VehicleOutcome:
    """One vehicle's share of a decision.

    ``expected_cost`` and ``cost_std`` are those of the chosen pair (None without a task).
    ``confidence`` is the share of sigma-point weight Γs[i, j] that gives the vehicle this task,
    clipped to [0, 1]; ``weight_share`` is the unclipped Γs[i, j] (outside [0, 1] when a sigma
    weight is negative).
    """

    vehicle_id: str
    task_id: str | None
    expected_cost: float | None
    cost_std: float | None
    confidence: float | None
    weight_share: float | None


def _json_matrix(a: FloatArray) -> list[list[float | None]]:
    rows: list[list[float | None]] = np.asarray(a, dtype=np.float64).tolist()
    finite = np.isfinite(a)
    if not finite.all():  # forbidden pairs (+inf) become null, row by row
        for i, j in zip(*np.nonzero(~finite)):
            rows[int(i)][int(j)] = None
    return rows


@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class Decision:
    """A policy's decision for one problem; matrices are (m, n) over (vehicle_ids, task_ids)."""

    policy: str
    params: dict[str, Any]
    vehicle_ids: tuple[str, ...]
    task_ids: tuple[str, ...]
    task_of_vehicle: IntArray
    gamma0: FloatArray
    gamma_s: FloatArray
    sigma_s: FloatArray
    expected_cost: FloatArray
    cost_std: FloatArray

    @property
    def assignment(self) -> dict[str, str | None]:
        return {
            vid: (self.task_ids[j] if j >= 0 else None)
            for vid, j in zip(self.vehicle_ids, self.task_of_vehicle.tolist())
        }

    @property
    def vehicles(self) -> tuple[VehicleOutcome, ...]:
        out = []
        for i, vid in enumerate(self.vehicle_ids):
            j = int(self.task_of_vehicle[i])
            if j < 0:
                out.append(VehicleOutcome(vehicle_id=vid, task_id=None, expected_cost=None,
                                          cost_std=None, confidence=None, weight_share=None))
                continue
            share = float(self.gamma_s[i, j])
            out.append(VehicleOutcome(
                vehicle_id=vid,
                task_id=self.task_ids[j],
                expected_cost=float(self.expected_cost[i, j]),
                cost_std=float(self.cost_std[i, j]),
                confidence=min(1.0, max(0.0, share)),
                weight_share=share,
            ))
        return tuple(out)

    @property
    def total_expected_cost(self) -> float:
        rows = np.flatnonzero(self.task_of_vehicle >= 0)
        return float(self.expected_cost[rows, self.task_of_vehicle[rows]].sum())

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready dict (non-finite numbers become null); the CLI and the log print this."""
        return {
            "policy": self.policy,
            "assignment": self.assignment,
            "total_expected_cost": self.total_expected_cost,
            "vehicles": [
                {
                    "id": o.vehicle_id,
                    "task": o.task_id,
                    "expected_cost": o.expected_cost,
                    "cost_std": o.cost_std,
                    "confidence": o.confidence,
                    "weight_share": o.weight_share,
                }
                for o in self.vehicles
            ],
            "params": self.params,
            "vehicle_ids": list(self.vehicle_ids),
            "task_ids": list(self.task_ids),
            "gamma0": _json_matrix(self.gamma0),
            "gamma_s": _json_matrix(self.gamma_s),
            "sigma_s": _json_matrix(self.sigma_s),
            "expected_cost": _json_matrix(self.expected_cost),
            "cost_std": _json_matrix(self.cost_std),
        }
