"""Planning on shapes with known answers: square, L, disc, ring, star."""

import itertools

import numpy as np
import pytest
import shapes

from wiregrasp_batch.params import PlanParams
from wiregrasp_batch.planning.contour import CONCAVE, CONVEX, FLAT, signed_area
from wiregrasp_batch.planning.plan import plan_part
from wiregrasp_batch.planning.quadruples import find_quadruples

MM = 1e-3
PARAMS = PlanParams(units="mm", bitmap_size_px=1000)
OFFSET_MM = 0.4 + 1.1


def plan(tris, **kw):
    return plan_part("shape.stl", tris, PlanParams(**{**PARAMS.__dict__, **kw}))


def test_exactly_n_target_plus_one_points():
    for n in (7, 80, 200):
        # at 200 points the widest spacing keeps the quadruple search (not tested here) short
        p = plan(shapes.disc(), n_target=n, **({"min_interval": 20} if n > 100 else {}))
        assert len(p.candidates.xy_m) == n + 1


def test_square_has_convex_corners_and_no_concave_points():
    p = plan(shapes.square(40.0))
    c = p.candidates
    assert not np.any(c.kind == CONCAVE)
    corners = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * 20 * MM
    convex = c.xy_m[c.kind == CONVEX]
    # Every convex point sits at one of the four rounded corners ...
    d = np.linalg.norm(convex[:, None] - corners[None], axis=2).min(axis=1)
    assert np.all(d < 6 * MM)
    # ... and each corner has some.
    near = np.linalg.norm(convex[:, None] - corners[None], axis=2).argmin(axis=1)
    assert set(near.tolist()) == {0, 1, 2, 3}
    # Flat points lie on the offset sides, with axis-aligned inward directions.
    flat = c.kind == FLAT
    assert flat.sum() > 40
    off = (20 + OFFSET_MM) * MM
    on_side = np.isclose(np.abs(c.xy_m[flat]).max(axis=1), off, atol=0.2 * MM)
    assert on_side.all()
    dirs = c.dir_xy[flat]
    expected = -np.sign(c.xy_m[flat]) * (np.abs(c.xy_m[flat]) > 19 * MM)
    assert np.allclose(dirs, expected, atol=0.05)


def test_l_shape_concave_points_only_at_inner_corner():
    p = plan(shapes.l_shape(40.0, 15.0))
    c = p.candidates
    concave = c.xy_m[c.kind == CONCAVE]
    assert len(concave) >= 1
    inner = np.array([15 + OFFSET_MM, 15 + OFFSET_MM]) * MM
    spacing = np.linalg.norm(np.diff(c.xy_m, axis=0), axis=1).mean()
    assert np.all(np.linalg.norm(concave - inner, axis=1) < 1.5 * spacing)
    # The outer corners are convex: (0,0), (40,0), (40,15), (15,40), (0,40).
    convex = c.xy_m[c.kind == CONVEX]
    for corner in [(0, 0), (40, 0), (40, 15), (15, 40), (0, 40)]:
        assert np.linalg.norm(convex - np.array(corner) * MM, axis=1).min() < 4 * MM


def test_disc_is_all_flat_with_directions_to_the_centre():
    p = plan(shapes.disc(20.0))
    c = p.candidates
    assert np.all(c.kind == FLAT)
    radial = -c.xy_m / np.linalg.norm(c.xy_m, axis=1, keepdims=True)
    assert np.all(np.sum(radial * c.dir_xy, axis=1) > 0.995)


def test_offset_and_round_trip_within_one_pixel():
    p = plan(shapes.disc(20.0))
    r = np.linalg.norm(p.candidates.xy_m - p.centroid_m, axis=1)
    px = p.frame.pixel_m
    assert np.all(np.abs(r - (20 + OFFSET_MM) * MM) <= 1.5 * px)
    xy = np.random.default_rng(0).uniform(-0.02, 0.02, (100, 2))
    assert np.allclose(p.frame.to_world(p.frame.to_px(xy)), xy, atol=1e-12)
    # A world point on the part maps to a silhouette pixel, one outside does not.
    inside = np.round(p.frame.to_px([[0.0, 0.0], [19.5 * MM, 0.0]])).astype(int)
    outside = np.round(p.frame.to_px([[20.5 * MM, 0.0]])).astype(int)
    assert np.all(p.silhouette_px[inside[:, 1], inside[:, 0]] > 0)
    assert np.all(p.silhouette_px[outside[:, 1], outside[:, 0]] == 0)


def test_iterative_dilation_matches_paper_square_growth():
    exact = plan(shapes.disc(20.0), dilation="exact")
    iterative = plan(shapes.disc(20.0), dilation="iterative")
    # The 3x3 square element grows diagonals by up to sqrt(2): the region is larger.
    assert (iterative.offset_px > 0).sum() > (exact.offset_px > 0).sum()


