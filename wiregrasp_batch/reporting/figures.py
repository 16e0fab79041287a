"""Pictures as arrays: the paper's Fig. 4 (candidate points), a grasp's top and side views, a
part's failure modes. Pure; writing is in results."""

from __future__ import annotations

import textwrap

import cv2
import mujoco
import numpy as np

from wiregrasp_batch.physics.verdicts import Verdict
from wiregrasp_batch.planning.contour import CONCAVE, CONVEX, FLAT

# BGR, as OpenCV draws: the paper's colours (green convex, red concave, blue flat).
_COLOURS = {CONVEX: (40, 160, 40), CONCAVE: (40, 40, 220), FLAT: (200, 90, 20)}


def candidates_figure(plan, max_size_px: int = 1000) -> np.ndarray:
    """Silhouette, offset contour, classified points and approach arrows.

    Returns
    -------
    (h, w, 3) uint8
        BGR image with a title band giving the counts.
    """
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
    for p, d, k, below in zip(pts, dirs, cand.kind, cand.below_scale, strict=True):
        colour = _COLOURS[int(k)]
        p_i = tuple(int(round(v)) for v in p)
        if k != CONVEX:
            q = tuple(int(round(v)) for v in p + arrow * d)
            cv2.arrowedLine(img, p_i, q, colour, 1, cv2.LINE_AA, tipLength=0.3)
        cv2.circle(img, p_i, 3, colour, -1, cv2.LINE_AA)
        if below:  # convex at the sampling scale only: ringed in the convex colour
            cv2.circle(img, p_i, 6, _COLOURS[CONVEX], 1, cv2.LINE_AA)
    c = tuple(int(round(v)) for v in to_img(plan.centroid_m[None])[0])
    cv2.drawMarker(img, c, (0, 0, 0), cv2.MARKER_CROSS, 12, 1)

    counts = cand.counts()
    lines = [f"{len(cand.xy_m)} points: {counts['concave']} concave (red), {counts['flat']} flat "
             f"(blue), {counts['convex']} convex (green); {len(plan.quadruples)} quadruples"]
    n_below = int(np.count_nonzero(cand.below_scale))
    if n_below:
        lines.append(f"{n_below} ringed: convex only at features narrower than "
                     f"{plan.params.feature_scale_m * 1e3:g} mm (--feature-scale-mm)")
    if plan.refined is not None:
        lines.append(f"no grasp at {plan.refined['n_coarse']} samples: {plan.refined['n_fine']} "
                     f"samples thinned to these")
    if plan.no_grasp is not None:
        lines.append(f"no grasp: {plan.no_grasp.message}")
    scale = max(0.4, min(0.6, w / 1400))
    sizes = [cv2.getTextSize(t, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)[0] for t in lines]
    th = max(s[1] for s in sizes) + 8
    band = np.full((th * len(lines) + 8, max(w, max(s[0] for s in sizes) + 16), 3), 255,
                   np.uint8)
    for i, t in enumerate(lines):
        cv2.putText(band, t, (8, th * (i + 1)), cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), 1,
                    cv2.LINE_AA)
    body = np.full((h, band.shape[1], 3), 255, np.uint8)
    body[:, :w] = img
    return np.vstack([band, body])


def _piece_vertices(mjm) -> list:
    """The part's convex pieces as vertex arrays ((v, 3) float, m, in the part's body frame)."""
    verts = []
    for g in range(mjm.ngeom):
        if mjm.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH:
            mid = mjm.geom_dataid[g]
            a, n = mjm.mesh_vertadr[mid], mjm.mesh_vertnum[mid]
            v = mjm.mesh_vert[a:a + n]
            rot = np.zeros(9)
            mujoco.mju_quat2Mat(rot, mjm.geom_quat[g])
            verts.append(v @ rot.reshape(3, 3).T + mjm.geom_pos[g])
    return verts


def _title_band(lines, width: int) -> np.ndarray:
    """White band with ``lines`` of text, ``width`` px wide (BGR)."""
    band = np.full((8 + 22 * len(lines), width, 3), 255, np.uint8)
    for i, line in enumerate(lines):
        cv2.putText(band, line, (8, 21 + 22 * i), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1,
                    cv2.LINE_AA)
    return band


