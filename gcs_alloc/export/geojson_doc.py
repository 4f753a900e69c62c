"""A plan snapshot as one GeoJSON FeatureCollection (RFC 7946), checked with the ``geojson``
package before it is handed back.

What this is for: the whole plan on any map (QGIS, geojson.io, Foxglove's Map panel):

* each task a Point, ``properties``: ``kind: "task"``, ``id``, ``name``, ``alt_rel_m`` (m above
  home, null: unknown), ``service_s``, ``vehicle`` (the sysid whose route holds it, null:
  unassigned), ``order`` (its place in that route, from 1), ``done``, and ``vehicle_types`` (the
  kinds that may do it, as the task file named them) where it names some;
* each vehicle's route a LineString from where the vehicle was through its tasks in route order,
  by the pass-through waypoints its mission holds (the ways round the fences), ``kind: "route"``,
  ``vehicle``, ``tasks`` (their ids in order); a route needs two positions, so a vehicle whose
  position is unknown starts at its first task (and one with a single task and no position has no
  line);
* each vehicle's position a Point, ``kind: "vehicle"``, ``vehicle``, ``alt_msl_m``, ``t_s``;
* each fence a Polygon, ``kind: "fence"``, ``fence: "exclusion"|"inclusion"``, ``name``: what
  ``gcs_alloc.sources`` reads as a fence, so the file given back as a ``tasks_file`` gives the
  same tasks and fences (a circle is written as a polygon round it,
  :data:`~gcs_alloc.export.snapshot.CIRCLE_SIDES` sides);
* each rally point a Point, ``kind: "rally"``, ``name`` (``rally <n>``, from 1), ``alt_rel_m``:
  what ``gcs_alloc.sources`` reads back as a rally point, not a task.

Positions are [longitude, latitude] in degrees, to 7 decimals (what MAVLink's degE7 carries).

What it must not do: write files.
"""

from __future__ import annotations

import json
from typing import Any, Final

import geojson

from gcs_alloc.export.snapshot import ExportError, PlanSnapshot, fence_ring

__all__ = ["PRECISION", "geojson_document"]

PRECISION: Final = 7
"""Decimals of a coordinate (1e-7 degree, about 1 cm: MAVLink's degE7)."""


def _point(lon: float, lat: float) -> geojson.Point:
    return geojson.Point((lon, lat), precision=PRECISION)


def geojson_document(snapshot: PlanSnapshot) -> dict[str, Any]:
    """The FeatureCollection of ``snapshot`` (tasks, routes, vehicles, fences, rally points),
    as plain JSON data.

    Raises
    ------
    ExportError
        The collection is not valid GeoJSON (``geojson``'s ``errors()`` say why).
    """
    places = {t.id: (t.lon_deg, t.lat_deg) for t in snapshot.tasks}
    features = [geojson.Feature(geometry=_point(t.lon_deg, t.lat_deg), properties={
        "kind": "task", "id": t.id, "name": t.name, "alt_rel_m": t.alt_rel_m,
        "service_s": t.service_s, "vehicle": t.sysid, "order": t.order, "done": t.done}
        | ({"vehicle_types": list(t.vehicle_types)} if t.vehicle_types else {}))
        for t in snapshot.tasks]
    for v in snapshot.vehicles:
        here = None if v.lon_deg is None or v.lat_deg is None else (v.lon_deg, v.lat_deg)
        line = snapshot.path_of(v)
        if len(line) >= 2:
            features.append(geojson.Feature(
                geometry=geojson.LineString(line, precision=PRECISION),
                properties={"kind": "route", "vehicle": v.sysid,
                            "tasks": [t for t in v.route if t in places]}))
        if here is not None:
            features.append(geojson.Feature(geometry=_point(*here), properties={
                "kind": "vehicle", "vehicle": v.sysid, "name": f"vehicle {v.sysid}",
                "alt_msl_m": v.alt_msl_m, "t_s": v.position_t_s}))
    for f in snapshot.fences:
        ring = [(lon, lat) for lat, lon in fence_ring(f)]
        features.append(geojson.Feature(
            geometry=geojson.Polygon([[*ring, ring[0]]], precision=PRECISION),
            properties={"kind": "fence", "fence": f.kind, "name": f.name,
                        "radius_m": f.radius_m}))
    features.extend(geojson.Feature(geometry=_point(r.lon_deg, r.lat_deg), properties={
        "kind": "rally", "name": f"rally {k}", "alt_rel_m": r.alt_rel_m})
        for k, r in enumerate(snapshot.rally, start=1))
    collection = geojson.FeatureCollection(features)
    if not collection.is_valid:
        raise ExportError(f"the plan is not valid GeoJSON: {collection.errors()}")
    try:
        text = geojson.dumps(collection, allow_nan=False)
    except ValueError as exc:  # a NaN or infinite coordinate, which is_valid lets through
        raise ExportError(f"the plan is not valid GeoJSON: {exc}") from exc
    out: dict[str, Any] = json.loads(text)
    return out
