"""Separate bodies of one STL file (a build plate of several parts). Pure geometry.

A body is a connected shell (triangles joined through shared vertices) together with every
shell nested inside it: the walls of an inner cavity, or a loose part caught inside, lift with
it and never show in its outline. Bodies far smaller than the largest are slivers (stray
fragments, supports, export debris), ignored.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import numpy as np

MIN_BODY_FRACTION = 0.01
"""A body is a sliver, ignored, when its volume is below this fraction of the largest body's
(its surface area below this fraction of the largest's, when some shell is not closed)."""

_NESTED_SAMPLES = 8  # vertices of a shell tested for lying inside a larger one


@dataclass(frozen=True)
class BodySplit:
    """The bodies of a mesh.

    Attributes
    ----------
    bodies : list of (k,) int64
        Triangle indices of each body, in the input order within a body; bodies ordered by the
        lower corner of their bounding box (x, then y, then z).
    slivers : list of (k,) int64
        Triangle indices of each ignored sliver.
    measure : str
        'volume' or 'area': what the sliver fraction compared.
    sizes : (len(bodies),) float
        Each body's volume (file units cubed) or area (squared), as ``measure`` says.
    n_shells : (len(bodies),) int
        Connected shells of each body (1, plus its nested shells).
    """

    bodies: list
    slivers: list
    measure: str
    sizes: np.ndarray
    n_shells: np.ndarray


def vertex_ids(triangles) -> np.ndarray:
    """(n, 3) int64 vertex index of each triangle corner, equal coordinates merged as
    ``part.make_part`` merges them (trimesh's merge, which also joins -0.0 and 0.0)."""
    import trimesh

    tris = np.asarray(triangles, dtype=np.float64)
    mesh = trimesh.Trimesh(**trimesh.triangles.to_kwargs(tris), process=True)
    if len(mesh.faces) != len(tris):  # never expected: processing keeps every face
        raise ValueError("vertex merging changed the number of triangles")
    return np.asarray(mesh.faces, dtype=np.int64)


def shell_labels(vid) -> np.ndarray:
    """Connected shell of each triangle: triangles sharing a vertex are in one shell.

    Parameters
    ----------
    vid : (n, 3) int
        Vertex indices of the triangles (:func:`vertex_ids`).

    Returns
    -------
    (n,) int64
        Shell labels 0..k-1, numbered in order of first appearance.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    vid = np.asarray(vid, dtype=np.int64)
    nv = int(vid.max()) + 1
    # each triangle joins its three vertices: edges v0-v1, v1-v2
    rows = np.concatenate([vid[:, 0], vid[:, 1]])
    cols = np.concatenate([vid[:, 1], vid[:, 2]])
    graph = coo_matrix((np.ones(len(rows), np.int8), (rows, cols)), shape=(nv, nv))
    _, vlabel = connected_components(graph, directed=False)
    label = vlabel[vid[:, 0]]
    # renumber in order of first appearance, so that labels do not depend on vertex sorting
    _, first = np.unique(label, return_index=True)
    order = np.argsort(first)
    renum = np.empty(len(order), np.int64)
    renum[label[first[order]]] = np.arange(len(order))
    return renum[label]


def _closed(vid) -> bool:
    """Whether a shell (its triangles' vertex ids, (k, 3)) is closed: every edge in exactly two
    triangles."""
    e = np.sort(np.concatenate([vid[:, [0, 1]], vid[:, [1, 2]], vid[:, [2, 0]]]), axis=1)
    _, counts = np.unique(e, axis=0, return_counts=True)
    return bool(np.all(counts == 2))


def winding_numbers(triangles, points) -> np.ndarray:
    """Generalised winding number of each point with respect to a triangle mesh: +-1 inside a
    closed shell, 0 outside, fractional near an open one (sum of solid angles / 4 pi).

    Parameters
    ----------
    triangles : (n, 3, 3) float
    points : (k, 3) float

    Returns
    -------
    (k,) float64
    """
    t = np.asarray(triangles, dtype=np.float64)
    out = np.empty(len(points))
    for i, p in enumerate(np.asarray(points, dtype=np.float64)):
        a, b, c = t[:, 0] - p, t[:, 1] - p, t[:, 2] - p
        la, lb, lc = (np.linalg.norm(x, axis=1) for x in (a, b, c))
        num = np.einsum("ij,ij->i", a, np.cross(b, c))
        den = (la * lb * lc + np.einsum("ij,ij->i", a, b) * lc
               + np.einsum("ij,ij->i", a, c) * lb + np.einsum("ij,ij->i", b, c) * la)
        out[i] = np.sum(2.0 * np.arctan2(num, den)) / (4 * np.pi)
    return out


def _inside(outer_tris, lo, hi, inner_tris, tol) -> bool:
    """Whether a shell lies inside another: its bounding box within the other's, and its first
    vertices inside the other's surface (winding number above one half)."""
    ilo, ihi = inner_tris.reshape(-1, 3).min(axis=0), inner_tris.reshape(-1, 3).max(axis=0)
    if np.any(ilo < lo - tol) or np.any(ihi > hi + tol):
        return False
    pts = np.unique(inner_tris.reshape(-1, 3), axis=0)
    pts = pts[np.linspace(0, len(pts) - 1, min(_NESTED_SAMPLES, len(pts))).astype(int)]
    return bool(np.mean(np.abs(winding_numbers(outer_tris, pts))) > 0.5)


def find_bodies(triangles, min_fraction: float = MIN_BODY_FRACTION) -> BodySplit:
    """Split a mesh into bodies: connected shells, each with the shells nested inside it,
    slivers below ``min_fraction`` of the largest body set apart.

    Parameters
    ----------
    triangles : (n, 3, 3) float
        Triangles in any unit.
    min_fraction : float
        Sliver threshold, see :data:`MIN_BODY_FRACTION`.
    """
    tris = np.asarray(triangles, dtype=np.float64)
    vid = vertex_ids(tris)
    label = shell_labels(vid)
    shells = [np.flatnonzero(label == k) for k in range(int(label.max()) + 1)]
    closed = [_closed(vid[s]) for s in shells]
    lo = np.array([tris[s].reshape(-1, 3).min(axis=0) for s in shells])
    hi = np.array([tris[s].reshape(-1, 3).max(axis=0) for s in shells])
    tol = 1e-9 * float(np.ptp(tris.reshape(-1, 3), axis=0).max())

    # Roots: shells inside no larger shell (by bounding box: a container's box is larger).
    order = np.argsort(-np.prod(hi - lo + tol, axis=1), kind="stable")
    roots, members = [], {}
    for k in order:
        host = next((r for r in roots if _inside(tris[shells[r]], lo[r], hi[r],
                                                 tris[shells[k]], tol)), None)
        if host is None:
            roots.append(k)
            members[k] = [k]
        else:
            members[host].append(k)

    measure = "volume" if all(closed[r] for r in roots) else "area"
    t = tris
    if measure == "volume":
        sizes = np.array([abs(np.einsum("ij,ij->", t[shells[r], 0],
                                        np.cross(t[shells[r], 1], t[shells[r], 2]))) / 6.0
                          for r in roots])
    else:
        sizes = np.array([0.5 * np.linalg.norm(np.cross(t[shells[r], 1] - t[shells[r], 0],
                                                        t[shells[r], 2] - t[shells[r], 0]),
                                               axis=1).sum() for r in roots])
    keep = sizes >= min_fraction * sizes.max()
    groups = [np.sort(np.concatenate([shells[m] for m in members[r]])) for r in roots]
    kept = [i for i in range(len(roots)) if keep[i]]
    kept.sort(key=lambda i: tuple(lo[roots[i]]))
    return BodySplit(bodies=[groups[i] for i in kept],
                     slivers=[groups[i] for i in range(len(roots)) if not keep[i]],
                     measure=measure, sizes=sizes[kept],
                     n_shells=np.array([len(members[roots[i]]) for i in kept]))


def body_hash(triangles) -> str:
    """sha256 of a body's shape wherever it stands: its triangles relative to the lower corner
    of its bounding box, each starting at its lowest vertex (winding kept), sorted. Copies of
    one part translated by exact offsets hash alike; anything else differs.

    Parameters
    ----------
    triangles : (n, 3, 3) float
    """
    t = np.asarray(triangles, dtype=np.float64)
    t = t - t.reshape(-1, 3).min(axis=0)
    flat = t.reshape(-1, 3)
    rank = np.empty(len(flat), np.int64)
    rank[np.lexsort(flat.T[::-1])] = np.arange(len(flat))
    start = np.argmin(rank.reshape(-1, 3), axis=1)
    rot = (start[:, None] + np.arange(3)[None, :]) % 3
    t = np.take_along_axis(t, rot[:, :, None], axis=1).reshape(-1, 9)
    t = t[np.lexsort(t.T[::-1])]
    return hashlib.sha256(np.ascontiguousarray(t).tobytes()).hexdigest()
