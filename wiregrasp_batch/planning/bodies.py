"""Separate bodies of one STL file (a build plate of several parts). Pure geometry.

A shell is a set of triangles joined through shared vertices. A body is every shell that is
one part once printed: shells whose surfaces cross or come within the fuse gap of each other
(``contact.find_contacts``: a boss sunk into a plate, bolt heads standing on it, brackets
against it), together with every shell nested inside one of them (the walls of an inner
cavity, or a loose part caught inside, lift with it and never show in its outline). Only
shells separated by a real gap are separate bodies. Bodies far smaller than the largest are
slivers (stray fragments, supports, export debris), ignored.
"""

from __future__ import annotations

import hashlib
import logging
from dataclasses import dataclass, field

import numpy as np
import trimesh
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from wiregrasp_batch.planning import contact

log = logging.getLogger(__name__)

MIN_BODY_FRACTION = 0.01
"""A body is a sliver, ignored, when its volume is below this fraction of the largest body's
(its surface area below this fraction of the largest's, when some shell is not closed)."""

_NESTED_SAMPLES = 8  # vertices of a shell tested for lying inside a larger one


@dataclass(frozen=True)
class BodySplit:
    """The bodies of a mesh.

    Shells are numbered in the order of their first triangle in the file.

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
        Connected shells of each body.
    shells : list of list of int
        Each body's shells.
    contacts : list of list of contact.Contact
        Each body's pairs of shells in contact (shell numbers as in ``shells``): what made its
        shells one body, besides nesting.
    triangles : list of (n, 3, 3) float64 or None
        Each body's triangles where they are not the file's own: the union of its closed
        shells whose surfaces cross (:func:`fuse`), with its other shells as they are; None
        where the file's triangles ``bodies[k]`` are the body.
    fused : list of str or None
        How each body's crossing shells were joined: 'union', 'shells' (kept side by side:
        some of them not closed, or the union failed) or None (no crossing closed shells).
    gap : float
        The fuse gap, file units.
    """

    bodies: list
    slivers: list
    measure: str
    sizes: np.ndarray
    n_shells: np.ndarray
    shells: list = field(default_factory=list)
    contacts: list = field(default_factory=list)
    triangles: list = field(default_factory=list)
    fused: list = field(default_factory=list)
    gap: float = 0.0


def merged_mesh(triangles):
    """Vertices and faces of triangles with equal coordinates merged as ``part.make_part``
    merges them (trimesh's merge, which also joins -0.0 and 0.0).

    Returns
    -------
    vertices : (v, 3) float64
    faces : (n, 3) int64
        One row per input triangle, in order.
    """
    tris = np.asarray(triangles, dtype=np.float64)
    mesh = trimesh.Trimesh(**trimesh.triangles.to_kwargs(tris), process=True)
    if len(mesh.faces) != len(tris):  # never expected: processing keeps every face
        raise ValueError("vertex merging changed the number of triangles")
    return np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, dtype=np.int64)


def vertex_ids(triangles) -> np.ndarray:
    """(n, 3) int64 vertex index of each triangle corner, equal coordinates merged
    (:func:`merged_mesh`)."""
    return merged_mesh(triangles)[1]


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
    vid = np.asarray(vid, dtype=np.int64)
    nv = int(vid.max()) + 1
    # each triangle joins its three vertices: edges v0-v1, v1-v2
    rows = np.concatenate([vid[:, 0], vid[:, 1]])
    cols = np.concatenate([vid[:, 1], vid[:, 2]])
    return _by_first_appearance(_components(nv, rows, cols)[vid[:, 0]])


def _components(n: int, a, b) -> np.ndarray:
    """(n,) component label of each of n nodes joined by the edges ``a[i]``-``b[i]``."""
    graph = coo_matrix((np.ones(len(a), np.int8), (a, b)), shape=(n, n))
    return connected_components(graph, directed=False)[1]


def _by_first_appearance(label) -> np.ndarray:
    """Labels renumbered 0..k-1 in order of first appearance (so that they do not depend on
    how the components were numbered)."""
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


