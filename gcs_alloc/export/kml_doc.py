"""A plan snapshot as a KML document (OGC KML 2.2, written with ``fastkml``), for Google Earth and
the GIS tools that read KML.

What this is for: the same plan as the GeoJSON export, in folders: one ``Folder`` per vehicle
(``vehicle <sysid>``) with its position (Placemark ``vehicle <sysid>``), its route (a LineString,
Placemark ``route of vehicle <sysid>``) and its tasks in route order (Placemarks named
``<order>. <task name>``), then a ``Folder`` ``unassigned tasks``, then (when the decision had
fences) a ``Folder`` ``fences`` with a Polygon Placemark per fence (its ``ExtendedData`` ``fence``
says exclusion or inclusion, as ``gcs_alloc.sources`` reads it back; a circle is written as a
polygon round it), then (when the daemon had rally points) a ``Folder`` ``rally`` with a Point
Placemark per rally point (``rally <n>``; ``ExtendedData`` ``kind`` ``rally`` and ``alt_rel_m``),
which ``gcs_alloc.sources`` reads back as rally points, not tasks. Every task Placemark carries its figures as ``ExtendedData`` (``id``,
``alt_rel_m``, ``service_s``, ``vehicle``, ``order``, ``done``, and ``vehicle_types`` such as
``copter;vtol`` where the task names the kinds that may do it). The route follows the
pass-through waypoints of the vehicle's mission (the ways round the fences).
Coordinates are longitude, latitude on the ground (clamped): KML's
altitude modes know the ground and the sea, not the vehicle's home.

What it must not do: write files.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Final

import pygeoif.geometry as geo
from fastkml import Data, Document, ExtendedData, Folder, Placemark, kml

from gcs_alloc.export.geojson_doc import PRECISION
from gcs_alloc.export.snapshot import PlanSnapshot, TaskAt, VehicleAt, fence_ring

__all__ = ["FENCES_FOLDER", "RALLY_FOLDER", "UNASSIGNED_FOLDER", "kml_document"]

UNASSIGNED_FOLDER: Final = "unassigned tasks"
FENCES_FOLDER: Final = "fences"
RALLY_FOLDER: Final = "rally"
_XML_DECLARATION: Final = '<?xml version="1.0" encoding="UTF-8"?>\n'


def _lon_lat(lon_deg: float, lat_deg: float) -> tuple[float, float]:
    """Rounded to 1e-7 degree (MAVLink's degE7, about 1 cm), as the GeoJSON export is."""
    return round(lon_deg, PRECISION), round(lat_deg, PRECISION)


def _text(value: object) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    return str(value)


def _data(pairs: Iterable[tuple[str, object]]) -> ExtendedData:
    return ExtendedData(elements=[Data(name=k, value=_text(v)) for k, v in pairs])


def _task_placemark(task: TaskAt) -> Placemark:
    name = task.name if task.order is None else f"{task.order}. {task.name}"
    state = "done" if task.done else "open"
    alt = "" if task.alt_rel_m is None else f", {task.alt_rel_m:g} m above home"
    return Placemark(
        name=name, description=f"task {task.id} ({state}{alt})",
        geometry=geo.Point(*_lon_lat(task.lon_deg, task.lat_deg)),
        extended_data=_data((("id", task.id), ("alt_rel_m", task.alt_rel_m),
                             ("service_s", task.service_s),
                             ("vehicle", task.sysid), ("order", task.order),
                             ("done", task.done))
                            + ((("vehicle_types", ";".join(task.vehicle_types)),)
                               if task.vehicle_types else ())))


def _vehicle_folder(vehicle: VehicleAt, tasks: dict[str, TaskAt],
                    path: list[tuple[float, float]]) -> Folder:
    features: list[Placemark] = []
    here = None if vehicle.lon_deg is None or vehicle.lat_deg is None \
        else _lon_lat(vehicle.lon_deg, vehicle.lat_deg)
    if here is not None:
        features.append(Placemark(
            name=f"vehicle {vehicle.sysid}", geometry=geo.Point(*here),
            description=f"vehicle {vehicle.sysid} at {vehicle.position_t_s:.1f} s"
            + ("" if vehicle.alt_msl_m is None else f", {vehicle.alt_msl_m:.1f} m AMSL"),
            extended_data=_data((("kind", "vehicle"), ("vehicle", vehicle.sysid),
                                 ("alt_msl_m", vehicle.alt_msl_m)))))
    route = [tasks[t] for t in vehicle.route if t in tasks]
    line = [_lon_lat(lon, lat) for lon, lat in path]
    if len(line) >= 2:
        features.append(Placemark(
            name=f"route of vehicle {vehicle.sysid}", geometry=geo.LineString(line),
            description=" > ".join(t.id for t in route),
            extended_data=_data((("vehicle", vehicle.sysid),
                                 ("tasks", " ".join(t.id for t in route))))))
    features.extend(_task_placemark(t) for t in route)
    return Folder(name=f"vehicle {vehicle.sysid}", features=features)


def kml_document(snapshot: PlanSnapshot, *, name: str = "gcs-alloc plan") -> str:
    """The KML text of ``snapshot`` (UTF-8, with its XML declaration)."""
    tasks = {t.id: t for t in snapshot.tasks}
    folders = [_vehicle_folder(v, tasks, snapshot.path_of(v)) for v in snapshot.vehicles]
    routed = {t for v in snapshot.vehicles for t in v.route}
    folders.append(Folder(name=UNASSIGNED_FOLDER, features=[
        _task_placemark(t) for t in snapshot.tasks if t.id not in routed]))
    if snapshot.fences:
        folders.append(Folder(name=FENCES_FOLDER, features=[
            Placemark(name=f.name or f"fence {k}", description=f"{f.kind} fence",
                      geometry=geo.Polygon([_lon_lat(lon, lat) for lat, lon in fence_ring(f)]),
                      extended_data=_data((("fence", f.kind),)))
            for k, f in enumerate(snapshot.fences, start=1)]))
    if snapshot.rally:
        folders.append(Folder(name=RALLY_FOLDER, features=[
            Placemark(name=f"rally {k}", description=f"rally point, {r.alt_rel_m:g} m above home",
                      geometry=geo.Point(*_lon_lat(r.lon_deg, r.lat_deg)),
                      extended_data=_data((("kind", "rally"), ("alt_rel_m", r.alt_rel_m))))
            for k, r in enumerate(snapshot.rally, start=1)]))
    doc = Document(name=name, description=(
        f"decision {snapshot.decision_id} (at {snapshot.decision_t_s:.1f} s), the plan at "
        f"{snapshot.at_s:.1f} s after the log's start"), features=folders)
    return _XML_DECLARATION + kml.KML(features=[doc]).to_string(prettyprint=True)
