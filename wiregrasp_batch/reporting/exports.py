"""Files a user sends on: grasp files (``best_grasp.json``, ``grasp_K.json``: the grasps with
their trials, the part, its placement on the bed and the tool's version, ``validate --grasps``
input), and the part merged with a grasp's hooks as GLB and STL in the bed frame. Touches the
filesystem."""

from __future__ import annotations

import math
import os

import trimesh

from wiregrasp_batch.files import write_atomic, write_json_atomic
from wiregrasp_batch.planning.hooks import hook_geometry, hook_meshes, hook_poses
from wiregrasp_batch.planning.loading import GRASP_FILE_FORMAT
from wiregrasp_batch.planning.placement import hooks_in_stl, placement
from wiregrasp_batch.versions import SCHEMA_VERSION, versions


def grasp_hooks(part, plan_params, scene_params, xy_m, yaw_rad, grasp_id: int) -> list:
    """One grasp's four hooks as a grasp file holds them: on the bed, and in the STL's frame.

    Parameters
    ----------
    part : planning.part.Part
    plan_params, scene_params : params.PlanParams, params.SceneParams
        The wire and tip (the bend's height under the part).
    xy_m : (4, 2) float
        Wire axes, part frame (= the bed frame's x and y), m.
    yaw_rad : (4,) float
        Tip directions, part frame, rad.
    grasp_id : int
        The grasp's number (``Prepared.ids``).

    Returns
    -------
    list of 4 dict
        ``x_m``, ``y_m``, ``z_m`` (the wire axis at the bend in the bed frame: ``x_m``,
        ``y_m`` and ``dir`` are what ``validate`` reads), ``dir`` (the tip's unit direction on
        the bed), ``grasp``, ``hook`` and ``stl``: the bend and the tip direction in the STL's
        frame and ``units`` (``planning.placement.hooks_in_stl``).
    """
    z = hook_geometry(plan_params, scene_params, float(part.bounds_m[0, 2])).tip_z_m
    stl = hooks_in_stl(part, xy_m, yaw_rad, z)
    z_bed = round(z - float(part.bounds_m[0, 2]), 12)
    out = []
    for h in range(4):
        a = float(yaw_rad[h])
        # cos and sin unrounded: validate's arctan2 gives the yaw back
        out.append({"x_m": float(xy_m[h][0]), "y_m": float(xy_m[h][1]), "z_m": z_bed,
                    "dir": [math.cos(a), math.sin(a)], "grasp": int(grasp_id), "hook": h,
                    "stl": {"units": part.units, **stl[h]}})
    return out


def grasp_entry(grasp_id: int, hooks: list, scores: dict | None = None,
                robust_p_lower: float | None = None) -> dict:
    """One grasp of a grasp file: its number, its trials (``scores``: a results.json row's
    ``trials``, ``successes``, ``p_lower``; None or None values where it was not ranked),
    ``robust`` (``p_lower`` >= ``robust_p_lower``; None: not ranked) and its hooks
    (:func:`grasp_hooks`)."""
    s = scores or {}
    p_lower = s.get("p_lower")
    robust = (None if p_lower is None or robust_p_lower is None
              else bool(p_lower >= robust_p_lower))
    return {"grasp": int(grasp_id), "robust": robust, "p_lower": p_lower,
            "successes": s.get("successes"), "trials": s.get("trials"),
            "robust_p_lower": robust_p_lower, "hooks": hooks}


def grasp_document(part_path, sha256, body, place: dict, entries: list,
                   bed: str | None = None) -> dict:
    """A grasp file (``best_grasp.json``, ``grasp_K.json``): everything a cell needs to use its
    grasps without the run's other files, and ``validate --grasps`` input.

    Parameters
    ----------
    part_path : str or None
        The STL file.
    sha256 : str or None
        Its content's sha256.
    body : pipeline.Body or None
        The body of the file that was planned (None: the whole file).
    place : dict
        The placement (``planning.placement.placement``).
    entries : list of dict
        The grasps (:func:`grasp_entry`).
    bed : str, optional
        What the part rested in when the grasps were validated (``SceneParams.bed``).
    """
    return {"format": GRASP_FILE_FORMAT, "schema_version": SCHEMA_VERSION,
            "versions": versions(),
            "part": {"file": None if part_path is None else os.path.abspath(part_path),
                     "sha256": sha256, "units": place["units"],
                     "body": None if body is None or body.index is None else {
                         "index": body.index, "name": body.name, "sha256": body.sha256}},
            "placement": place, "bed": bed, "frame": BED_FRAME, "grasps": entries}


BED_FRAME = ("bed frame, metres: x and y on the bed surface (the part frame's), z up along "
             "the wires, the bed surface at z = 0, the origin under the STL's origin turned "
             "with the part; placement.pose_on_bed maps the STL's coordinates (times "
             "scale_to_m) into it; each hook's stl gives its bend and tip direction in the "
             "STL's own frame and units")
"""A grasp file's ``frame``: what its coordinates mean, in one sentence."""


def write_grasp_file(path, doc: dict) -> dict:
    """Write a grasp file (:func:`grasp_document`). Returns the document."""
    write_json_atomic(path, doc)
    return doc


