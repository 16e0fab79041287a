"""Writing results: plan.json, candidates.png, exported grasps. Touches the filesystem."""

from __future__ import annotations

import json
import os

import numpy as np

from wiregrasp_batch.files import write_atomic
from wiregrasp_batch.planning.contour import KIND_NAMES


def write_json_atomic(path, obj) -> None:
    """Write JSON through a temporary file and rename (``files.write_atomic``): a kill never
    leaves half a file, and a link at ``path`` is replaced, never written through. The text
    is :func:`json_chunks`', streamed."""

    def write(f):
        for chunk in json_chunks(obj):
            f.write(chunk)
        f.write("\n")

    write_atomic(path, write, text=True)


def _number(v) -> bool:
    return v is None or isinstance(v, (bool, int, float))


def _flat(v) -> bool:
    return not isinstance(v, (list, dict)) or (isinstance(v, list) and not any(
        isinstance(x, (list, dict)) for x in v))


def json_chunks(obj, pad: str = "", rows_per_chunk: int = 1 << 16):
    """``obj`` as JSON text, in pieces: indented by one space a level, each list of plain
    values on one line (a position, a direction) and each row of a list of number rows (a
    quadruple) on a line of its own. As readable as ``indent=1``, half the size, and for the
    million quadruples a plan may hold several times faster to write (the rows go through the
    C encoder, ``rows_per_chunk`` at a time, so memory holds one chunk's text, not the
    file's)."""
    inner = pad + " "
    if isinstance(obj, dict) and obj:
        yield "{\n"
        for k, (key, v) in enumerate(obj.items()):
            yield f",\n{inner}" if k else inner
            yield f"{json.dumps(str(key))}: "
            yield from json_chunks(v, inner, rows_per_chunk)
        yield f"\n{pad}}}"
    elif isinstance(obj, list) and not _flat(obj):
        yield f"[\n{inner}"
        if all(isinstance(x, list) and all(_number(y) for y in x) for x in obj):
            # rows of numbers hold no string, so "], [" only ever separates two of them
            for k in range(0, len(obj), rows_per_chunk):
                text = json.dumps(obj[k:k + rows_per_chunk])[1:-1]
                yield (f",\n{inner}" if k else "") + text.replace("], [", f"],\n{inner}[")
        else:
            for k, v in enumerate(obj):
                if k:
                    yield f",\n{inner}"
                yield from json_chunks(v, inner, rows_per_chunk)
        yield f"\n{pad}]"
    else:
        yield json.dumps(obj)


def write_image(path, img) -> None:
    """Encode ``img`` ((h, w, 3) uint8 BGR) by the file's extension and write it atomically.

    OpenCV only encodes; Python writes the file, so that any file name the system accepts
    works (``cv2.imwrite`` cannot take a name that is not valid UTF-8).
    """
    import cv2

    path = os.fspath(path)
    ok, buf = cv2.imencode(os.path.splitext(path)[1] or ".png", img)
    if not ok:
        raise OSError(f"could not encode the image for {path}")
    write_atomic(path, buf.tobytes())


def body_to_dict(body) -> dict | None:
    """plan.json's ``body``: which body of the file was planned (None for the whole file)."""
    if body is None or body.index is None:
        return None
    return {"index": body.index, "count": body.count, "sha256": body.sha256,
            "n_triangles": int(len(body.triangles)), "n_shells": body.n_shells}