def test_ring_uses_outer_contour_only():
    p = plan(shapes.ring(20.0, 12.0))
    r = np.linalg.norm(p.candidates.xy_m, axis=1)
    assert np.all(np.abs(r - (20 + OFFSET_MM) * MM) < 0.2 * MM)
    assert np.all(p.candidates.kind == FLAT)
    assert p.centroid_source == "center_of_mass"
    assert np.allclose(p.centroid_m, 0.0, atol=1e-9)


def test_star_tips_convex_valleys_concave():
    p = plan(shapes.star(25.0, 10.0, 5))
    c = p.candidates
    t = np.linspace(0, 2 * np.pi, 10, endpoint=False) + np.pi / 2
    tips = np.stack([25 * np.cos(t[::2]), 25 * np.sin(t[::2])], 1) * MM
    valleys = np.stack([10 * np.cos(t[1::2]), 10 * np.sin(t[1::2])], 1) * MM
    for tip in tips:  # the point of the contour nearest each tip is convex
        assert c.kind[np.linalg.norm(c.xy_m - tip, axis=1).argmin()] == CONVEX
    for v in valleys:
        assert c.kind[np.linalg.norm(c.xy_m - v, axis=1).argmin()] == CONCAVE
    concave = c.xy_m[c.kind == CONCAVE]
    assert np.linalg.norm(concave[:, None] - valleys[None], axis=2).min(axis=1).max() < 5 * MM


@pytest.mark.parametrize("make", [shapes.square, shapes.disc, shapes.star, shapes.l_shape,
                                  shapes.ring])
def test_every_direction_points_inward(make):
    p = plan(make())
    c = p.candidates
    assert signed_area(c.xy_m) < 0  # clockwise
    step = 3 * p.frame.pixel_m
    for sign, want in ((1, True), (-1, False)):
        q = np.round(p.frame.to_px(c.xy_m + sign * step * c.dir_xy)).astype(int)
        inside = p.offset_px[q[:, 1], q[:, 0]] > 0
        ok = inside == want
        assert ok[c.kind != CONVEX].all()


def _brute_force(xy, usable, c, r, g):
    n = len(xy)
    out = []
    for quad in itertools.combinations(range(n), 4):
        i, j, k, l = quad
        if not usable[list(quad)].all() or min(j - i, k - j, l - k, n - (l - i)) < g:
            continue
        poly = xy[list(quad)]
        inside = False
        for a in range(4):
            (x1, y1), (x2, y2) = poly[a], poly[(a + 1) % 4]
            if (y1 > c[1]) != (y2 > c[1]) and x1 + (c[1] - y1) * (x2 - x1) / (y2 - y1) > c[0]:
                inside = not inside
        if not inside:
            continue
        q = poly - c
        cr = q[:, 0] * np.roll(q[:, 1], -1) - np.roll(q[:, 0], -1) * q[:, 1]
        area2 = cr.sum()
        if area2 == 0:
            continue
        cx = ((q[:, 0] + np.roll(q[:, 0], -1)) * cr).sum() / (3 * area2)
        cy = ((q[:, 1] + np.roll(q[:, 1], -1)) * cr).sum() / (3 * area2)
        if cx * cx + cy * cy <= r * r:
            out.append(quad)
    return np.array(out, dtype=np.int32).reshape(-1, 4)


def test_vectorised_quadruples_equal_brute_force_on_random_outlines():
    rng = np.random.default_rng(7)
    total = 0
    for _ in range(15):
        n = int(rng.integers(8, 26))
        t = np.sort(rng.uniform(0, 2 * np.pi, n))
        rad = rng.uniform(0.5, 1.5, n)
        xy = np.stack([rad * np.cos(-t), rad * np.sin(-t)], axis=1)
        usable = rng.random(n) > 0.2
        c = rng.normal(0, 0.1, 2)
        r = float(rng.uniform(0.05, 0.5))
        g = int(rng.integers(1, 3))
        fast = find_quadruples(xy, usable, c, r, g)
        ref = _brute_force(xy, usable, c, r, g)
        assert fast.shape == ref.shape and np.array_equal(fast, ref)
        total += len(ref)
    assert total > 100  # the comparison saw real quadruples


def test_vectorised_quadruples_equal_brute_force_on_a_planned_l_shape():
    p = plan(shapes.l_shape(), n_target=24)
    c = p.candidates
    fast = p.quadruples
    ref = _brute_force(c.xy_m, c.usable, p.centroid_m, p.max_distance_m, 2)
    assert len(ref) > 0 and np.array_equal(fast, ref)
    # Every row: four non-convex points, gaps respected.
    assert np.all(c.usable[fast])
    gaps = np.diff(np.concatenate([fast, fast[:, :1] + 25], axis=1), axis=1)
    assert gaps.min() >= 2


def test_min_interval_and_distance_factor_restrict_the_set():
    base = plan(shapes.disc(), n_target=40)
    wider = plan(shapes.disc(), n_target=40, distance_factor=0.1)
    spaced = plan(shapes.disc(), n_target=40, min_interval=5)
    as_set = lambda q: set(map(tuple, q.tolist()))  # noqa: E731
    assert as_set(base.quadruples) < as_set(wider.quadruples)
    assert as_set(spaced.quadruples) < as_set(base.quadruples)
