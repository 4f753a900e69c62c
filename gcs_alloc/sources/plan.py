"""QGroundControl's ``.plan`` (JSON): its mission's waypoints as tasks, its geofence, its rally points.

The format is QGroundControl's published one (docs.qgroundcontrol.com, "Plan File Format"):
``fileType`` must be ``"Plan"``; ``mission.items`` holds ``SimpleItem`` objects (``command``,
``frame``, ``params`` = [param1..param4, latitude, longitude, altitude], ``doJumpId``; in
the older form QGroundControl still reads, four ``params`` and ``coordinate`` [lat, lon, alt])
and ``ComplexItem`` objects; ``mission.plannedHomePosition`` is [lat, lon, AMSL altitude].

Rules (the command and frame rules are :mod:`gcs_alloc.sources.commands`'):

- A SimpleItem whose command is a waypoint or a loiter is a task with id ``M<doJumpId>`` (its
  index + 1 when it has none); any other command goes to ``skipped`` with why.
- Altitude: by ``frame`` (QGroundControl writes 3, relative to home, for its "Relative" altitude
  mode and 0, AMSL, for "Absolute" and "Calculated above terrain"); with frame 0 the
  plannedHomePosition's altitude is subtracted. A file without ``frame`` is read by its
  ``AltitudeMode`` (1 relative, 2 AMSL). Terrain frames are refused. A ``null`` altitude (an
  item "above terrain" QGroundControl had no terrain data for) is an error.
- A ComplexItem (survey, corridor scan) holds the mission items QGroundControl generated from it
  in ``TransectStyleComplexItem.Items``: these are read by the same rules, their tasks numbered
  ``M<n>.1``, ``M<n>.2``, ... (n: the complex item's index + 1). Each turn point becomes its own
  task, so the allocator may split a survey between vehicles. A complex item without them (a
  structure scan, whose path QGroundControl generates on load) is skipped with why; so is a
  landing pattern.
- An older plan's version 1 ``geoFence`` with an empty ``polygon`` has no fence; one with a
  polygon is refused (save the plan again in a current QGroundControl).
- ``geoFence.polygons`` (``polygon`` [[lat, lon], ...] without the first vertex repeated,
  ``inclusion``) and ``geoFence.circles`` (``circle`` {``center`` [lat, lon], ``radius`` m},
  ``inclusion``) are fences; a circle with ``homeCentered`` is centred on the planned home.
- ``rallyPoints.points`` are rally points: [lat, lon, alt above home] (version 2) or
  {``coordinate`` [lat, lon, alt], ``frame``} (version 3; frame as for items).

Nothing here runs the mission or talks to a vehicle.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Literal

from gcs_alloc.sources._build import Builder, Problem, integer, json_document, label, number
from gcs_alloc.sources.commands import (
    TASK_COMMANDS,
    alt_above_home,
    at_the_vehicle,
    check_position,
    command_label,
    service_s,
    skip_reason,
)

__all__ = ["read_plan"]

_HOME = "the plan's plannedHomePosition"
#: QGroundControl's AltitudeMode values, for an item without a frame: mode -> MAV_FRAME.
_FRAME_OF_ALTITUDE_MODE = {1: 3, 2: 0}
_LANDING_PATTERNS = ("fwLandingPattern", "vtolLandingPattern")


def read_plan(b: Builder, data: bytes) -> None:
    doc = json_document(b, data)
    if not isinstance(doc, dict):
        raise b.error("JSON", "expected a JSON object (a QGroundControl plan)")
    with b.at("fileType"):
        if doc.get("fileType") != "Plan":
            raise Problem(f'expected "Plan", got {label(doc.get("fileType"))}: not a '
                          "QGroundControl plan")
    mission = doc.get("mission")
    if not isinstance(mission, dict):
        raise b.error("mission", "expected an object (every QGroundControl plan has one)")
    home = _home(b, mission.get("plannedHomePosition"))
    home_alt = None if home is None else home[2]
    items = mission.get("items")
    if not isinstance(items, list):
        raise b.error("mission.items", "expected an array of mission items")
    for i, item in enumerate(items):
        where = f"mission.items[{i}]"
        with b.at(where):
            if not isinstance(item, dict):
                raise Problem("expected a mission item object")
            task_id = f"M{_jump_id(item, i)}"
            kind = item.get("type")
            if kind == "SimpleItem":
                _simple(b, where, item, _fixed(task_id), home_alt)
            elif kind == "ComplexItem":
                _complex(b, where, item, task_id, home_alt)
            else:
                raise Problem(f"type: expected \"SimpleItem\" or \"ComplexItem\", got "
                              f"{label(kind)}")
    _geofence(b, doc.get("geoFence"), home)
    _rally(b, doc.get("rallyPoints"), home_alt)


def _home(b: Builder, raw: object) -> tuple[float, float, float | None] | None:
    if raw is None:
        return None
    with b.at("mission.plannedHomePosition"):
        if not isinstance(raw, list) or len(raw) != 3 or raw[0] is None or raw[1] is None:
            raise Problem("expected [latitude, longitude, AMSL altitude]")
        lat, lon = number("latitude", raw[0], text=False), number("longitude", raw[1], text=False)
        alt = None if raw[2] is None else number("altitude", raw[2], text=False)
        return (lat, lon, alt)


def _fixed(task_id: str) -> Callable[[], str]:
    return lambda: task_id


def _jump_id(item: dict[str, Any], index: int) -> int:
    raw = item.get("doJumpId")
    return index + 1 if raw is None else integer("doJumpId", raw)


def _simple(b: Builder, where: str, item: dict[str, Any], make_id: Callable[[], str],
            home_alt: float | None) -> None:
    """One SimpleItem: a task (its id from ``make_id``, called only for a task) or a skip."""
    command = integer("command", item.get("command"))
    if command not in TASK_COMMANDS:
        b.skip(where, skip_reason(command))
        return
    params = item.get("params")
    coordinate = item.get("coordinate")
    if isinstance(params, list) and len(params) == 4 and coordinate is not None:
        # QGroundControl's older item form, which it still reads (MissionItem::load converts
        # it): four params, the position apart in ``coordinate`` [lat, lon, alt].
        if not isinstance(coordinate, list) or len(coordinate) != 3:
            raise Problem(f"coordinate: expected [latitude, longitude, altitude], got "
                          f"{label(coordinate)}")
        params = [*params, *coordinate]
    if not isinstance(params, list) or len(params) != 7:
        raise Problem("params: expected 7 values (param1-param4, latitude, longitude, altitude)"
                      ", or 4 and a coordinate")
    values = [None if p is None else number(f"params[{k}]", p, text=False)
              for k, p in enumerate(params)]
    here = at_the_vehicle(command, values[4], values[5])
    if here is not None:
        b.skip(where, here)
        return
    lat, lon = check_position(command, values[4], values[5])
    alt = values[6]
    raw_frame = item.get("frame")
    if raw_frame is None:
        mode = item.get("AltitudeMode")
        if mode not in _FRAME_OF_ALTITUDE_MODE:
            raise Problem("frame: missing (and no AltitudeMode 1, relative, or 2, AMSL)")
        frame = _FRAME_OF_ALTITUDE_MODE[mode]
    else:
        frame = integer("frame", raw_frame)
    if alt is None:
        why = (" (AltitudeMode 3, calculated above terrain: QGroundControl had no terrain data "
               "for it)") if item.get("AltitudeMode") == 3 else ""
        raise Problem(f"{command_label(command)}: its altitude (params[6]) is null{why}")
    b.task(where, id=make_id(), lat_deg=lat, lon_deg=lon,
           alt_rel_m=alt_above_home(frame, alt, home_alt, _HOME, command),
           service_s=service_s(command, values[0]))


def _complex(b: Builder, where: str, item: dict[str, Any], prefix: str,
             home_alt: float | None) -> None:
    kind = item.get("complexItemType")
    name = f"{kind} complex item" if isinstance(kind, str) else "complex item"
    if kind in _LANDING_PATTERNS:
        b.skip(where, f"{name}: a landing, part of the vehicle's own flight, not a task")
        return
    inner = item.get("TransectStyleComplexItem")
    generated = inner.get("Items") if isinstance(inner, dict) else None
    if generated is None:
        why = ("QGroundControl generates a structure scan's path when it loads the plan; the "
               "file does not hold it") if kind == "StructureScan" else \
            "the file holds no TransectStyleComplexItem.Items (its generated mission items)"
        b.skip(where, f"{name}: {why}")
        return
    if not isinstance(generated, list):
        raise Problem("TransectStyleComplexItem.Items: expected an array of mission items")
    if not generated:
        b.skip(where, f"{name}: TransectStyleComplexItem.Items is empty (no generated items)")
        return
    count = [0]

    def next_id() -> str:
        count[0] += 1
        return f"{prefix}.{count[0]}"

    for j, sub in enumerate(generated):
        sub_where = f"{where}.TransectStyleComplexItem.Items[{j}]"
        with b.at(sub_where):
            if not isinstance(sub, dict) or sub.get("type", "SimpleItem") != "SimpleItem":
                raise Problem("expected a SimpleItem")
            _simple(b, sub_where, sub, next_id, home_alt)


def _lat_lon(key: str, raw: object) -> tuple[float, float]:
    if not isinstance(raw, list) or len(raw) not in (2, 3):
        raise Problem(f"{key}: expected [latitude, longitude], got {label(raw)}")
    return (number(f"{key} latitude", raw[0], text=False),
            number(f"{key} longitude", raw[1], text=False))


def _kind(fence: dict[str, Any]) -> Literal["exclusion", "inclusion"]:
    value = fence.get("inclusion")
    if not isinstance(value, bool):
        raise Problem(f"inclusion: expected true or false, got {label(value)}")
    return "inclusion" if value else "exclusion"


def _list(b: Builder, where: str, raw: object) -> list[Any]:
    if raw is None:
        return []
    if not isinstance(raw, list):
        raise b.error(where, "expected an array")
    return raw


def _geofence(b: Builder, raw: object, home: tuple[float, float, float | None] | None) -> None:
    if raw is None:
        return
    if not isinstance(raw, dict):
        raise b.error("geoFence", "expected an object")
    if "polygon" in raw and "polygons" not in raw:
        if raw["polygon"] in ([], None):  # QGC's older plans write an empty one: no fence
            return
        raise b.error("geoFence", "a version 1 geofence (one 'polygon'): open the plan in a "
                                  "current QGroundControl and save it again")
    for k, fence in enumerate(_list(b, "geoFence.polygons", raw.get("polygons"))):
        where = f"geoFence.polygons[{k}]"
        with b.at(where):
            if not isinstance(fence, dict):
                raise Problem("expected an object with polygon and inclusion")
            kind = _kind(fence)
            vertices = fence.get("polygon")
            if not isinstance(vertices, list):
                raise Problem("polygon: expected an array of [latitude, longitude]")
            b.polygon(where, kind, [_lat_lon(f"polygon[{n}]", v) for n, v in enumerate(vertices)],
                      closed=False)
    for k, fence in enumerate(_list(b, "geoFence.circles", raw.get("circles"))):
        where = f"geoFence.circles[{k}]"
        with b.at(where):
            if not isinstance(fence, dict) or not isinstance(fence.get("circle"), dict):
                raise Problem("expected an object with circle {center, radius} and inclusion")
            kind = _kind(fence)
            circle = fence["circle"]
            if fence.get("homeCentered") is True:  # QGC: the saved centre is ignored
                if home is None:
                    raise Problem("a home-centred circle, and the plan has no "
                                  "plannedHomePosition")
                center = (home[0], home[1])
            else:
                center = _lat_lon("circle.center", circle.get("center"))
            b.circle(where, kind, center, number("circle.radius", circle.get("radius"),
                                                 text=False))


def _rally(b: Builder, raw: object, home_alt: float | None) -> None:
    if raw is None:
        return
    if not isinstance(raw, dict):
        raise b.error("rallyPoints", "expected an object")
    for k, point in enumerate(_list(b, "rallyPoints.points", raw.get("points"))):
        with b.at(f"rallyPoints.points[{k}]"):
            if isinstance(point, dict):  # version 3: {coordinate, frame}
                coordinate = point.get("coordinate")
                frame = integer("frame", point.get("frame", 3))
            else:  # version 2: [lat, lon, alt above home]
                coordinate, frame = point, 3
            if not isinstance(coordinate, list) or len(coordinate) != 3:
                raise Problem(f"expected [latitude, longitude, altitude], got {label(coordinate)}")
            lat, lon, alt = (number(key, v, text=False) for key, v in
                             zip(("latitude", "longitude", "altitude"), coordinate, strict=True))
            b.rally(lat, lon, alt_above_home(frame, alt, home_alt, _HOME))