def plan_to_dict(plan, part_path: str, sha256: str, config_dict: dict, body=None) -> dict:
    """The plan.json document (coordinates in the part's own frame, metres). ``sha256`` is the
    file's; ``body`` (a ``pipeline.Body``) says which body of it this is."""
    c = plan.candidates
    cands = [{"x_m": float(p[0]), "y_m": float(p[1]), "kind": KIND_NAMES[int(k)],
              "dir": [float(d[0]), float(d[1])], "turn_deg": float(t)}
             for p, k, d, t in zip(c.xy_m, c.kind, c.dir_xy, c.turn_deg, strict=True)]
    ng = plan.no_grasp
    return {
        "part": os.path.abspath(part_path),
        "sha256": sha256,
        "body": body_to_dict(body),
        "units": plan.part.units,
        "scale_to_m": plan.part.scale_to_m,
        "orientation_transform": plan.part.transform.tolist(),
        "watertight": plan.part.watertight,
        "offset_m": plan.offset_m,
        "centroid_m": [float(plan.centroid_m[0]), float(plan.centroid_m[1])],
        "centroid_source": plan.centroid_source,
        "distance_threshold_m": plan.max_distance_m,
        "feature_scale_m": plan.params.feature_scale_m,
        "bitmap": {"width_px": plan.frame.width_px, "height_px": plan.frame.height_px,
                   "pixels_per_mm": plan.frame.scale_px_per_m / 1e3,
                   "center_m": list(plan.frame.center_m)},
        "params": config_dict,
        "counts": c.counts(),
        # candidates convex at the sampling scale only, let go at the feature scale
        "below_feature_scale": np.flatnonzero(c.below_scale).tolist(),
        "n_quadruples": int(len(plan.quadruples)),
        # more than n_quadruples when --max-quadruples kept a sample
        "n_valid_quadruples": int(plan.n_valid_quadruples or len(plan.quadruples)),
        "no_grasp_reason": None if ng is None else ng.message,
        "no_grasp_rule": None if ng is None else ng.rule,
        "candidates": cands,
        "quadruples": np.asarray(plan.quadruples).tolist(),
        "timings_s": {k: round(float(v), 6) for k, v in plan.timings_s.items()},
    }


def write_plan(out_dir, plan, part_path, sha256, config_dict, body=None) -> dict:
    """Write plan.json and candidates.png into ``out_dir``; returns the JSON document."""
    from wiregrasp_batch.reporting.figures import candidates_figure

    doc = plan_to_dict(plan, part_path, sha256, config_dict, body)
    write_image(os.path.join(out_dir, "candidates.png"), candidates_figure(plan))
    write_json_atomic(os.path.join(out_dir, "plan.json"), doc)
    return doc


def export_grasp(out_dir, plan, k: int, scene_params) -> list:
    """Write the part merged with the four hooks of quadruple ``k`` as GLB and STL
    (``grasp_K.glb``, ``grasp_K.stl``).

    Returns the paths written.
    """
    from wiregrasp_batch.planning.hooks import hook_poses

    poses = hook_poses(plan.candidates.xy_m, plan.candidates.dir_xy, plan.quadruples[k:k + 1])
    return export_poses(out_dir, plan.part, plan.params, scene_params, poses, 0, str(k))


def export_poses(out_dir, part, plan_params, scene_params, poses, g: int, name: str) -> list:
    """Write ``part`` merged with the four hooks of grasp ``g`` of ``poses`` as
    ``grasp_NAME.glb`` and ``grasp_NAME.stl``. Returns the paths written."""
    import trimesh

    from wiregrasp_batch.planning.hooks import hook_geometry, hook_meshes

    geo = hook_geometry(plan_params, scene_params, float(part.bounds_m[0, 2]))
    hooks = hook_meshes(poses, g, geo.wire_radius_m, scene_params.wire_length_mm * 1e-3,
                        geo.tip_length_m, geo.tip_z_m)
    part = part.trimesh()
    part.visual.face_colors = [170, 170, 180, 255]
    for h in hooks:
        h.visual.face_colors = [200, 60, 40, 255]
    scene = trimesh.Scene([part, *hooks])
    paths = [os.path.join(out_dir, f"grasp_{name}.{ext}") for ext in ("glb", "stl")]
    write_atomic(paths[0], scene.export(file_type="glb"))
    write_atomic(paths[1], trimesh.util.concatenate([part, *hooks]).export(file_type="stl"))
    return paths


def _fmt(x, scale=1.0, nd=6):
    return None if x is None or not np.isfinite(x) else round(float(x) * scale, nd)


# The trial scores of a combination (None where it was not ranked), in results.json,
# combinations.csv and the sweep's store.
TRIAL_COLUMNS = ("trials", "successes", "success_probability", "p_lower", "p_upper", "rank")


