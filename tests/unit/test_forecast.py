"""CovarianceForecaster: each regime on hand-made histories, the recorded SITL boots replayed, bad input.

Times are advanced by hand (1 Hz unless said); sigma is per axis, metres.
"""

from __future__ import annotations

import doctest
import math

import covariance_transcripts as ct
import numpy as np
import pytest

from gcs_alloc.errors import InputError
from gcs_alloc.telemetry import forecast as forecast_module
from gcs_alloc.telemetry.forecast import (
    CovarianceForecaster,
    ForecastBasis,
    ForecastConfig,
    ObserveStatus,
    Regime,
)
from gcs_alloc.telemetry.state import CovarianceSource, VehicleKey

KEY = VehicleKey(1, 1)
ODOMETRY = CovarianceSource.ODOMETRY
GPS = CovarianceSource.GPS_RAW_INT_ACCURACY


def cov(sigma_h: float, sigma_v: float | None = None) -> np.ndarray:
    v = 1.5 * sigma_h if sigma_v is None else sigma_v
    return np.diag([sigma_h**2, sigma_h**2, v**2])


def feed(fc: CovarianceForecaster, times: list[float], sigmas: list[float],
         source: CovarianceSource = ODOMETRY, receiver: tuple[int, float | None] | None = None
         ) -> None:
    """Samples at ``times``; with ``receiver`` = (fix_type, h_acc_m) a GPS_RAW_INT after each."""
    for t, s in zip(times, sigmas, strict=True):
        assert fc.observe(KEY, time_s=t, cov_enu_m2=cov(s), source=source) in (
            ObserveStatus.ACCEPTED, ObserveStatus.RESTARTED)
        if receiver is not None:
            fix, acc = receiver
            fc.observe_receiver(KEY, time_s=t + 0.1, fix_type=fix, h_acc_m=acc,
                                v_acc_m=None if acc is None else 1.5 * acc)


def replay(fc: CovarianceForecaster, name: str, until_s: float) -> list[ObserveStatus]:
    """Feed the transcript ``name`` up to ``until_s`` as the registry would (ct.feed)."""
    out = []
    for f in ct.feed(name):
        if f.time_s > until_s:
            break
        if isinstance(f, ct.CovarianceFeed):
            out.append(fc.observe(KEY, time_s=f.time_s, cov_enu_m2=f.cov_enu_m2,
                                  source=f.source))
        else:
            out.append(fc.observe_receiver(KEY, time_s=f.time_s, fix_type=f.fix_type,
                                           h_acc_m=f.h_acc_m, v_acc_m=f.v_acc_m))
    return out


# --- regimes ------------------------------------------------------------------------------------

def test_a_steady_sigma_is_settled_and_persists() -> None:
    fc = CovarianceForecaster()
    feed(fc, [float(t) for t in range(10)], [0.3] * 10, receiver=(3, 0.9))
    f = fc.forecast(KEY, now_s=9.5, dt_s=10.0)
    assert f is not None
    assert f.regime is Regime.SETTLED and f.basis is ForecastBasis.TREND
    assert f.horizontal_sigma_m == pytest.approx(0.3, rel=1e-9)
    assert f.vertical_sigma_m == pytest.approx(0.45, rel=1e-9)
    assert f.converged_sigma_m is None  # sigma below the receiver's figure: no evidence
    lo, hi = f.horizontal_band_m
    assert lo <= 0.3 <= hi
    s = fc.settle(KEY, now_s=9.5)
    assert s is not None and s.eta_s == 0.0 and s.describe() == "sigma 0.30 m: settled"


