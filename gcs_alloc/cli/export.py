"""``gcs-alloc export LOG.mcap --format plan|geojson|kml``: what the daemon planned, as logged, in
files operators open (QGroundControl, GIS tools, Google Earth).

Exit status: 0 written; 2 the log cannot be read (missing, not MCAP, damaged), holds no decision
or none at ``--at``, a bad flag or config, or the files cannot be written: one line on stderr.
``gcs_alloc.cli.main`` wires :func:`add_parser` and :func:`run` in. The documents are made by
``gcs_alloc.export`` (no I/O); reading the log and writing the files is done here.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any, TextIO

from gcs_alloc.errors import GcsAllocError

if TYPE_CHECKING:
    from gcs_alloc.export import PlanSnapshot
    from gcs_alloc.mission.planner import MissionTemplate

EXIT_OK, EXIT_UNUSABLE = 0, 2
FORMATS = ("plan", "geojson", "kml")


def add_parser(subparsers: Any) -> None:
    """Add the ``export`` sub-command to ``gcs-alloc``'s sub-parsers."""
    p = subparsers.add_parser(
        "export",
        help="write the logged plan as QGroundControl .plan files, GeoJSON or KML",
        description="Write what the daemon planned, as its MCAP log holds it, at the end of the "
        "log or at --at: with --format plan one QGroundControl .plan per vehicle "
        "(veh<sysid>.plan) holding the mission the vehicle was last uploaded, its items as "
        "uploaded, and tasks.plan holding the tasks themselves, the fences and the rally points "
        "(what gcs-alloc reads back as a tasks_file); with geojson one FeatureCollection "
        "(plan.geojson) of the tasks, each vehicle's route and position, the fences and the "
        "rally points; with kml the same as a KML document (plan.kml), a folder per vehicle, "
        "one of unassigned tasks, one of fences and one of rally points. With --live instead of a log: the running daemon's plan, "
        "from the log it is writing (its status file names it).",
    )
    p.add_argument("log", metavar="LOG.mcap", nargs="?", default=None,
                   help="the log (or --live)")
    p.add_argument("--live", action="store_true",
                   help="the running daemon's plan now: read the log it is writing (named in "
                        "its status file, --file), every part of this run so far")
    p.add_argument("--file", type=Path, default=Path("logs/status.json"), metavar="FILE",
                   help="with --live: the daemon's status file ([daemon] status_file; default "
                        "%(default)s)")
    p.add_argument("--format", required=True, choices=FORMATS, help="what to write")
    p.add_argument("--out", metavar="DIR", default=None,
                   help="the directory to write into, made if missing (default: LOG-export "
                        "next to the log)")
    p.add_argument("--at", type=float, default=None, metavar="SECONDS",
                   help="the plan as it was this many seconds after the log's start (its "
                        "first message, as Foxglove's timeline counts; default: the end of the "
                        "log): the last decision and each vehicle's last accepted upload at or "
                        "before it")
    p.add_argument("--config", metavar="FILE", default=None,
                   help="the daemon config the log was written with: its [mission] template "
                        "and task hold times rebuild the item params of a log written before "
                        "they were logged (not needed otherwise)")
    p.set_defaults(run=run)


def _config(path: str | None) -> tuple[MissionTemplate | None, dict[str, float]]:
    """The ``[mission]`` template and configured hold times of ``path`` (None: neither)."""
    if path is None:
        return None, {}
    from gcs_alloc.daemon.config import load_config

    settings = load_config(path).settings
    return settings.template, {t.id: t.service_s for t in settings.tasks
                               if t.service_s is not None}