def find_bodies(triangles, min_fraction: float = MIN_BODY_FRACTION,
                gap: float | None = None, check=None) -> BodySplit:
    """Split a mesh into bodies: shells in contact (surfaces crossing or within ``gap``) are
    one body, with the shells nested inside them; slivers below ``min_fraction`` of the
    largest body set apart.

    Parameters
    ----------
    triangles : (n, 3, 3) float
        Triangles in any unit.
    min_fraction : float
        Sliver threshold, see :data:`MIN_BODY_FRACTION`.
    gap : float, optional
        The fuse gap, file units: shells whose surfaces come this close are one body. None:
        shells in contact are not joined (every shell with its nested ones is a body).
    check : callable(n_triangles, n_shells), optional
        Called once the shells are counted, before the work that grows with them (it may
        raise: ``budget.check_budget``).
    """
    tris = np.asarray(triangles, dtype=np.float64)
    verts, vid = merged_mesh(tris)
    label = shell_labels(vid)
    if check is not None:
        check(len(tris), int(label.max()) + 1)
    shells = [np.flatnonzero(label == k) for k in range(int(label.max()) + 1)]
    closed = [_closed(vid[s]) for s in shells]
    lo = np.array([tris[s].reshape(-1, 3).min(axis=0) for s in shells])
    hi = np.array([tris[s].reshape(-1, 3).max(axis=0) for s in shells])
    tol = 1e-9 * float(np.ptp(tris.reshape(-1, 3), axis=0).max())

    # Roots: shells inside no larger shell (by bounding box: a container's box is larger).
    order = np.argsort(-np.prod(hi - lo + tol, axis=1), kind="stable")
    roots, members = [], {}
    for k in order:
        # hosts whose box holds this shell's (tested at once), then by winding number
        boxed = np.flatnonzero(np.all(lo[roots] <= lo[k] + tol, axis=1)
                               & np.all(hi[roots] >= hi[k] - tol, axis=1)) if roots else []
        host = next((roots[i] for i in boxed if _inside(tris[shells[roots[i]]], lo[roots[i]],
                                                        hi[roots[i]], tris[shells[k]], tol)),
                    None)
        if host is None:
            roots.append(k)
            members[k] = [k]
        else:
            members[host].append(k)
    roots.sort()

    # Roots in contact are one body: the components of the contact graph.
    found = [] if gap is None else contact.find_contacts(
        [(verts, vid[shells[r]]) for r in roots], max(float(gap), 0.0))
    group = _by_first_appearance(_components(len(roots), [c.a for c in found],
                                             [c.b for c in found]))
    # root positions, each group in increasing shell order, groups by their first root
    groups = [np.flatnonzero(group == g).tolist() for g in range(int(group.max()) + 1)]

    measure = "volume" if all(closed[r] for r in roots) else "area"
    size = _sizes(tris, [shells[r] for r in roots], measure)
    sizes = np.array([sum(size[i] for i in g) for g in groups])
    keep = sizes >= min_fraction * sizes.max()
    shell_sets = [sorted(int(m) for i in g for m in members[roots[i]]) for g in groups]
    tri_sets = [np.sort(np.concatenate([shells[m] for m in ms])) for ms in shell_sets]
    kept = [i for i in range(len(groups)) if keep[i]]
    kept.sort(key=lambda i: tuple(np.min(lo[shell_sets[i]], axis=0)))
    in_group = {i: k for k, g in enumerate(groups) for i in g}
    body_contacts = [[contact.Contact(int(roots[c.a]), int(roots[c.b]), c.distance)
                      for c in found if in_group[c.a] == i] for i in kept]
    fused = [fuse(tris, verts, vid, shells, closed, shell_sets[i], body_contacts[n])
             for n, i in enumerate(kept)]
    return BodySplit(bodies=[tri_sets[i] for i in kept],
                     slivers=[tri_sets[i] for i in range(len(groups)) if not keep[i]],
                     measure=measure, sizes=sizes[kept],
                     n_shells=np.array([len(shell_sets[i]) for i in kept], dtype=np.int64),
                     shells=[shell_sets[i] for i in kept], contacts=body_contacts,
                     triangles=[f[0] for f in fused], fused=[f[1] for f in fused],
                     gap=0.0 if gap is None else float(gap))


def _sizes(tris, shells, measure: str) -> list:
    """Volume (closed shells) or area of each shell, file units."""
    out = []
    for s in shells:
        t = tris[s]
        if measure == "volume":
            out.append(abs(np.einsum("ij,ij->", t[:, 0], np.cross(t[:, 1], t[:, 2]))) / 6.0)
        else:
            out.append(0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]),
                                            axis=1).sum())
    return out


def fuse(tris, verts, vid, shells, closed, body_shells, contacts):
    """A body's triangles where its closed shells' surfaces cross: the union of those shells
    (``contact.union_closed``), then its other shells as they are.

    Returns
    -------
    triangles : (n, 3, 3) float64 or None
        None: no closed shells of the body cross, its triangles are the file's.
    how : str or None
        'union', 'shells' (the union failed: the shells side by side, with a warning) or None.
    """
    crossing = sorted({s for c in contacts if c.distance <= 0 for s in (c.a, c.b)
                       if closed[s]})
    if len(crossing) < 2:
        return None, None
    u = contact.union_closed([(verts, vid[shells[s]]) for s in crossing])
    if u is None:
        log.warning("shells %s cross but could not be joined into one solid: they are kept "
                    "side by side, their overlap counted twice in the mass",
                    ", ".join(map(str, crossing)))
        return None, "shells"
    rest = [tris[shells[s]] for s in body_shells if s not in crossing]
    return np.concatenate([u[0][u[1]], *rest]), "union"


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