def trial_scores(n: int, ranking) -> list:
    """Per validated grasp, a dict of :data:`TRIAL_COLUMNS` (``rank``: 1 = best), None values
    for grasps not ranked (and for all without a ranking)."""
    out = [dict.fromkeys(TRIAL_COLUMNS) for _ in range(n)]
    if ranking is None:
        return out
    sc = ranking.scores
    for pos, row in enumerate(sc.order):
        out[int(sc.grasp[row])] = {
            "trials": int(sc.trials[row]), "successes": int(sc.successes[row]),
            "success_probability": _fmt(sc.p[row]), "p_lower": _fmt(sc.p_lower[row]),
            "p_upper": _fmt(sc.p_upper[row]), "rank": pos + 1}
    return out


def validation_rows(val, indices=None, ranking=None) -> list:
    """One dict per grasp, in input order (the ``combinations`` of results.json), with its
    trial scores where ``ranking`` (``pipeline.Ranking``) ranked it."""
    from wiregrasp_batch.physics.verdicts import Verdict

    r, p = val.result, val.poses
    scores = trial_scores(len(r.code), ranking)
    rows = []
    for k in range(len(r.code)):
        hooks = [{"x_m": float(p.xy_m[k, h, 0]), "y_m": float(p.xy_m[k, h, 1]),
                  "yaw_rad": float(p.yaw_rad[k, h])} for h in range(4)]
        code = int(r.code[k])
        rows.append({
            "indices": None if indices is None else [int(i) for i in indices[k]],
            "hooks": hooks,
            "verdict": Verdict(code).label,
            "t_fail_s": None if code == Verdict.SUCCESS else _fmt(r.t_fail_s[k]),
            "t_decided_s": _fmt(r.t_decided_s[k]),
            "max_tilt_deg": _fmt(np.degrees(r.max_tilt_rad[k])),
            "max_slip_mm": _fmt(r.max_slip_m[k], 1e3),
            "max_penetration_mm": None if r.pen_wire_m is None else _fmt(r.pen_wire_m[k], 1e3),
            "trusted": not bool(r.untrusted[k]),
            **scores[k],
        })
    return rows


def ranking_entries(ranking, rows, size: int) -> list:
    """The ``ranking`` of results.json: the ``size`` best ranked grasps, best first, each with
    its index, candidate indices, nominal verdict, trial scores and margins."""
    sc = ranking.scores
    out = []
    for row in sc.order[:size]:
        g = int(sc.grasp[row])
        out.append({"index": g, "indices": rows[g]["indices"],
                    "nominal_verdict": rows[g]["verdict"],
                    **{c: rows[g][c] for c in TRIAL_COLUMNS},
                    "margin": _fmt(sc.margin[row]),
                    "worst_slip_mm": _fmt(sc.worst_slip_m[row], 1e3),
                    "worst_tilt_deg": _fmt(np.degrees(sc.worst_tilt_rad[row]))})
    return out


def shown_grasp(val, ranking) -> int:
    """The grasp best_grasp.png, scene.xml and ``--export-grasp best`` show: the top-ranked
    one, else (no ranking, or nothing ranked) :func:`best_grasp`."""
    if ranking is not None and len(ranking.scores):
        return int(ranking.scores.grasp[ranking.scores.order[0]])
    return best_grasp(val)


def ranking_summary(ranking) -> dict | None:
    """The summary's ``ranking``: trials, grasps ranked, robust ones, time and backend."""
    from wiregrasp_batch.physics.ranking import ROBUST_P_LOWER, robust_count, wilson_interval

    if ranking is None:
        return None
    v, k = ranking.validation, ranking.trials
    return {"trials": k, "n_ranked": len(ranking.scores),
            "n_robust": robust_count(ranking.scores), "robust_p_lower": ROBUST_P_LOWER,
            # the highest lower bound K trials can give (all succeed)
            "best_possible_p_lower": _fmt(wilson_interval([k], [k])[0][0]),
            "wall_seconds": round(ranking.wall_s, 4),
            "backend": None if v is None else v.backend,
            "device": None if v is None else v.device,
            "notes": [] if v is None else list(v.notes)}


