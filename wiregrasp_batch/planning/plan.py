"""From a validated STL mesh to candidate points and every valid quadruple (paper III.A-F).

Orchestrates the pure stages; reads and writes no files.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from dataclasses import dataclass, field

import numpy as np

from wiregrasp_batch.errors import InputError
from wiregrasp_batch.params import PlanParams
from wiregrasp_batch.planning import contour, quadruples, silhouette
from wiregrasp_batch.planning.loading import read_stl
from wiregrasp_batch.planning.part import (
    UNIT_TO_M,
    Part,
    ambiguous_units,
    detect_units,
    make_part,
    unit_readings,
)

log = logging.getLogger(__name__)

MIN_OUTLINE_PX = 8.0  # an outline this small in the bitmap cannot give n_target+1 points

_UNIT_WORDS = {"mm": "millimetres", "in": "inches", "m": "metres"}

MIN_PART_M, MAX_PART_M = 1e-4, 100.0
"""Smallest and largest part accepted, m across: beyond them the file's scale is wrong (and
trimesh's vertex merging and the bitmap's area tests lose their precision)."""


def check_scale(path: str, triangles, units: str) -> None:
    """Refuse a part whose size in metres no part has, naming the scale as the cause.

    Parameters
    ----------
    path : str
        The file (for the message).
    triangles : (n, 3, 3) float
        Triangles in file units (finite, not all degenerate: ``loading.read_stl`` checked).
    units : str
        'mm', 'm', 'in' or 'auto'.

    Raises
    ------
    InputError
        ``units`` is 'auto' and the size is plausible in two units (``part.ambiguous_units``),
        or the largest extent is outside ``MIN_PART_M`` .. ``MAX_PART_M`` in the chosen units.
    """
    with np.errstate(all="ignore"):  # float32 coordinates near their limit overflow ptp
        ext = np.ptp(np.asarray(triangles, dtype=np.float64).reshape(-1, 3), axis=0)
    size = float(ext.max())
    unit = units
    if unit == "auto" and np.isfinite(size) and size > 0:
        both = ambiguous_units(ext)
        if both is not None:
            readings = unit_readings(ext)
            said = " or ".join(f"{readings[u]:.1f} mm in {_UNIT_WORDS[u]}" for u in both)
            raise InputError(path, f"--units auto is ambiguous: the part is {size:.4g} across "
                                   f"in file units, {said}; give --units "
                                   f"{' or --units '.join(both)}")
    if unit == "auto":
        unit = detect_units(ext) if np.isfinite(size) and size > 0 else "m"
    size_m = size * UNIT_TO_M[unit]
    if not MIN_PART_M <= size_m <= MAX_PART_M:
        raise InputError(path, f"coordinates span {size:.3g}, {size_m:.3g} m read as {unit}: "
                               f"no part is that {'large' if size_m > MAX_PART_M else 'small'} "
                               f"(accepted {MIN_PART_M:g} to {MAX_PART_M:g} m); the file's "
                               f"scale is wrong, or check --units")


@dataclass(frozen=True)
class Plan:
    """Everything planning produced for one part.

    Attributes
    ----------
    part : Part
        The metric part.
    frame : silhouette.BitmapFrame
        Bitmap <-> part-frame mapping.
    silhouette_px, offset_px : (H, W) uint8
        Binary silhouette and its offset.
    contour_xy_m : (m, 2) float64
        The full-resolution offset contour, part frame, clockwise.
    candidates : contour.Candidates
        The n_target + 1 resampled points with class and direction.
    centroid_m : (2,) float64
        Part centroid on XY, m.
    centroid_source : str
        'center_of_mass' (watertight mesh) or 'silhouette_area'.
    max_distance_m : float
        Polygon-centroid distance threshold, m.
    quadruples : (k, 4) int32
        Valid quadruples of candidate indices (all, or a reproducible sample of
        ``params.max_quadruples`` when more are valid).
    params : PlanParams
    no_grasp : quadruples.NoGrasp or None
        Why there is no valid quadruple (None when there is one).
    timings_s : dict
        Seconds spent in each stage.
    n_valid_quadruples : int or None
        Every valid quadruple found, sampled or not (None: ``len(quadruples)``).
    refined : dict or None
        Where the ``n_target + 1`` samples gave no valid quadruple and a finer sampling did
        (:func:`refine_candidates`): ``n_coarse`` and ``n_fine`` samples and the coarse
        sampling's ``coarse_no_grasp`` reason; None for the paper's sampling.
    moved_by : planning.copies.PartMotion or None
        For a copy of an earlier body of the file: the motion that carried that body's plan
        onto this one (``copies.move_plan``); None for a plan of its own.
    """

    part: Part
    frame: silhouette.BitmapFrame
    silhouette_px: np.ndarray
    offset_px: np.ndarray
    contour_xy_m: np.ndarray
    candidates: contour.Candidates
    centroid_m: np.ndarray
    centroid_source: str
    max_distance_m: float
    quadruples: np.ndarray
    params: PlanParams
    no_grasp: quadruples.NoGrasp | None = None
    timings_s: dict = field(default_factory=dict)
    n_valid_quadruples: int | None = None
    refined: dict | None = None
    moved_by: object = None

    @property
    def offset_m(self) -> float:
        return self.params.offset_m


def plan_part(path: str, triangles, params: PlanParams) -> Plan:
    """Run the planning pipeline on raw triangles (file units).

    Parameters
    ----------
    path : str
        The file the triangles came from (for error messages only).
    triangles : (n, 3, 3) float
        Triangles in file units.
    params : PlanParams

    Raises
    ------
    InputError
        The part's scale is absurd (:func:`check_scale`), the projection has no area, or the
        part does not fit the bitmap at the chosen scale.
    """
    timings = {}
    t0 = time.perf_counter()
    check_scale(path, triangles, params.units)
    part = make_part(triangles, params.units, params.orientation)
    tris = part.vertices[part.faces]
    xy_tris = tris[:, :, :2]
    e1, e2 = xy_tris[:, 1] - xy_tris[:, 0], xy_tris[:, 2] - xy_tris[:, 0]
    proj_area = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    bounds = part.bounds_m
    extent = bounds[1] - bounds[0]
    if proj_area.sum() <= 1e-12 * max(float(extent.max()), 1e-12) ** 2 or extent[:2].min() <= 0:
        raise InputError(path, "the part's projection onto XY has no area")
    timings["load"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    offset_m = params.offset_m
    frame = silhouette.choose_frame(bounds[:, :2], offset_m, params.bitmap_size_px,
                                    params.pixels_per_mm)
    lo = frame.to_px(bounds[0, :2] - offset_m)
    hi = frame.to_px(bounds[1, :2] + offset_m)
    fits = (min(lo[0], hi[1]) >= 1 and max(hi[0], lo[1]) <= params.bitmap_size_px - 2)
    if not fits:
        need = (params.bitmap_size_px - 4) / ((float(extent[:2].max()) + 2 * offset_m) * 1e3)
        raise InputError(path, f"part plus offset does not fit a {params.bitmap_size_px}-pixel "
                               f"bitmap at {frame.scale_px_per_m / 1e3:g} px/mm; use "
                               f"--pixels-per-mm <= {need:.3g} or a larger --bitmap-size")
    if float(extent[:2].max()) * frame.scale_px_per_m < MIN_OUTLINE_PX:
        raise InputError(path, "the part is smaller than a few pixels at this --pixels-per-mm")
    sil = silhouette.rasterize(xy_tris, frame)
    timings["rasterize"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    off = silhouette.offset_silhouette(sil, offset_m * frame.scale_px_per_m, params.dilation)
    timings["offset"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    outline_px = contour.outer_contour_px(off)
    outline_m = contour.make_clockwise(frame.to_world(outline_px))
    cands = contour.make_candidates(outline_m, params.n_target + 1, params.convex_angle_deg,
                                    params.feature_scale_m)
    timings["contour"] = time.perf_counter() - t0

    com = part.center_of_mass_xy()
    if com is not None:
        centroid, source = com, "center_of_mass"
    else:
        centroid = frame.to_world(silhouette.silhouette_centroid_px(sil)[None])[0]
        source = "silhouette_area"
    diag_xy = float(np.linalg.norm(extent[:2]))
    max_dist = params.distance_factor * diag_xy

    t0 = time.perf_counter()
    found = {}
    quads = quadruples.find_quadruples(cands.xy_m, cands.usable, centroid, max_dist,
                                       params.min_interval, params.max_quadruples, found)
    if found["n_valid"] > len(quads):
        log.warning("%d valid quadruples, more than --max-quadruples %d: kept a reproducible "
                    "random %d of them", found["n_valid"], params.max_quadruples, len(quads))
    no_grasp = refined = None
    if len(quads) == 0:
        no_grasp = quadruples.explain_no_quadruple(cands.xy_m, cands.usable, centroid, outline_m,
                                                   max_dist, params.min_interval)
        if no_grasp.rule != "centroid_outside" and params.feature_scale_m > 0:
            fine = refine_candidates(outline_m, params, centroid, max_dist)
            if fine is not None:
                refined = {"n_coarse": len(cands.xy_m), "n_fine": fine[3],
                           "coarse_no_grasp": no_grasp.message}
                cands, quads, found["n_valid"] = fine[:3]
                no_grasp = None
                log.info("no valid quadruple at %d samples; %d at %d samples thinned to %d "
                         "candidates", refined["n_coarse"], found["n_valid"], refined["n_fine"],
                         len(cands.xy_m))
    timings["quadruples"] = time.perf_counter() - t0
    return Plan(part=part, frame=frame, silhouette_px=sil, offset_px=off, contour_xy_m=outline_m,
                candidates=cands, centroid_m=np.asarray(centroid, np.float64),
                centroid_source=source, max_distance_m=max_dist, quadruples=quads,
                params=params, no_grasp=no_grasp, timings_s=timings,
                n_valid_quadruples=found["n_valid"], refined=refined)


REFINE_SAMPLES_PER_SCALE = 3
"""A refined sampling puts this many samples in one feature scale (the tip's span)."""


def refine_candidates(outline_m, params: PlanParams, centroid, max_dist: float):
    """Candidates of a finer sampling, for an outline whose ``n_target + 1`` samples give no
    valid quadruple: a periodic run of teeth or notches about as long as the sample spacing
    and wider than the feature scale (a ring gear), whose samples fall alternately on teeth
    and gaps, every one convex or next to a convex one.

    The outline is sampled ``REFINE_SAMPLES_PER_SCALE`` times per feature scale (at most 16 x
    ``n_target + 1``), classified as usual (``contour.make_candidates``), and thinned to one
    point per run (``contour.thin_runs``: a tooth root, the middle of a flat stretch), at most
    ``(n_target + 1) / 2`` usable ones, so the quadruple search stays the size of the paper's.
    The points keep their positions; their directions are the inward normals of the outline
    smoothed at the feature scale (``contour.smoothed_samples``), which the tip spans.

    Returns
    -------
    (contour.Candidates, (k, 4) int32 quadruples, n_valid, n_fine samples) or None
        None when the finer sampling gives no valid quadruple either.
    """
    closed = np.vstack([outline_m, outline_m[:1]])
    perimeter = float(np.linalg.norm(np.diff(closed, axis=0), axis=1).sum())
    n0 = params.n_target + 1
    n = int(np.clip(np.ceil(perimeter * REFINE_SAMPLES_PER_SCALE / params.feature_scale_m),
                    n0, 16 * n0))
    if n <= n0:
        return None
    fine = contour.make_candidates(outline_m, n, params.convex_angle_deg, params.feature_scale_m)
    # the tip spans the feature scale: it points along the outline's normal at that scale (at a
    # tooth root, towards the axis, whichever flank the nearest sample lies on)
    smooth = contour.smoothed_samples(contour.make_clockwise(outline_m), n,
                                      params.feature_scale_m)
    fine = dataclasses.replace(fine, dir_xy=contour.inward_directions(smooth))
    keep = contour.thin_runs(fine.kind, fine.turn_deg, params.convex_angle_deg, n0 // 2)
    cands = fine.take(keep)
    found = {}
    quads = quadruples.find_quadruples(cands.xy_m, cands.usable, centroid, max_dist,
                                       params.min_interval, params.max_quadruples, found)
    if len(quads) == 0:
        return None
    return cands, quads, found["n_valid"], n


def plan_file(path: str, params: PlanParams):
    """Read an STL file and plan it. Returns (RawMesh, Plan)."""
    t0 = time.perf_counter()
    raw = read_stl(path, params.max_triangles)
    t_read = time.perf_counter() - t0
    plan = plan_part(path, raw.triangles, params)
    plan.timings_s["read"] = t_read
    return raw, plan
