"""Fence geometry in the local ENU frame: where a task may be, and the shortest way round.

What this is for: a set of exclusion zones (keep out) and inclusion zones (stay in), polygons or
circles in metres East/North of a :class:`gcs_alloc.geo.LocalFrame`, with a safety margin. It
says why a point cannot be flown (:meth:`FenceSet.refusal`), whether a straight leg breaks a
fence (:meth:`FenceSet.crosses`), and the shortest leg that keeps the margin
(:meth:`FenceSet.path`, :meth:`FenceSet.length_m`, :meth:`FenceSet.lengths_m` for all pairs).

What it must not do: read files, clocks or MAVLink (the fences arrive already in the local frame;
converting geodetic fences is the caller's), or decide what to do with a refused task.

Theory of operation. Every fence is turned into two polygons once, in the constructor:

* the *guard*, what a point or leg must keep out of (or, for an inclusion zone, inside): an
  exclusion polygon grown by the margin with mitred corners, a circle's circumscribed 32-gon of
  radius+margin, an inclusion polygon shrunk by the margin, a circle's inscribed 32-gon of
  radius-margin. Each contains the exact Minkowski band (round corners), so a leg that keeps out
  of the guards keeps at least the margin from every fence, and up to ~0.5 % (circles) or
  ``margin * (sqrt(2) - 1)`` (a right-angle corner) more;
* the *waypoint polygon*, the guard grown (shrunk) by a further 10 µm, so that a waypoint on its
  boundary lies strictly outside (inside) the guard.

A guard's edge belongs to the margin: a point on it is refused, a leg that touches it crosses.

The waypoint polygons of the exclusions are unioned (overlaps merge, an enclosed pocket becomes
a hole) and cut from the intersection of the inclusion zones'; the reflex corners of what is left
(the free space) are the visibility graph's nodes. Shortest paths among polygons bend only at
such corners, along lines tangent to the obstacle at both ends, so the graph keeps only those
edges (a numpy test of the corners' neighbours before any geometry), checks each remaining edge
against the guards with shapely's prepared predicates, and solves all node pairs once with
Dijkstra. A query then tests the straight legs first (most pairs); only a blocked pair joins its
endpoints to the nodes they see and takes the best node pair through the precomputed distances.

Inclusion zones: a point must be inside *every* one (MAVLink's rule for one inclusion group).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Final, Literal

import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray
from scipy.sparse import csr_matrix  # type: ignore[import-untyped]
from scipy.sparse.csgraph import shortest_path  # type: ignore[import-untyped]

from gcs_alloc.errors import InputError

if TYPE_CHECKING:  # the settings import the supervisor, which imports this module
    from gcs_alloc.daemon.settings import Fence
    from gcs_alloc.geo import LocalFrame

__all__ = ["FenceRules", "FenceSet", "FenceShape", "shape_from_json", "shape_to_json", "to_shapes"]

CIRCLE_SIDES: Final = 32
"""Sides of the polygon that stands for a circle (circumscribed for exclusion, inscribed for
inclusion): its corners are 1/cos(pi/32) - 1 = 0.48 % beyond the circle's band."""

_MITRE_LIMIT: Final = 2.0  # a corner sharper than ~60 degrees is bevelled at 2 x margin
_CLEARANCE_M: Final = 1e-5  # how far the waypoints lie beyond the guards
_COLLINEAR: Final = 1e-9  # |sin| of the turn below which a ring vertex is not a corner
_PAIR_CHUNK: Final = 4096  # blocked pairs per step of the node-pair search (memory bound)
_NODE_PAIRS: Final = 1 << 18  # node pairs per step of building the graph (memory bound)

FenceKind = Literal["exclusion", "inclusion"]
Point2 = tuple[float, float]


@dataclass(frozen=True, slots=True, kw_only=True)
class FenceShape:
    """One fence in the local frame: a polygon or a circle, metres East/North of the origin.

    Give either ``polygon`` (at least 3 vertices, first not repeated, not self-intersecting) or
    ``center`` and ``radius_m``. :class:`FenceSet` validates it and names it in its errors and
    refusals by ``name`` (or its position in the sequence, ``#2``, where the name is empty).

    Examples
    --------
    >>> FenceShape.from_vertices("exclusion", [(0, 0), (10, 0), (10, 10)], name="mast").polygon
    ((0.0, 0.0), (10.0, 0.0), (10.0, 10.0))
    >>> FenceShape.from_circle("inclusion", (0, 0), 500, name="site").radius_m
    500.0
    """

    kind: FenceKind
    polygon: tuple[Point2, ...] = ()
    center: Point2 | None = None
    radius_m: float | None = None
    name: str = ""

    @classmethod
    def from_vertices(cls, kind: FenceKind, vertices: ArrayLike, *, name: str = "") -> FenceShape:
        """A polygon fence from any (n, 2) array-like of (east_m, north_m) vertices."""
        v = np.asarray(vertices, dtype=np.float64)
        if v.ndim != 2 or v.shape[1] != 2:
            raise InputError(f"fence {name!r}: vertices must have shape (n, 2), got {v.shape}")
        return cls(kind=kind, polygon=tuple((float(e), float(n)) for e, n in v), name=name)

    @classmethod
    def from_circle(cls, kind: FenceKind, center: ArrayLike, radius_m: float, *,
                    name: str = "") -> FenceShape:
        """A circular fence from its centre (east_m, north_m) and radius."""
        c = np.asarray(center, dtype=np.float64)
        if c.shape != (2,):
            raise InputError(f"fence {name!r}: center must be (east_m, north_m), got {c.shape}")
        return cls(kind=kind, center=(float(c[0]), float(c[1])), radius_m=float(radius_m),
                   name=name)


