"""The Decision: what a policy chose, and how likely it is to be what perfect knowledge would do.

A Decision is the one record every consumer reads (the CLI's JSON line, the MCAP log, replay), so
it carries the whole story: the assignment, Γ0, per-vehicle expected cost and its standard
deviation, the calibrated probabilities of :mod:`gcs_alloc.alloc.confidence` (the chance that the
clairvoyant optimum agrees with each pair and with the whole plan, and that a vehicle's cost runs
over its threshold) and the plan's expected regret (its expected extra cost over the clairvoyant
optimum, in the cost's unit, and each vehicle's share), the paper's Γs and Σs where the framework
was run, and the parameters that produced it.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gcs_alloc.alloc.allocators import IntArray
from gcs_alloc.alloc.confidence import PlanConfidence, Regret
from gcs_alloc.alloc.problem import FloatArray


@dataclass(frozen=True, slots=True, kw_only=True)
class VehicleOutcome:
    """One vehicle's share of a decision.

    ``expected_cost`` and ``cost_std`` are those of the chosen pair (None without a task).
    ``p_pair_optimal`` is the probability that the clairvoyant optimum (the best assignment had
    the true positions been known) gives the vehicle this same task, or none where it has none;
    ``p_cost_over`` the probability that its true cost exceeds ``cost_threshold`` (None without a
    task); both None when the estimate is off. ``weight_share`` is the paper's Γs[i, j], the share
    of sigma-point weight that gives the vehicle this task (not a probability; None unless the
    framework was run). ``regret`` is its share of the plan's expected regret,
    E[c_i,plan(i) − c_i,opt(i)] in the cost's unit (None when not estimated, and for another plan
    than the decision's once its draws are gone: a decision read back from a log).
    """

    vehicle_id: str
    task_id: str | None
    expected_cost: float | None
    cost_std: float | None
    p_pair_optimal: float | None
    p_cost_over: float | None
    cost_threshold: float | None
    weight_share: float | None
    regret: float | None = None


def _finite_or_none(x: float | None) -> float | None:
    return None if x is None or not np.isfinite(x) else float(x)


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
    gamma_s: FloatArray | None
    sigma_s: FloatArray | None
    expected_cost: FloatArray
    cost_std: FloatArray
    confidence: PlanConfidence | None = None

    @property
    def p_plan_optimal(self) -> float | None:
        """P(the clairvoyant optimum is this whole plan); None when the estimate is off."""
        return None if self.confidence is None else self.confidence.p_plan_optimal

    @property
    def expected_regret(self) -> float | None:
        """E[cost of this plan − cost of the clairvoyant optimum], in the cost's unit
        (``confidence.cost_unit``); None when the estimate is off."""
        return None if self.confidence is None else self.confidence.regret

    def regret_of(self, task_of_vehicle: IntArray) -> Regret | None:
        """The expected regret of the plan ``task_of_vehicle`` (m,) (-1: no task): this
        decision's own, or another one (the incumbent the daemon kept) while the draws are kept.
        None when the estimate is off, or for another plan without the draws."""
        conf = self.confidence
        if conf is None:
            return None
        if np.array_equal(task_of_vehicle, self.task_of_vehicle):
            return conf.regret_estimate
        return None if conf.draw_costs is None else conf.plan_regret(task_of_vehicle)

    @property
    def assignment(self) -> dict[str, str | None]:
        return {
            vid: (self.task_ids[j] if j >= 0 else None)
            for vid, j in zip(self.vehicle_ids, self.task_of_vehicle.tolist())
        }

    @property
    def vehicles(self) -> tuple[VehicleOutcome, ...]:
        return self.outcomes(self.task_of_vehicle)

    def plan_index(self, plan: Mapping[str, str | None]) -> tuple[IntArray, NDArray[np.bool_]]:
        """A plan by ids (vehicle id → task id or None) as task indices over this decision's
        vehicles (-1: no task), and the (m,) mask of the vehicles whose task in ``plan`` is not one
        of this decision's tasks (index -1 too, but no figures can be said for them)."""
        tj = {tid: j for j, tid in enumerate(self.task_ids)}
        index = np.full(len(self.vehicle_ids), -1, dtype=np.intp)
        outside = np.zeros(len(self.vehicle_ids), dtype=bool)
        for i, vid in enumerate(self.vehicle_ids):
            tid = plan.get(vid)
            if tid is not None:
                j = tj.get(tid)
                if j is None:
                    outside[i] = True
                else:
                    index[i] = j
        return index, outside

    def outcomes(self, task_of_vehicle: IntArray) -> tuple[VehicleOutcome, ...]:
        """Each vehicle's figures on the pairs of ``task_of_vehicle`` (m,) (-1: no task): this
        decision's own plan (:attr:`vehicles`), or another one — the incumbent the daemon kept."""
        out = []
        conf = self.confidence
        p_pairs = None if conf is None else conf.pair_probability(task_of_vehicle)
        regret = self.regret_of(task_of_vehicle)
        shares = None if regret is None else regret.per_vehicle
        for i, vid in enumerate(self.vehicle_ids):
            j = int(task_of_vehicle[i])
            p_pair = None if p_pairs is None else float(p_pairs[i])
            share = None if shares is None else _finite_or_none(float(shares[i]))
            if j < 0:
                out.append(VehicleOutcome(vehicle_id=vid, task_id=None, expected_cost=None,
                                          cost_std=None, p_pair_optimal=p_pair, p_cost_over=None,
                                          cost_threshold=None, weight_share=None, regret=share))
                continue
            out.append(VehicleOutcome(
                vehicle_id=vid,
                task_id=self.task_ids[j],
                expected_cost=float(self.expected_cost[i, j]),
                cost_std=float(self.cost_std[i, j]),
                p_pair_optimal=p_pair,
                p_cost_over=None if conf is None else float(conf.cost_over[i, j]),
                cost_threshold=None if conf is None else
                float((1.0 + conf.cost_margin) * self.expected_cost[i, j]),
                weight_share=None if self.gamma_s is None else float(self.gamma_s[i, j]),
                regret=share,
            ))
        return tuple(out)

    @property
    def total_expected_cost(self) -> float:
        rows = np.flatnonzero(self.task_of_vehicle >= 0)
        return float(self.expected_cost[rows, self.task_of_vehicle[rows]].sum())

    def matrices(self) -> dict[str, FloatArray | None]:
        """The (m, n) matrices by their JSON names, in :meth:`to_json`'s order (None: not
        computed — Γs and Σs without the framework, the probabilities when not estimated)."""
        conf = self.confidence
        return {
            "gamma0": self.gamma0,
            "gamma_s": self.gamma_s,
            "sigma_s": self.sigma_s,
            "expected_cost": self.expected_cost,
            "cost_std": self.cost_std,
            "p_pair_optimal": None if conf is None else conf.pair_optimal,
            "p_cost_over": None if conf is None else conf.cost_over,
        }

    def to_json(self, matrices: bool = True) -> dict[str, Any]:
        """A JSON-ready dict (non-finite numbers become null); the CLI and the log print this.

        ``matrices=False`` leaves out the (m, n) matrices (``gamma0``, ``gamma_s``, ``sigma_s``,
        ``expected_cost``, ``cost_std``): what ``gcs-alloc solve`` prints unless asked.
        ``expected_regret`` (with ``expected_regret_se``, its standard error) is in
        ``regret_unit``, each vehicle's share in its ``regret``.
        """
        conf = self.confidence
        out: dict[str, Any] = {
            "policy": self.policy,
            "assignment": self.assignment,
            "total_expected_cost": self.total_expected_cost,
            "p_plan_optimal": self.p_plan_optimal,
            "expected_regret": None if conf is None else _finite_or_none(conf.regret),
            "expected_regret_se": None if conf is None else _finite_or_none(conf.regret_se),
            "regret_unit": None if conf is None or conf.regret is None else conf.cost_unit,
            "vehicles": [
                {
                    "id": o.vehicle_id,
                    "task": o.task_id,
                    "expected_cost": o.expected_cost,
                    "cost_std": o.cost_std,
                    "p_pair_optimal": o.p_pair_optimal,
                    "p_cost_over": o.p_cost_over,
                    "cost_threshold": o.cost_threshold,
                    "weight_share": o.weight_share,
                    "regret": o.regret,
                }
                for o in self.vehicles
            ],
            "params": self.params,
            "vehicle_ids": list(self.vehicle_ids),
            "task_ids": list(self.task_ids),
        }
        if matrices:
            for name, matrix in self.matrices().items():
                out[name] = None if matrix is None else _json_matrix(matrix)
        return out
