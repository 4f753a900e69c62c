"""Foxglove's well-known messages, built from what the daemon knows: the plan on the Map panel, the
fleet in the 3D panel, daemon events in the Log panel.

What this is for: pure builders of JSON messages whose schemas are Foxglove's own, vendored
verbatim from foxglove-sdk (``schemas/jsonschema/*.json``, in ``foxglove_schemas/`` beside this
module, :mod:`gcs_alloc.mcaplog.foxglove_schemas`). The SDK's Python types (``foxglove.messages``) encode to protobuf, and
this log is JSON throughout (every channel ``json``/``jsonschema``, read back and validated by
``reader``), so the JSON Schemas are used as they are and the tests check each message against
them and against the SDK's own types (``tests/unit/test_mcaplog_foxglove.py``).

* :func:`plan_geojson` - ``foxglove.GeoJSON`` of one decision: tasks (points, and their 1σ and
  2σ ellipses when uncertain), each vehicle's mean position with the 1σ and 2σ ellipses of its
  horizontal covariance (polygons in lat/lon), and an assignment line vehicle → task.
* :func:`scene_update` - ``foxglove.SceneUpdate`` in the local ENU frame :data:`ENU_FRAME_ID`:
  tasks, vehicles (their covariance ellipsoids, in the frame ``vehicle_<sysid>``, so they move
  with the vehicle's transform) and assignment lines; :func:`assignment_line_update` redraws one
  line as its vehicle moves.
* :func:`frame_transforms` - ``foxglove.FrameTransforms``: :data:`ENU_FRAME_ID` → ``vehicle_N``
  (translation only: the vehicle frame keeps the ENU axes, which is what its covariance and its
  ``foxglove.LocationFix`` are on).
* :func:`log_message` - ``foxglove.Log`` of a daemon event, its level from the kind
  (:func:`event_level`).
* :func:`covariance_type` - the ``position_covariance_type`` a covariance source deserves.

What it must not do: read clocks (every timestamp is given, int nanoseconds of wall time), write
files, import foxglove-sdk (the live view alone does, and only when it is enabled), or decide
what is logged when.
"""

from __future__ import annotations

import functools
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from enum import IntEnum
from typing import Any, Final

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gcs_alloc.errors import InputError
from gcs_alloc.geo import LocalFrame
from gcs_alloc.mcaplog.topics import PositionCovarianceType
from gcs_alloc.telemetry.state import CovarianceSource

__all__ = [
    "ENU_FRAME_ID",
    "LogLevel",
    "PlanTask",
    "PlanVehicle",
    "assignment_line_update",
    "covariance_type",
    "ellipse_ring_enu_m",
    "ellipse_rings_enu_m",
    "event_level",
    "frame_transforms",
    "log_message",
    "plan_geojson",
    "scene_update",
    "vehicle_colour",
    "vehicle_frame_id",
]

ENU_FRAME_ID: Final = "local_enu"
"""The local ENU frame the allocation works in (its origin is the daemon's frame origin)."""


#: Chi-square quantiles are not used: "1σ" and "2σ" are the contours at one and two standard
#: deviations (in 2-D they hold 39 % and 86 % of a Gaussian; in 3-D 20 % and 74 %), as drawn.
SIGMAS: Final = (1, 2)
ELLIPSE_POINTS: Final = 24

# One colour per vehicle id, the same in every message and on every map (tab10).
_PALETTE: Final = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2",
                   "#7f7f7f", "#bcbd22", "#17becf")
_TASK_COLOUR: Final = "#444444"
_DONE_COLOUR: Final = "#9e9e9e"


class LogLevel(IntEnum):
    """foxglove.LogLevel."""

    UNKNOWN = 0
    DEBUG = 1
    INFO = 2
    WARNING = 3
    ERROR = 4
    FATAL = 5


