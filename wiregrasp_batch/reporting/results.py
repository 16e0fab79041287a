"""Writing results: plan.json, candidates.png, results.json, combinations.csv, scene.xml and the
answer's picture and grasp file. Touches the filesystem."""

from __future__ import annotations

import csv
import os

import cv2
import numpy as np

from wiregrasp_batch.files import copy_atomic, write_atomic, write_json_atomic
from wiregrasp_batch.params import SimParams
from wiregrasp_batch.physics.drive import LiftMotion
from wiregrasp_batch.physics.ranking import ORDER_KEY, robust_count
from wiregrasp_batch.physics.scene import add_viewer_drive, add_visuals, remove_powder
from wiregrasp_batch.physics.verdicts import Verdict, count_verdicts, penetration_limit_m
from wiregrasp_batch.planning.bodies import MIN_BODY_FRACTION
from wiregrasp_batch.planning.contour import KIND_NAMES
from wiregrasp_batch.planning.hooks import yaw_quat
from wiregrasp_batch.reporting import answer
from wiregrasp_batch.reporting import colliders as collider_report
from wiregrasp_batch.reporting.columns import csv_cells, csv_header, verdict_counts
from wiregrasp_batch.reporting.combinations import (
    marginal_verdicts,
    ranking_entries,
    rounded,
    validation_rows,
)
from wiregrasp_batch.reporting.exports import (
    grasp_document,
    grasp_entry,
    placement_of,
    write_grasp_file,
)
from wiregrasp_batch.reporting.figures import candidates_figure
from wiregrasp_batch.versions import SCHEMA_VERSION, versions


def _figures(x: float, digits: int = 6) -> float:
    """``x`` to ``digits`` significant figures: a time or a rate as results.json holds it, as
    precise for a 30 ms lift as for an hour's sweep (rounding to decimals lost a short one's
    rate: 3 grasps in 0.03716 s rounded to 0.0372 s is 0.1 % off)."""
    return float(f"{x:.{digits}g}")


def write_image(path, img) -> None:
    """Encode ``img`` ((h, w, 3) uint8 BGR) by the file's extension and write it atomically.

    OpenCV only encodes; Python writes the file, so that any file name the system accepts
    works (``cv2.imwrite`` cannot take a name that is not valid UTF-8).
    """
    path = os.fspath(path)
    ok, buf = cv2.imencode(os.path.splitext(path)[1] or ".png", img)
    if not ok:
        raise OSError(f"could not encode the image for {path}")
    write_atomic(path, buf.tobytes())


def shells_to_dict(body, scale_to_m: float | None = None) -> dict:
    """The shells of a part and the contacts that made them one (bodies.json, plan.json):
    shell numbers in the order of their first triangle in the file, contact distances in mm
    where the unit is known (``scale_to_m``), else in file units."""
    def dist(d):
        return {"distance_mm": round(d * scale_to_m * 1e3, 6)} if scale_to_m else {
            "distance": d}

    return {"shells": list(body.shells),
            "contacts": [{"shells": [c.a, c.b], "kind": c.kind, **dist(c.distance)}
                         for c in body.contacts],
            "fused": body.fused}


def body_to_dict(body) -> dict | None:
    """plan.json's ``body``: which body of the file was planned (None for the whole file), and
    for a copy the body it copies."""
    if body is None or body.index is None:
        return None
    return {"index": body.index, "count": body.count, "sha256": body.sha256,
            "n_triangles": int(len(body.triangles)), "n_shells": body.n_shells,
            "copy_of": body.copy_of}


