"""Where the wires go, in the two frames a cell uses: the bed's and the STL's own. Pure geometry.

The part frame (plan.json, results.json) is the STL's coordinates times ``scale_to_m``, turned
by ``orientation_transform`` (the identity as printed; with ``--orientation flat`` the rotation
that lays the part on its largest stable hull face), in metres. The **bed frame** is the part
frame moved down onto the bed: its x and y are the part frame's (origin: the point of the bed
surface under the STL's origin, turned with the part), z points up, along which the wires
rise, and the bed surface, on which the part's lowest point rests, is z = 0. A grasp file's
``x_m``, ``y_m`` and ``dir`` are in it. The part's pose on the bed (:func:`placement`) maps the
STL's coordinates (in metres) into the bed frame; mapping a hook back undoes it, so that its
point and tip direction read in the file's coordinates and units, as CAD shows the part.
"""

from __future__ import annotations

import numpy as np
import trimesh


def bed_pose(part) -> np.ndarray:
    """(4, 4) float64: the STL's frame in the bed frame, rigid and in metres:
    ``p_bed = pose @ [p_stl * scale_to_m, 1]`` (the part's rotation, then down by its lowest
    point's height)."""
    pose = np.array(part.transform, np.float64)
    pose[:3, 3] = 0.0
    pose[2, 3] = -float(part.bounds_m[0, 2])
    return pose


def quat_wxyz(rotation) -> np.ndarray:
    """(4,) float64: the unit quaternion (w, x, y, z) of a (3, 3) rotation, w >= 0."""
    m = np.eye(4)
    m[:3, :3] = rotation
    q = np.asarray(trimesh.transformations.quaternion_from_matrix(m), np.float64)
    return -q if q[0] < 0 else q


def placement(part, orientation: str) -> dict:
    """How the STL lies in the part frame and on the bed.

    Parameters
    ----------
    part : planning.part.Part
    orientation : str
        'as-is' or 'flat' (``PlanParams.orientation``).

    Returns
    -------
    dict
        ``orientation``; ``units`` and ``scale_to_m`` of the file; ``rotation`` (3, 3), the
        STL's axes turned into the part frame (part = rotation @ STL x scale); ``stl_down``
        (3,), the STL direction that points down onto the bed; ``stl_up`` (3,), the direction
        the wires rise along, in STL coordinates; ``size_mm`` (3,), the part's extents along
        the bed frame's axes; ``pose_on_bed``: the STL's frame in the bed frame
        (:func:`bed_pose`) as ``matrix`` (4, 4) and as ``position_m`` (3,) and ``quat_wxyz``
        (4,), the rotation's unit quaternion, w first.
    """
    rot = np.asarray(part.transform, np.float64)[:3, :3]
    pose = bed_pose(part)
    b = part.bounds_m
    return {"orientation": orientation, "units": part.units, "scale_to_m": part.scale_to_m,
            "rotation": rot.tolist(),
            "stl_down": _clean(rot.T @ [0.0, 0.0, -1.0]).tolist(),
            "stl_up": _clean(rot.T @ [0.0, 0.0, 1.0]).tolist(),
            "size_mm": [round(1e3 * float(v), 6) for v in b[1] - b[0]],
            "pose_on_bed": {"matrix": _clean(pose).tolist(),
                            "position_m": _clean(pose[:3, 3]).tolist(),
                            "quat_wxyz": _clean(quat_wxyz(rot)).tolist()}}


def to_stl_frame(part, points_m, dirs=None):
    """Part-frame points (m) and directions in the STL's coordinates and units.

    Parameters
    ----------
    part : planning.part.Part
    points_m : (n, 3) float
        Points in the part frame, m.
    dirs : (n, 3) float, optional
        Directions in the part frame (turned, not scaled).

    Returns
    -------
    points : (n, 3) float64
        In file units.
    dirs : (n, 3) float64 or None
    """
    t = np.asarray(part.transform, np.float64)
    inv = np.linalg.inv(t)
    p = np.asarray(points_m, np.float64)
    pts = (p @ inv[:3, :3].T + inv[:3, 3]) / part.scale_to_m
    if dirs is None:
        return pts, None
    return pts, _clean(np.asarray(dirs, np.float64) @ inv[:3, :3].T)


def hooks_in_stl(part, xy_m, yaw_rad, z_m: float) -> list:
    """The four hooks of one grasp in the STL's frame and units.

    Parameters
    ----------
    part : planning.part.Part
    xy_m : (4, 2) float
        Wire axes in the part frame, m.
    yaw_rad : (4,) float
        Tip directions in the part frame's XY plane, rad.
    z_m : float
        Height of the tip's axis (the bend) at the start, part frame, m.

    Returns
    -------
    list of dict
        Per hook ``x``, ``y``, ``z`` (the wire axis at the bend, file units) and ``dir`` (the
        tip's unit direction, 3 components).
    """
    xy = np.asarray(xy_m, np.float64).reshape(4, 2)
    yaw = np.asarray(yaw_rad, np.float64).reshape(4)
    pts = np.column_stack([xy, np.full(4, z_m)])
    dirs = np.column_stack([np.cos(yaw), np.sin(yaw), np.zeros(4)])
    p, d = to_stl_frame(part, pts, dirs)
    # coordinates to a picometre in file units, unit vectors to 1e-12: no float noise
    nd = int(np.ceil(12 + np.log10(part.scale_to_m)))
    return [{"x": round(float(p[h, 0]), nd), "y": round(float(p[h, 1]), nd),
             "z": round(float(p[h, 2]), nd), "dir": [round(float(v), 12) for v in d[h]]}
            for h in range(4)]


def _clean(v, eps: float = 1e-12):
    """``v`` with components within ``eps`` of zero set to 0 (no '-0.000' in a printout)."""
    v = np.asarray(v, np.float64).copy()
    v[np.abs(v) < eps] = 0.0
    return v