def to_shapes(frame: LocalFrame, fences: Sequence[Fence]) -> tuple[FenceShape, ...]:
    """The geodetic fences (``DaemonSettings.fences``) in ``frame``: each polygon vertex by
    vertex, a circle's centre likewise (its radius is metres already). The altitude is the
    frame's own: fences are horizontal."""
    out = []
    for f in fences:
        if f.polygon:
            en = [frame.to_enu_m(lat, lon, frame.alt_m)[:2] for lat, lon in f.polygon]
            out.append(FenceShape.from_vertices(f.kind, en, name=f.name))
        else:
            assert f.center is not None and f.radius_m is not None  # Fence checks one of two
            c = frame.to_enu_m(f.center[0], f.center[1], frame.alt_m)[:2]
            out.append(FenceShape.from_circle(f.kind, c, f.radius_m, name=f.name))
    return tuple(out)


def shape_to_json(shape: FenceShape) -> dict[str, Any]:
    """A fence in the local frame as the log keeps it (floats kept exactly by JSON)."""
    out: dict[str, Any] = {"kind": shape.kind, "name": shape.name}
    if shape.polygon:
        out["polygon_m"] = [list(v) for v in shape.polygon]
    else:
        assert shape.center is not None
        out["center_m"] = list(shape.center)
        out["radius_m"] = shape.radius_m
    return out


def shape_from_json(data: Any) -> FenceShape:
    """:func:`shape_to_json` read back (raises InputError naming what is wrong)."""
    if not isinstance(data, dict) or data.get("kind") not in ("exclusion", "inclusion"):
        raise InputError(f"fence: expected an object with kind exclusion|inclusion, got {data!r}")
    name = str(data.get("name", ""))
    if data.get("polygon_m"):
        return FenceShape.from_vertices(data["kind"], data["polygon_m"], name=name)
    if "center_m" in data and "radius_m" in data:
        return FenceShape.from_circle(data["kind"], data["center_m"], float(data["radius_m"]),
                                      name=name)
    raise InputError(f"fence {name!r}: neither polygon_m nor center_m and radius_m")


@dataclass(frozen=True, slots=True)
class _Zone:
    """A validated fence and its two polygons (see the module notes)."""

    kind: FenceKind
    label: str  # "'airport'", or "#2" for an unnamed fence
    core: shapely.Geometry  # the fence itself (a circle's exact test uses center/radius)
    center: NDArray[np.float64] | None
    radius_m: float
    guard: shapely.Geometry  # prepared
    waypoints: shapely.Geometry
    bound: tuple[float, float, float]  # a circle (east_m, north_m, radius_m) around the guard

    def contains_core(self, p: NDArray[np.float64]) -> bool:
        """Whether the point is inside the fence itself (its boundary included)."""
        if self.center is not None:
            return float(np.hypot(*(p - self.center))) <= self.radius_m
        return bool(shapely.intersects(shapely.points(p), self.core))


def _regular_polygon(center: NDArray[np.float64], radius_m: float) -> shapely.Geometry:
    angles = 2.0 * np.pi * np.arange(CIRCLE_SIDES) / CIRCLE_SIDES
    return shapely.polygons(center + radius_m * np.c_[np.cos(angles), np.sin(angles)])


def _bound(geometry: shapely.Geometry) -> tuple[float, float, float]:
    """A circle that holds the geometry: its bounding box's centre, the farthest vertex."""
    xy = shapely.get_coordinates(geometry)
    if not len(xy):
        return 0.0, 0.0, -1.0
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    c = 0.5 * (lo + hi)
    return float(c[0]), float(c[1]), float(np.max(np.hypot(*(xy - c).T))) * (1 + 1e-9) + 1e-9


def _near(a: NDArray[np.float64], b: NDArray[np.float64],
          bound: tuple[float, float, float]) -> NDArray[np.bool_]:
    """Which legs a[i] -> b[i] come within the bounding circle: the others cannot touch what
    it holds (a numpy test that spares shapely most legs)."""
    c = np.array(bound[:2])
    d = b - a
    dd = np.einsum("ij,ij->i", d, d)
    t = np.clip(np.einsum("ij,ij->i", c - a, d) / np.where(dd > 0.0, dd, 1.0), 0.0, 1.0)
    gap = c - (a + t[:, None] * d)
    out: NDArray[np.bool_] = np.einsum("ij,ij->i", gap, gap) <= bound[2] ** 2
    return out


