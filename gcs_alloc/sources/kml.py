"""KML and KMZ files, as Google Earth and GIS tools write them: Point Placemarks as tasks (in a
``rally`` folder, rally points), Polygon Placemarks as fences.

Rules:

- A KMZ is a zip archive; the KML read is its ``doc.kml``, else its first ``.kml`` at the top
  level, else its first ``.kml`` anywhere (what Google Earth does). Nothing else in it is read.
- The XML is parsed strictly (no entities resolved, nothing fetched), and each Placemark by
  ``fastkml`` on its own, so a mistake names its Placemark (``Placemark 'North pad'``, or
  ``Placemark 3 (line 17)`` for one with no name). Placemarks are found in any Document or Folder.
- Coordinates are ``longitude,latitude[,altitude]``: longitude first.
- A Placemark with a Point is a task: id from the Placemark's ``id`` attribute, else an
  ExtendedData ``id``, else its ``<name>``, else ``K<n>`` (n: the Placemark's number in the file,
  from 1). Altitude: an ExtendedData ``alt_rel_m``, else the third coordinate when the Point's
  ``altitudeMode`` is ``relativeToGround`` (read as metres above home: the same on flat ground),
  else the reader's default (``clampToGround``, the KML default, and ``absolute`` do not give an
  altitude above home). ExtendedData ``<Data name="...">`` (or a SchemaData's ``<SimpleData>``)
  ``sigma_m``, ``service_s``, ``priority``, ``required``, ``vehicle_types`` map as GeoJSON properties do (a
  priority with no ``required`` makes the task optional).
- A Placemark with a Polygon is a fence (a MultiGeometry of Polygons: one fence each): an
  ExtendedData ``fence`` of ``exclusion`` or ``inclusion`` says which; without one it is an
  exclusion fence unless the Placemark's name, an enclosing Folder's name or its ``styleUrl``
  contains "inclusion" (any case). Its ring must be closed (KML's rule: the last coordinate repeats
  the first), with at least 3 distinct vertices and no crossing edges; holes
  (``innerBoundaryIs``) are refused.
- A Point Placemark with ExtendedData ``kind`` ``rally``, or without a ``kind`` in a Folder whose
  name contains "rally" (any case), is a rally point, as ``gcs-alloc export --format kml`` writes
  them (a Folder ``rally``): its altitude above home is an ExtendedData ``alt_rel_m``, else the
  third coordinate with ``relativeToGround``, else 0 (on the ground); a task's own ExtendedData
  (``priority``, ``sigma_m``, ``service_s``, ``required``) on it is an error. ExtendedData
  ``kind`` ``task`` keeps a Point a task whatever its folder.
- A Point Placemark with ExtendedData ``kind`` ``vehicle`` is a vehicle's position, as
  ``gcs-alloc export --format kml`` writes it beside the tasks: skipped, with a line.
- Placemarks with other geometries (LineString, a MultiGeometry with Points, a Model) or none are
  skipped, each with a line in ``skipped``. Other ExtendedData names are ignored unless close to a
  known one (a typo is an error).
"""

from __future__ import annotations

import io
import re
import zipfile
import zlib
from typing import Any, Literal

from fastkml import config as kml_config
from fastkml.data import Data, SchemaData
from fastkml.enums import AltitudeMode
from fastkml.exceptions import FastKMLError
from fastkml.features import Placemark
from fastkml.geometry import MultiGeometry, Point, Polygon
from lxml import etree

from gcs_alloc.sources._build import (
    TASK_FIELDS,
    Builder,
    Problem,
    check_names,
    fence_kind,
    point_kind,
    rally_from_fields,
    task_from_fields,
)

__all__ = ["read_kml", "read_kmz"]

_PROPERTIES = (*TASK_FIELDS, "fence", "kind")
_HINT = " (KML coordinates are longitude,latitude: swapped?)"
#: A doc.kml larger than this, uncompressed, is refused (a zip bomb would fill memory).
MAX_KML_BYTES = 64 * 2**20
#: What zipfile raises for a damaged or unsupported archive (encrypted: RuntimeError).
_ZIP_ERRORS = (zipfile.BadZipFile, zlib.error, EOFError, NotImplementedError, RuntimeError,
               OSError)