def test_growth_without_evidence_is_extrapolated_and_never_expected_to_settle() -> None:
    fc = CovarianceForecaster()
    feed(fc, [float(t) for t in range(8)], [10.0 + 5.0 * t for t in range(8)],
         receiver=(1, None))  # no 3-D fix: the receiver says nothing
    f = fc.forecast(KEY, now_s=7.0, dt_s=4.0)
    assert f is not None and f.regime is Regime.GROWING and f.basis is ForecastBasis.TREND
    assert f.horizontal_sigma_m == pytest.approx(45.0 + 20.0, rel=1e-6)  # 5 m/s on
    assert f.p_converged is None and f.converged_sigma_m is None
    s = fc.settle(KEY, now_s=7.0, sigma_m=3.0)
    assert s is not None and s.eta_s is None
    assert s.describe() == "sigma 45 m: growing, no sign it will stop"


def test_a_falling_sigma_converges_to_the_receivers_level_not_below() -> None:
    fc = CovarianceForecaster()
    times = [float(t) for t in range(6)]
    feed(fc, times, [30.0 - 4.0 * t for t in range(6)], receiver=(3, 1.0))  # 30 -> 10 m
    f = fc.forecast(KEY, now_s=5.0, dt_s=2.0)
    assert f is not None and f.regime is Regime.CONVERGING and f.basis is ForecastBasis.TREND
    assert f.horizontal_sigma_m == pytest.approx(10.0 - 8.0, rel=1e-6)
    far = fc.forecast(KEY, now_s=5.0, dt_s=60.0)
    assert far is not None and far.horizontal_sigma_m == pytest.approx(1.0)  # floored there
    s = fc.settle(KEY, now_s=5.0)
    assert s is not None and s.target_sigma_m == pytest.approx(1.0)
    assert s.eta_s == pytest.approx((10.0 - 1.0) / 4.0)
    assert s.describe() == "sigma 10 m -> 1.0 m in ~2 s"


def test_growth_with_a_good_fix_far_below_awaits_fusion_then_converges() -> None:
    fc = CovarianceForecaster()
    times = [float(t) for t in range(6)]
    feed(fc, times, [100.0 + 5.0 * t for t in range(6)], receiver=(3, 0.9))
    # evidence since the first GPS_RAW_INT at 0.1 s (sigma 100 > 3 x 0.9); boot prior: fused
    # 10-40 s after it, i.e. 5.1-35.1 s after now = 5 s.
    near = fc.forecast(KEY, now_s=5.0, dt_s=1.0)
    assert near is not None and near.regime is Regime.AWAITING_FUSION
    assert near.horizontal_sigma_m == pytest.approx(130.0, rel=1e-6)  # still the trend
    assert near.p_converged == 0.0 and near.converged_sigma_m == pytest.approx(0.9)
    lo, hi = near.horizontal_band_m
    assert lo < 0.9 and hi > 130.0  # both outcomes are plausible
    ps = []
    for dt in (1.0, 5.0, 10.0, 20.0, 25.0, 35.1):
        f = fc.forecast(KEY, now_s=5.0, dt_s=dt)
        assert f is not None and f.p_converged is not None
        ps.append(f.p_converged)
    assert ps == sorted(ps) and ps[0] == 0.0 and ps[-1] == 1.0
    assert ps[3] == pytest.approx((4.9 + 20.0 - 10.0) / 30.0)
    late = fc.forecast(KEY, now_s=5.0, dt_s=25.0)  # P = 2/3 >= 1/2: the converged level
    assert late is not None and late.basis is ForecastBasis.RECEIVER
    assert late.horizontal_sigma_m == pytest.approx(0.9)
    assert late.cov_enu_m2[0, 0] == pytest.approx(0.81)
    s = fc.settle(KEY, now_s=5.0)
    assert s is not None and s.eta_range_s == pytest.approx((5.1, 35.1))
    assert s.eta_s == pytest.approx(20.1)
    assert s.describe() == ("sigma 125 m -> 0.90 m once the estimator fuses its GPS fix: "
                            "in ~20 s (5-35 s)")


