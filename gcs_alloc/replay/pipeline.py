"""Re-run the daemon's ingest pipeline from the raw telemetry of a log (``--from-telemetry``).

What this is for: the packets in ``/telemetry/raw`` are fed, in the order and at the monotonic
times they arrived, through the same steps the daemon runs — pymavlink's generated codec, the
:class:`~gcs_alloc.telemetry.registry.VehicleRegistry` (decoding, covariance source, frame
conversion), :func:`~gcs_alloc.telemetry.propagate.propagate` to each logged decision time, the
eligibility rules — and the vehicles this gives are compared with the logged allocation input
(which vehicles were eligible, each mean, covariance and covariance source); then the decision is
re-made from the *re-derived* vehicles and compared with the logged one. A difference here and
none in plain replay points at ingest, not at the allocation.

:func:`eligible_vehicles` is the supervisor's own eligibility rule
(``gcs_alloc.supervisor.eligibility``, without the startup read and the holds, which the log does
not carry), so replay's tests guard the daemon's code.

The pipeline's settings (registry, propagation, fleet, horizontal) come from the caller, else
from the ``pipeline`` details of the daemon's ``start`` event in the log, else the defaults
(said in the report's notes).

What it must not do: open sockets or read clocks; it never changes the log.
"""

from __future__ import annotations

import base64
import binascii
from collections import deque
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs_alloc.alloc.costs import make_cost
from gcs_alloc.alloc.policies import solve
from gcs_alloc.alloc.problem import Problem, Task, Vehicle
from gcs_alloc.errors import GcsAllocError
from gcs_alloc.mcaplog.messages import DaemonEventRecord
from gcs_alloc.mcaplog.records import (
    PIPELINE_DETAILS_KEY,
    AllocationInput,
    LoggedDecision,
    PipelineSettings,
    read_pipeline_details,
)
from gcs_alloc.mcaplog.topics import DAEMON_EVENTS
from gcs_alloc.replay.compare import (
    DecisionReplay,
    Difference,
    Status,
    compare_core,
    deviation,
)
from gcs_alloc.supervisor.eligibility import eligible_inputs
from gcs_alloc.supervisor.engine import VehicleInput
from gcs_alloc.telemetry.propagate import PropagationConfig
from gcs_alloc.telemetry.registry import VehicleRegistry
from gcs_alloc.telemetry.state import RegistryConfig

__all__ = ["DEFAULT_PIPELINE", "RawPacket", "TelemetryReplayer", "eligible_vehicles",
           "pipeline_from_events", "raw_packet"]

DEFAULT_PIPELINE = PipelineSettings(registry=RegistryConfig(), propagation=PropagationConfig(),
                                    fleet=None, horizontal=True, speeds_m_s={})
"""Used when neither the caller nor the log says (the daemon's defaults)."""


@dataclass(frozen=True, slots=True)
class RawPacket:
    """One ``/telemetry/raw`` record: arrival time (monotonic s) and the packet's bytes."""

    arrival_s: float
    data: bytes


def eligible_vehicles(registry: VehicleRegistry, now_s: float, settings: PipelineSettings
                      ) -> list[VehicleInput]:
    """The vehicles the daemon would hand the engine at ``now_s``: the supervisor's own rule
    (``gcs_alloc.supervisor.eligibility``), without its startup read and holds, which the log
    does not carry."""
    return eligible_inputs(registry, now_s, fleet=settings.fleet,
                           propagation=settings.propagation, speeds_m_s=settings.speeds_m_s)


def pipeline_from_events(events: list[Any]) -> PipelineSettings | None:
    """The pipeline settings of the first ``start`` event that carries them, if any.

    Raises
    ------
    RecordError
        That ``start`` event breaks its schema, or its pipeline settings are malformed.
    """
    for data in events:
        if isinstance(data, dict) and data.get("kind") == "start":
            event = DaemonEventRecord.from_json(data, topic=DAEMON_EVENTS.name)
            if event.details is not None and PIPELINE_DETAILS_KEY in event.details:
                return read_pipeline_details(event.details[PIPELINE_DETAILS_KEY])
    return None


