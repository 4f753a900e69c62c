"""The mock's reported uncertainty over time (sitl_mock.uncertainty, the estimator, the vehicle's
messages): boot convergence, GPS outages, estimator resets; honest errors at every time; the
default vehicle unchanged; the scenario keys and the CLI option. No sockets, a hand-advanced clock.
"""

from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from sitl_mock import (
    DEFAULT_HOME,
    ConfigError,
    EstimatorProfile,
    Flavour,
    GpsOutage,
    VehicleConfig,
    VehicleCore,
    VehicleFaults,
    parse_scenario,
)
from sitl_mock.cli import _parser, build_config
from sitl_mock.config import BootProfile
from sitl_mock.estimator import HonestEstimator
from sitl_mock.mavlink_vocab import CopterMode, MavCmd, MavDataStream, MavResult
from sitl_mock.testing import CoreDriver
from sitl_mock.uncertainty import (
    FIRMWARE_ESTIMATOR,
    SITL_SIGMA_ENU_M,
    Convergence,
    EstimatorEvent,
    EstimatorPhase,
    EstimatorTimeline,
    Growth,
)

PX4 = FIRMWARE_ESTIMATOR[Flavour.PX4]
AP = FIRMWARE_ESTIMATOR[Flavour.ARDUPILOT]
SIGMA_H, SIGMA_V = 0.5, 0.8


def timeline(profile: EstimatorProfile = PX4, *, fusion_s: float = 30.0, converged: bool = False,
             outages: tuple[tuple[float, float | None], ...] = (),
             resets: tuple[float, ...] = ()) -> EstimatorTimeline:
    return EstimatorTimeline(profile=profile, sigma_h_m=SIGMA_H, sigma_v_m=SIGMA_V, start_s=0.0,
                             gps_fix_s=1.0, fusion_s=fusion_s, converged_at_boot=converged,
                             outages=outages, resets_s=resets)


def sigma_h(tl: EstimatorTimeline, t: float) -> float:
    return math.hypot(SIGMA_H, tl.state_at(t).excess_h_m)


# ----------------------------------------------------------------------------- laws

def test_growth_and_convergence_laws():
    g = Growth(rate_m=0.5, exponent=1.5)
    assert g.at(0.2, 0.0) == 0.2
    assert g.at(0.2, 4.0) == pytest.approx(0.2 + 0.5 * 8.0)
    c = Convergence(end_m=1.0, time_constant_s=2.0, exponent=2.0)
    assert c.at(5.0, 0.0) == 5.0
    assert c.at(5.0, 2.0) == pytest.approx(1.0 + 4.0 / 4.0)
    assert c.at(5.0, 1e6) == pytest.approx(1.0, abs=1e-6)
    assert c.at(0.0, 2.0) == pytest.approx(1.0 - 1.0 / 4.0)  # relaxes upwards too


@pytest.mark.parametrize("make, key", [
    (lambda: Growth(rate_m=-1.0, exponent=1.0), "rate_m"),
    (lambda: Growth(rate_m=1.0, exponent=0.0), "exponent"),
    (lambda: Convergence(time_constant_s=0.0, exponent=1.0), "time_constant_s"),
    (lambda: Convergence(time_constant_s=1.0, exponent=math.nan), "exponent"),
    (lambda: dataclasses.replace(PX4, gps_ratio_h=0.5), "gps_ratio_h"),
    (lambda: dataclasses.replace(PX4, refusion_delay_s=-1.0), "refusion_delay_s"),
])
def test_bad_laws_and_profiles_name_the_key(make, key):
    with pytest.raises(ConfigError, match=key):
        make()


# ----------------------------------------------------------------------------- timeline

