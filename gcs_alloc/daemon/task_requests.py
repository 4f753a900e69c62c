"""The operator's task changes while the fleet flies: ``gcs-alloc tasks ...`` requests.

A request is a small JSON object the CLI drops in the running daemon's request box (the folder
``<status_file>.requests/``, which only the daemon's own user may write). The runner reads it and
calls :func:`apply_request`, which gives the new task set (or None: nothing changes) and the
answer the CLI prints. The new set goes the way of a SIGHUP reload: one decision with reason
``tasks changed``, logged, a removed task's vehicle released by its end action.

Requests (``op`` and its fields):

- ``list``: the tasks, no change;
- ``add``: ``tasks`` — a list of task tables as ``[[tasks]]`` has them (``id``, ``lat_deg``,
  ``lon_deg``, ``alt_rel_m``, optional ``name``, ``sigma_m``, ``service_s``, ``required``,
  ``priority``); every id must be new;
- ``remove``: ``ids`` — each must be a current task;
- ``set-priority``: ``id`` and ``priority`` (a number: the task becomes optional with that prize;
  null: required again);
- ``import``: ``path`` — a task file in any format ``tasks_file`` takes; its tasks are added (every
  id must be new). Its fences are not applied (fences come from ``tasks_file``, re-read on SIGHUP)
  and the answer says so.

Nothing is half-applied: the first problem refuses the whole request, with one line.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from gcs_alloc.daemon.settings import GeoTask
from gcs_alloc.errors import GcsAllocError

if TYPE_CHECKING:
    from gcs_alloc.daemon.config import TaskFile

__all__ = ["OPS", "RequestRefused", "apply_request", "task_row"]

OPS = ("list", "add", "remove", "set-priority", "import")
_TASK_KEYS = {f.name for f in dataclasses.fields(GeoTask)}


class RequestRefused(GcsAllocError):
    """A request that cannot be carried out; the message says why, in one line."""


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
                  read_file: Callable[[Path], TaskFile] | None = None
                  ) -> tuple[tuple[GeoTask, ...] | None, dict[str, Any]]:
    """The task set after ``request`` (None: unchanged) and the answer to it.

    ``read_file`` reads an ``import``'s file (:func:`gcs_alloc.daemon.config.read_task_file`,
    so that every ``tasks_file`` format is taken); without it, ``import`` is refused.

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
        return (*tasks, *added), {"ok": True, "added": [t.id for t in added]}
    if op == "remove":
        ids = request.get("ids")
        if not isinstance(ids, list) or not ids or not all(isinstance(i, str) for i in ids):
            raise RequestRefused("remove: expected a non-empty list of task ids")
        gone = [i for i in ids if i not in current]
        if gone:
            raise RequestRefused(f"remove: {gone[0]!r} is not a task")
        return tuple(t for t in tasks if t.id not in set(ids)), {"ok": True, "removed": ids}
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
        return tuple(new if t.id == tid else t for t in tasks), {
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
    answer: dict[str, Any] = {"ok": True, "added": [t.id for t in read.tasks]}
    if read.fences:
        answer["note"] = (f"its {len(read.fences)} fence(s) not applied: fences come from "
                          "tasks_file (add the file there and send SIGHUP)")
    return (*tasks, *read.tasks), answer
