"""Copies of one body inside a file: the same shape translated, and turned about the
vertical. Pure geometry.

A build plate often holds many copies of one part. A copy's plan and validation are the first
copy's, moved: its candidates, hooks and part are the first's carried by the rigid motion that
takes the first onto it, which changes nothing a plan or a lift depends on (the physics is the
same under a turn about the vertical and a translation). So each shape is planned, decomposed
and lifted once per file.

Two bodies are copies when a turn about z and a translation carry every vertex of one onto a
vertex of the other, within a tolerance of float32 rounding, and every triangle onto a triangle
with the same winding. Mirror images are not copies. The turns tried: none, then those the
bodies' principal axes in XY suggest, else (a body as round in XY as a square or a disc) those
that carry the first body's farthest vertex onto one of the other's.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

_MAX_TURNS = 64  # turns tried per pair of bodies with round second moments


@dataclass(frozen=True)
class Motion:
    """A rigid motion of file coordinates: ``x -> Rz(rotation_rad) (x - origin) + target``.

    Attributes
    ----------
    rotation_rad : float
        Turn about the vertical axis, rad (counter-clockwise seen from above).
    origin, target : (3,) float64
        A point of the first body and where the motion takes it, file units.
    """

    rotation_rad: float
    origin: np.ndarray
    target: np.ndarray

    def apply(self, points) -> np.ndarray:
        """(..., 3) file coordinates moved."""
        p = np.asarray(points, np.float64) - self.origin
        return p @ rot_z(self.rotation_rad).T + self.target


@dataclass(frozen=True)
class PartMotion:
    """The rigid motion in the part frame (metres, after orientation) that takes the first
    copy's part onto another's: ``x -> Rz(rotation_rad) x + offset_m``.

    Attributes
    ----------
    rotation_rad : float
    offset_m : (3,) float64
    transform : (4, 4) float64
        The copy's orientation transform (its plan.json ``orientation_transform``): the first's
        conjugated by the turn, so that the copy rests on the same face.
    """

    rotation_rad: float
    offset_m: np.ndarray
    transform: np.ndarray

    def apply(self, points) -> np.ndarray:
        """(..., 3) part-frame points moved, m."""
        return np.asarray(points, np.float64) @ rot_z(self.rotation_rad).T + self.offset_m

    def apply_xy(self, xy) -> np.ndarray:
        """(..., 2) part-frame XY points moved, m."""
        return (np.asarray(xy, np.float64) @ rot_z(self.rotation_rad)[:2, :2].T
                + self.offset_m[:2])

    def turn_xy(self, vectors) -> np.ndarray:
        """(..., 2) XY directions turned."""
        return np.asarray(vectors, np.float64) @ rot_z(self.rotation_rad)[:2, :2].T

    def to_dict(self) -> dict:
        return {"rotation_deg": math.degrees(self.rotation_rad),
                "offset_m": [float(x) for x in self.offset_m]}


def rot_z(angle_rad: float) -> np.ndarray:
    """(3, 3) rotation about z."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class _Shape:
    """A body's vertices relative to its reference point, faces and invariants."""

    points: np.ndarray  # (v, 3) unique vertices minus the reference point
    faces: np.ndarray  # (n, 3) int, canonical: each row starts at its smallest index
    ref: np.ndarray  # (3,) mean XY of the vertices, lowest z
    invariants: np.ndarray  # z extent, XY second moments (2), mean XY radius
    axis_rad: float | None  # XY principal axis, None when the moments are round
    tol: float


def _canonical(faces) -> np.ndarray:
    """Faces rotated to start at their smallest index (winding kept), rows sorted."""
    f = np.asarray(faces, np.int64)
    start = np.argmin(f, axis=1)
    f = np.take_along_axis(f, (start[:, None] + np.arange(3)) % 3, axis=1)
    return f[np.lexsort(f.T[::-1])]


def _shape(triangles) -> _Shape:
    t = np.asarray(triangles, np.float64).reshape(-1, 3)
    verts, inv = np.unique(t, axis=0, return_inverse=True)
    ref = np.r_[verts[:, :2].mean(axis=0), verts[:, 2].min()]
    p = verts - ref
    extent = float(np.ptp(verts, axis=0).max())
    # float32 coordinates (binary STL) round to 2^-24 of their magnitude
    tol = 1e-6 * extent + 8.0 * np.finfo(np.float32).eps * float(np.abs(verts).max())
    cov = np.cov(p[:, :2].T) if len(p) > 1 else np.zeros((2, 2))
    w, vec = np.linalg.eigh(cov)
    round_xy = w[1] - w[0] <= 1e-3 * max(w[1], 1e-300)
    axis = None if round_xy else math.atan2(vec[1, 1], vec[0, 1])
    inv_ = np.array([np.ptp(p[:, 2]), w[0], w[1], np.hypot(p[:, 0], p[:, 1]).mean()])
    return _Shape(p, _canonical(inv.reshape(-1, 3)), ref, inv_, axis, tol)


