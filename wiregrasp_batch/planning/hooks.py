"""Hook poses (paper equations 10-11) and hook meshes for export. Pure geometry."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from wiregrasp_batch.params import TIP_REACH_MM


@dataclass(frozen=True)
class HookPoses:
    """Poses of the four hooks of each grasp, part frame.

    Attributes
    ----------
    xy_m : (k, 4, 2) float64
        Wire axis positions, m.
    yaw_rad : (k, 4) float64
        Yaw of each hook: its bent tip points along (cos yaw, sin yaw), the inward direction.
    """

    xy_m: np.ndarray
    yaw_rad: np.ndarray

    @property
    def quat_wxyz(self) -> np.ndarray:
        """(k, 4, 4) rotation about z by yaw, equation 11, MuJoCo order (w, x, y, z)."""
        return yaw_quat(self.yaw_rad)

    def transforms(self, z_m: float) -> np.ndarray:
        """(k, 4, 4, 4) homogeneous transforms of equation 10 at height ``z_m``."""
        c, s = np.cos(self.yaw_rad), np.sin(self.yaw_rad)
        t = np.zeros(self.yaw_rad.shape + (4, 4))
        t[..., 0, 0], t[..., 0, 1], t[..., 1, 0], t[..., 1, 1] = c, -s, s, c
        t[..., 2, 2] = t[..., 3, 3] = 1.0
        t[..., 0, 3], t[..., 1, 3], t[..., 2, 3] = self.xy_m[..., 0], self.xy_m[..., 1], z_m
        return t


def yaw_quat(yaw_rad) -> np.ndarray:
    """(..., 4) quaternions (w, x, y, z) of rotations about z by ``yaw_rad`` (equation 11)."""
    h = 0.5 * np.asarray(yaw_rad, dtype=np.float64)
    q = np.zeros(h.shape + (4,))
    q[..., 0] = np.cos(h)
    q[..., 3] = np.sin(h)
    return q


def mocap_pose(hook_xy, hook_yaw, tip_z_m: float):
    """Mocap positions (k, 4, 3) and quaternions (k, 4, 4) of k grasps at the start height."""
    xy = np.asarray(hook_xy, dtype=np.float64)
    pos = np.empty(xy.shape[:-1] + (3,))
    pos[..., :2] = xy
    pos[..., 2] = tip_z_m
    return pos, yaw_quat(hook_yaw)


def hook_poses(xy, dir_xy, quads) -> HookPoses:
    """Poses for each quadruple of candidate indices.

    Parameters
    ----------
    xy : (n, 2) float
        Candidate positions, m.
    dir_xy : (n, 2) float
        Unit inward directions.
    quads : (k, 4) int
        Candidate indices.
    """
    q = np.asarray(quads, dtype=np.int64).reshape(-1, 4)
    p = np.asarray(xy, dtype=np.float64)[q]
    d = np.asarray(dir_xy, dtype=np.float64)[q]
    return HookPoses(xy_m=p, yaw_rad=np.arctan2(d[..., 1], d[..., 0]))


def poses_from_placements(placements) -> HookPoses:
    """Poses from explicit placements: (k, 4, 2) positions and (k, 4, 2) directions."""
    xy, d = placements
    d = np.asarray(d, dtype=np.float64)
    return HookPoses(xy_m=np.asarray(xy, dtype=np.float64),
                     yaw_rad=np.arctan2(d[..., 1], d[..., 0]))


@dataclass(frozen=True)
class HookGeometry:
    """Wire radius, bent-tip length and start height of the tip axis, m."""

    wire_radius_m: float
    tip_length_m: float
    tip_z_m: float


def hook_geometry(plan_params, scene_params, z_min_m: float) -> HookGeometry:
    """The hooks' geometry, shared by the physics scene and the exported meshes.

    The wire is ``plan_params.wire_diameter_mm`` thick (the same wire the outline was offset
    for). The default tip reaches 3 mm under the part from the offset contour; its top starts
    ``scene_params.tip_gap_mm`` below the part's lowest point ``z_min_m``.
    """
    r = plan_params.wire_radius_m
    tip = (scene_params.tip_length_mm * 1e-3 if scene_params.tip_length_mm is not None
           else plan_params.offset_m + TIP_REACH_MM * 1e-3)
    return HookGeometry(r, tip, z_min_m - scene_params.tip_gap_mm * 1e-3 - r)


def hook_meshes(poses: HookPoses, grasp: int, wire_radius_m: float, wire_length_m: float,
                tip_length_m: float, tip_z_m: float):
    """Four hook meshes (vertical wire + bent tip, as capsules) of one grasp, part frame.

    Returns
    -------
    list of trimesh.Trimesh
    """
    meshes = []
    for t in poses.transforms(tip_z_m)[grasp]:
        wire = trimesh.creation.capsule(height=wire_length_m, radius=wire_radius_m, count=[12, 12])
        wire.apply_translation([0.0, 0.0, 0.5 * wire_length_m])
        tip = trimesh.creation.capsule(height=tip_length_m, radius=wire_radius_m, count=[12, 12])
        tip.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0]))
        tip.apply_translation([0.5 * tip_length_m, 0.0, 0.0])
        hook = trimesh.util.concatenate([wire, tip])
        hook.apply_transform(t)
        meshes.append(hook)
    return meshes
