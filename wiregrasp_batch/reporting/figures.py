"""Pictures as arrays: the paper's Fig. 4 (candidate points), a grasp's top and side views, a
part's failure modes. Pure; writing is in results.

Every view is drawn in the bed frame (``planning.placement``: x and y on the bed surface, z
up, the bed at z = 0), names it, and carries its axes and a scale bar. The part is drawn from
its real mesh (every triangle projected and filled: holes stay round), its convex pieces (what
the physics collides) only as a light outline over it; the hooks carry their numbers, those
of the printed table and the grasp file.
"""

from __future__ import annotations

import math
import textwrap

import cv2
import mujoco
import numpy as np

from wiregrasp_batch.physics.verdicts import Verdict
from wiregrasp_batch.planning.contour import CONCAVE, CONVEX, FLAT
from wiregrasp_batch.planning.silhouette import BitmapFrame, rasterize

# BGR, as OpenCV draws: the paper's colours (green convex, red concave, blue flat).
_COLOURS = {CONVEX: (40, 160, 40), CONCAVE: (40, 40, 220), FLAT: (200, 90, 20)}
_PART = (175, 175, 180)  # the part's real silhouette
_PIECES = (230, 200, 150)  # the convex pieces' outlines, light over it
_HOOK = (40, 60, 210)
_INK = (0, 0, 0)
_FONT = cv2.FONT_HERSHEY_SIMPLEX


def scale_bar_mm(width_mm: float, fraction: float = 0.25) -> float:
    """The scale bar's length for a view ``width_mm`` wide: the largest 1, 2 or 5 x 10^n mm
    not longer than ``fraction`` of it."""
    target = max(fraction * float(width_mm), 1e-6)
    p = 10.0 ** math.floor(math.log10(target))
    return max(m * p for m in (1.0, 2.0, 5.0) if m * p <= target * (1 + 1e-9))


def label_step(points_px, label_px: float) -> int:
    """Label every k-th of points along a closed contour ((n, 2) px, in order) so that labels
    ``label_px`` wide do not overlap: k = 1 where neighbours lie that far apart."""
    p = np.asarray(points_px, np.float64)
    if len(p) < 2:
        return 1
    gap = float(np.median(np.linalg.norm(np.diff(np.vstack([p, p[:1]]), axis=0), axis=1)))
    return max(1, int(math.ceil(label_px / max(gap, 1e-9))))


def _pt(p) -> tuple:
    return tuple(int(round(float(v))) for v in p)


def _text(img, text: str, at, scale: float = 0.45, colour=_INK, thickness: int = 1,
          centred: bool = False) -> None:
    """``text`` at ``at`` (its baseline's left end, or its centre), legible on anything: a
    white halo under the ink."""
    (w, h), _ = cv2.getTextSize(text, _FONT, scale, thickness)
    x, y = at
    if centred:
        x, y = x - w / 2, y + h / 2
    org = _pt((x, y))
    cv2.putText(img, text, org, _FONT, scale, (255, 255, 255), thickness + 3, cv2.LINE_AA)
    cv2.putText(img, text, org, _FONT, scale, colour, thickness, cv2.LINE_AA)


def _decorate(img, frame: BitmapFrame, axes: str, caption: str) -> None:
    """A view's axes (two arrows named after the bed frame's, bottom left), its scale bar
    (bottom right) and its caption (top left)."""
    h, w = img.shape[:2]
    o = (14, h - 16)
    for dx, dy, name in ((34, 0, axes[0]), (0, -34, axes[1])):
        cv2.arrowedLine(img, o, (o[0] + dx, o[1] + dy), _INK, 1, cv2.LINE_AA, tipLength=0.25)
        _text(img, name, (o[0] + dx + (4 if dx else -4), o[1] + dy - (6 if dy else -4)), 0.45)
    bar_mm = scale_bar_mm(w / frame.scale_px_per_m * 1e3)
    bar_px = bar_mm * 1e-3 * frame.scale_px_per_m
    x1, y = w - 14, h - 16
    x0 = x1 - bar_px
    cv2.line(img, _pt((x0, y)), _pt((x1, y)), _INK, 2)
    for x in (x0, x1):
        cv2.line(img, _pt((x, y - 4)), _pt((x, y + 4)), _INK, 1)
    _text(img, f"{bar_mm:g} mm", (0.5 * (x0 + x1), y - 12), 0.42, centred=True)
    _text(img, caption, (8, 18), 0.42)


