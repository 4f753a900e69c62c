"""The supervisor's battery book (``gcs_alloc.supervisor.energy``): increments close where the
integer reading changes, so rounding does not bias what is learned; gaps and the ground teach
nothing. Hand-advanced clock."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gcs_alloc.energy import EnergyPrior
from gcs_alloc.supervisor.energy import EnergyBook


def fly(book: EnergyBook, per_m: float, per_s: float, speed: float, seconds: float,
        start_pct: float = 99.7, dt: float = 0.5) -> float:
    """A vehicle flying at ``speed`` that truly uses ``per_m``/``per_s``; its integer reading."""
    t, true_pct = 0.0, start_pct
    while t < seconds:
        book.motion(1, speed_m_s=speed, airborne=True, now_s=t)
        book.battery(1, remaining_pct=float(math.floor(true_pct)), now_s=t)
        t += dt
        true_pct -= (per_m * speed + per_s) * dt
    return true_pct


def test_an_integer_reading_teaches_the_true_consumption_without_rounding_bias():
    book = EnergyBook(EnergyPrior())
    fly(book, per_m=0.004, per_s=0.08, speed=6.0, seconds=300.0)
    model = book.view(1).model
    # One speed cannot tell per-metre from per-second apart; their sum at that speed it can.
    rate = model.mean @ [6.0, 1.0]
    assert rate == pytest.approx(0.004 * 6 + 0.08, rel=0.03)
    assert book.view(1).learned_from >= 25 and book.view(1).remaining_pct == pytest.approx(68.0)


def test_two_speeds_separate_cruise_from_hover():
    book = EnergyBook(EnergyPrior())
    pct = fly(book, per_m=0.002, per_s=0.08, speed=2.0, seconds=400.0)
    t0 = 400.0
    t, true_pct = 0.0, pct
    while t < 400.0:
        book.motion(1, speed_m_s=9.0, airborne=True, now_s=t0 + t)
        book.battery(1, remaining_pct=float(math.floor(true_pct)), now_s=t0 + t)
        t += 0.5
        true_pct -= (0.002 * 9.0 + 0.08) * 0.5
    m = book.view(1).model
    assert m.mean[0] == pytest.approx(0.002, rel=0.2) and m.mean[1] == pytest.approx(0.08, rel=0.1)
    assert np.sqrt(m.cov[0, 0]) < EnergyPrior().per_m_sd_pct / 2


def test_the_ground_and_a_silent_gap_teach_nothing():
    book = EnergyBook(EnergyPrior(), max_gap_s=5.0)
    for k in range(40):  # on the ground, draining (avionics): not flight
        book.motion(1, speed_m_s=0.0, airborne=False, now_s=k)
        book.battery(1, remaining_pct=100.0 - k // 4, now_s=k)
    assert book.view(1).learned_from == 0
    book.motion(1, speed_m_s=5.0, airborne=True, now_s=40.0)
    book.battery(1, remaining_pct=89.0, now_s=40.0)
    book.battery(1, remaining_pct=40.0, now_s=100.0)  # 60 s unheard, then 49 % less
    assert book.view(1).learned_from == 0 and book.view(1).remaining_pct == 40.0
    assert book.view(2) is None


def test_what_a_takeoff_or_landing_uses_does_not_teach_the_level_flight_model() -> None:
    """ArduCopter SITL draws ~1.5x its hover current climbing: increments that are mostly climb
    or descent are not learned from (extra_s pays for them)."""
    from gcs_alloc.energy import EnergyPrior
    from gcs_alloc.supervisor.energy import EnergyBook

    book = EnergyBook(EnergyPrior())
    t = 0.0
    book.battery(1, remaining_pct=100.0, now_s=t)
    book.motion(1, speed_m_s=0.0, airborne=True, now_s=t, climbing=True)
    for pct in (99.0, 98.0, 97.0):  # climbing: one change opens, the others close climbs
        t += 2.0
        book.motion(1, speed_m_s=0.0, airborne=True, now_s=t, climbing=True)
        book.battery(1, remaining_pct=pct, now_s=t)
    view = book.view(1)
    assert view is not None and view.learned_from == 0
    book.motion(1, speed_m_s=5.0, airborne=True, now_s=t, climbing=False)
    for pct in (96.0, 95.0):
        t += 5.0
        book.motion(1, speed_m_s=5.0, airborne=True, now_s=t)
        book.battery(1, remaining_pct=pct, now_s=t)
    view = book.view(1)
    assert view is not None and view.learned_from == 2


def test_a_vehicles_cruise_speed_is_learned_from_its_level_flight() -> None:
    from gcs_alloc.energy import EnergyPrior
    from gcs_alloc.supervisor.energy import EnergyBook

    book = EnergyBook(EnergyPrior())
    assert book.cruise_m_s(1) is None
    t = 0.0
    for speed, climbing in [(0.5, True), (1.0, False)] + [(10.0, False)] * 200 + [(3.0, True)]:
        t += 0.2
        book.motion(1, speed_m_s=speed, airborne=True, now_s=t, climbing=climbing)
    cruise = book.cruise_m_s(1)
    assert cruise is not None and cruise == pytest.approx(10.0, abs=0.01)


def test_cruise_is_the_speed_held_between_tasks_not_the_speed_of_speeding_up() -> None:
    """PX4 SIH takes seconds to reach its 5 m/s and brakes at each task: the estimate is not
    given before 2 s of level flight while moving, follows the climb to cruise quickly and
    barely dips at a task (what slowing down there costs is EnergyPolicy.visit_s). Issue 21's
    SITL run learned 2.5 m/s from the first second of speeding up, halving a vehicle's reach."""
    from gcs_alloc.energy import EnergyPrior
    from gcs_alloc.supervisor.energy import EnergyBook

    book = EnergyBook(EnergyPrior())
    t = 0.0
    profile = [2.0 + 0.15 * k for k in range(20)] + [5.0] * 50 \
        + [5.0 - 0.3 * k for k in range(10)] + [2.0 + 0.3 * k for k in range(10)] + [5.0] * 20
    seen = []
    for speed in profile:  # 10 Hz
        t += 0.1
        book.motion(1, speed_m_s=speed, airborne=True, now_s=t)
        seen.append(book.cruise_m_s(1))
    assert seen[10] is None and seen[25] is not None  # 2 s after it first moved
    assert min(s for s in seen if s is not None) > 4.6  # the 2 s at the task: 5 % low
    assert seen[-1] == pytest.approx(5.0, abs=0.1)