def test_px4_boot_dead_reckons_then_resets_onto_the_gps_and_converges():
    tl = timeline(fusion_s=30.0)
    early, late = tl.state_at(2.0), tl.state_at(29.9)
    assert early.phase is late.phase is EstimatorPhase.UNAIDED
    assert not late.position_valid and not late.horizontally_aided
    assert late.excess_h_m > 50 * early.excess_h_m  # dead reckoning
    assert tl.state_at(0.0).excess_v_m > 5 * tl.state_at(10.0).excess_v_m  # the barometer
    fused = tl.state_at(30.0)
    assert fused.phase is EstimatorPhase.AIDED and fused.position_valid
    assert fused.reset_counter == 1 and fused.segment == 1
    # Reset to the receiver's accuracy, gps_ratio times the converged sigma, ...
    assert sigma_h(tl, 30.0) == pytest.approx(PX4.gps_ratio_h * SIGMA_H)
    # ... the height kept, and converging back to the configured sigma.
    assert fused.excess_v_m == pytest.approx(late.excess_v_m, rel=0.01)
    assert sigma_h(tl, 60.0) == pytest.approx(SIGMA_H, rel=0.01)
    assert tl.events_between(0.0, 100.0) == [(30.0, EstimatorEvent.FUSED)]


def test_px4_outage_loses_position_then_aiding_and_resets_when_the_gps_returns():
    tl = timeline(fusion_s=5.0, outages=((50.0, 90.0),))
    assert tl.gps_fix(49.9) and not tl.gps_fix(50.0) and not tl.gps_fix(89.9) and tl.gps_fix(90.0)
    s = tl.state_at(50.0 + PX4.position_timeout_s - 0.01)
    assert s.phase is EstimatorPhase.DEAD_RECKONING and s.position_valid and s.horizontally_aided
    assert not tl.state_at(50.0 + PX4.position_timeout_s + 0.01).position_valid
    assert not tl.state_at(50.0 + PX4.aiding_timeout_s + 0.01).horizontally_aided
    assert sigma_h(tl, 89.9) > 10 * sigma_h(tl, 49.9)  # it grew through the outage
    back = 90.0 + PX4.refusion_delay_s
    assert tl.state_at(back - 0.01).phase is EstimatorPhase.DEAD_RECKONING
    s = tl.state_at(back)
    assert s.phase is EstimatorPhase.AIDED and s.reset_counter == 2
    assert math.hypot(SIGMA_V, s.excess_v_m) == pytest.approx(PX4.gps_ratio_v * SIGMA_V)
    assert sigma_h(tl, back + 30.0) == pytest.approx(SIGMA_H, rel=0.01)
    kinds = [e for _, e in tl.events_between(0.0, 200.0)]
    assert kinds == [EstimatorEvent.FUSED, EstimatorEvent.FIX_LOST,
                     EstimatorEvent.DEAD_RECKONING, EstimatorEvent.POSITION_LOST,
                     EstimatorEvent.AIDING_LOST, EstimatorEvent.FIX_BACK,
                     EstimatorEvent.FUSED]


def test_a_short_outage_is_converged_from_not_reset():
    tl = timeline(fusion_s=5.0, outages=((50.0, 52.0),))
    before = tl.state_at(52.0 + PX4.refusion_delay_s - 0.01)
    after = tl.state_at(52.0 + PX4.refusion_delay_s)
    assert after.phase is EstimatorPhase.AIDED and after.reset_counter == before.reset_counter
    assert after.excess_h_m == pytest.approx(before.excess_h_m, rel=0.01)


def test_an_outage_over_the_boot_fusion_delays_it_and_one_for_good_prevents_it():
    tl = timeline(fusion_s=30.0, outages=((20.0, 40.0),))
    assert tl.state_at(40.0 + PX4.refusion_delay_s - 0.01).phase is EstimatorPhase.UNAIDED
    assert tl.state_at(40.0 + PX4.refusion_delay_s).phase is EstimatorPhase.AIDED
    forever = timeline(fusion_s=5.0, outages=((20.0, None),))
    assert forever.state_at(1e5).phase is EstimatorPhase.DEAD_RECKONING
    assert not forever.gps_fix(1e5)


