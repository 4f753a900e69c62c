"""The mock fleet's faults do not grow when a vehicle is silenced again and again (soak churn).

``VehicleHandle.silence`` used to append a window to the link's ``silences`` tuple each time and
never drop one, so every datagram then checked every window ever set: memory and time grew with
the soak. ``LinkFaults.with_silence`` keeps only the windows still open.
"""

from __future__ import annotations

import numpy as np

from sitl_mock.config import LinkFaults, SilenceWindow
from sitl_mock.faults import FaultyLink


def test_silencing_1000_times_keeps_only_the_windows_still_open() -> None:
    faults = LinkFaults(loss_probability=0.1)
    for k in range(1000):
        now = 30.0 * k
        faults = faults.with_silence(SilenceWindow(start_s=now, end_s=now + 20.0), now)
        assert len(faults.silences) == 1
    assert faults.silences == (SilenceWindow(start_s=29970.0, end_s=29990.0),)
    assert faults.loss_probability == 0.1


def test_overlapping_and_permanent_windows_are_kept() -> None:
    faults = LinkFaults().with_silence(SilenceWindow(start_s=0.0, end_s=None), 0.0)
    faults = faults.with_silence(SilenceWindow(start_s=5.0, end_s=50.0), 5.0)
    faults = faults.with_silence(SilenceWindow(start_s=10.0, end_s=20.0), 10.0)
    assert len(faults.silences) == 3  # none is over at t = 10 s
    faults = faults.with_silence(SilenceWindow(start_s=60.0, end_s=70.0), 60.0)
    assert [w.start_s for w in faults.silences] == [0.0, 60.0]


def test_a_pruned_link_still_drops_what_a_window_covers() -> None:
    link = FaultyLink(LinkFaults(), np.random.default_rng(1))
    faults = LinkFaults()
    for k in range(100):
        faults = faults.with_silence(SilenceWindow(start_s=10.0 * k, end_s=10.0 * k + 5.0),
                                     10.0 * k)
    link.faults = faults
    link.submit(b"in the window", 992.0)
    link.submit(b"after it", 996.0)
    assert link.dropped == 1
    assert link.due(1000.0) == [b"after it"]
