"""Every valid grasp quadruple of candidate points (paper III.E, Algorithm 2). Pure NumPy.

A quadruple (i < j < k < l) of usable (non-convex) points is valid when

* its cyclic index gaps j-i, k-j, l-k and n-(l-i) are all >= ``min_interval``;
* its polygon, taken in contour order, contains the centroid (even-odd rule);
* the polygon's area centroid lies within ``max_distance_m`` of the centroid.

Vectorised by splitting the polygon's sums into per-edge terms: every edge quantity (cross
product, centroid moment, ray crossing) is a precomputed matrix over point pairs, the three
inner edges of (j, k, l) are summed once per triple, and one Python iteration per first
point ``i`` adds the two edges that touch it: O(n) Python steps per block of triples for
O(n^4) combinations. Triples are made a block at a time and the valid quadruples can be capped
by a reproducible sample, so memory stays bounded for any number of points.
"""

from __future__ import annotations

from dataclasses import dataclass
from math import comb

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


def find_quadruples(xy, usable, centroid, max_distance_m: float, min_interval: int,
                    max_count: int | None = None, info: dict | None = None,
                    chunk: int = 65536, block: int = 1 << 20) -> np.ndarray:
    """All valid quadruples of candidate points, or a reproducible sample of ``max_count``.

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
    max_count : int, optional
        Keep at most this many: when more are valid, the ``max_count`` of them with the
        smallest hash of their indices (a uniform sample, the same on every run and machine).
        Memory stays O(max_count + block) however many are valid.
    info : dict, optional
        Receives ``n_valid``, the number of valid quadruples (more than returned when sampled).
    chunk, block : int
        Combinations tested per vectorised step; triples (b, c, d) held at once.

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
    keep = _Kept(max_count, n)
    if m >= 4 and n >= 4 * g:
        q = xy[idx] - np.asarray(centroid, dtype=np.float64)
        # float32 halves the memory traffic of the hot loop; coordinates are relative to the
        # centroid, so its 1e-7 relative precision is far below a pixel.
        tables = tuple(t.astype(np.float32) if t.dtype != bool else t for t in _edge_tables(q))
        # first_after[a]: the first point far enough after a (idx is increasing)
        first_after = np.searchsorted(idx, idx + g).astype(np.intp)
        for b0, b1 in _triple_blocks(first_after, block):
            _test_block(_triples(b0, b1, first_after), tables, idx, first_after, n, g,
                        float(max_distance_m) ** 2, chunk, keep)
    quads, n_valid = keep.result()
    if info is not None:
        info["n_valid"] = n_valid
    return quads


def _triple_blocks(first_after, block: int):
    """Ranges [b0, b1) of the middle-first point b whose triples (b < c < d, gaps ok) number
    about ``block`` (at least one b each)."""
    m = len(first_after)
    per_c = np.maximum(m - first_after, 0)  # d choices after each c
    suffix = np.concatenate([np.cumsum(per_c[::-1])[::-1], [0]])
    per_b = suffix[np.minimum(first_after, m)]  # triples starting at each b
    b0, total = 0, 0
    for b in range(m):
        if total and total + per_b[b] > block:
            yield b0, b
            b0, total = b, 0
        total += per_b[b]
    if total:
        yield b0, m


def _triples(b0: int, b1: int, first_after):
    """Every triple (b, c, d) with b in [b0, b1), gaps ok, in lexicographic order, as intp
    arrays (positions among the usable points)."""
    m = len(first_after)
    cs = [np.arange(first_after[b], m) for b in range(b0, b1)]
    pb = np.repeat(np.arange(b0, b1), [len(c) for c in cs])
    pc = np.concatenate(cs) if cs else np.zeros(0, np.intp)
    n_d = np.maximum(m - first_after[pc], 0)
    tb, tc = np.repeat(pb, n_d), np.repeat(pc, n_d)
    start = np.cumsum(n_d) - n_d
    td = np.arange(len(tb)) - np.repeat(start - first_after[pc], n_d)
    return tb, tc, td


def _test_block(trip, tables, idx, first_after, n, g, r2, chunk, keep) -> None:
    """Test every quadruple (a, b, c, d) whose (b, c, d) is a triple of ``trip``."""
    tb, tc, td = trip
    if not len(tb):
        return
    cross, mx, my, ray = tables
    # Inner-edge sums b->c->d, once per triple.
    t_cross = cross[tb, tc] + cross[tc, td]
    t_mx = mx[tb, tc] + mx[tc, td]
    t_my = my[tb, tc] + my[tc, td]
    t_ray = ray[tb, tc] ^ ray[tc, td]
    orig_d = idx[td]
    r2x9 = np.float32(9.0 * r2)
    buf = [np.empty(chunk, np.float32) for _ in range(4)]
    for a in range(len(idx)):
        if first_after[a] > tb[-1]:
            break  # no triple of this block starts far enough after a (nor after later a)
        lo = int(np.searchsorted(tb, first_after[a]))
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
            # Only quadruples whose last point leaves the wrap-around gap l -> i.
            ok &= orig_d[s:e] <= idx[a] + n - g
            hit = np.flatnonzero(ok) + s
            if len(hit):
                keep.add(idx[np.stack([np.full(len(hit), a, np.intp), tb[hit], tc[hit],
                                       td[hit]], axis=1)])


def _mix64(x: np.ndarray) -> np.ndarray:
    """splitmix64's finaliser: a fixed, well-spread hash of uint64 values."""
    z = x.astype(np.uint64) + np.uint64(0x9E3779B97F4A7C15)
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