def test_a_jump_is_a_reset_for_a_while_and_the_old_trend_is_forgotten() -> None:
    fc = CovarianceForecaster()
    feed(fc, [float(t) for t in range(10)], [0.3] * 10)
    feed(fc, [10.0], [6.0])  # x20 within 1 s
    f = fc.forecast(KEY, now_s=10.0, dt_s=1.0)
    assert f is not None and f.regime is Regime.JUST_RESET
    assert f.basis is ForecastBasis.PERSISTENCE and f.horizontal_sigma_m == pytest.approx(6.0)
    feed(fc, [11.0, 12.0, 13.0, 14.0, 15.0, 16.0], [4.0, 2.5, 1.5, 0.9, 0.6, 0.45])
    g = fc.forecast(KEY, now_s=16.0, dt_s=5.0)
    assert g is not None and g.regime is Regime.CONVERGING
    # falls stop at the settled level held before the reset, not below
    assert g.horizontal_sigma_m == pytest.approx(0.3, rel=1e-6)


def test_a_slow_rise_across_a_gap_stays_in_the_trend_but_a_fall_starts_afresh() -> None:
    fc = CovarianceForecaster()
    feed(fc, [0.0, 5.0, 10.0], [0.5, 7.0, 21.0])  # x14 then x3 over 5 s gaps: fast growth
    f = fc.forecast(KEY, now_s=10.0, dt_s=5.0)
    assert f is not None and f.regime is Regime.GROWING and f.horizontal_sigma_m > 21.0
    feed(fc, [15.0], [0.3])  # collapse over 5 s: a new segment, not a reset label
    g = fc.forecast(KEY, now_s=15.0, dt_s=5.0)
    assert g is not None and g.regime is Regime.UNKNOWN
    assert g.horizontal_sigma_m == pytest.approx(0.3)


def test_after_an_outage_the_estimator_is_expected_back_at_its_own_level_soon() -> None:
    fc = CovarianceForecaster()
    feed(fc, [float(t) for t in range(10)], [0.25] * 10, receiver=(3, 1.0))  # settled
    grow = [float(t) for t in range(10, 25)]
    feed(fc, grow, [0.25 + 0.02 * (t - 9.0) ** 2 for t in grow], receiver=(1, None))
    f = fc.forecast(KEY, now_s=24.5, dt_s=5.0)
    assert f is not None and f.regime is Regime.GROWING and f.horizontal_sigma_m > 4.8
    feed(fc, [25.0], [0.25 + 0.02 * 16.0**2], receiver=(3, 1.0))  # the fix is back
    g = fc.forecast(KEY, now_s=25.5, dt_s=6.0)  # recovery prior 0-10 s: P >= 1/2 by 5 s
    assert g is not None and g.regime is Regime.AWAITING_FUSION
    assert g.basis is ForecastBasis.RECEIVER
    assert g.horizontal_sigma_m == pytest.approx(0.25, rel=1e-6)  # its own level, not 1 m
    h = fc.forecast(KEY, now_s=25.5, dt_s=1.0)
    assert h is not None and h.horizontal_sigma_m > 5.0  # not yet


def test_the_forecast_keeps_the_shape_of_the_covariance() -> None:
    fc = CovarianceForecaster()
    c0 = np.array([[4.0, 1.2, 0.3], [1.2, 9.0, -0.5], [0.3, -0.5, 2.0]])
    for t in range(5):
        k = 1.0 + 0.5 * t
        scale = np.diag([k, k, 1.0])
        fc.observe(KEY, time_s=float(t), cov_enu_m2=scale @ c0 @ scale, source=ODOMETRY)
    f = fc.forecast(KEY, now_s=4.0, dt_s=2.0)
    assert f is not None
    c = f.cov_enu_m2
    assert not c.flags.writeable and np.allclose(c, c.T)
    corr = c[0, 1] / math.sqrt(c[0, 0] * c[1, 1])
    assert corr == pytest.approx(1.2 / 6.0)
    assert c[2, 2] == pytest.approx(2.0)  # vertical flat
    assert f.horizontal_sigma_m == pytest.approx(math.sqrt(0.5 * (c[0, 0] + c[1, 1])))
    assert f.horizontal_sigma_m > 3.0 * math.sqrt(6.5)


