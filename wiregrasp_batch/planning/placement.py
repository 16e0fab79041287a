"""Where the wires go in the STL's own frame: the part frame mapped back. Pure geometry.

The part frame (plan.json, results.json, ``validate --grasps``) is the STL's coordinates times
``scale_to_m``, turned by ``orientation_transform`` (the identity as printed; with
``--orientation flat`` the rotation that lays the part on its largest stable hull face), in
metres. The bed is the part frame's XY plane: the wires rise along its +Z. Mapping a hook back
undoes the rotation and the scale, so that its point and tip direction read in the file's
coordinates and units, as CAD shows the part.
"""

from __future__ import annotations

import numpy as np


def placement(part, orientation: str) -> dict:
    """How the STL lies in the part frame.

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
        the wires rise along, in STL coordinates.
    """
    rot = np.asarray(part.transform, np.float64)[:3, :3]
    return {"orientation": orientation, "units": part.units, "scale_to_m": part.scale_to_m,
            "rotation": rot.tolist(),
            "stl_down": _clean(rot.T @ [0.0, 0.0, -1.0]).tolist(),
            "stl_up": _clean(rot.T @ [0.0, 0.0, 1.0]).tolist()}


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
        Per hook ``x``, ``y``, ``z`` (the wire axis at the bend, file units), ``dir`` (the tip's
        unit direction, 3 components) and ``tip_deg`` (its angle from +x in the STL's XY
        plane, degrees; where the tip points along the STL's z, that angle says nothing and
        ``dir`` alone counts).
    """
    xy = np.asarray(xy_m, np.float64).reshape(4, 2)
    yaw = np.asarray(yaw_rad, np.float64).reshape(4)
    pts = np.column_stack([xy, np.full(4, z_m)])
    dirs = np.column_stack([np.cos(yaw), np.sin(yaw), np.zeros(4)])
    p, d = to_stl_frame(part, pts, dirs)
    # coordinates to a picometre in file units, unit vectors to 1e-12: no float noise
    nd = int(np.ceil(12 + np.log10(part.scale_to_m)))
    return [{"x": round(float(p[h, 0]), nd), "y": round(float(p[h, 1]), nd),
             "z": round(float(p[h, 2]), nd), "dir": [round(float(v), 12) for v in d[h]],
             "tip_deg": round(float(np.degrees(np.arctan2(d[h, 1], d[h, 0]))), 9)}
            for h in range(4)]


def _clean(v, eps: float = 1e-12):
    """``v`` with components within ``eps`` of zero set to 0 (no '-0.000' in a printout)."""
    v = np.asarray(v, np.float64).copy()
    v[np.abs(v) < eps] = 0.0
    return v