class _Kept:
    """The quadruples found so far: all of them, or (with ``max_count``) the ``max_count``
    with the smallest hash of their contour indices, pruned as they come."""

    def __init__(self, max_count: int | None, n: int):
        self.max_count, self.n = max_count, n
        self.parts, self.held, self.n_valid = [], 0, 0
        self.in_order = True  # parts concatenate in lexicographic order

    def add(self, quads: np.ndarray) -> None:
        self.parts.append(quads.astype(np.int32))
        self.held += len(quads)
        self.n_valid += len(quads)
        if self.parts[:-1] and tuple(self.parts[-2][-1]) >= tuple(self.parts[-1][0]):
            self.in_order = False  # a later block of triples, back to a smaller first point
        if self.max_count is not None and self.held > 2 * self.max_count + (1 << 16):
            q = self._smallest(np.concatenate(self.parts))
            self.parts, self.held, self.in_order = [q], len(q), False

    def _linear(self, q: np.ndarray) -> np.ndarray:
        n = np.int64(self.n)
        q = q.astype(np.int64)
        return ((q[:, 0] * n + q[:, 1]) * n + q[:, 2]) * n + q[:, 3]

    def _smallest(self, q: np.ndarray) -> np.ndarray:
        """The ``max_count`` rows of ``q`` with the smallest (hash, linear index)."""
        lin = self._linear(q)
        order = np.lexsort((lin, _mix64(lin)))
        return q[order[:self.max_count]]

    def result(self):
        """(quadruples (k, 4) int32 in lexicographic order, number valid)."""
        if not self.parts:
            return np.zeros((0, 4), np.int32), 0
        q = np.concatenate(self.parts)
        if self.max_count is not None and len(q) > self.max_count:
            q, self.in_order = self._smallest(q), False
        if not self.in_order:  # the linear index orders rows lexicographically
            q = q[np.argsort(self._linear(q), kind="stable")]
        return q, self.n_valid


def nearest_polygon_centroid(xy, usable, centroid, min_interval: int,
                             chunk: int = 65536, block: int = 1 << 20) -> float | None:
    """Distance from ``centroid`` to the nearest area centroid of a quadruple polygon that
    contains it, m, whatever the distance limit; None when no quadruple (usable points, gaps
    respected) contains it. Arguments as :func:`find_quadruples`.

    Tells why a part has no valid quadruple; plain float64 NumPy, triples a block at a time and
    one Python step per first point like :func:`find_quadruples`.
    """
    xy = np.asarray(xy, dtype=np.float64)
    n = len(xy)
    idx = np.flatnonzero(np.asarray(usable, dtype=bool))
    g = int(min_interval)
    if len(idx) < 4 or n < 4 * g:
        return None
    q = xy[idx] - np.asarray(centroid, dtype=np.float64)
    cross, mx, my, ray = _edge_tables(q)
    first_after = np.searchsorted(idx, idx + g).astype(np.intp)
    best = np.inf
    for b0, b1 in _triple_blocks(first_after, block):
        tb, tc, td = _triples(b0, b1, first_after)
        for a in range(len(idx)):
            if not len(tb) or first_after[a] > tb[-1]:
                break
            for s in range(int(np.searchsorted(tb, first_after[a])), len(tb), chunk):
                b, c, d = tb[s:s + chunk], tc[s:s + chunk], td[s:s + chunk]
                ok = idx[d] <= idx[a] + n - g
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
    return comb(int(n_usable), 4)