def test_a_reset_restarts_the_estimator_as_at_boot():
    tl = timeline(fusion_s=5.0, resets=(100.0,))
    s = tl.state_at(100.0)
    assert s.phase is EstimatorPhase.UNAIDED and not s.position_valid
    assert s.excess_h_m == PX4.boot_start_h_m and s.excess_v_m == PX4.boot_start_v_m
    fusion = 100.0 + PX4.reset_fusion_delay_s
    assert tl.state_at(fusion - 0.01).phase is EstimatorPhase.UNAIDED
    assert tl.state_at(fusion).phase is EstimatorPhase.AIDED
    assert (100.0, EstimatorEvent.RESET) in tl.events_between(0.0, 1e3)


def test_ardupilot_holds_its_estimate_after_the_hold_time_and_reports_no_boot_excess():
    tl = timeline(AP, fusion_s=42.0, outages=((60.0, 100.0),))
    assert tl.state_at(10.0).excess_h_m == 0.0  # its position is the GPS's before EKF3 uses it
    assert tl.state_at(60.0 + AP.aiding_timeout_s).phase is EstimatorPhase.DEAD_RECKONING
    held = tl.state_at(60.0 + AP.hold_after_s)
    assert held.phase is EstimatorPhase.HELD and held.position_valid
    assert not held.horizontally_aided
    assert tl.state_at(99.0).excess_h_m == held.excess_h_m > 0.0  # no longer grows
    s = tl.state_at(100.0 + AP.refusion_delay_s)
    assert s.phase is EstimatorPhase.AIDED and s.excess_h_m == 0.0  # back on the GPS


def test_converged_boot_has_no_excess_until_a_fault():
    tl = timeline(fusion_s=0.0, converged=True, outages=((50.0, 60.0),))
    assert all(tl.state_at(t).excess_h_m == tl.state_at(t).excess_v_m == 0.0
               for t in (0.0, 10.0, 49.9))
    assert tl.state_at(0.0).reset_counter == 0
    assert tl.state_at(59.0).excess_h_m > 0.0


# ----------------------------------------------------------------------------- errors

def test_errors_are_honest_to_the_reported_covariance_at_each_time():
    """Across independent vehicles, the errors at one time have error_scale**2 times the
    covariance reported then: converged, dead-reckoning, and just after a reset."""
    cov = np.diag([SIGMA_H ** 2, SIGMA_H ** 2, SIGMA_V ** 2])
    for scale in (1.0, 2.0):
        for t in (3.0, 25.0, 30.5, 70.0):
            draws, reported = [], None
            for seed in range(3000):
                est = HonestEstimator(cov_enu_m2=cov, vel_sigma_m_s=0.1, error_scale=scale,
                                      correlation_time_s=0.0, rng=np.random.default_rng(seed),
                                      timeline=timeline(fusion_s=30.0, outages=((60.0, 90.0),)))
                draws.append(est.errors_at(t)[0])
                reported = est.cov_at(t)
            sample = np.cov(np.array(draws).T)
            expected = scale ** 2 * np.diag(reported)
            assert np.diag(sample) == pytest.approx(expected, rel=0.1), (scale, t)


def test_a_dead_reckoning_estimate_drifts_smoothly_and_jumps_back_at_fusion():
    est = HonestEstimator(cov_enu_m2=np.eye(3) * 1e-4, vel_sigma_m_s=0.0, error_scale=1.0,
                          correlation_time_s=0.0, rng=np.random.default_rng(4),
                          timeline=timeline(fusion_s=30.0))
    e = [est.errors_at(t)[0] for t in np.arange(10.0, 29.9, 0.1)]
    steps = [np.linalg.norm(b - a) for a, b in itertools.pairwise(e)]
    assert max(steps) < 0.05 * np.linalg.norm(e[-1])  # a drift, not white noise
    assert np.linalg.norm(est.errors_at(30.0)[0]) < 0.1 * np.linalg.norm(e[-1])


@pytest.mark.parametrize("flavour", list(Flavour))
def test_a_vehicle_without_estimator_or_faults_reports_and_draws_as_it_always_did(flavour):
    """The fixed-covariance default: the configured covariance at every time, and errors that
    are the steady process alone (no drift drawn, so the random stream is the one it was)."""
    cfg = VehicleConfig(system_id=3, flavour=flavour, noise_correlation_time_s=1.5,
                        boot=BootProfile.firmware_like(flavour))
    est = VehicleCore(cfg, home=DEFAULT_HOME, rng=np.random.default_rng(9)).estimator
    for t in np.arange(0.0, 90.0, 0.37):
        total, steady = est.errors_at(float(t)), est.steady_errors_at(float(t))
        assert np.array_equal(total[0], steady[0]) and np.array_equal(total[1], steady[1])
        assert np.array_equal(est.cov_at(float(t)), np.array(cfg.cov_enu_m2))


