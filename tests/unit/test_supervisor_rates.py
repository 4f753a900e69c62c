"""RateGovernor: each vehicle's position and covariance rates from a decision's figures, with the
clock in the test's hands (``now_s`` is passed in); AdaptiveRatePolicy's checks."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from gcs_alloc.errors import InputError
from gcs_alloc.supervisor.engine import AllocationEngine, EngineConfig, TaskSpec, VehicleInput
from gcs_alloc.supervisor.policy import DEFAULT_MESSAGE_RATES_HZ, AdaptiveRatePolicy
from gcs_alloc.supervisor.rates import (
    RateGovernor,
    RateLevel,
    VehicleFigures,
    figures_of,
    mission_floor_hz,
)

POLICY = AdaptiveRatePolicy(enabled=True, high_hz=5.0, low_hz=1.0, covariance_high_hz=2.0,
                            covariance_low_hz=1.0, p_raise=0.9, p_lower=0.97, regret_share=0.05,
                            min_regret=1.0, settle_fraction=0.5, hold_s=30.0)
HIGH = {"GLOBAL_POSITION_INT": 5.0, "GPS_RAW_INT": 2.0, "GLOBAL_POSITION_INT_COV": 2.0,
        "ODOMETRY": 5.0, "ESTIMATOR_STATUS": 2.0}
LOW = {"GLOBAL_POSITION_INT": 1.0, "GPS_RAW_INT": 1.0, "GLOBAL_POSITION_INT_COV": 1.0,
       "ODOMETRY": 1.0, "ESTIMATOR_STATUS": 1.0}


def governor(**kw: Any) -> RateGovernor:
    return RateGovernor(AdaptiveRatePolicy(**{**{f: getattr(POLICY, f) for f in
                                                 POLICY.__dataclass_fields__}, **kw}),
                        DEFAULT_MESSAGE_RATES_HZ)


def fig(sysid: int, p: float | None, regret: float | None,
        floor_hz: float = 0.0) -> VehicleFigures:
    return VehicleFigures(sysid=sysid, p_pair_optimal=p, own_regret=regret,
                          covariance_source="odometry", sigma_m=0.5, mission_floor_hz=floor_hz)


SETTLED = (1.0, 0.0)


def test_contested_vehicles_are_raised_settled_ones_lowered_and_the_rest_untouched():
    g = governor()
    assert g.governed == ("GLOBAL_POSITION_INT", "GPS_RAW_INT", "GLOBAL_POSITION_INT_COV",
                          "ODOMETRY", "ESTIMATOR_STATUS")  # never MISSION_CURRENT, SYS_STATUS
    changes = g.decided([fig(1, 0.6, 2.0), fig(2, *SETTLED), fig(3, 0.99, 4.0)], now_s=0.0)
    assert [(c.sysid, c.level) for c in changes] == [(1, RateLevel.HIGH), (2, RateLevel.LOW),
                                                    (3, RateLevel.HIGH)]
    assert g.rates_hz(1) == HIGH == g.rates_hz(3) and g.rates_hz(2) == LOW
    # Only what changed is in the change: the high level raises ESTIMATOR_STATUS (1 -> 2 Hz)
    # and keeps ODOMETRY at its configured 5 Hz; the low level lowers every one.
    assert changes[0].changed == {"ESTIMATOR_STATUS": (1.0, 2.0)}
    assert changes[1].changed == {"GLOBAL_POSITION_INT": (5.0, 1.0), "GPS_RAW_INT": (2.0, 1.0),
                                  "GLOBAL_POSITION_INT_COV": (2.0, 1.0), "ODOMETRY": (5.0, 1.0)}
    assert "contested: P(pair optimal) 0.600 < 0.9" in changes[0].why
    assert changes[2].why.startswith("contested: own regret 4 >= 1")
    assert changes[1].why.startswith("settled") and "σ 0.50 m" in changes[1].why
    assert changes[1].details == {
        "sysid": 2, "level": "low", "why": changes[1].why,
        "rates_hz": {"GLOBAL_POSITION_INT": 1.0, "GPS_RAW_INT": 1.0,
                     "GLOBAL_POSITION_INT_COV": 1.0, "ODOMETRY": 1.0},
        "previous_hz": {"GLOBAL_POSITION_INT": 5.0, "GPS_RAW_INT": 2.0,
                        "GLOBAL_POSITION_INT_COV": 2.0, "ODOMETRY": 5.0}}
    assert changes[1].logged.startswith("vehicle 2: telemetry low: GLOBAL_POSITION_INT 5 -> 1 Hz")
    # A vehicle outside the decision keeps its rates: the configured ones.
    assert g.level(4) is RateLevel.CONFIGURED and g.rates_hz(4) == {
        m: DEFAULT_MESSAGE_RATES_HZ[m] for m in g.governed}
    # The same figures again change nothing.
    assert g.decided([fig(1, 0.6, 2.0), fig(2, *SETTLED), fig(3, 0.99, 4.0)], now_s=10.0) == []


def test_an_own_regret_counts_when_it_is_a_material_part_of_the_fleets_and_above_the_floor():
    g = governor()
    # Total 40: the threshold is max(1, 5 % of 40) = 2; 1.5 is below it (not settled either:
    # >= half of 2), 0.5 is settled.
    changes = g.decided([fig(1, 1.0, 2.5), fig(2, 1.0, 1.5), fig(3, 1.0, 0.5), fig(4, 1.0, 35.5)],
                        now_s=0.0)
    assert {c.sysid: c.level for c in changes} == {1: RateLevel.HIGH, 2: RateLevel.HIGH,
                                                  3: RateLevel.LOW, 4: RateLevel.HIGH}
    assert "neither contested nor settled" in changes[1].why  # raised from configured
    # A plan with almost no regret: all its shares are below min_regret, whatever their share.
    g = governor()
    changes = g.decided([fig(1, 1.0, 0.4), fig(2, 1.0, 0.1)], now_s=0.0)
    assert {c.sysid: c.level for c in changes} == {1: RateLevel.LOW, 2: RateLevel.LOW}


def test_hysteresis_raised_at_once_lowered_only_when_settled_and_after_hold_s():
    g = governor()
    g.decided([fig(1, *SETTLED)], now_s=0.0)
    assert g.level(1) is RateLevel.LOW
    [up] = g.decided([fig(1, 0.8, 0.0)], now_s=10.0)  # contested: raised at once
    assert up.level is RateLevel.HIGH and g.rates_hz(1) == HIGH
    # Between the thresholds (P 0.95: not < 0.9, not >= 0.97): it stays high, past hold_s too.
    assert g.decided([fig(1, 0.95, 0.0)], now_s=20.0) == []
    # Settled, but raised 20 s ago (< hold_s = 30 s): still high.
    assert g.decided([fig(1, *SETTLED)], now_s=30.0) == []
    # Settled again 30 s after the raise: lowered.
    [down] = g.decided([fig(1, *SETTLED)], now_s=40.0)
    assert down.level is RateLevel.LOW and g.rates_hz(1) == LOW
    # Between the thresholds while low: it stays low (no flapping with the figures' noise).
    assert g.decided([fig(1, 0.95, 0.7)], now_s=50.0) == []
    # Raised again, the hold counts from the new raise.
    g.decided([fig(1, 0.5, 0.0)], now_s=60.0)
    assert g.decided([fig(1, *SETTLED)], now_s=89.0) == []
    assert [c.level for c in g.decided([fig(1, *SETTLED)], now_s=90.0)] == [RateLevel.LOW]


def test_without_figures_a_vehicle_keeps_its_level():
    g = governor()
    assert g.decided([fig(1, None, None)], now_s=0.0) == []  # pinned before any figures
    assert g.level(1) is RateLevel.CONFIGURED
    g.decided([fig(1, 0.5, 0.0)], now_s=1.0)
    assert g.decided([fig(1, None, None)], now_s=100.0) == []  # pinned by its dwell
    # Its P(pair optimal) without its own regret (forbidden pairs) says nothing either.
    assert g.decided([fig(1, 1.0, None)], now_s=101.0) == []
    assert g.level(1) is RateLevel.HIGH


def test_a_vehicle_flying_its_mission_keeps_the_position_rate_its_arrival_check_needs():
    assert mission_floor_hz(5.0, 2.0) == 1.25 and mission_floor_hz(5.0, 0.0) == 0.0
    g = governor()
    [low] = g.decided([fig(1, *SETTLED, floor_hz=2.5)], now_s=0.0)
    assert low.level is RateLevel.LOW
    assert g.rates_hz(1) == {**LOW, "GLOBAL_POSITION_INT": 2.5}
    assert "flying its mission: position at least 2.5 Hz" in low.why
    # It lands (no mission flown): its position goes down to the low rate, even without figures.
    [landed] = g.decided([fig(1, None, None)], now_s=10.0)
    assert landed.changed == {"GLOBAL_POSITION_INT": (2.5, 1.0)}
    # The floor never takes a vehicle above high_hz.
    g.decided([fig(1, None, None, floor_hz=40.0)], now_s=20.0)
    assert g.rates_hz(1)["GLOBAL_POSITION_INT"] == 5.0


def test_by_default_p_pair_optimal_decides_nothing():
    g = RateGovernor(AdaptiveRatePolicy(enabled=True), DEFAULT_MESSAGE_RATES_HZ)
    [c] = g.decided([fig(1, 0.05, 0.0)], now_s=0.0)
    assert c.level is RateLevel.LOW and c.why.startswith("settled: own regret 0 < 0.25")


def test_bounds_high_never_below_the_configured_rate_low_never_above_and_dropped_stays_dropped():
    configured = {"GLOBAL_POSITION_INT": 10.0, "ODOMETRY": 0.0, "GPS_RAW_INT": 0.5,
                  "MISSION_CURRENT": 1.0, "SYS_STATUS": 1.0}
    g = RateGovernor(POLICY, configured)
    assert g.governed == ("GLOBAL_POSITION_INT", "GPS_RAW_INT")  # ODOMETRY is not asked at all
    g.decided([fig(1, 0.1, 0.0), fig(2, *SETTLED)], now_s=0.0)
    assert g.rates_hz(1) == {"GLOBAL_POSITION_INT": 10.0, "GPS_RAW_INT": 2.0}
    assert g.rates_hz(2) == {"GLOBAL_POSITION_INT": 1.0, "GPS_RAW_INT": 0.5}


def test_figures_of_a_decision_its_rows_own_regret_sigma_and_floor():
    engine = AllocationEngine(EngineConfig(min_dwell_s=0.0), [
        TaskSpec(id="T1", name="a", enu_m=np.array([0.0, 30.0, 0.0])),
        TaskSpec(id="T2", name="b", enu_m=np.array([0.0, -30.0, 0.0])),
        TaskSpec(id="T3", name="c", enu_m=np.array([200.0, 0.0, 0.0]))])
    cov = np.diag([25.0, 25.0, 1.0])
    vehicles = [VehicleInput(sysid=1, mean_enu_m=np.array([0.0, 0.5, 0.0]), cov_enu_m2=cov,
                             covariance_source="default"),
                VehicleInput(sysid=2, mean_enu_m=np.array([0.0, -0.5, 0.0]), cov_enu_m2=cov,
                             covariance_source="default", speed_m_s=8.0),
                VehicleInput(sysid=3, mean_enu_m=np.array([199.0, 0.0, 0.0]),
                             cov_enu_m2=np.diag([0.01, 0.04, 1.0]), covariance_source="odometry")]
    out = engine.decide(0.0, vehicles, "first")
    f1, f2, f3 = figures_of(out, vehicles, engine.last_cost_model, flying={2, 3},
                            speed_m_s=5.0, acceptance_radius_m=2.0)
    assert f1.own_regret is not None and f1.own_regret > 0.5  # between T1 and T2, 5 m sigma
    assert f3.own_regret == pytest.approx(0.0, abs=1e-9) and f3.sigma_m == pytest.approx(0.2)
    assert f1.p_pair_optimal == out.rows[0].p_pair_optimal
    assert (f1.mission_floor_hz, f2.mission_floor_hz, f3.mission_floor_hz) == (0.0, 2.0, 1.25)
    # Without the decision's problem (nothing was free) or its cost model: no own regret.
    [none] = figures_of(out.summary(), vehicles[:1], engine.last_cost_model)
    assert none.own_regret is None
    assert figures_of(out, vehicles[:1], None)[0].own_regret is None


@pytest.mark.parametrize(("kw", "says"), [
    ({"high_hz": 0.0}, "AdaptiveRatePolicy.high_hz: expected a rate in (0, 1000] Hz"),
    ({"low_hz": 6.0}, "AdaptiveRatePolicy.low_hz: expected at most high_hz (5 Hz), got 6"),
    ({"covariance_low_hz": 3.0},
     "AdaptiveRatePolicy.covariance_low_hz: expected at most covariance_high_hz"),
    ({"p_raise": 1.5}, "AdaptiveRatePolicy.p_raise: expected a number in [0, 1]"),
    ({"p_raise": 0.9, "p_lower": 0.5},
     "AdaptiveRatePolicy.p_lower: expected at least p_raise (0.9)"),
    ({"hold_s": -1.0}, "AdaptiveRatePolicy.hold_s: expected a number >= 0"),
    ({"min_regret": float("nan")}, "AdaptiveRatePolicy.min_regret: expected a number >= 0"),
])
def test_the_policy_refuses_what_makes_no_sense_naming_the_field(kw: dict[str, float],
                                                                 says: str) -> None:
    with pytest.raises(InputError) as err:
        AdaptiveRatePolicy(**kw)  # type: ignore[arg-type]
    assert str(err.value).startswith(says)


def test_a_message_a_vehicle_refused_is_left_out_of_its_changes():
    g = governor()
    assert g.decided([fig(1, 0.5, 0.0)], now_s=0.0, refused={1: {"ESTIMATOR_STATUS"}}) == []
    assert g.level(1) is RateLevel.HIGH
    [down] = g.decided([fig(1, *SETTLED)], now_s=40.0, refused={1: {"ODOMETRY", "GPS_RAW_INT"}})
    assert set(down.changed) == {"GLOBAL_POSITION_INT", "GLOBAL_POSITION_INT_COV",
                                 "ESTIMATOR_STATUS"}
