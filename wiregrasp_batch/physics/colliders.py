"""The convex pieces made true where the part touches the bed and the hooks. Pure geometry.

The part collides as CoACD's convex pieces (``decompose.py``), which follow it to within a
concavity threshold: a piece's hull may bulge past the true surface (a toothed ring's pieces fill
the gaps between its teeth, where the planner put the hooks) or fall short of it (the pieces'
lowest point a fraction of a millimetre above the part's, so that the part drops and rocks while
settling). The hooks are planned on the true outline and the part is set on its true face, so the
pieces are checked, and made true, at those two places.

**The bed** (:func:`bed_check`, :func:`correct_bed`). Where the part meets the bed (the mesh's
vertices within :data:`BED_FACE_M` of its lowest point, in the placement in use), its pieces must
meet the bed too: every such vertex within the bed tolerance of a piece, and no piece below the
bed. A vertex farther than that is added to the hull of its nearest piece (if within
:data:`BED_REACH_M`): the piece reaches down to the true face there, so the part rests on its
pieces at the corners of its true face. The added material lies between the piece and a point
of the true face, under the piece where the vertex is under it. A piece reaching below the bed
is clipped at it.

**The hooks** (:func:`hook_check`), per candidate point (a grasp's figure is the worst of its
four points): ``depth``, how deep the hook's wire or tip starts inside any piece (the capsule's
radius less the signed distance from its axis to the piece: positive inside), and ``bulge``, the
largest distance from the true solid of any piece's point within :data:`NEAR_M` of the wire or
the tip (boxes about them). A point fails where its depth is positive or its bulge exceeds the
tolerance.

**Refinement** (:func:`refine`) where points fail: each offending piece (one a failing hook starts
in, or one bulging past the tolerance near it) is replaced by its true material (its
intersection with the solid, manifold3d's exact boolean), split by planes: a part's hull is kept
where, near every failing hook, it lies inside the part to within the tolerance; else the part
is cut in two, by a plane of the true surface near its worst bulge or of the worst hook's
neighbourhood (:func:`_cut` says which), and both sides are taken again, worst first. The parts
cover the piece's true material exactly (a cut loses nothing), so the pieces still cover the
solid; and each hull lies inside the piece it came from, so nothing bulges more anywhere than
before. The work is capped by the pieces it may add and by time; a point still failing keeps
its figures and a reason.

Distances to the true surface are python-fcl's (a bounding-volume tree over the triangles); the
largest distance over a piece's outside part is found by branch and bound on its triangles
(:func:`max_distance`): a triangle's distance is at most the least, over the true triangles
nearest its vertices, of the affine interpolation of its vertices' distances to that triangle,
and at most its largest vertex distance plus its covering radius.
"""

from __future__ import annotations

import dataclasses
import heapq
import math
import time
from dataclasses import dataclass, field

import fcl
import manifold3d as m3
import numpy as np
from scipy.spatial import ConvexHull, QhullError, cKDTree

from wiregrasp_batch.physics.decompose import farthest_points

BED_FACE_M = 1e-5
"""Mesh vertices within this of the part's lowest point are where it meets the bed, m."""
BED_REACH_M = 2e-3
"""A resting vertex farther than this from every piece is not added to one (it would stretch a
piece across what may not be material), m; its deviation stays reported."""
NEAR_M = 1e-3
"""A hook's neighbourhood: within this of its wire or its tip (boxes about each), m: the
wire stands the clearance (1.1 mm) off the outline and the tip reaches 3 mm under the part,
a trial moves a hook by 0.3 mm (one standard deviation), and the part slides on the tips by
less than a millimetre while carried."""
PRECISION_M = 5e-6
"""The bulge's branch and bound stops when its bound is this close to the largest distance
found, m."""
FLOOR_FRACTION = 0.5
"""The check finds bulges above this share of the tolerance to :data:`PRECISION_M`; a smaller
one is only bounded by it (the figure is the largest distance found, the truth below the
bound)."""
MIN_EDGE_M = 2e-5
"""Triangles are not split below this edge length in the branch and bound, m."""
MAX_EVALUATIONS = 40000
"""Distance queries one bulge may take (its bound is then reported as the bulge)."""
CUT_OFFSET_M = 1e-7
"""A cut along a true face is moved this far outside it, m."""
CUT_CANDIDATES = 12
"""True faces tried as the plane of one cut."""
CUT_MARGIN_M = 1e-3
"""A hook's neighbourhood grown by this gives the planes that part near material from far,
m."""
MIN_VOLUME_M3 = 1e-12
"""Pieces and parts smaller than this (1e-3 mm^3) are slivers of a boolean, dropped."""
IDENTITY_TOL_M = 1e-7
"""A hook matches a checked point within this (position, and the tip direction's unit vector
scaled to a metre), m."""


@dataclass(frozen=True)
class Hooks:
    """The hooks to check, one per candidate point, part frame.

    Attributes
    ----------
    xy_m : (n, 2) float64
        Wire axis positions, m.
    dir_xy : (n, 2) float64
        Unit inward directions (the tips point along them).
    wire_radius_m, tip_length_m, tip_z_m, wire_length_m : float
        The hooks' geometry (``planning.hooks.hook_geometry``): the tip's axis at ``tip_z_m``,
        the wire's axis from there up ``wire_length_m``.
    """

    xy_m: np.ndarray
    dir_xy: np.ndarray
    wire_radius_m: float
    tip_length_m: float
    tip_z_m: float
    wire_length_m: float

    def __len__(self) -> int:
        return len(self.xy_m)

    def axes(self):
        """Wire and tip axes: (wire_a, wire_b, tip_a, tip_b), each (n, 3), m."""
        n = len(self)
        base = np.column_stack([self.xy_m, np.full(n, self.tip_z_m)])
        up = base + [0.0, 0.0, self.wire_length_m]
        tip = base.copy()
        tip[:, :2] += self.tip_length_m * self.dir_xy
        return base, up, base, tip

    def frames(self) -> np.ndarray:
        """(n, 3, 3) rotations, columns: the tip direction, its left, up."""
        d = np.column_stack([self.dir_xy, np.zeros(len(self))])
        left = np.column_stack([-self.dir_xy[:, 1], self.dir_xy[:, 0], np.zeros(len(self))])
        up = np.broadcast_to([0.0, 0.0, 1.0], d.shape)
        return np.stack([d, left, up], axis=2)

    def key_bytes(self) -> bytes:
        """The points and the geometry, for a cache key."""
        g = np.array([self.wire_radius_m, self.tip_length_m, self.tip_z_m, self.wire_length_m])
        return b"".join(np.ascontiguousarray(a, np.float64).tobytes()
                        for a in (self.xy_m, self.dir_xy, g))


def unique_hooks(xy, yaw):
    """The distinct hooks of some grasps: positions (m, 2) m and unit directions (m, 2) of the
    hooks of ``xy`` (k, 4, 2) m / ``yaw`` (k, 4) rad, in the order first met."""
    p = np.asarray(xy, np.float64).reshape(-1, 2)
    y = np.asarray(yaw, np.float64).reshape(-1)
    key = np.column_stack([p, np.cos(y), np.sin(y)])
    _, first = np.unique(np.round(key, 10), axis=0, return_index=True)
    first = np.sort(first)
    return p[first], key[first, 2:]