# ----------------------------------------------------------------------------- on the wire

def vehicle(flavour: Flavour, **kw: object) -> CoreDriver:
    sigma = SITL_SIGMA_ENU_M[flavour]
    kw.setdefault("cov_enu_m2", tuple(tuple(sigma[i] ** 2 if i == j else 0.0 for j in range(3))
                                      for i in range(3)))
    cfg = VehicleConfig(system_id=1, flavour=flavour, **kw)  # type: ignore[arg-type]
    d = CoreDriver(VehicleCore(cfg, home=DEFAULT_HOME, rng=np.random.default_rng(1)))
    if flavour is Flavour.ARDUPILOT:
        d.send(mavlink2.MAVLink_request_data_stream_message(1, 1, MavDataStream.ALL, 2, 1))
    return d


def last(d: CoreDriver, kind: str, before_s: float) -> object:
    msgs = [m for t, m in d.sent if m.get_type() == kind and t <= before_s]
    assert msgs, kind
    return msgs[-1]


def texts(d: CoreDriver) -> list[tuple[float, str]]:
    return [(t, m.text) for t, m in d.sent if m.get_type() == "STATUSTEXT"]


def test_px4_firmware_estimator_on_the_wire_at_boot():
    d = vehicle(Flavour.PX4, boot=BootProfile.firmware_like(Flavour.PX4), estimator=PX4)
    d.run_until(34.0)
    es, odo = last(d, "ESTIMATOR_STATUS", 34.0), last(d, "ODOMETRY", 34.0)
    assert es.flags == 228 and es.pos_horiz_accuracy > 100.0
    # Both carry the covariance of their time: ODOMETRY's diagonal (NED), ESTIMATOR_STATUS
    # sqrt(var_E + var_N) and sigma_U.
    for t, m in d.sent:
        cov = d.core.estimator.cov_at(round(t, 6))
        if m.get_type() == "ODOMETRY":
            assert m.pose_covariance[0] == pytest.approx(cov[1, 1], rel=1e-5)
            assert m.pose_covariance[11] == pytest.approx(cov[2, 2], rel=1e-5)
        elif m.get_type() == "ESTIMATOR_STATUS":
            assert m.pos_horiz_accuracy == pytest.approx(math.sqrt(cov[0, 0] + cov[1, 1]),
                                                         rel=1e-5)
    assert not d.of_type("GLOBAL_POSITION_INT")
    gps = last(d, "GPS_RAW_INT", 34.0)
    assert gps.fix_type == 3 and gps.h_acc == round(PX4.gps_ratio_h * 209)  # the receiver's
    d.run_until(40.0)
    es, odo = last(d, "ESTIMATOR_STATUS", 40.0), last(d, "ODOMETRY", 40.0)
    assert es.flags == 895 and es.pos_horiz_accuracy < 1.0
    assert odo.reset_counter == 1 and d.of_type("GLOBAL_POSITION_INT", since_s=35.0)


