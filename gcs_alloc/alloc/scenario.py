"""Scenarios as plain data (decoded JSON) to a Problem, a cost model, a policy and its config.

This is the schema of ``gcs-alloc solve`` (see docs/method-policy.md): it checks every field's type and names
the field by its path (``vehicles[2].covariance_m2``) when it refuses one. No file I/O here.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from gcs_alloc.alloc.confidence import ConfidenceParams
from gcs_alloc.alloc.costs import CostModel, make_cost
from gcs_alloc.alloc.policies import DEFAULT_POLICY, POLICIES, PolicyConfig
from gcs_alloc.alloc.problem import Problem, Task, Vehicle
from gcs_alloc.alloc.sigma import SigmaParams
from gcs_alloc.errors import InputError

_SCENARIO_KEYS = {"id", "vehicles", "tasks", "policy", "cost", "forbidden", "params",
                  "joint_covariance_m2"}
_VEHICLE_KEYS = {"id", "position_m", "covariance_m2", "speed_m_s"}
_TASK_KEYS = {"id", "position_m", "covariance_m2"}
_PARAM_KEYS = {"sigma", "pair_sigma", "samples", "seed", "allocator", "confidence"}
_CONFIDENCE_KEYS = {"samples", "seed", "cost_margin", "sampling"}


@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class Scenario:
    """A parsed scenario: what :func:`gcs_alloc.alloc.solve` needs."""

    id: str | None
    problem: Problem
    cost: CostModel
    policy: str
    config: PolicyConfig


def _is_number(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _vector(raw: Any, path: str) -> np.ndarray:
    if not isinstance(raw, list) or not all(_is_number(x) for x in raw):
        raise InputError(f"{path}: expected a list of 2 or 3 numbers, got {raw!r}")
    return np.array(raw, dtype=np.float64)


def _matrix(raw: Any, path: str) -> np.ndarray:
    if (not isinstance(raw, list) or not raw
            or not all(isinstance(r, list) and all(_is_number(x) for x in r) for r in raw)
            or len({len(r) for r in raw}) != 1):
        raise InputError(f"{path}: expected a square list of lists of numbers")
    return np.array(raw, dtype=np.float64)


def _ident(raw: Any, path: str) -> str:
    if isinstance(raw, bool) or not isinstance(raw, (str, int)):
        raise InputError(f"{path}: expected a string (or integer) id, got {raw!r}")
    return str(raw)


def _object(raw: Any, path: str, allowed: set[str]) -> dict[str, Any]:
    if not isinstance(raw, dict):
        raise InputError(f"{path}: expected an object")
    unknown = set(raw) - allowed
    if unknown:
        raise InputError(f"{path}: unknown key(s) {sorted(unknown)}")
    return raw


def _require(obj: dict[str, Any], key: str, path: str) -> Any:
    if key not in obj:
        raise InputError(f"{path}: missing required key {key!r}")
    return obj[key]


def _list(raw: Any, path: str) -> list[Any]:
    if not isinstance(raw, list):
        raise InputError(f"{path}: expected a list")
    return raw


def _config(raw: Any) -> PolicyConfig:
    if raw is None:
        return PolicyConfig()
    p = _object(raw, "params", _PARAM_KEYS)
    kwargs: dict[str, Any] = {}
    for key in ("sigma", "pair_sigma"):
        if key in p:
            kwargs[key] = SigmaParams.from_dict(_object(p[key], f"params.{key}",
                                                        {"kind", "alpha", "beta", "kappa"}),
                                                f"params.{key}")
    for key in ("samples", "seed"):
        if key in p:
            low = 1 if key == "samples" else 0
            if isinstance(p[key], bool) or not isinstance(p[key], int) or p[key] < low:
                raise InputError(f"params.{key}: expected an integer >= {low}")
            kwargs[key] = p[key]
    if "allocator" in p:
        if not isinstance(p["allocator"], str):
            raise InputError("params.allocator: expected a string")
        kwargs["allocator"] = p["allocator"]
    if "confidence" in p:
        kwargs["confidence"] = _confidence(_object(p["confidence"], "params.confidence",
                                                   _CONFIDENCE_KEYS))
    return PolicyConfig(**kwargs)


def _confidence(c: dict[str, Any]) -> ConfidenceParams:
    """``params.confidence``: the calibrated probabilities' draws (ConfidenceParams' fields)."""
    for key in ("samples", "seed"):
        if key in c and (isinstance(c[key], bool) or not isinstance(c[key], int) or c[key] < 0):
            raise InputError(f"params.confidence.{key}: expected an integer >= 0")
    if "cost_margin" in c and (isinstance(c["cost_margin"], bool)
                               or not isinstance(c["cost_margin"], int | float)):
        raise InputError("params.confidence.cost_margin: expected a number >= 0")
    try:  # ConfidenceParams checks the rest (a sampling it does not know, a negative margin)
        return ConfidenceParams(**c)
    except InputError as exc:
        raise InputError(f"params.{exc}") from None


def parse_scenario(raw: Any, policy_override: str | None = None) -> Scenario:
    """Check and convert one decoded JSON scenario.

    ``policy_override`` (the ``--policy`` flag) wins over the scenario's own ``policy``, which wins
    over the default.

    Raises
    ------
    InputError
        With the path of the offending field in its message.
    """
    sc = _object(raw, "scenario", _SCENARIO_KEYS)
    vehicles: list[Vehicle] = []
    for i, v in enumerate(_list(_require(sc, "vehicles", "scenario"), "vehicles")):
        path = f"vehicles[{i}]"
        obj = _object(v, path, _VEHICLE_KEYS)
        speed = obj.get("speed_m_s")
        if speed is not None and not _is_number(speed):
            raise InputError(f"{path}.speed_m_s: expected a number")
        vehicles.append(Vehicle(
            id=_ident(_require(obj, "id", path), f"{path}.id"),
            position_m=_vector(_require(obj, "position_m", path), f"{path}.position_m"),
            covariance_m2=_matrix(_require(obj, "covariance_m2", path), f"{path}.covariance_m2"),
            speed_m_s=None if speed is None else float(speed),
        ))
    tasks: list[Task] = []
    for j, t in enumerate(_list(_require(sc, "tasks", "scenario"), "tasks")):
        path = f"tasks[{j}]"
        obj = _object(t, path, _TASK_KEYS)
        cov = obj.get("covariance_m2")
        tasks.append(Task(
            id=_ident(_require(obj, "id", path), f"{path}.id"),
            position_m=_vector(_require(obj, "position_m", path), f"{path}.position_m"),
            covariance_m2=None if cov is None else _matrix(cov, f"{path}.covariance_m2"),
        ))
    forbidden: list[tuple[str, str]] = []
    for k, pair in enumerate(_list(sc.get("forbidden", []), "forbidden")):
        if not isinstance(pair, list) or len(pair) != 2:
            raise InputError(f"forbidden[{k}]: expected [vehicle_id, task_id]")
        forbidden.append((_ident(pair[0], f"forbidden[{k}][0]"), _ident(pair[1], f"forbidden[{k}][1]")))
    joint = sc.get("joint_covariance_m2")
    problem = Problem.build(vehicles, tasks, forbidden,
                            joint_covariance_m2=None if joint is None else _matrix(joint, "joint_covariance_m2"))

    cost_raw = sc.get("cost", "distance")
    default_speed = None
    if isinstance(cost_raw, dict):
        c = _object(cost_raw, "cost", {"type", "default_speed_m_s"})
        cost_name = c.get("type", "distance")
        default_speed = c.get("default_speed_m_s")
        if default_speed is not None and not _is_number(default_speed):
            raise InputError("cost.default_speed_m_s: expected a number")
    else:
        cost_name = cost_raw
    if not isinstance(cost_name, str):
        raise InputError("cost: expected 'distance', 'travel_time' or an object with 'type'")
    cost = make_cost(cost_name, problem, None if default_speed is None else float(default_speed))

    policy = policy_override or sc.get("policy") or DEFAULT_POLICY
    if not isinstance(policy, str) or policy not in POLICIES:
        raise InputError(f"policy: unknown policy {policy!r} (expected one of {', '.join(POLICIES)})")
    sid = sc.get("id")
    return Scenario(
        id=None if sid is None else _ident(sid, "id"),
        problem=problem,
        cost=cost,
        policy=policy,
        config=_config(sc.get("params")),
    )