def best_grasp(val) -> int:
    """Index of the grasp to show: a success with the least tilt + slip, else the least slip."""
    from wiregrasp_batch.physics.verdicts import Verdict

    r = val.result
    score = np.degrees(r.max_tilt_rad) + 1e3 * r.max_slip_m
    score = np.where(np.isfinite(score), score, np.inf)
    ok = r.code == Verdict.SUCCESS
    if ok.any():
        return int(np.flatnonzero(ok)[np.argmin(score[ok])])
    return int(np.argmin(score))


def validation_summary(val, n_candidates: int, wall_s: float, sim,
                       n_valid: int | None = None, ranking=None) -> dict:
    """Table III-style summary. ``n_combinations`` counts the grasps validated;
    ``n_valid_combinations`` all valid quadruples of the plan (for given grasps: all given),
    more than ``n_combinations`` when a seeded subset was validated; ``ranking`` (None when off)
    the trials (:func:`ranking_summary`)."""
    r = val.result
    n = len(r.code)
    counts = {k: int(np.count_nonzero(r.code == c)) for c, k in enumerate(
        ("success", "fall", "tilt", "unstable"))}
    pen_rest = None
    if r.pen_wire_m is not None:
        pen_rest = _fmt(np.max(r.pen_wire_m[~r.untrusted]) if (~r.untrusted).any() else np.nan,
                        1e3)
    return {
        "n_candidates": None if n_candidates is None else int(n_candidates),
        "n_combinations": n,
        "n_valid_combinations": None if n_valid is None else int(n_valid),
        "n_fall": counts["fall"], "n_tilt": counts["tilt"], "n_unstable": counts["unstable"],
        "n_success": counts["success"],
        "success_rate": round(counts["success"] / n, 6) if n else None,
        "backend": val.backend, "device": val.device,
        "timestep_s": sim.timestep_s, "sim_seconds": sim.nstep * sim.timestep_s,
        "wall_seconds": round(wall_s, 4),
        # grasps validated per second: of the whole run, and of the lift simulation alone
        "grasps_per_s": round(n / wall_s, 3) if wall_s > 0 else None,
        "sim_grasps_per_s": (round(n / val.timings_s["simulate"], 3)
                             if val.timings_s.get("simulate") else None),
        "early_success": bool(sim.early_success),
        "n_success_decided_early": int(np.count_nonzero(
            (r.code == 0) & (r.t_decided_s < sim.nstep * sim.timestep_s - 0.5 * sim.timestep_s))),
        "max_rest_penetration_mm": pen_rest,
        "max_bed_penetration_mm": (None if r.pen_bed_m is None else
                                   _fmt(np.max(r.pen_bed_m) if n else np.nan, 1e3)),
        "penetration_limit_mm": round(2e3 * val.info.wire_radius_m, 6),
        "n_untrusted": int(np.count_nonzero(r.untrusted)),
        "n_pieces": val.info.npieces,
        "part_mass_kg": round(val.info.part_mass_kg, 6),
        "decomposition_cached": val.decomposition_cached,
        "notes": list(val.notes),
        "timings_s": {k: round(float(v), 4) for k, v in val.timings_s.items()},
        "ranking": ranking_summary(ranking),
        "no_grasp_reason": None,
    }


def no_grasp_summary(n_candidates, wall_s: float, sim, reason: str) -> dict:
    """The summary of a part without a valid quadruple: a finished result with no combination,
    the keys of :func:`validation_summary` and the reason (plan.json's ``no_grasp_reason``)."""
    return {
        "n_candidates": None if n_candidates is None else int(n_candidates),
        "n_combinations": 0, "n_valid_combinations": 0,
        "n_fall": 0, "n_tilt": 0, "n_unstable": 0, "n_success": 0, "success_rate": None,
        "backend": None, "device": None, "timestep_s": sim.timestep_s,
        "sim_seconds": sim.nstep * sim.timestep_s, "wall_seconds": round(wall_s, 4),
        "max_rest_penetration_mm": None, "max_bed_penetration_mm": None,
        "penetration_limit_mm": None, "n_untrusted": 0, "n_pieces": None, "part_mass_kg": None,
        "decomposition_cached": None, "notes": [], "timings_s": {},
        "no_grasp_reason": reason, "ranking": None,
    }