class TruePart:
    """The part's true surface and solid, for distances and booleans.

    Parameters
    ----------
    vertices : (n, 3) float
        Mesh vertices, m (the placement in use).
    faces : (m, 3) int

    Attributes
    ----------
    solid : manifold3d.Manifold or None
        The solid (None: the mesh is not a closed manifold; bulges cannot be measured against
        it nor pieces refined by it).
    z_min_m : float
        The lowest vertex, m.
    """

    def __init__(self, vertices, faces):
        self.vertices = np.asarray(vertices, np.float64)
        self.faces = np.asarray(faces, np.int64)
        self.triangles = self.vertices[self.faces]
        self.z_min_m = float(self.vertices[:, 2].min())
        solid = m3.Manifold(m3.Mesh64(vert_properties=self.vertices,
                                      tri_verts=self.faces.astype(np.uint32)))
        ok = solid.status() == m3.Error.NoError and solid.volume() > 0
        self.solid = solid.as_original() if ok else None
        self.solid_id = self.solid.original_id() if ok else -1
        bvh = fcl.BVHModel()
        bvh.beginModel(len(self.vertices), len(self.faces))
        bvh.addSubModel(self.vertices, self.faces.astype(np.int32))
        bvh.endModel()
        self._mesh = fcl.CollisionObject(bvh)
        self._point = fcl.CollisionObject(fcl.Sphere(0.0), fcl.Transform())
        self._request = fcl.DistanceRequest(enable_nearest_points=True)
        self.queries = 0

    def distance(self, points):
        """Distance of each point to the true surface.

        Parameters
        ----------
        points : (m, 3) float, m

        Returns
        -------
        dist : (m,) float, m
        nearest : (m, 3) float
            The nearest surface points, m.
        triangle : (m,) int
            The triangles they lie on.
        """
        pts = np.asarray(points, np.float64).reshape(-1, 3)
        dist, near, tri = np.empty(len(pts)), np.empty((len(pts), 3)), np.empty(len(pts), int)
        for i, p in enumerate(pts):
            self._point.setTranslation(p)
            res = fcl.DistanceResult()
            dist[i] = fcl.distance(self._mesh, self._point, self._request, res)
            near[i], tri[i] = res.nearest_points[0], res.b1
        self.queries += len(pts)
        return np.maximum(dist, 0.0), near, tri


# --- convex pieces -------------------------------------------------------------------------

def hull(points):
    """The convex hull of ``points`` (k, 3) m as a closed triangle mesh: vertices (h, 3)
    float64 and faces (j, 3) int32 wound outward (qhull's triangulated facets), or None where
    the points span no volume."""
    p = np.asarray(points, np.float64)
    try:
        h = ConvexHull(p, qhull_options="Qt")
    except (QhullError, ValueError):
        return None
    if h.volume <= MIN_VOLUME_M3:
        return None
    tri = h.simplices.copy()
    a, b, c = p[tri[:, 0]], p[tri[:, 1]], p[tri[:, 2]]
    flip = np.einsum("ij,ij->i", np.cross(b - a, c - a), h.equations[:, :3]) < 0
    tri[flip] = tri[flip][:, ::-1]
    keep = np.unique(tri)
    index = np.full(len(p), -1, np.int64)
    index[keep] = np.arange(len(keep))
    return p[keep], index[tri].astype(np.int32)


class Piece:
    """A convex piece: its hull, planes and manifold, made once.

    Attributes
    ----------
    vertices : (k, 3) float64, m
    faces : (j, 3) int32
    normals : (p, 3) float64
        Outward unit normals of its facets' planes.
    offsets : (p,) float64
        Inside is ``normals @ x + offsets <= 0``.
    lo, hi : (3,) float64
        Its bounding box, m.
    """

    def __init__(self, vertices, faces):
        v = np.asarray(vertices, np.float64)
        self.vertices, self.faces = v, np.asarray(faces, np.int32)
        eq = ConvexHull(v).equations
        self.normals, self.offsets = eq[:, :3], eq[:, 3]
        self.lo, self.hi = v.min(axis=0), v.max(axis=0)
        self._manifold = None

    @property
    def manifold(self):
        if self._manifold is None:
            self._manifold = m3.Manifold.hull_points(self.vertices)
        return self._manifold

    @property
    def triangles(self) -> np.ndarray:
        return self.vertices[self.faces]

    def as_tuple(self):
        return self.vertices, self.faces


def make_piece(points, max_vertices: int | None = None):
    """The hull of ``points`` (k, 3) m as a :class:`Piece` (of at most ``max_vertices`` of
    them, ``decompose.farthest_points``), or None where it has no volume."""
    p = np.asarray(points, np.float64)
    if max_vertices is not None:
        h = hull(p)
        if h is not None and len(h[0]) > max_vertices:
            p = farthest_points(h[0], max_vertices)
    h = hull(p)
    return None if h is None else Piece(*h)


def axis_depth(piece: Piece, a, b) -> float:
    """The signed depth of the segment ``a``-``b`` (3,) m in a convex piece: the largest, over
    its points, of their distance inside the piece (positive: the segment runs inside it that
    deep); negative, a lower bound of the distance between them (the largest plane violation),
    m. Exact by bisection on the slope of the concave piecewise-linear depth along the
    segment."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    alpha = -(piece.normals @ a + piece.offsets)
    beta = piece.normals @ (b - a)

    def depth(t):
        return float(np.min(alpha - beta * t))

    lo, hi = 0.0, 1.0
    for _ in range(64):
        t = 0.5 * (lo + hi)
        slope = -beta[np.argmin(alpha - beta * t)]
        if slope > 0:
            lo = t
        elif slope < 0:
            hi = t
        else:
            return depth(t)
    return max(depth(0.0), depth(1.0), depth(0.5 * (lo + hi)))


def point_distance(triangles, point) -> float:
    """Distance from ``point`` (3,) to the nearest of ``triangles`` (t, 3, 3), m."""
    p = np.broadcast_to(np.asarray(point, np.float64), (len(triangles), 3))
    return float(np.min(triangle_distance(triangles, p)))


def segment_distance(piece: Piece, a, b) -> float:
    """Distance between the segment ``a``-``b`` and a convex piece it does not cross, m
    (golden-section search: the distance to a convex set is convex along the segment)."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    tris = piece.triangles

    def f(t):
        return point_distance(tris, a + t * (b - a))

    g = (math.sqrt(5) - 1) / 2
    lo, hi = 0.0, 1.0
    x1, x2 = hi - g * (hi - lo), lo + g * (hi - lo)
    f1, f2 = f(x1), f(x2)
    for _ in range(48):
        if f1 <= f2:
            hi, x2, f2 = x2, x1, f1
            x1 = hi - g * (hi - lo)
            f1 = f(x1)
        else:
            lo, x1, f1 = x1, x2, f2
            x2 = lo + g * (hi - lo)
            f2 = f(x2)
    return min(f1, f2, f(0.0), f(1.0))


