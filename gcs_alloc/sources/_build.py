"""What every reader shares: naming a mistake, checking a position or a ring, building a task.

A reader walks its file and hands each item to a :class:`Builder`, inside ``with b.at(where):``;
a :class:`Problem` raised there becomes the one :class:`~gcs_alloc.errors.ConfigError`
``FILE: where: problem``. Nothing is returned until the whole file has been read, so a mistake
anywhere leaves nothing half-loaded.
"""

from __future__ import annotations

import difflib
import json
import math
import re
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Literal

import shapely

from gcs_alloc.daemon.settings import GeoTask
from gcs_alloc.errors import ConfigError, InputError
from gcs_alloc.sources.contents import Fence, LatLon, RallyPoint, SourceContents
from gcs_alloc.vehicle_types import VehicleType

#: The fields a task's properties (GeoJSON), ExtendedData (KML) or columns (CSV) may give.
TASK_FIELDS = ("id", "name", "alt_rel_m", "sigma_m", "service_s", "priority", "required",
               "vehicle_types")
_TRUE = ("true", "yes", "1")
_FALSE = ("false", "no", "0")


class Problem(Exception):
    """What is wrong with the item being read; :meth:`Builder.at` adds the file and the item."""


class Builder:
    """The contents of one file as it is read, and how its mistakes are named."""

    def __init__(self, file: str, fmt: str, default_alt_rel_m: float) -> None:
        self.file = file
        self.format = fmt
        self.default_alt_rel_m = default_alt_rel_m
        self._tasks: list[GeoTask] = []
        self._task_where: list[str] = []
        self._where_of_id: dict[str, str] = {}
        self._fences: list[Fence] = []
        self._rally: list[RallyPoint] = []
        self._skipped: list[str] = []

    def error(self, where: str, problem: str) -> ConfigError:
        return ConfigError(self.file, where, problem)

    @contextmanager
    def at(self, where: str) -> Iterator[None]:
        """Name a :class:`Problem` raised inside with the file and ``where``."""
        try:
            yield
        except Problem as exc:
            raise self.error(where, str(exc)) from None

    def skip(self, where: str, why: str) -> None:
        self._skipped.append(f"{self.file}: {where}: {why}")

    def task(self, where: str, *, id: str, lat_deg: float, lon_deg: float, alt_rel_m: float,
             name: str = "", sigma_m: float | None = None, service_s: float | None = None,
             required: bool | None = None, priority: float | None = None,
             vehicle_types: tuple[VehicleType, ...] = (), hint: str = "") -> None:
        """Add a task. ``required`` None: optional if a priority is given, else required."""
        position(lat_deg, lon_deg, hint)
        if not alt_rel_m > 0:
            raise Problem(f"altitude {alt_rel_m:g} m above home: a task must be above home "
                          "(> 0 m)")
        if id in self._where_of_id:
            raise Problem(f"duplicate id {id!r} (also {self._where_of_id[id]})")
        try:
            task = GeoTask(id=id, name=name, lat_deg=lat_deg, lon_deg=lon_deg,
                           alt_rel_m=alt_rel_m, sigma_m=sigma_m, service_s=service_s,
                           required=(priority is None) if required is None else required,
                           priority=priority, vehicle_types=vehicle_types)
        except InputError as exc:  # "GeoTask.field: ..." -> "field: ..."
            raise Problem(str(exc).removeprefix("GeoTask.")) from None
        self._where_of_id[id] = where
        self._tasks.append(task)
        self._task_where.append(where)

    def polygon(self, where: str, kind: Literal["exclusion", "inclusion"],
                vertices: Sequence[LatLon], *, closed: bool, name: str = "",
                hint: str = "") -> None:
        """Add a polygon fence. ``closed``: the format repeats the first vertex at the end
        (GeoJSON, KML), so a ring that does not is an error; otherwise a repeat is dropped."""
        for k, (lat, lon) in enumerate(vertices):
            try:
                position(lat, lon, hint)
            except Problem as exc:
                raise Problem(f"vertex {k}: {exc}") from None
        ring = list(vertices)
        if closed:
            if len(ring) < 2 or ring[0] != ring[-1]:
                raise Problem("polygon ring not closed (its last position must repeat its first)")
            ring.pop()
        elif len(ring) > 1 and ring[0] == ring[-1]:
            ring.pop()
        distinct = len(set(ring))
        if distinct < 3:
            raise Problem(f"a polygon needs at least 3 distinct vertices, got {distinct}")
        planar = [(lon, lat) for lat, lon in ring]
        hull = shapely.MultiPoint(planar).convex_hull  # a LineString, or a sliver, if on a line
        if hull.area <= 1e-9 * hull.length**2:
            raise Problem("polygon has no area (its vertices are on one line)")
        reason = shapely.is_valid_reason(shapely.Polygon(planar))
        if reason != "Valid Geometry":
            raise Problem(f"polygon is not a simple ring: {_lat_lon_reason(reason)}")
        self._fences.append(Fence(kind=kind, polygon=tuple(ring), name=name,
                                  source=f"{self.file}: {where}"))

    def circle(self, where: str, kind: Literal["exclusion", "inclusion"], center: LatLon,
               radius_m: float, *, name: str = "") -> None:
        position(*center)
        if not radius_m > 0:
            raise Problem(f"radius {radius_m:g} m: a circle's radius must be > 0")
        self._fences.append(Fence(kind=kind, center=center, radius_m=radius_m, name=name,
                                  source=f"{self.file}: {where}"))

    def rally(self, lat_deg: float, lon_deg: float, alt_rel_m: float, hint: str = "") -> None:
        position(lat_deg, lon_deg, hint)
        self._rally.append(RallyPoint(lat_deg=lat_deg, lon_deg=lon_deg, alt_rel_m=alt_rel_m))

    def contents(self, path: Path) -> SourceContents:
        return SourceContents(path=path, format=self.format, tasks=tuple(self._tasks),
                              fences=tuple(self._fences), rally=tuple(self._rally),
                              skipped=tuple(self._skipped), name=self.file,
                              task_sources=tuple(f"{self.file}: {w}" for w in self._task_where))


