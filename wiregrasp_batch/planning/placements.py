"""Given hook placements (``validate --grasps``) against the part's outline. Pure.

A planned hook stands on the offset contour, just outside the outline, and its bent tip reaches
under the part. A given hook inside the outline stands in the solid (its vertical wire passes
through the part), and one farther from the outline than its tip is long cannot reach under
the part at all: the physics then says "unstable" or "fall", and these notes say why.
"""

from __future__ import annotations

import cv2
import numpy as np

from wiregrasp_batch.planning.silhouette import choose_frame, rasterize

FAR_TIP_LENGTHS = 2.0
"""A hook farther than this many tip lengths from the part's outline gets a note."""

BITMAP_PX = 1500
"""Width = height of the bitmap the outline is measured on, pixels."""


def outline_distance(triangles_xy, xy, margin_m: float):
    """Each point's distance to the part's projected outline, and whether it lies inside it.

    Parameters
    ----------
    triangles_xy : (n, 3, 2) float
        The part's triangles projected on XY, m.
    xy : (k, 2) float
        Points, m.
    margin_m : float
        Distances are exact to a pixel up to this far outside the part's bounding box; a point
        beyond reads at least ``margin_m``.

    Returns
    -------
    distance_m : (k,) float
        Distance to the outline from outside (0 inside), m.
    inside : (k,) bool
        The point lies in the projected part.
    """
    tris = np.asarray(triangles_xy, dtype=np.float64)
    pts = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    flat = tris.reshape(-1, 2)
    bounds = np.array([flat.min(axis=0), flat.max(axis=0)])
    frame = choose_frame(bounds, margin_m, BITMAP_PX, fill=0.95)
    mask = rasterize(tris, frame)
    outside_px = cv2.distanceTransform(np.where(mask > 0, 0, 255).astype(np.uint8),
                                       cv2.DIST_L2, 5)
    px = np.round(frame.to_px(pts)).astype(np.int64)
    on = ((px >= 0) & (px < [frame.width_px, frame.height_px])).all(axis=1)
    col, row = np.where(on, px[:, 0], 0), np.where(on, px[:, 1], 0)
    inside = on & (mask[row, col] > 0)
    dist = outside_px[row, col] * frame.pixel_m
    # off the bitmap: at least the distance to the bounding box, which is beyond the margin
    box = np.linalg.norm(np.maximum(np.maximum(bounds[0] - pts, pts - bounds[1]), 0.0), axis=1)
    dist = np.where(on, dist, np.maximum(box, margin_m))
    return dist, inside


def placement_notes(triangles_xy, xy_m, tip_length_m: float,
                    far_tip_lengths: float = FAR_TIP_LENGTHS) -> list:
    """Notes on given hooks inside the part's outline or far from it.

    Parameters
    ----------
    triangles_xy : (n, 3, 2) float
        The part's triangles projected on XY, m (part frame).
    xy_m : (k, 4, 2) float
        The hooks of k grasps, m (part frame).
    tip_length_m : float
        The bent tip's length, m.
    far_tip_lengths : float
        Distance, in tip lengths, beyond which a hook is noted as too far.

    Returns
    -------
    list of str
        At most two notes (hooks inside; hooks too far), each naming the first such hook and
        counting the rest.
    """
    xy = np.asarray(xy_m, dtype=np.float64).reshape(-1, 4, 2)
    far_m = far_tip_lengths * tip_length_m
    dist, inside = outline_distance(triangles_xy, xy.reshape(-1, 2), 1.5 * far_m)
    dist, inside = dist.reshape(-1, 4), inside.reshape(-1, 4)
    notes = []
    for hit in (inside, dist > far_m):
        if not hit.any():
            continue
        g, h = (int(v) for v in np.argwhere(hit)[0])
        n = int(hit.sum())
        who = f"grasp {g} hook {h}" + (f" (and {n - 1} other hook{'s' if n > 2 else ''})"
                                       if n > 1 else "")
        if hit is inside:
            notes.append(f"{who} lies inside the part's outline: its wire stands in the solid")
        else:
            notes.append(f"{who} is {1e3 * dist[g, h]:.4g} mm from the part's outline, farther "
                         f"than {far_tip_lengths:g} tip lengths ({1e3 * far_m:.3g} mm): its "
                         f"tip cannot reach under the part")
    return notes
