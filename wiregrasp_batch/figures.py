"""Pictures as arrays: the paper's Fig. 4 (candidate points). Pure; writing is in results."""

from __future__ import annotations

import numpy as np

from wiregrasp_batch.contour import CONCAVE, CONVEX, FLAT

# BGR, as OpenCV draws: the paper's colours (green convex, red concave, blue flat).
_COLOURS = {CONVEX: (40, 160, 40), CONCAVE: (40, 40, 220), FLAT: (200, 90, 20)}


def candidates_figure(plan, max_size_px: int = 1000) -> np.ndarray:
    """Silhouette, offset contour, classified points and approach arrows.

    Returns
    -------
    (h, w, 3) uint8
        BGR image with a title band giving the counts.
    """
    import cv2

    off = plan.offset_px > 0
    rows, cols = np.nonzero(off)
    pad = max(8, int(0.05 * max(np.ptp(rows), np.ptp(cols))))
    r0, r1 = max(rows.min() - pad, 0), min(rows.max() + pad + 1, off.shape[0])
    c0, c1 = max(cols.min() - pad, 0), min(cols.max() + pad + 1, off.shape[1])
    zoom = min(1.0, max_size_px / max(r1 - r0, c1 - c0))
    w, h = max(1, int((c1 - c0) * zoom)), max(1, int((r1 - r0) * zoom))

    img = np.full((r1 - r0, c1 - c0, 3), 255, np.uint8)
    img[off[r0:r1, c0:c1]] = (235, 235, 235)
    img[plan.silhouette_px[r0:r1, c0:c1] > 0] = (150, 150, 150)
    img = cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA)

    def to_img(xy):
        px = plan.frame.to_px(xy)
        return (px - [c0, r0]) * zoom

    outline = np.round(to_img(plan.contour_xy_m)).astype(np.int32)
    cv2.polylines(img, [outline], True, (60, 60, 60), 1, cv2.LINE_AA)
    cand = plan.candidates
    pts = to_img(cand.xy_m)
    arrow = 0.04 * max(w, h)
    dirs = cand.dir_xy * [1.0, -1.0]  # y up in the part frame, rows down in the image
    for p, d, k in zip(pts, dirs, cand.kind, strict=True):
        colour = _COLOURS[int(k)]
        p_i = tuple(int(round(v)) for v in p)
        if k != CONVEX:
            q = tuple(int(round(v)) for v in p + arrow * d)
            cv2.arrowedLine(img, p_i, q, colour, 1, cv2.LINE_AA, tipLength=0.3)
        cv2.circle(img, p_i, 3, colour, -1, cv2.LINE_AA)
    c = tuple(int(round(v)) for v in to_img(plan.centroid_m[None])[0])
    cv2.drawMarker(img, c, (0, 0, 0), cv2.MARKER_CROSS, 12, 1)

    counts = cand.counts()
    title = (f"{len(cand.xy_m)} points: {counts['concave']} concave (red), {counts['flat']} flat "
             f"(blue), {counts['convex']} convex (green); {len(plan.quadruples)} quadruples")
    scale = max(0.4, min(0.6, w / 1400))
    (tw, th), _ = cv2.getTextSize(title, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)
    band = np.full((th + 16, max(w, tw + 16), 3), 255, np.uint8)
    cv2.putText(band, title, (8, th + 8), cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), 1,
                cv2.LINE_AA)
    body = np.full((h, band.shape[1], 3), 255, np.uint8)
    body[:, :w] = img
    return np.vstack([band, body])