_FASTKML_TAG = re.compile(r"Error parsing '<(\w+)")
_LXML_WHERE = re.compile(r", line \d+, column \d+$")


def read_kmz(b: Builder, data: bytes) -> None:
    try:
        archive = zipfile.ZipFile(io.BytesIO(data))
    except (*_ZIP_ERRORS, ValueError):  # a damaged archive can give a negative seek
        raise b.error("file", "not a KMZ: a KMZ is a zip archive holding doc.kml") from None
    with archive:
        kmls = [i for i in archive.infolist() if not i.is_dir()
                and i.filename.lower().endswith(".kml")]
        if not kmls:
            raise b.error("file", "no .kml file inside (a KMZ is a zip archive holding doc.kml)")
        top = [i for i in kmls if "/" not in i.filename]
        member = next((i for i in kmls if i.filename == "doc.kml"), (top or kmls)[0])
        if member.file_size > MAX_KML_BYTES:
            raise b.error(member.filename, f"{member.file_size} bytes uncompressed, more than "
                                           f"{MAX_KML_BYTES} a task file may hold")
        try:
            kml_bytes = archive.read(member)
        except (*_ZIP_ERRORS, ValueError) as exc:
            raise b.error(member.filename, f"cannot be read from the archive ({exc})") from None
    _read(b, kml_bytes, f"{member.filename} ")


def read_kml(b: Builder, data: bytes) -> None:
    _read(b, data, "")


def _root(b: Builder, data: bytes, member: str) -> Any:
    parser = etree.XMLParser(resolve_entities=False, no_network=True, load_dtd=False)
    try:
        root = etree.fromstring(data, parser)
    except etree.XMLSyntaxError as exc:
        line, column = exc.position
        msg = " ".join(_LXML_WHERE.sub("", (exc.msg or "").strip()).split())
        if "encoding" in msg:
            msg = (f"{msg}: not UTF-8 text (or not the encoding its XML declaration names); "
                   "save the file as UTF-8")
        raise b.error(f"{member}line {line} column {column}", f"invalid XML: {msg}") from None
    if etree.QName(root).localname != "kml":
        raise b.error(f"{member}line {root.sourceline}",
                      f"expected a <kml> document, got <{etree.QName(root).localname}>")
    return root


def _read(b: Builder, data: bytes, member: str) -> None:
    root = _root(b, data, member)
    namespace = etree.QName(root).namespace
    ns = f"{{{namespace}}}" if namespace else ""
    name_spaces = {**kml_config.NAME_SPACES, **({"kml": ns} if ns else {})}
    for n, element in enumerate(root.iter(f"{ns}Placemark"), start=1):
        name = (element.findtext(f"{ns}name") or "").strip()
        where = f"Placemark {name!r}" if name else f"Placemark {n} (line {element.sourceline})"
        with b.at(where):
            for c in element.iter(f"{ns}coordinates"):
                _check_coordinates(c.text or "")
            try:
                placemark = Placemark.class_from_element(ns=ns, name_spaces=name_spaces,
                                                         element=element, strict=True)
            except (FastKMLError, ValueError, TypeError) as exc:
                raise Problem(f"invalid KML: {_reason(exc)}") from None
            folders = [(f.findtext(f"{ns}name") or "")
                       for f in element.iterancestors(f"{ns}Folder")]
            _placemark(b, where, n, placemark, name, folders)


def _reason(exc: Exception) -> str:
    """fastkml's ``Error parsing '<tag ...>...</tag>' in '...'; expected: T.\n detail`` as
    ``<tag>: detail`` (its XML quotes are long and say nothing the line does not)."""
    text = str(exc)
    tag = _FASTKML_TAG.match(text)
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    if tag and len(lines) > 1:
        return f"<{tag.group(1)}>: {lines[-1]}"
    return lines[0][:160] if lines else type(exc).__name__