def _lat_lon_reason(reason: str) -> str:
    """shapely's ``Self-intersection[lon lat]`` in our words and order."""
    head, _, rest = reason.partition("[")
    try:
        lon, lat = (float(v) for v in rest.rstrip("]").split()[:2])
    except ValueError:
        return reason
    head = {"Self-intersection": "its edges cross",
            "Ring Self-intersection": "its ring touches itself"}.get(head, head)
    return f"{head} near lat {lat:.7g}, lon {lon:.7g}"


def position(lat_deg: float, lon_deg: float, hint: str = "") -> None:
    """A WGS84 position, or the Problem naming the coordinate out of range."""
    if not -90.0 <= lat_deg <= 90.0:
        raise Problem(f"latitude {lat_deg:g} outside [-90, 90]{hint}")
    if not -180.0 <= lon_deg <= 180.0:
        raise Problem(f"longitude {lon_deg:g} outside [-180, 180]{hint}")


def label(value: object) -> str:
    return f"{value!r}" if isinstance(value, str) else json.dumps(value)[:60]


def number(key: str, value: object, *, text: bool = True) -> float:
    """``value`` as a finite float: a JSON number, or (``text``) a string holding one."""
    if isinstance(value, str) and text:
        try:
            out = float(value.strip())
        except ValueError:
            hint = " (use a decimal point)" if "," in value else ""
            raise Problem(f"{key}: {value!r} is not a number{hint}") from None
    elif isinstance(value, bool) or not isinstance(value, int | float):
        raise Problem(f"{key}: {label(value)} is not a number")
    else:
        out = float(value)
    if not math.isfinite(out):
        raise Problem(f"{key}: {label(value)} is not a finite number")
    return out


def integer(key: str, value: object, *, text: bool = False) -> int:
    """``value`` as an int: a whole JSON number, or (``text``) a string holding one."""
    if isinstance(value, str) and text:
        try:
            return int(value.strip())
        except ValueError:
            raise Problem(f"{key}: {value!r} is not an integer") from None
    if isinstance(value, bool) or not isinstance(value, int | float) or \
            (isinstance(value, float) and not value.is_integer()):
        raise Problem(f"{key}: {label(value)} is not an integer")
    return int(value)


def boolean(key: str, value: object) -> bool:
    """A JSON boolean, or a string: true/yes/1 or false/no/0 (any case)."""
    if isinstance(value, bool):
        return value
    if isinstance(value, str):
        word = value.strip().lower()
        if word in _TRUE:
            return True
        if word in _FALSE:
            return False
    raise Problem(f"{key}: expected true or false, got {label(value)}")


def vehicle_types(key: str, value: object) -> tuple[VehicleType, ...]:
    """The kinds of vehicle that may do a task: a list of names (GeoJSON), or one string of
    names separated by ``;``, ``,`` or spaces (CSV, KML: ``copter;vtol``)."""
    if isinstance(value, str):
        names: list[object] = [w for w in re.split(r"[;,\s]+", value.strip()) if w]
    elif isinstance(value, list):
        names = list(value)
    else:
        raise Problem(f"{key}: expected a list of {[t.value for t in VehicleType]}, "
                      f"got {label(value)}")
    known = {t.value: t for t in VehicleType}
    out = []
    for name in names:
        if not isinstance(name, str) or name.strip().lower() not in known:
            raise Problem(f"{key}: {name!r} is not one of {list(known)}")
        out.append(known[name.strip().lower()])
    return tuple(dict.fromkeys(out))


def text(key: str, value: object) -> str:
    """A string, or a whole number written as one (an id of 3 is ``'3'``)."""
    if isinstance(value, str):
        return value.strip()
    if isinstance(value, int | float) and not isinstance(value, bool) and \
            float(value).is_integer():
        return str(int(value))
    raise Problem(f"{key}: expected a string, got {label(value)}")