def test_a_fast_stream_is_thinned_and_still_gives_its_trend() -> None:
    fc = CovarianceForecaster()
    times = [k / 50.0 for k in range(1000)]  # 50 Hz for 20 s
    feed(fc, times, [1.0 + 2.0 * t for t in times])
    f = fc.forecast(KEY, now_s=times[-1], dt_s=5.0)
    assert f is not None and f.regime is Regime.GROWING
    assert f.horizontal_sigma_m == pytest.approx(1.0 + 2.0 * (times[-1] + 5.0), rel=1e-3)


# --- the recorded boots -------------------------------------------------------------------------

def test_px4_boot_at_30_s_expects_convergence_to_the_receivers_accuracy() -> None:
    fc = CovarianceForecaster()
    replay(fc, "px4-boot", until_s=30.0)  # last ODOMETRY 25.98 s: sigma 98 m, growing
    f = fc.forecast(KEY, now_s=30.0, dt_s=10.0)
    assert f is not None and f.source is ODOMETRY
    assert f.regime is Regime.AWAITING_FUSION
    assert f.converged_sigma_m == pytest.approx(0.9)
    assert f.p_converged is not None and f.p_converged >= 0.5
    assert f.horizontal_sigma_m == pytest.approx(0.9)  # what PX4 did: 0.31 m at 36 s
    near = fc.forecast(KEY, now_s=30.0, dt_s=1.0)
    assert near is not None and near.horizontal_sigma_m > 97.6  # PX4: 130 m at 31 s
    s = fc.settle(KEY, now_s=30.0)
    assert s is not None and s.eta_s is not None and s.eta_range_s is not None
    assert s.eta_range_s[0] == 0.0 and s.eta_s < 10.0 < s.eta_range_s[1]
    assert "once the estimator fuses its GPS fix" in s.describe()


def test_px4_boot_after_the_collapse_is_not_growing_and_settles() -> None:
    fc = CovarianceForecaster()
    replay(fc, "px4-boot", until_s=36.5)
    f = fc.forecast(KEY, now_s=36.5, dt_s=5.0)
    assert f is not None and f.regime is Regime.UNKNOWN  # one sample since the collapse
    assert f.horizontal_sigma_m == pytest.approx(0.310, abs=0.001)
    replay(fc := CovarianceForecaster(), "px4-boot", until_s=60.0)
    g = fc.forecast(KEY, now_s=60.0, dt_s=10.0)
    assert g is not None and g.regime is Regime.SETTLED
    assert g.horizontal_sigma_m == pytest.approx(0.205, abs=0.002)
    assert fc.settle(KEY, now_s=60.0).eta_s == 0.0  # type: ignore[union-attr]


def test_px4_settling_after_the_collapse_is_not_extrapolated_below_where_it_stops() -> None:
    fc = CovarianceForecaster()
    replay(fc, "px4-boot", until_s=46.2)  # 0.310 m at 36 s, 0.211 at 41 s, 0.207 at 46 s
    f = fc.forecast(KEY, now_s=46.2, dt_s=10.0)
    assert f is not None and f.regime is Regime.CONVERGING
    # PX4: 0.205 m at 56 s. A straight line through the window would say 0.10 m; the fall goes
    # on at its newest half's rate instead.
    assert f.horizontal_sigma_m == pytest.approx(0.205, abs=0.005)


def test_px4_boot_early_growth_is_not_read_as_convergence() -> None:
    fc = CovarianceForecaster()
    replay(fc, "px4-boot", until_s=21.0)  # 21 m at 10.9 s, 41 m at 15.9 s, 67 m at 20.95 s
    f = fc.forecast(KEY, now_s=21.0, dt_s=5.0)
    assert f is not None and f.regime is Regime.AWAITING_FUSION
    assert f.p_converged is not None and f.p_converged < 0.5
    assert 80.0 < f.horizontal_sigma_m < 115.0  # PX4: 98 m at 26 s