def test_a_wavering_estimate_teaches_only_at_its_new_lows() -> None:
    """PX4's charge, estimated from the voltage, goes 98, 99, 98, 97, 98, 97, 96 at a true
    0.05 %/s: counted as it comes, each return to the lower percent would be a percent used in
    seconds. Only new lows close increments, so the rate learned is the true one's order, and
    the charge the book trusts is the lowest seen."""
    from gcs_alloc.energy import EnergyPrior
    from gcs_alloc.supervisor.energy import EnergyBook

    book = EnergyBook(EnergyPrior())
    changes = {0: 99, 20: 98, 22: 99, 24: 98, 40: 97, 42: 98, 44: 97, 60: 96, 61: 97, 80: 95,
               100: 94, 101: 95, 120: 93}
    pct = 99
    for t in range(121):  # telemetry every second, the reading as it stands
        pct = changes.get(t, pct)
        book.motion(1, speed_m_s=0.0, airborne=True, now_s=float(t))
        book.battery(1, remaining_pct=float(pct), now_s=float(t))
    view = book.view(1)
    assert view.learned_from == 5  # 98->97, 97->96, 96->95, 95->94, 94->93; none at a return
    assert view.model.mean[1] == pytest.approx(0.05, rel=0.3)
    assert view.remaining_pct == 93.0
    book.battery(1, remaining_pct=94.0, now_s=121.0)  # wavering up: still 93 to plan with
    assert book.view(1).remaining_pct == 93.0
    book.battery(1, remaining_pct=100.0, now_s=122.0)  # a new battery: counting restarts
    assert book.view(1).remaining_pct == 100.0 and book.view(1).learned_from == 5


def test_a_voltage_estimate_after_its_plateau_does_not_teach_a_rate_on_its_own() -> None:
    """PX4 SIH reads 100 % for minutes, then gives up a percent after 4 s: from a counted
    (current-integrated) charge that would be 0.25 %/s; from a voltage estimate, uncertain by
    1 % where it changes, the rate barely leaves the prior's 0.1 %/s."""
    from gcs_alloc.energy import EnergyPrior

    prior = EnergyPrior().model()
    counted = prior.updated(0.0, 4.0, 1.0)
    voltage = prior.updated(0.0, 4.0, 1.0, reading_var_pct2=1.0)
    assert counted.mean[1] > 0.17
    assert voltage.mean[1] == pytest.approx(0.1, abs=0.01)