def capsule_depth(piece: Piece, a, b, radius_m: float) -> float:
    """How deep a capsule (axis ``a``-``b``, ``radius_m``) starts inside a convex piece, m:
    its radius less the signed distance of its axis to the piece (positive: inside; negative:
    clear by at least that much)."""
    d = axis_depth(piece, a, b)
    if d >= 0 or -d >= radius_m:
        return radius_m + d
    return radius_m - segment_distance(piece, a, b)


# --- the bed -------------------------------------------------------------------------------

@dataclass(frozen=True)
class BedCheck:
    """How the pieces meet the bed where the part does.

    Attributes
    ----------
    deviation_m : float
        Largest distance from a vertex where the part meets the bed to the nearest piece, m.
    lowest_m : float
        The pieces' lowest point above the part's, m (negative: below it).
    n_vertices : int
        The part's vertices where it meets the bed.
    """

    deviation_m: float
    lowest_m: float
    n_vertices: int

    def ok(self, tolerance_m: float) -> bool:
        return self.deviation_m <= tolerance_m and abs(self.lowest_m) <= tolerance_m

    def to_dict(self) -> dict:
        return {"deviation_mm": round(1e3 * self.deviation_m, 6),
                "lowest_mm": round(1e3 * self.lowest_m, 6), "n_vertices": self.n_vertices}


def resting_vertices(vertices) -> np.ndarray:
    """(r, 3) the mesh's vertices within :data:`BED_FACE_M` of its lowest point, m."""
    v = np.asarray(vertices, np.float64)
    return v[v[:, 2] <= v[:, 2].min() + BED_FACE_M]


def _piece_distances(pieces, points) -> np.ndarray:
    """(r, p) distance from each point (r, 3) to each piece (0 inside), m; inf where a piece
    is surely farther than the nearest (its largest plane violation, a lower bound, is)."""
    points = np.asarray(points, np.float64).reshape(-1, 3)
    lower = np.stack([np.max(points @ pc.normals.T + pc.offsets, axis=1) for pc in pieces], 1)
    out = np.full(lower.shape, np.inf)
    for i in range(len(points)):
        best = np.inf
        for j in np.argsort(lower[i]):
            if lower[i, j] >= best:
                break
            d = 0.0 if lower[i, j] <= 0 else point_distance(pieces[j].triangles, points[i])
            out[i, j] = d
            best = min(best, d)
    return out


def bed_check(vertices, pieces) -> BedCheck:
    """The pieces at the bed: :class:`BedCheck` of ``pieces`` (list of :class:`Piece`) for the
    part's mesh ``vertices`` (n, 3) m."""
    rest = resting_vertices(vertices)
    z0 = float(np.asarray(vertices)[:, 2].min())
    d = _piece_distances(pieces, rest).min(axis=1)
    return BedCheck(deviation_m=float(d.max()),
                    lowest_m=float(min(p.lo[2] for p in pieces) - z0), n_vertices=len(rest))


def correct_bed(vertices, pieces, tolerance_m: float):
    """Pieces that meet the bed where the part does (the module's docstring says how).

    Parameters
    ----------
    vertices : (n, 3) float
        The part's mesh vertices, m.
    pieces : list of Piece
    tolerance_m : float
        A resting vertex this close to a piece is met.

    Returns
    -------
    pieces : list of Piece
    n_added : int
        Resting vertices added to a piece's hull.
    n_clipped : int
        Pieces clipped at the bed.
    """
    z0 = float(np.asarray(vertices)[:, 2].min())
    out, clipped = [], 0
    for pc in pieces:
        if pc.lo[2] < z0 - tolerance_m:
            part = pc.manifold.trim_by_plane([0.0, 0.0, 1.0], z0)
            new = _piece_of(part)
            clipped += 1
            if new is None:
                continue
            pc = new
        out.append(pc)
    rest = resting_vertices(vertices)
    d = _piece_distances(out, rest)
    nearest = d.argmin(axis=1)
    far = (d.min(axis=1) > tolerance_m) & (d.min(axis=1) <= BED_REACH_M)
    added = 0
    for j in np.unique(nearest[far]):
        extra = rest[far & (nearest == j)]
        new = make_piece(np.vstack([out[j].vertices, extra]))
        if new is not None:
            out[j] = new
            added += len(extra)
    return out, added, clipped


def _piece_of(manifold):
    """The :class:`Piece` hull of a manifold's vertices, or None (empty, a sliver)."""
    if manifold.is_empty() or manifold.volume() <= MIN_VOLUME_M3:
        return None
    return make_piece(manifold.to_mesh64().vert_properties)


# --- the hooks -----------------------------------------------------------------------------

@dataclass(frozen=True)
class HookCheck:
    """The pieces against the hooks, per candidate point.

    Attributes
    ----------
    depth_m : (n,) float64
        How deep the point's wire or tip starts inside a piece, m (positive: inside; negative:
        clear by at least that much).
    bulge_m : (n,) float64
        The largest distance from the true solid of a piece's point near the hook, m (NaN:
        not measured, the mesh is not a closed solid).
    """

    depth_m: np.ndarray
    bulge_m: np.ndarray

    def failing(self, tolerance_m: float) -> np.ndarray:
        """(n,) bool: starts inside a piece, or a piece bulges past the tolerance near it."""
        return (self.depth_m > 0) | (np.nan_to_num(self.bulge_m) > tolerance_m)

    def to_dict(self, tolerance_m: float) -> dict:
        f = self.failing(tolerance_m)
        b = self.bulge_m[np.isfinite(self.bulge_m)]
        return {"n_failing": int(f.sum()),
                "n_inside": int((self.depth_m > 0).sum()),
                "max_start_inside_mm": round(1e3 * max(0.0, float(self.depth_m.max(initial=0))),
                                             6),
                "max_bulge_mm": None if not len(b) else round(1e3 * float(b.max()), 6)}


class _Near:
    """The neighbourhoods of the hooks: boxes about each wire and tip, and the pieces near."""

    def __init__(self, hooks: Hooks, z_top_m: float):
        r, near = hooks.wire_radius_m, NEAR_M
        w = r + near
        self.hooks, self.boxes, self.lo, self.hi = hooks, [], [], []
        self.frames = frames = hooks.frames()
        self.half_width_m = w
        for i in range(len(hooks)):
            m = np.hstack([frames[i], [[hooks.xy_m[i, 0]], [hooks.xy_m[i, 1]], [0.0]]])
            z0 = hooks.tip_z_m - w
            wire = _box([-w, -w, z0], [w, w, max(z_top_m + near, hooks.tip_z_m + w)])
            tip = _box([-w, -w, z0], [hooks.tip_length_m + w, w, hooks.tip_z_m + w])
            box = (wire + tip).transform(m)
            bb = np.asarray(box.bounding_box())
            self.boxes.append(box)
            self.lo.append(bb[:3])
            self.hi.append(bb[3:])
        self.lo, self.hi = np.array(self.lo).reshape(-1, 3), np.array(self.hi).reshape(-1, 3)

    def planes(self, i: int) -> list:
        """The four upright sides of hook ``i``'s neighbourhood grown by
        :data:`CUT_MARGIN_M`, as (outward normal (3,), a point (3,)) pairs."""
        h, f = self.hooks, self.frames[i]
        x, y = f[:, 0], f[:, 1]
        base = np.r_[h.xy_m[i], h.tip_z_m]
        w = self.half_width_m + CUT_MARGIN_M
        return [(-x, base - w * x), (x, base + (h.tip_length_m + w) * x),
                (-y, base - w * y), (y, base + w * y)]

    def hooks_near(self, piece: Piece, rows) -> list:
        return [i for i in rows
                if np.all(piece.lo <= self.hi[i]) and np.all(self.lo[i] <= piece.hi)]


