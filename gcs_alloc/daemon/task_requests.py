"""The operator's task changes while the fleet flies: ``gcs-alloc tasks ...`` requests.

A request is a small JSON object the CLI drops in the running daemon's request box (the folder
``<status_file>.requests/``, which only the daemon's own user may write). The runner reads it and
calls :func:`carry_out`: :func:`apply_request` gives the new task set, fences and rally points
(:class:`NewTasks`, or None: nothing changes) and the answer the CLI prints, and ``carry_out``
applies them with the supervisor's ``reload``, the way of a SIGHUP reload: one decision with
reason ``tasks changed``, logged, a removed task's vehicle released by its end action; new
fences as a reload applies them (a ``fences_changed`` event, every mission made again against
them, a task inside a new zone refused).

Requests (``op`` and its fields):

- ``list``: the tasks, no change;
- ``add``: ``tasks`` — a list of task tables as ``[[tasks]]`` has them (``id``, ``lat_deg``,
  ``lon_deg``, ``alt_rel_m``, optional ``name``, ``sigma_m``, ``service_s``, ``required``,
  ``priority``); every id must be new;
- ``remove``: ``ids`` — each must be a current task;
- ``set-priority``: ``id`` and ``priority`` (a number: the task becomes optional with that prize;
  null: required again);
- ``import``: ``path`` — a task file in any format ``tasks_file`` takes; its tasks are added (every
  id must be new), and so are its fences and rally points: ADDED to those in force, never in
  their place (an import can only add a no-fly zone, never lift one; several inclusion zones
  all hold, so an added one narrows where the vehicles may go). A fence or rally point already
  in force is not added twice. Like every change here they last until a SIGHUP or a restart,
  which go back to what the ``tasks_file`` files say; the answer says so.

Nothing is half-applied: the first problem refuses the whole request, with one line.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from gcs_alloc.daemon.settings import Fence, GeoTask, RallyPoint
from gcs_alloc.errors import GcsAllocError

if TYPE_CHECKING:
    from gcs_alloc.daemon.config import TaskFile
    from gcs_alloc.supervisor.supervisor import FleetSupervisor

__all__ = ["OPS", "NewTasks", "RequestRefused", "apply_request", "carry_out", "task_row"]

OPS = ("list", "add", "remove", "set-priority", "import")
_TASK_KEYS = {f.name for f in dataclasses.fields(GeoTask)}


class RequestRefused(GcsAllocError):
    """A request that cannot be carried out; the message says why, in one line."""


@dataclass(frozen=True, slots=True, kw_only=True)
class NewTasks:
    """What a request changes, as ``FleetSupervisor.reload`` takes it: the new task set, and the
    new fences and rally points (None: unchanged)."""

    tasks: tuple[GeoTask, ...]
    fences: tuple[Fence, ...] | None = None
    rally: tuple[RallyPoint, ...] | None = None


def task_row(task: GeoTask) -> dict[str, Any]:
    """A task as ``list`` answers it (the ``[[tasks]]`` keys that are set)."""
    row: dict[str, Any] = {"id": task.id, "name": task.name, "lat_deg": task.lat_deg,
                           "lon_deg": task.lon_deg, "alt_rel_m": task.alt_rel_m}
    for key in ("service_s", "priority"):
        if getattr(task, key) is not None:
            row[key] = getattr(task, key)
    if not task.required:
        row["required"] = False
    return row


def _task(raw: Any, at: str) -> GeoTask:
    if not isinstance(raw, Mapping):
        raise RequestRefused(f"{at}: expected a task table, got {type(raw).__name__}")
    unknown = sorted(set(raw) - _TASK_KEYS - {"sigma_m"})
    if unknown:
        raise RequestRefused(f"{at}: unknown key {unknown[0]!r}")
    values = dict(raw)
    if "priority" in values and "required" not in values and values["priority"] is not None:
        values["required"] = False  # a prize makes it optional, as the task files have it
    for key in ("lat_deg", "lon_deg", "alt_rel_m", "sigma_m", "service_s", "priority"):
        if isinstance(values.get(key), int) and not isinstance(values.get(key), bool):
            values[key] = float(values[key])
    try:
        return GeoTask(**values)
    except TypeError as exc:  # a required field missing
        missing = sorted({"id", "lat_deg", "lon_deg", "alt_rel_m"} - set(values))
        raise RequestRefused(f"{at}: missing {', '.join(missing) or exc}") from None
    except GcsAllocError as exc:
        raise RequestRefused(f"{at}: {exc}") from None


def _new_ids(current: Mapping[str, GeoTask], added: Sequence[GeoTask], where: str) -> None:
    seen: set[str] = set()
    for task in added:
        if task.id in current:
            raise RequestRefused(f"{where}: task {task.id!r} is already a task")
        if task.id in seen:
            raise RequestRefused(f"{where}: task {task.id!r} is given twice")
        seen.add(task.id)


def apply_request(tasks: Sequence[GeoTask], request: Any, *,
                  read_file: Callable[[Path], TaskFile] | None = None,
                  fences: Sequence[Fence] = (), rally: Sequence[RallyPoint] = ()
                  ) -> tuple[NewTasks | None, dict[str, Any]]:
    """What ``request`` changes (None: nothing) and the answer to it.

    ``tasks``, ``fences``, ``rally``: what the daemon has now. ``read_file`` reads an
    ``import``'s file (:func:`gcs_alloc.daemon.config.read_task_file`, so that every
    ``tasks_file`` format is taken); without it, ``import`` is refused. An import's fences and
    rally points are added to ``fences`` and ``rally`` (the answer's ``fences_added``,
    ``rally_added`` and ``note`` say how many, and for how long).

    Raises
    ------
    RequestRefused
        The request is malformed or cannot be carried out; nothing changes.
    """
    if not isinstance(request, Mapping) or request.get("op") not in OPS:
        op = request.get("op") if isinstance(request, Mapping) else None
        raise RequestRefused(f"unknown request {op!r}: expected one of {', '.join(OPS)}")
    op = request["op"]
    current = {t.id: t for t in tasks}
    if op == "list":
        return None, {"ok": True, "tasks": [task_row(t) for t in tasks]}
    if op == "add":
        raw = request.get("tasks")
        if not isinstance(raw, list) or not raw:
            raise RequestRefused("add: expected a non-empty list of tasks")
        added = [_task(r, f"add: tasks[{k}]") for k, r in enumerate(raw)]
        _new_ids(current, added, "add")
        return NewTasks(tasks=(*tasks, *added)), {"ok": True, "added": [t.id for t in added]}
    if op == "remove":
        ids = request.get("ids")
        if not isinstance(ids, list) or not ids or not all(isinstance(i, str) for i in ids):
            raise RequestRefused("remove: expected a non-empty list of task ids")
        gone = [i for i in ids if i not in current]
        if gone:
            raise RequestRefused(f"remove: {gone[0]!r} is not a task")
        return NewTasks(tasks=tuple(t for t in tasks if t.id not in set(ids))), {
            "ok": True, "removed": ids}
    if op == "set-priority":
        tid, priority = request.get("id"), request.get("priority")
        if tid not in current:
            raise RequestRefused(f"set-priority: {tid!r} is not a task")
        if priority is not None and (isinstance(priority, bool)
                                     or not isinstance(priority, int | float)
                                     or not math.isfinite(priority) or priority < 0):
            raise RequestRefused(f"set-priority: {tid}: expected a number >= 0 or null, "
                                 f"got {priority!r}")
        try:
            new = dataclasses.replace(current[tid], required=priority is None,
                                      priority=None if priority is None else float(priority))
        except GcsAllocError as exc:
            raise RequestRefused(f"set-priority: {exc}") from None
        return NewTasks(tasks=tuple(new if t.id == tid else t for t in tasks)), {
            "ok": True, "changed": [tid],
            "priority": new.priority, "required": new.required}
    # import
    path = request.get("path")
    if not isinstance(path, str) or not path:
        raise RequestRefused("import: expected the path of a task file")
    if read_file is None:
        raise RequestRefused("import: this daemon cannot read task files")
    try:
        read = read_file(Path(path))
    except GcsAllocError as exc:
        raise RequestRefused(f"import: {exc}") from None
    _new_ids(current, read.tasks, f"import {path}")
    shapes = {f.shape for f in fences}
    new_fences = [f for f in read.fences if f.shape not in shapes]
    new_rally = [r for r in read.rally if r not in rally]
    if not (read.tasks or new_fences or new_rally):
        what = "no task, and its fences and rally points are in force already" \
            if read.fences or read.rally else "no task, fence or rally point in it"
        raise RequestRefused(f"import {path}: nothing to add: {what}")
    answer: dict[str, Any] = {"ok": True, "added": [t.id for t in read.tasks],
                              "fences_added": len(new_fences), "rally_added": len(new_rally)}
    notes = []
    if new_fences:
        notes.append(f"{len(new_fences)} fence(s) added to the {len(fences)} in force (now "
                     f"{len(fences) + len(new_fences)}): every mission made again against them")
    if new_rally:
        notes.append(f"{len(new_rally)} rally point(s) added (now "
                     f"{len(rally) + len(new_rally)})")
    if len(new_fences) < len(read.fences) or len(new_rally) < len(read.rally):
        notes.append("those already in force not added twice")
    if new_fences or new_rally:
        notes.append("until a SIGHUP or a restart, which go back to the tasks_file files' (add "
                     "this file there to keep them)")
    if notes:
        answer["note"] = "; ".join(notes)
    return NewTasks(tasks=(*tasks, *read.tasks),
                    fences=(*fences, *new_fences) if new_fences else None,
                    rally=(*rally, *new_rally) if new_rally else None), answer


def carry_out(supervisor: FleetSupervisor, request: Any, now_s: float, *,
              read_file: Callable[[Path], TaskFile] | None = None) -> dict[str, Any]:
    """Carry out ``request`` on ``supervisor`` (:func:`apply_request`, then its ``reload``, as
    a SIGHUP reload is applied) and give the answer the CLI prints: ``summary`` the change
    (``+T9``, ``fences +1``), ``note`` what to know (a new task the fences refuse, fences added
    until a SIGHUP). A refused request (``{"ok": False, "error": ...}``) changes nothing; so do
    an import's fences that cannot be kept with those in force (inclusion zones with no common
    area): its tasks are not added either."""
    from gcs_alloc.daemon.config import diff_tasks

    tasks = tuple(supervisor.geo_tasks.values())
    try:
        new, answer = apply_request(tasks, request, read_file=read_file,
                                    fences=supervisor.settings.fences,
                                    rally=supervisor.settings.rally)
    except RequestRefused as exc:
        return {"ok": False, "error": str(exc)}
    if new is None:
        return answer
    diff = diff_tasks(tasks, new.tasks)
    added = [f"{what} +{answer[key]}" for what, key in (
        ("fences", "fences_added"), ("rally points", "rally_added")) if answer.get(key)]
    only_added = diff.empty and bool(added)  # nothing for the GCS's "tasks changed" text
    answer["summary"] = " ".join([*([] if only_added else [diff.summary()]), *added])
    try:
        supervisor.reload(new.tasks, now_s, told=None if only_added else diff.summary(),
                          fences=new.fences, rally=new.rally)
    except GcsAllocError as exc:  # fences that cannot be kept together (only an import's)
        op = f"import {request['path']}" if request["op"] == "import" else request["op"]
        return {"ok": False, "error": f"{op}: {exc}"}
    fenced = [f"{t.id} is refused by the fences ({supervisor.refused[t.id]}): kept as a task, "
              "never planned" for t in (*diff.added, *(c.new for c in diff.changed))
              if t.id in supervisor.refused]
    if fenced:
        answer["note"] = "; ".join([*fenced, *filter(None, [answer.get("note")])])
    return answer
