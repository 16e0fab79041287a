"""Which shells of a mesh touch or intersect, and the union of intersecting solids. Pure
geometry.

A CAD export often writes one rigid part as several shells: a boss sunk into a plate, bolt
heads standing on it, brackets against its sides. Printed, they fuse into one part. Two shells
are in contact when their surfaces cross or come within the fuse gap; the distance between
surfaces is FCL's (python-fcl: bounding-volume trees over the triangles), which needs no closed
surface, so open or slightly broken shells are measured like closed ones. Only pairs whose
bounding boxes (grown by the gap) overlap are measured.

The union of closed shells whose solids overlap is manifold3d's exact boolean: planned and
decomposed as separate shells, their overlap would be counted twice in the part's volume,
mass and centre of mass, and convex pieces of the two would overlap there. The choice of the
two libraries, with their times, is in docs/performance.md ("Bodies by contact").
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import fcl
import manifold3d as m3
import numpy as np

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Contact:
    """Two shells that are one part.

    Attributes
    ----------
    a, b : int
        The shells (indices into the list given to :func:`find_contacts`), a < b.
    distance : float
        Smallest distance between their surfaces, file units (0: they cross or touch).
    """

    a: int
    b: int
    distance: float

    @property
    def kind(self) -> str:
        """'cross' (surfaces cross or touch) or 'gap' (apart by at most the fuse gap)."""
        return "cross" if self.distance <= 0 else "gap"


def box_pairs(lo, hi, gap: float) -> np.ndarray:
    """Pairs of boxes that overlap once grown by ``gap`` (sort and sweep along x).

    Parameters
    ----------
    lo, hi : (n, 3) float
        Lower and upper corners.
    gap : float
        Distance at which two boxes still count as overlapping.

    Returns
    -------
    (k, 2) int64
        Index pairs (i < j), sorted.
    """
    lo = np.asarray(lo, np.float64)
    hi = np.asarray(hi, np.float64)
    order = np.argsort(lo[:, 0], kind="stable")
    lo_s, hi_s = lo[order], hi[order]
    out = []
    for k in range(len(order)):
        # boxes that start (in x) before this one ends, after it in the sort
        end = int(np.searchsorted(lo_s[:, 0], hi_s[k, 0] + gap, side="right"))
        if end <= k + 1:
            continue
        c = np.arange(k + 1, end)
        ok = np.all((lo_s[c, 1:] <= hi_s[k, 1:] + gap) & (lo_s[k, 1:] <= hi_s[c, 1:] + gap),
                    axis=1)
        for j in c[ok]:
            a, b = int(order[k]), int(order[j])
            out.append((min(a, b), max(a, b)))
    return np.array(sorted(out), dtype=np.int64).reshape(-1, 2)


def compact(vertices, faces):
    """A shell on its own vertices: ((u, 3) float64 of the vertices its faces use, (f, 3)
    int64 faces renumbered into them), from a mesh's shared vertex array."""
    used, inv = np.unique(np.asarray(faces, np.int64), return_inverse=True)
    return np.asarray(vertices, np.float64)[used], inv.reshape(-1, 3).astype(np.int64)


def _fcl_object(vertices, faces):
    m = fcl.BVHModel()
    m.beginModel(len(vertices), len(faces))
    m.addSubModel(np.asarray(vertices, np.float64), np.asarray(faces, np.int64))
    m.endModel()
    return fcl.CollisionObject(m, fcl.Transform())


def surface_distance(obj_a, obj_b) -> float:
    """Smallest distance between two FCL triangle meshes (0 when their surfaces cross)."""
    res = fcl.CollisionResult()
    if fcl.collide(obj_a, obj_b, fcl.CollisionRequest(), res) or res.is_collision:
        return 0.0
    return max(float(fcl.distance(obj_a, obj_b, fcl.DistanceRequest(), fcl.DistanceResult())),
               0.0)


def find_contacts(shells, gap: float) -> list:
    """Every pair of shells whose surfaces cross or come within ``gap``.

    Parameters
    ----------
    shells : list of ((v, 3) float, (f, 3) int)
        Each shell's vertices and faces, file units.
    gap : float
        The fuse gap, file units (>= 0).

    Returns
    -------
    list of Contact
        Sorted by (a, b).
    """
    if len(shells) < 2:
        return []
    shells = [compact(v, f) for v, f in shells]  # each FCL tree holds its own vertices only
    lo = np.array([v.min(axis=0) for v, _ in shells])
    hi = np.array([v.max(axis=0) for v, _ in shells])
    pairs = box_pairs(lo, hi, gap)
    objects = {}

    def obj(i):
        if i not in objects:
            objects[i] = _fcl_object(*shells[i])
        return objects[i]

    out = []
    for a, b in pairs:
        d = surface_distance(obj(a), obj(b))
        if d <= gap:
            out.append(Contact(int(a), int(b), d))
    return out


def union_closed(shells):
    """The union of closed shells (manifold3d's boolean), or None where one of them is not a
    closed manifold or the union fails.

    Parameters
    ----------
    shells : list of ((v, 3) float, (f, 3) int)
        Outward-facing closed shells, file units.

    Returns
    -------
    ((v, 3) float64, (f, 3) int64) or None
        The union's vertices and faces.
    """
    solids = []
    for v, f in shells:
        v, f = compact(v, f)
        mesh = m3.Mesh64(np.ascontiguousarray(v), np.ascontiguousarray(f.astype(np.uint64)))
        solid = m3.Manifold(mesh)
        if solid.status() != m3.Error.NoError or solid.volume() <= 0:
            return None
        solids.append(solid)
    u = m3.Manifold.batch_boolean(solids, m3.OpType.Add)
    if u.status() != m3.Error.NoError or u.is_empty():
        return None
    out = u.to_mesh64()
    return (np.asarray(out.vert_properties, np.float64)[:, :3],
            np.asarray(out.tri_verts, np.int64))
