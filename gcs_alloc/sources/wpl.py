"""``QGC WPL 110`` waypoint files (``.waypoints``, ``.txt``), as QGroundControl and Mission Planner
write them: the mission's waypoints as tasks.

The format (mavlink.io, "File Formats"): the first line is ``QGC WPL 110``; then one mission item
per line, 12 fields separated by tabs (spaces are accepted too)::

    seq  current  frame  command  param1  param2  param3  param4  lat  lon  alt  autocontinue

Rules: the item with seq 0 is the home position (ArduPilot's mission item 0): it is skipped, and
its altitude, AMSL when its frame is 0, is the home altitude that items in frame 0 are made
relative to. Every other item follows :mod:`gcs_alloc.sources.commands` (a waypoint or a loiter
is a task, anything else is skipped with why), with id ``W<seq>``. A param1-4 of ``nan`` (what
QGroundControl writes for "unset") is allowed; a latitude, longitude or altitude of a task must
be a number. Blank lines and comment lines (``#``: ArduPilot's own mission files have them,
pymavlink's ``mavwp`` skips them) are ignored. As ArduPilot flies them (ArduCopter
``ModeAuto::loc_from_cmd``): a task item at latitude and longitude 0 is "where the vehicle is"
(skipped, with why), and one at altitude 0 is at the altitude the vehicle is at, the last one
given before it (by a takeoff or a task item; the reader's default if none was). The format has
no fences or rally points.
"""

from __future__ import annotations

import contextlib
import math
from dataclasses import dataclass

from gcs_alloc.sources._build import Builder, Problem, decode, integer
from gcs_alloc.sources.commands import (
    TASK_COMMANDS,
    alt_above_home,
    at_the_vehicle,
    check_position,
    command_label,
    service_s,
    skip_reason,
)

__all__ = ["HEADER", "read_wpl"]

HEADER = "QGC WPL 110"
_FIELDS = ("seq", "current", "frame", "command", "param1", "param2", "param3", "param4",
           "lat", "lon", "alt", "autocontinue")
_AMSL_FRAMES = (0, 5)
_NAV_TAKEOFF = 22


@dataclass(frozen=True, slots=True, kw_only=True)
class _Row:
    line: int
    seq: int
    frame: int
    command: int
    param1: float
    lat: float
    lon: float
    alt: float


def _float(key: str, value: str) -> float:
    try:
        return float(value)
    except ValueError:
        raise Problem(f"{key}: {value!r} is not a number") from None


def _row(line: int, text: str) -> _Row:
    fields = text.split()
    if len(fields) != len(_FIELDS):
        raise Problem(f"expected {len(_FIELDS)} tab-separated fields ({' '.join(_FIELDS)}), "
                      f"got {len(fields)}")
    raw = dict(zip(_FIELDS, fields, strict=True))
    ints = {k: integer(k, raw[k], text=True) for k in ("seq", "current", "frame", "command",
                                                       "autocontinue")}
    for k in ("param2", "param3", "param4"):  # unused, but a garbled line is refused whole
        _float(k, raw[k])
    return _Row(line=line, seq=ints["seq"], frame=ints["frame"], command=ints["command"],
                param1=_float("param1", raw["param1"]), lat=_float("lat", raw["lat"]),
                lon=_float("lon", raw["lon"]), alt=_float("alt", raw["alt"]))


def read_wpl(b: Builder, data: bytes) -> None:
    lines = decode(b, data).splitlines()
    first = lines[0].strip() if lines else ""
    if first != HEADER:
        raise b.error("line 1", f"expected {HEADER!r} (a QGroundControl / Mission Planner "
                                f"waypoint file), got {first[:40]!r}")
    rows: list[_Row] = []
    for n, text in enumerate(lines[1:], start=2):
        if text.strip() and not text.startswith("#"):  # a comment, as pymavlink's mavwp reads
            with b.at(f"line {n}"):
                rows.append(_row(n, text))
    home = next((r for r in rows if r.seq == 0), None)
    home_alt = home.alt if home is not None and home.frame in _AMSL_FRAMES else None
    home_name = "the home line (seq 0)" if home is not None else "the file (no home line, seq 0)"
    # The altitude the vehicle is at when an item gives none (0): the last one given before it.
    held_alt: float | None = None
    for r in rows:
        where = f"line {r.line}"
        with b.at(where):
            if r.seq == 0:
                if r is not home:
                    raise Problem(f"a second seq 0 (the home is line {home.line if home else 0})")
                b.skip(where, "the home position (seq 0), not a task")
            elif r.command not in TASK_COMMANDS:
                if r.command == _NAV_TAKEOFF and r.alt != 0 and math.isfinite(r.alt):
                    with contextlib.suppress(Problem):  # a takeoff is not a task: no refusal
                        held_alt = alt_above_home(r.frame, r.alt, home_alt, home_name)
                b.skip(where, skip_reason(r.command))
            else:
                if not math.isfinite(r.alt):
                    raise Problem(f"{command_label(r.command)}: its altitude is not a number")
                # Altitude 0: ArduPilot keeps the altitude it is at (loc_from_cmd).
                alt = held_alt if r.alt == 0 else alt_above_home(r.frame, r.alt, home_alt,
                                                                 home_name, r.command)
                held_alt = alt
                here = at_the_vehicle(r.command, r.lat, r.lon)
                if here is not None:
                    b.skip(where, here)
                    continue
                lat, lon = check_position(r.command, r.lat, r.lon)
                b.task(where, id=f"W{r.seq}", lat_deg=lat, lon_deg=lon,
                       alt_rel_m=b.default_alt_rel_m if alt is None else alt,
                       service_s=service_s(r.command, r.param1))
