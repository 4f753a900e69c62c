"""Telemetry that follows the decision: each vehicle's position and covariance rates, from the
last decision's figures.

What this is for: a vehicle whose own uncertainty drives the plan's expected regret is worth
hearing often; one whose position is known well enough for its pair is not, and at 200 vehicles
the difference is most of the link. After each decision :class:`RateGovernor` puts every vehicle
of it at one of three levels:

* ``configured`` -- before its first figures: ``StreamPolicy.message_rates_hz``, as without it;
* ``high`` -- contested: its own expected regret (``gcs_alloc.alloc.attribution``: what knowing
  its position would save the decision) at least ``max(min_regret, regret_share × total)``, the
  total being the fleet's, or its P(pair optimal) below ``p_raise``. Raised at once;
* ``low`` -- settled: its own regret below ``settle_fraction`` of that threshold and its
  P(pair optimal) at least ``p_lower``. Lowered only ``hold_s`` after it was last raised.

Why its *own* regret, not its share of the plan's (``PlanRow.regret``): in a large fleet the
clairvoyant optimum moves long chains of vehicles whose positions are well known when one
uncertain vehicle moves, so the shares of well-known vehicles swing both ways (-14 to +31 m for
0.3 m vehicles among 0.3-3 m ones, 200 vehicles on a 5 m grid) and P(pair optimal) is below 0.9
for nearly all of them (106 of 110): ties and chains, not their own uncertainty. Their own
regret was 0 m at the median (p90 0.006 m) against 0.23 m (max 1.9 m) for the 3 m vehicles. So
P(pair optimal) decides nothing by default (``p_raise = p_lower = 0``).

Between the two thresholds, and without figures (a vehicle pinned by its dwell, a route
decision, a problem with forbidden pairs), a vehicle keeps its level: the hysteresis that keeps
rates from flapping with the figures' sampling noise. A level sets GLOBAL_POSITION_INT
(``high_hz``/``low_hz``) and each covariance carrier of
:data:`~gcs_alloc.supervisor.policy.COVARIANCE_CARRIERS` (``covariance_*_hz``) that the policy
asks at all, never below its configured rate when high, never above it when low (so ODOMETRY's
configured 5 Hz stays 5 Hz when high); a vehicle flying its mission keeps its position at least
at :func:`mission_floor_hz` (the arrival check needs a fix inside the acceptance circle).
MISSION_CURRENT, SYS_STATUS, HEARTBEAT and the rest are never touched.

What it must not do: no I/O, no clock, no MAVLink. It is told each decision's figures with
``now_s`` (monotonic seconds) and answers with :class:`RateChange` values; the supervisor logs
them and has :class:`~gcs_alloc.supervisor.streams.StreamRequester` ask the vehicle (only the
rates it has not accepted yet, never one it refused).
"""

from __future__ import annotations

import math
from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

import numpy as np

from gcs_alloc.alloc.attribution import own_regret
from gcs_alloc.alloc.costs import CostModel
from gcs_alloc.supervisor.engine import EngineDecision, VehicleInput
from gcs_alloc.supervisor.policy import COVARIANCE_CARRIERS, POSITION_MESSAGE, AdaptiveRatePolicy

__all__ = ["RateChange", "RateGovernor", "RateLevel", "VehicleFigures", "figures_of",
           "mission_floor_hz"]


class RateLevel(StrEnum):
    """Where a vehicle's rates stand. Values appear in logs: keep them stable."""

    CONFIGURED = "configured"
    HIGH = "high"
    LOW = "low"


@dataclass(frozen=True, slots=True, kw_only=True)
class VehicleFigures:
    """What a vehicle's rates follow, from one decision (None: not estimated)."""

    sysid: int
    p_pair_optimal: float | None
    own_regret: float | None
    """The expected regret its own uncertainty causes, in the cost's unit
    (:func:`~gcs_alloc.alloc.attribution.own_regret`)."""
    covariance_source: str = ""
    sigma_m: float | None = None
    """Its horizontal 1σ at the decision (the larger axis), m: said in the log, decides nothing."""
    mission_floor_hz: float = 0.0
    """The least GLOBAL_POSITION_INT rate its mission needs (0: it flies none)."""