def _turns(a: _Shape, b: _Shape) -> list:
    """Turns about z worth trying to carry ``a`` onto ``b``, rad."""
    out = [0.0]
    if a.axis_rad is not None and b.axis_rad is not None:
        d = b.axis_rad - a.axis_rad
        out += [d, d + math.pi]
    else:
        ra = np.hypot(a.points[:, 0], a.points[:, 1])
        i = int(np.argmax(ra))
        rb = np.hypot(b.points[:, 0], b.points[:, 1])
        match = np.flatnonzero((np.abs(rb - ra[i]) <= 4 * b.tol)
                               & (np.abs(b.points[:, 2] - a.points[i, 2]) <= 4 * b.tol))
        ang_a = math.atan2(a.points[i, 1], a.points[i, 0])
        out += [math.atan2(b.points[j, 1], b.points[j, 0]) - ang_a
                for j in match[:_MAX_TURNS]]
    return out


def _carries(a: _Shape, b: _Shape, turn: float, tree: cKDTree) -> bool:
    """Whether turning ``a`` by ``turn`` about its reference lays it on ``b`` (``tree``: a
    cKDTree of ``b.points``)."""
    moved = a.points @ rot_z(turn).T
    dist, j = tree.query(moved, distance_upper_bound=4 * max(a.tol, b.tol))
    if not np.all(np.isfinite(dist)) or len(np.unique(j)) != len(j):
        return False
    return bool(np.array_equal(_canonical(j[a.faces]), b.faces))


def _same(a: _Shape, b: _Shape) -> float | None:
    """The turn that lays ``a`` on ``b``, or None when they are not copies."""
    if len(a.points) != len(b.points) or len(a.faces) != len(b.faces):
        return None
    scale = max(float(a.invariants[0]), float(np.sqrt(a.invariants[2])), 1e-300)
    if np.any(np.abs(a.invariants - b.invariants) > 1e-4 * np.r_[scale, scale ** 2, scale ** 2,
                                                                  scale] + 8 * a.tol):
        return None
    tree = cKDTree(b.points)  # once for every turn tried
    for turn in _turns(a, b):
        if _carries(a, b, turn, tree):
            return math.remainder(turn, 2 * math.pi)
    return None


def find_copies(bodies) -> list:
    """Which bodies are copies of an earlier one.

    Parameters
    ----------
    bodies : list of (n, 3, 3) float
        Each body's triangles, file units, in body order.

    Returns
    -------
    list of (int, Motion) or (None, None)
        Per body: the first body it is a copy of and the motion that takes that one onto it,
        or (None, None) for a first occurrence.
    """
    shapes = [_shape(t) for t in bodies]
    firsts = []
    out = []
    for k, s in enumerate(shapes):
        hit = None
        for f in firsts:
            turn = _same(shapes[f], s)
            if turn is not None:
                hit = (f, Motion(turn, shapes[f].ref, s.ref))
                break
        if hit is None:
            firsts.append(k)
            hit = (None, None)
        out.append(hit)
    return out


def part_motion(motion: Motion, scale_to_m: float, transform) -> PartMotion:
    """The file motion ``motion`` in the part frame of the first copy (scale ``scale_to_m``,
    orientation ``transform`` (4, 4), a rotation).

    The copy is oriented by the first's transform conjugated by the turn, F_c = Rz F Rz^T (the
    same face down); then a first-copy point x, at F s x in the first's part frame, lands at
    F_c s (Rz (x - o) + t) = Rz (F s x) + s Rz F (Rz^T t - o) in the copy's.
    """
    rz = rot_z(motion.rotation_rad)
    f = np.asarray(transform, np.float64)[:3, :3]
    offset = scale_to_m * (rz @ f @ (rz.T @ motion.target - motion.origin))
    fc = np.eye(4)
    fc[:3, :3] = rz @ f @ rz.T
    return PartMotion(motion.rotation_rad, offset, fc)


def move_part(part, m: PartMotion):
    """The first copy's ``planning.part.Part`` moved onto the copy."""
    return dataclasses.replace(part, vertices=m.apply(part.vertices), transform=m.transform)


def move_plan(plan, m: PartMotion):
    """The first copy's ``planning.plan.Plan`` moved onto the copy: part, contour, candidates
    (positions and directions) and centroid; the quadruples, classes and turning angles are
    the first's. The bitmaps stay the first's: for a translation the bitmap frame moves with
    them, for a turn it is the first's."""
    c = plan.candidates
    cands = dataclasses.replace(c, xy_m=m.apply_xy(c.xy_m), dir_xy=m.turn_xy(c.dir_xy))
    frame = plan.frame
    if m.rotation_rad == 0.0:
        frame = dataclasses.replace(frame, center_m=tuple(float(v) for v in m.apply_xy(
            np.asarray(frame.center_m, np.float64))))
    return dataclasses.replace(plan, part=move_part(plan.part, m), frame=frame,
                               contour_xy_m=m.apply_xy(plan.contour_xy_m), candidates=cands,
                               centroid_m=m.apply_xy(plan.centroid_m))


def move_poses(poses, m: PartMotion):
    """Hook poses (``planning.hooks.HookPoses``) of the first copy moved onto the copy."""
    return dataclasses.replace(poses, xy_m=m.apply_xy(poses.xy_m),
                               yaw_rad=poses.yaw_rad + m.rotation_rad)
