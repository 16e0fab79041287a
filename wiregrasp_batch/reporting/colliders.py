"""The collider's deviation from the part at the hooks and the bed, as results.json,
combinations.csv and the summary hold it (``physics.colliders`` measures it). Pure: ``results``
writes it, ``text`` prints it."""

from __future__ import annotations

import numpy as np

from wiregrasp_batch.reporting.columns import COLLIDER_COLUMNS as COLUMNS
from wiregrasp_batch.reporting.combinations import rounded


def add_fields(rows: list, prep, poses) -> list:
    """``rows`` (results.json's combinations, one per grasp of ``poses``, the validated ones)
    with :data:`COLUMNS` added to each. Returns ``rows``."""
    if prep is None or prep.colliders is None:
        for row in rows:
            row.update(dict.fromkeys(COLUMNS))
        return rows
    depth, bulge, _ = prep.colliders.grasp_figures(poses.xy_m, poses.yaw_rad)
    for k, row in enumerate(rows):
        d = max(0.0, float(depth[k])) if np.isfinite(depth[k]) else None
        row.update({"start_inside_mm": rounded(d, 1e3),
                    "collider_bulge_mm": rounded(bulge[k], 1e3)})
    return rows


def not_lifted_rows(prep) -> list:
    """results.json's ``not_lifted``: the grasps left out of the lift because they start
    inside the convex pieces, each with its number, indices, hooks, figures and reason."""
    out = getattr(prep, "not_lifted", None)
    if out is None:
        return []
    rows = []
    for k in range(len(out)):
        p = out.poses
        rows.append({
            "grasp": int(out.ids[k]),
            "indices": None if out.indices is None else [int(i) for i in out.indices[k]],
            "hooks": [{"x_m": float(p.xy_m[k, h, 0]), "y_m": float(p.xy_m[k, h, 1]),
                       "yaw_rad": float(p.yaw_rad[k, h])} for h in range(4)],
            "start_inside_mm": rounded(out.depth_m[k], 1e3),
            "collider_bulge_mm": rounded(out.bulge_m[k], 1e3),
            "reason": out.reasons[k]})
    return rows


def collider_summary(prep) -> dict | None:
    """The summary's ``collider``: the pieces at the bed (before and after correction) and at
    the candidate points (before and after refinement), what was done, its time, and the
    grasps not lifted (None: the part was not decomposed)."""
    c = None if prep is None else prep.colliders
    if c is None:
        return None
    out = prep.not_lifted
    depth = [] if out is None else out.depth_m
    return {
        "tolerance_mm": rounded(c.tolerance_m, 1e3),
        "bed_tolerance_mm": rounded(c.bed_tolerance_m, 1e3),
        "bed": {"before": c.bed_before.to_dict(), "after": c.bed_after.to_dict()},
        "n_points": len(c.hooks),
        "points": {"before": c.before.to_dict(c.tolerance_m),
                   "after": c.after.to_dict(c.tolerance_m)},
        "n_pieces": {"before": c.n_pieces_before, "after": len(c.pieces)},
        "solid": c.solid,
        "method": c.method,
        "refinement": dict(c.refinement.__dict__),
        "cached": bool(prep.colliders_cached),
        "seconds": {k: round(float(v), 4) for k, v in c.seconds.items()},
        "n_not_lifted": len(depth),
        "max_not_lifted_start_inside_mm": rounded(max(depth), 1e3) if len(depth) else None,
    }


def all_inside_reason(prep) -> str | None:
    """Why there is nothing to lift where every grasp starts inside the convex pieces (None:
    that is not why)."""
    out = getattr(prep, "not_lifted", None)
    if out is None or not len(out) or prep.n_grasps:
        return None
    return (f"every grasp starts inside the convex pieces (up to "
            f"{1e3 * float(np.max(out.depth_m)):.3g} mm): {out.reasons[0]}")


def collider_lines(summary: dict) -> list:
    """The summary's lines about the collider: its deviation at the hooks and the bed, what
    was done, and the grasps not lifted (``summary``: results.json's)."""
    c = summary.get("collider")
    if not c:
        return []
    pb, pa = c["points"]["before"], c["points"]["after"]
    bb, ba = c["bed"]["before"], c["bed"]["after"]

    def mm(x):
        return "-" if x is None else f"{x:.3f}"

    if not pb["n_failing"] and bb["deviation_mm"] <= c["bed_tolerance_mm"] and \
            abs(bb["lowest_mm"]) <= c["bed_tolerance_mm"]:
        return [f"  collider: the convex pieces are the part at the bed and at all "
                f"{c['n_points']} points' hooks (bulge up to {mm(pb['max_bulge_mm'])} mm, "
                f"bed {mm(bb['deviation_mm'])} mm)"]
    lines = [f"  collider at the hooks: pieces bulge up to {mm(pa['max_bulge_mm'])} mm past the "
             f"part near a hook ({mm(pb['max_bulge_mm'])} as decomposed), "
             f"{pa['n_failing']} of {c['n_points']} points beyond {c['tolerance_mm']:g} mm "
             f"({pb['n_failing']} as decomposed); pieces {c['n_pieces']['before']} -> "
             f"{c['n_pieces']['after']}",
             f"  collider at the bed: {mm(ba['deviation_mm'])} mm from the part's resting face "
             f"({mm(bb['deviation_mm'])} as decomposed; tolerance {c['bed_tolerance_mm']:g} mm)",
             f"  collider: {c['method']} ({sum(c['seconds'].values()):.1f} s"
             + (", cached" if c["cached"] else "") + ")"]
    if c["n_not_lifted"]:
        lines.append(f"  {c['n_not_lifted']} grasps start inside the convex pieces (up to "
                     f"{c['max_not_lifted_start_inside_mm']:.3g} mm): not lifted, listed in "
                     f"results.json's not_lifted with the reason")
    return lines
