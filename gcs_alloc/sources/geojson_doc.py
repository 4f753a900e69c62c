"""GeoJSON (RFC 7946) files, as geojson.io and GIS tools write them: Points as tasks (or, marked
``kind: "rally"``, rally points), Polygons marked ``fence`` as fences.

Rules:

- The file is a FeatureCollection, or a single Feature. Each feature is checked with the
  ``geojson`` package (``GeoJSON.to_instance``, ``errors()``). Positions are read from the JSON
  itself, because that package rounds coordinates to 6 decimals (about 0.1 m).
- Positions are ``[longitude, latitude]`` or ``[longitude, latitude, altitude]``: longitude
  first.
- A Point feature is a task. Its properties: ``id`` (else the Feature's own ``id``, else
  ``name``, else ``P<index + 1>``), ``name``, ``alt_rel_m`` (metres above home; else the Point's
  third coordinate, read as metres above home, not RFC 7946's height above the ellipsoid; else the
  reader's default), ``sigma_m``, ``service_s``, ``priority``, ``required``, ``vehicle_types``. A ``priority`` with no
  ``required`` makes the task optional, flown only when that costs less than its priority (what
  :class:`~gcs_alloc.daemon.settings.GeoTask` means by one); ``required: true`` with a priority is
  an error, and so is ``required: false`` without one. Numbers may be JSON numbers or strings
  holding one (some editors store every property as text).
- A Point whose property ``kind`` is ``"rally"`` is a rally point, as ``gcs-alloc export
  --format geojson`` writes them: its altitude above home is ``alt_rel_m``, else the Point's
  third coordinate, else 0 (on the ground); a task's own properties (``priority``, ``sigma_m``,
  ``service_s``, ``required``) on it are an error.
- A Point whose property ``kind`` is ``"vehicle"`` is a vehicle's position, as
  ``gcs-alloc export --format geojson`` writes it beside the tasks: skipped, with a line.
  (``kind`` is matched in any case; ``"task"``, or none, is a task.)
- A Polygon or MultiPolygon feature with property ``"fence": "exclusion"`` or ``"inclusion"`` is
  a fence (one per polygon), named by its ``name`` (else its id). Its ring must be closed (the last
  position repeats the first), with at least 3 distinct vertices and no crossing edges; holes
  (interior rings) are refused. A Polygon without ``fence`` is skipped, and so are LineStrings,
  MultiPoints and features without a geometry, each with a line in ``skipped``.
- Other properties are ignored (geojson.io adds ``marker-color``, ``stroke``, ...), except one
  close to a known name (``prority``): that is an error, so a typo never drops a value.
"""

from __future__ import annotations

from typing import Any

import geojson

from gcs_alloc.sources._build import (
    TASK_FIELDS,
    Builder,
    Problem,
    check_names,
    fence_kind,
    json_document,
    label,
    number,
    point_kind,
    present,
    rally_from_fields,
    task_from_fields,
    text,
)

__all__ = ["read_geojson"]

_PROPERTIES = (*TASK_FIELDS, "fence", "kind")
_HINT = " (GeoJSON positions are [longitude, latitude]: swapped?)"
_GEOMETRIES = ("Point", "MultiPoint", "LineString", "MultiLineString", "Polygon",
               "MultiPolygon", "GeometryCollection")


def read_geojson(b: Builder, data: bytes) -> None:
    doc = json_document(b, data)
    if not isinstance(doc, dict):
        raise b.error("JSON", "expected a GeoJSON object (a FeatureCollection or a Feature)")
    if doc.get("fileType") == "Plan":
        raise b.error("fileType", "this is a QGroundControl plan: name the file .plan")
    kind = doc.get("type")
    if kind == "FeatureCollection":
        features = doc.get("features")
        if not isinstance(features, list):
            raise b.error("features", "expected an array of features")
        for i, feature in enumerate(features):
            _feature(b, f"features[{i}]", feature, i)
    elif kind == "Feature":
        _feature(b, "feature", doc, 0)
    else:
        wrap = " (wrap the geometry in a Feature)" if kind in _GEOMETRIES else ""
        raise b.error("type", f"expected \"FeatureCollection\" or \"Feature\", got "
                              f"{label(kind)}{wrap}")