#: Event kinds that mean something went wrong or needs the operator (the rest are INFO).
_EVENT_LEVELS: Final[Mapping[str, LogLevel]] = {
    "vehicle_held": LogLevel.WARNING,
    "upload_failed": LogLevel.WARNING,
    "start_failed": LogLevel.WARNING,
    "start_refused": LogLevel.WARNING,
    "job_failed": LogLevel.WARNING,
    "mission_read_failed": LogLevel.WARNING,
    "vehicle_rebooted": LogLevel.WARNING,
    "link_reconnected": LogLevel.WARNING,
    "sysid_conflict": LogLevel.ERROR,
    "error": LogLevel.ERROR,
}


def event_level(kind: str) -> LogLevel:
    """The Log panel's level of a daemon event kind: WARNING for holds and failures, ERROR for a
    shared system id or an error, INFO otherwise."""
    return _EVENT_LEVELS.get(kind, LogLevel.INFO)


def _time(timestamp_ns: int) -> dict[str, int]:
    if isinstance(timestamp_ns, bool) or not isinstance(timestamp_ns, int) or timestamp_ns < 0:
        raise InputError(f"timestamp_ns must be a non-negative int, got {timestamp_ns!r}")
    sec, nsec = divmod(timestamp_ns, 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def log_message(*, timestamp_ns: int, kind: str, message: str,
                name: str = "gcs-alloc") -> dict[str, Any]:
    """A ``foxglove.Log`` of one daemon event: ``"<kind>: <message>"`` at :func:`event_level`."""
    return {"timestamp": _time(timestamp_ns), "level": int(event_level(kind)),
            "message": f"{kind}: {message}", "name": name, "file": kind, "line": 0}


def covariance_type(source: str, cov_enu_m2: ArrayLike) -> PositionCovarianceType:
    """``foxglove.LocationFix.position_covariance_type`` for a covariance from ``source``.

    KNOWN for GLOBAL_POSITION_INT_COV (a full matrix) and for ODOMETRY when it has cross terms;
    DIAGONAL_KNOWN for per-axis figures (GPS_RAW_INT h_acc/v_acc, ESTIMATOR_STATUS, and PX4's
    ODOMETRY, which sends the variances only); APPROXIMATED for HDOP/VDOP times a user range
    error, and for the configured default; UNKNOWN for a source this module does not know.
    """
    try:
        src = CovarianceSource(source)
    except ValueError:
        return PositionCovarianceType.UNKNOWN
    if src is CovarianceSource.GLOBAL_POSITION_INT_COV:
        return PositionCovarianceType.KNOWN
    if src is CovarianceSource.ODOMETRY:
        # c - diag(diag(c)) != 0 anywhere, in plain floats (x - x is NaN for x inf or NaN).
        rows = np.asarray(cov_enu_m2, dtype=float).tolist()
        known = any(x != 0.0 if i != j else not math.isfinite(x)
                    for i, row in enumerate(rows) for j, x in enumerate(row))
        return PositionCovarianceType.KNOWN if known else PositionCovarianceType.DIAGONAL_KNOWN
    if src in (CovarianceSource.GPS_RAW_INT_ACCURACY, CovarianceSource.ESTIMATOR_STATUS):
        return PositionCovarianceType.DIAGONAL_KNOWN
    return PositionCovarianceType.APPROXIMATED  # DOP x UERE, or the default


def vehicle_colour(sysid: int) -> str:
    """The vehicle's colour (``#rrggbb``), by system id: the same on every map and in 3D."""
    return _PALETTE[(int(sysid) - 1) % len(_PALETTE)]


def vehicle_frame_id(sysid: int) -> str:
    """The vehicle's frame: ``vehicle_<sysid>`` (its LocationFix's ``frame_id`` too)."""
    return f"vehicle_{int(sysid)}"


@functools.lru_cache(maxsize=256)
def _rgba_cached(colour: str, alpha: float) -> tuple[float, float, float, float]:
    return (round(int(colour[1:3], 16) / 255.0, 3), round(int(colour[3:5], 16) / 255.0, 3),
            round(int(colour[5:7], 16) / 255.0, 3), float(alpha))


def _rgba(colour: str, alpha: float) -> dict[str, float]:
    """A foxglove.Color of ``#rrggbb`` and ``alpha``."""
    r, g, b, a = _rgba_cached(colour, alpha)
    return {"r": r, "g": g, "b": b, "a": a}


# --- what a decision looked like -----------------------------------------------------------------


@dataclass(frozen=True, slots=True, kw_only=True)
class PlanVehicle:
    """A vehicle as one decision saw it: mean and covariance in the local ENU frame (m, m²), the
    task the plan gives it, and the figures of its pair: its expected cost, ``p_pair_optimal``
    (P(the best assignment for the true positions gives it this task), shown as "P(opt)") and
    ``p_cost_over`` (P(its cost exceeds (1 + cost_margin) × E[cost])); None when not known."""

    sysid: int
    enu_m: tuple[float, float, float]
    cov_enu_m2: tuple[tuple[float, ...], ...]
    task_id: str | None
    cov_source: str
    expected_cost: float | None = None
    p_pair_optimal: float | None = None
    p_cost_over: float | None = None
    #: With routes: its whole route (``task_id`` first); the map draws the rest of it.
    route: tuple[str, ...] = ()
    #: With batteries: its charge (%), and for its task or route P(it lands with its reserve)
    #: and the charge predicted at landing (%).
    battery_pct: float | None = None
    p_return_with_reserve: float | None = None
    end_pct: float | None = None

    def energy_text(self) -> str:
        """``battery 62 %, home with 41 % (P 0.99)``, as far as known ("" without a battery)."""
        if self.battery_pct is None:
            return ""
        text = f"battery {self.battery_pct:.0f} %"
        if self.end_pct is not None and self.p_return_with_reserve is not None:
            text += f", home with {self.end_pct:.0f} % (P {self.p_return_with_reserve:.2f})"
        return text


@dataclass(frozen=True, slots=True, kw_only=True)
class PlanTask:
    """A task as one decision saw it (``cov_enu_m2`` None: an exact position)."""

    id: str
    name: str
    enu_m: tuple[float, float, float]
    cov_enu_m2: tuple[tuple[float, ...], ...] | None
    done: bool


_UNIT_CIRCLE: Final = np.stack([np.cos(np.linspace(0.0, 2.0 * math.pi, ELLIPSE_POINTS + 1)),
                                np.sin(np.linspace(0.0, 2.0 * math.pi, ELLIPSE_POINTS + 1))],
                               axis=1)
_UNIT_CIRCLE[-1] = _UNIT_CIRCLE[0]  # closed exactly: GeoJSON wants the first and last equal


def ellipse_rings_enu_m(means_enu_m: ArrayLike, covs_enu_m2: ArrayLike,
                        k_sigma: float) -> NDArray[np.float64]:
    """The closed rings, shape (n, ``ELLIPSE_POINTS`` + 1, 3), of the ``k_sigma`` contours of
    the horizontal (east, north) blocks of ``covs_enu_m2`` (n, 3, 3) around ``means_enu_m``
    (n, 3), each at its mean's height. One batched eigendecomposition for all of them."""
    means = np.asarray(means_enu_m, dtype=float).reshape(-1, 3)
    h = np.asarray(covs_enu_m2, dtype=float).reshape(-1, 3, 3)[:, :2, :2]
    values, vectors = np.linalg.eigh(0.5 * (h + np.swapaxes(h, 1, 2)))
    axes = vectors * np.sqrt(np.clip(values, 0.0, None))[:, None, :]  # columns: 1σ semi-axes
    rings = np.empty((len(means), ELLIPSE_POINTS + 1, 3))
    rings[:, :, :2] = means[:, None, :2] + k_sigma * np.einsum("pj,nij->npi", _UNIT_CIRCLE, axes)
    rings[:, :, 2] = means[:, None, 2]
    return rings


def ellipse_ring_enu_m(mean_enu_m: ArrayLike, cov_enu_m2: ArrayLike,
                       k_sigma: float) -> NDArray[np.float64]:
    """:func:`ellipse_rings_enu_m` of one mean and covariance: shape (points + 1, 3)."""
    means = np.asarray(mean_enu_m, dtype=float).reshape(1, 3)
    covs = np.asarray(cov_enu_m2, dtype=float).reshape(1, 3, 3)
    ring: NDArray[np.float64] = ellipse_rings_enu_m(means, covs, k_sigma)[0]
    return ring


def _polygon_style(colour: str, k: int) -> dict[str, Any]:
    return {"color": colour, "weight": 2 if k == 1 else 1, "opacity": 0.9,
            "fillColor": colour, "fillOpacity": 0.25 if k == 1 else 0.08}


def _rings_lon_lat(frame: LocalFrame, centres_enu_m: Sequence[Sequence[float]],
                   covs_enu_m2: Sequence[Any], k_sigma: float) -> list[list[list[float]]]:
    """The ``k_sigma`` rings of ``covs_enu_m2`` around ``centres_enu_m`` as GeoJSON rings of
    [lon, lat]: the centres converted exactly, the points of each ring as small offsets from its
    centre (``LocalFrame.offsets_to_geodetic``)."""
    rings = ellipse_rings_enu_m(centres_enu_m, covs_enu_m2, k_sigma)
    centres = np.asarray(centres_enu_m, dtype=float).reshape(-1, 3)
    lat0, lon0, _ = frame.to_geodetic_many(centres)
    lat, lon = LocalFrame.offsets_to_geodetic(lat0[:, None], lon0[:, None],
                                              rings[:, :, 0] - centres[:, None, 0],
                                              rings[:, :, 1] - centres[:, None, 1])
    out: list[list[list[float]]] = np.round(np.stack([lon, lat], axis=2), 7).tolist()
    return out


def _points_lon_lat(frame: LocalFrame, points_enu_m: Sequence[Sequence[float]]
                    ) -> list[list[float]]:
    lat, lon, _ = frame.to_geodetic_many(np.asarray(points_enu_m, dtype=float).reshape(-1, 3))
    out: list[list[float]] = np.round(np.stack([lon, lat], axis=1), 7).tolist()
    return out


def _feature(kind: str, coordinates: Any, properties: dict[str, Any]) -> dict[str, Any]:
    return {"type": "Feature", "geometry": {"type": kind, "coordinates": coordinates},
            "properties": properties}


def _dumps(features: Sequence[dict[str, Any]]) -> str:
    """``features`` as JSON array items, no brackets."""
    return json.dumps(features, separators=(",", ":"), allow_nan=False, ensure_ascii=False)[1:-1]


@functools.lru_cache(maxsize=1024)
def _task_sigma_json(frame: LocalFrame, task: PlanTask) -> str:
    """A task's 1σ and 2σ polygons: the same from one decision to the next, so made once."""
    if task.cov_enu_m2 is None:
        return ""
    colour = _DONE_COLOUR if task.done else _TASK_COLOUR
    return _dumps([_feature("Polygon", [_rings_lon_lat(frame, [task.enu_m], [task.cov_enu_m2], k)[0]],
                            {"kind": "task_sigma", "id": task.id, "sigma": k,
                             "name": f"task {task.id} {k}σ", "style": _polygon_style(colour, k)})
                   for k in SIGMAS])


def plan_geojson(frame: LocalFrame, vehicles: Sequence[PlanVehicle], tasks: Sequence[PlanTask],
                 *, decision_id: int) -> dict[str, Any]:
    """The ``foxglove.GeoJSON`` message of one decision (see the module docstring).

    Every feature has ``properties.kind`` (``task``, ``task_sigma``, ``vehicle``,
    ``vehicle_sigma``, ``assignment``, with routes ``route``: the rest of it, dashed), a ``name``
    (the Map panel's tooltip) and a Leaflet-style
    ``style`` (colour per vehicle id); sigma polygons carry ``sigma`` (1 or 2). Coordinates are
    [lon, lat] in degrees, rounded to 1e-7 (~1 cm).
    """
    points = _points_lon_lat(frame, [t.enu_m for t in tasks] + [v.enu_m for v in vehicles])
    task_at = {t.id: points[i] for i, t in enumerate(tasks)}
    assigned = {v.task_id: v.sysid for v in vehicles if v.task_id is not None}
    features = []
    for t in tasks:
        colour = _DONE_COLOUR if t.done else _TASK_COLOUR
        features.append(_feature("Point", task_at[t.id], {
            "kind": "task", "id": t.id, "name": f"{t.name} ({t.id})", "done": t.done,
            "vehicle": assigned.get(t.id), "style": {"color": colour}}))
    rings = {k: _rings_lon_lat(frame, [v.enu_m for v in vehicles],
                               [v.cov_enu_m2 for v in vehicles], k) if vehicles else []
             for k in SIGMAS}
    for i, v in enumerate(vehicles):
        colour = vehicle_colour(v.sysid)
        here = points[len(tasks) + i]
        for k in SIGMAS:
            features.append(_feature("Polygon", [rings[k][i]], {
                "kind": "vehicle_sigma", "sysid": v.sysid, "sigma": k,
                "name": f"vehicle {v.sysid} {k}σ ({v.cov_source})",
                "style": _polygon_style(colour, k)}))
        energy = v.energy_text()
        features.append(_feature("Point", here, {
            "kind": "vehicle", "sysid": v.sysid, "task": v.task_id, "cov_source": v.cov_source,
            **({"battery_pct": v.battery_pct, "p_return_with_reserve": v.p_return_with_reserve,
                "end_pct": v.end_pct} if v.battery_pct is not None else {}),
            "name": f"vehicle {v.sysid} → {v.task_id or '-'}" + (f"; {energy}" if energy else ""),
            "style": {"color": colour}}))
        if v.task_id is not None and v.task_id in task_at:
            p_opt = "" if v.p_pair_optimal is None else f", P(opt) {v.p_pair_optimal:.2f}"
            features.append(_feature("LineString", [here, task_at[v.task_id]], {
                "kind": "assignment", "sysid": v.sysid, "task": v.task_id,
                "expected_cost": v.expected_cost, "p_pair_optimal": v.p_pair_optimal,
                "p_cost_over": v.p_cost_over,
                "name": f"vehicle {v.sysid} → {v.task_id}{p_opt}",
                "style": {"color": colour, "weight": 3, "opacity": 0.9}}))
        rest = [task_at[t] for t in v.route if t in task_at]
        if len(rest) > 1:  # the route beyond its first task
            features.append(_feature("LineString", rest, {
                "kind": "route", "sysid": v.sysid, "route": list(v.route),
                "name": f"vehicle {v.sysid} route {' > '.join(v.route)}",
                "style": {"color": colour, "weight": 2, "opacity": 0.7, "dashArray": "6 4"}}))
    parts = [p for p in (*(_task_sigma_json(frame, t) for t in tasks), _dumps(features)) if p]
    return {"geojson": '{"type":"FeatureCollection","features":[' + ",".join(parts)
            + '],"properties":{"decision_id":' + str(int(decision_id)) + "}}"}


# --- the 3D panel --------------------------------------------------------------------------------

_IDENTITY: Final = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}