def plan_to_dict(plan, part_path: str, sha256: str, config_dict: dict, body=None) -> dict:
    """The plan.json document (coordinates in the part's own frame, metres). ``sha256`` is the
    file's; ``body`` (a ``pipeline.Body``) says which body of it this is."""
    c = plan.candidates
    cands = [{"x_m": float(p[0]), "y_m": float(p[1]), "kind": KIND_NAMES[int(k)],
              "dir": [float(d[0]), float(d[1])], "turn_deg": float(t)}
             for p, k, d, t in zip(c.xy_m, c.kind, c.dir_xy, c.turn_deg, strict=True)]
    ng = plan.no_grasp
    return {
        "schema_version": SCHEMA_VERSION,
        "versions": versions(),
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
        # the n_target + 1 samples gave no quadruple, a finer sampling thinned to these did
        "refined": plan.refined,
        "candidates": cands,
        # a copy's are the first's, the same indices: listed there once
        "quadruples": None if plan.moved_by is not None else np.asarray(plan.quadruples).tolist(),
        "timings_s": {k: round(float(v), 6) for k, v in plan.timings_s.items()},
        "shells": None if body is None else shells_to_dict(body, plan.part.scale_to_m),
        # a copy: the plan of body ``copy_of`` moved (rotation about z, then offset)
        "copy_of": None if plan.moved_by is None else {
            "body": body.copy_of, **plan.moved_by.to_dict(),
            "quadruples_in": f"body_{body.copy_of}/plan.json"},
    }


def write_plan(out_dir, plan, part_path, sha256, config_dict, body=None,
               figures_from=None) -> dict:
    """Write plan.json and candidates.png into ``out_dir``; returns the JSON document.
    ``figures_from``: a folder whose candidates.png is copied (a copy's, the first's)."""
    doc = plan_to_dict(plan, part_path, sha256, config_dict, body)
    if figures_from is None:
        write_image(os.path.join(out_dir, "candidates.png"), candidates_figure(plan))
    else:
        copy_atomic(os.path.join(figures_from, "candidates.png"),
                    os.path.join(out_dir, "candidates.png"))
    write_json_atomic(os.path.join(out_dir, "plan.json"), doc)
    return doc


def ranking_summary(ranking, trial_params) -> dict | None:
    """The summary's ``ranking``: the race (rounds, trials, budget, how it ended and its
    sentence), the grasps ranked and robust, the order key, time and backend."""
    if ranking is None:
        return None
    tp, sc = trial_params, ranking.scores
    lead = None
    if len(sc):
        row = sc.order[0]
        lead = {"grasp": int(sc.ids[row]), "p_lower": rounded(sc.p_lower[row]),
                "successes": int(sc.successes[row]), "trials": int(sc.trials[row])}
    out = {"trials": ranking.trials, "race": tp.race, "max_trials": tp.max_trials,
           "trial_budget": tp.trial_budget, "robust_p_lower": ranking.robust_p_lower,
           "rounds": [{"grasps": len(r.rows), "first_trial": r.first, "trials": r.count,
                       "wall_seconds": round(r.wall_s, 4)} for r in ranking.rounds],
           "n_ranked": len(sc), "n_trials": ranking.n_lifts,
           "n_robust": robust_count(sc, ranking.robust_p_lower),
           "outcome": ranking.outcome, "leader": lead, "order_key": ORDER_KEY,
           "wall_seconds": round(ranking.wall_s, 4),
           **_rounds_ran_on(ranking.rounds)}
    out["message"] = answer.race_message(out)
    return out


def _rounds_ran_on(rounds) -> dict:
    """The ranking's ``backend`` and ``device`` (each round's, in order, joined with '+'
    where they differ: ``auto`` can lift a small later round on MuJoCo C) and ``notes`` (every
    round's, each named by its round when there were several; None and [] without a
    round)."""
    def joined(values):
        values = [str(x) for x in values if x is not None]
        return "+".join(dict.fromkeys(values)) if values else None

    vals = [r.validation for r in rounds]
    notes = [n if len(vals) == 1 else f"round {k}: {n}"
             for k, v in enumerate(vals, 1) for n in v.notes]
    return {"backend": joined([v.backend for v in vals]),
            "device": joined([v.device for v in vals]), "notes": notes}