def write_validation(out_dir, val, summary: dict, config_dict: dict, indices=None,
                     part_path=None, sha256=None, body=None, ranking=None,
                     ranking_size: int = 20) -> dict:
    """results.json, combinations.csv, scene.xml and best_grasp.png (the top-ranked grasp, or
    the best nominal one without a ranking); results.json's ``ranking`` lists the
    ``ranking_size`` best ranked grasps. ``val`` None: a part without grasps
    (``no_grasp_summary``), results.json and an empty combinations.csv only."""
    rows = [] if val is None else validation_rows(val, indices, ranking)
    doc = {"part": None if part_path is None else os.path.abspath(part_path), "sha256": sha256,
           "body": body_to_dict(body), "summary": summary, "params": config_dict,
           "combinations": rows,
           "ranking": None if ranking is None else ranking_entries(ranking, rows, ranking_size)}
    _write_csv(out_dir, rows)
    if len(rows):
        best = shown_grasp(val, ranking)
        doc["best"] = best
        write_scene_xml(os.path.join(out_dir, "scene.xml"), val, best)
        write_image(os.path.join(out_dir, "best_grasp.png"), _best_figure(val, best, rows))
    write_json_atomic(os.path.join(out_dir, "results.json"), doc)
    return doc


def _best_figure(val, k: int, rows):
    from wiregrasp_batch.reporting.figures import grasp_figure

    r = rows[k]
    note = None if r["rank"] is None else (
        f"rank {r['rank']}: {r['successes']}/{r['trials']} trials succeeded, p = "
        f"{r['success_probability']:.2f} (95 % interval {r['p_lower']:.2f}-{r['p_upper']:.2f})")
    return grasp_figure(val, k, note=note)


def _write_csv(out_dir, rows) -> None:
    """combinations.csv: one row per grasp (written atomically)."""
    import csv

    def write(f):
        w = csv.writer(f)
        w.writerow(["index", "indices", "verdict", "t_fail_s", "t_decided_s", "max_tilt_deg",
                    "max_slip_mm", "max_penetration_mm", "trusted"] +
                   [f"hook{h}_{c}" for h in range(4) for c in ("x_m", "y_m", "yaw_rad")] +
                   list(TRIAL_COLUMNS))
        for k, row in enumerate(rows):
            w.writerow([k, "" if row["indices"] is None else " ".join(map(str, row["indices"])),
                        row["verdict"], row["t_fail_s"], row["t_decided_s"], row["max_tilt_deg"],
                        row["max_slip_mm"], row["max_penetration_mm"], row["trusted"]] +
                       [row["hooks"][h][c] for h in range(4) for c in ("x_m", "y_m", "yaw_rad")] +
                       ["" if row[c] is None else row[c] for c in TRIAL_COLUMNS])

    write_atomic(os.path.join(out_dir, "combinations.csv"), write, text=True)


def write_bodies(out_dir, part_path: str, file_sha256: str, rows: list, config_dict: dict) -> dict:
    """OUT/bodies.json: the file's bodies, one row each (sub-folder, own mesh hash, which
    earlier body it is an exact copy of, plan and validation counts, why it has no grasp)."""
    from wiregrasp_batch.planning.bodies import MIN_BODY_FRACTION

    doc = {"part": os.path.abspath(part_path), "sha256": file_sha256, "n_bodies": len(rows),
           "min_body_fraction": MIN_BODY_FRACTION, "params": config_dict, "bodies": rows}
    write_json_atomic(os.path.join(out_dir, "bodies.json"), doc)
    return doc


def write_scene_xml(path, val, k: int) -> None:
    """MJCF of grasp k (opens with ``python -m mujoco.viewer --mjcf scene.xml``)."""
    from wiregrasp_batch.planning.hooks import yaw_quat

    spec = val.spec
    for h in range(4):
        b = spec.body(f"hook{h}")
        yaw = float(val.poses.yaw_rad[k, h])
        b.pos = [float(val.poses.xy_m[k, h, 0]), float(val.poses.xy_m[k, h, 1]),
                 float(val.info.tip_z_m)]
        b.quat = yaw_quat(yaw).tolist()
    spec.compile()
    write_atomic(path, spec.to_xml())