def grasp_figure(val, k: int, size_px: int = 900, note: str | None = None,
                 grasp_id: int | None = None, title_prefix: str = "grasp") -> np.ndarray:
    """Top and side views of validated grasp k: part pieces, wires and bent tips, with its
    number (``grasp_id``, default k), verdict, nominal tilt and slip (and ``note``, e.g. its
    trials, on a second title line).

    Returns
    -------
    (h, w, 3) uint8 BGR image.
    """
    info = val.info
    verts = _piece_vertices(val.mjm)
    pts = np.concatenate(verts)
    hooks_xy = val.poses.xy_m[k]
    yaw = val.poses.yaw_rad[k]
    tip = info.tip_length_m
    ends = hooks_xy + tip * np.stack([np.cos(yaw), np.sin(yaw)], axis=1)
    lo = np.minimum(pts.min(axis=0), np.r_[hooks_xy.min(axis=0), info.tip_z_m])
    hi = np.maximum(pts.max(axis=0), np.r_[hooks_xy.max(axis=0), pts[:, 2].max()])
    span = float(max(hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2])) * 1.15
    half = size_px // 2
    s = (half - 20) / span

    def panel(a, b, polys_from):
        img = np.full((half, half, 3), 255, np.uint8)
        c = 0.5 * (lo + hi)

        def px(p):
            return np.stack([(p[:, 0] - c[a]) * s + half / 2,
                             half / 2 - (p[:, 1] - c[b]) * s], axis=1)

        polys_from(img, px)
        return img

    def top(img, px):
        for v in verts:
            hull = cv2.convexHull(np.round(px(v[:, [0, 1]])).astype(np.int32))
            cv2.fillConvexPoly(img, hull, (190, 190, 195), cv2.LINE_AA)
            cv2.polylines(img, [hull], True, (120, 120, 125), 1, cv2.LINE_AA)
        for p, e in zip(px(hooks_xy), px(ends), strict=True):
            cv2.line(img, tuple(np.round(p).astype(int)), tuple(np.round(e).astype(int)),
                     (40, 60, 210), 2, cv2.LINE_AA)
            cv2.circle(img, tuple(np.round(p).astype(int)), 4, (40, 60, 210), -1, cv2.LINE_AA)

    def side(img, px):
        for v in verts:
            hull = cv2.convexHull(np.round(px(v[:, [0, 2]])).astype(np.int32))
            cv2.fillConvexPoly(img, hull, (190, 190, 195), cv2.LINE_AA)
        top_z = hi[2] + 0.1 * span
        for p, e in zip(hooks_xy, ends, strict=True):
            a = px(np.array([[p[0], info.tip_z_m], [p[0], top_z], [e[0], info.tip_z_m]]))
            a = np.round(a).astype(int)
            cv2.line(img, tuple(a[0]), tuple(a[1]), (40, 60, 210), 2, cv2.LINE_AA)
            cv2.line(img, tuple(a[0]), tuple(a[2]), (40, 60, 210), 2, cv2.LINE_AA)

    img = np.hstack([panel(0, 1, top), panel(0, 2, side)])
    r = val.result
    title = (f"{title_prefix} {k if grasp_id is None else grasp_id}: nominal "
             f"{Verdict(int(r.code[k])).label}, tilt {np.degrees(r.max_tilt_rad[k]):.2f} deg, "
             f"slip {1e3 * r.max_slip_m[k]:.3f} mm  (left: top view, right: side view XZ)")
    lines = [title] if note is None else [title, note]
    return np.vstack([_title_band(lines, img.shape[1]), img])


# BGR colour of each verdict in the failure-mode picture.
_VERDICT_COLOURS = {"success": (40, 160, 40), "fall": (40, 40, 220), "tilt": (20, 150, 230),
                    "unstable": (160, 40, 160)}


def failure_modes_figure(val, verdicts, counts: dict, title: str, size_px: int = 900,
                         most: int = 400) -> np.ndarray:
    """A part's failures: the top view of its pieces with the hook positions of (at most
    ``most``, evenly chosen) validated grasps, coloured by their verdict, beside a bar chart
    of the failure modes' counts.

    Parameters
    ----------
    val : physics.validate.Validation
    verdicts : list of str
        Each validated grasp's verdict label.
    counts : dict
        Failure mode -> number of grasps.
    title : str
        The title line.

    Returns
    -------
    (h, w, 3) uint8 BGR image.
    """
    half = size_px // 2
    verts = _piece_vertices(val.mjm)
    xy = val.poses.xy_m
    pick = np.unique(np.linspace(0, len(xy) - 1, min(most, len(xy))).round().astype(int))
    pts = np.concatenate([np.concatenate(verts)[:, :2], xy[pick].reshape(-1, 2)])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    s = (half - 20) / float(max(hi - lo) * 1.1 or 1.0)
    c = 0.5 * (lo + hi)

    def px(p):
        return np.round(np.stack([(p[:, 0] - c[0]) * s + half / 2,
                                  half / 2 - (p[:, 1] - c[1]) * s], axis=1)).astype(np.int32)

    top = np.full((half, half, 3), 255, np.uint8)
    for v in verts:
        hull = cv2.convexHull(px(v[:, :2]))
        cv2.fillConvexPoly(top, hull, (190, 190, 195), cv2.LINE_AA)
    for g in pick:
        colour = _VERDICT_COLOURS.get(verdicts[g], (0, 0, 0))
        for p in px(xy[g]):
            cv2.circle(top, (int(p[0]), int(p[1])), 3, colour, -1, cv2.LINE_AA)
    chart = np.full((half, half, 3), 255, np.uint8)
    n_max = max(max(counts.values(), default=0), 1)
    bar_w = half // (2 * max(len(counts), 1) + 1)
    for i, (mode, n) in enumerate(counts.items()):
        x0 = bar_w * (2 * i + 1)
        h = int((half - 80) * n / n_max)
        cv2.rectangle(chart, (x0, half - 40 - h), (x0 + bar_w, half - 40),
                      _VERDICT_COLOURS.get(mode, (0, 0, 0)), -1)
        cv2.putText(chart, f"{mode} {n}", (x0, half - 15), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                    (0, 0, 0), 1, cv2.LINE_AA)
    img = np.hstack([top, chart])
    shown = "" if len(pick) == len(xy) else f" ({len(pick)} of {len(xy)} shown)"
    lines = textwrap.wrap(title, 100) + [f"left: hook positions of every grasp{shown}, "
                                         f"coloured by verdict; right: grasps by failure mode"]
    return np.vstack([_title_band(lines, img.shape[1]), img])