def test_ardupilot_boot_steady_fix_forecasts_persistence() -> None:
    fc = CovarianceForecaster()
    statuses = replay(fc, "ardupilot-boot", until_s=60.0)
    assert ObserveStatus.RESTARTED in statuses  # DEFAULT before the fix, then GPS_RAW_INT
    f = fc.forecast(KEY, now_s=60.0, dt_s=10.0)
    assert f is not None and f.source is GPS
    assert f.regime is Regime.SETTLED and f.converged_sigma_m is None
    assert f.horizontal_sigma_m == pytest.approx(0.3, rel=1e-9)
    assert f.vertical_sigma_m == pytest.approx(0.3, rel=1e-9)


# --- bad input -----------------------------------------------------------------------------------

@pytest.mark.parametrize("bad, match", [
    (np.diag([math.nan, 1.0, 1.0]), "non-finite"),
    (np.diag([math.inf, 1.0, 1.0]), "non-finite"),
    (np.diag([-1.0, 1.0, 1.0]), "variances must be > 0"),
    (np.diag([0.0, 1.0, 1.0]), "variances must be > 0"),
    (np.array([[1.0, 0.5, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]), "not symmetric"),
    (np.array([[1.0, 2.0, 0.0], [2.0, 1.0, 0.0], [0.0, 0.0, 1.0]]), "positive semi-definite"),
    (np.eye(2), "shape"),
    ([["a", 1, 1], [1, 1, 1], [1, 1, 1]], "not a 3x3 array"),
    (np.diag([1e9, 1.0, 1.0]), "variances must be <="),
])
def test_bad_covariances_are_refused_at_the_boundary(bad: object, match: str) -> None:
    fc = CovarianceForecaster()
    with pytest.raises(InputError, match=match):
        fc.observe(KEY, time_s=0.0, cov_enu_m2=bad, source=ODOMETRY)  # type: ignore[arg-type]
    assert fc.forecast(KEY, now_s=0.0, dt_s=1.0) is None  # nothing was kept


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, True, "1.0", None])
def test_bad_times_are_refused(bad: object) -> None:
    fc = CovarianceForecaster()
    with pytest.raises(InputError, match="time_s"):
        fc.observe(KEY, time_s=bad, cov_enu_m2=cov(1.0), source=ODOMETRY)  # type: ignore[arg-type]
    with pytest.raises(InputError, match="time_s"):
        fc.observe_receiver(KEY, time_s=bad, fix_type=3, h_acc_m=1.0,  # type: ignore[arg-type]
                            v_acc_m=1.0)


def test_bad_sources_and_receiver_figures_are_refused() -> None:
    fc = CovarianceForecaster()
    with pytest.raises(InputError, match="source"):
        fc.observe(KEY, time_s=0.0, cov_enu_m2=cov(1.0), source="odometry")  # type: ignore[arg-type]
    for kwargs, match in (
        ({"fix_type": -1}, "fix_type"), ({"fix_type": True}, "fix_type"),
        ({"fix_type": 3.0}, "fix_type"), ({"h_acc_m": -0.5}, "h_acc_m"),
        ({"h_acc_m": 0.0}, "h_acc_m"), ({"v_acc_m": math.nan}, "v_acc_m"),
        ({"v_acc_m": math.inf}, "v_acc_m"),
    ):
        args: dict[str, object] = {"fix_type": 3, "h_acc_m": 1.0, "v_acc_m": 1.0, **kwargs}
        with pytest.raises(InputError, match=match):
            fc.observe_receiver(KEY, time_s=0.0, **args)  # type: ignore[arg-type]