def export_grasp(out_dir, plan, k: int, scene_params, part_path=None, sha256=None,
                 body=None) -> list:
    """Write quadruple ``k`` of ``plan``: the part merged with its four hooks on the bed as GLB
    and STL (``grasp_K_bed.glb``, ``grasp_K_bed.stl``) and its grasp file ``grasp_K.json``
    (not ranked: ``plan`` runs no trials). ``part_path``, ``sha256``, ``body``: the file the
    plan is of, as the grasp file names it.

    Returns the paths written.
    """
    poses = hook_poses(plan.candidates.xy_m, plan.candidates.dir_xy, plan.quadruples[k:k + 1])
    return export_poses(out_dir, plan.part, plan.params, scene_params, poses, 0, str(k), k,
                        part_path=part_path, sha256=sha256, body=body)


def export_poses(out_dir, part, plan_params, scene_params, poses, g: int, name: str,
                 grasp_id: int, *, part_path=None, sha256=None, body=None, scores=None,
                 robust_p_lower=None, bed=None) -> list:
    """Write ``part`` merged with the four hooks of grasp ``g`` of ``poses`` in the bed frame
    as ``grasp_NAME_bed.glb`` and ``grasp_NAME_bed.stl`` (metres), and its grasp file
    ``grasp_NAME.json`` (:func:`grasp_document`; ``grasp_id``: the grasp's number, ``scores``
    and ``robust_p_lower`` its trials as :func:`grasp_entry` takes them, ``bed`` the bed it
    was validated from, None where it was not). Returns the paths written."""
    geo = hook_geometry(plan_params, scene_params, float(part.bounds_m[0, 2]))
    hooks = hook_meshes(poses, g, geo.wire_radius_m, scene_params.wire_length_mm * 1e-3,
                        geo.tip_length_m, geo.tip_z_m)
    mesh = part.trimesh()
    mesh.visual.face_colors = [170, 170, 180, 255]
    for h in hooks:
        h.visual.face_colors = [200, 60, 40, 255]
    down = [0.0, 0.0, -float(part.bounds_m[0, 2])]  # the part frame onto the bed frame
    for m in (mesh, *hooks):
        m.apply_translation(down)
    scene = trimesh.Scene([mesh, *hooks])
    paths = [os.path.join(out_dir, f"grasp_{name}_bed.{ext}") for ext in ("glb", "stl")]
    paths.append(os.path.join(out_dir, f"grasp_{name}.json"))
    write_atomic(paths[0], scene.export(file_type="glb"))
    write_atomic(paths[1], trimesh.util.concatenate([mesh, *hooks]).export(file_type="stl"))
    hooks_doc = grasp_hooks(part, plan_params, scene_params, poses.xy_m[g], poses.yaw_rad[g],
                            grasp_id)
    place = placement_of(part, plan_params)
    write_grasp_file(paths[2], grasp_document(
        part_path, sha256, body, place,
        [grasp_entry(grasp_id, hooks_doc, scores, robust_p_lower)], bed))
    return paths


def placement_of(part, plan_params) -> dict:
    """The part's placement (``planning.placement.placement``) at ``plan_params``'s
    orientation."""
    return placement(part, plan_params.orientation)


def _vec(v) -> str:
    return "(" + ", ".join(_fixed(x) for x in v) + ")"


def placement_lines(place: dict) -> list:
    """Printable lines of a part's placement: which way the STL lies on the bed, and its pose
    in the bed frame (millimetres, the quaternion w first)."""
    pose = place["pose_on_bed"]
    size = " x ".join(f"{v:.2f}" for v in place["size_mm"])
    if place["orientation"] == "as-is":
        how = "as printed (--orientation as-is): the STL's -z points down onto the bed"
    else:
        how = (f"laid flat (--orientation flat): the STL's direction {_vec(place['stl_down'])} "
               f"points down onto the bed; the wires rise along the STL's "
               f"{_vec(place['stl_up'])}")
    pos = ", ".join(_fixed(1e3 * v, 2) for v in pose["position_m"])
    return [f"placement: {how}; {size} mm on the bed",
            f"the part on the bed: the STL's origin at ({pos}) mm, turned by the quaternion "
            f"(w, x, y, z) {_vec(pose['quat_wxyz'])} (bed frame: x, y on the bed surface, z up, "
            f"the bed at z = 0)"]


def hooks_table(hooks, place: dict) -> list:
    """Printable lines of one grasp's hooks (:func:`grasp_hooks`): the placement, then each
    hook's bend and tip direction in the STL's frame and on the bed, in millimetres to
    0.01 mm."""
    to_mm = 1e3 * place["scale_to_m"]
    lines = placement_lines(place)
    lines.append(f"{'hook':<5}{'STL x mm':>10}{'STL y mm':>10}{'STL z mm':>10}  "
                 f"{'tip direction (STL)':<25}|{'bed x mm':>10}{'bed y mm':>10}{'bed z mm':>10}"
                 f"  tip direction (bed)")
    for h in hooks:
        s = h["stl"]
        lines.append(f"{h['hook']:<5}{to_mm * s['x']:>10.2f}{to_mm * s['y']:>10.2f}"
                     f"{to_mm * s['z']:>10.2f}  {_vec(s['dir']):<25}|{1e3 * h['x_m']:>10.2f}"
                     f"{1e3 * h['y_m']:>10.2f}{1e3 * h['z_m']:>10.2f}  {_vec(h['dir'])}")
    return lines


def _fixed(v: float, nd: int = 3) -> str:
    """``v`` to ``nd`` decimals, without the sign of a value that rounds to zero."""
    text = f"{v:.{nd}f}"
    return text[1:] if text.startswith("-") and float(text) == 0 else text
