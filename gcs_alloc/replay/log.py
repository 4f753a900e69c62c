"""Replay a whole MCAP log: read its inputs and decisions, pair them, re-derive each.

What this is for: :func:`replay_log` is what ``gcs-alloc replay`` runs. It reads the log front to
back with the crash-tolerant stream reader (a finished log and one cut short by a SIGKILL read
alike; the report says which), refuses a log of a ``log_schema_version`` it does not read
(``READABLE_LOG_SCHEMA_VERSIONS``) before replaying anything, pairs every ``/alloc/input`` with its
``/alloc/decision`` by ``decision_id``, keeps the decisions inside the ``start_s``/``end_s`` window
(seconds since the log's first decision), and hands each pair to
:func:`gcs_alloc.replay.compare.replay_decision` (or, with ``from_telemetry``, to
:class:`gcs_alloc.replay.pipeline.TelemetryReplayer`) as soon as both records are read: a log of
days is replayed in constant memory.

Pairs with a side missing: an input whose decision is not in the log is ``CUT`` when it is the
last thing before the end of a truncated log (the daemon was killed between the two), and
``UNREPLAYABLE`` otherwise; a decision without its input is always ``UNREPLAYABLE``.

What it must not do: print, exit, or write anything (the CLI renders the report).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import IO, Any, Final

from gcs_alloc.alloc.policies import ONE_AT_A_TIME
from gcs_alloc.errors import GcsAllocError
from gcs_alloc.mcaplog.errors import LogReadError
from gcs_alloc.mcaplog.reader import EndState, LoggedMessage, ReadSummary, StreamLogReader
from gcs_alloc.mcaplog.records import (
    AllocationInput,
    LoggedDecision,
    PipelineSettings,
    RecordError,
    read_allocation_input,
    read_decision_record,
)
from gcs_alloc.mcaplog.topics import (
    ALLOCATION_INPUT,
    DAEMON_EVENTS,
    DECISION,
    LOG_METADATA_NAME,
    RAW_TELEMETRY,
    READABLE_LOG_SCHEMA_VERSIONS,
    ROUTES,
)
from gcs_alloc.replay.compare import (
    DEFAULT_TOLERANCE,
    DecisionReplay,
    Difference,
    Status,
    WhatIf,
    replay_decision,
)

__all__ = ["LogVersionError", "ReplayReport", "replay_log"]

#: Called now and then with (bytes read, bytes in the file).
Progress = Callable[[int, int], None]

_TOPICS: Final = (ALLOCATION_INPUT.name, DECISION.name)


class LogVersionError(LogReadError):
    """The log was written with a ``log_schema_version`` this version does not read."""

    def __init__(self, path: str, found: int | None, software_version: str | None) -> None:
        self.found = found
        self.software_version = software_version
        if found is None:
            message = ("no log_schema_version in its gcs_alloc metadata: not a gcs-alloc log, "
                       "or cut short before its metadata")
        else:
            by = "" if software_version is None else f" by gcs-alloc {software_version}"
            readable = " and ".join(str(v) for v in sorted(READABLE_LOG_SCHEMA_VERSIONS))
            message = (f"written{by} with log schema version {found}; this gcs-alloc reads "
                       f"versions {readable} only (replay it with the version that wrote it)")
        super().__init__(path, message)


@dataclass(frozen=True, slots=True, kw_only=True)
class ReplayReport:
    """What :func:`replay_log` found. ``decisions`` are in decision-id order."""

    path: str
    log_schema_version: int | None
    software_version: str | None
    end: EndState
    good_bytes: int
    read_error: str | None
    tolerance: float
    policy: str | None
    start_s: float | None
    end_s: float | None
    decisions: tuple[DecisionReplay, ...]
    outside_window: int
    from_telemetry: bool = False
    pipeline_source: str | None = None
    raw_packets: int = 0

    @property
    def truncated(self) -> bool:
        return self.end is EndState.TRUNCATED

    def count(self, status: Status) -> int:
        return sum(1 for d in self.decisions if d.status is status)

    @property
    def failures(self) -> int:
        """Decisions that differ or cannot be replayed (CUT is not a failure)."""
        return self.count(Status.DIFFERENT) + self.count(Status.UNREPLAYABLE)

    @property
    def exit_code(self) -> int:
        """0 when every decision agrees, 1 when any differs or cannot be replayed."""
        return 1 if self.failures else 0

    def what_if_totals(self) -> dict[str, Any] | None:
        """Totals over the decisions re-decided under ``policy`` (``None`` without one)."""
        if self.policy is None:
            return None
        ws = [d.what_if for d in self.decisions if d.what_if is not None]
        logged = sum(w.logged_cost for w in ws)
        other = sum(w.what_if_cost for w in ws)
        return {
            "policy": self.policy,
            "decisions": len(ws),
            "decisions_parting": sum(1 for w in ws if w.parts),
            "logged_cost": logged,
            "what_if_cost": other,
            "delta": other - logged,
            "delta_pct": None if logged == 0 else 100.0 * (other - logged) / logged,
        }

    def to_json(self) -> dict[str, Any]:
        return {
            "log": self.path,
            "log_schema_version": self.log_schema_version,
            "software_version": self.software_version,
            "end": self.end.value,
            "truncated": self.truncated,
            "good_bytes": self.good_bytes,
            "read_error": self.read_error,
            "tolerance": self.tolerance,
            "window": {"start_s": self.start_s, "end_s": self.end_s,
                       "outside": self.outside_window},
            "decisions": len(self.decisions),
            "identical": self.count(Status.IDENTICAL),
            "differing": self.count(Status.DIFFERENT),
            "unreplayable": self.count(Status.UNREPLAYABLE),
            "cut": self.count(Status.CUT),
            "what_if": self.what_if_totals(),
            "from_telemetry": None if not self.from_telemetry else {
                "pipeline_settings": self.pipeline_source, "raw_packets": self.raw_packets},
            "results": [d.to_json() for d in self.decisions],
            "exit_code": self.exit_code,
        }


@dataclass(slots=True)
class _Pair:
    index: int  # file order of the first record of the pair
    inp: AllocationInput | None = None
    dec: LoggedDecision | None = None
    error: str | None = None
    now_s: float | None = None
    seen: set[str] = field(default_factory=set)
    routes: Any = None  # its /alloc/routes record (a route decision), as logged


def _decision_id(data: Any) -> int | None:
    raw = data.get("decision_id") if isinstance(data, dict) else None
    return raw if isinstance(raw, int) and not isinstance(raw, bool) else None


def _add_record(pair: _Pair, m: LoggedMessage, did: int) -> None:
    pair.seen.add(m.topic)
    if m.topic == ROUTES.name:
        pair.routes = m.data
        return
    try:
        if m.topic == ALLOCATION_INPUT.name:
            if pair.inp is not None:
                raise RecordError(m.topic, did, "duplicate decision_id")
            pair.inp = read_allocation_input(m.data)
            pair.now_s = pair.inp.now_s
        else:
            if pair.dec is not None:
                raise RecordError(m.topic, did, "duplicate decision_id")
            pair.dec = read_decision_record(m.data)
            pair.now_s = pair.dec.now_s if pair.now_s is None else pair.now_s
    except RecordError as exc:
        pair.error = str(exc) if pair.error is None else pair.error
        raw_now = m.data.get("decision_monotonic_s") if isinstance(m.data, dict) else None
        if pair.now_s is None and isinstance(raw_now, int | float):
            pair.now_s = float(raw_now)


class _Replayer:
    """Streams the log: a pair is replayed as soon as both of its records are read, so memory
    holds only the pairs still open (and, with ``from_telemetry``, the packets not yet due)."""

    def __init__(self, *, policy: str | None, start_s: float | None, end_s: float | None,
                 tolerance: float, from_telemetry: bool, pipeline: PipelineSettings | None,
                 name: str) -> None:
        self.policy, self.start_s, self.end_s = policy, start_s, end_s
        self.tolerance = tolerance
        self.from_telemetry = from_telemetry
        self.name = name
        self.pipeline = pipeline
        self.pipeline_source: str | None = None if not from_telemetry else (
            "given" if pipeline is not None else None)
        self.telemetry: Any = None
        self.open: dict[int, _Pair] = {}
        self.done: set[int] = set()
        self.results: list[DecisionReplay] = []
        self.outside = 0
        self.t0: float | None = None
        self.index = 0

    def _telemetry(self) -> Any:
        if self.telemetry is None:
            from gcs_alloc.replay import pipeline as pl  # the daemon's pipeline: only when asked

            if self.pipeline is None:
                self.pipeline, self.pipeline_source = pl.DEFAULT_PIPELINE, "defaults"
            self.telemetry = pl.TelemetryReplayer(self.pipeline)
        return self.telemetry

    def feed(self, m: LoggedMessage) -> None:
        self.index += 1
        if m.topic == RAW_TELEMETRY.name:
            from gcs_alloc.replay.pipeline import raw_packet

            packet = raw_packet(m.data)
            if packet is not None:
                self._telemetry().add(packet)
            return
        if m.topic == DAEMON_EVENTS.name:
            if self.pipeline is None and self.telemetry is None:
                from gcs_alloc.replay.pipeline import pipeline_from_events

                try:
                    found = pipeline_from_events([m.data])
                except RecordError as exc:
                    raise LogReadError(self.name, str(exc)) from exc
                if found is not None:
                    self.pipeline, self.pipeline_source = found, "logged"
            return
        did = _decision_id(m.data)
        if did is None:
            self.results.append(DecisionReplay(
                decision_id=None, now_s=None, t_s=None, trigger=None,
                status=Status.UNREPLAYABLE,
                differences=(Difference(field="decision_id", logged=None, replayed=None,
                                        detail=f"{m.topic} record #{self.index} has no "
                                        "decision_id"),)))
            return
        if did in self.done:
            self.results.append(DecisionReplay(
                decision_id=did, now_s=None, t_s=None, trigger=None, status=Status.UNREPLAYABLE,
                differences=(Difference(field="decision_id", logged=did, replayed=None,
                                        detail=f"{m.topic}: duplicate decision_id"),)))
            return
        pair = self.open.setdefault(did, _Pair(index=self.index))
        _add_record(pair, m, did)
        if self.t0 is None and pair.now_s is not None:
            self.t0 = pair.now_s
        if pair.seen >= set(_TOPICS):
            del self.open[did]
            self.done.add(did)
            self._finish(did, pair, None)

    def _finish(self, did: int, pair: _Pair, summary: ReadSummary | None,
                last_index: int = -1) -> None:
        t0 = 0.0 if self.t0 is None else self.t0
        t = None if pair.now_s is None else pair.now_s - t0
        if t is not None and ((self.start_s is not None and t < self.start_s)
                              or (self.end_s is not None and t > self.end_s)):
            self.outside += 1
            return
        if (self.from_telemetry and pair.inp is not None and pair.dec is not None
                and pair.error is None):
            self.results.append(self._telemetry().replay(pair.inp, pair.dec,
                                                         tolerance=self.tolerance, t_s=t))
        else:
            self.results.append(_replay_pair(did, pair, t, summary, last_index, self.tolerance,
                                             self.policy))

    def close(self, summary: ReadSummary) -> None:
        """The pairs left open at the end of the log: cut off, or broken."""
        last_index = max((p.index for p in self.open.values()), default=-1)
        for did in sorted(self.open):
            self._finish(did, self.open[did], summary, last_index)
        self.open.clear()
        self.results.sort(key=lambda r: (r.decision_id is None, r.decision_id or 0))


def replay_log(
    source: Path | str | IO[bytes],
    *,
    policy: str | None = None,
    start_s: float | None = None,
    end_s: float | None = None,
    tolerance: float = DEFAULT_TOLERANCE,
    progress: Progress | None = None,
    from_telemetry: bool = False,
    pipeline: PipelineSettings | None = None,
) -> ReplayReport:
    """Replay every decision of a log (see the module docstring).

    Parameters
    ----------
    source
        The log: a path or a binary stream at its start.
    policy
        What-if: also re-decide each decision under this policy and cost both plans.
    start_s, end_s
        Only the decisions this many seconds after the log's first decision (inclusive).
    tolerance
        See :mod:`gcs_alloc.replay.compare`.
    progress
        Called now and then with (bytes read, size of the file); not for streams.
    from_telemetry
        Re-derive each input from ``/telemetry/raw`` instead of taking it from the log (see
        :mod:`gcs_alloc.replay.pipeline`); ``policy`` is ignored then.
    pipeline
        The pipeline's settings for ``from_telemetry`` (default: the log's, else the defaults).

    Raises
    ------
    LogReadError
        The file cannot be read (missing, not MCAP, damaged before its end).
    LogVersionError
        It was written with another ``log_schema_version``.
    """
    name = str(source) if isinstance(source, Path | str) else "<stream>"
    size = None
    if isinstance(source, Path | str) and progress is not None:
        try:
            size = os.path.getsize(source)
        except OSError:
            size = None  # the reader reports the real problem
    topics = _TOPICS + (ROUTES.name,) + (
        (RAW_TELEMETRY.name, DAEMON_EVENTS.name) if from_telemetry else ())
    reader = StreamLogReader(source, topics=topics)
    rp = _Replayer(policy=policy, start_s=start_s, end_s=end_s, tolerance=tolerance,
                   from_telemetry=from_telemetry, pipeline=pipeline, name=name)
    checked = False
    for n, m in enumerate(reader):
        if not checked:
            # Our metadata record precedes every chunk: refuse before replaying anything.
            if reader.log_schema_version not in READABLE_LOG_SCHEMA_VERSIONS:
                raise LogVersionError(name, reader.log_schema_version,
                                      reader.metadata.get(LOG_METADATA_NAME, {})
                                      .get("software_version"))
            checked = True
        rp.feed(m)
        if progress is not None and size and n % 200 == 0:
            progress(reader.bytes_read, size)
    summary = reader.summary
    if summary.log_schema_version not in READABLE_LOG_SCHEMA_VERSIONS:
        raise LogVersionError(name, summary.log_schema_version, summary.software_version)
    rp.close(summary)
    if progress is not None and size:
        progress(size, size)
    return ReplayReport(
        path=name,
        log_schema_version=summary.log_schema_version,
        software_version=summary.software_version,
        end=summary.end,
        good_bytes=summary.good_bytes,
        read_error=summary.error,
        tolerance=tolerance,
        policy=policy,
        start_s=start_s,
        end_s=end_s,
        decisions=tuple(rp.results),
        outside_window=rp.outside,
        from_telemetry=from_telemetry,
        pipeline_source=rp.pipeline_source or ("defaults" if from_telemetry else None),
        raw_packets=0 if rp.telemetry is None else rp.telemetry.packets,
    )


def _replay_pair(did: int, pair: _Pair, t: float | None, summary: ReadSummary | None,
                 last_index: int, tolerance: float, policy: str | None) -> DecisionReplay:
    trigger = None if pair.inp is None else pair.inp.trigger
    base: dict[str, Any] = {"decision_id": did, "now_s": pair.now_s, "t_s": t,
                            "trigger": trigger}
    if pair.error is not None:
        return DecisionReplay(**base, status=Status.UNREPLAYABLE, differences=(
            Difference(field="record", logged=None, replayed=None, detail=pair.error),))
    if pair.inp is None:
        return DecisionReplay(**base, status=Status.UNREPLAYABLE, differences=(
            Difference(field="/alloc/input", logged=None, replayed=None,
                       detail="a decision without its allocation input"),))
    if pair.dec is None:
        if (summary is not None and summary.end is EndState.TRUNCATED
                and pair.index == last_index):
            return DecisionReplay(**base, status=Status.CUT,
                                  notes=("the log was cut short before this decision",))
        return DecisionReplay(**base, status=Status.UNREPLAYABLE, differences=(
            Difference(field="/alloc/decision", logged=None, replayed=None,
                       detail="an allocation input without its decision"),))
    out = replay_decision(pair.inp, pair.dec, tolerance=tolerance, t_s=t,
                          what_if_policy=None if policy == ONE_AT_A_TIME else policy)
    return out if pair.routes is None else _with_routes(out, pair.routes, tolerance,
                                                        policy == ONE_AT_A_TIME)


def _with_routes(out: DecisionReplay, data: Any, tolerance: float,
                 one_at_a_time: bool) -> DecisionReplay:
    """``out`` (the decision's replay: a route decision solves no single-task problem) with the
    replay of its ``/alloc/routes`` record (and its what-if, one task at a time)."""
    from gcs_alloc.supervisor import route_log  # only for route logs

    try:
        found = route_log.replay_route_record(data, tolerance)
        costs = route_log.one_at_a_time(data) if one_at_a_time else None
    except GcsAllocError as exc:
        diff = Difference(field=ROUTES.name, logged="a route decision", replayed=None,
                          detail=f"cannot be replayed: {exc}")
        return replace(out, status=Status.UNREPLAYABLE, differences=(*out.differences, diff))
    diffs = tuple(Difference(field=f"routes.{name}", logged=logged, replayed=replayed,
                             detail="the route decision re-derived differs")
                  for name, logged, replayed in found)
    notes = tuple(n for n in out.notes if n != "nothing to solve") + (
        "route decision re-derived",)
    status = Status.DIFFERENT if diffs or out.status is Status.DIFFERENT else out.status
    wi = out.what_if if costs is None else WhatIf(
        decision_id=int(data.get("decision_id", -1)), logged_policy="routes",
        policy=route_log.ONE_AT_A_TIME, logged_cost=costs[0], what_if_cost=costs[1], parts=())
    return replace(out, status=status, differences=(*out.differences, *diffs), notes=notes,
                   what_if=wi,
                   assignment={k: (None if not r else r[0]) for k, r in
                               dict(data.get("routes", {})).items()} or dict(out.assignment))