@dataclass(frozen=True, slots=True, kw_only=True)
class RateChange:
    """``sysid``'s rates changed: ``level`` and every governed message's rate, before and now."""

    sysid: int
    level: RateLevel
    rates_hz: Mapping[str, float]
    previous_hz: Mapping[str, float]
    why: str

    @property
    def changed(self) -> dict[str, tuple[float, float]]:
        """Message -> (before, now) Hz, of the messages whose rate changed."""
        return {m: (self.previous_hz[m], hz) for m, hz in self.rates_hz.items()
                if self.previous_hz.get(m) != hz}

    @property
    def logged(self) -> str:
        rates = ", ".join(f"{m} {a:g} -> {b:g} Hz" for m, (a, b) in self.changed.items())
        return f"vehicle {self.sysid}: telemetry {self.level.value}: {rates} ({self.why})"

    @property
    def details(self) -> dict[str, Any]:
        return {"sysid": self.sysid, "level": self.level.value, "why": self.why,
                "rates_hz": {m: b for m, (_, b) in self.changed.items()},
                "previous_hz": {m: a for m, (a, _) in self.changed.items()}}


def mission_floor_hz(speed_m_s: float, acceptance_radius_m: float) -> float:
    """The least position rate at which a vehicle passing straight through a task's acceptance
    circle at ``speed_m_s`` has a fix inside it: one fix per diameter flown.

    >>> mission_floor_hz(5.0, 2.0)
    1.25
    """
    if not (math.isfinite(speed_m_s) and speed_m_s >= 0 and acceptance_radius_m > 0):
        return 0.0
    return speed_m_s / (2.0 * acceptance_radius_m)


def figures_of(out: EngineDecision, vehicles: Sequence[VehicleInput],
               cost_model: CostModel | None, *, flying: Collection[int] = (),
               speed_m_s: float = 5.0, acceptance_radius_m: float = 2.0,
               draws: int = 32) -> list[VehicleFigures]:
    """The figures of decision ``out`` for each of its ``vehicles``: its row's P(pair optimal),
    its own regret over ``draws`` draws of its position (those free to move in ``out``'s
    problem; ``cost_model``: the one it was solved with), its σ; those ``flying`` their mission
    get :func:`mission_floor_hz` of their own speed (else ``speed_m_s``)."""
    rows = {r.sysid: r for r in out.rows}
    own: dict[int, float] = {}
    if out.problem is not None and out.decision is not None and cost_model is not None:
        regret = own_regret(out.problem, cost_model, out.decision.expected_cost, draws=draws)
        if regret is not None:
            own = {int(vid): float(r) for vid, r in zip(out.problem.vehicle_ids, regret,
                                                        strict=True)}
    figures = []
    for v in vehicles:
        row = rows.get(v.sysid)
        cov = np.asarray(v.cov_enu_m2, dtype=float)[:2, :2]
        sigma = math.sqrt(max(0.0, float(np.linalg.eigvalsh(cov)[-1]))) if cov.size else None
        floor = 0.0
        if v.sysid in flying:
            floor = mission_floor_hz(v.speed_m_s or speed_m_s, acceptance_radius_m)
        figures.append(VehicleFigures(
            sysid=v.sysid, p_pair_optimal=None if row is None else row.p_pair_optimal,
            own_regret=own.get(v.sysid), covariance_source=v.covariance_source,
            sigma_m=sigma, mission_floor_hz=floor))
    return figures


def _shown(x: float) -> str:
    """A figure for the log: 3 significant digits, and rounding noise as 0."""
    return f"{x:.3g}" if abs(x) >= 5e-4 else "0"