def _tasks_plan(snapshot: PlanSnapshot) -> tuple[str, str, str] | None:
    """``tasks.plan``: the tasks (done ones too: the task set as the daemon had it), the
    fences and the rally points, as a ``.plan`` that ``tasks_file`` reads back (None: the log
    lacks the home or a task's altitude)."""
    from gcs_alloc.daemon.settings import GeoTask
    from gcs_alloc.export.qgc import tasks_plan_document

    if snapshot.origin is None or any(t.alt_rel_m is None for t in snapshot.tasks):
        return None
    tasks = [GeoTask(id=t.id, name=t.name, lat_deg=t.lat_deg, lon_deg=t.lon_deg,
                     alt_rel_m=float(t.alt_rel_m or 0.0), service_s=t.service_s)
             for t in snapshot.tasks]
    doc = tasks_plan_document(tasks, home=snapshot.origin, fences=snapshot.fences,
                              rally=snapshot.rally)
    done = sum(t.done for t in snapshot.tasks)
    what = (f"{len(tasks)} tasks ({done} done), {len(snapshot.fences)} fences, "
            f"{len(snapshot.rally)} rally points: the task set, readable as a tasks_file")
    return "tasks.plan", json.dumps(doc, indent=4, sort_keys=True, allow_nan=False) + "\n", what


def _documents(snapshot: PlanSnapshot, fmt: str) -> list[tuple[str, str, str]]:
    """(file name, text, what it holds) of each file to write."""
    if fmt == "plan":
        from gcs_alloc.export.qgc import plan_document

        out = []
        for v in snapshot.vehicles:
            if v.mission is None:
                continue
            doc = plan_document(v, home_alt_amsl_m=snapshot.home_alt_amsl_m)
            m = v.mission
            route = " > ".join(m.route) or "no task"
            what = (f"vehicle {v.sysid}: {len(doc['mission']['items'])} items ({route}), "
                    f"uploaded at {m.t_s:.1f} s, params {m.params.value}")
            # Keys sorted, four spaces: as QGC writes its .plan files (a Qt JSON object).
            text = json.dumps(doc, indent=4, sort_keys=True, allow_nan=False) + "\n"
            out.append((f"veh{v.sysid}.plan", text, what))
        if out and (tasks := _tasks_plan(snapshot)) is not None:
            out.append(tasks)
        return out
    if fmt == "geojson":
        from gcs_alloc.export.geojson_doc import geojson_document

        doc = geojson_document(snapshot)
        what = f"{len(snapshot.tasks)} tasks, {sum(bool(v.route) for v in snapshot.vehicles)} routes"
        return [("plan.geojson", json.dumps(doc, indent=2, allow_nan=False) + "\n", what)]
    from gcs_alloc.export.kml_doc import kml_document

    what = f"{len(snapshot.vehicles)} vehicle folders, {len(snapshot.tasks)} tasks"
    return [("plan.kml", kml_document(snapshot), what)]


#: A status file older than this (s) is from a daemon that may have stopped: said, not refused.
STALE_STATUS_S = 30.0


def _live_log(status_path: Path) -> tuple[Path, list[Path], list[str]]:
    """The log the running daemon is writing (from its status file), every part of its run so
    far in order (``<run>.mcap``, ``<run>-part002.mcap``, ... up to it; parts retention removed
    are missing), and notes."""
    import re
    import time

    try:
        status = json.loads(status_path.read_text())
    except FileNotFoundError:
        raise GcsAllocError(f"--live: {status_path}: no status file (is the daemon running "
                            "with [daemon] status_file set? --file names it)") from None
    except (OSError, ValueError) as exc:
        raise GcsAllocError(f"--live: {status_path}: unreadable ({exc})") from None
    current = status.get("log_file") if isinstance(status, dict) else None
    if not isinstance(current, str) or not current:
        raise GcsAllocError(f"--live: {status_path} names no log file (the daemon has not "
                            "opened its log yet)")
    log_path = Path(current)
    if not log_path.is_absolute() and not log_path.exists():  # relative to the daemon's cwd
        log_path = status_path.parent / log_path
    match = re.fullmatch(r"(.+?)(?:-part(\d+))?", log_path.stem)
    assert match is not None
    run_stem, current_no = match.group(1), int(match.group(2) or 1)
    parts = []
    for path in log_path.parent.glob(f"{run_stem}*.mcap"):
        m = re.fullmatch(re.escape(run_stem) + r"(?:-part(\d+))?", path.stem)
        if m is not None and int(m.group(1) or 1) <= current_no:
            parts.append((int(m.group(1) or 1), path))
    if not any(p == log_path for _, p in parts):
        raise GcsAllocError(f"--live: {log_path} (named in {status_path}) does not exist")
    notes = []
    updated = status.get("updated_unix_s")
    if isinstance(updated, int | float) and time.time() - updated > STALE_STATUS_S:
        notes.append(f"{status_path} was last written {time.time() - updated:.0f} s ago: the "
                     "daemon may have stopped; this is its log as it stands")
    if len(parts) < current_no:
        notes.append(f"{current_no - len(parts)} earlier part(s) of the run are gone (log "
                     "retention?): exported from the parts there are")
    return log_path, [p for _, p in sorted(parts)], notes