def _view_frame(lo, hi, size_px: int, margin_px: int = 36) -> BitmapFrame:
    """A square view ``size_px`` wide showing the box ``lo``..``hi`` ((2,) m) with margins."""
    span = float(max(np.max(np.asarray(hi) - np.asarray(lo)), 1e-9))
    s = (size_px - 2 * margin_px) / span
    c = 0.5 * (np.asarray(lo, np.float64) + np.asarray(hi, np.float64))
    return BitmapFrame(size_px, size_px, float(s), (float(c[0]), float(c[1])))


def _silhouette(img, triangles_2d, frame: BitmapFrame, colour=_PART) -> None:
    """Fill the real projection of the triangles ((n, 3, 2) m) into ``img``."""
    mask = rasterize(triangles_2d, frame) > 0
    img[mask] = colour


def _piece_outlines(img, pieces_2d, frame: BitmapFrame) -> None:
    """The convex pieces' outlines ((v, 2) m each), light, over the part."""
    for v in pieces_2d:
        hull = cv2.convexHull(np.round(frame.to_px(v)).astype(np.int32))
        cv2.polylines(img, [hull], True, _PIECES, 1, cv2.LINE_AA)


def candidates_figure(plan, max_size_px: int = 1000) -> np.ndarray:
    """Silhouette, offset contour, classified points with their indices (every k-th where
    they crowd), approach arrows, the bed frame's axes and a scale bar.

    Returns
    -------
    (h, w, 3) uint8
        BGR image with a title band giving the counts.
    """
    off = plan.offset_px > 0
    rows, cols = np.nonzero(off)
    pad = max(40, int(0.08 * max(np.ptp(rows), np.ptp(cols))))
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
        p_i = _pt(p)
        if k != CONVEX:
            cv2.arrowedLine(img, p_i, _pt(p + arrow * d), colour, 1, cv2.LINE_AA, tipLength=0.3)
        cv2.circle(img, p_i, 3, colour, -1, cv2.LINE_AA)
        if below:  # convex at the sampling scale only: ringed in the convex colour
            cv2.circle(img, p_i, 6, _COLOURS[CONVEX], 1, cv2.LINE_AA)
    step = label_step(pts, 22.0)
    for i in range(0, len(pts), step):  # outside the contour, against the approach
        _text(img, str(i), pts[i] - 13.0 * dirs[i], 0.36, centred=True)
    c = _pt(to_img(plan.centroid_m[None])[0])
    cv2.drawMarker(img, c, (0, 0, 0), cv2.MARKER_CROSS, 12, 1)
    view = BitmapFrame(w, h, plan.frame.scale_px_per_m * zoom, (0.0, 0.0))
    _decorate(img, view, "xy", "top view, bed frame")

    counts = cand.counts()
    lines = [f"{len(cand.xy_m)} points: {counts['concave']} concave (red), {counts['flat']} flat "
             f"(blue), {counts['convex']} convex (green); {len(plan.quadruples)} quadruples",
             "point numbers: the candidates' indices in plan.json"
             + ("" if step == 1 else f" (every {step}th shown)")
             + "; + the centroid; outline offset by the wire radius + clearance"]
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
    sizes = [cv2.getTextSize(t, _FONT, scale, 1)[0] for t in lines]
    th = max(s[1] for s in sizes) + 8
    band = np.full((th * len(lines) + 8, max(w, max(s[0] for s in sizes) + 16), 3), 255,
                   np.uint8)
    for i, t in enumerate(lines):
        cv2.putText(band, t, (8, th * (i + 1)), _FONT, scale, (0, 0, 0), 1, cv2.LINE_AA)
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
        cv2.putText(band, line, (8, 21 + 22 * i), _FONT, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    return band


def _on_bed(part):
    """The part's triangles (n, 3, 3) in the bed frame, m, and its lowest point's height in
    the part frame (the shift from one to the other)."""
    z0 = float(part.bounds_m[0, 2])
    return part.vertices[part.faces] - [0.0, 0.0, z0], z0


def grasp_figure(val, k: int, part, size_px: int = 1000, note: str | None = None,
                 grasp_id: int | None = None, title_prefix: str = "grasp") -> np.ndarray:
    """Top and side views of validated grasp k in the bed frame: the part (its real mesh, its
    convex pieces outlined over it), the wires and bent tips numbered as the hooks' table, the
    axes and a scale bar; titled with its number (``grasp_id``, default k), verdict, nominal
    tilt and slip (and ``note``, e.g. its trials, on a second title line).

    Parameters
    ----------
    val : physics.validate.Validation
    k : int
        The grasp's index among the validated ones.
    part : planning.part.Part
        The part validated (its mesh, part frame).

    Returns
    -------
    (h, w, 3) uint8 BGR image.
    """
    info = val.info
    tris, z0 = _on_bed(part)
    verts = [v - [0.0, 0.0, z0] for v in _piece_vertices(val.mjm)]
    pts = tris.reshape(-1, 3)
    hooks_xy = val.poses.xy_m[k]
    yaw = val.poses.yaw_rad[k]
    tip = info.tip_length_m
    tip_z = info.tip_z_m - z0
    dirs = np.stack([np.cos(yaw), np.sin(yaw)], axis=1)
    ends = hooks_xy + tip * dirs
    lo = np.minimum(pts.min(axis=0), np.r_[np.minimum(hooks_xy, ends).min(axis=0), tip_z])
    hi = np.maximum(pts.max(axis=0), np.r_[np.maximum(hooks_xy, ends).max(axis=0),
                                           pts[:, 2].max()])
    half = size_px // 2
    pad = 0.08 * float(np.max(hi - lo))
    top_z = hi[2] + pad

    top = np.full((half, half, 3), 255, np.uint8)
    f = _view_frame(lo[:2], hi[:2], half)
    _silhouette(top, tris[:, :, :2], f)
    _piece_outlines(top, [v[:, :2] for v in verts], f)
    for h, (p, e, d) in enumerate(zip(hooks_xy, ends, dirs, strict=True)):
        pp, ee = f.to_px(p[None])[0], f.to_px(e[None])[0]
        cv2.line(top, _pt(pp), _pt(ee), _HOOK, 2, cv2.LINE_AA)
        cv2.circle(top, _pt(pp), 4, _HOOK, -1, cv2.LINE_AA)
        away = np.array([-d[0], d[1]])  # against the tip, in image rows down
        _text(top, str(h), pp + 14.0 * away, 0.55, _HOOK, 2, centred=True)
    _decorate(top, f, "xy", "top view, bed frame (hooks numbered as the table)")

    side = np.full((half, half, 3), 255, np.uint8)
    lo_s, hi_s = np.array([lo[0], min(lo[2], tip_z)]), np.array([hi[0], top_z])
    g = _view_frame(lo_s, hi_s, half)
    bed_y = g.to_px(np.array([[0.0, 0.0]]))[0, 1]
    cv2.line(side, (0, _pt((0, bed_y))[1]), (half, _pt((0, bed_y))[1]), (120, 160, 120), 1)
    _silhouette(side, tris[:, :, [0, 2]], g)
    _piece_outlines(side, [v[:, [0, 2]] for v in verts], g)
    for h, (p, e) in enumerate(zip(hooks_xy, ends, strict=True)):
        a = g.to_px(np.array([[p[0], tip_z], [p[0], top_z], [e[0], tip_z]]))
        cv2.line(side, _pt(a[0]), _pt(a[1]), _HOOK, 2, cv2.LINE_AA)
        cv2.line(side, _pt(a[0]), _pt(a[2]), _HOOK, 2, cv2.LINE_AA)
        _text(side, str(h), a[1] + [0.0, -8.0], 0.5, _HOOK, 1, centred=True)
    _text(side, "bed, z = 0", (8, bed_y - 4), 0.38, (80, 120, 80))
    _decorate(side, g, "xz", "side view, bed frame")

    img = np.hstack([top, side])
    r = val.result
    title = (f"{title_prefix} {k if grasp_id is None else grasp_id}: nominal "
             f"{Verdict(int(r.code[k])).label}, tilt {np.degrees(r.max_tilt_rad[k]):.2f} deg, "
             f"slip {1e3 * r.max_slip_m[k]:.3f} mm")
    legend = "grey: the part; light outlines: its convex pieces (what the physics collides)"
    lines = [title] + ([] if note is None else textwrap.wrap(note, 110)) + [legend]
    return np.vstack([_title_band(lines, img.shape[1]), img])


# BGR colour of each verdict in the failure-mode picture.
_VERDICT_COLOURS = {"success": (40, 160, 40), "fall": (40, 40, 220), "tilt": (20, 150, 230),
                    "unstable": (160, 40, 160)}


def failure_modes_figure(val, part, verdicts, counts: dict, title: str, size_px: int = 1000,
                         most: int = 400) -> np.ndarray:
    """A part's failures: its top view in the bed frame (the real mesh, the pieces outlined)
    with the hook positions of (at most ``most``, evenly chosen) validated grasps, coloured by
    their verdict, beside a bar chart of the failure modes' counts.

    Parameters
    ----------
    val : physics.validate.Validation
    part : planning.part.Part
        The part validated.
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
    tris, z0 = _on_bed(part)
    verts = _piece_vertices(val.mjm)
    xy = val.poses.xy_m
    pick = np.unique(np.linspace(0, len(xy) - 1, min(most, len(xy))).round().astype(int))
    pts = np.concatenate([tris.reshape(-1, 3)[:, :2], xy[pick].reshape(-1, 2)])
    f = _view_frame(pts.min(axis=0), pts.max(axis=0), half)
    top = np.full((half, half, 3), 255, np.uint8)
    _silhouette(top, tris[:, :, :2], f)
    _piece_outlines(top, [v[:, :2] for v in verts], f)
    for gr in pick:
        colour = _VERDICT_COLOURS.get(verdicts[gr], (0, 0, 0))
        for p in f.to_px(xy[gr]):
            cv2.circle(top, _pt(p), 3, colour, -1, cv2.LINE_AA)
    _decorate(top, f, "xy", "top view, bed frame")
    chart = np.full((half, half, 3), 255, np.uint8)
    n_max = max(max(counts.values(), default=0), 1)
    bar_w = half // (2 * max(len(counts), 1) + 1)
    for i, (mode, n) in enumerate(counts.items()):
        x0 = bar_w * (2 * i + 1)
        h = int((half - 80) * n / n_max)
        cv2.rectangle(chart, (x0, half - 40 - h), (x0 + bar_w, half - 40),
                      _VERDICT_COLOURS.get(mode, (0, 0, 0)), -1)
        cv2.putText(chart, f"{mode} {n}", (x0, half - 15), _FONT, 0.45, (0, 0, 0), 1,
                    cv2.LINE_AA)
    img = np.hstack([top, chart])
    shown = "" if len(pick) == len(xy) else f" ({len(pick)} of {len(xy)} shown)"
    lines = textwrap.wrap(title, 100) + [f"left: hook positions of every grasp{shown}, "
                                         f"coloured by verdict; right: grasps by failure mode"]
    return np.vstack([_title_band(lines, img.shape[1]), img])