class RateGovernor:
    """Each vehicle's level and rates (see the module docstring). ``message_rates_hz``: what
    every vehicle is asked for otherwise (``StreamPolicy.message_rates_hz``); the messages it
    governs are GLOBAL_POSITION_INT and the covariance carriers among them (rate > 0)."""

    def __init__(self, policy: AdaptiveRatePolicy, message_rates_hz: Mapping[str, float]) -> None:
        self.policy = policy
        self.configured_hz = {m: float(hz) for m, hz in message_rates_hz.items()
                              if m in (POSITION_MESSAGE, *COVARIANCE_CARRIERS) and hz > 0}
        self._level: dict[int, RateLevel] = {}
        self._raised_s: dict[int, float] = {}
        self._rates: dict[int, dict[str, float]] = {}

    @property
    def governed(self) -> tuple[str, ...]:
        """The messages whose rates it sets, in the policy's order."""
        return tuple(self.configured_hz)

    def level(self, sysid: int) -> RateLevel:
        return self._level.get(sysid, RateLevel.CONFIGURED)

    def rates_hz(self, sysid: int) -> dict[str, float]:
        """The governed messages' rates ``sysid`` should stream now (a copy)."""
        return dict(self._rates.get(sysid, self.configured_hz))

    def levels(self) -> dict[int, RateLevel]:
        """Every vehicle's level but those still configured (a copy)."""
        return {k: v for k, v in self._level.items() if v is not RateLevel.CONFIGURED}

    def decided(self, figures: Sequence[VehicleFigures], now_s: float,
                refused: Mapping[int, Collection[str]] | None = None) -> list[RateChange]:
        """A decision's ``figures`` (its vehicles only: the others keep their rates): the
        vehicles whose rates change, in ``figures``' order. A message a vehicle ``refused``
        (sysid -> names) is left out of its changes: it is not asked."""
        p = self.policy
        total = sum(f.own_regret for f in figures if f.own_regret is not None)
        threshold = max(p.min_regret, p.regret_share * total)
        out = []
        for f in figures:
            before = self.level(f.sysid)
            level, why = self._verdict(f, before, threshold, total, now_s)
            if level is RateLevel.HIGH and before is not RateLevel.HIGH:
                self._raised_s[f.sysid] = now_s
            self._level[f.sysid] = level
            rates = self._rates_at(level, f.mission_floor_hz)
            previous = self.rates_hz(f.sysid)
            self._rates[f.sysid] = rates
            gone = (refused or {}).get(f.sysid, ())
            if {m: hz for m, hz in rates.items() if m not in gone} == \
                    {m: hz for m, hz in previous.items() if m not in gone}:
                continue
            if f.mission_floor_hz > 0 and rates.get(POSITION_MESSAGE, 0.0) > \
                    self._rates_at(level, 0.0).get(POSITION_MESSAGE, 0.0):
                why += f"; flying its mission: position at least {f.mission_floor_hz:.3g} Hz"
            out.append(RateChange(
                sysid=f.sysid, level=level, why=why,
                rates_hz={m: hz for m, hz in rates.items() if m not in gone},
                previous_hz={m: hz for m, hz in previous.items() if m not in gone}))
        return out

    def _verdict(self, f: VehicleFigures, before: RateLevel, threshold: float, total: float,
                 now_s: float) -> tuple[RateLevel, str]:
        """The level ``f`` puts its vehicle at, and why."""
        p = self.policy
        prob, regret = f.p_pair_optimal, f.own_regret
        seen = f.covariance_source + ("" if f.sigma_m is None else f", σ {f.sigma_m:.2f} m")
        if regret is None:
            return before, f"no figures ({seen})"
        if prob is not None and prob < p.p_raise:
            return RateLevel.HIGH, f"contested: P(pair optimal) {prob:.3f} < {p.p_raise:g} ({seen})"
        if regret >= threshold:
            return RateLevel.HIGH, (f"contested: own regret {_shown(regret)} >= "
                                    f"{_shown(threshold)} (fleet {_shown(total)}; {seen})")
        settled = (prob is None or prob >= p.p_lower) and regret < p.settle_fraction * threshold
        if not settled:
            return (RateLevel.HIGH if before is RateLevel.CONFIGURED else before,
                    f"neither contested nor settled ({seen})")
        if before is RateLevel.HIGH and now_s - self._raised_s.get(f.sysid, -math.inf) < p.hold_s:
            return before, f"settled, but raised less than {p.hold_s:g} s ago ({seen})"
        shown = "" if prob is None or not p.p_lower else f"P(pair optimal) {prob:.3f}, "
        return RateLevel.LOW, (f"settled: {shown}own regret {_shown(regret)} < "
                               f"{_shown(p.settle_fraction * threshold)} ({seen})")

    def _rates_at(self, level: RateLevel, floor_hz: float) -> dict[str, float]:
        p = self.policy
        rates = dict(self.configured_hz)
        if level is RateLevel.HIGH:  # raised, never below what is configured
            rates = {m: max(hz, p.high_hz if m == POSITION_MESSAGE else p.covariance_high_hz)
                     for m, hz in rates.items()}
        elif level is RateLevel.LOW:  # lowered, never above
            rates = {m: min(hz, p.low_hz if m == POSITION_MESSAGE else p.covariance_low_hz)
                     for m, hz in rates.items()}
        if POSITION_MESSAGE in rates and floor_hz > 0:
            rates[POSITION_MESSAGE] = max(rates[POSITION_MESSAGE], min(floor_hz, p.high_hz))
        return rates
