"""A decision log from the real fleet supervisor, for the report's tests: holds, a stale vehicle,
refused and unverified uploads made good, tasks reached.

Not a test module. :func:`write_operator_log` drives ``FleetSupervisor`` through
``supervisor_shell.Shell`` (hand-advanced clock, fake vehicles) and writes every record it asks
for — events, decisions, uploads, positions — to an MCAP file with the daemon's own writer and
message builders, as ``gcs_alloc.daemon.runner`` does. So the report reads exactly what the
daemon logs, in a log whose story is known:

* t ≈ 0 s: four vehicles heard, first decision; vehicle 2 refuses its first upload
  (MAV_MISSION_NO_SPACE), vehicle 3 accepts its first but the read-back fails: both verified on
  the next attempt, 2 s later;
* t ≈ 6 s: vehicle 1's pilot takes over (STABILIZED, armed): held (``manual_mode``) after the
  1 s debounce, until it is back in AUTO.LOITER at t ≈ 12 s;
* t ≈ 16 s: vehicle 4 goes silent: stale (its position records stop) to the end.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2
from supervisor_shell import (
    PX4_AUTO_LOITER,
    PX4_STABILIZED,
    FakeVehicle,
    Shell,
    failed_upload,
    geo_task,
    settings,
    upload_refused,
    upload_succeeded,
)

from gcs_alloc.links.driver import VerifiedUpload
from gcs_alloc.mcaplog import topics
from gcs_alloc.mcaplog.writer import McapLogWriter
from gcs_alloc.mission.client import FailureReason, Fault, Operation, TransferFailed
from gcs_alloc.supervisor import actions as act
from gcs_alloc.supervisor.policy import HoldPolicy
from gcs_alloc.telemetry.propagate import PropagationConfig

WALL0_NS = 1_765_000_000 * 1_000_000_000
TASKS = (geo_task("T1", -10, -25), geo_task("T2", 10, -25), geo_task("T3", -10, 25),
         geo_task("T4", 12, 22))


class _StampedShell(Shell):
    """A shell that remembers when each action came out."""

    def __init__(self, *a: Any, **kw: Any) -> None:
        super().__init__(*a, **kw)
        self.stamped: list[tuple[float, act.Action]] = []

    def collect(self) -> list[act.Action]:
        new = super().collect()
        self.stamped.extend((self.now, a) for a in new)
        return new


def _first_upload(v: FakeVehicle, answer: Any) -> None:
    """``v`` answers its first upload with ``answer(job)``, then as a good vehicle does."""
    def hook(job: act.Upload) -> Any:
        v.upload_answer = None
        return answer(job)
    v.upload_answer = hook


def _read_back_failed(job: act.Upload) -> VerifiedUpload:
    lost = TransferFailed(operation=Operation.DOWNLOAD, reason=FailureReason.TIMEOUT,
                          fault=Fault.REMOTE, result=None, detail="no MISSION_COUNT",
                          attempts=6, retries=5, duration_s=3.0, items_sent=0, item_count=0)
    return VerifiedUpload(upload=upload_succeeded(job.items), download=lost, differences=(),
                          verified=False)


def run_operator_scenario() -> _StampedShell:
    vehicles = [FakeVehicle(1, (-10, -10, 0)), FakeVehicle(2, (10, -10, 0)),
                FakeVehicle(3, (-10, 10, 0)), FakeVehicle(4, (10, 10, 0))]
    v1, v2, v3, _ = vehicles
    sh = _StampedShell(settings(TASKS, fleet=frozenset({1, 2, 3, 4}),
                                holds=HoldPolicy(manual_debounce_s=1.0),
                                propagation=PropagationConfig(staleness_timeout_s=1.5)),
                       vehicles)
    _first_upload(v2, lambda job: failed_upload(upload_refused(mavlink2.MAV_MISSION_NO_SPACE,
                                                               len(job.items))))
    _first_upload(v3, _read_back_failed)
    sh.sup.started(["udpin:127.0.0.1:14540"], sh.now)
    sh.collect()
    sh.telemetry()
    sh.settle()
    sh.run(6.0, 0.5)
    v1.armed, v1.custom_mode = True, PX4_STABILIZED  # a pilot takes over
    sh.run(6.0, 0.5)
    v1.custom_mode = PX4_AUTO_LOITER  # and gives it back
    sh.run(4.0, 0.5)
    sh.run(8.0, 0.5, 1, 2, 3)  # vehicle 4 is silent from here on
    return sh


def records(sh: _StampedShell) -> Iterator[tuple[float, topics.Topic, dict[str, Any]]]:
    """What the daemon's runner would write: (time, topic, message)."""
    for t, a in sh.stamped:
        if isinstance(a, act.Record):
            yield t, a.topic, dict(a.message)
        elif isinstance(a, act.LogLocation):
            yield t, topics.vehicle_location_topic(a.sysid, a.compid), topics.location_fix_message(
                timestamp_ns=WALL0_NS + int(t * 1e9), frame_id=f"vehicle_{a.sysid}",
                lat_deg=a.lat_deg, lon_deg=a.lon_deg, alt_m=a.alt_msl_m,
                cov_enu_m2=a.cov_enu_m2)


def write_log(path: Path, sh: _StampedShell) -> _StampedShell:
    """Write what the shell's supervisor asked to log to ``path``, as the daemon's writer
    would (each record at its time); returns the shell."""
    w = McapLogWriter(path, software_version="scenario")
    w.start(now_s=0.0)
    w.register_all(topics.STATIC_TOPICS)
    registered = {t.name for t in topics.STATIC_TOPICS}
    for t, topic, message in records(sh):
        if topic.name not in registered:
            w.register(topic)
            registered.add(topic.name)
        ns = WALL0_NS + int(t * 1e9)
        w.write(topic, message, log_time_ns=ns, publish_time_ns=ns, now_s=t)
    w.finish(sh.now)
    return sh


def write_operator_log(path: Path) -> _StampedShell:
    """Run the scenario and write its log to ``path``; returns the shell (its actions)."""
    return write_log(path, run_operator_scenario())


def section(page: str, decision_id: int) -> str:
    """A decision's section of a rendered report page."""
    m = re.search(rf"<section class='decision' id='decision-{decision_id}'>(.*?)</section>",
                  page, re.DOTALL)
    assert m, f"no decision {decision_id}"
    return m.group(1)


def text(fragment: str) -> str:
    """A page fragment's text, as a reader sees it (tags out, cells spaced)."""
    spaced = re.sub(r"</t[dh]>", " ", fragment)
    return re.sub(r"\s+", " ", re.sub(r"<[^>]+>", "", spaced)).replace("&#x27;", "'").strip()
