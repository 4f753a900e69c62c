"""gcs_alloc.geofence: refusals, crossings and the shortest way round, against hand-computed
figures and an independent clearance check (shapely distances to the fences themselves)."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import shapely
from fuzzing import fuzz_settings
from hypothesis import given
from hypothesis import strategies as st

from gcs_alloc.errors import InputError
from gcs_alloc.geofence import CIRCLE_SIDES, FenceSet, FenceShape

Pt = tuple[float, float]


def square(half_m: float, kind: str = "exclusion", *, center: Pt = (0.0, 0.0),
           name: str = "") -> FenceShape:
    cx, cy = center
    return FenceShape.from_vertices(kind, [(cx - half_m, cy - half_m), (cx + half_m, cy - half_m),
                                           (cx + half_m, cy + half_m), (cx - half_m, cy + half_m)],
                                    name=name)


def rect(x0: float, y0: float, x1: float, y1: float, kind: str = "exclusion") -> FenceShape:
    return FenceShape.from_vertices(kind, [(x0, y0), (x1, y0), (x1, y1), (x0, y1)])


def polyline(a: Pt, b: Pt, via: tuple[Pt, ...]) -> list[Pt]:
    return [tuple(map(float, a)), *via, tuple(map(float, b))]  # type: ignore[list-item]


def polyline_length(points: list[Pt]) -> float:
    return sum(math.dist(p, q) for p, q in itertools.pairwise(points))


def sampled(points: list[Pt], per_leg: int = 200) -> np.ndarray:
    t = np.linspace(0.0, 1.0, per_leg)[:, None]
    return np.concatenate([np.asarray(p) + t * (np.asarray(q) - np.asarray(p))
                           for p, q in itertools.pairwise(points)])


# --- the way round, by hand ---------------------------------------------------------------


def test_a_square_between_a_and_b_is_passed_round_its_two_nearer_corners() -> None:
    fences = FenceSet([square(50.0, name="hangar")], margin_m=5.0)
    a, b = (-200.0, 0.0), (200.0, 10.0)
    via = fences.path(a, b)
    # The square grown by 5 m has corners at +-55; b is 10 m north, so the top is shorter.
    assert via is not None
    assert np.allclose(via, [(-55.0, 55.0), (55.0, 55.0)], atol=1e-4)
    expected = math.hypot(145.0, 55.0) + 110.0 + math.hypot(145.0, 45.0)
    assert fences.length_m(a, b) == pytest.approx(expected, rel=1e-6)
    assert polyline_length(polyline(a, b, via)) == pytest.approx(expected, rel=1e-6)
    assert fences.path(b, a) == via[::-1]


@pytest.mark.parametrize("start", [(-53.0, 20.0), (-40.0, 20.0)], ids=["in the margin", "inside"])
def test_a_vehicle_in_a_margin_or_a_zone_goes_out_by_the_nearest_way_first(start: Pt) -> None:
    """A vehicle that cut a corner into the margin (a waypoint's acceptance radius), or was
    inside when the fence was drawn, still has a way to every task: straight out, then round.
    (Found on the mock fleet: a vehicle 3 m into the margin lost its task to one 290 m away.)"""
    from gcs_alloc.geofence import FenceRules

    fences = FenceSet([square(50.0, name="hangar")], margin_m=5.0)
    b = (0.0, 200.0)  # north, beyond the square: out, then round its north-west corner
    assert fences.refusal(*start) is not None
    via = fences.path(start, b)
    assert via is not None and fences.refusal(*via[0]) is None
    assert via[0] == pytest.approx((-55.0, start[1]), abs=1e-4), "the nearest way out: west"
    line = polyline(start, b, via)
    for p, q in itertools.pairwise(line[1:]):
        assert not fences.crosses(p, q)
    [[length]] = fences.lengths_between_m([start], [b])
    assert length == pytest.approx(polyline_length(line), rel=1e-9)
    extra, banned = FenceRules(fences=fences).legs_m([start], [b])
    assert not banned[0, 0] and extra[0, 0] > 0.0
    assert len(via) == 2 and via[1] == pytest.approx((-55.0, 55.0), abs=1e-4)
    forbid = FenceRules(fences=fences, crossing="forbid")
    _, banned = forbid.legs_m([start], [b, (-100.0, 200.0)])
    assert banned.tolist() == [[True, False]], "forbid: the leg after the way out must be clear"


def test_overlapping_exclusions_are_passed_round_as_one() -> None:
    # [-50, 50] and [30, 130] overlap: together the box [-50, 130] x [-50, 50], grown by 5 m.
    fences = FenceSet([square(50.0), rect(30.0, -50.0, 130.0, 50.0)], margin_m=5.0)
    a, b = (-200.0, 0.0), (300.0, 10.0)
    via = fences.path(a, b)
    assert via is not None
    assert np.allclose(via, [(-55.0, 55.0), (135.0, 55.0)], atol=1e-4)
    expected = math.hypot(145.0, 55.0) + 190.0 + math.hypot(165.0, 45.0)
    assert fences.length_m(a, b) == pytest.approx(expected, rel=1e-6)


def test_a_gap_narrower_than_twice_the_margin_is_closed() -> None:
    # Two squares 8 m apart: open with a 3 m margin, shut with a 5 m one.
    shapes = [rect(-50.0, -50.0, -4.0, 50.0), rect(4.0, -50.0, 50.0, 50.0)]
    a, b = (0.0, -100.0), (0.0, 100.0)
    assert FenceSet(shapes, margin_m=3.0).path(a, b) == ()
    narrow = FenceSet(shapes, margin_m=5.0)
    assert narrow.crosses(a, b)
    via = narrow.path(a, b)
    assert via is not None and len(via) == 2
    assert narrow.length_m(a, b) == pytest.approx(2 * math.hypot(55.0, 45.0) + 110.0, rel=1e-6)


def test_a_circle_is_cleared_by_radius_plus_margin_at_every_point_of_the_path() -> None:
    radius, margin = 50.0, 5.0
    fences = FenceSet([FenceShape.from_circle("exclusion", (0.0, 0.0), radius, name="mast")],
                      margin_m=margin)
    a, b = (-200.0, 0.0), (200.0, 0.0)
    via = fences.path(a, b)
    assert via is not None and len(via) >= 2
    line = polyline(a, b, via)
    clearance = np.hypot(*sampled(line).T)
    assert clearance.min() >= radius + margin - 1e-9

    def round_the_circle(r: float) -> float:  # two tangents and the arc between them
        return 2.0 * math.sqrt(200.0**2 - r**2) + r * (math.pi - 2.0 * math.acos(r / 200.0))

    # At least the exact way round radius+margin; at most round the circle through the polygon's
    # corners.
    length = fences.length_m(a, b)
    assert length == pytest.approx(polyline_length(line), rel=1e-12)
    assert round_the_circle(radius + margin) <= length
    assert length <= round_the_circle((radius + margin + 1e-4) / math.cos(math.pi / CIRCLE_SIDES))


def test_inside_an_inclusion_zone_the_path_goes_round_a_concave_notch() -> None:
    # A U: 300 m square with a notch 100 m wide cut 200 m down from the top.
    u = [(0.0, 0.0), (300.0, 0.0), (300.0, 300.0), (200.0, 300.0), (200.0, 100.0),
         (100.0, 100.0), (100.0, 300.0), (0.0, 300.0)]
    fences = FenceSet([FenceShape.from_vertices("inclusion", u, name="site")], margin_m=5.0)
    a, b = (50.0, 250.0), (250.0, 250.0)
    assert fences.crosses(a, b)
    via = fences.path(a, b)
    assert via is not None
    assert np.allclose(via, [(95.0, 95.0), (205.0, 95.0)], atol=1e-4)
    assert fences.length_m(a, b) == pytest.approx(2 * math.hypot(45.0, 155.0) + 110.0, rel=1e-6)
    site = shapely.Polygon(u)
    samples = shapely.points(sampled(polyline(a, b, via)))
    assert np.all(shapely.covered_by(samples, site))
    assert shapely.distance(samples, site.boundary).min() >= 5.0 - 1e-9


def test_a_point_enclosed_by_exclusions_cannot_be_reached_but_its_pocket_can_be_crossed() -> None:
    frame = [rect(-100.0, -100.0, -80.0, 100.0), rect(80.0, -100.0, 100.0, 100.0),
             rect(-100.0, -100.0, 100.0, -80.0), rect(-100.0, 80.0, 100.0, 100.0)]
    fences = FenceSet([*frame, square(10.0)], margin_m=5.0)
    outside, inside = (300.0, 0.0), (0.0, 40.0)
    assert fences.refusal(*inside) is None
    assert fences.path(outside, inside) is None
    assert fences.length_m(outside, inside) == math.inf
    # Within the pocket the square in its middle is passed round its corners at +-15.
    left, right = (-50.0, 0.0), (50.0, 1.0)
    via = fences.path(left, right)
    assert via is not None and len(via) == 2
    assert fences.length_m(left, right) == pytest.approx(
        math.hypot(35.0, 15.0) + 30.0 + math.hypot(35.0, 14.0), rel=1e-6)
    lengths = fences.lengths_m([outside, inside, left, right])
    assert np.isinf(lengths[0, 1:]).all() and np.isfinite(lengths[1:, 1:]).all()


# --- refusals and crossings ---------------------------------------------------------------


def test_a_refusal_names_the_zone_and_says_why() -> None:
    fences = FenceSet([square(50.0, name="airport"), square(400.0, "inclusion", name="site"),
                       FenceShape.from_circle("exclusion", (200.0, 200.0), 20.0)], margin_m=5.0)
    assert fences.refusal(0.0, 0.0) == "inside exclusion zone 'airport'"
    assert fences.refusal(50.0, 0.0) == "inside exclusion zone 'airport'"  # its edge is in it
    assert fences.refusal(53.0, 0.0) == "within the 5 m margin of exclusion zone 'airport'"
    assert fences.refusal(500.0, 0.0) == "outside the inclusion zone 'site'"
    assert fences.refusal(398.0, 0.0) == "within the 5 m margin inside inclusion zone 'site'"
    assert fences.refusal(200.0, 215.0) == "inside exclusion zone #2"
    assert fences.refusal(200.0, 222.0) == "within the 5 m margin of exclusion zone #2"
    assert fences.refusal(56.0, 0.0) is None
    assert fences.refusal(200.0, 226.0) is None


def test_crosses_a_zone_its_margin_band_or_the_edge_of_an_inclusion() -> None:
    fences = FenceSet([square(50.0)], margin_m=5.0)
    assert fences.crosses((-100.0, 0.0), (100.0, 0.0))
    assert fences.crosses((-100.0, 53.0), (100.0, 53.0))  # only the margin band
    assert fences.crosses((53.0, 53.0), (100.0, 100.0))  # starts in the band at a corner
    assert not fences.crosses((-100.0, 56.0), (100.0, 56.0))
    assert not fences.crosses((60.0, -100.0), (60.0, 100.0))
    assert fences.path((-100.0, 56.0), (100.0, 56.0)) == ()
    site = FenceSet([square(100.0, "inclusion")], margin_m=5.0)
    assert not site.crosses((-90.0, 0.0), (90.0, 0.0))
    assert site.crosses((-90.0, 0.0), (97.0, 0.0))  # ends in the margin inside the edge
    assert site.crosses((0.0, 0.0), (200.0, 0.0))


def test_with_no_fences_every_leg_is_straight() -> None:
    fences = FenceSet([])
    pts = np.random.default_rng(3).uniform(-500.0, 500.0, (6, 2))
    assert fences.refusal(1.0, 2.0) is None
    assert fences.path(pts[0], pts[1]) == ()
    assert np.allclose(fences.lengths_m(pts), np.hypot(*(pts[:, None] - pts[None]).transpose(2, 0, 1)))


def test_lengths_m_is_length_m_of_every_pair() -> None:
    shapes = [square(60.0, center=(200.0, 200.0), name="a"),
              FenceShape.from_circle("exclusion", (500.0, 300.0), 80.0, name="b"),
              FenceShape.from_vertices("exclusion", [(300.0, 600.0), (450.0, 520.0),
                                                     (420.0, 700.0), (380.0, 640.0)], name="c"),
              rect(-50.0, -50.0, 900.0, 900.0, "inclusion")]
    fences = FenceSet(shapes, margin_m=5.0)
    rng = np.random.default_rng(7)
    pts = rng.uniform(0.0, 850.0, (20, 2))
    pts[0] = (200.0, 200.0)  # refused: inside 'a'
    pts[1] = pts[2]  # a repeated point
    lengths = fences.lengths_m(pts)
    pairwise = np.array([[fences.length_m(p, q) for q in pts] for p in pts])
    assert np.array_equal(np.isinf(lengths), np.isinf(pairwise))
    finite = np.isfinite(lengths)
    assert np.allclose(lengths[finite], pairwise[finite], rtol=1e-12, atol=0.0)
    assert np.array_equal(lengths, lengths.T)
    assert np.isinf(lengths[0]).all()
    assert lengths[1, 2] == 0.0
    straight = np.hypot(*(pts[:, None] - pts[None]).transpose(2, 0, 1))
    assert (lengths[finite] >= straight[finite] - 1e-9).all()
    assert (lengths[finite] > straight[finite] + 1.0).any()  # some pairs go round


def test_a_closed_ring_is_the_same_polygon() -> None:
    open_ring = square(50.0)
    closed = FenceShape(kind="exclusion", polygon=(*open_ring.polygon, open_ring.polygon[0]))
    a, b = (-200.0, 0.0), (200.0, 10.0)
    assert FenceSet([closed]).path(a, b) == FenceSet([open_ring]).path(a, b)


# --- bad input ----------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("shape", "words"),
    [
        (FenceShape.from_vertices("exclusion", [(0, 0), (10, 10), (10, 0), (0, 10)], name="bow"),
         ["'bow'", "crosses itself"]),
        (FenceShape.from_vertices("exclusion", [(0, 0), (10, 10)], name="two"),
         ["'two'", "at least 3"]),
        (FenceShape.from_vertices("exclusion", [(0, 0), (5, 5), (10, 10)], name="flat"),
         ["'flat'", "no area"]),
        (FenceShape.from_vertices("exclusion", [(0, 0), (10, math.nan), (10, 0)], name="nan"),
         ["'nan'", "non-finite"]),
        (FenceShape.from_circle("exclusion", (0, 0), 0.0, name="dot"), ["'dot'", "radius_m"]),
        (FenceShape.from_circle("exclusion", (0, 0), -3.0, name="neg"), ["'neg'", "radius_m"]),
        (FenceShape.from_circle("exclusion", (0, 0), math.inf, name="inf"), ["'inf'", "radius_m"]),
        (FenceShape(kind="exclusion", center=(0.0, 0.0), name="half"), ["'half'", "both center"]),
        (FenceShape(kind="exclusion", name="none"), ["'none'", "neither"]),
        (FenceShape(kind="exclusion", polygon=((0.0, 0.0), (1.0, 0.0), (0.0, 1.0)),
                    center=(0.0, 0.0), radius_m=1.0, name="two-in-one"), ["'two-in-one'", "both"]),
        (FenceShape(kind="keepout", polygon=((0.0, 0.0), (1.0, 0.0), (0.0, 1.0)), name="k"),  # type: ignore[arg-type]
         ["'k'", "kind"]),
        (FenceShape.from_circle("inclusion", (0, 0), 4.0, name="tiny"), ["'tiny'", "no room"]),
    ],
)
def test_a_bad_fence_is_refused_by_name(shape: FenceShape, words: list[str]) -> None:
    with pytest.raises(InputError) as err:
        FenceSet([square(10.0, center=(500.0, 500.0)), shape], margin_m=5.0)
    for word in words:
        assert word in str(err.value)


def test_an_unnamed_bad_fence_is_named_by_its_position() -> None:
    with pytest.raises(InputError, match="fence #1"):
        FenceSet([square(10.0), FenceShape.from_vertices("exclusion", [(0, 0), (1, 1)])])


def test_bad_margins_points_and_disjoint_inclusions_are_refused() -> None:
    with pytest.raises(InputError, match="margin_m"):
        FenceSet([], margin_m=-1.0)
    with pytest.raises(InputError, match="margin_m"):
        FenceSet([], margin_m=math.nan)
    with pytest.raises(InputError, match="no common area"):
        FenceSet([square(50.0, "inclusion", name="north", center=(0.0, 500.0)),
                  square(50.0, "inclusion", name="south")])
    fences = FenceSet([square(10.0)])
    with pytest.raises(InputError, match="points"):
        fences.lengths_m(np.zeros((3, 3)))
    with pytest.raises(InputError, match="finite"):
        fences.path((0.0, math.nan), (1.0, 1.0))
    with pytest.raises(InputError, match="shape"):
        FenceShape.from_vertices("exclusion", [1.0, 2.0, 3.0])


# --- random scenes ------------------------------------------------------------------------


@st.composite
def scenes(draw: st.DrawFn) -> tuple[list[FenceShape], float]:
    shapes: list[FenceShape] = []
    for i in range(draw(st.integers(1, 5))):
        c = (draw(st.floats(0.0, 400.0)), draw(st.floats(0.0, 400.0)))
        size = draw(st.floats(10.0, 90.0))
        if draw(st.booleans()):
            shapes.append(FenceShape.from_circle("exclusion", c, size, name=f"c{i}"))
        else:  # star-shaped round c, no gap between angles over pi: simple, often concave
            k = draw(st.integers(3, 8))
            turns = np.cumsum(draw(st.lists(st.floats(0.55, 1.0), min_size=k, max_size=k)))
            angles = 2.0 * np.pi * turns / turns[-1]
            radii = size * np.array(draw(st.lists(st.floats(0.3, 1.0), min_size=k, max_size=k)))
            shapes.append(FenceShape.from_vertices(
                "exclusion", np.c_[c[0] + radii * np.cos(angles), c[1] + radii * np.sin(angles)],
                name=f"p{i}"))
    if draw(st.booleans()):  # a site with a notch
        shapes.append(FenceShape.from_vertices("inclusion", [
            (-100.0, -100.0), (500.0, -100.0), (500.0, 500.0), (250.0, 500.0),
            (250.0, draw(st.floats(150.0, 450.0))), (150.0, 300.0), (-100.0, 500.0)],
            name="site"))
    return shapes, draw(st.floats(0.0, 10.0))


def clearance_m(legs: list[Pt], shape: FenceShape) -> float:
    """How far the polyline keeps from the fence itself (into it, for an inclusion: from its
    edge, negative outside)."""
    line = shapely.LineString(legs)
    if shape.radius_m is not None and shape.center is not None:
        return float(shapely.distance(line, shapely.Point(shape.center))) - shape.radius_m
    zone = shapely.Polygon(shape.polygon)
    if shape.kind == "exclusion":
        return float(shapely.distance(line, zone))
    d = float(shapely.distance(line, zone.boundary))
    return d if shapely.covered_by(line, zone) else -d


# To the millimetre: shapely's distance, the oracle here, warns on legs of 1e-200 m.
coord_m = st.floats(-80.0, 480.0).map(lambda x: round(x, 3))


@fuzz_settings(120)
@given(scenes(), st.lists(st.tuples(coord_m, coord_m), min_size=2, max_size=6))
def test_paths_keep_the_margin_and_are_never_shorter_than_straight(
        scene: tuple[list[FenceShape], float], points: list[Pt]) -> None:
    shapes, margin = scene
    fences = FenceSet(shapes, margin_m=margin)
    lengths = fences.lengths_m(points)
    for i, a in enumerate(points):
        for j, b in enumerate(points):
            if i >= j:
                continue
            via = fences.path(a, b)
            if fences.refusal(*a) is not None and fences.refusal(*b) is None and via:
                # A start in a margin or a zone goes its way out first, then keeps the margin.
                out, rest = via[0], via[1:]
                assert fences.refusal(*out) is None
                assert fences.path(out, b) == rest
                [[length]] = fences.lengths_between_m([a], [b])
                assert length == pytest.approx(polyline_length(polyline(a, b, via)), rel=1e-9)
                assert lengths[i, j] == math.inf, "all pairs: a refused point has no leg"
                continue
            refused = fences.refusal(*a) is not None or fences.refusal(*b) is not None
            if via is None:
                assert refused or fences.crosses(a, b)
                assert lengths[i, j] == math.inf
                continue
            assert not refused
            line = polyline(a, b, via)
            for p, q in itertools.pairwise(line):
                assert not fences.crosses(p, q)
            for w in via:
                assert fences.refusal(*w) is None
            if a != b:
                for shape in shapes:
                    assert clearance_m(line, shape) >= margin - 1e-6, shape.name
            assert lengths[i, j] >= math.dist(a, b) - 1e-9
            assert lengths[i, j] == pytest.approx(polyline_length(line), rel=1e-9, abs=1e-9)
            assert (via == ()) == (not fences.crosses(a, b))