def _check_coordinates(raw: str) -> None:
    """KML's ``lon,lat[,alt]`` tuples, checked here to name the bad value (fastkml's message
    quotes the XML)."""
    tuples = raw.split()
    if not tuples:
        raise Problem("coordinates: empty")
    for t in tuples:
        values = t.split(",")
        if len(values) not in (2, 3):
            raise Problem(f"coordinates: {t!r}: expected longitude,latitude[,altitude]")
        for v in values:
            try:
                float(v)
            except ValueError:
                raise Problem(f"coordinates: {v!r} is not a number") from None


def _fields(placemark: Placemark, name: str) -> dict[str, Any]:
    fields: dict[str, Any] = {}
    data = placemark.extended_data
    for element in data.elements if data is not None else ():
        pairs = [(element.name, element.value)] if isinstance(element, Data) else \
            [(d.name, d.value) for d in element.data] if isinstance(element, SchemaData) else []
        for key, value in pairs:
            if key is None:
                continue
            if key in fields:
                raise Problem(f"ExtendedData: {key!r} is given twice")
            fields[key] = value or ""
    check_names(list(fields), _PROPERTIES, "ExtendedData name")
    if placemark.id:
        fields["id"] = placemark.id
    if name:
        fields["name"] = name
    return fields


def _placemark(b: Builder, where: str, n: int, placemark: Placemark, name: str,
               folders: list[str]) -> None:
    fields = _fields(placemark, name)
    geometry = placemark.kml_geometry
    marked = point_kind(fields)
    if isinstance(geometry, Point) and marked == "vehicle":
        b.skip(where, "a vehicle's position (ExtendedData kind \"vehicle\"): not a task")
    elif isinstance(geometry, Point):
        if fields.get("fence"):
            raise Problem("fence: a Point is no fence (only a Polygon)")
        coords = geometry.kml_coordinates.coords if geometry.kml_coordinates else []
        if len(coords) != 1:
            raise Problem(f"a Point has one position, got {len(coords)}")
        lon, lat, *z = (float(v) for v in coords[0])
        alt = z[0] if z and geometry.altitude_mode == AltitudeMode.relative_to_ground else None
        if marked == "rally" or (marked is None and any("rally" in f.lower() for f in folders)):
            rally_from_fields(b, fields, lat_deg=lat, lon_deg=lon, alt_rel_m=alt, hint=_HINT)
        else:
            task_from_fields(b, where, fields, lat_deg=lat, lon_deg=lon, alt_rel_m=alt,
                             id_fallback=f"K{n}", hint=_HINT)
    elif isinstance(geometry, Polygon) or (
            isinstance(geometry, MultiGeometry) and geometry.kml_geometries
            and all(isinstance(g, Polygon) for g in geometry.kml_geometries)):
        style = placemark.style_url.url if placemark.style_url and placemark.style_url.url \
            else ""
        kind: Literal["exclusion", "inclusion"] = (
            fence_kind(fields["fence"]) if fields.get("fence") else
            "inclusion" if any("inclusion" in s.lower() for s in (name, *folders, style))
            else "exclusion")
        polygons = [geometry] if isinstance(geometry, Polygon) else geometry.kml_geometries
        for k, polygon in enumerate(polygons):
            at = where if isinstance(geometry, Polygon) else f"{where} polygon {k}"
            with b.at(at):
                b.polygon(at, kind, _ring(polygon), closed=True, name=name, hint=_HINT)
    elif geometry is None:
        b.skip(where, "a Placemark without a geometry: not a task or a fence")
    else:
        inner = sorted({type(g).__name__ for g in geometry.kml_geometries}) \
            if isinstance(geometry, MultiGeometry) else []
        what = f"a MultiGeometry of {', '.join(inner)}" if inner else f"a {type(geometry).__name__}"
        b.skip(where, f"{what}: not a task or a fence (tasks are Points, each in its own "
                      "Placemark; fences are Polygons)")


def _ring(polygon: Any) -> list[tuple[float, float]]:
    if polygon.inner_boundaries:
        raise Problem("a fence is one ring: holes (innerBoundaryIs) are not supported")
    outer = polygon.outer_boundary
    ring = outer.kml_geometry if outer is not None else None
    if ring is None or not ring.kml_coordinates:
        raise Problem("a Polygon without an outerBoundaryIs ring")
    return [(float(c[1]), float(c[0])) for c in ring.kml_coordinates.coords]
