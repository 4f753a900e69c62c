"""Which vehicles of a decision are committed now, and which wait for a fix on its way.

A sans-I/O part of the supervisor (:class:`CommitGate`): told each decision (the engine's, with
its problem and confidence), the covariance each vehicle is forecast to have a few seconds on
(:class:`gcs_alloc.telemetry.forecast.CovarianceForecaster`, through the registry) and the time;
it answers which vehicles wait (no new mission is uploaded to them, a flying one goes on with
the one it has), until when and why, and what the log keeps of the verdict for replay. The
figures are :func:`gcs_alloc.alloc.commit.value_of_waiting`'s, for each of the policy's horizons;
the best (value less cost) decides. A vehicle never waits longer than ``max_wait_s`` in all, and
once the wait is over (or the forecast no longer promises anything) the next decision commits it.

What it must not do: read clocks or the registry itself (the supervisor hands in what it needs),
or touch the plan (the engine keeps planning the waiting vehicles; only their uploads wait).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from gcs_alloc.alloc.allocators import IntArray
from gcs_alloc.alloc.commit import MIN_REVEAL, WaitVerdict, reveal_fraction, value_of_waiting
from gcs_alloc.alloc.costs import CostModel
from gcs_alloc.alloc.problem import FloatArray
from gcs_alloc.supervisor.policy import CommitPolicy

__all__ = ["CommitGate", "Wait"]

#: The seed of the draws (a decision's verdict is re-derived from the log with it).
SEED = 23


@dataclass(frozen=True, slots=True, kw_only=True)
class Wait:
    """A vehicle held back: until when, for which vehicles' fixes, and why (for the operator)."""

    sysid: int
    until_s: float
    since_s: float
    why: str


class CommitGate:
    """The waits of the current decision (see the module docstring)."""

    def __init__(self, policy: CommitPolicy) -> None:
        self.policy = policy
        self._waits: dict[int, Wait] = {}
        self._since: dict[int, float] = {}

    def waiting(self, sysid: int, now_s: float) -> Wait | None:
        """``sysid``'s wait, if it is held back now."""
        w = self._waits.get(sysid)
        return w if w is not None and now_s < w.until_s else None

    def clear(self) -> None:
        """No wait (a decision with nothing to weigh: routes, nothing free)."""
        self._waits.clear()
        self._since.clear()

    def waits(self) -> dict[int, Wait]:
        """Every wait of the last verdict (a copy)."""
        return dict(self._waits)

    def expired(self, now_s: float) -> list[int]:
        """The vehicles whose wait ran out (forgotten: the next decision judges them again)."""
        out = [s for s, w in self._waits.items() if now_s >= w.until_s]
        for s in out:
            del self._waits[s]
        return out

    def judge(self, *, now_s: float, problem: Any, cost_model: CostModel, plan: IntArray,
              expected_cost: FloatArray, sysids: list[int],
              forecast: Callable[[int, float], tuple[FloatArray, FloatArray] | None],
              settle_text: Callable[[int], str | None],
              wait_cost_per_s: Mapping[int, float]) -> dict[str, Any] | None:
        """The verdict on one decision: sets the waits and returns what the log keeps (None when
        nothing was weighed: the gate is off, or no vehicle's forecast reveals anything).

        ``plan``: each of ``problem``'s vehicles' task index as applied (-1 none); ``sysids``: the
        system id of each of its rows; ``forecast(sysid, dt_s)``: (covariance now, covariance
        forecast ``dt_s`` on), horizontal block, or None; ``wait_cost_per_s``: per sysid, in the
        cost's unit.
        """
        pol = self.policy
        waited = {s: now_s - self._since[s] for s in sysids if s in self._since}
        self._waits = {}
        if not pol.enabled or problem.m == 0 or problem.n == 0:
            self.clear()
            return None
        costs = np.array([wait_cost_per_s.get(s, 0.0) for s in sysids])
        best: tuple[float, WaitVerdict, list[float]] | None = None
        weighed = []
        promised = False
        for h in pol.horizons_s:
            if h > pol.max_wait_s:
                continue
            reveal = []
            for s in sysids:
                f = forecast(s, h)
                reveal.append(0.0 if f is None else reveal_fraction(*f))
            if max(reveal, default=0.0) < MIN_REVEAL:
                continue
            promised = True
            may = np.array([waited.get(s, 0.0) + h <= pol.max_wait_s + 1e-9 for s in sysids])
            if not may.any():
                continue
            v = value_of_waiting(problem, cost_model, plan, expected_cost, np.array(reveal),
                                 horizon_s=h, wait_cost_per_s=costs, samples=pol.samples,
                                 seed=SEED, contested_share=pol.contested_share, may_wait=may)
            weighed.append({"reveal": list(reveal), "may_wait": may.tolist(),
                            "verdict": v.to_json()})
            net = v.value - v.cost
            if v.wait and (best is None or net > best[0]):
                best = (net, v, reveal)
        if not promised:  # no fix on its way for anyone: the episode is over
            self._since.clear()
        if not weighed:
            return None
        record: dict[str, Any] = {"sysids": list(sysids), "seed": SEED, "samples": pol.samples,
                                  "contested_share": pol.contested_share,
                                  "wait_cost_per_s": costs.tolist(), "weighed": weighed,
                                  "waiting": {}}
        if best is None:
            return record
        _, v, reveal = best
        learning = [s for s, r in zip(sysids, reveal, strict=True) if r >= MIN_REVEAL]
        because = "; ".join(t for t in (settle_text(s) for s in learning) if t) or \
            ", ".join(f"veh {s}" for s in learning)
        for i in v.contested:
            s = sysids[i]
            since = self._since.setdefault(s, now_s)
            self._waits[s] = Wait(sysid=s, since_s=since, until_s=now_s + v.horizon_s,
                                  why=f"waiting {v.horizon_s:g} s for "
                                      f"{'its' if learning == [s] else 'a'} fix to settle "
                                      f"({because}): worth {v.value:.1f} against "
                                      f"{v.cost:.1f}")
            record["waiting"][str(s)] = {"until_s": now_s + v.horizon_s, "since_s": since}
        record["chosen_s"] = v.horizon_s
        return record

    def status(self) -> dict[str, Any]:
        """The waits of the last verdict, for the status file (monotonic seconds)."""
        return {str(s): {"until_monotonic_s": w.until_s, "since_monotonic_s": w.since_s,
                         "why": w.why} for s, w in sorted(self._waits.items())}


def wait_cost_per_s(policy: CommitPolicy, cost: str, speeds_m_s: Mapping[int, float],
                    default_speed_m_s: float) -> Callable[[int], float]:
    """A vehicle's second of waiting in the cost's unit: ``wait_cost_s_per_s`` seconds of its
    flying (times its speed for the distance cost)."""
    def of(sysid: int) -> float:
        if cost == "distance":
            speed = speeds_m_s.get(sysid, default_speed_m_s)
            return policy.wait_cost_s_per_s * (speed if math.isfinite(speed) else 0.0)
        return policy.wait_cost_s_per_s
    return of
