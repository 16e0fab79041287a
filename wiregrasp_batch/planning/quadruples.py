"""Every valid grasp quadruple of candidate points (paper III.E, Algorithm 2). Pure NumPy.

A quadruple (i < j < k < l) of usable (non-convex) points is valid when

* its cyclic index gaps j-i, k-j, l-k and n-(l-i) are all >= ``min_interval``;
* its polygon, taken in contour order, contains the centroid (even-odd rule);
* the polygon's area centroid lies within ``max_distance_m`` of the centroid.

Vectorised by splitting the polygon's sums into per-edge terms: every edge quantity (cross
product, centroid moment, ray crossing) is a precomputed matrix over point pairs, the three
inner edges of (j, k, l) are summed once per triple, and one Python iteration per first
point ``i`` adds the two edges that touch it: O(n) Python steps for O(n^4) combinations.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def _edge_tables(q):
    """Pair tables over points q (m, 2) relative to the centroid.

    Returns cross[a, b] = q_a x q_b, mx[a, b] = (x_a + x_b) cross, my likewise, and
    ray[a, b]: whether edge a->b crosses the ray from the centroid along +x.
    """
    x, y = q[:, 0], q[:, 1]
    cross = x[:, None] * y[None, :] - y[:, None] * x[None, :]
    mx = (x[:, None] + x[None, :]) * cross
    my = (y[:, None] + y[None, :]) * cross
    above = y > 0
    straddle = above[:, None] != above[None, :]
    dy = y[None, :] - y[:, None]
    with np.errstate(divide="ignore", invalid="ignore"):
        xint = x[:, None] - y[:, None] * (x[None, :] - x[:, None]) / dy
    ray = straddle & (xint > 0)
    return cross, mx, my, ray


def _triples(gap_ok):
    """All triples (b < c < d) of usable points whose inner gaps are ok, in lexicographic
    order, as three (t,) intp arrays (intp: np.take would convert int32 ones on every call)."""
    m = len(gap_ok)
    bc = np.argwhere(np.triu(gap_ok, 1))  # pairs (b, c), sorted by b then c
    trip_b, trip_c, trip_d = [], [], []
    for c in range(m):
        ds = np.flatnonzero(gap_ok[c])
        sel = bc[bc[:, 1] == c]
        if len(ds) and len(sel):
            trip_b.append(np.repeat(sel[:, 0], len(ds)))
            trip_c.append(np.repeat(sel[:, 1], len(ds)))
            trip_d.append(np.tile(ds, len(sel)))
    if not trip_b:
        empty = np.zeros(0, np.intp)
        return empty, empty, empty
    tb = np.concatenate(trip_b).astype(np.intp)
    tc = np.concatenate(trip_c).astype(np.intp)
    td = np.concatenate(trip_d).astype(np.intp)
    order = np.lexsort((td, tc, tb))
    return tb[order], tc[order], td[order]


def find_quadruples(xy, usable, centroid, max_distance_m: float, min_interval: int,
                    chunk: int = 65536) -> np.ndarray:
    """All valid quadruples of candidate points.

    Parameters
    ----------
    xy : (n, 2) float
        Candidate points in contour order, m.
    usable : (n,) bool
        Points that may carry a wire (not convex).
    centroid : (2,) float
        The part's centroid on XY, m.
    max_distance_m : float
        Largest distance from the polygon's centroid to the part's centroid, m.
    min_interval : int
        Minimum cyclic index gap between consecutive points of a quadruple.

    Returns
    -------
    (k, 4) int32
        Indices into ``xy``, increasing along each row, rows in lexicographic order.
    """
    xy = np.asarray(xy, dtype=np.float64)
    n = len(xy)
    idx = np.flatnonzero(np.asarray(usable, dtype=bool)).astype(np.int32)
    m = len(idx)
    g = int(min_interval)
    if m < 4 or n < 4 * g:
        return np.zeros((0, 4), np.int32)
    q = xy[idx] - np.asarray(centroid, dtype=np.float64)
    cross, mx, my, ray = _edge_tables(q)
    gap_ok = (idx[None, :] - idx[:, None]) >= g  # [a, b]: b is far enough after a
    tb, tc, td = _triples(gap_ok)
    if len(tb) == 0:
        return np.zeros((0, 4), np.int32)
    # Inner-edge sums b->c->d, once per triple.
    t_cross = cross[tb, tc] + cross[tc, td]
    t_mx = mx[tb, tc] + mx[tc, td]
    t_my = my[tb, tc] + my[tc, td]
    t_ray = ray[tb, tc] ^ ray[tc, td]
    start_of_b = np.searchsorted(tb, np.arange(m + 1))
    orig_d = idx[td]
    r2 = float(max_distance_m) ** 2

    # float32 halves the memory traffic of the hot loop; coordinates are relative to the
    # centroid, so its 1e-7 relative precision is far below a pixel.
    t_cross, t_mx, t_my = (t.astype(np.float32) for t in (t_cross, t_mx, t_my))
    cross, mx, my = (t.astype(np.float32) for t in (cross, mx, my))
    r2x9 = np.float32(9.0 * r2)
    buf = [np.empty(chunk, np.float32) for _ in range(4)]
    out = []
    for a in range(m):
        # First b far enough after a (idx is increasing, so gap_ok[a] is a suffix).
        first_b = np.searchsorted(idx, idx[a] + g)
        lo = start_of_b[first_b] if first_b <= m else len(tb)
        # Only triples whose last point leaves the wrap-around gap l -> i; td is not sorted,
        # so this is a mask, not a range.
        ca, mxa, mya, ra = cross[a], mx[a], my[a], ray[a]
        for s in range(lo, len(tb), chunk):
            e = min(s + chunk, len(tb))
            k = e - s
            b, d = tb[s:e], td[s:e]
            area2, sx, sy, tmp = (x[:k] for x in buf)
            # Edges a->b and d->a; the tables are antisymmetric (cross, moments) or
            # symmetric (ray) in their two points.
            np.take(ca, b, out=area2)
            area2 += t_cross[s:e]
            area2 -= np.take(ca, d, out=tmp)
            np.take(mxa, b, out=sx)
            sx += t_mx[s:e]
            sx -= np.take(mxa, d, out=tmp)
            np.take(mya, b, out=sy)
            sy += t_my[s:e]
            sy -= np.take(mya, d, out=tmp)
            # |centroid| <= r  <=>  sx^2 + sy^2 <= 9 r^2 area2^2, with area2 != 0.
            sx *= sx
            sy *= sy
            sx += sy
            ok = area2 != 0
            area2 *= area2
            area2 *= r2x9
            ok &= sx <= area2
            inside = np.take(ra, b)
            inside ^= np.take(ra, d)
            inside ^= t_ray[s:e]
            ok &= inside
            ok &= orig_d[s:e] <= idx[a] + n - g
            hit = np.flatnonzero(ok) + s
            if len(hit):
                out.append(np.stack([np.full(len(hit), a, np.int32), tb[hit], tc[hit], td[hit]],
                                    axis=1))
    if not out:
        return np.zeros((0, 4), np.int32)
    return idx[np.concatenate(out)].astype(np.int32)


def nearest_polygon_centroid(xy, usable, centroid, min_interval: int,
                             chunk: int = 65536) -> float | None:
    """Distance from ``centroid`` to the nearest area centroid of a quadruple polygon that
    contains it, m, whatever the distance limit; None when no quadruple (usable points, gaps
    respected) contains it. Arguments as :func:`find_quadruples`.

    Tells why a part has no valid quadruple; plain float64 NumPy, one Python step per first
    point like :func:`find_quadruples`.
    """
    xy = np.asarray(xy, dtype=np.float64)
    n = len(xy)
    idx = np.flatnonzero(np.asarray(usable, dtype=bool))
    g = int(min_interval)
    if len(idx) < 4 or n < 4 * g:
        return None
    q = xy[idx] - np.asarray(centroid, dtype=np.float64)
    cross, mx, my, ray = _edge_tables(q)
    gap_ok = (idx[None, :] - idx[:, None]) >= g
    tb, tc, td = _triples(gap_ok)
    best = np.inf
    for a in range(len(idx)):
        for s in range(0, len(tb), chunk):
            b, c, d = tb[s:s + chunk], tc[s:s + chunk], td[s:s + chunk]
            ok = (b > a) & gap_ok[a, b] & (idx[d] <= idx[a] + n - g)
            area2 = cross[a, b] + cross[b, c] + cross[c, d] + cross[d, a]
            sx = mx[a, b] + mx[b, c] + mx[c, d] + mx[d, a]
            sy = my[a, b] + my[b, c] + my[c, d] + my[d, a]
            ok &= (ray[a, b] ^ ray[b, c] ^ ray[c, d] ^ ray[d, a]) & (area2 != 0)
            if ok.any():
                a2 = area2[ok]
                best = min(best, float(np.min(np.hypot(sx[ok], sy[ok]) / (3 * np.abs(a2)))))
    return None if not np.isfinite(best) else best


@dataclass(frozen=True)
class NoGrasp:
    """Why a part has no valid quadruple: the first rule of the paper's that removed them all.

    Attributes
    ----------
    rule : str
        'convex' (fewer than four usable points: every point is convex or next to a convex
        one), 'centroid_outside' (the part's centroid lies outside the offset contour),
        'not_enclosed' (no quadrilateral of usable points contains the centroid) or
        'polygon_centroid_far' (some contain it, but their area centroids are all too far).
    message : str
        One sentence for a person.
    nearest_mm, limit_mm : float or None
        For 'polygon_centroid_far': the nearest polygon centroid's distance from the part's
        centroid and the limit, mm.
    """

    rule: str
    message: str
    nearest_mm: float | None = None
    limit_mm: float | None = None


def inside_polygon(poly, point) -> bool:
    """Whether ``point`` (2,) lies inside the closed polygon ``poly`` (m, 2) (even-odd rule)."""
    p = np.asarray(poly, dtype=np.float64) - np.asarray(point, dtype=np.float64)
    a, b = p, np.roll(p, -1, axis=0)
    straddle = (a[:, 1] > 0) != (b[:, 1] > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        x = a[:, 0] - a[:, 1] * (b[:, 0] - a[:, 0]) / (b[:, 1] - a[:, 1])
    return bool(np.count_nonzero(straddle & (x > 0)) % 2)


def explain_no_quadruple(xy, usable, centroid, contour_xy, max_distance_m: float,
                         min_interval: int) -> NoGrasp:
    """The rule that left a part without valid quadruples (call it when there are none).

    Parameters
    ----------
    xy : (n, 2) float
        Candidate points, m.
    usable : (n,) bool
        Points that may carry a wire.
    centroid : (2,) float
        The part's centroid, m.
    contour_xy : (m, 2) float
        The full offset contour, m.
    max_distance_m : float
        The polygon-centroid distance limit, m.
    min_interval : int
        Minimum cyclic index gap.
    """
    n_usable = int(np.count_nonzero(usable))
    if n_usable < 4:
        return NoGrasp("convex", f"every point is convex or next to a convex one ({n_usable} "
                                 f"of {len(xy)} points usable, 4 needed)")
    if not inside_polygon(contour_xy, centroid):
        gap = float(np.min(np.linalg.norm(np.asarray(contour_xy) - centroid, axis=1)))
        return NoGrasp("centroid_outside", f"the part's centroid lies outside its offset "
                                           f"contour ({gap * 1e3:.3g} mm from it)")
    nearest = nearest_polygon_centroid(xy, usable, centroid, min_interval)
    if nearest is None:
        return NoGrasp("not_enclosed", f"no quadrilateral of the {n_usable} usable points "
                                       f"(at least {min_interval} apart) contains the centroid")
    return NoGrasp("polygon_centroid_far",
                   f"the nearest polygon centroid was {nearest * 1e3:.3g} mm from the part's, "
                   f"the limit {max_distance_m * 1e3:.3g} mm",
                   nearest_mm=nearest * 1e3, limit_mm=max_distance_m * 1e3)


def select_subset(n: int, max_combinations: int | None, seed: int) -> np.ndarray:
    """Indices of the combinations to validate: all of ``n``, or a sorted random subset of
    ``max_combinations`` drawn with ``seed`` (the same subset for every backend)."""
    if max_combinations is None or max_combinations >= n:
        return np.arange(n)
    rng = np.random.default_rng(seed)
    return np.sort(rng.choice(n, size=max_combinations, replace=False))


def count_combinations_upper_bound(n_usable: int) -> int:
    """C(n_usable, 4): the most quadruples the filter can be asked to look at."""
    from math import comb

    return comb(int(n_usable), 4)
