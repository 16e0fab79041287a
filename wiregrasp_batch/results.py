"""Writing results: plan.json, candidates.png, exported grasps. Touches the filesystem."""

from __future__ import annotations

import json
import os
import tempfile

import numpy as np

from wiregrasp_batch.contour import KIND_NAMES


def write_json_atomic(path, obj) -> None:
    """Write JSON through a temporary file and rename, so a kill never leaves half a file."""
    d = os.path.dirname(os.path.abspath(path))
    os.makedirs(d, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=d, prefix=".tmp-", suffix=".json")
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(obj, f, indent=1)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_image(path, img) -> None:
    import cv2

    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    if not cv2.imwrite(str(path), img):
        raise OSError(f"could not write {path}")


def plan_to_dict(plan, part_path: str, sha256: str, config_dict: dict) -> dict:
    """The plan.json document (coordinates in the part's own frame, metres)."""
    c = plan.candidates
    cands = [{"x_m": float(p[0]), "y_m": float(p[1]), "kind": KIND_NAMES[int(k)],
              "dir": [float(d[0]), float(d[1])], "turn_deg": float(t)}
             for p, k, d, t in zip(c.xy_m, c.kind, c.dir_xy, c.turn_deg, strict=True)]
    return {
        "part": os.path.abspath(part_path),
        "sha256": sha256,
        "units": plan.part.units,
        "scale_to_m": plan.part.scale_to_m,
        "orientation_transform": plan.part.transform.tolist(),
        "watertight": plan.part.watertight,
        "offset_m": plan.offset_m,
        "centroid_m": [float(plan.centroid_m[0]), float(plan.centroid_m[1])],
        "centroid_source": plan.centroid_source,
        "distance_threshold_m": plan.max_distance_m,
        "bitmap": {"width_px": plan.frame.width_px, "height_px": plan.frame.height_px,
                   "pixels_per_mm": plan.frame.scale_px_per_m / 1e3,
                   "center_m": list(plan.frame.center_m)},
        "params": config_dict,
        "counts": c.counts(),
        "candidates": cands,
        "quadruples": np.asarray(plan.quadruples).tolist(),
        "timings_s": {k: round(float(v), 6) for k, v in plan.timings_s.items()},
    }


def write_plan(out_dir, plan, part_path, sha256, config_dict) -> dict:
    """Write plan.json and candidates.png into ``out_dir``; returns the JSON document."""
    from wiregrasp_batch.figures import candidates_figure

    doc = plan_to_dict(plan, part_path, sha256, config_dict)
    write_image(os.path.join(out_dir, "candidates.png"), candidates_figure(plan))
    write_json_atomic(os.path.join(out_dir, "plan.json"), doc)
    return doc


def export_grasp(out_dir, plan, k: int, scene_params) -> list:
    """Write the part merged with the four hooks of quadruple ``k`` as GLB and STL.

    Returns the paths written.
    """
    import trimesh

    from wiregrasp_batch.hooks import default_tip_length_m, hook_meshes, hook_poses

    poses = hook_poses(plan.candidates.xy_m, plan.candidates.dir_xy, plan.quadruples[k:k + 1])
    r = 0.5 * scene_params.wire_diameter_mm * 1e-3
    tip_len = (scene_params.tip_length_mm * 1e-3 if scene_params.tip_length_mm is not None
               else default_tip_length_m(plan.offset_m))
    z_tip = plan.part.bounds_m[0, 2] - scene_params.tip_gap_mm * 1e-3 - r
    hooks = hook_meshes(poses, 0, r, scene_params.wire_length_mm * 1e-3, tip_len, z_tip)
    part = plan.part.trimesh()
    part.visual.face_colors = [170, 170, 180, 255]
    for h in hooks:
        h.visual.face_colors = [200, 60, 40, 255]
    scene = trimesh.Scene([part, *hooks])
    paths = [os.path.join(out_dir, f"grasp_{k}.glb"), os.path.join(out_dir, f"grasp_{k}.stl")]
    scene.export(paths[0])
    trimesh.util.concatenate([part, *hooks]).export(paths[1])
    return paths