def _position(key: str, raw: object) -> tuple[float, float, float | None]:
    """A GeoJSON position as (lat, lon, alt or None)."""
    if not isinstance(raw, list) or len(raw) not in (2, 3):
        raise Problem(f"{key}: expected [longitude, latitude] or [longitude, latitude, "
                      f"altitude], got {label(raw)}")
    lon, lat = number(f"{key} longitude", raw[0], text=False), \
        number(f"{key} latitude", raw[1], text=False)
    return lat, lon, (number(f"{key} altitude", raw[2], text=False) if len(raw) == 3 else None)


def _validate(feature: dict[str, Any], kind: str) -> None:
    """The geojson package's checks, for what the reading above did not already refuse."""
    try:
        errors = geojson.GeoJSON.to_instance(feature, strict=True).errors()
    except (ValueError, TypeError, AttributeError, KeyError) as exc:
        raise Problem(f"not a valid GeoJSON feature: {exc}") from None
    if errors:
        raise Problem(f"invalid GeoJSON {kind}: {errors}")


def _feature(b: Builder, base: str, feature: object, index: int) -> None:
    if not isinstance(feature, dict) or feature.get("type") != "Feature":
        raise b.error(base, "expected a Feature object")
    props = feature.get("properties")
    if props is None:
        props = {}
    if not isinstance(props, dict):
        raise b.error(base, f"properties: expected an object, got {label(props)}")
    fields = dict(props)
    if present(fields, "id") is None and feature.get("id") is not None:
        fields["id"] = feature["id"]
    where = base
    with b.at(base):
        if present(fields, "id") is not None:
            where = f"{base} (id {text('id', fields['id'])!r})"
        elif present(fields, "name") is not None:
            where = f"{base} (name {text('name', fields['name'])!r})"
    with b.at(where):
        check_names(list(props), _PROPERTIES, "property")
        geometry = feature.get("geometry")
        if geometry is None:
            b.skip(where, "a feature without a geometry: not a task or a fence")
            return
        if not isinstance(geometry, dict):
            raise Problem(f"geometry: expected an object, got {label(geometry)}")
        kind = geometry.get("type")
        if kind not in _GEOMETRIES:
            raise Problem(f"geometry: type {label(kind)} is not a GeoJSON geometry (one of "
                          f"{', '.join(_GEOMETRIES)})")
        coordinates = geometry.get("coordinates")
        fence = present(fields, "fence")
        if kind == "Point" and point_kind(fields) == "vehicle":
            b.skip(where, "a vehicle's position (kind \"vehicle\"): not a task")
        elif kind == "Point":
            if fence is not None:
                raise Problem("fence: a Point is no fence (only a Polygon or a MultiPolygon)")
            lat, lon, alt = _position("coordinates", coordinates)
            if point_kind(fields) == "rally":
                rally_from_fields(b, fields, lat_deg=lat, lon_deg=lon, alt_rel_m=alt,
                                  hint=_HINT)
            else:
                task_from_fields(b, where, fields, lat_deg=lat, lon_deg=lon, alt_rel_m=alt,
                                 id_fallback=f"P{index + 1}", hint=_HINT)
        elif kind in ("Polygon", "MultiPolygon"):
            if fence is None:
                b.skip(where, f"a {kind} without a \"fence\" property (exclusion or inclusion): "
                              "not a fence")
            else:
                _fences(b, where, kind, coordinates, fence_kind(fence), fields)
        else:
            what = kind if isinstance(kind, str) else "geometry"
            b.skip(where, f"a {what}: not a task or a fence (tasks are Points, fences are "
                          "Polygons)")
        _validate(feature, str(kind))


def _fences(b: Builder, where: str, kind: str, coordinates: object,
            fence: Any, fields: dict[str, Any]) -> None:
    polygons = [coordinates] if kind == "Polygon" else coordinates
    if not isinstance(polygons, list):
        raise Problem(f"coordinates: expected an array of polygons, got {label(polygons)}")
    name = text("name", present(fields, "name") or present(fields, "id") or "")
    for k, rings in enumerate(polygons):
        at = where if kind == "Polygon" else f"{where} polygon {k}"
        with b.at(at):
            if not isinstance(rings, list) or not rings or not isinstance(rings[0], list):
                raise Problem(f"coordinates: expected an array of linear rings, got "
                              f"{label(rings)}")
            if len(rings) > 1:
                raise Problem("a fence is one ring: holes (interior rings) are not supported")
            vertices = [_position(f"position {n}", p)[:2] for n, p in enumerate(rings[0])]
            b.polygon(at, fence, vertices, closed=True, name=name, hint=_HINT)