def run(args: argparse.Namespace, out: TextIO | None = None, err: TextIO | None = None) -> int:
    """Run ``gcs-alloc export`` with parsed ``args``; returns the exit status."""
    out = sys.stdout if out is None else out
    err = sys.stderr if err is None else err
    if args.at is not None and not math.isfinite(args.at):
        err.write("gcs-alloc export: --at must be a finite number of seconds\n")
        return EXIT_UNUSABLE
    from gcs_alloc.export import snapshot_at
    from gcs_alloc.mcaplog.reader import EndState, read_stream

    if (args.log is None) == (not args.live):
        err.write("gcs-alloc export: give a LOG.mcap or --live (the running daemon's), "
                  "one of them\n")
        return EXIT_UNUSABLE
    try:
        template, holds = _config(args.config)
        if args.live:
            log_path, parts, live_notes = _live_log(args.file)
            messages = []
            for part in parts:
                part_messages, summary = read_stream(part)
                messages.extend(part_messages)
        else:
            log_path, live_notes = Path(args.log), []
            messages, summary = read_stream(args.log)
        snapshot = snapshot_at(messages, at_s=args.at, template=template, hold_s=holds)
        documents = _documents(snapshot, args.format)
    except GcsAllocError as exc:
        err.write(f"gcs-alloc export: {exc}\n")
        return EXIT_UNUSABLE
    if not documents:
        notes = "; ".join(f"vehicle {v.sysid}: {v.mission_note}" for v in snapshot.vehicles)
        err.write(f"gcs-alloc export: no vehicle had accepted a mission by "
                  f"{snapshot.at_s:.1f} s, no .plan to write ({notes or 'no vehicle'})\n")
        return EXIT_UNUSABLE
    target = Path(args.out) if args.out else log_path.with_name(log_path.stem + "-export")
    try:
        target.mkdir(parents=True, exist_ok=True)
        for name, text, _ in documents:
            (target / name).write_text(text, encoding="utf-8")
    except OSError as exc:
        err.write(f"gcs-alloc export: cannot write into {target}: {exc.strerror or exc}\n")
        return EXIT_UNUSABLE
    out.write(f"the plan at {snapshot.at_s:.1f} s (decision {snapshot.decision_id} at "
              f"{snapshot.decision_t_s:.1f} s)\n")
    for name, _, what in documents:
        out.write(f"{target / name}: {what}\n")
    if args.format == "plan":
        for v in snapshot.vehicles:
            if v.mission is None:
                out.write(f"vehicle {v.sysid}: no .plan ({v.mission_note})\n")
            elif v.mission_note is not None:
                out.write(f"vehicle {v.sysid}: {v.mission_note}\n")
    for note in (*live_notes, *snapshot.notes):
        err.write(f"gcs-alloc export: note: {note}\n")
    if summary.end is EndState.TRUNCATED and not args.live:
        err.write(f"gcs-alloc export: {args.log} was cut short (the writer did not finish it); "
                  "exported what it holds\n")
    return EXIT_OK