def test_out_of_order_and_repeated_samples_are_ignored() -> None:
    fc = CovarianceForecaster()
    feed(fc, [0.0, 1.0, 2.0, 3.0], [10.0, 12.0, 14.0, 16.0])
    before = fc.forecast(KEY, now_s=3.0, dt_s=2.0)
    assert fc.observe(KEY, time_s=1.5, cov_enu_m2=cov(1000.0),
                      source=ODOMETRY) is ObserveStatus.OUT_OF_ORDER
    assert fc.observe(KEY, time_s=3.0, cov_enu_m2=cov(16.0),
                      source=ODOMETRY) is ObserveStatus.DUPLICATE
    after = fc.forecast(KEY, now_s=3.0, dt_s=2.0)
    assert before is not None and after is not None
    assert after.horizontal_sigma_m == before.horizontal_sigma_m == pytest.approx(20.0)
    assert fc.observe_receiver(KEY, time_s=3.0, fix_type=3, h_acc_m=1.0,
                               v_acc_m=None) is ObserveStatus.ACCEPTED
    assert fc.observe_receiver(KEY, time_s=3.0, fix_type=3, h_acc_m=1.0,
                               v_acc_m=None) is ObserveStatus.DUPLICATE
    assert fc.observe_receiver(KEY, time_s=2.0, fix_type=0, h_acc_m=None,
                               v_acc_m=None) is ObserveStatus.OUT_OF_ORDER
    g = fc.forecast(KEY, now_s=3.0, dt_s=30.0)
    assert g is not None and g.converged_sigma_m == pytest.approx(1.0)  # the good fix stands


def test_a_source_change_restarts_the_history() -> None:
    fc = CovarianceForecaster()
    feed(fc, [float(t) for t in range(6)], [10.0 + 5.0 * t for t in range(6)])
    assert fc.observe(KEY, time_s=6.0, cov_enu_m2=cov(2.0), source=GPS) is ObserveStatus.RESTARTED
    f = fc.forecast(KEY, now_s=6.0, dt_s=5.0)
    assert f is not None and f.source is GPS and f.regime is Regime.UNKNOWN
    assert f.basis is ForecastBasis.PERSISTENCE and f.horizontal_sigma_m == pytest.approx(2.0)
    # an older sample of the new source is out of order; the old source's trend is gone
    assert fc.observe(KEY, time_s=5.5, cov_enu_m2=cov(2.0),
                      source=GPS) is ObserveStatus.OUT_OF_ORDER


def test_bad_queries_are_refused_and_unknown_vehicles_give_none() -> None:
    fc = CovarianceForecaster()
    assert fc.forecast(KEY, now_s=0.0, dt_s=1.0) is None
    assert fc.settle(KEY, now_s=0.0) is None
    feed(fc, [0.0, 1.0, 2.0], [1.0, 1.0, 1.0])
    with pytest.raises(InputError, match="before the last sample"):
        fc.forecast(KEY, now_s=1.0, dt_s=1.0)
    for dt in (-1.0, math.nan, math.inf):
        with pytest.raises(InputError, match="dt_s"):
            fc.forecast(KEY, now_s=2.0, dt_s=dt)
    with pytest.raises(InputError, match="sigma_m"):
        fc.settle(KEY, now_s=2.0, sigma_m=0.0)
    fc.forget(KEY)
    assert fc.forecast(KEY, now_s=3.0, dt_s=1.0) is None and fc.keys() == []


@pytest.mark.parametrize("kwargs, match", [
    ({"window_s": 0.0}, "window_s"),
    ({"min_samples": 1}, "min_samples"),
    ({"jump_ratio": 1.0}, "jump_ratio"),
    ({"evidence_ratio": math.nan}, "evidence_ratio"),
    ({"boot_wait_s": (40.0, 10.0)}, "boot_wait_s"),
    ({"recovery_wait_s": (-1.0, 10.0)}, "recovery_wait_s"),
    ({"receiver_freshness_s": True}, "receiver_freshness_s"),
])
def test_bad_config_is_refused(kwargs: dict[str, object], match: str) -> None:
    with pytest.raises(InputError, match=match):
        ForecastConfig(**kwargs)  # type: ignore[arg-type]