def validation_summary(val, prep, wall_s: float, config, ranking=None) -> dict:
    """Table III-style summary of a validation of ``prep`` (``pipeline.Prepared``).

    ``n_combinations`` counts the grasps validated; ``n_valid_combinations`` all valid
    quadruples of the plan (for given grasps: all given), more than ``n_combinations`` when a
    seeded subset was validated; ``grasps_per_s`` is over the lifts' simulation time
    (``simulate_seconds``), ``wall_seconds`` the whole part's; ``decomposition`` says where the
    convex pieces came from and what CoACD took; ``ranking`` (None when off) the trials
    (:func:`ranking_summary`)."""
    sim = config.sim
    r = val.result
    n = len(r.code)
    counts = count_verdicts(r.code)
    pen_rest = None
    if r.pen_wire_m is not None:
        pen_rest = rounded(np.max(r.pen_wire_m[~r.untrusted]) if (~r.untrusted).any() else np.nan,
                        1e3)
    sim_s = val.timings_s.get("simulate")
    timings = {**prep.timings_s, **val.timings_s}
    flags, _ = marginal_verdicts(r, sim)
    if ranking is not None:
        timings["ranking"] = ranking.wall_s
    return {
        "n_candidates": None if prep.n_candidates is None else int(prep.n_candidates),
        "n_combinations": n,
        "n_valid_combinations": None if prep.n_valid is None else int(prep.n_valid),
        **verdict_counts(counts),
        "success_rate": round(counts["success"] / n, 6) if n else None,
        "bed": config.scene.bed,
        "n_never_picked_up": int(np.count_nonzero((r.code == Verdict.FALL) & (r.t_pickup_s < 0))),
        "n_marginal": int(np.count_nonzero(flags)),
        "n_marginal_success": int(np.count_nonzero(flags & (r.code == Verdict.SUCCESS))),
        "backend": val.backend, "device": val.device,
        "timestep_s": sim.timestep_s, "sim_seconds": sim.nstep * sim.timestep_s,
        "wall_seconds": _figures(wall_s),
        "simulate_seconds": None if sim_s is None else _figures(sim_s),
        # grasps validated per second of the lifts' simulation (planning, CoACD and the
        # ranking are in wall_seconds and timings_s)
        "grasps_per_s": _figures(n / sim_s) if sim_s else None,
        "early_success": bool(sim.early_success),
        "n_success_decided_early": int(np.count_nonzero(
            (r.code == 0) & (r.t_decided_s < sim.nstep * sim.timestep_s - 0.5 * sim.timestep_s))),
        "max_rest_penetration_mm": pen_rest,
        "max_bed_penetration_mm": (None if r.pen_bed_m is None else
                                   rounded(np.max(r.pen_bed_m) if n else np.nan, 1e3)),
        "penetration_limit_mm": round(1e3 * penetration_limit_m(val.info.wire_radius_m), 6),
        "n_untrusted": int(np.count_nonzero(r.untrusted)),
        "n_pieces": val.info.npieces,
        "part_mass_kg": round(val.info.part_mass_kg, 6),
        "decomposition_cached": val.decomposition_cached,
        "decomposition": decomposition_summary(prep, val.decomposition_cached),
        "notes": list(val.notes),
        "timings_s": {k: round(float(v), 4) for k, v in timings.items()},
        "ranking": ranking_summary(ranking, config.trials),
        "no_grasp_reason": None,
        "collider": collider_report.collider_summary(prep),
    }


def decomposition_summary(prep, cached) -> dict:
    """Where the convex pieces came from: ``cached`` (the cache had them), ``seconds`` (this
    run's time to get them: CoACD's, or the cache's load) and ``coacd_seconds`` (CoACD's wall
    time for this part: this run's, or that of the run that filled the cache; None where the
    cache entry does not say)."""
    return {"cached": None if cached is None else bool(cached),
            "seconds": rounded(prep.timings_s.get("decompose"), nd=4),
            "coacd_seconds": rounded(prep.decompose_cold_s, nd=4)}


def no_grasp_summary(prep, wall_s: float, config, reason: str) -> dict:
    """The summary of a part without a valid quadruple: a finished result with no combination,
    the keys of :func:`validation_summary` and the reason (plan.json's ``no_grasp_reason``)."""
    sim = config.sim
    return {
        "n_candidates": None if prep.n_candidates is None else int(prep.n_candidates),
        "n_combinations": 0, "n_valid_combinations": 0,
        **verdict_counts(None), "success_rate": None,
        "bed": config.scene.bed, "n_never_picked_up": 0, "n_marginal": 0,
        "n_marginal_success": 0,
        "backend": None, "device": None, "timestep_s": sim.timestep_s,
        "sim_seconds": sim.nstep * sim.timestep_s, "wall_seconds": round(wall_s, 4),
        "simulate_seconds": None, "grasps_per_s": None, "early_success": bool(sim.early_success),
        "n_success_decided_early": 0,
        "max_rest_penetration_mm": None, "max_bed_penetration_mm": None,
        "penetration_limit_mm": None, "n_untrusted": 0, "n_pieces": None, "part_mass_kg": None,
        "decomposition_cached": None, "decomposition": None, "notes": [],
        "timings_s": {k: round(float(v), 4) for k, v in prep.timings_s.items()},
        "no_grasp_reason": reason, "ranking": None,
        "collider": collider_report.collider_summary(prep),
    }


