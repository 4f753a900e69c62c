"""Re-derive one logged decision from its logged input and say exactly what differs. Pure.

What this is for: :func:`replay_decision` solves the logged problem again with the logged policy,
cost and parameters and compares the result with the logged decision — the assignment exactly,
every figure (Γ0, Γs and Σs where the framework ran, E[c], its spread, the total, and the
calibrated probabilities: P(optimal pair), P(cost over), P(optimal plan), and the expected regret
with its standard error and per-vehicle shares, re-derived from the logged seed) within a
tolerance — and, when the daemon recorded its hysteresis, re-derives the incumbent's cost, the
verdict, the free vehicles' plan and the probabilities and regret of that plan. A log written
before the regret has none: replay says so in a note, not as a difference.
:func:`what_if` re-decides the same problem under another policy and costs both plans.

Tolerance: two numbers agree when ``|a - b| <= tolerance * max(1, |a|, |b|)`` (absolute below 1,
relative above); ``+inf`` (a forbidden pair) only agrees with ``+inf``.

What it must not do: read files or clocks (``replay.log`` reads the log).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any, Final, TypedDict

import numpy as np

from gcs_alloc.alloc.confidence import Regret
from gcs_alloc.alloc.decision import Decision
from gcs_alloc.alloc.policies import POLICIES, solve
from gcs_alloc.alloc.problem import FloatArray
from gcs_alloc.errors import GcsAllocError, InputError
from gcs_alloc.mcaplog.records import (
    AllocationInput,
    LoggedDecision,
    applied_confidence,
    applied_regret,
)
from gcs_alloc.replay import DEFAULT_TOLERANCE
from gcs_alloc.supervisor.engine import hysteresis

__all__ = [
    "DEFAULT_TOLERANCE",
    "DecisionReplay",
    "Difference",
    "PlanPart",
    "Status",
    "WhatIf",
    "assignment_cost",
    "compare_core",
    "deviation",
    "replay_decision",
    "what_if",
]

_MATRICES: Final = ("gamma0", "gamma_s", "sigma_s", "expected_cost", "cost_std",
                     "p_pair_optimal", "p_cost_over")


def _matrix(decision: Decision, name: str) -> FloatArray | None:
    """One of :data:`_MATRICES` of ``decision``; None where it was not computed (Γs and Σs
    without the framework, the probabilities when not estimated)."""
    conf = decision.confidence
    if name == "p_pair_optimal":
        return None if conf is None else conf.pair_optimal
    if name == "p_cost_over":
        return None if conf is None else conf.cost_over
    matrix: FloatArray | None = getattr(decision, name)
    return matrix


class Status(StrEnum):
    """How the replay of one decision came out."""

    IDENTICAL = "identical"  # re-derived: same assignment, figures within tolerance
    DIFFERENT = "different"  # something differs (see the differences)
    UNREPLAYABLE = "unreplayable"  # a record is malformed, or one of the pair is missing
    CUT = "cut"  # the input is the last thing before the log was cut short: not a failure


@dataclass(frozen=True, slots=True, kw_only=True)
class Difference:
    """One thing that differs. ``field`` is a path (``assignment['3']``, ``gamma_s``); those of
    the plan as applied (after hysteresis) start with ``applied.``."""

    field: str
    logged: Any
    replayed: Any
    detail: str = ""

    def to_json(self) -> dict[str, Any]:
        return {"field": self.field, "logged": _jsonable(self.logged),
                "replayed": _jsonable(self.replayed), "detail": self.detail}

    def __str__(self) -> str:
        if self.logged is None and self.replayed is None:
            return f"{self.field}: {self.detail}"
        tail = f" ({self.detail})" if self.detail else ""
        return f"{self.field}: logged {self.logged!r}, replayed {self.replayed!r}{tail}"


@dataclass(frozen=True, slots=True, kw_only=True)
class PlanPart:
    """A vehicle on which two plans part, with the expected cost of its pair in each."""

    vehicle_id: str
    logged_task: str | None
    what_if_task: str | None
    logged_cost: float | None
    what_if_cost: float | None

    def to_json(self) -> dict[str, Any]:
        return {"vehicle": self.vehicle_id, "logged_task": self.logged_task,
                "what_if_task": self.what_if_task, "logged_cost": self.logged_cost,
                "what_if_cost": self.what_if_cost}


@dataclass(frozen=True, slots=True, kw_only=True)
class WhatIf:
    """One decision re-decided with another policy; both plans costed on the same E[c_ij].

    The matrix is the logged decision's (the daemon's own estimate of E[c_ij]), so the figures
    compare the *choices*, not two estimators.
    """

    decision_id: int
    logged_policy: str
    policy: str
    logged_cost: float
    what_if_cost: float
    parts: tuple[PlanPart, ...]

    @property
    def delta(self) -> float:
        return self.what_if_cost - self.logged_cost

    def to_json(self) -> dict[str, Any]:
        return {"decision_id": self.decision_id, "logged_policy": self.logged_policy,
                "policy": self.policy, "logged_cost": self.logged_cost,
                "what_if_cost": self.what_if_cost, "delta": self.delta,
                "parts": [p.to_json() for p in self.parts]}


class _ReplayHeader(TypedDict):
    """The fields of a :class:`DecisionReplay` that every outcome of :func:`replay_decision`
    shares."""

    decision_id: int | None
    now_s: float | None
    t_s: float | None
    trigger: str | None


@dataclass(frozen=True, slots=True, kw_only=True)
class DecisionReplay:
    """The replay of one decision.

    ``t_s`` is seconds since the first decision of the log; ``max_deviation`` the largest
    normalised deviation seen over all figures (0 when bit-for-bit equal).
    """

    decision_id: int | None
    now_s: float | None
    t_s: float | None
    trigger: str | None
    status: Status
    differences: tuple[Difference, ...] = ()
    max_deviation: float = 0.0
    notes: tuple[str, ...] = ()
    what_if: WhatIf | None = None
    assignment: Mapping[str, str | None] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return {
            "decision_id": self.decision_id,
            "decision_monotonic_s": self.now_s,
            "t_s": self.t_s,
            "trigger": self.trigger,
            "status": self.status.value,
            "max_deviation": self.max_deviation,
            "assignment": dict(self.assignment),
            "differences": [d.to_json() for d in self.differences],
            "notes": list(self.notes),
            "what_if": None if self.what_if is None else self.what_if.to_json(),
        }


def _jsonable(x: Any) -> Any:
    if isinstance(x, float) and not np.isfinite(x):
        return None if np.isnan(x) else ("inf" if x > 0 else "-inf")
    if isinstance(x, tuple):
        return list(x)
    return x


def deviation(a: float, b: float) -> float:
    """Normalised |a - b| (0 when equal, inf when one is inf and the other not)."""
    if a == b or (np.isnan(a) and np.isnan(b)):
        return 0.0
    if not (np.isfinite(a) and np.isfinite(b)):
        return float("inf")
    return abs(a - b) / max(1.0, abs(a), abs(b))


def _matrix_deviation(a: FloatArray, b: FloatArray) -> tuple[float, tuple[int, int] | None]:
    if a.shape != b.shape:
        return float("inf"), None
    same = (a == b) | (np.isnan(a) & np.isnan(b))
    if bool(same.all()):
        return 0.0, None
    with np.errstate(invalid="ignore"):
        finite = np.isfinite(a) & np.isfinite(b)
        dev = np.where(same, 0.0, np.inf)
        scale = np.maximum(1.0, np.maximum(np.abs(a), np.abs(b)))
        dev = np.where(finite & ~same, np.abs(a - b) / np.where(finite, scale, 1.0), dev)
    k = int(np.argmax(dev))
    idx = np.unravel_index(k, dev.shape)
    return float(dev[idx]), (int(idx[0]), int(idx[1]))


def assignment_cost(expected_cost: FloatArray, task_of_vehicle: Sequence[int] | Any) -> float:
    """Σ E[c_ij] over the assigned pairs of ``task_of_vehicle`` ((m,), -1 for none)."""
    idx = np.asarray(task_of_vehicle, dtype=np.intp)
    rows = np.flatnonzero(idx >= 0)
    return float(expected_cost[rows, idx[rows]].sum())


def compare_core(logged: Decision, replayed: Decision, tolerance: float,
                 diffs: list[Difference], notes: list[str]) -> float:
    """Append to ``diffs`` what differs between two core decisions; the largest deviation."""
    worst = 0.0
    if logged.policy != replayed.policy:
        diffs.append(Difference(field="policy", logged=logged.policy, replayed=replayed.policy))
    if logged.vehicle_ids != replayed.vehicle_ids or logged.task_ids != replayed.task_ids:
        diffs.append(Difference(
            field="vehicle_ids/task_ids",
            logged=[list(logged.vehicle_ids), list(logged.task_ids)],
            replayed=[list(replayed.vehicle_ids), list(replayed.task_ids)],
            detail="the decision is not over the problem it was logged with"))
        return float("inf")
    la, ra = logged.assignment, replayed.assignment
    for vid in logged.vehicle_ids:
        if la[vid] != ra[vid]:
            diffs.append(Difference(field=f"assignment[{vid!r}]", logged=la[vid],
                                    replayed=ra[vid]))
    logged_params = {k: v for k, v in logged.params.items() if k != "version"}
    replayed_params = {k: v for k, v in replayed.params.items() if k != "version"}
    if logged_params != replayed_params:
        for key in sorted(set(logged_params) | set(replayed_params)):
            if key not in logged_params:
                # A parameter newer than the log (one of schema 1 has no ``confidence``): the
                # reader gave it the value the writing version had; the figures say the rest.
                notes.append(f"params.{key} is not in the log (older than it); replayed with "
                             f"{replayed_params[key]!r}")
            elif logged_params.get(key) != replayed_params.get(key):
                diffs.append(Difference(field=f"params.{key}", logged=logged_params.get(key),
                                        replayed=replayed_params.get(key)))
    if logged.params.get("version") != replayed.params.get("version"):
        notes.append(f"decided by gcs-alloc {logged.params.get('version')}, replayed with "
                     f"{replayed.params.get('version')}")
    for name in _MATRICES:
        a, b = _matrix(logged, name), _matrix(replayed, name)
        if a is None or b is None:
            if a is not b:
                diffs.append(Difference(
                    field=name, logged=None if a is None else list(a.shape),
                    replayed=None if b is None else list(b.shape),
                    detail="computed on one side only"))
                worst = float("inf")
            continue
        dev, where = _matrix_deviation(a, b)
        worst = max(worst, dev)
        if dev > tolerance:
            if where is None:
                diffs.append(Difference(field=name, logged=list(a.shape), replayed=list(b.shape),
                                        detail="shapes differ"))
            else:
                i, j = where
                diffs.append(Difference(
                    field=f"{name}[{logged.vehicle_ids[i]!r}, {logged.task_ids[j]!r}]",
                    logged=float(a[i, j]), replayed=float(b[i, j]),
                    detail=f"largest deviation {dev:.3g} > tolerance {tolerance:g}"))
    dev = deviation(logged.total_expected_cost, replayed.total_expected_cost)
    worst = max(worst, dev)
    if dev > tolerance:
        diffs.append(Difference(field="total_expected_cost", logged=logged.total_expected_cost,
                                replayed=replayed.total_expected_cost,
                                detail=f"deviation {dev:.3g} > tolerance {tolerance:g}"))
    worst = max(worst, _compare_number("p_plan_optimal", logged.p_plan_optimal,
                                       replayed.p_plan_optimal, tolerance, diffs))
    lc, rc = logged.confidence, replayed.confidence
    worst = max(worst, _compare_regret(
        "", None if lc is None else lc.regret_estimate,
        None if rc is None else rc.regret_estimate, replayed.vehicle_ids, tolerance, diffs,
        notes))
    if lc is not None and rc is not None and lc.method not in ("unknown", rc.method):
        notes.append(f"probabilities solved by the {lc.method} method, replayed by the "
                     f"{rc.method} method")
    return worst


def _compare_number(name: str, logged: float | None, replayed: float | None, tolerance: float,
                    diffs: list[Difference]) -> float:
    if logged is None or replayed is None:
        if logged is not replayed:
            diffs.append(Difference(field=name, logged=logged, replayed=replayed))
            return float("inf")
        return 0.0
    dev = deviation(logged, replayed)
    if dev > tolerance:
        diffs.append(Difference(field=name, logged=logged, replayed=replayed,
                                detail=f"deviation {dev:.3g} > tolerance {tolerance:g}"))
    return dev


def _compare_regret(prefix: str, logged: Regret | None, replayed: Regret | None,
                    vehicle_ids: Sequence[str], tolerance: float, diffs: list[Difference],
                    notes: list[str] | None) -> float:
    """The expected regret (total, standard error, each vehicle's share) of one plan, logged
    and re-derived. ``notes`` None: the log has the regret, so a missing one is a difference;
    else a log written before the regret, which has none, gets a note."""
    if replayed is not None and not np.isfinite(replayed.total):
        replayed = None  # a plan with a forbidden pair: logged as null
    if logged is None and replayed is not None:
        if notes is None:
            diffs.append(Difference(field=f"{prefix}expected_regret", logged=None,
                                    replayed=replayed.total))
            return float("inf")
        notes.append(f"{prefix}expected_regret is not in the log (written before it); "
                     f"replayed {replayed.total!r}")
        return 0.0
    if logged is None:
        return 0.0
    if replayed is None:
        diffs.append(Difference(field=f"{prefix}expected_regret", logged=logged.total,
                                replayed=None))
        return float("inf")
    worst = _compare_number(f"{prefix}expected_regret", logged.total, replayed.total, tolerance,
                            diffs)
    worst = max(worst, _compare_number(f"{prefix}expected_regret_se", logged.standard_error,
                                       replayed.standard_error, tolerance, diffs))
    if logged.unit != replayed.unit:
        diffs.append(Difference(field=f"{prefix}regret_unit", logged=logged.unit,
                                replayed=replayed.unit))
    a, b = logged.per_vehicle, replayed.per_vehicle
    if a.shape != b.shape:
        diffs.append(Difference(field=f"{prefix}vehicle_regret", logged=list(a.shape),
                                replayed=list(b.shape), detail="shapes differ"))
        return float("inf")
    dev, where = _matrix_deviation(a[None, :], b[None, :])
    if dev > tolerance and where is not None:
        i = where[1]
        diffs.append(Difference(field=f"{prefix}vehicle_regret[{vehicle_ids[i]!r}]",
                                logged=float(a[i]), replayed=float(b[i]),
                                detail=f"largest deviation {dev:.3g} > tolerance {tolerance:g}"))
    return max(worst, dev)


def _logged_applied_regret(logged: LoggedDecision, vehicle_ids: Sequence[str]) -> Regret | None:
    """The logged regret of the plan as applied, as a :class:`Regret` over ``vehicle_ids``."""
    if logged.expected_regret is None:
        return None
    shares = logged.vehicle_regret or {}
    return Regret(total=logged.expected_regret, standard_error=logged.expected_regret_se,
                  per_vehicle=np.array([shares.get(v, np.nan) for v in vehicle_ids]),
                  unit=logged.regret_unit)


def _compare_engine(inp: AllocationInput, logged: LoggedDecision, replayed: Decision,
                    tolerance: float, diffs: list[Difference]) -> float:
    free = set(replayed.vehicle_ids)
    for vid, tid in sorted(inp.pinned.items()):
        if logged.plan.get(vid) != tid:
            diffs.append(Difference(field=f"plan[{vid!r}]", logged=logged.plan.get(vid),
                                    replayed=tid, detail="a pinned pair (dwell) is not kept"))
    logged_free_plan = {v: t for v, t in logged.plan.items() if v in free and t is not None}
    if inp.incumbent is None or inp.min_improvement is None:
        # Without the hysteresis record only the candidate can be checked against the plan.
        if not logged.kept_incumbent:
            cand = {v: t for v, t in replayed.assignment.items() if t is not None}
            if logged_free_plan != cand:
                diffs.append(Difference(field="plan", logged=logged_free_plan, replayed=cand,
                                        detail="the plan applied is not the core's decision"))
                return float("inf")
        worst = _compare_number("candidate_cost", logged.candidate_cost,
                                replayed.total_expected_cost, tolerance, diffs)
        return max(worst, _compare_applied(logged, replayed, logged_free_plan, tolerance, diffs))
    verdict = hysteresis(replayed, inp.incumbent, inp.min_improvement, inp.switch_cost)
    kept, inc_cost, cand_cost, plan = (verdict.kept_incumbent, verdict.incumbent_cost,
                                       verdict.candidate_cost, verdict.plan)
    worst = 0.0
    if kept != logged.kept_incumbent:
        diffs.append(Difference(field="kept_incumbent", logged=logged.kept_incumbent,
                                replayed=kept))
        worst = float("inf")
    worst = max(worst, _compare_number("incumbent_cost", logged.incumbent_cost, inc_cost,
                                       tolerance, diffs))
    worst = max(worst, _compare_number("candidate_cost", logged.candidate_cost, cand_cost,
                                       tolerance, diffs))
    if logged_free_plan != plan:
        diffs.append(Difference(field="plan", logged=logged_free_plan, replayed=plan,
                                detail="the free vehicles' plan after hysteresis"))
        worst = float("inf")
    return max(worst, _compare_applied(logged, replayed, plan, tolerance, diffs))


def _compare_applied(logged: LoggedDecision, replayed: Decision, plan: Mapping[str, str],
                     tolerance: float, diffs: list[Difference]) -> float:
    """The probabilities and the regret of the plan as applied (the incumbent's pairs when it
    was kept), re-derived from the replayed decision's draws."""
    p_min, p_plan = applied_confidence(replayed, plan)
    worst = _compare_number("applied.p_pair_optimal_min", logged.p_pair_optimal_min, p_min,
                            tolerance, diffs)
    worst = max(worst, _compare_number("applied.p_plan_optimal", logged.p_plan_optimal, p_plan,
                                       tolerance, diffs))
    # The core's regret says whether the log has any: the note, if one is due, is the core's.
    core = logged.decision
    has_regret = core is not None and core.confidence is not None and (
        core.confidence.regret is not None)
    return max(worst, _compare_regret(
        "applied.", _logged_applied_regret(logged, replayed.vehicle_ids),
        applied_regret(replayed, plan), replayed.vehicle_ids, tolerance, diffs,
        None if has_regret else []))


def replay_decision(inp: AllocationInput, logged: LoggedDecision, *,
                    tolerance: float = DEFAULT_TOLERANCE, t_s: float | None = None,
                    what_if_policy: str | None = None) -> DecisionReplay:
    """Re-solve ``inp`` and compare with ``logged`` (optionally also re-decide under a policy).

    Raises
    ------
    InputError
        ``what_if_policy`` is not a policy name, or ``tolerance`` is negative.
    """
    if not tolerance >= 0:
        raise InputError(f"tolerance must be >= 0, got {tolerance!r}")
    if what_if_policy is not None and what_if_policy not in POLICIES:
        raise InputError(f"policy: unknown policy {what_if_policy!r} "
                         f"(expected one of {', '.join(POLICIES)})")
    diffs: list[Difference] = []
    notes: list[str] = []
    base: _ReplayHeader = {"decision_id": inp.decision_id, "now_s": inp.now_s, "t_s": t_s,
                           "trigger": inp.trigger}
    if inp.now_s != logged.now_s:
        diffs.append(Difference(field="decision_monotonic_s", logged=logged.now_s,
                                replayed=inp.now_s, detail="input and decision disagree"))
    if inp.problem is None or inp.cost is None:
        if logged.decision is not None:
            diffs.append(Difference(field="core", logged="a decision", replayed=None,
                                    detail="the input holds no problem to solve"))
        status = Status.DIFFERENT if diffs else Status.IDENTICAL
        return DecisionReplay(**base, status=status, differences=tuple(diffs),
                              notes=("nothing to solve",), assignment=dict(logged.plan))
    if logged.decision is None:
        diffs.append(Difference(field="core", logged=None, replayed="a decision",
                                detail="the input holds a problem but no decision was logged"))
        return DecisionReplay(**base, status=Status.DIFFERENT, differences=tuple(diffs),
                              max_deviation=float("inf"), assignment=dict(logged.plan))
    try:
        replayed = solve(inp.problem, inp.policy, cost=inp.cost, config=inp.policy_config)
    except GcsAllocError as exc:
        diffs.append(Difference(field="solve", logged="a decision", replayed=None,
                                detail=f"the core refuses the logged input: {exc}"))
        return DecisionReplay(**base, status=Status.DIFFERENT, differences=tuple(diffs),
                              max_deviation=float("inf"), assignment=dict(logged.plan))
    worst = compare_core(logged.decision, replayed, tolerance, diffs, notes)
    worst = max(worst, _compare_engine(inp, logged, replayed, tolerance, diffs))
    _compare_commit(inp, logged, replayed, diffs)
    wi = None if what_if_policy is None else what_if(inp, logged, what_if_policy)
    return DecisionReplay(**base, status=Status.DIFFERENT if diffs else Status.IDENTICAL,
                          differences=tuple(diffs), max_deviation=worst, notes=tuple(notes),
                          what_if=wi, assignment=dict(logged.plan))


def _compare_commit(inp: AllocationInput, logged: LoggedDecision, replayed: Decision,
                    diffs: list[Difference]) -> None:
    """The commit gate's verdict (``gcs_alloc.supervisor.commit``), re-derived from the logged
    problem, the replayed expected costs, the logged plan and what the gate was told (each
    horizon's reveal per vehicle, the wait costs, the draws): every figure bit for bit."""
    rec = logged.commit
    if rec is None or inp.problem is None or inp.cost is None:
        return
    from gcs_alloc.alloc.commit import value_of_waiting

    try:
        sysids = [str(s) for s in rec["sysids"]]
        if sysids != list(replayed.vehicle_ids):
            diffs.append(Difference(field="commit.sysids", logged=sysids,
                                    replayed=list(replayed.vehicle_ids),
                                    detail="the gate weighed other vehicles than the decision's"))
            return
        plan, _ = replayed.plan_index(logged.plan)
        costs = np.asarray(rec["wait_cost_per_s"], dtype=float)
        for k, entry in enumerate(rec["weighed"]):
            got = value_of_waiting(
                inp.problem, inp.cost, plan, replayed.expected_cost,
                np.asarray(entry["reveal"], dtype=float),
                horizon_s=float(entry["verdict"]["horizon_s"]), wait_cost_per_s=costs,
                samples=int(rec["samples"]), seed=int(rec["seed"]),
                contested_share=float(rec["contested_share"]),
                may_wait=np.asarray(entry["may_wait"], dtype=bool)).to_json()
            if got != entry["verdict"]:
                diffs.append(Difference(field=f"commit.weighed[{k}]", logged=entry["verdict"],
                                        replayed=got, detail="the value of waiting differs"))
    except (KeyError, TypeError, ValueError, GcsAllocError) as exc:
        diffs.append(Difference(field="commit", logged="a verdict", replayed=None,
                                detail=f"the logged verdict cannot be re-derived: {exc}"))


def what_if(inp: AllocationInput, logged: LoggedDecision, policy: str) -> WhatIf | None:
    """Re-decide ``inp`` under ``policy``; ``None`` when there was nothing to decide.

    Both the logged core decision and the what-if decision are costed on the logged decision's
    E[c_ij] matrix.
    """
    if inp.problem is None or inp.cost is None or logged.decision is None:
        return None
    ld = logged.decision
    other = solve(inp.problem, policy, cost=inp.cost, config=inp.policy_config)
    if other.vehicle_ids != ld.vehicle_ids or other.task_ids != ld.task_ids:
        return None  # the logged decision is not over this problem: replay reports that
    ec = ld.expected_cost
    parts = []
    for i, vid in enumerate(ld.vehicle_ids):
        a, b = int(ld.task_of_vehicle[i]), int(other.task_of_vehicle[i])
        if a != b:
            parts.append(PlanPart(
                vehicle_id=vid,
                logged_task=None if a < 0 else ld.task_ids[a],
                what_if_task=None if b < 0 else ld.task_ids[b],
                logged_cost=None if a < 0 else float(ec[i, a]),
                what_if_cost=None if b < 0 else float(ec[i, b]),
            ))
    return WhatIf(decision_id=inp.decision_id, logged_policy=ld.policy, policy=policy,
                  logged_cost=assignment_cost(ec, ld.task_of_vehicle),
                  what_if_cost=assignment_cost(ec, other.task_of_vehicle), parts=tuple(parts))