def _vec(x: Sequence[float]) -> dict[str, float]:
    """A foxglove.Vector3 / Point3, to the millimetre (short JSON)."""
    return {"x": round(float(x[0]), 3), "y": round(float(x[1]), 3), "z": round(float(x[2]), 3)}


def _quaternion(r: NDArray[np.float64]) -> dict[str, float]:
    """The unit quaternion of a proper rotation matrix (Shepperd's method)."""
    m = r
    tr = float(m[0, 0] + m[1, 1] + m[2, 2])
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = (0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s)
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = ((m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s)
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = ((m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = ((m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s)
    w, x, y, z = (round(float(c), 6) for c in q)
    return {"x": x, "y": y, "z": z, "w": w}


def _ellipsoid_axes(covs_m2: Sequence[Any]) -> list[tuple[NDArray[np.float64], dict[str, float]]]:
    """(standard deviations along the principal axes, their orientation) of each 3x3 covariance,
    from one batched eigendecomposition."""
    if not covs_m2:
        return []
    c = np.asarray(covs_m2, dtype=float).reshape(-1, 3, 3)
    values, vectors = np.linalg.eigh(0.5 * (c + np.swapaxes(c, 1, 2)))
    flip = np.linalg.det(vectors) < 0
    vectors[flip, :, 2] = -vectors[flip, :, 2]  # rotations, not reflections
    sd = np.sqrt(np.clip(values, 0.0, None))
    return [(sd[i], _quaternion(vectors[i])) for i in range(len(c))]


def _ellipsoids(centre_m: Sequence[float], axes: tuple[NDArray[np.float64], dict[str, float]],
                colour: str) -> list[dict[str, Any]]:
    """Spheres scaled and turned into the 1σ and 2σ ellipsoids of a covariance (its axes)."""
    sd, orientation = axes
    out = []
    for k, alpha in zip(SIGMAS, (0.35, 0.12), strict=True):
        size = np.maximum(2.0 * k * sd, 0.05)  # an exact axis is still drawn, thinly
        out.append({"pose": {"position": _vec(centre_m), "orientation": orientation},
                    "size": _vec(size.tolist()), "color": _rgba(colour, alpha)})
    return out


def _text(position_m: Sequence[float], text: str, colour: str) -> dict[str, Any]:
    return {"pose": {"position": _vec(position_m), "orientation": _IDENTITY},
            "billboard": True, "font_size": 14.0, "scale_invariant": True,
            "color": _rgba(colour, 1.0), "text": text}


def _entity(*, timestamp: dict[str, int], frame_id: str, entity_id: str, frame_locked: bool = False,
            metadata: Mapping[str, str] | None = None, **primitives: list[dict[str, Any]]
            ) -> dict[str, Any]:
    entity: dict[str, Any] = {
        "timestamp": timestamp, "frame_id": frame_id, "id": entity_id,
        "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": frame_locked,
        "metadata": [{"key": k, "value": v} for k, v in (metadata or {}).items()],
        "arrows": [], "cubes": [], "spheres": [], "cylinders": [], "lines": [],
        "triangles": [], "texts": [], "models": []}
    entity.update(primitives)
    return entity


def _line(timestamp: dict[str, int], sysid: int, *points_enu_m: Sequence[float],
          entity: str | None = None, thickness: float = 3.0, alpha: float = 0.9
          ) -> dict[str, Any]:
    """A line strip through ``points_enu_m`` (the assignment: vehicle to task; a route)."""
    colour = vehicle_colour(sysid)
    return _entity(
        timestamp=timestamp, frame_id=ENU_FRAME_ID, entity_id=entity or f"assignment/{sysid}",
        lines=[{"type": 0, "pose": {"position": _vec((0, 0, 0)), "orientation": _IDENTITY},
                "thickness": thickness, "scale_invariant": True,
                "points": [_vec(p) for p in points_enu_m], "color": _rgba(colour, alpha),
                "colors": [], "indices": []}])


def scene_update(*, timestamp_ns: int, vehicles: Sequence[PlanVehicle],
                 tasks: Sequence[PlanTask]) -> dict[str, Any]:
    """The ``foxglove.SceneUpdate`` of one decision: everything drawn before is deleted, then

    * ``task/<id>`` in :data:`ENU_FRAME_ID`: a cube at the task, its 1σ/2σ ellipsoids, its name;
    * ``vehicle/<sysid>`` in ``vehicle_<sysid>`` (frame-locked: it follows the vehicle's
      transform): the 1σ/2σ ellipsoids of the decision's covariance and a label;
    * ``assignment/<sysid>`` in :data:`ENU_FRAME_ID`: a line from the vehicle to its task;
    * with routes, ``route/<sysid>``: a thinner line through the rest of its route.

    A vehicle's label carries its battery and its chance of coming home, with batteries.
    """
    ts = _time(timestamp_ns)
    task_enu = {t.id: t.enu_m for t in tasks}
    uncertain = [t for t in tasks if t.cov_enu_m2 is not None]
    axes = iter(_ellipsoid_axes([t.cov_enu_m2 for t in uncertain]
                                + [v.cov_enu_m2 for v in vehicles]))
    entities = []
    for t in tasks:
        colour = _DONE_COLOUR if t.done else _TASK_COLOUR
        entities.append(_entity(
            timestamp=ts, frame_id=ENU_FRAME_ID, entity_id=f"task/{t.id}",
            metadata={"task": t.id, "done": str(t.done).lower()},
            cubes=[{"pose": {"position": _vec(t.enu_m), "orientation": _IDENTITY},
                    "size": _vec((2.0, 2.0, 2.0)), "color": _rgba(colour, 0.9)}],
            spheres=[] if t.cov_enu_m2 is None else _ellipsoids(t.enu_m, next(axes), colour),
            texts=[_text((t.enu_m[0], t.enu_m[1], t.enu_m[2] + 3.0),
                         f"{t.id}{' (done)' if t.done else ''}", colour)]))
    for v in vehicles:
        colour = vehicle_colour(v.sysid)
        label = f"{v.sysid} → {v.task_id or '-'}"
        if v.p_pair_optimal is not None:
            label += f" (P(opt) {v.p_pair_optimal:.2f})"
        if energy := v.energy_text():
            label += f"\n{energy}"
        entities.append(_entity(
            timestamp=ts, frame_id=vehicle_frame_id(v.sysid), entity_id=f"vehicle/{v.sysid}",
            frame_locked=True, metadata={"sysid": str(v.sysid), "cov_source": v.cov_source},
            spheres=_ellipsoids((0.0, 0.0, 0.0), next(axes), colour),
            texts=[_text((0.0, 0.0, 4.0), label, colour)]))
        if v.task_id is not None and v.task_id in task_enu:
            entities.append(_line(ts, v.sysid, v.enu_m, task_enu[v.task_id]))
        rest = [task_enu[t] for t in v.route if t in task_enu]
        if len(rest) > 1:  # the route beyond its first task, thinner
            entities.append(_line(ts, v.sysid, *rest, entity=f"route/{v.sysid}",
                                  thickness=1.5, alpha=0.6))
    return {"deletions": [{"timestamp": ts, "type": 1, "id": ""}], "entities": entities}


def assignment_line_update(*, timestamp_ns: int, sysid: int, from_enu_m: Sequence[float],
                           to_enu_m: Sequence[float] | None) -> dict[str, Any]:
    """A ``foxglove.SceneUpdate`` that redraws ``assignment/<sysid>`` from where the vehicle is
    now to its task (``to_enu_m`` None: the vehicle has no task, the line is deleted)."""
    ts = _time(timestamp_ns)
    if to_enu_m is None:
        return {"deletions": [{"timestamp": ts, "type": 0, "id": f"assignment/{sysid}"}],
                "entities": []}
    return {"deletions": [], "entities": [_line(ts, sysid, from_enu_m, to_enu_m)]}


def frame_transforms(*, timestamp_ns: int,
                     positions_enu_m: Mapping[int, Sequence[float]]) -> dict[str, Any]:
    """``foxglove.FrameTransforms``: :data:`ENU_FRAME_ID` → ``vehicle_<sysid>`` for each vehicle
    (translation = its position in the local ENU frame, rotation identity)."""
    ts = _time(timestamp_ns)
    return {"transforms": [
        {"timestamp": ts, "parent_frame_id": ENU_FRAME_ID, "child_frame_id": vehicle_frame_id(s),
         "translation": _vec(p), "rotation": _IDENTITY}
        for s, p in sorted(positions_enu_m.items())]}