def test_a_stale_receiver_is_no_evidence() -> None:
    fc = CovarianceForecaster(ForecastConfig(receiver_freshness_s=5.0))
    fc.observe_receiver(KEY, time_s=0.0, fix_type=3, h_acc_m=0.9, v_acc_m=1.8)
    feed(fc, [float(t) for t in range(1, 10)], [100.0 + 5.0 * t for t in range(1, 10)])
    f = fc.forecast(KEY, now_s=9.0, dt_s=30.0)
    assert f is not None and f.regime is Regime.GROWING and f.converged_sigma_m is None


def test_the_module_example_runs() -> None:
    result = doctest.testmod(forecast_module, optionflags=doctest.ELLIPSIS)
    assert result.attempted > 0 and result.failed == 0


def test_the_registry_feeds_it_from_the_vehicles_own_messages_before_any_position() -> None:
    """PX4's boot (real SITL) through ``VehicleRegistry.ingest``: at 30 s there is no position
    yet (PX4 sends none before it fuses), but the registry's forecast already awaits the fusion
    and settle() says so; after the fusion it is settled near 0.2 m."""
    from covariance_transcripts import _wire, load

    from gcs_alloc.telemetry.registry import VehicleRegistry
    from gcs_alloc.telemetry.state import RegistryConfig, VehicleKey

    reg = VehicleRegistry(RegistryConfig())
    key = VehicleKey(1, 1)
    seen_at_30 = None
    for m in load("px4-boot")["messages"]:
        if m["from"] != "vehicle":
            continue
        try:
            msg = _wire(m["type"], m["fields"])
        except (TypeError, ValueError, AttributeError):
            continue
        if seen_at_30 is None and m["t_s"] >= 30.0:
            seen_at_30 = (reg.state(key, m["t_s"]), reg.forecast(key, m["t_s"], 10.0),
                          reg.settle(key, m["t_s"]))
        reg.ingest(msg, m["t_s"])
    assert seen_at_30 is not None
    state, ahead, settle = seen_at_30
    assert state is None, "no position yet"
    assert ahead is not None and ahead.regime.value == "awaiting_fusion"
    assert ahead.horizontal_sigma_m < 2.0, "converged within 10 s, by the wait prior"
    assert settle is not None and "once the estimator fuses" in settle.describe()
    last = reg.forecast(key, 60.0, 0.0)
    assert last is not None and last.horizontal_sigma_m < 0.5


def test_the_diagonal_shortcut_gives_the_general_checks_verdict() -> None:
    """Diagonal covariances skip the general checks: the same verdict and values bit for bit
    (signed zeros too), the same refusal."""
    import itertools

    import gcs_alloc.telemetry.forecast as fc
    from gcs_alloc.telemetry.codec import MAX_POSITION_VARIANCE_M2 as big

    def verdict(cov: np.ndarray) -> object:
        try:
            return fc._check_cov("t", cov).tobytes()
        except InputError as exc:
            return str(exc)

    variances = [0.0, -0.0, 5e-324, 0.041, 2.0, big, big * (1 + 1e-15), -1.0, math.nan,
                 math.inf]
    offs = [0.0, -0.0, 1e-300, math.nan]
    cases = 0
    for a, b, c in itertools.product(variances, repeat=3):
        for off in offs:
            cov = np.diag([a, b, c])
            cov[0, 1] = cov[1, 0] = off
            cov[2, 1] = -0.0
            fast = verdict(cov)
            shortcut, fc._diagonal_ok = fc._diagonal_ok, lambda rows: False
            try:
                slow = verdict(cov)
            finally:
                fc._diagonal_ok = shortcut
            assert fast == slow, (a, b, c, off)
            cases += isinstance(fast, bytes)
    assert cases > 0