# Files of the answer: written when the part has a grasp to send, removed (from an earlier run
# into the same folder) when it has none; the failure picture the other way round.
ANSWER_FILES = ("best_grasp.png", "best_grasp.json")
FAILURE_PICTURE = "failures.png"


def write_validation(out_dir, val, summary: dict, config, prep, part_path=None, sha256=None,
                     body=None, ranking=None, moved_by=None, figures_from=None) -> dict:
    """results.json, combinations.csv, scene.xml and the answer's files.

    With a grasp to send (``reporting.answer.choose_best``): ``best_grasp.png`` and
    ``best_grasp.json`` (its grasp file: ``exports.grasp_document``, ``validate --grasps``
    input); without one (no nominal success): ``failures.png``, the failure modes.
    results.json's ``best`` is that grasp (None without one, ``no_best`` saying why), its
    ``ranking`` the ``--ranking-size`` best ranked grasps. ``val`` None: a part without grasps
    (``no_grasp_summary``), results.json and an empty combinations.csv only.

    For a copy of an earlier body: ``val`` is the first's validation moved onto it
    (``pipeline.move_validation``) and ``prep`` the first's prepared part moved
    (``pipeline.move_prepared``), so that ``best`` and best_grasp.json hold the copy's hooks;
    ``moved_by`` is the part-frame motion (scene.xml puts the first's part there) and
    ``figures_from`` the first's folder (its best_grasp.png or failures.png is copied).

    Parameters
    ----------
    config : params.Config
    prep : pipeline.Prepared
        The validated grasps (their numbers, contour indices and part).
    moved_by : planning.copies.PartMotion, optional
    figures_from : str, optional
    """
    rows = [] if val is None else collider_report.add_fields(
        validation_rows(val, prep, ranking, config.sim), prep, val.poses)
    tp = config.trials
    best, no_best = answer.best_and_reason(val, rows, prep, ranking, config, summary)
    doc = {"schema_version": SCHEMA_VERSION, "versions": versions(),
           "part": None if part_path is None else os.path.abspath(part_path), "sha256": sha256,
           "body": body_to_dict(body), "summary": summary, "params": config.to_dict(),
           "placement": placement_of(prep.part, config.plan), "best": best, "no_best": no_best,
           "combinations": rows,
           "ranking": None if ranking is None else ranking_entries(
               ranking, rows, tp.ranking_size, tp.robust_p_lower),
           "not_lifted": collider_report.not_lifted_rows(prep)}
    _write_csv(out_dir, rows)
    _remove(out_dir, (*ANSWER_FILES, FAILURE_PICTURE))
    if len(rows):
        k = answer.shown_grasp(val, ranking, config.sim)
        write_scene_xml(os.path.join(out_dir, "scene.xml"), val, k, moved_by, config.sim)
        picture = "best_grasp.png" if best is not None else FAILURE_PICTURE
        if figures_from is not None:
            copy_atomic(os.path.join(figures_from, picture), os.path.join(out_dir, picture))
        elif best is not None:
            write_image(os.path.join(out_dir, picture),
                        answer.best_figure(val, prep.part, rows[k], k))
        else:
            write_image(os.path.join(out_dir, picture),
                        answer.failure_figure(val, prep.part, rows, no_best))
        if best is not None:
            write_grasp_file(os.path.join(out_dir, "best_grasp.json"), grasp_document(
                part_path, sha256, body, best["placement"],
                [grasp_entry(best["grasp"], best["hooks"], best, tp.robust_p_lower
                             if best["p_lower"] is not None else None)], config.scene.bed))
    write_json_atomic(os.path.join(out_dir, "results.json"), doc)
    return doc