def test_px4_gps_outage_on_the_wire():
    outage = GpsOutage(start_s=20.0, end_s=50.0)
    d = vehicle(Flavour.PX4, boot_time_s=0.0, faults=VehicleFaults(gps_outages=(outage,)))
    d.run_until(19.9)
    assert last(d, "SYS_STATUS", 19.9).onboard_control_sensors_health & 0x20
    d.run_until(49.9)
    gps = [m for t, m in d.sent if m.get_type() == "GPS_RAW_INT" and 20.0 <= t < 50.0]
    assert gps and all((m.fix_type, m.satellites_visible, m.h_acc, m.eph) == (0, 0, 100_000, 10000)
                       for m in gps)
    assert "Preflight: GPS fix too low" in [x for t, x in texts(d) if 20.0 <= t < 20.5]
    gpi = [t for t, m in d.sent if m.get_type() == "GLOBAL_POSITION_INT" and t >= 20.0]
    assert gpi and max(gpi) < 20.0 + PX4.position_timeout_s
    assert last(d, "ESTIMATOR_STATUS", 49.9).flags == 229
    assert last(d, "ESTIMATOR_STATUS", 49.9).pos_horiz_accuracy > 10.0
    status = last(d, "SYS_STATUS", 49.9)
    assert not status.onboard_control_sensors_health & 0x20  # GPS unhealthy
    assert not status.onboard_control_sensors_present & 0x20  # not in use
    assert not status.onboard_control_sensors_health & 0x10000000  # cannot arm
    arm = d.send(mavlink2.MAVLink_command_long_message(1, 1, MavCmd.COMPONENT_ARM_DISARM, 0,
                                                        1, 0, 0, 0, 0, 0, 0))
    assert [m.result for m in arm if m.get_type() == "COMMAND_ACK"] == [
        MavResult.TEMPORARILY_REJECTED]
    d.run_until(52.0)
    assert d.of_type("GLOBAL_POSITION_INT", since_s=50.0 + PX4.refusion_delay_s)
    assert last(d, "ESTIMATOR_STATUS", 52.0).flags == 895
    assert last(d, "ODOMETRY", 52.0).reset_counter == 1
    d.run_until(80.0)
    assert last(d, "ESTIMATOR_STATUS", 80.0).pos_horiz_accuracy == pytest.approx(
        math.sqrt(2) * 0.209, rel=0.02)


def test_ardupilot_gps_outage_on_the_wire():
    outage = GpsOutage(start_s=20.0, end_s=50.0)
    d = vehicle(Flavour.ARDUPILOT, boot_time_s=0.0, faults=VehicleFaults(gps_outages=(outage,)))
    d.send(mavlink2.MAVLink_command_long_message(1, 1, MavCmd.DO_SET_MODE, 0, 1,
                                                 CopterMode.GUIDED, 0, 0, 0, 0, 0))
    d.run_until(19.9)
    fixed = last(d, "GPS_RAW_INT", 19.9)
    home = last(d, "GLOBAL_POSITION_INT", 19.9)
    d.run_until(49.9)
    gps = [m for t, m in d.sent if m.get_type() == "GPS_RAW_INT" and 20.0 <= t < 50.0]
    # The receiver keeps its accuracies; only the fix and satellites say there is none.
    assert gps and all((m.fix_type, m.satellites_visible, m.h_acc, m.v_acc)
                       == (1, 3, fixed.h_acc, fixed.v_acc) for m in gps)
    flags = [(t, m.flags) for t, m in d.sent if m.get_type() == "EKF_STATUS_REPORT" and t >= 19.0]
    seen = [f for i, (_, f) in enumerate(flags) if i == 0 or flags[i - 1][1] != f]
    assert seen[:4] == [831, 39, 167, 831] or seen[:3] == [831, 39, 167], seen
    said = [x for _, x in texts(d)]
    assert "EKF variance: position lost" in said and "EKF3 IMU0 stopped aiding" in said
    assert not last(d, "SYS_STATUS", 49.9).onboard_control_sensors_health & 0x10000000
    held = [m for t, m in d.sent if m.get_type() == "GLOBAL_POSITION_INT"
            and 20.0 + AP.hold_after_s + 0.5 < t < 50.0]
    assert held and len({(m.lat, m.lon) for m in held}) == 1  # held still
    assert (held[0].lat, held[0].lon) != (home.lat, home.lon)  # after drifting
    d.run_until(53.0)
    assert "EKF3 IMU0 is using GPS" in [x for t, x in texts(d) if t >= 50.0]
    assert last(d, "EKF_STATUS_REPORT", 53.0).flags == 831
    assert last(d, "SYS_STATUS", 53.0).onboard_control_sensors_health & 0x10000000