def _offset(polygon: shapely.Geometry, distance_m: float) -> shapely.Geometry:
    """The polygon grown (shrunk, distance < 0) with mitred corners."""
    if abs(distance_m) < 1e-9:  # GEOS returns an empty polygon for a tiny distance
        return polygon
    return shapely.buffer(polygon, distance_m, join_style="mitre", mitre_limit=_MITRE_LIMIT)


def _meets(legs: NDArray[np.object_], target: shapely.Geometry) -> NDArray[np.bool_]:
    """``shapely.intersects(legs, target)``, as distance <= 0: the same answer (GEOS's distance
    is 0 exactly where segments meet) in a third of the time for legs against small polygons."""
    out: NDArray[np.bool_] = shapely.dwithin(legs, target, 0.0)
    return out


def _label(index: int, shape: FenceShape) -> str:
    return repr(shape.name) if shape.name else f"#{index}"


def _finite(value: float | None) -> bool:
    return value is not None and math.isfinite(value)


def _zone(index: int, shape: FenceShape, margin_m: float) -> _Zone:
    """Validate one fence and build its guard and waypoint polygons; InputError names it."""
    if not isinstance(shape, FenceShape):
        raise InputError(f"fence #{index}: expected a FenceShape, got {type(shape).__name__}")
    label = _label(index, shape)
    where = f"fence {label}"
    if shape.kind not in ("exclusion", "inclusion"):
        raise InputError(f"{where}: kind must be 'exclusion' or 'inclusion', got {shape.kind!r}")
    is_circle = shape.center is not None or shape.radius_m is not None
    if is_circle == bool(shape.polygon):
        raise InputError(f"{where}: give either polygon or center and radius_m, not "
                         f"{'both' if is_circle else 'neither'}")
    grow = margin_m if shape.kind == "exclusion" else -margin_m
    clear = grow + (_CLEARANCE_M if shape.kind == "exclusion" else -_CLEARANCE_M)
    if is_circle:
        if shape.center is None or shape.radius_m is None:
            raise InputError(f"{where}: a circle needs both center and radius_m")
        center = np.asarray(shape.center, dtype=np.float64)
        radius_m = float(shape.radius_m)
        if center.shape != (2,) or not np.all(np.isfinite(center)):
            raise InputError(f"{where}: center must be two finite numbers, got {shape.center!r}")
        if not _finite(radius_m) or radius_m <= 0.0:
            raise InputError(f"{where}: radius_m must be finite and > 0, got {shape.radius_m!r}")
        core = _regular_polygon(center, radius_m)  # for drawing only; tests use the radius
        # Exclusion: circumscribed (its edges touch radius+margin); inclusion: inscribed.
        scale = 1.0 / math.cos(math.pi / CIRCLE_SIDES) if shape.kind == "exclusion" else 1.0
        empty = shapely.Polygon()
        guard = (_regular_polygon(center, (radius_m + grow) * scale)
                 if radius_m + grow > 0.0 else empty)
        waypoints = (_regular_polygon(center, (radius_m + clear) * scale)
                     if radius_m + clear > 0.0 else empty)
        shapely.prepare(guard)
        return _Zone(shape.kind, label, core, center, radius_m, guard, waypoints, _bound(guard))
    v = np.asarray(shape.polygon, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 2:
        raise InputError(f"{where}: polygon must be (east_m, north_m) pairs, got shape {v.shape}")
    if not np.all(np.isfinite(v)):
        raise InputError(f"{where}: polygon has a non-finite coordinate")
    if len(v) > 1 and np.array_equal(v[0], v[-1]):
        v = v[:-1]  # a closed ring, as KML writes it: the same polygon
    if len(np.unique(v, axis=0)) < 3:
        raise InputError(f"{where}: a polygon needs at least 3 distinct vertices, got "
                         f"{len(np.unique(v, axis=0))}")
    spread = v - v[0]
    far = spread[np.argmax(np.einsum("ij,ij->i", spread, spread))]  # off the line v[0]-far?
    if np.max(np.abs(far[0] * spread[:, 1] - far[1] * spread[:, 0])) <= 1e-12 * (far @ far):
        raise InputError(f"{where}: the polygon has no area (its vertices are collinear)")
    core = shapely.polygons(v)
    if not shapely.is_valid(core):
        raise InputError(f"{where}: the polygon crosses itself ({shapely.is_valid_reason(core)})")
    guard, waypoints = _offset(core, grow), _offset(core, clear)
    shapely.prepare(guard)
    return _Zone(shape.kind, label, core, None, 0.0, guard, waypoints, _bound(guard))


def _as_point(p: ArrayLike, name: str) -> NDArray[np.float64]:
    arr = np.asarray(p, dtype=np.float64)
    if arr.shape != (2,) or not np.all(np.isfinite(arr)):
        raise InputError(f"{name} must be two finite numbers (east_m, north_m), got {p!r}")
    return arr


def _reflex_corners(free: shapely.Geometry) -> tuple[NDArray[np.float64], NDArray[np.float64],
                                                     NDArray[np.float64]]:
    """The reflex corners of a free space's rings, each with its neighbours on the ring.

    ``free``'s rings must be oriented with the free side on their left; a reflex corner of the
    free space (a convex corner of an obstacle) is then a right turn. Returns (corners, previous,
    next), each of shape (k, 2).
    """
    corners: list[NDArray[np.float64]] = []
    prevs: list[NDArray[np.float64]] = []
    nexts: list[NDArray[np.float64]] = []
    for polygon in shapely.get_parts(free):
        if not isinstance(polygon, shapely.Polygon):
            continue
        for ring in [polygon.exterior, *polygon.interiors]:
            xy = np.asarray(ring.coords, dtype=np.float64)[:-1]
            keep = np.any(xy != np.roll(xy, 1, axis=0), axis=1)  # repeated vertices out
            xy = xy[keep]
            if len(xy) < 3:
                continue
            prev, nxt = np.roll(xy, 1, axis=0), np.roll(xy, -1, axis=0)
            e1, e2 = xy - prev, nxt - xy
            turn = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
            scale = np.hypot(e1[:, 0], e1[:, 1]) * np.hypot(e2[:, 0], e2[:, 1])
            reflex = turn < -_COLLINEAR * scale
            corners.append(xy[reflex])
            prevs.append(prev[reflex])
            nexts.append(nxt[reflex])
    if not corners:
        empty = np.zeros((0, 2))
        return empty, empty, empty
    return np.concatenate(corners), np.concatenate(prevs), np.concatenate(nexts)


def _tangent(x: NDArray[np.float64], corner: NDArray[np.float64], prev: NDArray[np.float64],
             nxt: NDArray[np.float64]) -> NDArray[np.bool_]:
    """Whether the line from each x through its corner leaves both ring neighbours on one side
    (a leg that arrives any other way cannot bend there on a shortest path). Rows broadcast."""
    d = corner - x
    a, b = prev - corner, nxt - corner
    c1 = d[..., 0] * a[..., 1] - d[..., 1] * a[..., 0]
    c2 = d[..., 0] * b[..., 1] - d[..., 1] * b[..., 0]
    scale = (np.einsum("...i,...i", d, d) * np.hypot(a[..., 0], a[..., 1])
             * np.hypot(b[..., 0], b[..., 1]))
    out: NDArray[np.bool_] = c1 * c2 >= -_COLLINEAR * scale
    return out


class FenceSet:
    """Exclusion and inclusion zones with a safety margin, in the local ENU frame (metres).

    Parameters
    ----------
    shapes : sequence of FenceShape
        The fences. Overlapping exclusion zones merge; a point must be inside every inclusion
        zone.
    margin_m : float, default 5.0
        The distance a task and every leg keep from each fence (finite, >= 0).

    Raises
    ------
    InputError
        A fence is not a valid shape (self-intersecting polygon, fewer than 3 vertices, radius
        <= 0, both or neither of polygon and circle): the message names it. Or the inclusion
        zones leave no room for the margin.

    Notes
    -----
    The margin is kept by polygons that contain the exact band (see the module notes): a point
    up to ``margin * (sqrt(2) - 1)`` beyond the margin from a right-angle corner, or 0.48 %
    beyond radius+margin from a circle, is refused too, and paths round corners are that much
    longer than the exact shortest. Two fences closer than twice the margin leave no way
    between them.

    Examples
    --------
    >>> fences = FenceSet([FenceShape.from_vertices(
    ...     "exclusion", [(-50, -50), (50, -50), (50, 50), (-50, 50)], name="hangar")], margin_m=5)
    >>> fences.refusal(0.0, 0.0)
    "inside exclusion zone 'hangar'"
    >>> fences.crosses((-100, 0), (100, 0)), fences.crosses((-100, 60), (100, 60))
    (True, False)
    >>> [tuple(round(c, 3) for c in p) for p in fences.path((-100, 10), (100, 10))]
    [(-55.0, 55.0), (55.0, 55.0)]
    """

    def __init__(self, shapes: Sequence[FenceShape], *, margin_m: float = 5.0) -> None:
        if not isinstance(margin_m, (int, float)) or not math.isfinite(margin_m) or margin_m < 0:
            raise InputError(f"margin_m must be finite and >= 0, got {margin_m!r}")
        self._shapes = tuple(shapes)
        self._margin_m = float(margin_m)
        self._zones = tuple(_zone(i, s, self._margin_m) for i, s in enumerate(self._shapes))
        self._exclusions = tuple(z for z in self._zones if z.kind == "exclusion")
        inclusions = [z for z in self._zones if z.kind == "inclusion"]

        # What every point and leg is checked against: the inclusions' guards intersected (the
        # region inside), and the obstacles: each exclusion's guard and the region's pockets,
        # prepared, one by one, each behind a bounding circle that spares shapely the far legs.
        self._inside: shapely.Geometry | None = None
        obstacles = [(z.guard, z.bound) for z in self._exclusions]
        if inclusions:
            names = ", ".join(z.label for z in inclusions)
            if any(shapely.is_empty(z.guard) for z in inclusions):
                empty = next(z for z in inclusions if shapely.is_empty(z.guard))
                raise InputError(f"fence {empty.label}: the inclusion zone leaves no room inside "
                                 f"a {self._margin_m:g} m margin")
            inside = shapely.intersection_all([z.guard for z in inclusions])
            if shapely.is_empty(inside) or shapely.area(inside) <= 0.0:
                raise InputError(f"the inclusion zones {names} have no common area inside a "
                                 f"{self._margin_m:g} m margin")
            shapely.prepare(inside)
            self._inside = inside
            # A leg between two points inside stays inside the (convex) hull, so it leaves the
            # region exactly where it meets a pocket, hull minus region: the pockets are
            # obstacles like the exclusions' guards, and a convex region has none.
            pockets = shapely.get_parts(shapely.difference(shapely.convex_hull(inside), inside))
            for pocket in pockets:
                shapely.prepare(pocket)
            obstacles += [(pocket, _bound(pocket)) for pocket in pockets
                          if shapely.area(pocket) > 0.0]
        self._obstacles = tuple(obstacles)

        # The waypoint polygons and the free space they leave (module notes).
        blocked = shapely.union_all([z.waypoints for z in self._exclusions])
        free_inside = (shapely.intersection_all([z.waypoints for z in inclusions])
                       if inclusions else None)
        if free_inside is not None:
            free = shapely.orient_polygons(shapely.difference(free_inside, blocked),
                                           exterior_cw=False)
        else:  # the complement of the obstacles: their exteriors clockwise, holes anticlockwise
            free = shapely.orient_polygons(blocked, exterior_cw=True)
        shapely.prepare(blocked)
        self._blocked_waypoints = blocked
        if free_inside is not None:
            shapely.prepare(free_inside)
        self._free_inside = free_inside
        corners, prev, nxt = _reflex_corners(free)
        ok = self._points_ok(corners) if len(corners) else np.zeros(0, dtype=bool)
        corners, prev, nxt = corners[ok], prev[ok], nxt[ok]
        corners, first = np.unique(corners, axis=0, return_index=True)
        self._nodes, self._prev, self._next = corners, prev[first], nxt[first]
        self._dist, self._pred = self._node_graph()

    # --- the checks ------------------------------------------------------------------------

    def _points_ok(self, xy: NDArray[np.float64]) -> NDArray[np.bool_]:
        """Which points (shape (n, 2)) are clear of every exclusion's guard and strictly inside
        the inclusions' (a guard's edge is the margin's: on it is in the margin)."""
        pts = shapely.points(xy)
        ok = np.ones(len(xy), dtype=bool)
        for z in self._exclusions:
            ok[ok] = ~shapely.intersects(pts[ok], z.guard)
        if self._inside is not None:
            ok[ok] = shapely.contains_properly(self._inside, pts[ok])
        return ok

    def _legs_clear(self, a: NDArray[np.float64], b: NDArray[np.float64], *,
                    ends_ok: bool = False) -> NDArray[np.bool_]:
        """Which straight legs a[i] -> b[i] (shapes (n, 2), endpoints distinct) touch no
        exclusion's guard and stay strictly inside the inclusions'; ``ends_ok``: every endpoint
        is known to pass :meth:`_points_ok`."""
        ok = np.ones(len(a), dtype=bool)
        if self._inside is not None and len(a) and not ends_ok:
            ok = (shapely.contains_properly(self._inside, shapely.points(a))
                  & shapely.contains_properly(self._inside, shapely.points(b)))
        near = [ok & _near(a, b, bound) for _, bound in self._obstacles]
        if not any(m.any() for m in near):
            return ok
        # Shapely only sees the legs that come near something.
        legs = np.empty(len(a), dtype=object)
        some = np.flatnonzero(np.logical_or.reduce(near))
        legs[some] = shapely.linestrings(np.stack([a[some], b[some]], axis=1))
        for (obstacle, _), test in zip(self._obstacles, near, strict=True):
            test &= ok
            ok[test] = ~_meets(legs[test], obstacle)
        return ok

    # --- the graph -------------------------------------------------------------------------

    def _node_graph(self) -> tuple[NDArray[np.float64], NDArray[np.int32]]:
        """Shortest distances and predecessors between all nodes, over the tangent edges."""
        k = len(self._nodes)
        if k == 0:
            return np.zeros((0, 0)), np.zeros((0, 0), dtype=np.int32)
        n, p, q = self._nodes, self._prev, self._next
        edges: list[tuple[NDArray[np.intp], NDArray[np.intp]]] = []
        rows = max(1, _NODE_PAIRS // k)  # node pairs a block at a time: bounded memory
        for start in range(0, k, rows):
            block = np.arange(start, min(k, start + rows))
            iu, ju = np.nonzero(block[:, None] < np.arange(k)[None, :])
            iu = block[iu]
            cand = _tangent(n[iu], n[ju], p[ju], q[ju]) & _tangent(n[ju], n[iu], p[iu], q[iu])
            iu, ju = iu[cand], ju[cand]
            clear = self._legs_clear(n[iu], n[ju], ends_ok=True)
            edges.append((iu[clear], ju[clear]))
        iu = np.concatenate([e[0] for e in edges])
        ju = np.concatenate([e[1] for e in edges])
        w = np.hypot(*(n[iu] - n[ju]).T)
        graph = csr_matrix((w, (iu, ju)), shape=(k, k))
        dist, pred = shortest_path(graph, method="D", directed=False, return_predecessors=True)
        return np.asarray(dist, dtype=np.float64), np.asarray(pred, dtype=np.int32)

    def _reach(self, xy: NDArray[np.float64]) -> NDArray[np.float64]:
        """(n, k): the straight distance from each point to each node it can fly to directly
        and might bend at, inf elsewhere. Points must be ok (:meth:`_points_ok`)."""
        n, k = len(xy), len(self._nodes)
        out = np.full((n, k), np.inf)
        if k == 0 or n == 0:
            return out
        # A point in the 10 µm between a guard and its waypoint polygon is outside the free
        # space the corners were taken from: every node it sees is a candidate.
        pts = shapely.points(xy)
        in_free = ~shapely.intersects(pts, self._blocked_waypoints)
        if self._free_inside is not None:
            in_free &= shapely.covered_by(pts, self._free_inside)
        ii, uu = np.divmod(np.arange(n * k), k)
        cand = _tangent(xy[ii], self._nodes[uu], self._prev[uu], self._next[uu]) | ~in_free[ii]
        cand &= np.any(xy[ii] != self._nodes[uu], axis=1)
        ii, uu = ii[cand], uu[cand]
        clear = self._legs_clear(xy[ii], self._nodes[uu], ends_ok=True)
        ii, uu = ii[clear], uu[clear]
        out[ii, uu] = np.hypot(*(xy[ii] - self._nodes[uu]).T)
        out[np.all(xy[:, None, :] == self._nodes[None, :, :], axis=2)] = 0.0  # a point on a node
        return out

    def _via(self, reach: NDArray[np.float64]) -> NDArray[np.float64]:
        """(n, k): the shortest distance from each point to each node through the graph."""
        out = np.full(reach.shape, np.inf)
        for i, row in enumerate(reach):
            seen = np.flatnonzero(np.isfinite(row))
            if len(seen):
                out[i] = np.min(row[seen, None] + self._dist[seen], axis=0)
        return out

    # --- the public queries ----------------------------------------------------------------

    @property
    def shapes(self) -> tuple[FenceShape, ...]:
        """The fences, as given."""
        return self._shapes

    @property
    def margin_m(self) -> float:
        """The distance kept from every fence, m."""
        return self._margin_m

    @property
    def waypoint_count(self) -> int:
        """How many corners the shortest paths may bend at (the visibility graph's nodes)."""
        return len(self._nodes)

    def refusal(self, east_m: float, north_m: float) -> str | None:
        """Why a task at this point cannot be flown, or None if it can.

        The first fence, in the order given, that refuses it: ``"inside exclusion zone
        'airport'"``, ``"within the 5 m margin of exclusion zone 'airport'"``, ``"outside the
        inclusion zone 'site'"``, ``"within the 5 m margin inside inclusion zone 'site'"`` (an
        unnamed fence is called by its position, ``#2``).
        """
        p = _as_point((east_m, north_m), "the point")
        pt = shapely.points(p)
        m = f"{self._margin_m:g}"
        for z in self._zones:
            if z.kind == "exclusion":
                if z.contains_core(p):
                    return f"inside exclusion zone {z.label}"
                if shapely.intersects(pt, z.guard):
                    return f"within the {m} m margin of exclusion zone {z.label}"
            else:
                if not z.contains_core(p):
                    return f"outside the inclusion zone {z.label}"
                if not shapely.contains_properly(z.guard, pt):
                    return f"within the {m} m margin inside inclusion zone {z.label}"
        return None

    def ways_out(self, points: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Where legs from each point may start, and how far that is: the point itself (0 m)
        when it is clear; for one in a margin or inside a zone (a vehicle that cut a corner by
        its waypoint's acceptance radius, drifted, or was there when a fence was drawn) the
        nearest point just outside every guard, flown to in a straight line first; NaN (and
        inf m) when no such point is found.

        Only for the legs' starts, where vehicles are: a task there is refused instead."""
        xy = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        out, dist = xy.copy(), np.zeros(len(xy))
        bad = np.flatnonzero(~self._points_ok(xy)) if len(xy) else np.zeros(0, dtype=np.intp)
        if not len(bad):
            return out, dist
        edges = []
        if not shapely.is_empty(self._blocked_waypoints):
            edges.append(shapely.boundary(self._blocked_waypoints))
        if self._free_inside is not None:
            edges.append(shapely.boundary(self._free_inside))
        for i in bad:
            p, best = xy[i], None
            for edge in edges:
                q = shapely.get_coordinates(shapely.shortest_line(shapely.points(p), edge))[1]
                step = q - p
                norm = float(np.hypot(*step))
                if norm > 0.0:  # a hair past the edge, away from where the point is
                    q = q + step / norm * _CLEARANCE_M
                    norm += _CLEARANCE_M
                if self._points_ok(q[None])[0] and (best is None or norm < best[1]):
                    best = (q, norm)
            if best is None:
                out[i], dist[i] = np.nan, np.inf
            else:
                out[i], dist[i] = best
        return out, dist

    def crosses(self, a: ArrayLike, b: ArrayLike) -> bool:
        """Whether the straight leg a -> b (points (east_m, north_m)) comes within the margin of
        an exclusion zone or of the edge of an inclusion zone (an endpoint refused included)."""
        pa, pb = _as_point(a, "a"), _as_point(b, "b")
        if np.array_equal(pa, pb):
            return not bool(self._points_ok(pa[None])[0])
        return not bool(self._legs_clear(pa[None], pb[None])[0])

    def path(self, a: ArrayLike, b: ArrayLike) -> tuple[Point2, ...] | None:
        """The shortest path a -> ... -> b that keeps the margin, as its intermediate waypoints.

        Returns
        -------
        tuple of (east_m, north_m), or None
            ``()`` when the straight leg is clear; the waypoints in flying order when the leg
            must go round; None when there is no way (a refused end, b cut off from a). A start
            ``a`` within a margin or a zone first goes its way out (:meth:`ways_out`).
        """
        pa, pb = _as_point(a, "a"), _as_point(b, "b")
        if not self._points_ok(pa[None])[0]:  # a start in a margin or a zone: out first
            (out,), _ = self.ways_out(pa[None])
            rest = None if np.isnan(out[0]) else self.path(out, pb)
            return None if rest is None else ((float(out[0]), float(out[1])), *rest)
        ends = np.stack([pa, pb])
        if not np.all(self._points_ok(ends)):
            return None
        if np.array_equal(pa, pb) or self._legs_clear(pa[None], pb[None], ends_ok=True)[0]:
            return ()
        if not len(self._nodes):
            return None
        reach = self._reach(ends)
        via_a = self._via(reach[:1])[0]
        total = via_a + reach[1]
        last = int(np.argmin(total))
        if not np.isfinite(total[last]):
            return None
        first = int(np.argmin(reach[0] + self._dist[:, last]))
        chain = [last]
        while chain[-1] != first:
            chain.append(int(self._pred[first, chain[-1]]))
        return tuple((float(e), float(n)) for e, n in self._nodes[chain[::-1]])

    def length_m(self, a: ArrayLike, b: ArrayLike) -> float:
        """The length of :meth:`path` a -> b in metres (the straight distance when it is clear,
        inf when there is no path)."""
        pa, pb = _as_point(a, "a"), _as_point(b, "b")
        return float(self.lengths_m(np.stack([pa, pb]))[0, 1])

    def lengths_between_m(self, a: ArrayLike, b: ArrayLike) -> NDArray[np.float64]:
        """(m, n): :meth:`length_m` from each point of ``a`` (m, 2) to each of ``b`` (n, 2);
        a start within a margin or a zone goes its way out first (:meth:`ways_out`)."""
        pa = np.asarray(a, dtype=np.float64).reshape(-1, 2)
        pb = np.asarray(b, dtype=np.float64).reshape(-1, 2)
        starts, out_m = self.ways_out(pa)
        found = np.isfinite(out_m)
        lengths = np.full((len(pa), len(pb)), np.inf)
        if found.any():
            s = starts[found]
            lengths[found] = self.lengths_m(np.concatenate([s, pb]))[: len(s), len(s):]
        return lengths + out_m[:, None]

    def lengths_m(self, points: ArrayLike) -> NDArray[np.float64]:
        """All-pairs path lengths, m.

        Parameters
        ----------
        points : array_like, shape (n, 2)
            (east_m, north_m) of each point.

        Returns
        -------
        numpy.ndarray, shape (n, n)
            ``out[i, j]`` is :meth:`length_m` of points i and j: the straight distance where the
            leg is clear, the way round where it is not, inf where there is none or either
            point is refused (its diagonal entry too). Symmetric.

        Notes
        -----
        Every straight leg is tested in one vectorised pass; only the points of blocked pairs
        are joined to the graph's nodes, and a blocked pair's length is the minimum over node
        pairs of (point to node) + (node to node) + (node to point).
        """
        xy = np.asarray(points, dtype=np.float64)
        if xy.ndim != 2 or xy.shape[1] != 2 or not np.all(np.isfinite(xy)):
            raise InputError(f"points must be a finite (n, 2) array, got shape {xy.shape}")
        n = len(xy)
        out = np.full((n, n), np.inf)
        ok = self._points_ok(xy) if n else np.zeros(0, dtype=bool)
        out[np.flatnonzero(ok), np.flatnonzero(ok)] = 0.0
        iu, ju = np.triu_indices(n, 1)
        both = ok[iu] & ok[ju]
        iu, ju = iu[both], ju[both]
        distinct = np.any(xy[iu] != xy[ju], axis=1)
        out[iu[~distinct], ju[~distinct]] = 0.0
        iu, ju = iu[distinct], ju[distinct]
        clear = self._legs_clear(xy[iu], xy[ju], ends_ok=True)
        out[iu[clear], ju[clear]] = np.hypot(*(xy[iu[clear]] - xy[ju[clear]]).T)
        bi, bj = iu[~clear], ju[~clear]
        if len(bi) and len(self._nodes):
            rows, inverse = np.unique(np.concatenate([bi, bj]), return_inverse=True)
            ri, rj = inverse[: len(bi)], inverse[len(bi):]
            reach = self._reach(xy[rows])
            via = self._via(reach)
            for s in range(0, len(bi), _PAIR_CHUNK):
                sl = slice(s, s + _PAIR_CHUNK)
                out[bi[sl], bj[sl]] = np.min(via[ri[sl]] + reach[rj[sl]], axis=1)
        lower = np.tril_indices(n, -1)
        out[lower] = out.T[lower]
        return out


@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class FenceRules:
    """The fences and what a leg that would cross one does (``FencePolicy.crossing``): what the
    allocation, the routes and the missions ask, and what the log keeps for replay.

    ``around``: a leg costs (and is flown along) its :meth:`FenceSet.path`; ``forbid``: a leg
    whose straight line crosses is not planned. Either way a leg with no way at all (an endpoint
    within the margin, a point cut off) is not planned.
    """

    fences: FenceSet
    crossing: Literal["around", "forbid"] = "around"
    #: The last :meth:`legs_m`, by its points: a decision asks it twice for the same legs (the
    #: supervisor for the pairs it may not plan, the cost model for the way round).
    _last: dict[bytes, tuple[NDArray[np.float64], NDArray[np.bool_]]] = field(
        default_factory=dict, init=False, repr=False)

    def refusals(self, points: Sequence[tuple[str, float, float]]) -> dict[str, str]:
        """Each (id, east_m, north_m) that :meth:`FenceSet.refusal` refuses, with why."""
        out = {}
        for ident, e, n in points:
            why = self.fences.refusal(e, n)
            if why is not None:
                out[ident] = why
        return out

    def legs_m(self, a: ArrayLike, b: ArrayLike) -> tuple[NDArray[np.float64],
                                                          NDArray[np.bool_]]:
        """From each point of ``a`` (m, 2) to each of ``b`` (n, 2): the extra metres a leg
        flies beyond the straight line (0 where it is clear, or with ``forbid``), and which legs
        may not be planned (no way, or crossing with ``forbid``): shapes (m, n)."""
        pa = np.asarray(a, dtype=np.float64).reshape(-1, 2)
        pb = np.asarray(b, dtype=np.float64).reshape(-1, 2)
        key = len(pa).to_bytes(8, "little") + pa.tobytes() + pb.tobytes()
        if key not in self._last:
            self._last.clear()
            self._last[key] = self._legs_m(pa, pb)
        extra, banned = self._last[key]
        return extra.copy(), banned.copy()

    def _legs_m(self, pa: NDArray[np.float64], pb: NDArray[np.float64]
                ) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        straight = np.hypot(pa[:, None, 0] - pb[None, :, 0], pa[:, None, 1] - pb[None, :, 1])
        ways = self.fences.lengths_between_m(pa, pb)
        banned = ~np.isfinite(ways)
        if self.crossing == "forbid":
            # A detour is longer than the straight leg by more than rounding: that leg crosses.
            # From a start in a margin, the leg after its way out is the one that must be clear.
            starts, out_m = self.fences.ways_out(pa)
            fine = np.isfinite(out_m)
            after = np.full_like(straight, np.inf)
            after[fine] = np.hypot(starts[fine, None, 0] - pb[None, :, 0],
                                   starts[fine, None, 1] - pb[None, :, 1])
            banned |= ways - out_m[:, None] > after * (1.0 + 1e-12) + 1e-9
            return np.zeros_like(straight), banned
        extra = np.where(banned, 0.0, np.maximum(ways - straight, 0.0))
        return extra, banned

    def path(self, a: ArrayLike, b: ArrayLike) -> tuple[Point2, ...]:
        """The waypoints a leg a -> b flies through (``()``: straight, or no way known, or
        ``forbid``, where a crossing leg is never planned)."""
        if self.crossing == "forbid":
            return ()
        return self.fences.path(a, b) or ()

    def to_json(self) -> dict[str, Any]:
        """What the log keeps: the shapes in the local frame, the margin, the crossing rule."""
        return {"margin_m": self.fences.margin_m, "crossing": self.crossing,
                "shapes": [shape_to_json(s) for s in self.fences.shapes]}

    @classmethod
    def from_json(cls, data: Any) -> FenceRules:
        """:meth:`to_json` read back (raises InputError naming what is wrong)."""
        if not isinstance(data, dict) or data.get("crossing") not in ("around", "forbid"):
            raise InputError(f"fences: expected margin_m, crossing around|forbid and shapes, "
                             f"got {data!r}")
        shapes = [shape_from_json(s) for s in data.get("shapes", ())]
        return cls(fences=FenceSet(shapes, margin_m=float(data["margin_m"])),
                   crossing=data["crossing"])