def _remove(out_dir, names) -> None:
    """Remove these output files of an earlier run, where present (links too, never their
    targets)."""
    for name in names:
        path = os.path.join(out_dir, name)
        if os.path.lexists(path) and not os.path.isdir(path):
            os.unlink(path)


def _write_csv(out_dir, rows) -> None:
    """combinations.csv: one row per grasp, the columns of ``columns.COMBINATION_COLUMNS``
    (written atomically)."""
    def write(f):
        w = csv.writer(f)
        w.writerow(csv_header())
        for row in rows:
            w.writerow(csv_cells(row))

    write_atomic(os.path.join(out_dir, "combinations.csv"), write, text=True)


def body_row(body, plan) -> dict:
    """bodies.json's row of one body (``run`` adds its validation counts and answer)."""
    lo = body.triangles.reshape(-1, 3).min(axis=0) * plan.part.scale_to_m
    hi = body.triangles.reshape(-1, 3).max(axis=0) * plan.part.scale_to_m
    return {"index": body.index, "dir": body.name, "sha256": body.sha256,
            "copy_of": body.copy_of,
            "moved_by": None if plan.moved_by is None else plan.moved_by.to_dict(),
            "n_triangles": int(len(body.triangles)), "n_shells": body.n_shells,
            **shells_to_dict(body, plan.part.scale_to_m),
            "bounds_m": [lo.tolist(), hi.tolist()],
            "n_candidates": int(plan.candidates.usable.sum()),
            "n_quadruples": int(len(plan.quadruples)),
            "no_grasp_reason": None if plan.no_grasp is None else plan.no_grasp.message}


def write_bodies(out_dir, part_path: str, file_sha256: str, rows: list, config_dict: dict) -> dict:
    """OUT/bodies.json: the file's bodies, one row each (sub-folder, own mesh hash, which
    earlier body it is an exact copy of, plan and validation counts, why it has no grasp)."""
    doc = {"part": os.path.abspath(part_path), "sha256": file_sha256, "n_bodies": len(rows),
           "min_body_fraction": MIN_BODY_FRACTION, "params": config_dict, "bodies": rows}
    write_json_atomic(os.path.join(out_dir, "bodies.json"), doc)
    return doc


def write_scene_xml(path, val, k: int, moved_by=None, sim=None) -> None:
    """MJCF of grasp k that lifts itself in the stock viewer (``python -m mujoco.viewer --mjcf
    scene.xml``): the scene with each hook's slide joint driven by a velocity servo
    (``physics.scene.add_viewer_drive``) to the lift speed of ``sim`` (``params.SimParams``;
    default the defaults) and stopped at the lift height. ``moved_by`` (a copy's
    ``copies.PartMotion``): the scene is the first copy's, its part and bed carried by it to the
    copy, where ``val``'s moved hooks are. The viewer has no pick-up rule to release the part
    from the powder, so the part rests bare on the bed there."""
    spec = val.spec.copy()  # the validation's own spec stays as it was
    remove_powder(spec)
    sim = sim or SimParams()
    add_viewer_drive(spec, LiftMotion.of(sim))
    add_visuals(spec)
    dz = 0.0 if moved_by is None else float(moved_by.offset_m[2])
    for h in range(4):
        b = spec.body(f"hook{h}_base")
        yaw = float(val.poses.yaw_rad[k, h])
        b.pos = [float(val.poses.xy_m[k, h, 0]), float(val.poses.xy_m[k, h, 1]),
                 float(val.info.tip_z_m) + dz]
        b.quat = yaw_quat(yaw).tolist()
    part, bed = spec.body("part"), spec.geom("bed")
    kept = (list(part.pos), list(part.quat), list(bed.pos))
    if moved_by is not None:
        part.pos = moved_by.apply(np.asarray(part.pos, np.float64)).tolist()
        part.quat = yaw_quat(moved_by.rotation_rad).tolist()  # the first's part stands unturned
        bed.pos = [bed.pos[0], bed.pos[1], bed.pos[2] + dz]
    try:
        spec.compile()
        xml = spec.to_xml()
    finally:
        part.pos, part.quat, bed.pos = kept
    write_atomic(path, xml)
