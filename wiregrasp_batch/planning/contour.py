"""Outer contour, arc-length resampling, curvature classes and approach directions. Pure.

Paper III.C-E. Every contour returned here runs clockwise in the part frame (x right, y up), so
the turning angle of equations 8-9 is negative at convex corners whatever order OpenCV traced
the pixels in, and the inward normal is the tangent rotated 90 degrees clockwise.

The paper classifies the turning angle between neighbouring samples only. On an outline whose
features (gear teeth, notches, knurls) are about as long as the sample spacing, the angles
alternate sharply and every point is convex or next to a convex one, though the bent tip,
longer than the features, would bridge them. ``classify_at_scale`` lets such points go: see its
docstring for the rule.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.ndimage import gaussian_filter1d

log = logging.getLogger(__name__)

CONCAVE, FLAT, CONVEX = 0, 1, 2
KIND_NAMES = ("concave", "flat", "convex")


def outer_contour_px(mask: np.ndarray) -> np.ndarray:
    """Largest outer contour of a binary mask; holes are ignored (wires cannot reach them).

    Returns
    -------
    (n, 2) float64
        Pixel coordinates (column, row) of the contour pixels, in OpenCV's tracing order.
    """
    contours, _ = cv2.findContours((mask > 0).astype(np.uint8), cv2.RETR_EXTERNAL,
                                   cv2.CHAIN_APPROX_NONE)
    if not contours:
        raise ValueError("the offset silhouette is empty")
    areas = [cv2.contourArea(c) for c in contours]
    best = int(np.argmax(areas))
    if len(contours) > 1:
        log.warning("silhouette has %d separate outlines; using the largest", len(contours))
    return contours[best][:, 0, :].astype(np.float64)


def signed_area(poly) -> float:
    """Shoelace area of a closed polygon (n, 2); positive when counter-clockwise."""
    p = np.asarray(poly, dtype=np.float64)
    x, y = p[:, 0], p[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


def make_clockwise(poly) -> np.ndarray:
    """The polygon (n, 2) in clockwise order (x right, y up)."""
    p = np.asarray(poly, dtype=np.float64)
    return p[::-1].copy() if signed_area(p) > 0 else p


def resample_closed(poly, n_points: int) -> np.ndarray:
    """Exactly ``n_points`` points evenly spaced by arc length along a closed polyline.

    Parameters
    ----------
    poly : (m, 2) float
        Closed polyline (the last point connects back to the first).
    n_points : int
        Number of output points.

    Returns
    -------
    (n_points, 2) float64
        The first point is ``poly[0]``; spacing is perimeter / n_points.
    """
    p = np.asarray(poly, dtype=np.float64)
    closed = np.vstack([p, p[:1]])
    seg = np.linalg.norm(np.diff(closed, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    total = cum[-1]
    if total <= 0:
        raise ValueError("contour has zero length")
    s = np.arange(n_points) * (total / n_points)
    x = np.interp(s, cum, closed[:, 0])
    y = np.interp(s, cum, closed[:, 1])
    return np.stack([x, y], axis=1)


def turning_angles_deg(points) -> np.ndarray:
    """Signed turning angle at every point of a closed polygon, equations 8-9, degrees.

    v1 = p[i] - p[i-1], v2 = p[i+1] - p[i]; positive for a left (counter-clockwise) turn.

    Returns
    -------
    (n,) float64 in [-180, 180)
    """
    p = np.asarray(points, dtype=np.float64)
    v1 = p - np.roll(p, 1, axis=0)
    v2 = np.roll(p, -1, axis=0) - p
    d = np.arctan2(v2[:, 1], v2[:, 0]) - np.arctan2(v1[:, 1], v1[:, 0])
    d = np.mod(d + np.pi, 2 * np.pi) - np.pi
    return np.degrees(d)


def classify(turn_deg, convex_angle_deg: float) -> np.ndarray:
    """Curvature class of each point of a clockwise contour.

    Convex if turn < -threshold, concave if turn > +threshold, flat otherwise; then both
    cyclic neighbours of every convex point become convex too.

    Returns
    -------
    (n,) int8 with values CONCAVE, FLAT, CONVEX
    """
    t = np.asarray(turn_deg, dtype=np.float64)
    kind = np.full(t.shape, FLAT, dtype=np.int8)
    kind[t > convex_angle_deg] = CONCAVE
    convex = t < -convex_angle_deg
    grown = convex | np.roll(convex, 1) | np.roll(convex, -1)
    kind[grown] = CONVEX
    return kind


def inward_directions(points) -> np.ndarray:
    """Unit approach direction at each point of a clockwise contour: the tangent
    p[i+1] - p[i-1] rotated 90 degrees clockwise, which points to the interior.

    Returns
    -------
    (n, 2) float64 unit vectors
    """
    p = np.asarray(points, dtype=np.float64)
    d = np.roll(p, -1, axis=0) - np.roll(p, 1, axis=0)
    n = np.stack([d[:, 1], -d[:, 0]], axis=1)
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    return n / np.where(norm > 0, norm, 1.0)


def smoothed_samples(contour_xy, n_points: int, sigma_m: float) -> np.ndarray:
    """The closed contour smoothed along its arc length, at the arc-length positions of
    ``resample_closed(contour_xy, n_points)``.

    Parameters
    ----------
    contour_xy : (m, 2) float
        Closed contour, m (the dense pixel contour).
    n_points : int
        Number of samples.
    sigma_m : float
        Standard deviation of the Gaussian smoothing along the arc, m; capped at perimeter /
        (4 pi), where the outline's own round shape would start to shrink away.

    Returns
    -------
    (n_points, 2) float64
    """
    p = np.asarray(contour_xy, dtype=np.float64)
    m = max(len(p), n_points)
    dense = resample_closed(p, m)
    total = float(np.linalg.norm(np.diff(np.vstack([dense, dense[:1]]), axis=0), axis=1).sum())
    sigma = min(sigma_m, total / (4 * np.pi)) / (total / m)
    smooth = gaussian_filter1d(dense, sigma, axis=0, mode="wrap") if sigma > 0 else dense
    pos = np.arange(n_points) * (m / n_points)
    i0 = np.floor(pos).astype(np.int64)
    f = (pos - i0)[:, None]
    return smooth[i0 % m] * (1 - f) + smooth[(i0 + 1) % m] * f


def classify_at_scale(contour_xy, turn_deg, convex_angle_deg: float, feature_scale_m: float):
    """Curvature classes with outline features narrower than ``feature_scale_m`` ignored.

    A point keeps the paper's class (:func:`classify` of ``turn_deg``) unless all of these hold:
    it is convex there; the outline turns concave (turning angle above the threshold) at a
    sample within ``feature_scale_m`` of it along the contour, so the convexity is one side of
    a bump that turns back (a tooth, a notch); and it is not convex on the outline smoothed
    along its arc by a Gaussian of standard deviation ``feature_scale_m``, which averages out
    features narrower than that (a ripple of period 2 x the scale keeps 0.7 % of its
    amplitude). Such a point takes its class on the smoothed outline. A point convex on the
    smoothed outline too (a real corner), or with no concave turn near it, stays convex, so
    outlines without small features (square, L, disc, ring) keep every class. A scale of 0,
    or below the sample spacing, gives the paper's classes exactly.

    Parameters
    ----------
    contour_xy : (m, 2) float
        The dense clockwise contour the samples were taken from, m.
    turn_deg : (n,) float
        Turning angles of its n samples (``resample_closed(contour_xy, n)``), degrees.
    convex_angle_deg : float
        Threshold of equations 8-9, degrees.
    feature_scale_m : float
        Width below which features are ignored, m.

    Returns
    -------
    kind : (n,) int8
        CONCAVE, FLAT or CONVEX.
    below_scale : (n,) bool
        Points convex at the sampling scale that the feature scale let go.
    """
    t = np.asarray(turn_deg, dtype=np.float64)
    n = len(t)
    kind = classify(t, convex_angle_deg)
    below = np.zeros(n, bool)
    if feature_scale_m <= 0:
        return kind, below
    c = make_clockwise(contour_xy)
    perimeter = float(np.linalg.norm(np.diff(np.vstack([c, c[:1]]), axis=0), axis=1).sum())
    w = min(int(np.floor(feature_scale_m / (perimeter / n) + 1e-9)), n // 2)
    if w == 0:  # the scale is below the sample spacing: the sampler cannot see such features
        return kind, below
    concave = t > convex_angle_deg
    near_concave = np.zeros(n, bool)
    for d in range(-w, w + 1):
        near_concave |= np.roll(concave, d)
    smooth = smoothed_samples(c, n, feature_scale_m)
    kind_smooth = classify(turning_angles_deg(smooth), convex_angle_deg)
    below = (kind == CONVEX) & (kind_smooth != CONVEX) & near_concave
    kind[below] = kind_smooth[below]
    return kind, below


@dataclass(frozen=True)
class Candidates:
    """Candidate grasp points on the offset contour, part frame.

    Attributes
    ----------
    xy_m : (n, 2) float64
        Positions, m, clockwise along the offset contour.
    kind : (n,) int8
        CONCAVE, FLAT or CONVEX.
    dir_xy : (n, 2) float64
        Unit inward approach directions.
    turn_deg : (n,) float64
        Signed turning angles, degrees (negative = convex).
    below_scale : (n,) bool
        Points convex at the sampling scale that are not convex once features narrower than
        the feature scale are ignored (:func:`classify_at_scale`); all False at scale 0.
    """

    xy_m: np.ndarray
    kind: np.ndarray
    dir_xy: np.ndarray
    turn_deg: np.ndarray
    below_scale: np.ndarray

    @property
    def usable(self) -> np.ndarray:
        """(n,) bool: points that may carry a wire (not convex)."""
        return self.kind != CONVEX

    def counts(self) -> dict:
        return {name: int(np.count_nonzero(self.kind == k)) for k, name in enumerate(KIND_NAMES)}

    def take(self, idx) -> Candidates:
        """The candidates at ``idx`` (increasing indices), in contour order."""
        idx = np.asarray(idx, np.int64)
        return Candidates(xy_m=self.xy_m[idx], kind=self.kind[idx], dir_xy=self.dir_xy[idx],
                          turn_deg=self.turn_deg[idx], below_scale=self.below_scale[idx])


def make_candidates(contour_xy_m, n_points: int, convex_angle_deg: float,
                    feature_scale_m: float = 0.0) -> Candidates:
    """Resample a closed contour (part frame, any orientation) and classify it, ignoring
    features narrower than ``feature_scale_m`` (0: the paper's classes). Positions and
    directions are those of the contour itself."""
    c = make_clockwise(contour_xy_m)
    pts = resample_closed(c, n_points)
    turn = turning_angles_deg(pts)
    kind, below = classify_at_scale(c, turn, convex_angle_deg, feature_scale_m)
    return Candidates(xy_m=pts, kind=kind, dir_xy=inward_directions(pts), turn_deg=turn,
                      below_scale=below)


def cyclic_runs(mask) -> list:
    """Maximal runs of True in a cyclic boolean sequence, as arrays of indices in order (a run
    may wrap past the end). All True: one run from index 0."""
    m = np.asarray(mask, bool)
    n = len(m)
    if not m.any():
        return []
    if m.all():
        return [np.arange(n)]
    starts = np.flatnonzero(m & ~np.roll(m, 1))
    out = []
    for a in starts:
        b = a
        while m[(b + 1) % n] and (b + 1) % n != a:
            b += 1
        out.append(np.arange(a, b + 1) % n)
    return out


def thin_runs(kind, turn_deg, convex_angle_deg: float, max_usable: int) -> np.ndarray:
    """A few points of a finely sampled contour: the candidates of a refined sampling.

    Usable (not convex) samples keep one point per concave stretch, its most concave sample (a
    tooth root, the bottom of a notch), and one per run of usable samples without a concave
    one, its middle; each run of convex samples keeps its middle sample (not usable: it keeps
    the usable points on either side of a tooth apart in the contour's order). Where more than
    ``max_usable`` usable points remain, every k-th is kept, evenly around the contour.

    Parameters
    ----------
    kind : (n,) int
        Classes of the fine samples.
    turn_deg : (n,) float
        Their turning angles, degrees.
    convex_angle_deg : float
        Threshold of equations 8-9, degrees.
    max_usable : int
        Most usable points kept.

    Returns
    -------
    (k,) int64
        Increasing indices of the samples kept.
    """
    usable = np.asarray(kind) != CONVEX
    t = np.asarray(turn_deg, np.float64)
    keep, keep_usable = [], []
    for run in cyclic_runs(~usable):
        keep.append(int(run[len(run) // 2]))
    for run in cyclic_runs(usable):
        concave = t[run] > convex_angle_deg
        stretches = cyclic_runs(concave) if len(run) == len(t) else _runs(concave)
        if not stretches:
            keep_usable.append(int(run[len(run) // 2]))
        for st in stretches:
            idx = run[st]
            keep_usable.append(int(idx[np.argmax(t[idx])]))
    keep_usable = np.unique(keep_usable)
    if len(keep_usable) > max_usable:
        keep_usable = keep_usable[::int(np.ceil(len(keep_usable) / max_usable))]
    return np.unique(np.r_[np.array(keep, np.int64), keep_usable]).astype(np.int64)


def _runs(mask) -> list:
    """Maximal runs of True in a (not cyclic) boolean sequence, as index arrays."""
    m = np.r_[False, np.asarray(mask, bool), False]
    d = np.diff(m.astype(np.int8))
    return [np.arange(a, b) for a, b in zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1),
                                            strict=True)]
