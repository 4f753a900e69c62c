"""``gcs-alloc tasks list|add|remove|set-priority|import``: change the running daemon's tasks.

Each command is one JSON request (:mod:`gcs_alloc.daemon.task_requests`) dropped in the daemon's
request box (:func:`gcs_alloc.cli.run.ask_daemon`); the daemon answers in its status file and
this prints the answer. Exit status: 0 done, 1
refused (the line says why) or no answer, 2 no daemon or a mistake on the command line.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path
from typing import Any, TextIO

from gcs_alloc.cli.run import ask_daemon

__all__ = ["add_parser", "run_tasks"]


def add_parser(subparsers: Any) -> None:
    """Add the ``tasks`` sub-command to ``gcs-alloc``'s sub-parsers."""
    p = subparsers.add_parser(
        "tasks", help="list or change the running daemon's tasks (applied at once, logged)",
        description="Change the running daemon's tasks while the fleet flies. Each change is "
        "one decision with reason 'tasks changed', logged (replay re-derives it) and told to "
        "the GCS; removing a task a vehicle is flying ends its mission with the end action "
        "(as a SIGHUP reload does). 'import FILE' adds a task file's tasks, fences and rally "
        "points: its fences are added to those in force (never in their place) and applied as a "
        "SIGHUP applies them, until a SIGHUP or a restart goes back to the tasks_file files. "
        "Talks to the daemon through its status file's request box.")
    p.add_argument("--file", type=Path, default=Path("logs/status.json"), metavar="FILE",
                   help="the [daemon] status_file of the running daemon's config")
    p.add_argument("--timeout", type=float, default=5.0, metavar="S",
                   help="wait this long for the daemon's answer (default 5 s)")
    ops = p.add_subparsers(dest="op", required=True, metavar="OP")
    ops.add_parser("list", help="the current tasks")
    add = ops.add_parser("add", help="add a task")
    add.add_argument("id")
    add.add_argument("lat_deg", type=float)
    add.add_argument("lon_deg", type=float)
    add.add_argument("alt_rel_m", type=float, help="metres above home")
    add.add_argument("--name", default=None)
    add.add_argument("--priority", type=float, default=None,
                     help="make it optional, with this prize (the cost's unit)")
    add.add_argument("--service-s", type=float, default=None, help="hold at it, s")
    add.add_argument("--sigma-m", type=float, default=None, help="1-sigma position, m")
    rm = ops.add_parser("remove", help="remove tasks")
    rm.add_argument("ids", nargs="+")
    sp = ops.add_parser("set-priority", help="make a task optional with a prize, or required")
    sp.add_argument("id")
    sp.add_argument("priority", help="a number >= 0, or 'required'")
    imp = ops.add_parser("import", help="add every task, fence and rally point of a task file "
                         "(any tasks_file format); fences are added to those in force")
    imp.add_argument("path", type=Path)


def _request(args: argparse.Namespace) -> dict[str, Any]:
    if args.op == "add":
        task: dict[str, Any] = {"id": args.id, "lat_deg": args.lat_deg, "lon_deg": args.lon_deg,
                                "alt_rel_m": args.alt_rel_m}
        for key in ("name", "priority", "service_s", "sigma_m"):
            if getattr(args, key) is not None:
                task[key] = getattr(args, key)
        return {"op": "add", "tasks": [task]}
    if args.op == "remove":
        return {"op": "remove", "ids": list(args.ids)}
    if args.op == "set-priority":
        priority = None if args.priority == "required" else float(args.priority)
        return {"op": "set-priority", "id": args.id, "priority": priority}
    if args.op == "import":
        return {"op": "import", "path": str(args.path.absolute())}
    return {"op": "list"}


def run_tasks(args: argparse.Namespace, out: TextIO, err: TextIO) -> int:
    status_path: Path = args.file
    if not status_path.exists():
        err.write(f"gcs-alloc tasks: {status_path}: no status file (is the daemon running with "
                  "[daemon] status_file set?)\n")
        return 2
    try:
        request = _request(args)
    except ValueError:
        err.write(f"gcs-alloc tasks: set-priority: expected a number or 'required', got "
                  f"{args.priority!r}\n")
        return 2
    name = f"tasks-{os.getpid()}-{time.time_ns() % 10**9}"
    answer = ask_daemon(status_path, name, json.dumps(request), args.timeout)
    if answer is not None:
        return _print(answer, out, err)
    err.write(f"gcs-alloc tasks: no answer from the daemon within {args.timeout:g} s\n")
    return 1


def _print(answer: Any, out: TextIO, err: TextIO) -> int:
    if not isinstance(answer, dict) or not answer.get("ok"):
        error = answer.get("error") if isinstance(answer, dict) else answer
        err.write(f"gcs-alloc tasks: refused: {error}\n")
        return 1
    if "tasks" in answer:
        for t in answer["tasks"]:
            extra = "".join(f" {k}={t[k]}" for k in ("service_s", "priority", "required")
                            if k in t)
            out.write(f"{t['id']}\t{t['lat_deg']:.7f}\t{t['lon_deg']:.7f}\t{t['alt_rel_m']:g} m"
                      f"\t{t['name']}{extra}\n")
        return 0
    out.write(f"done: {answer.get('summary', '')}\n")
    if "note" in answer:
        out.write(f"note: {answer['note']}\n")
    return 0
