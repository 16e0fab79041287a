"""The part as a metric mesh: unit detection, orientation, centre of mass. Pure geometry."""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
import trimesh
from scipy.spatial import ConvexHull

log = logging.getLogger(__name__)

UNIT_TO_M = {"mm": 1e-3, "m": 1.0, "in": 0.0254}

PLAUSIBLE_MM = (10.0, 1000.0)
"""Sizes a part's largest extent plausibly has, mm: from the smallest part a four-wire gripper
holds (each tip reaches 3 mm under the part, from both sides) to the largest binder-jet build
boxes (about 0.8 m)."""

# Where no unit gives a plausible size, the unit whose reading is closest (in log) to a typical
# 50 mm part; millimetres, the most common STL unit, get a bonus.
_TYPICAL_MM = 50.0
_MM_BONUS = 0.7


def unit_readings(extents) -> dict:
    """The part's largest extent read in each unit, mm: ``{'mm': ..., 'in': ..., 'm': ...}``.

    Parameters
    ----------
    extents : (3,) float
        Bounding-box size in file units.
    """
    size = float(np.max(extents))
    return {unit: size * UNIT_TO_M[unit] * 1e3 for unit in ("mm", "in", "m")}


def plausible_units(extents) -> list:
    """The units in which the part's size is plausible (:data:`PLAUSIBLE_MM`), mm first."""
    lo, hi = PLAUSIBLE_MM
    return [u for u, mm in unit_readings(extents).items() if lo <= mm <= hi]


def ambiguous_units(extents) -> tuple | None:
    """The units ``--units auto`` cannot choose between, or None: inches and metres where both
    give a plausible size and millimetres do not (a file 0.39 to 1.0 across: 10-25 mm in
    inches, 0.39-1 m in metres)."""
    units = plausible_units(extents)
    return tuple(units) if "mm" not in units and len(units) > 1 else None


def detect_units(extents) -> str:
    """Guess the unit of STL coordinates from the part's extents.

    Millimetres where they give a plausible size (STL's customary unit), else the one unit
    that does; where none does, the one closest to a typical part; where inches and metres both
    do (:func:`ambiguous_units`, refused by ``plan.check_scale``), the closer of them.

    Parameters
    ----------
    extents : (3,) float
        Bounding-box size in file units.

    Returns
    -------
    str
        'mm', 'm' or 'in'.
    """
    units = plausible_units(extents)
    if "mm" in units or len(units) == 1:
        return units[0]
    best, best_score = "mm", math.inf
    for unit, size_mm in unit_readings(extents).items():
        if units and unit not in units:
            continue
        score = abs(math.log(size_mm / _TYPICAL_MM)) - (_MM_BONUS if unit == "mm" else 0.0)
        if score < best_score:
            best, best_score = unit, score
    return best


@dataclass(frozen=True)
class Part:
    """A part in metres, in its own frame (STL coordinates x scale, optionally re-oriented).

    Attributes
    ----------
    vertices : (n, 3) float64
        Vertex positions, m.
    faces : (m, 3) int64
        Triangle vertex indices.
    units : str
        Unit the file was read in ('mm', 'm', 'in').
    scale_to_m : float
        Factor from file units to metres.
    transform : (4, 4) float64
        Rotation applied after scaling (identity for orientation 'as-is').
    watertight : bool
        Whether the mesh encloses a volume (then the centre of mass is exact).
    """

    vertices: np.ndarray
    faces: np.ndarray
    units: str
    scale_to_m: float
    transform: np.ndarray
    watertight: bool

    def trimesh(self):
        return trimesh.Trimesh(self.vertices, self.faces, process=False)

    @property
    def bounds_m(self) -> np.ndarray:
        """(2, 3) lower and upper corners, m."""
        return np.array([self.vertices.min(axis=0), self.vertices.max(axis=0)])

    def center_of_mass_xy(self) -> np.ndarray | None:
        """(2,) centre of mass projected on XY for a watertight part, else None (m)."""
        if not self.watertight:
            return None
        return np.asarray(self.trimesh().center_mass[:2], dtype=np.float64)


def make_part(triangles, units: str, orientation: str) -> Part:
    """Build a metric :class:`Part` from raw triangles.

    Parameters
    ----------
    triangles : (n, 3, 3) float
        Triangle vertices in file units.
    units : str
        'mm', 'm', 'in', or 'auto' to call :func:`detect_units`.
    orientation : str
        'as-is' or 'flat' (largest stable face of the convex hull down).
    """
    tris = np.asarray(triangles, dtype=np.float64)
    if units == "auto":
        units = detect_units(np.ptp(tris.reshape(-1, 3), axis=0))
    scale = UNIT_TO_M[units]
    # process=True merges the duplicated STL vertices; degenerate faces are kept, since
    # removing slivers would open a watertight mesh.
    mesh = trimesh.Trimesh(**trimesh.triangles.to_kwargs(tris * scale), process=True)
    transform = np.eye(4)
    if orientation == "flat":
        transform = flat_transform(mesh)
        mesh.apply_transform(transform)
    watertight = bool(mesh.is_watertight and mesh.is_volume)
    return Part(vertices=np.asarray(mesh.vertices, dtype=np.float64),
                faces=np.asarray(mesh.faces, dtype=np.int64), units=units, scale_to_m=scale,
                transform=transform, watertight=watertight)


def flat_transform(mesh) -> np.ndarray:
    """Rotation (4x4) that sets the part on its largest stable hull face, face normal to -Z.

    A hull face is stable when the centre of mass projects inside it; faces are tried by
    decreasing area.
    """
    hull = mesh.convex_hull
    com = mesh.center_mass if mesh.is_volume else hull.center_mass
    order = np.argsort(-np.asarray(hull.facets_area)) if len(hull.facets) else []
    candidates = [(hull.facets_normal[i], hull.faces[hull.facets[i]]) for i in order]
    if not candidates:  # hull with no coplanar groups: single triangles
        candidates = [(hull.face_normals[i], hull.faces[[i]])
                      for i in np.argsort(-hull.area_faces)]
    for normal, faces in candidates:
        rot = trimesh.geometry.align_vectors(normal, [0.0, 0.0, -1.0])
        pts = trimesh.transform_points(hull.vertices[np.unique(faces)], rot)[:, :2]
        c = trimesh.transform_points(com[None], rot)[0, :2]
        if _inside_convex(pts, c):
            return rot
    return trimesh.geometry.align_vectors(candidates[0][0], [0.0, 0.0, -1.0])


def _inside_convex(points_xy, p) -> bool:
    try:
        h = ConvexHull(points_xy)
    except Exception:
        return False
    return bool(np.all(h.equations[:, :2] @ p + h.equations[:, 2] <= 1e-12))
