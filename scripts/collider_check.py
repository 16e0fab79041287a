"""The convex pieces against the part at the bed and the hooks, before and after they are made
true (``physics/colliders.py``), per part and orientation.

    python scripts/collider_check.py PART.stl [PART.stl ...] [--orientation as-is flat]
        [--rest-s 0.5] [--json OUT.json] [--markdown OUT.md] [-- run options]

Per part, orientation and body (copies skipped), with the pieces CoACD gives at the options
after ``--`` (through the decomposition cache) and the hooks of every usable candidate point:

* **bed**: the largest distance from a vertex where the part meets the bed to the pieces, and
  the pieces' lowest point above the part's, mm, as decomposed and as corrected;
* **points**: candidate points failing the hook check (a wire or tip starting inside a piece,
  or a piece bulging past the tolerance near it), as decomposed and after refinement, the
  deepest start inside and the largest bulge, mm; the valid quadruples that start inside;
* **pieces** before and after, their summed volume over the part's (the simulated mass over
  the true one), what was done, and the seconds the bed correction, the checks and the
  refinement took (computed here, not read from the colliders cache);
* **rest** (``--rest-s`` > 0): the part on a plate (``--bed plate``) on MuJoCo C with each set
  of pieces, the hooks out of reach: how far it moves (mm) and turns (degrees) from its start.

One markdown table and a JSON document with every number.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def rest(prep, pieces, config, rest_s: float) -> dict:
    """How far the part moves and turns resting on a plate (``--bed plate``: nothing holds it)
    for ``rest_s`` (MuJoCo C, its hooks 5 mm lower than a lift starts them, touching nothing),
    from its start."""
    import dataclasses

    from wiregrasp_batch.physics.scene import build_scene
    from wiregrasp_batch.physics.trace import trace_mujoco
    from wiregrasp_batch.physics.types import Lift

    plate = dataclasses.replace(config.scene, bed="plate")
    mjm, info, _ = build_scene(pieces, float(prep.part.bounds_m[0, 2]), config.plan, plate,
                               config.sim)
    still = dataclasses.replace(config, scene=plate, sim=dataclasses.replace(
        config.sim, settle_s=rest_s + 1.0, lift_s=rest_s + 1.1))
    n = int(round(rest_s / config.sim.timestep_s))
    tr = trace_mujoco(Lift.of(still, mjm, info), prep.poses.xy_m[0], prep.poses.yaw_rad[0], n,
                      tip_z=info.tip_z_m - 5e-3)
    q0 = np.asarray(mjm.qpos0[info.part_qposadr:info.part_qposadr + 7])
    moved = np.linalg.norm(tr.pos - q0[:3], axis=1).max()
    turned = np.degrees(2 * np.arccos(np.clip(np.abs(tr.quat @ q0[3:]), 0, 1))).max()
    return {"moved_mm": round(float(moved) * 1e3, 4), "turned_deg": round(float(turned), 4)}


def volume_ratio(part, pieces):
    """The pieces' summed volume over the part's (what the simulated mass is of the true one:
    pieces overlap where their hulls do), or None for a part that is not a closed solid."""
    from scipy.spatial import ConvexHull

    if not part.watertight:
        return None
    return round(sum(ConvexHull(v).volume for v, _ in pieces) / part.trimesh().volume, 4)


def check(path: str, orientation: str, extra: list, rest_s: float) -> list:
    """The rows of one file in one orientation (one per body that is not a copy)."""
    import wiregrasp_batch as wg
    from wiregrasp_batch.cli import build_parser
    from wiregrasp_batch.options import config_from_args
    from wiregrasp_batch.physics import colliders
    from wiregrasp_batch.physics.cache import decompose_part
    from wiregrasp_batch.pipeline import checked_hooks

    args = ["run", path, "--out", os.devnull, "--orientation", orientation, *extra]
    config = config_from_args(build_parser().parse_args(args))
    sc = config.scene
    rows = []
    for body in wg.split_bodies(path, config):
        if body.copy_of is not None:
            continue
        prep = wg.prepare(path, config, body=body, decompose=False)
        row = {"part": os.path.basename(path), "orientation": orientation,
               "body": body.name or None, "n_points": int(prep.n_candidates or 0)}
        if prep.n_grasps == 0:
            rows.append({**row, "no_grasp": True})
            continue
        pieces, _ = decompose_part(prep.part, sc)
        hooks = checked_hooks(prep, config)
        t0 = time.perf_counter()
        c = colliders.make_true(prep.part.vertices, prep.part.faces, pieces, hooks,
                                sc.collider_tolerance_mm * 1e-3, sc.bed_tolerance_mm * 1e-3,
                                sc.refine_pieces, sc.refine_s, sc.max_hull_vertices)
        wall = time.perf_counter() - t0
        tol = c.tolerance_m
        quads = np.asarray(prep.plan.quadruples)
        usable = np.flatnonzero(prep.plan.candidates.usable)
        point = np.full(len(prep.plan.candidates.xy_m), -1)
        point[usable] = np.arange(len(usable))
        inside = {k: int(np.count_nonzero((chk.depth_m[point[quads]] > 0).any(axis=1)))
                  for k, chk in (("before", c.before), ("after", c.after))}
        row.update({
            "n_quadruples": int(len(quads)),
            "volume_ratio": {"before": volume_ratio(prep.part, pieces),
                             "after": volume_ratio(prep.part, c.pieces)},
            "bed": {"before": c.bed_before.to_dict(), "after": c.bed_after.to_dict()},
            "points": {"before": c.before.to_dict(tol), "after": c.after.to_dict(tol)},
            "quadruples_inside": inside,
            "pieces": {"before": c.n_pieces_before, "after": len(c.pieces)},
            "solid": c.solid, "method": c.method,
            "seconds": {**{k: round(v, 3) for k, v in c.seconds.items()},
                        "total": round(wall, 3)},
            "reasons": sorted({r for r in c.reasons if r}),
        })
        if rest_s > 0:
            row["rest"] = {"before": rest(prep, pieces, config, rest_s),
                           "after": rest(prep, c.pieces, config, rest_s)}
        rows.append(row)
    return rows


def markdown(rows: list) -> str:
    """The table of :func:`check`'s rows (each figure before -> after)."""
    head = ("| part | orientation | points | bed deviation mm | pieces' lowest mm | "
            "failing points | max inside mm | max bulge mm | quadruples inside | pieces | "
            "volume ratio | seconds check + refine | rest mm / deg |")
    lines = [head, "|" + " --- |" * (head.count("|") - 1)]

    def ba(d, key, fmt="{:.3f}"):
        b, a = d["before"][key], d["after"][key]
        def f(x):
            return "-" if x is None else fmt.format(x)

        return f"{f(b)} -> {f(a)}"

    for r in rows:
        name = r["part"] + (f" {r['body']}" if r["body"] else "")
        if r.get("no_grasp"):
            lines.append(f"| {name} | {r['orientation']} | {r['n_points']} | no grasp |"
                         + " |" * (head.count("|") - 5))
            continue
        p, rs = r["points"], r.get("rest")
        rest_text = "" if rs is None else (
            f"{rs['before']['moved_mm']:.3f} / {rs['before']['turned_deg']:.3f} -> "
            f"{rs['after']['moved_mm']:.3f} / {rs['after']['turned_deg']:.3f}")
        s = r["seconds"]
        lines.append(
            f"| {name} | {r['orientation']} | {r['n_points']} | "
            f"{ba(r['bed'], 'deviation_mm')} | {ba(r['bed'], 'lowest_mm')} | "
            f"{ba(p, 'n_failing', '{}')} | "
            f"{ba(p, 'max_start_inside_mm')} | {ba(p, 'max_bulge_mm')} | "
            f"{r['quadruples_inside']['before']} -> {r['quadruples_inside']['after']} of "
            f"{r['n_quadruples']} | {r['pieces']['before']} -> {r['pieces']['after']} | "
            f"{ba({k: {'v': x} for k, x in r['volume_ratio'].items()}, 'v')} | "
            f"{s['check']:.1f} + {s['refine']:.1f} | {rest_text} |")
    return "\n".join(lines) + "\n"


def main(argv=None):
    argv = sys.argv[1:] if argv is None else list(argv)
    extra = argv[argv.index("--") + 1:] if "--" in argv else []
    argv = argv[:argv.index("--")] if "--" in argv else argv
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("parts", nargs="+")
    ap.add_argument("--orientation", nargs="+", default=["as-is"], choices=["as-is", "flat"])
    ap.add_argument("--rest-s", type=float, default=0.0)
    ap.add_argument("--json", default=None)
    ap.add_argument("--markdown", default=None)
    a = ap.parse_args(argv)
    doc = {"options": extra, "rest_s": a.rest_s, "rows": []}
    for path in a.parts:
        for orientation in a.orientation:
            for row in check(path, orientation, extra, a.rest_s):
                doc["rows"].append(row)
                print(markdown([row]).splitlines()[-1], flush=True)
                if a.json:
                    with open(a.json, "w") as f:
                        json.dump(doc, f, indent=1)
    table = markdown(doc["rows"])
    if a.markdown:
        with open(a.markdown, "w") as f:
            f.write(table)
    print(table, end="")
    return doc


if __name__ == "__main__":
    main()