def check_names(names: Sequence[str], known: Sequence[str], what: str) -> None:
    """Unknown names are ignored (editors add their own: ``marker-color``, ``stroke``), except
    one close to a known name: a typo must not silently drop a value."""
    for n in names:
        if n in known:
            continue
        close = difflib.get_close_matches(n.lower(), known, n=1, cutoff=0.8)
        if close:
            raise Problem(f"unknown {what} {n!r} (did you mean {close[0]!r}?)")


def present(fields: Mapping[str, Any], key: str) -> Any:
    """``fields[key]`` unless it is missing, None or an empty string (absent)."""
    value = fields.get(key)
    if value is None or (isinstance(value, str) and not value.strip()):
        return None
    return value


def task_from_fields(b: Builder, where: str, fields: Mapping[str, Any], *, lat_deg: float,
                     lon_deg: float, alt_rel_m: float | None, id_fallback: str,
                     hint: str = "") -> None:
    """A task from named fields (:data:`TASK_FIELDS`) as GeoJSON properties, KML ExtendedData and
    CSV columns give them. The altitude is ``alt_rel_m`` if given, else the geometry's
    (``alt_rel_m`` argument), else the default; a ``priority`` with no ``required`` makes the
    task optional."""
    raw_id = present(fields, "id")
    name = text("name", present(fields, "name") or "")
    task_id = text("id", raw_id) if raw_id is not None else (name or id_fallback)
    alt = present(fields, "alt_rel_m")

    def opt(key: str) -> float | None:
        v = present(fields, key)
        return None if v is None else number(key, v)

    required = present(fields, "required")
    kinds = present(fields, "vehicle_types")
    b.task(where, id=task_id, name=name, lat_deg=lat_deg, lon_deg=lon_deg,
           vehicle_types=() if kinds is None else vehicle_types("vehicle_types", kinds),
           alt_rel_m=number("alt_rel_m", alt) if alt is not None
           else b.default_alt_rel_m if alt_rel_m is None else alt_rel_m,
           sigma_m=opt("sigma_m"), service_s=opt("service_s"), priority=opt("priority"),
           required=None if required is None else boolean("required", required), hint=hint)


#: A task's own fields, which a rally point has not (given one, it is a task marked by mistake).
_TASK_ONLY_FIELDS = ("sigma_m", "service_s", "priority", "required", "vehicle_types")


def rally_from_fields(b: Builder, fields: Mapping[str, Any], *, lat_deg: float,
                      lon_deg: float, alt_rel_m: float | None, hint: str = "") -> None:
    """A rally point from the named fields of a Point marked as one (GeoJSON ``kind: "rally"``,
    KML's ``rally`` folder). Its altitude is ``alt_rel_m`` if given, else the geometry's
    (``alt_rel_m`` argument), else 0 m (on the ground: the mission flies to it at its last
    task's altitude); a task's own fields (``priority``, ...) are refused."""
    for key in _TASK_ONLY_FIELDS:
        if present(fields, key) is not None:
            raise Problem(f"{key}: a rally point has no {key} (it is no task)")
    alt = present(fields, "alt_rel_m")
    b.rally(lat_deg, lon_deg, number("alt_rel_m", alt) if alt is not None
            else 0.0 if alt_rel_m is None else alt_rel_m, hint=hint)


def point_kind(fields: Mapping[str, Any]) -> str | None:
    """A Point's ``kind`` field (``vehicle``, ``rally``, ``task``), lower case; None: not
    given."""
    kind = present(fields, "kind")
    return None if kind is None else text("kind", kind).lower()


def fence_kind(value: object) -> Literal["exclusion", "inclusion"]:
    word = value.strip().lower() if isinstance(value, str) else value
    if word == "exclusion":
        return "exclusion"
    if word == "inclusion":
        return "inclusion"
    raise Problem(f"fence: expected 'exclusion' or 'inclusion', got {label(value)}")


def decode(b: Builder, data: bytes) -> str:
    """UTF-8 text (a byte-order mark is dropped), or the error naming the line of the bad byte."""
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = data[: exc.start].count(b"\n") + 1
        raise b.error(f"line {line}", f"not UTF-8 text (byte 0x{data[exc.start]:02x}); save the "
                                      "file as UTF-8") from None


def _no_constant(name: str) -> Any:
    raise Problem(f"invalid JSON: {name} is not a JSON number")


def json_document(b: Builder, data: bytes) -> Any:
    """The JSON document in ``data``, or the error naming the line and column."""
    doc_text = decode(b, data)
    try:
        with b.at("JSON"):
            return json.loads(doc_text, parse_constant=_no_constant)
    except json.JSONDecodeError as exc:
        raise b.error(f"line {exc.lineno} column {exc.colno}", f"invalid JSON: {exc.msg}") \
            from None
    except RecursionError:
        raise b.error("JSON", "invalid JSON: nested too deeply") from None
