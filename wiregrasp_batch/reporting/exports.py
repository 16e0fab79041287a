"""Files a user sends on: one grasp's hooks as ``validate --grasps`` input with the STL-frame
coordinates beside (``best_grasp.json``, ``grasp_K.json``), and the part merged with the hooks
as GLB and STL. Touches the filesystem."""

from __future__ import annotations

import math
import os

import numpy as np
import trimesh

from wiregrasp_batch.files import write_atomic, write_json_atomic
from wiregrasp_batch.planning.hooks import hook_geometry, hook_meshes, hook_poses
from wiregrasp_batch.planning.placement import hooks_in_stl, placement


def grasp_hooks(part, plan_params, scene_params, xy_m, yaw_rad, grasp_id: int) -> list:
    """One grasp's four hooks in ``validate --grasps`` form, each with its STL-frame place.

    Parameters
    ----------
    part : planning.part.Part
    plan_params, scene_params : params.PlanParams, params.SceneParams
        The wire and tip (the bend's height under the part).
    xy_m : (4, 2) float
        Wire axes, part frame, m.
    yaw_rad : (4,) float
        Tip directions, part frame, rad.
    grasp_id : int
        The grasp's number (``Prepared.ids``).

    Returns
    -------
    list of 4 dict
        ``x_m``, ``y_m``, ``dir`` (what ``validate`` reads), ``grasp``, ``hook`` and ``stl``:
        the wire axis at the bend and the tip direction in the STL's frame and ``units``
        (``planning.placement.hooks_in_stl``).
    """
    z = hook_geometry(plan_params, scene_params, float(part.bounds_m[0, 2])).tip_z_m
    stl = hooks_in_stl(part, xy_m, yaw_rad, z)
    out = []
    for h in range(4):
        a = float(yaw_rad[h])
        # cos and sin unrounded: validate's arctan2 gives the yaw back
        out.append({"x_m": float(xy_m[h][0]), "y_m": float(xy_m[h][1]),
                    "dir": [math.cos(a), math.sin(a)], "grasp": int(grasp_id), "hook": h,
                    "stl": {"units": part.units, **stl[h]}})
    return out


def write_grasp_file(path, hooks) -> list:
    """Write one grasp (:func:`grasp_hooks`) as a ``validate --grasps`` file: a list holding
    that grasp. Returns the document."""
    doc = [hooks]
    write_json_atomic(path, doc)
    return doc


def export_grasp(out_dir, plan, k: int, scene_params) -> list:
    """Write quadruple ``k`` of ``plan``: the part merged with its four hooks as GLB and STL
    (``grasp_K.glb``, ``grasp_K.stl``) and its hooks as ``grasp_K.json`` (``validate --grasps``
    input with the STL-frame coordinates).

    Returns the paths written.
    """
    poses = hook_poses(plan.candidates.xy_m, plan.candidates.dir_xy, plan.quadruples[k:k + 1])
    return export_poses(out_dir, plan.part, plan.params, scene_params, poses, 0, str(k), k)


def export_poses(out_dir, part, plan_params, scene_params, poses, g: int, name: str,
                 grasp_id: int) -> list:
    """Write ``part`` merged with the four hooks of grasp ``g`` of ``poses`` as
    ``grasp_NAME.glb`` and ``grasp_NAME.stl``, and the hooks as ``grasp_NAME.json``
    (:func:`write_grasp_file`; ``grasp_id``: the grasp's number). Returns the paths written."""
    geo = hook_geometry(plan_params, scene_params, float(part.bounds_m[0, 2]))
    hooks = hook_meshes(poses, g, geo.wire_radius_m, scene_params.wire_length_mm * 1e-3,
                        geo.tip_length_m, geo.tip_z_m)
    mesh = part.trimesh()
    mesh.visual.face_colors = [170, 170, 180, 255]
    for h in hooks:
        h.visual.face_colors = [200, 60, 40, 255]
    scene = trimesh.Scene([mesh, *hooks])
    paths = [os.path.join(out_dir, f"grasp_{name}.{ext}") for ext in ("glb", "stl", "json")]
    write_atomic(paths[0], scene.export(file_type="glb"))
    write_atomic(paths[1], trimesh.util.concatenate([mesh, *hooks]).export(file_type="stl"))
    write_grasp_file(paths[2], grasp_hooks(part, plan_params, scene_params, poses.xy_m[g],
                                           poses.yaw_rad[g], grasp_id))
    return paths


def placement_of(part, plan_params) -> dict:
    """The part's placement (``planning.placement.placement``) at ``plan_params``'s
    orientation."""
    return placement(part, plan_params.orientation)


def hooks_table(hooks, place: dict) -> list:
    """Printable lines of one grasp's hooks (:func:`grasp_hooks`): the STL's frame and units,
    and with ``--orientation flat`` also the bed frame (the part as laid down)."""
    u = place["units"]
    flat = place["orientation"] != "as-is"
    lines = []
    if flat:
        down = ", ".join(f"{v:.3f}" for v in place["stl_down"])
        up = ", ".join(f"{v:.3f}" for v in place["stl_up"])
        lines.append(f"placement: laid flat (--orientation flat): the STL's direction ({down}) "
                     f"points down onto the bed; the wires rise along the STL's ({up})")
    head = (f"{'hook':<5}{'x ' + u:>10}{'y ' + u:>10}{'z ' + u:>10}  "
            + (f"{'tip direction (STL)':<24}" if flat else "tip deg"))
    if flat:
        head += f"  |{'bed x mm':>10}{'bed y mm':>10}  bed tip deg"
    lines.append(head)
    for h in hooks:
        s = h["stl"]
        row = f"{h['hook']:<5}{s['x']:>10.3f}{s['y']:>10.3f}{s['z']:>10.3f}  "
        if flat:
            row += ("(" + ", ".join(_fixed(v) for v in s["dir"]) + ")").ljust(24)
            bed_deg = np.degrees(np.arctan2(h["dir"][1], h["dir"][0]))
            row += f"  |{1e3 * h['x_m']:>10.3f}{1e3 * h['y_m']:>10.3f}  {bed_deg:>11.1f}"
        else:
            row += f"{s['tip_deg']:>7.1f}"
        lines.append(row)
    return lines


def _fixed(v: float, nd: int = 3) -> str:
    """``v`` to ``nd`` decimals, without the sign of a value that rounds to zero."""
    text = f"{v:.{nd}f}"
    return text[1:] if text.startswith("-") and float(text) == 0 else text