def test_set_faults_brings_an_outage_at_run_time():
    d = vehicle(Flavour.PX4, boot_time_s=0.0)
    d.run_until(10.0)
    d.core.set_faults(VehicleFaults(gps_outages=(GpsOutage(start_s=12.0, end_s=30.0),)))
    d.run_until(20.0)
    assert last(d, "GPS_RAW_INT", 20.0).fix_type == 0
    d.core.set_faults(VehicleFaults())
    d.run_until(22.0)
    assert last(d, "GPS_RAW_INT", 22.0).fix_type == 3


# ----------------------------------------------------------------------------- configuration

def test_scenario_gps_outage_and_reset_keys():
    cfg = parse_scenario({"vehicles": [
        {"system_id": 1, "faults": {"gps_outage": {"start_s": 60, "duration_s": 40},
                                    "estimator_reset_at_s": [300, 400.5]}},
        {"system_id": 2, "faults": {"gps_outage": [{"start_s": 10, "end_s": 20},
                                                   {"start_s": 30}]}},
    ]})
    a, b = cfg.vehicles
    assert a.faults.gps_outages == (GpsOutage(start_s=60.0, end_s=100.0),)
    assert a.faults.estimator_reset_at_s == (300.0, 400.5)
    assert b.faults.gps_outages == (GpsOutage(start_s=10.0, end_s=20.0), GpsOutage(start_s=30.0))
    assert a.estimator is None  # the fixed default


@pytest.mark.parametrize("faults, fragment", [
    ({"gps_outage": {"duration_s": 5}}, "vehicles[0].faults.gps_outage: start_s is missing"),
    ({"gps_outage": {"start_s": 5, "duration_s": 1, "end_s": 6}}, "not both"),
    ({"gps_outage": {"start_s": 5, "duration_s": -1}}, "gps_outage.duration_s must be > 0"),
    ({"gps_outage": {"start_s": 5, "end_s": 4}}, "end_s (4.0) must be > start_s"),
    ({"gps_outage": [{"start_s": 1, "end_s": 2}, {"start_s": "x"}]}, "gps_outage[1].start_s"),
    ({"gps_outage": {"start_s": 5, "length_s": 3}}, "unknown key(s) ['length_s']"),
    ({"gps_outage": 5}, "gps_outage must be a table"),
    ({"estimator_reset_at_s": [-3]}, "estimator_reset_at_s must be a finite number >= 0"),
    ({"estimator_reset_at_s": ["soon"]}, "estimator_reset_at_s[0] must be a number"),
])
def test_bad_fault_keys_are_named(faults, fragment):
    with pytest.raises(ConfigError) as err:
        parse_scenario({"vehicles": [{"system_id": 1, "faults": faults}]}, source="s.toml")
    assert fragment in str(err.value) and "s.toml" in str(err.value)


def test_estimator_presets_and_the_firmware_boot_implies_the_firmware_estimator():
    def one(**v: object) -> VehicleConfig:
        return parse_scenario({"vehicles": [{"system_id": 1, **v}]}).vehicles[0]
    assert one(flavour="ardupilot", boot="firmware").estimator is AP
    assert one(boot="firmware", estimator="fixed").estimator is None
    assert one(estimator="firmware").estimator is PX4
    assert one(boot={"position_s": 3.0, "prearm_ok_s": 4.0}).estimator is None
    with pytest.raises(ConfigError, match=r"vehicles\[0\]\.estimator: estimator must be one of"):
        one(estimator="kalman")
    with pytest.raises(ConfigError, match=r"vehicles\[0\]\.estimator must be one of"):
        one(estimator=3)


def test_cli_estimator_option():
    def vehicles(*argv: str) -> tuple[VehicleConfig, ...]:
        return build_config(_parser().parse_args(["--vehicles", "2", *argv])).vehicles
    assert all(v.estimator is None for v in vehicles())
    assert all(v.estimator is PX4 for v in vehicles("--estimator", "firmware"))
    assert all(v.estimator is AP for v in vehicles("--boot", "firmware", "--flavour", "ardupilot"))
    assert all(v.estimator is None for v in vehicles("--boot", "firmware", "--estimator", "fixed"))