def raw_packet(data: Any) -> RawPacket | None:
    """A :class:`RawPacket` from a ``/telemetry/raw`` message (``None`` if malformed).

    Not checked against the schema: jsonschema takes ~55 us per packet, three times pymavlink's
    parse of it, for the two fields replay uses (each checked here).
    """
    if not isinstance(data, dict):
        return None
    try:
        return RawPacket(arrival_s=float(data["arrival_monotonic_s"]),
                         data=base64.b64decode(str(data["data_b64"]), validate=True))
    except (KeyError, TypeError, ValueError, binascii.Error):
        return None


class TelemetryReplayer:
    """Feeds raw packets to a fresh registry up to each decision time, then compares.

    :meth:`add` packets in log order and call :meth:`replay` for the decisions in increasing
    time; packets are consumed (and forgotten) as time advances.
    """

    def __init__(self, settings: PipelineSettings, packets: Iterable[RawPacket] = ()) -> None:
        self._pending: deque[RawPacket] = deque(packets)
        self._settings = settings
        self._registry = VehicleRegistry(settings.registry)
        self.packets = len(self._pending)
        self.undecodable = 0

    @property
    def settings(self) -> PipelineSettings:
        return self._settings

    def add(self, packet: RawPacket) -> None:
        """Queue a packet (in the order the log holds them: the order the daemon ingested)."""
        self._pending.append(packet)
        self.packets += 1

    def advance(self, now_s: float) -> None:
        """Ingest every queued packet that arrived at or before ``now_s``."""
        while self._pending and self._pending[0].arrival_s <= now_s:
            pkt = self._pending.popleft()
            parser = mavlink2.MAVLink(file=None)  # a fresh parser per packet, as the links do
            parser.robust_parsing = True
            try:
                msgs = parser.parse_buffer(pkt.data) or []
            except (mavlink2.MAVError, ValueError, IndexError, TypeError):
                self.undecodable += 1
                continue
            for msg in msgs:
                if msg.get_type() == "BAD_DATA":
                    self.undecodable += 1
                    continue
                sysid = msg.get_srcSystem()
                if self._settings.fleet is not None and sysid not in self._settings.fleet:
                    continue
                try:
                    self._registry.ingest(msg, pkt.arrival_s)
                except GcsAllocError:
                    self.undecodable += 1

    def replay(self, inp: AllocationInput, logged: LoggedDecision, *, tolerance: float,
               t_s: float | None) -> DecisionReplay:
        """Re-derive ``inp``'s vehicles from telemetry, compare them, re-decide, compare."""
        self.advance(inp.now_s)
        if inp.frame is not None:
            self._registry.set_frame(inp.frame)
        diffs: list[Difference] = []
        notes: list[str] = []
        base: dict[str, Any] = {"decision_id": inp.decision_id, "now_s": inp.now_s, "t_s": t_s,
                                "trigger": inp.trigger, "assignment": dict(logged.plan)}
        try:
            fleet = eligible_vehicles(self._registry, inp.now_s, self._settings)
        except GcsAllocError as exc:
            diffs.append(Difference(field="input", logged=None, replayed=None,
                                    detail=f"the pipeline fails on the logged telemetry: {exc}"))
            return DecisionReplay(**base, status=Status.DIFFERENT, differences=tuple(diffs),
                                  max_deviation=float("inf"))
        by_id = {str(v.sysid): v for v in fleet}
        if inp.fleet:
            logged_fleet, got = sorted(inp.fleet), sorted(by_id)
            if logged_fleet != got:
                diffs.append(Difference(field="input.fleet", logged=logged_fleet, replayed=got,
                                        detail="the vehicles eligible at this decision"))
        worst = 0.0
        problem = inp.problem
        if problem is None:
            status = Status.DIFFERENT if diffs else Status.IDENTICAL
            return DecisionReplay(**base, status=status, differences=tuple(diffs),
                                  notes=("nothing to solve",))
        d = problem.dim
        for i, vid in enumerate(problem.vehicle_ids):
            v = by_id.get(vid)
            if v is None:
                diffs.append(Difference(field=f"input.vehicles[{vid!r}]", logged="eligible",
                                        replayed="not eligible"))
                worst = float("inf")
                continue
            worst = max(worst, _compare_array(
                f"input.vehicles[{vid!r}].position_m", problem.vehicle_mean_m[i],
                v.mean_enu_m[:d], tolerance, diffs))
            worst = max(worst, _compare_array(
                f"input.vehicles[{vid!r}].covariance_m2", problem.vehicle_cov_m2[i],
                v.cov_enu_m2[:d, :d], tolerance, diffs))
            source = inp.vehicle_meta.get(vid, {}).get("cov_source")
            if source is not None and source != v.covariance_source:
                diffs.append(Difference(field=f"input.vehicles[{vid!r}].cov_source",
                                        logged=source, replayed=v.covariance_source))
        if logged.decision is not None and all(vid in by_id for vid in problem.vehicle_ids):
            worst = max(worst, self._redecide(inp, logged, by_id, tolerance, diffs, notes))
        elif logged.decision is not None:
            notes.append("not re-decided: a logged vehicle is missing from the re-derived fleet")
        return DecisionReplay(**base, status=Status.DIFFERENT if diffs else Status.IDENTICAL,
                              differences=tuple(diffs), max_deviation=worst, notes=tuple(notes))

    def _redecide(self, inp: AllocationInput, logged: LoggedDecision,
                  by_id: Mapping[str, VehicleInput], tolerance: float,
                  diffs: list[Difference], notes: list[str]) -> float:
        problem = inp.problem
        assert problem is not None and logged.decision is not None
        d = problem.dim
        try:
            # A fixed-wing's radius is the daemon's (its type and [cost]), from the log; its
            # heading is re-derived from the telemetry like its position.
            radii = problem.turn_radius_m
            rebuilt = Problem.build(
                [Vehicle(id=vid, position_m=by_id[vid].mean_enu_m[:d],
                         covariance_m2=by_id[vid].cov_enu_m2[:d, :d],
                         speed_m_s=by_id[vid].speed_m_s, heading_rad=by_id[vid].heading_rad,
                         turn_radius_m=0.0 if radii is None else float(radii[i]))
                 for i, vid in enumerate(problem.vehicle_ids)],
                [Task(id=tid, position_m=problem.task_mean_m[j],
                      covariance_m2=problem.task_cov_m2[j] if problem.task_uncertain[j] else None)
                 for j, tid in enumerate(problem.task_ids)],
                [(problem.vehicle_ids[int(i)], problem.task_ids[int(j)])
                 for i, j in zip(*np.nonzero(problem.forbidden))],
            )
            cost = make_cost(inp.cost_name, rebuilt, inp.default_speed_m_s)
            decision = solve(rebuilt, inp.policy, cost=cost, config=inp.policy_config)
        except GcsAllocError as exc:
            diffs.append(Difference(field="solve", logged="a decision", replayed=None,
                                    detail=f"the core refuses the re-derived input: {exc}"))
            return float("inf")
        return compare_core(logged.decision, decision, tolerance, diffs, notes)


def _compare_array(name: str, logged: Any, replayed: Any, tolerance: float,
                   diffs: list[Difference]) -> float:
    a = np.asarray(logged, dtype=np.float64).ravel()
    b = np.asarray(replayed, dtype=np.float64).ravel()
    if a.shape != b.shape:
        diffs.append(Difference(field=name, logged=list(a), replayed=list(b),
                                detail="dimensions differ"))
        return float("inf")
    devs = [deviation(float(x), float(y)) for x, y in zip(a, b)]
    worst = max(devs, default=0.0)
    if worst > tolerance:
        k = int(np.argmax(devs))
        diffs.append(Difference(field=f"{name}[{k}]", logged=float(a[k]), replayed=float(b[k]),
                                detail=f"deviation {worst:.3g} > tolerance {tolerance:g}"))
    return worst