def _box(lo, hi):
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    return m3.Manifold.cube(hi - lo).translate(lo)


def max_distance(tp: TruePart, manifold, floor_m: float = 0.0):
    """The largest distance from the true surface over a region outside the solid, by branch
    and bound over its surface's triangles (those on the true surface, at distance 0, left
    out): found to within :data:`PRECISION_M` where it exceeds ``floor_m``, else only bounded
    by ``floor_m``.

    Parameters
    ----------
    tp : TruePart
    manifold : manifold3d.Manifold
        A region outside the solid (a piece less the solid, near a hook).
    floor_m : float
        Triangles whose bound is at most this are not split further.

    Returns
    -------
    value : float
        The largest distance found, m (the bound where :data:`MAX_EVALUATIONS` ran out).
    point : (3,) float or None
        Where.
    """
    if manifold.is_empty() or manifold.volume() <= MIN_VOLUME_M3:
        return 0.0, None
    mesh = manifold.to_mesh64()
    v = np.asarray(mesh.vert_properties, np.float64)[:, :3]
    f = np.asarray(mesh.tri_verts, np.int64)
    runs = np.asarray(mesh.run_index, np.int64)
    origin = np.repeat(np.asarray(mesh.run_original_id), np.diff(runs) // 3)
    f = f[origin != tp.solid_id]
    if not len(f):
        return 0.0, None
    used = np.unique(f)
    d, _, t = np.zeros(len(v)), None, np.zeros(len(v), np.int64)
    d[used], _, t[used] = tp.distance(v[used])
    tris, dist, near = v[f], d[f], t[f]
    k = used[int(np.argmax(d[used]))]
    best, where = float(d[k]), v[k]
    budget = MAX_EVALUATIONS - len(used)
    while len(tris):
        edge = np.max(np.linalg.norm(tris - np.roll(tris, 1, axis=1), axis=2), axis=1)
        # the distance is 1-Lipschitz: within a triangle's covering radius of a vertex
        ub = np.minimum(_bound(tp, tris, near), dist.max(axis=1) + edge / math.sqrt(3))
        split = (ub > max(best + PRECISION_M, floor_m)) & (edge > MIN_EDGE_M)
        if not split.any():
            break
        if budget < 3 * split.sum():
            return max(best, float(ub[split].max())), where
        tris, dist, near = tris[split], dist[split], near[split]
        mids = 0.5 * (tris + np.roll(tris, -1, axis=1))  # (m, 3, 3): edges 01, 12, 20
        md, _, mt = tp.distance(mids.reshape(-1, 3))
        budget -= mids.shape[0] * 3
        md, mt = md.reshape(-1, 3), mt.reshape(-1, 3)
        k = int(np.argmax(md))
        if md.flat[k] > best:
            best, where = float(md.flat[k]), mids.reshape(-1, 3)[k]
        tris, dist, near = _subdivide(tris, dist, near, mids, md, mt)
    return best, where


def _bound(tp: TruePart, tris, near) -> np.ndarray:
    """(m,) upper bounds of the distance to the true surface over each triangle (m, 3, 3).

    The distance to the surface is at most the distance to any one true triangle, a convex
    function, itself at most its affine interpolation between the triangle's vertices: the
    bound is the largest, over the triangle, of the least of those interpolations for the true
    triangles nearest its three vertices (``near`` (m, 3)). The least of affine functions is
    concave, so its largest value is at a vertex of their arrangement: a corner, a crossing
    of two on an edge, or a point where three are equal.
    """
    m = len(tris)
    cand = tp.triangles[near]  # (m, j, 3, 3): the three candidates
    pts = np.broadcast_to(tris[:, None, :, :], (m, 3, 3, 3))  # (m, j, vertex, 3)
    tri = np.broadcast_to(cand[:, :, None], (m, 3, 3, 3, 3))
    dist = triangle_distance(tri.reshape(-1, 3, 3), pts.reshape(-1, 3)).reshape(m, 3, 3)
    lam = [np.eye(3)[k] for k in range(3)]
    for k1, k2 in ((0, 1), (1, 2), (2, 0)):
        for j1, j2 in ((0, 1), (1, 2), (2, 0)):
            g1 = dist[:, j1, k1] - dist[:, j2, k1]
            g2 = dist[:, j1, k2] - dist[:, j2, k2]
            with np.errstate(divide="ignore", invalid="ignore"):
                t = np.clip(np.nan_to_num(g1 / (g1 - g2), nan=0.0), 0.0, 1.0)
            w = np.zeros((m, 3))
            w[:, k1], w[:, k2] = 1 - t, t
            lam.append(w)
    rows = np.stack([dist[:, 0] - dist[:, 1], dist[:, 0] - dist[:, 2], np.ones((m, 3))], 1)
    rhs = np.broadcast_to([0.0, 0.0, 1.0], (m, 3))
    det = np.linalg.det(rows)
    ok = np.abs(det) > 1e-30
    inner = np.zeros((m, 3))
    inner[ok] = np.linalg.solve(rows[ok], rhs[ok][..., None])[..., 0]
    inner[~ok | np.any(inner < 0, axis=1)] = np.eye(3)[0]
    lam.append(inner)
    lam = np.stack([np.broadcast_to(x, (m, 3)) for x in lam], 1)  # (m, c, 3)
    value = np.einsum("mck,mjk->mcj", lam, dist).min(axis=2)
    return value.max(axis=1)


def triangle_distance(triangles, points) -> np.ndarray:
    """(n,) distance from each point (n, 3) to its triangle (n, 3, 3), m (the closest point by
    the triangle's Voronoi regions, Ericson's *Real-Time Collision Detection* 5.1.5)."""
    a, b, c = triangles[:, 0], triangles[:, 1], triangles[:, 2]
    p = points
    ab, ac, ap = b - a, c - a, p - a

    def dot(x, y):
        return np.einsum("ij,ij->i", x, y)

    d1, d2 = dot(ab, ap), dot(ac, ap)
    bp, cp = p - b, p - c
    d3, d4 = dot(ab, bp), dot(ac, bp)
    d5, d6 = dot(ab, cp), dot(ac, cp)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = va + vb + vc
        v_in, w_in = vb / denom, vc / denom
        q = a + ab * v_in[:, None] + ac * w_in[:, None]
        t_ab = d1 / (d1 - d3)
        t_ac = d2 / (d2 - d6)
        t_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
    cases = [
        (d1 <= 0) & (d2 <= 0), (d3 >= 0) & (d4 <= d3), (d6 >= 0) & (d5 <= d6),
        (vc <= 0) & (d1 >= 0) & (d3 <= 0), (vb <= 0) & (d2 >= 0) & (d6 <= 0),
        (va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0)]
    values = [a, b, c, a + ab * t_ab[:, None], a + ac * t_ac[:, None],
              b + (c - b) * t_bc[:, None]]
    done = np.zeros(len(p), bool)
    for case, val in zip(cases, values, strict=True):
        sel = case & ~done
        q[sel] = val[sel]
        done |= sel
    return np.linalg.norm(np.nan_to_num(q) - p, axis=1)


def _subdivide(tris, dist, near, mids, md, mt):
    """Each triangle split into four at its edge midpoints, with the vertices' distances and
    nearest true triangles carried."""
    a, b, c = tris[:, 0], tris[:, 1], tris[:, 2]
    ab, bc, ca = mids[:, 0], mids[:, 1], mids[:, 2]
    da, db, dc = dist[:, 0], dist[:, 1], dist[:, 2]
    dab, dbc, dca = md[:, 0], md[:, 1], md[:, 2]
    na, nb, nc = near[:, 0], near[:, 1], near[:, 2]
    nab, nbc, nca = mt[:, 0], mt[:, 1], mt[:, 2]
    t = np.concatenate([np.stack(x, 1) for x in ((a, ab, ca), (ab, b, bc), (ca, bc, c),
                                                 (ab, bc, ca))])
    d = np.concatenate([np.stack(x, 1) for x in ((da, dab, dca), (dab, db, dbc), (dca, dbc, dc),
                                                 (dab, dbc, dca))])
    n = np.concatenate([np.stack(x, 1) for x in ((na, nab, nca), (nab, nb, nbc), (nca, nbc, nc),
                                                 (nab, nbc, nca))])
    return t, d, n


def _outside(tp: TruePart, piece: Piece):
    """The part of a piece outside the solid (a manifold), None where there is none."""
    out = piece.manifold - tp.solid
    if out.is_empty() or out.volume() <= MIN_VOLUME_M3:
        return None
    return out


def _hook_figures(tp, near: _Near, piece: Piece, outside, i: int, axes, floor_m=0.0):
    """(depth, bulge, worst point) of one piece at hook ``i``."""
    wa, wb, ta, tb = axes
    r = near.hooks.wire_radius_m
    depth = max(capsule_depth(piece, wa[i], wb[i], r), capsule_depth(piece, ta[i], tb[i], r))
    if tp.solid is None:
        return depth, math.nan, None
    if outside is None:
        return depth, 0.0, None
    bulge, where = max_distance(tp, outside ^ near.boxes[i], floor_m)
    return depth, bulge, where


def hook_table(tp: TruePart, pieces, hooks: Hooks, near: _Near | None = None, rows=None,
               floor_m: float = 0.0, memo: dict | None = None):
    """Per point and piece: how deep the hook starts in it, how far it bulges near it.

    Parameters
    ----------
    rows : sequence of int, optional
        The points to measure (default all; the others' entries stay as not near).
    floor_m : float
        Bulges up to this only bounded (:func:`max_distance`).
    memo : dict, optional
        Columns already measured, by piece (``id``), for all points at this floor: a piece
        kept from an earlier table is not measured again; filled with the new ones.

    Returns
    -------
    depth : (n, p) float
        m (-inf where the piece is not near the hook).
    bulge : (n, p) float
        m (0 where not near; NaN where not measured).
    """
    near = near or _Near(hooks, max(p.hi[2] for p in pieces))
    every = rows is None
    rows = range(len(hooks)) if every else rows
    axes = hooks.axes()
    depth = np.full((len(hooks), len(pieces)), -np.inf)
    bulge = np.zeros((len(hooks), len(pieces)))
    for j, pc in enumerate(pieces):
        if memo is not None and every and id(pc) in memo:
            depth[:, j], bulge[:, j] = memo[id(pc)][1:]
            continue
        outside = None if tp.solid is None else _outside(tp, pc)
        for i in rows:
            if np.all(pc.lo <= near.hi[i]) and np.all(near.lo[i] <= pc.hi):
                depth[i, j], bulge[i, j], _ = _hook_figures(tp, near, pc, outside, i, axes,
                                                            floor_m)
        if memo is not None and every:
            memo[id(pc)] = (pc, depth[:, j].copy(), bulge[:, j].copy())
    return depth, bulge


def hook_check(tp: TruePart, pieces, hooks: Hooks, near: _Near | None = None,
               floor_m: float = 0.0, memo: dict | None = None) -> HookCheck:
    """The pieces against each hook (:class:`HookCheck`); bulges up to ``floor_m`` only
    bounded (:func:`max_distance`); ``memo`` as :func:`hook_table`'s."""
    if not len(hooks):
        return HookCheck(np.zeros(0), np.zeros(0))
    depth, bulge = hook_table(tp, pieces, hooks, near, floor_m=floor_m, memo=memo)
    return HookCheck(depth_m=depth.max(axis=1, initial=-NEAR_M),
                     bulge_m=bulge.max(axis=1, initial=0.0))


def inside_part(tp: TruePart, hooks: Hooks, rows) -> np.ndarray:
    """(len(rows),) bool: whether each hook's wire or tip starts inside the true part itself
    (a square prism about its axis, the wire's radius from it, meets the solid), which no
    refinement of the pieces can clear. False where the mesh is not a closed solid."""
    out = np.zeros(len(rows), bool)
    if tp.solid is None:
        return out
    r, f = hooks.wire_radius_m, hooks.frames()
    z_top = float(tp.vertices[:, 2].max())
    for k, i in enumerate(rows):
        m = np.hstack([f[i], [[hooks.xy_m[i, 0]], [hooks.xy_m[i, 1]], [0.0]]])
        z0 = hooks.tip_z_m - r
        wire = _box([-r, -r, z0], [r, r, max(z_top, hooks.tip_z_m) + r])
        tip = _box([-r, -r, z0], [hooks.tip_length_m + r, r, hooks.tip_z_m + r])
        hit = ((wire + tip).transform(m) ^ tp.solid).volume()
        out[k] = hit > MIN_VOLUME_M3
    return out


# --- refinement ----------------------------------------------------------------------------

@dataclass(frozen=True)
class Refinement:
    """What refinement did.

    Attributes
    ----------
    n_replaced : int
        Pieces replaced by their true material's parts.
    n_cuts : int
        Plane cuts made.
    n_added : int
        Pieces added (after - before).
    budget_spent : bool
        Stopped by the pieces it may add.
    timed_out : bool
        Stopped by the time cap.
    n_dropped : int
        Slivers of the booleans dropped (each under :data:`MIN_VOLUME_M3`).
    """

    n_replaced: int = 0
    n_cuts: int = 0
    n_added: int = 0
    budget_spent: bool = False
    timed_out: bool = False
    n_dropped: int = 0


def refine(tp: TruePart, pieces, hooks: Hooks, failing, tolerance_m: float, max_added: int,
           max_seconds: float, max_hull_vertices: int | None = None, near: _Near | None = None):
    """Pieces refined where points fail (the module's docstring says how).

    Parameters
    ----------
    tp : TruePart
        Its ``solid`` must exist.
    pieces : list of Piece
    hooks : Hooks
    failing : (n,) bool
        The points to make pass.
    tolerance_m : float
        Bulge allowed near a hook, m.
    max_added : int
        Pieces the refinement may add.
    max_seconds : float
        Time it may take, s.
    max_hull_vertices : int, optional
        Cap on a new piece's vertices (``decompose.farthest_points``: a capped hull lies inside the
        uncapped one).

    Returns
    -------
    (list of Piece, Refinement)
    """
    t0 = time.perf_counter()
    near = near or _Near(hooks, max(p.hi[2] for p in pieces))
    rows = np.flatnonzero(failing)
    axes = hooks.axes()
    offending = _offending(tp, pieces, hooks, near, rows, tolerance_m)
    if not offending:
        return list(pieces), Refinement()
    kept = [p for j, p in enumerate(pieces) if j not in set(offending)]
    queue = _Worst(lambda manifold: _parts(tp, near, manifold, rows, axes, tolerance_m))
    accepted, cuts = [], 0
    timed_out = spent = False
    for j in offending:
        queue.push(pieces[j].manifold ^ tp.solid)
    while queue.heap:
        score, _, comp, pc, where, hook = heapq.heappop(queue.heap)
        if -score <= 0 or where is None:
            accepted.append(pc)
            continue
        if len(kept) + len(accepted) + len(queue.heap) + 2 - len(pieces) > max_added:
            spent = True
        elif time.perf_counter() - t0 > max_seconds:
            timed_out = True
        if spent or timed_out:
            accepted.append(pc)
            continue
        halves = _cut(tp, comp, where, near.planes(hook))
        cuts += 1
        for h in halves:
            queue.push(h)
    final = kept + [_capped(p, max_hull_vertices) for p in accepted]
    final = [p for p in final if p is not None]
    return final, Refinement(n_replaced=len(offending), n_cuts=cuts,
                             n_added=len(final) - len(pieces), budget_spent=spent,
                             timed_out=timed_out, n_dropped=queue.dropped)


class _Worst:
    """The refinement's parts, the worst violation first (a heap of (-violation, the order
    pushed, part, Piece, where to cut, hook)); ``parts`` gives a manifold's (:func:`_parts`)."""

    def __init__(self, parts):
        self.parts, self.heap, self.count, self.dropped = parts, [], 0, 0

    def push(self, manifold) -> None:
        """Push the parts of ``manifold`` kept, counting those dropped."""
        kept, n = self.parts(manifold)
        self.dropped += n
        for comp, pc, (score, where, hook) in kept:
            self.count += 1
            heapq.heappush(self.heap, (-score, self.count, comp, pc, where, hook))


def _offending(tp, pieces, hooks: Hooks, near: _Near, rows, tolerance_m: float) -> list:
    """The pieces (their indices, ascending) a failing point's hook (``rows``) starts inside
    or that bulge past ``tolerance_m`` near it."""
    depth, bulge = hook_table(tp, pieces, hooks, near, rows, tolerance_m)
    bad = (depth[rows] > 0) | (bulge[rows] > tolerance_m)
    return sorted(set(np.flatnonzero(bad.any(axis=0)).tolist()))


def _parts(tp, near: _Near, manifold, rows, axes, tolerance_m):
    """The parts of ``manifold`` a refinement keeps, each (part, its Piece, its
    :func:`_violation`), in order, and how many it drops (too thin, or no hull)."""
    out, dropped = [], 0
    for comp in manifold.decompose():
        pc = _piece_of(comp) if comp.volume() > MIN_VOLUME_M3 else None
        if pc is None:
            dropped += 1
            continue
        out.append((comp, pc, _violation(tp, near, pc, rows, axes, tolerance_m)))
    return out, dropped


def _capped(piece: Piece, max_vertices):
    if max_vertices is None or len(piece.vertices) <= max_vertices:
        return piece
    return make_piece(piece.vertices, max_vertices)


def _violation(tp, near: _Near, piece: Piece, rows, axes, tolerance_m):
    """How far a candidate piece fails the worst failing hook near it (<= 0: it passes them
    all), the point to cut at (its worst bulge) and that hook."""
    outside = _outside(tp, piece)
    worst, where, hook = -math.inf, None, -1
    for i in near.hooks_near(piece, rows):
        d, b, w = _hook_figures(tp, near, piece, outside, i, axes, floor_m=tolerance_m)
        v = max(d if d > 0 else -math.inf, b - tolerance_m)
        if v > worst:
            worst, where, hook = v, w, i
    return worst, where, hook


def _cut(tp: TruePart, comp, where, box_planes=()):
    """A part split by a plane of the true surface near its worst bulge ``where``, or by the
    sides of the hook's neighbourhood.

    The candidates are the plane through the nearest true point square to the bulge, the
    planes of the true triangles within twice the bulge of ``where`` that face it (nearest
    first, at most :data:`CUT_CANDIDATES`), each moved :data:`CUT_OFFSET_M` outward (the true
    face's own material stays behind it, not a film of it in front), and ``box_planes`` (the
    sides of the hook's neighbourhood, grown by :data:`CUT_MARGIN_M`: a cut there parts the
    material far from the hook from the near, whose hull no longer spans what the far one
    closes, such as a pocket's rim). The first that leaves ``where`` outside both sides' hulls
    is taken. Where none does, the part is split by all four sides one after the other
    (:func:`_localize`: no one side parts a rim's far stretches from its near one); where that
    parts nothing, the candidate that leaves ``where`` least deep inside the hulls is taken,
    and where no candidate splits the part, the plane through its centre across its longest
    extent. Returns the parts (two or more).
    """
    best, best_depth = _best_split(comp, where, _surface_planes(tp, where) + list(box_planes))
    if best_depth > 0 and box_planes:
        local = _localize(comp, box_planes)
        if len(local) > 1:
            return local
    if best is not None:
        return best
    v = np.asarray(comp.to_mesh64().vert_properties)[:, :3]
    c = v.mean(axis=0)
    _, _, vt = np.linalg.svd(v - c, full_matrices=False)
    return comp.split_by_plane(vt[0].tolist(), float(vt[0] @ c))


def _surface_planes(tp: TruePart, where) -> list:
    """:func:`_cut`'s planes of the true surface near ``where``, each (normal, a point of it):
    through the nearest true point square to the bulge, then those of the true triangles within
    twice the bulge that face it, nearest first, each once, at most :data:`CUT_CANDIDATES`."""
    d, s, _ = tp.distance(where[None])
    tri = tp.triangles
    near = triangle_distance(tri, np.broadcast_to(where, (len(tri), 3)))
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(normal, axis=1)
    ok = (length > 0) & (near <= 2 * d[0] + CUT_OFFSET_M)
    normal[ok] /= length[ok, None]
    facing = np.einsum("ij,ij->i", normal, where - tri[:, 0])
    rows = np.flatnonzero(ok & (facing > CUT_OFFSET_M))
    planes = [(where - s[0], s[0])]
    seen = []
    for k in rows[np.argsort(near[rows])]:
        key = np.r_[normal[k], normal[k] @ tri[k, 0]]
        if any(np.abs(key - x).max() < 1e-9 for x in seen):
            continue
        seen.append(key)
        planes.append((normal[k], tri[k, 0]))
        if len(planes) > CUT_CANDIDATES:
            break
    return planes


def _best_split(comp, where, planes):
    """Of the splits of ``comp`` by ``planes`` (each moved :data:`CUT_OFFSET_M` along its
    normal) that leave no sliver, the first that leaves ``where`` outside both parts' hulls,
    else the one that leaves it least deep inside. Returns (the parts or None, that depth)."""
    best, best_depth = None, math.inf
    for u, origin in planes:
        if np.linalg.norm(u) == 0:
            continue
        u = u / np.linalg.norm(u)
        halves = comp.split_by_plane(u.tolist(), float(u @ origin) + CUT_OFFSET_M)
        if min(h.volume() for h in halves) <= MIN_VOLUME_M3:
            continue
        depth = max(_depth_in_hull(h, where) for h in halves)
        if depth < best_depth:
            best, best_depth = halves, depth
        if depth <= 0:
            break
    return best, best_depth


def _localize(comp, box_planes) -> list:
    """A part split by the sides of a hook's neighbourhood one after the other, into what lies
    beyond each side and what lies within them all: disjoint parts, the near one holding only
    the material by the hook (a pocket's rim spans no more than its stretch there)."""
    out, rest = [], comp
    for u, origin in box_planes:
        u = np.asarray(u, np.float64) / np.linalg.norm(u)
        beyond, rest_ = rest.split_by_plane(u.tolist(), float(u @ origin))
        if beyond.volume() > MIN_VOLUME_M3 and rest_.volume() > MIN_VOLUME_M3:
            out.append(beyond)
            rest = rest_
    return out + [rest]


def _depth_in_hull(manifold, point) -> float:
    """How deep ``point`` lies inside the hull of a manifold's vertices, m (<= 0: outside)."""
    v = np.asarray(manifold.to_mesh64().vert_properties)[:, :3]
    try:
        eq = ConvexHull(v).equations
    except (QhullError, ValueError):
        return -math.inf
    return float(-np.max(eq[:, :3] @ point + eq[:, 3]))


# --- the whole -----------------------------------------------------------------------------

@dataclass(frozen=True)
class Colliders:
    """The pieces made true at the bed and the hooks, and what it took.

    Attributes
    ----------
    pieces : list of (verts (k, 3) float64, faces (j, 3) int32)
        The pieces to simulate, m.
    hooks : Hooks
        The points checked.
    bed_before, bed_after : BedCheck
    before, after : HookCheck
        The pieces as decomposed, and as simulated.
    n_pieces_before : int
    refinement : Refinement
    bed_added : int
        Resting vertices added to pieces.
    bed_clipped : int
        Pieces clipped at the bed.
    reasons : tuple of (str or None)
        Per point: why it still fails (None: it passes).
    solid : bool
        Whether the mesh is a closed solid (else bulges are not measured, nothing refined).
    tolerance_m, bed_tolerance_m : float
    seconds : dict
        'bed', 'check', 'refine': time each took, s.
    """

    pieces: list
    hooks: Hooks
    bed_before: BedCheck
    bed_after: BedCheck
    before: HookCheck
    after: HookCheck
    n_pieces_before: int
    refinement: Refinement
    bed_added: int
    bed_clipped: int
    reasons: tuple
    solid: bool
    tolerance_m: float
    bed_tolerance_m: float
    seconds: dict = field(default_factory=dict)

    @property
    def method(self) -> str:
        """What was done, in words."""
        done = []
        if self.bed_added or self.bed_clipped:
            done.append(f"bed: {self.bed_added} resting vertices added to the nearest pieces"
                        + (f", {self.bed_clipped} pieces clipped at the bed"
                           if self.bed_clipped else ""))
        r = self.refinement
        if r.n_replaced:
            done.append(f"hooks: {r.n_replaced} pieces replaced by their true material split "
                        f"by {r.n_cuts} planes of the true surface (+{r.n_added} pieces)"
                        + ("; stopped: piece budget spent" if r.budget_spent else "")
                        + ("; stopped: time cap" if r.timed_out else ""))
        if not r.n_replaced and self.before.failing(self.tolerance_m).any():
            done.append("hooks: not refined")
        return "; ".join(done) or "none needed"

    def grasp_figures(self, xy, yaw):
        """Each grasp's figures, the worst of its four hooks.

        Parameters
        ----------
        xy : (k, 4, 2) float
            Hook positions, m.
        yaw : (k, 4) float
            Tip directions, rad.

        Returns
        -------
        depth : (k,) float
            How deep its wires or tips start inside the pieces, m (<= 0: clear; NaN: a hook
            that was not checked).
        bulge : (k,) float
            The pieces' largest bulge near its hooks, m (NaN: not checked, or not measured).
        reason : list of (str or None)
            Why its worst failing hook still fails (None: all pass).
        """
        row = self.rows_of(xy, yaw)
        ok = row >= 0
        depth = np.where(ok, self.after.depth_m[np.maximum(row, 0)], np.nan)
        bulge = np.where(ok, self.after.bulge_m[np.maximum(row, 0)], np.nan)
        k = len(row)
        if not len(self.hooks):
            return np.full(k, np.nan), np.full(k, np.nan), [None] * k
        d = depth.max(axis=1)
        b = bulge.max(axis=1)
        reasons = []
        for g in range(k):
            r = [self.reasons[i] for i in row[g] if i >= 0 and self.reasons[i]]
            reasons.append(r[0] if r else None)
        return d, b, reasons

    def rows_of(self, xy, yaw) -> np.ndarray:
        """(k, 4) int: the checked point of each hook (-1: none)."""
        p = np.asarray(xy, np.float64)
        y = np.asarray(yaw, np.float64)
        shape = y.shape
        if not len(self.hooks):
            return np.full(shape, -1)
        key = np.column_stack([p.reshape(-1, 2), np.cos(y).ravel(), np.sin(y).ravel()])
        ref = np.column_stack([self.hooks.xy_m, self.hooks.dir_xy])
        dist, idx = cKDTree(ref).query(key, distance_upper_bound=IDENTITY_TOL_M)
        return np.where(np.isfinite(dist), idx, -1).reshape(shape)

    def moved(self, m) -> Colliders:
        """The same, moved by a part-frame motion ``m`` (``planning.copies.PartMotion``)."""
        h = dataclasses.replace(self.hooks, xy_m=m.apply_xy(self.hooks.xy_m),
                                dir_xy=m.turn_xy(self.hooks.dir_xy),
                                tip_z_m=self.hooks.tip_z_m + float(m.offset_m[2]))
        return dataclasses.replace(self, pieces=[(m.apply(v), f) for v, f in self.pieces],
                                   hooks=h)


def colliders_to_dict(c: Colliders) -> dict:
    """A :class:`Colliders` less its pieces as a JSON-ready dict (the cache keeps it beside
    them); :func:`colliders_from_dict` reads it back exactly."""
    h = c.hooks
    return {"hooks": {"xy_m": h.xy_m.tolist(), "dir_xy": h.dir_xy.tolist(),
                      "wire_radius_m": h.wire_radius_m, "tip_length_m": h.tip_length_m,
                      "tip_z_m": h.tip_z_m, "wire_length_m": h.wire_length_m},
            "bed_before": c.bed_before.__dict__, "bed_after": c.bed_after.__dict__,
            "before": {"depth_m": c.before.depth_m.tolist(), "bulge_m": c.before.bulge_m.tolist()},
            "after": {"depth_m": c.after.depth_m.tolist(), "bulge_m": c.after.bulge_m.tolist()},
            "n_pieces_before": c.n_pieces_before, "refinement": c.refinement.__dict__,
            "bed_added": c.bed_added, "bed_clipped": c.bed_clipped, "reasons": list(c.reasons),
            "solid": c.solid, "tolerance_m": c.tolerance_m, "bed_tolerance_m": c.bed_tolerance_m,
            "seconds": c.seconds}


def colliders_from_dict(d: dict, pieces) -> Colliders:
    """The :class:`Colliders` of :func:`colliders_to_dict`'s dict and its ``pieces``."""
    h = d["hooks"]
    hooks = Hooks(np.asarray(h["xy_m"], np.float64).reshape(-1, 2),
                  np.asarray(h["dir_xy"], np.float64).reshape(-1, 2), h["wire_radius_m"],
                  h["tip_length_m"], h["tip_z_m"], h["wire_length_m"])

    def check(x):
        return HookCheck(np.asarray(x["depth_m"], np.float64), np.asarray(x["bulge_m"], np.float64))

    return Colliders(pieces=list(pieces), hooks=hooks, bed_before=BedCheck(**d["bed_before"]),
                     bed_after=BedCheck(**d["bed_after"]), before=check(d["before"]),
                     after=check(d["after"]), n_pieces_before=d["n_pieces_before"],
                     refinement=Refinement(**d["refinement"]), bed_added=d["bed_added"],
                     bed_clipped=d["bed_clipped"], reasons=tuple(d["reasons"]), solid=d["solid"],
                     tolerance_m=d["tolerance_m"], bed_tolerance_m=d["bed_tolerance_m"],
                     seconds=dict(d["seconds"]))


def make_true(vertices, faces, pieces, hooks: Hooks, tolerance_m: float, bed_tolerance_m: float,
              max_added: int, max_seconds: float, max_hull_vertices: int | None = None
              ) -> Colliders:
    """Check the pieces at the bed and the hooks, correct and refine them where they fail.

    Parameters
    ----------
    vertices : (n, 3) float
        The part's mesh, m, in the placement in use.
    faces : (m, 3) int
    pieces : list of (verts (k, 3), faces (j, 3))
        Its convex pieces, m.
    hooks : Hooks
        The candidate points' hooks.
    tolerance_m : float
        Bulge allowed near a hook, m.
    bed_tolerance_m : float
        Distance allowed between the pieces and the part where it meets the bed, m.
    max_added : int
        Pieces refinement may add (0: check only).
    max_seconds : float
        Time refinement may take, s.
    max_hull_vertices : int, optional
        Cap on a new piece's vertices.

    Returns
    -------
    Colliders
    """
    seconds = {}
    t0 = time.perf_counter()
    tp = TruePart(vertices, faces)
    base = [Piece(v, f) for v, f in pieces]
    bed_before = bed_check(tp.vertices, base)
    current, added, clipped = base, 0, 0
    if not bed_before.ok(bed_tolerance_m):
        current, added, clipped = correct_bed(tp.vertices, base, bed_tolerance_m)
    seconds["bed"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    z_top = max(float(tp.vertices[:, 2].max()), max(p.hi[2] for p in base))
    near = _Near(hooks, z_top)
    floor = FLOOR_FRACTION * tolerance_m
    memo = {}  # a piece kept from one set of pieces to the next is measured once
    before = hook_check(tp, base, hooks, near, floor, memo)
    checked = before if current is base else hook_check(tp, current, hooks, near, floor, memo)
    seconds["check"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    failing = checked.failing(tolerance_m)
    in_part = np.zeros(len(hooks), bool)
    rows = np.flatnonzero(checked.depth_m > 0)
    in_part[rows] = inside_part(tp, hooks, rows)
    refinement = Refinement()
    todo = failing & ~in_part
    if todo.any() and tp.solid is not None and max_added > 0:
        current, refinement = refine(tp, current, hooks, todo, tolerance_m, max_added,
                                     max_seconds, max_hull_vertices, near)
        if not bed_check(tp.vertices, current).ok(bed_tolerance_m):
            current, more, cl = correct_bed(tp.vertices, current, bed_tolerance_m)
            added, clipped = added + more, clipped + cl
    seconds["refine"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    after = (checked if refinement.n_replaced == 0 else
             hook_check(tp, current, hooks, near, floor, memo))
    bed_after = bed_check(tp.vertices, current)
    seconds["check"] += time.perf_counter() - t0
    reasons = [None] * len(hooks)
    for i in np.flatnonzero(after.failing(tolerance_m)):
        reasons[i] = _reason(after, i, in_part[i], tp.solid is not None, max_added,
                             refinement, tolerance_m)
    return Colliders(pieces=[p.as_tuple() for p in current], hooks=hooks, bed_before=bed_before,
                     bed_after=bed_after, before=before, after=after,
                     n_pieces_before=len(pieces), refinement=refinement, bed_added=added,
                     bed_clipped=clipped, reasons=tuple(reasons), solid=tp.solid is not None,
                     tolerance_m=tolerance_m, bed_tolerance_m=bed_tolerance_m, seconds=seconds)


def _reason(check: HookCheck, i: int, inside_part: bool, solid: bool, max_added: int,
            r: Refinement, tolerance_m: float) -> str:
    """Why point ``i`` still fails the check, in words."""
    d, b = check.depth_m[i], check.bulge_m[i]
    what = (f"its hook starts {1e3 * d:.3g} mm inside the convex pieces" if d > 0 else
            f"the convex pieces bulge {1e3 * b:.3g} mm past the part near its hook "
            f"(tolerance {1e3 * tolerance_m:g} mm)")
    if inside_part:
        why = "the hook starts inside the part itself"
    elif not solid:
        why = "the part's mesh is not a closed solid, the pieces cannot be refined against it"
    elif max_added == 0:
        why = "refinement is off (--refine-pieces 0)"
    elif r.timed_out:
        why = "refinement stopped at its time cap"
    elif r.budget_spent:
        why = f"refinement spent its budget of pieces (--refine-pieces {max_added})"
    else:
        why = "refinement found no cut that clears it"
    return f"{what}: {why}"
